"""Exact sampled-data linearisation of the haptic loop at an equilibrium (docs/analysis.md).

Drake's ``Linearize`` rejects diagrams that mix continuous and discrete state, so the
discrete-time model over one period ``T`` is built here from per-system Jacobians:

1. Every LeafSystem of the diagram (built with ``track_energy=False``, ``log=False``) is
   converted to AutoDiff (they are all scalar-convertible) and differentiated at the
   equilibrium with respect to its states and inputs: its outputs ``y = C x + D u``, its time
   derivatives ``ẋ_c = A x + B u`` and its periodic discrete update ``x_d⁺ = G x + H u``.
2. The diagram's connection map closes the algebraic part, ``u = W y + E w`` (``w`` the
   injected perturbations, cut connections removed), giving every input as a linear function of
   the states.
3. Drake's timing: at ``t_k`` every discrete update reads the *pre-tick* context; over
   ``(t_k, t_k+1)`` the continuous state flows with the discrete state at its post-update value
   and every input held (zero-order hold on ``w``). The flow is discretised exactly with
   ``scipy.linalg.expm`` of the augmented matrix.

Outputs are sampled *just after the tick*, ``y_k = y(x_c(t_k), x_d⁺_k, w_k)`` (so the held
device torque over ``[t_k, t_k+1)`` is ``y_k``, and the device velocity is ``q̇1(t_k)``).

Cross-checks: :func:`period_map_jacobian` differentiates the whole diagram's one-period map
with AutoDiff (discrete update, then fixed-step RK4 with many sub-steps on
``diagram.EvalTimeDerivatives``) — an independent route to the same ``A``; the tests also
compare the model's prediction with a nonlinear Drake simulation.
"""

from __future__ import annotations

import dataclasses as dc
import math
from typing import Sequence

import control as ct
import numpy as np
from pydrake.autodiffutils import AutoDiffXd, InitializeAutoDiff
from scipy.linalg import expm

from analysis.sampled_loop.equilibrium import (
    Equilibrium,
    LoopStateMap,
    group_offsets,
    periodic_update,
)
from vtc_drake.loop.diagram import build_diagram
from vtc_drake.plan import num_contact_rows
from vtc_drake.servo.layouts import proxy_layout

__all__ = [
    "INPUTS",
    "OUTPUTS",
    "LoopJacobians",
    "SampledDataModel",
    "linearize_loop",
    "lifted_port_model",
    "lifted_sub_steps",
    "period_map_jacobian",
    "inert_states",
    "reduce_inert",
    "nonlinear_response",
]

#: injectable perturbations: name -> (system, input port); additive on that port
INPUTS = {
    "human_torque": ("device", "human_torque"),
    "device_torque": ("device", "torque"),
    "device_position": ("coupling", "device_state"),  # the q part only
}

#: named outputs -> (system, output port, which entries: "q", "v", "all", or a proxy field)
OUTPUTS = {
    "device_velocity": ("device", "state", "v"),
    "device_position": ("device", "state", "q"),
    "device_torque": ("coupling", "device_torque", "all"),
    "applied_torque": ("device", "applied_torque", "all"),
    "proxy_position": ("proxy", "state", "q"),
    "human_torque": ("human", "human_torque", "all"),
    "human_torque_estimate": ("observer", "human_torque_estimate", "all"),
}


def _grad_rows(vals, nvar: int) -> np.ndarray:
    out = np.zeros((len(vals), nvar))
    for i, a in enumerate(vals):
        g = np.asarray(a.derivatives(), float).reshape(-1)
        if g.size:
            out[i, : g.size] = g
    return out


def _values(vals) -> np.ndarray:
    return np.array([a.value() for a in vals], float)


