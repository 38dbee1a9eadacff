"""Unilateral joint-space virtual walls with impulsive contact onset (docs/model.md, Walls and contact onset)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from vtc_drake.errors import ConfigError
from vtc_drake.models.contact import check_walls, contact_table, wall_table
from vtc_drake.servo import kernels
from vtc_drake.servo.layouts import proxy_layout, walls_layout
from vtc_drake.systems.common import NO_TIME_DERIVATIVES
from vtc_drake.systems.virtual_proxy import contact_row_size

__all__ = ["VirtualWalls", "VirtualWalls_"]


@TemplateSystem.define("VirtualWalls_")
def VirtualWalls_(ScalarT):
    class Impl(LeafSystem_[ScalarT]):
        """The proxy's environment: joint-space walls and, with ``geometry``, the contacts
        of its links with the objects (:class:`~vtc_drake.models.geometry.ProxyGeometry`, one row
        per (object, link) pair after the walls), with contact-onset handling.

        At tick k, wall j is *engaged* for the step k→k+1 when the proxy touches it
        (``depth(q_k) ≥ 0``) or would cross it on its current velocity
        (``depth(q_k + T v_{k−1}) > 0``). The proxy takes engaged walls implicitly and drops
        any whose force would pull. At the first engaged tick (*onset*), the proxy removes its
        approach velocity by an inelastic impulse, and the device gets the torque pulse
        ``−side · pulse_gain · v_approach`` on the wall's joint for ``pulse_ticks`` ticks.

        .. pydrake_system::

            name: VirtualWalls
            input_ports:
            - proxy_state
            output_ports:
            - contacts
            - device_pulse

        ``contacts`` has, per wall, ``[J (n), g0, K, B, engaged, onset]``: the gap
        ``g(q) = J q − g0`` (> 0 inside). A new onset needs the wall to have been free for
        ``max(1, pulse_ticks)`` ticks (no pulse train from a chattering contact), and the pulse
        stops early when every wall is free again. Discrete state: ticks since each wall was
        last engaged (up to the refractory period), the pulse torque (n) and the pulse ticks left.
        """

        if NO_TIME_DERIVATIVES is not None:  # no continuous state (systems._common)
            DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

        def _construct(self, walls, n, period, geometry=None, converter=None):
            LeafSystem_[ScalarT].__init__(self, converter)
            walls = check_walls(walls, n)
            if not period > 0:
                raise ConfigError(f"period={period!r} must be > 0")
            if geometry is not None and geometry.n != n:
                raise ConfigError(f"the geometry's proxy has {geometry.n} joints, not {n}")
            self.walls = walls
            self.n = n
            self.period = float(period)
            #: the objects' contacts (:class:`~vtc_drake.models.geometry.ProxyGeometry`), or None
            self.geometry = geometry
            self._table = wall_table(walls, n)
            m = len(walls) + (0 if geometry is None else geometry.num_rows)
            self.num_rows = m
            self._proxy = proxy_layout(n, m)
            self.layout = walls_layout(n, m)
            x0 = np.zeros(self.layout.size)
            # free for long enough: the first contact fires
            x0[self.layout.since] = self._rows(None)[:, kernels.W_REFRACTORY]
            self._xd = self.DeclareDiscreteState(BasicVector_[ScalarT](x0))
            self.proxy_state_input = self.DeclareVectorInputPort(
                "proxy_state", self._proxy.size
            )
            self.contacts_output = self.DeclareVectorOutputPort(
                "contacts",
                self.num_rows * contact_row_size(n),
                self._calc_contacts,
                prerequisites_of_calc={self.xd_ticket(), self.proxy_state_input.ticket()},
            )
            self.device_pulse_output = self.DeclareVectorOutputPort(
                "device_pulse",
                n,
                self._calc_pulse,
                prerequisites_of_calc={self.xd_ticket()},
            )
            self.DeclarePeriodicDiscreteUpdateEvent(
                period_sec=self.period, offset_sec=0.0, update=self._update
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.walls, other.n, other.period, other.geometry,
                            converter=converter)

        def _rows(self, q):
            """The contact rows at the proxy's ``q``: the walls', then the objects' (their
            gaps linearised at ``q``; with AutoDiff ``q`` they carry their derivatives,
            :meth:`~vtc_drake.models.geometry.ProxyGeometry.rows_of_scalar`)."""
            return contact_table(self._table, self.geometry, q)

        def _engagement(self, context):
            """``(rows, (J, engaged, onset, v_in))`` at this tick
            (:func:`~vtc_drake.servo.equations.walls_engage`)."""
            x = self.proxy_state_input.Eval(context)
            xw = context.get_discrete_state(self._xd).CopyToVector()
            eq = kernels.impl(x, xw)
            rows = self._rows(x[self._proxy.q])
            return eq, rows, eq.walls_engage(rows, self.n, self.period, x[self._proxy.q],
                                             x[self._proxy.v_rep], xw[self.layout.since])

        def _calc_contacts(self, context, output):
            if not self.num_rows:
                return
            _, t, (J, engaged, onset, _) = self._engagement(context)
            rows = np.column_stack([J, t[:, kernels.W_G0], t[:, kernels.W_K], t[:, kernels.W_B], engaged.astype(float),
                                    onset.astype(float)])
            output.SetFromVector(rows.reshape(-1))

        def _calc_pulse(self, context, output):
            x = context.get_discrete_state(self._xd).CopyToVector()
            output.SetFromVector(x[self.layout.pulse])

        def _update(self, context, discrete_state):
            lay = self.layout
            x = context.get_discrete_state(self._xd).CopyToVector()
            eq, rows, (_, engaged, onset, vin) = self._engagement(context)
            since, pulse, left = eq.walls_advance(rows, self.n, x[lay.since],
                                                  x[lay.pulse], x[lay.index("pulse_left")],
                                                  engaged, onset, vin)
            discrete_state.get_mutable_vector(self._xd).SetFromVector(
                np.concatenate([since, pulse, [left]]))

    return Impl


VirtualWalls = VirtualWalls_[None]
