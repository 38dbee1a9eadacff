"""Device-proxy couplings: the standard virtual coupling (paper eq 1) and the transparent
passive-decomposition coupling (paper eqs 18-19) with inertia scaling η (docs/model.md, Couplings)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector_, LeafSystem_, ValueProducer
from pydrake.systems.scalar_conversion import TemplateSystem

from vtc_drake.servo import kernels
from vtc_drake.servo.equations import P_LEVEL, P_SCALE, passivity_size
from vtc_drake.servo.layouts import coupling_layout, proxy_layout
from vtc_drake.systems.common import NO_TIME_DERIVATIVES, check_n, model_terms
from vtc_drake.systems.virtual_proxy import contact_row_size, impedance_size, walls_from_rows

__all__ = ["Coupling", "Coupling_", "VirtualCoupling", "TransparentCoupling"]


class _CouplingCalcs:
    """What :class:`Coupling_` computes, the same for every scalar type: its parameters, the
    work done once per tick (a cache entry, from the pre-tick context), the state update and
    the device torque."""

    def _set_parameters(self, params, device_model, proxy_model, device_state_size):
        """Store the checked :class:`~vtc_drake.plan.CouplingParams` of ``Coupling_._construct``
        (the models must have its ``n`` joints); returns ``n`` and the initial passivity
        state ``P0``."""
        n = params.n
        check_n("device model", device_model, n)
        check_n("proxy model", proxy_model, n)
        self.params = params
        self.kind = params.kind
        self.n = n
        self.period = params.period
        self._dev = device_model
        self._prx = proxy_model
        # writable copies: a read-only array is another numba type (another compiled kernel)
        self.B_vc, self.K_vc, self.b_v = (np.array(a) for a in (params.B_vc, params.K_vc,
                                                                 params.b_v))
        self.eta = params.eta
        self.coupling_terms = params.coupling_terms
        self._q1_0 = np.array(params.q1_0)
        self.num_walls = params.num_walls
        self._lay = proxy_layout(n, self.num_walls)
        #: the feedforward's passivation (``passivity`` of the transparent coupling)
        self.passivity = params.passivity
        self._own = self.layout = coupling_layout(n, self.passivity.mode)
        P0 = np.zeros(passivity_size(n, self.passivity.mode))
        if self.passivity.mode:
            P0[P_LEVEL] = self.passivity.initial
            P0[P_SCALE] = 1.0
        # stand-ins for what the standard coupling does not read (typed as the real ones)
        self._none = (np.zeros(n), np.zeros((n, n)), np.zeros((n, n, n)))
        self._device_state_size = 2 * n if device_state_size is None \
            else int(device_state_size)
        return n, P0

    def _a0(self) -> np.ndarray:
        """The torque's fixed part before the first tick, ``a = −K_vc q1,0``: the command held
        then (read only through a torque delay) is the spring at the start,
        ``K_vc (q̄2,0 − q1,0)``."""
        return -self.K_vc @ self._q1_0

    @property
    def device_model(self):
        """The device model the coupling believes in (an estimate)."""
        return self._dev

    # ---- the work done once per tick, from the pre-tick context
    def _calc_work(self, context, value):
        """The cache entry: the coupling's work at t_k from the pre-tick context,
        ``[f0, D, K_vc, a, passivity]``."""
        n, lay = self.n, self._lay
        xd = context.get_discrete_state(self._xd).CopyToVector()
        q1 = self.device_state_input.Eval(context)[:n]
        xp = self.proxy_state_input.Eval(context)
        q2 = xp[lay.q]
        transparent = self.kind == "transparent"
        if transparent:
            F1 = self.human_force_input.Eval(context)
            M1, dM1 = model_terms(self._dev, q1)
            M2, dM2 = model_terms(self._prx, q2)
        else:  # not read by the standard coupling
            F1, M1, dM1 = self._none
            M2, dM2 = M1, dM1
        eq = kernels.impl(xd, q1, xp, F1, M1, M2)
        v1 = self.device_state_input.Eval(context)[n : 2 * n]
        y_dot = eq.device_velocity(self.params.velocity_input, self.period, q1,
                                   xd[self._own.q1], v1)
        args = (transparent, self.coupling_terms, self.B_vc, self.K_vc,
                self.b_v, self.eta, q1, y_dot, q2, xp[lay.v_rep], F1,
                xp[lay.f_wall], M1, dM1, M2, dM2)
        P = xd[self._own.passivity]
        if self.passivity.mode:  # the proxy's step is part of it: solved here too
            parts = eq.coupling_parts(*args)
            p = self.passivity
            rows = self.contacts_input.Eval(context).reshape(self.num_walls, n + 5)
            J, g0, Kw, Bw, engaged, onset = walls_from_rows(rows, n)
            f0, D, a, P, _ = eq.passivity_step(
                p.mode, p.harvest, p.capacity, p.reserve, p.ramp, p.max_damping,
                p.max_device_damping, self.period, self.period, self.b_v, self.K_vc, q1,
                xd[self._own.q1], v1, M1, P,
                *parts, M2, dM2, q2, xp[lay.nu], xp[lay.v_rep], J, g0, Kw, Bw, engaged,
                onset)
        else:
            f0, D, a = eq.coupling_work(*args)
        value.set_value(np.concatenate([f0, D.reshape(-1), self.K_vc.reshape(-1), a, P]))

    def _calc_impedance(self, context, output):
        output.SetFromVector(self._work.Eval(context)[: impedance_size(self.n)])

    def _update(self, context, discrete_state):
        n = self.n
        xd = context.get_discrete_state(self._xd).CopyToVector()
        q1 = self.device_state_input.Eval(context)[:n]
        a_P = self._work.Eval(context)[impedance_size(n) :]  # [a, passivity]
        discrete_state.get_mutable_vector(self._xd).SetFromVector(
            np.concatenate([q1, xd[:n], a_P])
        )

    def _calc_device_torque(self, context, output):
        n, lay = self.n, self._lay
        xd = context.get_discrete_state(self._xd).CopyToVector()
        xp = self.proxy_state_input.Eval(context)
        q_bar = 0.5 * (xp[lay.q] + xp[lay.q_prev])
        tau = xd[self._own.a] + self.K_vc @ q_bar + self.device_pulse_input.Eval(context)
        if tau.dtype != object and not np.isfinite(tau).all():
            tau = np.zeros(n)  # fail safe, as the fused servo (the guard reports why)
        output.SetFromVector(tau)


@TemplateSystem.define("Coupling_")
def Coupling_(ScalarT):
    class Impl(_CouplingCalcs, LeafSystem_[ScalarT]):
        """Hybrid-time coupling between the continuous device and the discrete proxy:
        ``Coupling(params, device_model, proxy_model, *, device_state_size=None)`` with
        ``params`` a checked :class:`~vtc_drake.plan.CouplingParams` (``plan.coupling_params``)
        and the estimated device model and the proxy model.

        ``kind="vc"`` (paper eq 1), with ``ẏ_k = (q1,k − q1,k−1)/T``::

            τ1(t) = −B_vc (ẏ_k − v2,k−1) − K_vc (q1,k − q̄2,k)                 t ∈ [t_k, t_k+1)
            T2,k  = −b_v v2,k − B_vc (v2,k − ẏ_k) − K_vc (q̄2,k − q1,k)

        (the device's −b_d q̇1 is physics, in :class:`~vtc_drake.systems.haptic_device.HapticDevice`). ``kind="transparent"`` adds the
        feedforward of the passive decomposition (eqs 16-19), with φ_k = (M̂1 + M2)⁻¹ M2 from
        the *estimated* device model, F1,k the human torque (estimated or true) and F2,k the
        proxy's last wall force::

            τ1 += ((1−η)/η I − φᵀ/η)(F1 + F2) + F2
            T2 += (1/η) φᵀ (F1 + F2) − F2

        and, with ``coupling_terms``, the C_LE/C_EL terms expanded from (16)-(17):
        τ1 += [(I−φᵀ)C_LE + C_EL(I−φ)] ẏ_k + [−(I−φᵀ)C_LE + C_EL φ] v2,k−1,
        T2 += [φᵀC_LE − C_EL(I−φ)] ẏ_k − [φᵀC_LE + C_EL φ] v2,k.

        The proxy force is handed to the proxy as an impedance ``f0 − D v2,k − K q̄2,k``
        (``proxy_impedance``), which the NPMI takes implicitly; the device torque
        (``device_torque``, the commanded torque, plus the wall's onset pulse) is held over the
        tick from the coupling's state and the proxy's new state.

        .. pydrake_system::

            name: Coupling
            input_ports:
            - device_state
            - proxy_state
            - human_force
            - device_pulse
            output_ports:
            - proxy_impedance
            - device_torque

        Discrete state: ``[q1,k, q1,k−1, a_k, passivity]`` with ``a_k`` the part of τ1 fixed
        at t_k.

        With ``passivity`` (an :class:`~vtc_drake.config.EnergyTank` or
        :class:`~vtc_drake.config.PoPc`, transparent coupling only) the feedforward is
        passivated by :func:`vtc_drake.servo.equations.passivity_step`, which solves the proxy's step
        to know the feedforward's exact work on it: the system then has the input port
        ``contacts`` (the walls' rows, as the proxy takes them) and the output port
        ``passivity`` (the mechanism's state: level, scale, dampers and ledger, ``P_*``).
        """

        if NO_TIME_DERIVATIVES is not None:  # no continuous state (systems._common)
            DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

        def _construct(self, params, device_model, proxy_model, *, device_state_size=None,
                       converter=None):
            LeafSystem_[ScalarT].__init__(self, converter)
            n, P0 = self._set_parameters(params, device_model, proxy_model, device_state_size)
            kind = params.kind
            self._xd = self.DeclareDiscreteState(
                BasicVector_[ScalarT](np.concatenate([self._q1_0, self._q1_0, self._a0(), P0])))
            self.device_state_input = self.DeclareVectorInputPort("device_state",
                                                                  self._device_state_size)
            self.proxy_state_input = self.DeclareVectorInputPort("proxy_state", self._lay.size)
            self.human_force_input = self.DeclareVectorInputPort("human_force", n)
            self.device_pulse_input = self.DeclareVectorInputPort("device_pulse", n)
            tickets = {self.xd_ticket(), self.device_state_input.ticket(),
                       self.proxy_state_input.ticket()}
            if kind == "transparent":
                tickets.add(self.human_force_input.ticket())
            if self.passivity.mode:
                #: the proxy's contact rows (those the proxy takes): the passivation solves the
                #: proxy's step to know the feedforward's work on it
                self.contacts_input = self.DeclareVectorInputPort(
                    "contacts", self.num_walls * contact_row_size(n))
                tickets.add(self.contacts_input.ticket())
            self._work = self.DeclareCacheEntry(
                description="coupling work at t_k", value_producer=ValueProducer(
                    allocate=lambda: AbstractValue.Make(np.zeros(impedance_size(n) + n + P0.size)),
                    calc=self._calc_work), prerequisites_of_calc=tickets)
            self.proxy_impedance_output = self.DeclareVectorOutputPort(
                "proxy_impedance", impedance_size(n), self._calc_impedance,
                prerequisites_of_calc={self._work.ticket()})
            self.device_torque_output = self.DeclareVectorOutputPort(
                "device_torque", n, self._calc_device_torque,
                prerequisites_of_calc={self.xd_ticket(), self.proxy_state_input.ticket(),
                                       self.device_pulse_input.ticket()})
            if self.passivity.mode:
                own = self._own
                self.passivity_output = self.DeclareVectorOutputPort(
                    "passivity", own.passivity.stop - own.passivity.start,
                    lambda context, out: out.SetFromVector(
                        context.get_discrete_state(self._xd).CopyToVector()[own.passivity]),
                    prerequisites_of_calc={self.xd_ticket()})
            self.DeclarePeriodicDiscreteUpdateEvent(period_sec=self.period, offset_sec=0.0,
                                                    update=self._update)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.params, other._dev, other._prx,
                            device_state_size=other._device_state_size, converter=converter)

    return Impl


Coupling = Coupling_[None]


def _of_kind(kind, device_model, proxy_model, period, B_vc, K_vc, b_v, device_state_size=None,
             **kw):
    from vtc_drake.plan import CouplingParams

    params = CouplingParams.make(kind, device_model.n, period, B_vc, K_vc, b_v, **kw)
    return Coupling(params, device_model, proxy_model, device_state_size=device_state_size)


def VirtualCoupling(device_model, proxy_model, period, B_vc, K_vc, b_v, **kw):
    """The standard virtual coupling (paper eq 1); ``kw`` those of
    :meth:`~vtc_drake.plan.CouplingParams.make`, and ``device_state_size``."""
    return _of_kind("vc", device_model, proxy_model, period, B_vc, K_vc, b_v, **kw)


def TransparentCoupling(device_model, proxy_model, period, B_vc, K_vc, b_v, *, eta=1.0, **kw):
    """The passive-decomposition coupling (paper eqs 18-19) with inertia scaling ``eta``."""
    return _of_kind("transparent", device_model, proxy_model, period, B_vc, K_vc, b_v, eta=eta,
                    **kw)