class LoopJacobians:
    """Per-system Jacobians of the built diagram at an equilibrium, and their assembly.

    Attributes
    ----------
    smap : LoopStateMap
        Global state layout (continuous first, then discrete groups).
    Cy, Dy : ndarray
        All outputs of all leaves, ``Y = Cy X + Dy U``.
    Fx, Fu : ndarray
        Continuous derivatives, ``Ẋ_c = Fx X + Fu U``.
    Gx, Gu : ndarray
        Discrete updates, ``X_d⁺ = Gx X + Gu U``.
    W : ndarray
        Connections, ``U = W Y`` (for the uncut diagram).
    """

    def __init__(self, equilibrium: Equilibrium):
        s = equilibrium.scenario
        self.scenario = s
        self.equilibrium = equilibrium
        self.T = s.period
        self.n = s.num_joints
        d = build_diagram(s, track_energy=False, log=False)
        self.diagram = d
        sm = self.smap = LoopStateMap(d, s)
        #: per discrete group, the fraction δ of the period at which it updates (0: the tick;
        #: a compute delay's hold: δ)
        self.offsets = group_offsets(d, sm, self.T)
        ctx = d.CreateDefaultContext()
        sm.set(ctx, equilibrium.x)
        nX = sm.size
        leaves = list(d.GetSystems())
        self.leaves = [L.get_name() for L in leaves]
        # global input / output offsets
        self.u_off: dict[tuple[str, str], slice] = {}
        self.y_off: dict[tuple[str, str], slice] = {}
        nu = ny = 0
        for L in leaves:
            for i in range(L.num_input_ports()):
                p = L.get_input_port(i)
                self.u_off[(L.get_name(), p.get_name())] = slice(nu, nu + p.size())
                nu += p.size()
            for i in range(L.num_output_ports()):
                p = L.get_output_port(i)
                self.y_off[(L.get_name(), p.get_name())] = slice(ny, ny + p.size())
                ny += p.size()
        self.nU, self.nY = nu, ny
        nc = sm.nc
        Cy, Dy = np.zeros((ny, nX)), np.zeros((ny, nu))
        Fx, Fu = np.zeros((nc, nX)), np.zeros((nc, nu))
        Gx, Gu = np.zeros((sm.nd, nX)), np.zeros((sm.nd, nu))
        self.u_eq = np.zeros(nu)
        self.y_eq = np.zeros(ny)
        for L in leaves:
            name = L.get_name()
            sc = d.GetSubsystemContext(L, ctx)
            kc = sc.num_continuous_states()
            ng = sc.num_discrete_state_groups()
            xs = [sc.get_continuous_state_vector().CopyToVector()] if kc else []
            xs += [sc.get_discrete_state(g).CopyToVector() for g in range(ng)]
            # a size-0 port may be left unconnected (proxy.contacts without walls)
            us = [L.get_input_port(i).Eval(sc) if L.get_input_port(i).size() else np.zeros(0)
                  for i in range(L.num_input_ports())]
            x_leaf = np.concatenate(xs) if xs else np.zeros(0)
            u_leaf = np.concatenate(us) if us else np.zeros(0)
            nvar = x_leaf.size + u_leaf.size
            var = InitializeAutoDiff(np.concatenate([x_leaf, u_leaf])).reshape(-1)
            La = L.ToAutoDiffXd()
            lc = La.CreateDefaultContext()
            lc.SetTime(AutoDiffXd(float(ctx.get_time())))
            off = 0
            if kc:
                lc.SetContinuousState(var[:kc])
                off = kc
            for g in range(ng):
                k = sc.get_discrete_state(g).size()
                lc.SetDiscreteState(g, var[off : off + k])
                off += k
            for i in range(L.num_input_ports()):
                k = L.get_input_port(i).size()
                La.get_input_port(i).FixValue(lc, var[off : off + k])
                self.u_eq[self.u_off[(name, L.get_input_port(i).get_name())]] = var_value(
                    var[off : off + k])
                off += k
            # columns of this leaf in the global X and U
            xcols = []
            if kc:
                xcols += list(range(*sm.slices[name].indices(nX)))
            gsl = [sl for (nm, sl) in sm.groups if nm == name]
            for sl in gsl:
                xcols += list(range(sl.start, sl.stop))
            ucols = []
            for i in range(L.num_input_ports()):
                sl = self.u_off[(name, L.get_input_port(i).get_name())]
                ucols += list(range(sl.start, sl.stop))
            nxl = len(xcols)

            def put(Mx, Mu, rows, J):
                Mx[np.ix_(rows, xcols)] = J[:, :nxl]
                Mu[np.ix_(rows, ucols)] = J[:, nxl:nvar]

            for i in range(La.num_output_ports()):
                p = La.get_output_port(i)
                sl = self.y_off[(name, p.get_name())]
                vals = np.asarray(p.Eval(lc)).reshape(-1)
                self.y_eq[sl] = _values(vals)
                put(Cy, Dy, list(range(sl.start, sl.stop)), _grad_rows(vals, nvar))
            if kc:
                vals = La.EvalTimeDerivatives(lc).CopyToVector()
                rows = list(range(*sm.slices[name].indices(nX)))
                put(Fx, Fu, rows, _grad_rows(vals, nvar))
            if ng:
                up = La.EvalUniquePeriodicDiscreteUpdate(lc)
                vals = np.concatenate([up.get_vector(g).CopyToVector() for g in range(ng)])
                rows = []
                for sl in gsl:
                    rows += [r - nc for r in range(sl.start, sl.stop)]
                put(Gx, Gu, rows, _grad_rows(vals, nvar))
        W = np.zeros((nu, ny))
        self.connections: dict[tuple[str, str], tuple[str, str]] = {}
        for (isys, iidx), (osys, oidx) in d.connection_map().items():
            ip = isys.get_input_port(int(iidx))
            op = osys.get_output_port(int(oidx))
            key = (isys.get_name(), ip.get_name())
            src = (osys.get_name(), op.get_name())
            self.connections[key] = src
            us, ys = self.u_off[key], self.y_off[src]
            W[us, ys] = np.eye(us.stop - us.start)
        self.Cy, self.Dy, self.Fx, self.Fu, self.Gx, self.Gu, self.W = Cy, Dy, Fx, Fu, Gx, Gu, W

    # -----------------------------------------------------------------------------------------
    def _inject(self, inputs: Sequence[str]) -> tuple[np.ndarray, list[str]]:
        n = self.n
        cols, names = [], []
        for nm in inputs:
            if nm not in INPUTS:
                raise ValueError(f"input {nm!r} must be one of {sorted(INPUTS)}")
            sl = self.u_off[INPUTS[nm]]
            for i in range(n):
                e = np.zeros(self.nU)
                e[sl.start + i] = 1.0
                cols.append(e)
                names.append(f"{nm}[{i}]")
        E = np.array(cols).T if cols else np.zeros((self.nU, 0))
        return E, names

    def _select(self, outputs: Sequence[str]) -> tuple[np.ndarray, list[str]]:
        n = self.n
        lay = proxy_layout(n, num_contact_rows(self.scenario))
        rows, names = [], []
        for nm in outputs:
            if nm == "coordination_error":
                a = self._select(["device_position"])[0]
                b = self._select(["proxy_position"])[0]
                rows += list(a - b)
                names += [f"{nm}[{i}]" for i in range(n)]
                continue
            if nm not in OUTPUTS:
                raise ValueError(f"output {nm!r} must be one of {sorted(OUTPUTS)} or "
                                 "'coordination_error'")
            sysn, port, part = OUTPUTS[nm]
            sl = self.y_off[(sysn, port)]
            if part == "q":
                idx = range(n) if sysn == "device" else range(lay.q.start, lay.q.stop)
            elif part == "v":
                idx = range(n, 2 * n)
            else:
                idx = range(sl.stop - sl.start)
            for k, i in enumerate(idx):
                r = np.zeros(self.nY)
                r[sl.start + i] = 1.0
                rows.append(r)
                names.append(f"{nm}[{k}]")
        return np.array(rows), names

    def signal_maps(self, E: np.ndarray, cuts: Sequence[tuple[str, str]] = ()):
        """``U = Px X + Pu w`` and ``Y = Yx X + Yu w`` with ``cuts`` (input ports) opened."""
        W = self.W.copy()
        for key in cuts:
            W[self.u_off[key], :] = 0.0
        M = np.eye(self.nY) - self.Dy @ W
        Yx = np.linalg.solve(M, self.Cy)
        Yu = np.linalg.solve(M, self.Dy @ E)
        Px = W @ Yx
        Pu = W @ Yu + E
        return Px, Pu, Yx, Yu

    def pieces(self, inputs: Sequence[str], cuts: Sequence[tuple[str, str]] = ()):
        """Tick and flow maps: ``(Tx, Tu, Ac, Acd, Au, Yx, Yu, E)``.

        tick: ``x_d⁺ = Tx X + Tu w``; flow: ``ẋ_c = Ac x_c + Acd x_d⁺ + Au w``.
        """
        E, _ = self._inject(inputs)
        Px, Pu, Yx, Yu = self.signal_maps(E, cuts)
        nc = self.smap.nc
        Tx = self.Gx + self.Gu @ Px
        Tu = self.Gu @ Pu
        Fx = self.Fx + self.Fu @ Px
        Au = self.Fu @ Pu
        return Tx, Tu, Fx[:, :nc], Fx[:, nc:], Au, Yx, Yu

    @staticmethod
    def zoh(Ac, Acd, Au, h):
        """Exact ``x_c(h) = Φ x_c + Γd x_d + Γu w`` for held ``x_d, w``.

        ``Φ = e^{Ac h}`` and ``Γ = Ψ [Acd, Au]`` with ``Ψ = ∫_0^h e^{Ac s} ds``, both from one
        exponential of the ``2 nc`` block matrix ``[[Ac, I], [0, 0]] h`` (the held inputs enter
        only through ``Ψ``, so their number does not grow the exponential).
        """
        nc = Ac.shape[0]
        Z = np.zeros((2 * nc, 2 * nc))
        Z[:nc, :nc] = Ac
        Z[:nc, nc:] = np.eye(nc)
        E = expm(Z * h)
        Phi, Psi = E[:nc, :nc], E[:nc, nc:]
        return Phi, Psi @ Acd, Psi @ Au


