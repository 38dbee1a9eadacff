"""The discrete-time virtual proxy, integrated with the passive non-iterative mechanical
integrator (NPMI; paper eqs 12-15, docs/model.md, Proxy)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from vtc_drake.errors import ConfigError
from vtc_drake.plan import as_vector
from vtc_drake.servo import kernels
from vtc_drake.servo.layouts import proxy_layout
from vtc_drake.systems.common import NO_TIME_DERIVATIVES, model_terms

__all__ = [
    "VirtualProxy",
    "VirtualProxy_",
    "impedance_size",
    "contact_row_size",
    "npmi_step",
    "walls_from_rows",
]


def impedance_size(n: int) -> int:
    """Size of the coupling-impedance vector ``[f0 (n), D (n·n), K (n·n)]``."""
    return n + 2 * n * n


def contact_row_size(n: int) -> int:
    """Size of one wall row ``[J (n), g0, K, B, engaged, onset]``."""
    return n + 5


def walls_from_rows(rows, n: int):
    """``(J, g0, K, B, engaged, onset)`` arrays from the rows of a ``contacts`` input."""
    m = len(rows)
    J = np.zeros((m, n)) if m == 0 else np.array([r[:n] for r in rows])
    g0 = np.array([r[n] for r in rows], dtype=J.dtype)
    Kw = np.array([r[n + 1] for r in rows], dtype=J.dtype)
    Bw = np.array([r[n + 2] for r in rows], dtype=J.dtype)
    engaged = np.array([r[n + 3] > 0.5 for r in rows], dtype=bool)
    onset = np.array([r[n + 4] > 0.5 for r in rows], dtype=bool)
    return J, g0, Kw, Bw, engaged, onset


def npmi_step(model, T, q, nu, f0, D, K, walls=()):
    """One NPMI step of ``model`` (:func:`vtc_drake.servo.equations.npmi`, in the scalar type of
    the inputs) with every wall of ``walls``, a sequence of ``(J, g0, K_w, B_w, onset)``,
    engaged. Returns a dict with q_next, nu_next, w, tau, f_env, f_wall, lam, v."""
    q = np.asarray(q)
    n = len(q)
    M, dM = model_terms(model, q)
    eq = kernels.impl(q, nu, f0, D, K, M)
    m = len(walls)
    dt = object if eq is not kernels.compiled else float
    J = np.zeros((m, n), dtype=dt)
    for j, w in enumerate(walls):
        J[j] = w[0]
    g0 = np.array([w[1] for w in walls], dtype=dt).reshape(m)
    Kw = np.array([w[2] for w in walls], dtype=dt).reshape(m)
    Bw = np.array([w[3] for w in walls], dtype=dt).reshape(m)
    onset = np.array([bool(w[4]) for w in walls], dtype=bool).reshape(m)
    cast = (lambda a: np.asarray(a, dtype=object)) if dt is object else (
        lambda a: np.asarray(a, dtype=float))
    out = eq.npmi(cast(M), cast(dM), float(T), cast(q), cast(nu), cast(f0), cast(D), cast(K),
                  J, g0, Kw, Bw, np.ones(m, dtype=bool), onset)
    keys = ("q_next", "nu_next", "w", "tau", "f_env", "f_wall", "lam")
    res = dict(zip(keys, out))
    res["v"] = eq.mv(eq.spd_sqrt(cast(M))[1], cast(nu))
    return res


@TemplateSystem.define("VirtualProxy_")
def VirtualProxy_(ScalarT):
    class Impl(LeafSystem_[ScalarT]):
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

        ``state`` is the discrete state, laid out by :func:`~vtc_drake.servo.layouts.proxy_layout`.
        """

        if NO_TIME_DERIVATIVES is not None:  # no continuous state (systems._common)
            DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

        def _construct(self, model, period, q0=None, v0=None, num_walls=0, converter=None):
            LeafSystem_[ScalarT].__init__(self, converter)
            if not period > 0:
                raise ConfigError(f"period={period!r} must be > 0")
            n = model.n
            self.n = n
            self.period = float(period)
            self._model = model
            self._q0 = np.zeros(n) if q0 is None else as_vector("proxy.q0", q0, n)
            self._v0 = np.zeros(n) if v0 is None else as_vector("proxy.v0", v0, n)
            self.num_walls = int(num_walls)
            lay = self.layout = proxy_layout(n, self.num_walls)
            x0 = np.zeros(lay.size)
            x0[lay.q] = self._q0
            x0[lay.q_prev] = self._q0
            M0 = model_terms(model, self._q0)[0]
            x0[lay.nu] = kernels.proxy_momentum(np.asarray(M0, float), self._v0)
            x0[lay.v_rep] = self._v0
            self._xd = self.DeclareDiscreteState(BasicVector_[ScalarT](x0))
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
            n, m, lay = self.n, self.num_walls, self.layout
            x = context.get_discrete_state(self._xd).CopyToVector()
            imp = self.impedance_input.Eval(context)
            f0 = imp[:n]
            D = imp[n : n + n * n].reshape(n, n)
            K = imp[n + n * n :].reshape(n, n)
            rows = self.contacts_input.Eval(context).reshape(m, n + 5)
            J, g0, Kw, Bw, engaged, onset = walls_from_rows(rows, n)
            q = x[lay.q]
            M, dM = model_terms(self._model, q)
            eq = kernels.impl(x, imp, M)
            q_next, nu_next, w, tau, f_env, f_wall, lam = eq.npmi(
                M, dM, self.period, q, x[lay.nu], f0, D, K, J, g0, Kw, Bw, engaged, onset)
            discrete_state.get_mutable_vector(self._xd).SetFromVector(
                np.concatenate([q_next, nu_next, q, w, tau, f_env, f_wall, lam]))

    return Impl


VirtualProxy = VirtualProxy_[None]
