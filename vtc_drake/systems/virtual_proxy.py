"""The discrete-time virtual proxy, integrated with the passive non-iterative mechanical
integrator (NPMI; paper eqs 12-15, MATH.md section 2)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from vtc_drake._linalg import SpdSqrt, solve
from vtc_drake.params import ConfigError
from vtc_drake.systems._common import NO_TIME_DERIVATIVES, as_vector

__all__ = [
    "VirtualProxy",
    "VirtualProxy_",
    "ProxyStateLayout",
    "impedance_size",
    "contact_row_size",
    "npmi_step",
]


def impedance_size(n: int) -> int:
    """Size of the coupling-impedance vector ``[f0 (n), D (n·n), K (n·n)]``."""
    return n + 2 * n * n


def contact_row_size(n: int) -> int:
    """Size of one wall row ``[J (n), g0, K, B, engaged, onset]``."""
    return n + 5


class ProxyStateLayout:
    """Slices of the proxy's discrete state vector.

    After the update at tick k the state holds:

    ``q`` = q_{k+1}; ``nu`` = ν_{k+1} (transformed velocity); ``q_prev`` = q_k;
    ``v_rep`` = v_{2,k} = (q_{k+1} − q_k)/T; ``tau`` = T_{2,k} (coupling torque over the step);
    ``f_env`` = every environment force over the step (onset impulse as its equivalent force);
    ``f_wall`` = the penalty part of ``f_env`` (what a force sensor on the proxy would read, fed
    forward as F_{2,k+1}); ``lam`` = the normal force of each wall over the step.

    With ``offset``, the slices address the proxy part of a longer vector of ``vector_size``
    entries (a :class:`~vtc_drake.systems.haptic_servo.HapticServo` state).
    """

    def __init__(self, n: int, m: int, offset: int = 0, vector_size: int | None = None):
        self.n, self.m = n, m
        o = self.offset = int(offset)
        names = ["q", "nu", "q_prev", "v_rep", "tau", "f_env", "f_wall"]
        for i, name in enumerate(names):
            setattr(self, name, slice(o + i * n, o + (i + 1) * n))
        self.lam = slice(o + 7 * n, o + 7 * n + m)
        self.size = 7 * n + m
        self.vector_size = o + self.size if vector_size is None else int(vector_size)


def npmi_step(model, T, q, nu, f0, D, K, walls=()):
    """One NPMI step with implicit impedance forces and unilateral walls.

    Solves, for the representative velocity ``w = v_{2,k} = (q_{k+1} − q_k)/T``::

        (2M/T)(w − v_k) + (C − R Ṙ) w = f0 − D w − K q̄ + f_env(w),   q̄ = q_k + (T/2) w

    which is paper eq (12) multiplied by ``R = M^{1/2}`` (``R Q R = C − R Ṙ`` with
    ``Q = R⁻¹ C R⁻¹ − Ṙ R⁻¹`` skew), one n×n linear solve. ``walls`` is a sequence of
    ``(J, g0, K_w, B_w, onset)``: engaged walls add the penalty
    ``f = −Jᵀ λ, λ = K_w (J q̄ − g0) + B_w J w`` (kept only while ``λ ≥ 0``), and an onset wall
    adds the constraint ``J v_{k+1} = 0`` (the inelastic impulse that removes the approach
    velocity, kept only while its multiplier pushes out). A component that would pull is
    dropped and the step re-solved (rare: only on the tick a contact ends), so the step stays
    non-iterative in the sense of the NPMI: a bounded number of linear solves, usually one.

    Returns a dict with q_next, nu_next, w, tau (the impedance force), f_env, f_wall, lam.
    """
    n = len(q)
    M = model.mass_matrix(q)
    sq = SpdSqrt(M)
    v = sq.R_inv @ nu
    Mdot = model.mass_matrix_rate(q, v)
    C = model.coriolis_matrix(q, v)
    A0 = (2.0 / T) * M + C - sq.R @ sq.rate(Mdot) + D + (0.5 * T) * K
    b0 = (2.0 / T) * (M @ v) + f0 - K @ q
    m = len(walls)
    penalty = [True] * m
    impulse = [bool(w[4]) for w in walls]
    zero = (q[0] * 0.0) if n else 0.0
    lam = [zero] * m
    mu = [zero] * m
    for _ in range(2 * m + 1):
        A = A0
        b = b0
        for j, (J, g0, Kw, Bw, _) in enumerate(walls):
            if penalty[j]:
                A = A + (Kw * 0.5 * T + Bw) * np.outer(J, J)
                b = b - J * (Kw * (J @ q - g0))
        cons = [j for j in range(m) if impulse[j]]
        if cons:
            Jc = np.array([walls[j][0] for j in cons])
            k = len(cons)
            big = np.zeros((n + k, n + k), dtype=A.dtype)
            big[:n, :n] = A
            big[:n, n:] = Jc.T
            big[n:, :n] = Jc
            sol = solve(big, np.concatenate([b, 0.5 * (Jc @ v)]))
            w = sol[:n]
            for i, j in enumerate(cons):
                mu[j] = sol[n + i]
        else:
            w = solve(A, b)
        changed = False
        for j, (J, g0, Kw, Bw, _) in enumerate(walls):
            if penalty[j]:
                lam[j] = Kw * (J @ q - g0) + (Kw * 0.5 * T + Bw) * (J @ w)
                if lam[j] < 0.0:
                    penalty[j] = False
                    changed = True
            if impulse[j] and mu[j] < 0.0:
                impulse[j] = False
                changed = True
        if not changed:
            break
    else:  # pragma: no cover - each pass drops at least one component, so 2m+1 passes suffice
        raise RuntimeError("NPMI active-set iteration did not converge")
    f_wall = q * 0.0
    f_imp = q * 0.0
    normal = []
    for j, (J, *_rest) in enumerate(walls):
        lj = lam[j] if penalty[j] else zero
        mj = mu[j] if impulse[j] else zero
        f_wall = f_wall - J * lj
        f_imp = f_imp - J * mj
        normal.append(lj + mj)
    return dict(
        q_next=q + T * w,
        nu_next=2.0 * (sq.R @ w) - nu,
        w=w,
        tau=f0 - D @ w - K @ (q + (0.5 * T) * w),
        f_env=f_wall + f_imp,
        f_wall=f_wall,
        lam=np.array(normal, dtype=(q * 0.0).dtype),
        v=v,
    )


@TemplateSystem.define("VirtualProxy_")
def VirtualProxy_(T):
    class Impl(LeafSystem_[T]):
        """An n-DOF Lagrangian virtual proxy simulated by the NPMI at period ``period``.

        Each tick solves one linear system in which the coupling force (an impedance
        ``f0 − D v_{2,k} − K q̄_{2,k}`` from ``coupling_impedance``) and the wall forces (from
        ``contacts``) are implicit, so the step is non-iterative and its discrete energy
        balance ``Σ_k (q_{k+1} − q_k)ᵀ (T_{2,k} + F_{2,k}) = κ_N − κ_0`` is exact.

        .. pydrake_system::

            name: VirtualProxy
            input_ports:
            - coupling_impedance
            - contacts
            output_ports:
            - state

        ``state`` is the discrete state, laid out by :class:`ProxyStateLayout`.
        """

        if NO_TIME_DERIVATIVES is not None:  # no continuous state (systems._common)
            DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

        def _construct(self, model, period, q0=None, v0=None, num_walls=0, converter=None):
            LeafSystem_[T].__init__(self, converter)
            if not period > 0:
                raise ConfigError(f"period={period!r} must be > 0")
            n = model.n
            self.n = n
            self.period = float(period)
            self._model = model
            self._q0 = np.zeros(n) if q0 is None else as_vector("proxy.q0", q0, n)
            self._v0 = np.zeros(n) if v0 is None else as_vector("proxy.v0", v0, n)
            self.num_walls = int(num_walls)
            lay = self.layout = ProxyStateLayout(n, self.num_walls)
            x0 = np.zeros(lay.size)
            x0[lay.q] = self._q0
            x0[lay.q_prev] = self._q0
            x0[lay.nu] = SpdSqrt(model.mass_matrix(self._q0)).R @ self._v0
            x0[lay.v_rep] = self._v0
            self._xd = self.DeclareDiscreteState(BasicVector_[T](x0))
            self.impedance_input = self.DeclareVectorInputPort(
                "coupling_impedance", impedance_size(n)
            )
            self.contacts_input = self.DeclareVectorInputPort(
                "contacts", self.num_walls * contact_row_size(n)
            )
            self.state_output = self.DeclareStateOutputPort("state", self._xd)
            self.DeclarePeriodicDiscreteUpdateEvent(
                period_sec=self.period, offset_sec=0.0, update=self._update
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self,
                other._model,
                other.period,
                other._q0,
                other._v0,
                other.num_walls,
                converter=converter,
            )

        @property
        def model(self):
            return self._model

        def kinetic_energy(self, x) -> float:
            """κ = ½ νᵀν of a state vector."""
            nu = np.asarray(x)[self.layout.nu]
            return 0.5 * float(nu @ nu)

        def _update(self, context, discrete_state):
            n, lay = self.n, self.layout
            x = context.get_discrete_state(self._xd).CopyToVector()
            imp = self.impedance_input.Eval(context)
            f0 = imp[:n]
            D = imp[n : n + n * n].reshape(n, n)
            K = imp[n + n * n :].reshape(n, n)
            walls = []
            if self.num_walls:
                rows = self.contacts_input.Eval(context).reshape(self.num_walls, n + 5)
                for r in rows:
                    if r[n + 3] > 0.5:
                        walls.append((r[:n], r[n], r[n + 1], r[n + 2], r[n + 4] > 0.5))
                    else:
                        walls.append(None)
            engaged = [w for w in walls if w is not None]
            res = npmi_step(self._model, self.period, x[lay.q], x[lay.nu], f0, D, K, engaged)
            lam = x[lay.lam] * 0.0
            it = iter(res["lam"])
            for j, w in enumerate(walls):
                if w is not None:
                    lam[j] = next(it)
            xn = np.concatenate(
                [
                    res["q_next"],
                    res["nu_next"],
                    x[lay.q],
                    res["w"],
                    res["tau"],
                    res["f_env"],
                    res["f_wall"],
                    lam,
                ]
            )
            discrete_state.get_mutable_vector(self._xd).SetFromVector(xn)

    return Impl


VirtualProxy = VirtualProxy_[None]