def var_value(v) -> np.ndarray:
    return np.array([a.value() for a in v], float)


@dc.dataclass
class SampledDataModel:
    """The discrete model and where it came from."""

    sys: ct.StateSpace
    jacobians: LoopJacobians
    inputs: tuple
    outputs: tuple
    cuts: tuple


def _cuts(include_human: bool, break_at: str | None) -> list[tuple[str, str]]:
    cuts = []
    if not include_human:
        cuts.append(("device", "human_torque"))
    if break_at is not None:
        if break_at not in INPUTS:
            raise ValueError(f"break_at={break_at!r} must be one of {sorted(INPUTS)}")
        cuts.append(INPUTS[break_at])
    return cuts


def linearize_loop(
    scenario,
    equilibrium: Equilibrium,
    *,
    inputs: Sequence[str] = ("human_torque",),
    outputs: Sequence[str] = ("device_velocity",),
    include_human: bool = True,
    break_at: str | None = None,
    extra_cuts: Sequence[tuple[str, str]] = (),
    jacobians: LoopJacobians | None = None,
    return_model: bool = False,
):
    """Exact discrete-time linear model of the sampled-data loop over one period.

    Parameters
    ----------
    scenario : Scenario
        Kept for the signature; the model is of ``equilibrium.scenario`` (the constant-human
        copy of ``scenario``), which must share its structure.
    equilibrium : Equilibrium
        From :func:`analysis.sampled_loop.equilibrium.find_equilibrium`.
    inputs : sequence of str
        Additive perturbations (zero-order held over the period), from :data:`INPUTS`:
        ``human_torque`` (on the device's human-torque input), ``device_torque`` (on the
        device's motor-torque input), ``device_position`` (on the coupling's device-position
        reading; for environment models).
    outputs : sequence of str
        From :data:`OUTPUTS` or ``coordination_error``; sampled just after the tick.
    include_human : bool
        Keep the impedance human in the loop (False: its torque on the device is cut, the
        device then sees only the injected ``human_torque``).
    break_at : str, optional
        Also cut the connection into that input (e.g. ``"device_torque"`` to break the loop at
        the device's torque input; inject the same name to drive it).
    extra_cuts : sequence of (system, input port)
        More connections to open (e.g. ``("coupling", "human_force")`` freezes the observer's
        estimate for the coupling).

    Returns
    -------
    control.StateSpace
        ``dt = T``, with named inputs, outputs and states (state names from
        :class:`~analysis.sampled_loop.equilibrium.LoopStateMap`). With ``return_model``, a
        :class:`SampledDataModel`.
    """
    J = jacobians or LoopJacobians(equilibrium)
    cuts = _cuts(include_human, break_at) + list(extra_cuts)
    A, B, C, D = _period_abcd(J, inputs, outputs, cuts)
    _, in_names = J._inject(inputs)
    _, out_names = J._select(outputs)
    sys = ct.ss(A, B, C, D, J.T, inputs=in_names, outputs=out_names,
                states=[nm.replace(".", "_") for nm in J.smap.names], name="haptic_loop")
    if return_model:
        return SampledDataModel(sys, J, tuple(inputs), tuple(outputs), tuple(cuts))
    return sys


