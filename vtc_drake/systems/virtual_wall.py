"""Unilateral joint-space virtual walls with impulsive contact onset (MATH.md section 6)."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from vtc_drake.params import ConfigError
from vtc_drake.systems._common import NO_TIME_DERIVATIVES
from vtc_drake.systems.virtual_proxy import ProxyStateLayout, contact_row_size

__all__ = ["Wall", "VirtualWalls", "VirtualWalls_", "check_walls"]


@dc.dataclass(frozen=True)
class Wall:
    """Inside when ``side · (q[joint] − position) > 0``; penalty
    ``λ = stiffness · depth + damping · depth_rate``, applied only while ``λ > 0``."""

    joint: int
    position: float
    side: int = 1
    stiffness: float = 20.0
    damping: float = 0.03
    onset: bool = True
    pulse_gain: float = 0.0
    pulse_ticks: int = 0

    @classmethod
    def from_config(cls, cfg, period: float) -> "Wall":
        o = cfg.onset
        return cls(
            joint=cfg.joint,
            position=cfg.position,
            side=cfg.side,
            stiffness=cfg.stiffness,
            damping=cfg.damping,
            onset=o.enabled,
            pulse_gain=o.pulse_gain if o.enabled else 0.0,
            pulse_ticks=int(round(o.pulse_duration / period)) if o.enabled else 0,
        )


def check_walls(walls, n: int) -> tuple:
    """The walls as a tuple, each checked against ``n`` joints (errors name the wall)."""
    walls = tuple(walls)
    for i, w in enumerate(walls):
        if not 0 <= w.joint < n:
            raise ConfigError(f"walls[{i}].joint={w.joint!r} must be in [0, {n})")
        if w.side not in (1, -1):
            raise ConfigError(f"walls[{i}].side={w.side!r} must be +1 or -1")
        if w.stiffness < 0 or w.damping < 0:
            raise ConfigError(f"walls[{i}] stiffness and damping must be >= 0")
    return walls


@TemplateSystem.define("VirtualWalls_")
def VirtualWalls_(T):
    class Impl(LeafSystem_[T]):
        """A set of joint-space walls acting on the proxy, with contact-onset handling.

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

        def _construct(self, walls, n, period, converter=None):
            LeafSystem_[T].__init__(self, converter)
            walls = check_walls(walls, n)
            if not period > 0:
                raise ConfigError(f"period={period!r} must be > 0")
            self.walls = walls
            self.n = n
            self.period = float(period)
            m = len(walls)
            self._layout = ProxyStateLayout(n, m)
            self._refractory = [max(1, w.pulse_ticks) for w in walls]
            # [ticks since each wall was last engaged, pulse torque (n), pulse ticks left]
            x0 = np.concatenate([np.array(self._refractory, float), np.zeros(n + 1)])
            self._xd = self.DeclareDiscreteState(BasicVector_[T](x0))
            self.proxy_state_input = self.DeclareVectorInputPort(
                "proxy_state", self._layout.size
            )
            self.contacts_output = self.DeclareVectorOutputPort(
                "contacts",
                m * contact_row_size(n),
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
            J = np.zeros((m, n))
            for j, w in enumerate(walls):
                J[j, w.joint] = w.side
            self._J = J
            self._g0 = np.array([w.side * w.position for w in walls])

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.walls, other.n, other.period, converter=converter)

        def _engagement(self, context):
            """(engaged, onset, approach velocity) per wall at this tick."""
            lay = self._layout
            x = self.proxy_state_input.Eval(context)
            q = x[lay.q]
            v = x[lay.v_rep]
            since = context.get_discrete_state(self._xd).CopyToVector()[: len(self.walls)]
            g = self._J @ q - self._g0
            g_pred = g + self.period * (self._J @ v)
            out = []
            for j, w in enumerate(self.walls):
                engaged = bool(g[j] >= 0.0 or g_pred[j] > 0.0)
                # a new contact only after the proxy was free for the refractory time, so a
                # chattering contact does not fire pulse after pulse
                onset = engaged and w.onset and since[j] >= self._refractory[j]
                out.append((engaged, onset, self._J[j] @ v))
            return out

        def _calc_contacts(self, context, output):
            rows = []
            for j, (w, (engaged, onset, _)) in enumerate(zip(self.walls, self._engagement(context))):
                rows.append(self._J[j])
                rows.append([self._g0[j], w.stiffness, w.damping, float(engaged), float(onset)])
            if rows:
                output.SetFromVector(np.concatenate(rows))

        def _calc_pulse(self, context, output):
            x = context.get_discrete_state(self._xd).CopyToVector()
            m, n = len(self.walls), self.n
            output.SetFromVector(x[m : m + n])

        def _update(self, context, discrete_state):
            m, n = len(self.walls), self.n
            x = context.get_discrete_state(self._xd).CopyToVector()
            # the engagement was already computed for the proxy's input this tick: reuse the
            # (cached) contacts output instead of recomputing it
            rows = self.contacts_output.Eval(context).reshape(m, n + 5)
            v = self.proxy_state_input.Eval(context)[self._layout.v_rep]
            eng = [(r[n + 3] > 0.5, r[n + 4] > 0.5, self._J[j] @ v) for j, r in enumerate(rows)]
            since = x[:m].copy()
            for j, (engaged, _, _) in enumerate(eng):
                # counts up to the refractory period and stays there: only ``since >= that``
                # is ever read, and a free wall is then a fixed point of the update
                r = self._refractory[j]
                since[j] = (since[j] * 0.0 if engaged else
                            since[j] + 1.0 if since[j] + 1.0 < r else since[j] * 0.0 + r)
            pulse = x[m : m + n]
            ticks = x[m + n]
            fired = [j for j, (w, (_, onset, vin)) in enumerate(zip(self.walls, eng))
                     if onset and w.pulse_ticks > 0 and w.pulse_gain > 0 and vin > 0.0]
            if fired:
                pulse = pulse * 0.0
                for j in fired:
                    w = self.walls[j]
                    pulse[w.joint] = pulse[w.joint] - w.side * w.pulse_gain * eng[j][2]
                ticks = ticks * 0.0 + max(self.walls[j].pulse_ticks for j in fired)
            else:
                ticks = ticks - 1.0 if ticks > 0.5 else ticks * 0.0
            # the pulse lasts its ticks, and ends early when the contact that fired it ends
            if not ticks > 0.5 or not any(e for e, _, _ in eng):
                pulse = pulse * 0.0
                ticks = ticks * 0.0
            discrete_state.get_mutable_vector(self._xd).SetFromVector(
                np.concatenate([since, pulse, [ticks]])
            )

    return Impl


VirtualWalls = VirtualWalls_[None]