def _update_rows(J: LoopJacobians, delta: float | None) -> np.ndarray:
    """The discrete rows (0-based in ``x_d``) of the groups updating at ``δ`` (None: at the
    tick, δ = 0)."""
    rows = []
    for g, (_, sl) in enumerate(J.smap.groups):
        at = J.offsets[g]
        if (delta is None and at == 0.0) or (delta is not None and at == delta):
            rows += list(range(sl.start - J.smap.nc, sl.stop - J.smap.nc))
    return np.array(rows, dtype=int)


def update_maps(J: LoopJacobians, Tx, Tu, delta: float | None):
    """``X → X⁺`` at one update instant: ``(S, R)`` with ``X⁺ = S X + R w``, the groups updating
    then (at the tick, ``delta`` None, or at ``t_k + δT``) set by the tick maps ``Tx, Tu``,
    every other state held."""
    nc, nd = J.smap.nc, J.smap.nd
    nX = nc + nd
    rows = _update_rows(J, delta)
    S = np.eye(nX)
    R = np.zeros((nX, Tu.shape[1]))
    S[nc + rows] = Tx[rows]
    R[nc + rows] = Tu[rows]
    return S, R


def _flow(J: LoopJacobians, Ac, Acd, Au, h: float, m: int):
    """The flow over ``h`` with the discrete state and ``w`` held: ``X → Fl X + Flu w``."""
    nc, nd = J.smap.nc, J.smap.nd
    Phi, Gd, Gu = J.zoh(Ac, Acd, Au, h)
    Fl = np.block([[Phi, Gd], [np.zeros((nd, nc)), np.eye(nd)]])
    Flu = np.vstack([Gu, np.zeros((nd, m))])
    return Fl, Flu


def period_pieces(J: LoopJacobians, Tx, Tu, Ac, Acd, Au, h_total: float | None = None):
    """The period as its instants: ``[(kind, M, Mu)]`` with ``kind`` "update" or "flow", each
    ``X → M X + Mu w``: the tick, then the flow to each later update instant (a compute delay's
    ``t_k + δT``), that update, and the flow to the period's end."""
    T = J.T if h_total is None else h_total
    m = Tu.shape[1]
    out = [("update", *update_maps(J, Tx, Tu, None))]
    t = 0.0
    for delta in sorted(set(float(d) for d in J.offsets if d > 0.0)):
        out.append(("flow", *_flow(J, Ac, Acd, Au, delta * J.T - t, m)))
        out.append(("update", *update_maps(J, Tx, Tu, delta)))
        t = delta * J.T
    out.append(("flow", *_flow(J, Ac, Acd, Au, T - t, m)))
    return out


def _period_abcd(J: LoopJacobians, inputs, outputs, cuts):
    Tx, Tu, Ac, Acd, Au, Yx, Yu = J.pieces(inputs, cuts)
    nX = J.smap.nc + J.smap.nd
    steps = period_pieces(J, Tx, Tu, Ac, Acd, Au)
    S, R = steps[0][1], steps[0][2]  # just after the tick: where the outputs are sampled
    A, B = np.eye(nX), np.zeros((nX, Tu.shape[1]))
    for _, M, Mu in steps:
        A, B = M @ A, M @ B + Mu
    Sel, _ = J._select(outputs)
    C = Sel @ Yx @ S
    D = Sel @ (Yx @ R + Yu)
    assert A.shape == (nX, nX)
    return A, B, C, D


def lifted_sub_steps(scenario, N: int) -> int:
    """The smallest number of sub-steps ``>= N`` whose ends include the compute delay's
    ``t_k + δT`` (``device.actuator.compute_delay``; ``N`` itself without one), for
    :func:`lifted_port_model`. Raises ``ValueError`` when δ is not a fraction with a
    denominator up to 64."""
    from fractions import Fraction

    delta = float(scenario.device.actuator.compute_delay)
    if delta == 0.0:
        return int(N)
    f = Fraction(delta).limit_denominator(64)
    if abs(float(f) - delta) > 1e-12:
        raise ValueError(f"device.actuator.compute_delay={delta!r} is not a fraction p/q with "
                         "q <= 64: the lifted model's sub-steps cannot end at t_k + δT")
    q = f.denominator
    return int(q * math.ceil(N / q))


def lifted_port_model(
    equilibrium: Equilibrium,
    N: int,
    *,
    include_human: bool = False,
    jacobians: LoopJacobians | None = None,
    extra_cuts: Sequence[tuple[str, str]] = (),
) -> ct.StateSpace:
    """Fast-sampled (lifted) model of the human's port: torque in, device velocity out.

    The period is split into ``N`` sub-steps of ``h = T/N``; the human torque is held on each
    sub-step (``w_0 .. w_{N-1}``, each n-vector) and the output of sub-step ``i`` is the mean
    device velocity over it, ``y_i = (q(t_k + (i+1)h) − q(t_k + ih))/h``, so that
    ``h Σ_i w_iᵀ y_i = ∫ F_hᵀ q̇ dt`` exactly. The discrete updates at ``t_k`` see ``w_0``.
    Returns the lifted LTI system (``dt = T``, ``N n`` inputs and outputs).
    """
    J = jacobians or LoopJacobians(equilibrium)
    N = int(N)
    if N < 1:
        raise ValueError(f"N={N!r} must be >= 1")
    n = J.n
    cuts = _cuts(include_human, None) + list(extra_cuts)
    Tx, Tu, Ac, Acd, Au, Yx, Yu = J.pieces(["human_torque"], cuts)
    nc, nd = J.smap.nc, J.smap.nd
    h = J.T / N
    Fl, Flu = _flow(J, Ac, Acd, Au, h, n)
    # a later update instant (a compute delay's t_k + δT) must fall on a sub-step's end
    later = {}
    for delta in sorted(set(float(d) for d in J.offsets if d > 0.0)):
        i = delta * N
        if abs(i - round(i)) > 1e-9:
            raise ValueError(f"the lifted model's N={N} sub-steps do not end at the compute "
                             f"delay's t_k + {delta!r} T: choose N with δN whole")
        later[int(round(i))] = update_maps(J, Tx, Tu, delta)
    Sq = np.zeros((n, nc + nd))
    for i in range(n):
        Sq[i, J.smap.index(f"device.q{i}")] = 1.0
    nX = nc + nd
    # z0 = S x + R w0
    S, R = update_maps(J, Tx, Tu, None)
    zx = S.copy()
    zw = np.zeros((nX, N * n))
    zw[:, :n] = R
    C = np.zeros((N * n, nX))
    D = np.zeros((N * n, N * n))
    for i in range(N):
        if i in later:  # the update at the start of sub-step i (held input w_i)
            Su, Ru = later[i]
            zx = Su @ zx
            zw = Su @ zw
            zw[:, i * n : (i + 1) * n] += Ru
        nx_ = Fl @ zx
        nw_ = Fl @ zw
        nw_[:, i * n : (i + 1) * n] += Flu
        C[i * n : (i + 1) * n] = Sq @ (nx_ - zx) / h
        D[i * n : (i + 1) * n] = Sq @ (nw_ - zw) / h
        zx, zw = nx_, nw_
    return ct.ss(zx, zw, C, D, J.T)


# ---------------------------------------------------------------------------------------------
# independent cross-check: AutoDiff of the whole diagram's one-period map


def period_map_jacobian(equilibrium: Equilibrium, *, substeps: int = 40) -> np.ndarray:
    """``∂x_{k+1}/∂x_k`` of the whole diagram's one-period map by AutoDiff (states only).

    One period: the tick's discrete updates from the pre-tick context (each leaf's unique
    periodic update), then the continuous state integrated with fixed-step RK4 (``substeps``
    steps a period) on ``EvalTimeDerivatives`` with the discrete state held at its new value,
    to each later update instant (a compute delay's ``t_k + δT``: its update, then on) and
    the period's end. Independent of :class:`LoopJacobians` (no per-system pieces,
    no connection algebra, no expm).
    """
    s = equilibrium.scenario
    d = build_diagram(s, track_energy=False, log=False)
    sm = LoopStateMap(d, s)
    offsets = group_offsets(d, sm, s.period)
    ad = d.ToAutoDiffXd()
    ctx = ad.CreateDefaultContext()
    x = InitializeAutoDiff(np.asarray(equilibrium.x, float)).reshape(-1)
    sm.set(ctx, x)
    instants = [0.0] + sorted(set(float(o) for o in offsets if o > 0.0)) + [1.0]
    xc = x[: sm.nc]
    for a, b in zip(instants[:-1], instants[1:]):
        ctx.SetContinuousState(xc)
        groups = [g for g, o in enumerate(offsets) if o == a]
        sm.set_discrete(ctx, periodic_update(ad, ctx, sm, groups))
        xc = _rk4(ad, ctx, xc, (b - a) * s.period, max(1, int(round(substeps * (b - a)))))
    xn = np.concatenate([xc, sm.get(ctx)[sm.nc :]])
    return _grad_rows(xn, sm.size)


def _rk4(ad, ctx, xc, span: float, steps: int):
    """Fixed-step RK4 of the continuous state over ``span`` with the discrete state held."""
    h = span / steps

    def f(z):
        ctx.SetContinuousState(z)
        return ad.EvalTimeDerivatives(ctx).CopyToVector()

    for _ in range(steps):
        k1 = f(xc)
        k2 = f(xc + 0.5 * h * k1)
        k3 = f(xc + 0.5 * h * k2)
        k4 = f(xc + h * k3)
        xc = xc + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return xc


# ---------------------------------------------------------------------------------------------
# model hygiene and the nonlinear check


def inert_states(sys: ct.StateSpace, *, tol: float = 1e-13) -> list[int]:
    """Indices of states that influence no other state and no output (dead ends).

    Found iteratively: a state whose column of ``A`` (off its diagonal entry) and of ``C`` is
    zero, once the dead ends found so far are removed. Examples here: the proxy's logged
    torques and normal forces, the walls' engaged flags, and the walls' latched pulse value
    (an eigenvalue exactly 1 that no signal ever reads while the pulse counter is zero).
    Removing them changes no input-output map and no other state's evolution.
    """
    A, C = np.asarray(sys.A), np.asarray(sys.C)
    keep = list(range(A.shape[0]))
    removed: list[int] = []
    scale = max(1.0, float(np.max(np.abs(A))) if A.size else 1.0)
    changed = True
    while changed:
        changed = False
        for j in list(keep):
            others = [i for i in keep if i != j]
            if (np.all(np.abs(A[others, j]) <= tol * scale)
                    and np.all(np.abs(C[:, j]) <= tol * scale)):
                keep.remove(j)
                removed.append(j)
                changed = True
    return sorted(removed)


def reduce_inert(sys: ct.StateSpace) -> tuple[ct.StateSpace, dict]:
    """``sys`` without its :func:`inert_states`; ``info`` names them and their own poles."""
    rem = inert_states(sys)
    keep = [i for i in range(sys.nstates) if i not in rem]
    A, B, C, D = (np.asarray(m) for m in (sys.A, sys.B, sys.C, sys.D))
    names = list(sys.state_labels)
    red = ct.ss(A[np.ix_(keep, keep)], B[keep], C[:, keep], D, sys.dt,
                inputs=list(sys.input_labels), outputs=list(sys.output_labels),
                states=[names[i] for i in keep], name=sys.name)
    Ar = A[np.ix_(rem, rem)]
    info = {
        "removed": [names[i] for i in rem],
        "removed_poles": np.linalg.eigvals(Ar).tolist() if rem else [],
    }
    return red, info


def nonlinear_response(
    equilibrium: Equilibrium,
    *,
    dx: np.ndarray | None = None,
    dpush: Sequence[float] | None = None,
    ticks: int = 200,
    accuracy: float = 1e-9,
) -> np.ndarray:
    """States ``x_k − x_eq`` (pre-tick, k = 0..ticks) of the *nonlinear* Drake simulation.

    Starts at ``x_eq + dx``; with ``dpush`` (only for a push equilibrium) the human's constant
    torque steps by ``dpush`` at t = 0 (a human-torque step input).
    """
    from pydrake.systems.analysis import Simulator

    from analysis.sampled_loop.equilibrium import constant_human_scenario

    s = equilibrium.scenario
    if dpush is not None:
        if equilibrium.push is None:
            raise ValueError("dpush needs an equilibrium found with push=...")
        s = constant_human_scenario(s, push=equilibrium.push + np.asarray(dpush, float))
    d = build_diagram(s, track_energy=False, log=False)
    sm = LoopStateMap(d, s)
    sim = Simulator(d)
    ctx = sim.get_mutable_context()
    x0 = np.asarray(equilibrium.x, float) + (0.0 if dx is None else np.asarray(dx, float))
    sm.set(ctx, x0)
    integ = sim.get_mutable_integrator()
    integ.set_target_accuracy(accuracy)
    integ.set_maximum_step_size(s.period)
    sim.Initialize()
    out = [x0 - equilibrium.x]
    T = s.period
    for k in range(1, ticks + 1):
        sim.AdvanceTo(k * T)
        out.append(sm.get(ctx) - equilibrium.x)
    return np.array(out)
