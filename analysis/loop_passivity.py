"""Passivity and stability of the linearised sampled-data haptic loop.

Built on :mod:`analysis.linearize` (exact one-period models at an equilibrium) and the generic
tools of :mod:`analysis.passivity` and :mod:`analysis.stability`:

* :func:`environment_tf` — the sampled environment ``τ_k = −H(z) y_k`` the device sees through
  the coupling (device position samples to minus the commanded torque), for
  :func:`~analysis.passivity.min_device_damping` (Colgate). The pd coupling fits this form only
  with its human-force estimate frozen (the observer cut out).
* :func:`port_passivity_index` — passivity at the human's port (torque in, device velocity
  out) of the whole loop, observer and feedforward included, from the fast-sampled (lifted)
  model of :func:`~analysis.linearize.lifted_port_model` and the discrete KYP LMI with supply
  rate ``F_hᵀ q̇ + ν q̇ᵀ q̇``: the *passivity index* ``ν*`` is the smallest extra device damping
  (``ν I`` added to ``b_d``) that makes the port passive (``ν* ≤ 0``: passive, with excess
  ``−ν*``).
* :func:`loop_stability` — spectral radius, Lyapunov certificate, per-joint loop margins at the
  device's torque input (gain/phase/delay, disk margin by LMI and sweep).
* :func:`robust_stability` — a sampled grid of device-inertia-estimate errors and human
  impedances, with a common Lyapunov matrix over the vertices (sampled, not a proof for the
  continuum between them).
* :func:`human_stiffness_boundary` — bisection on ``K_h`` with the spectral radius, and the
  critical eigenvalue's frequency.
"""

from __future__ import annotations

import copy
import dataclasses as dc
import time
from typing import Any, Sequence

import control as ct
import cvxpy as cp
import numpy as np
from scipy.linalg import matrix_balance

from analysis.equilibrium import (
    Equilibrium,
    LoopStateMap,
    equilibrium_residual,
    find_equilibrium,
)
from analysis.lmi import LmiResult, controllable_part, min_eig, solve
from analysis.linearize import LoopJacobians, lifted_port_model, linearize_loop
from analysis.passivity import min_device_damping
from analysis.stability import (
    common_lyapunov,
    disk_margin,
    loop_margins,
    lyapunov_certificate,
    spectral_radius,
)
from vtc_drake.diagram import build_diagram
from vtc_drake.params import Scenario

__all__ = [
    "minimal_realization",
    "environment_tf",
    "PortPassivity",
    "port_passivity_index",
    "colgate_index",
    "LoopStability",
    "loop_stability",
    "RobustStability",
    "robust_stability",
    "StiffnessBoundary",
    "human_stiffness_boundary",
    "critical_mode",
]


# ---------------------------------------------------------------------------------------------
# realisations


def structural_io_part(sys: ct.StateSpace) -> ct.StateSpace:
    """Keep the states structurally reachable from the inputs and reaching the outputs.

    Graph closure on the sparsity of ``A``, ``B``, ``C`` (exact zeros from the Jacobians): the
    dropped states cannot influence the input-output map, whatever their own dynamics.
    """
    A, B, C, D = (np.array(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
    nz = np.abs(A) > 0
    obs = set(np.nonzero(np.any(np.abs(C) > 0, axis=0))[0])
    grow = True
    while grow:
        new = {j for j in range(A.shape[0]) if any(nz[i, j] for i in obs)} - obs
        obs |= new
        grow = bool(new)
    ctr = set(np.nonzero(np.any(np.abs(B) > 0, axis=1))[0])
    grow = True
    while grow:
        new = {i for i in range(A.shape[0]) if any(nz[i, j] for j in ctr)} - ctr
        ctr |= new
        grow = bool(new)
    keep = sorted(obs & ctr)
    labels = list(getattr(sys, "state_labels", [])) or [f"x{i}" for i in range(A.shape[0])]
    return ct.ss(A[np.ix_(keep, keep)], B[keep], C[:, keep], D, sys.dt,
                 states=[labels[i] for i in keep])


def minimal_realization(sys: ct.StateSpace, tol: float = 1e-9) -> ct.StateSpace:
    """Balanced, controllable and observable part of a discrete ``sys`` (same transfer)."""
    sys = structural_io_part(sys)
    A, B, C, D = (np.array(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
    if A.size == 0:
        return ct.ss(A, B, C, D, sys.dt)
    _, (sc, perm) = matrix_balance(A, permute=False, separate=True)
    A = A * (1.0 / sc)[:, None] * sc[None, :]
    B = B / sc[:, None]
    C = C * sc[None, :]
    A, B, C = controllable_part(A, B, C, tol)
    if A.size:
        At, Ct, Bt = controllable_part(A.T, C.T, B.T, tol)
        A, B, C = At.T, Bt.T, Ct.T
    return ct.ss(A, B, C, D, sys.dt)


# ---------------------------------------------------------------------------------------------
# Colgate's environment


def environment_tf(equilibrium: Equilibrium, *, jacobians: LoopJacobians | None = None
                   ) -> ct.StateSpace:
    """``H(z)`` with ``τ_k = −H(z) y_k``: device position samples to minus the held command.

    The coupling's reading of the device position is cut and driven by ``y_k``; its reading of
    the human force (pd) is cut too, i.e. the estimate is frozen at its equilibrium value. The
    device and the observer drop out; what is left is coupling + proxy + walls, minimal.
    """
    sys = linearize_loop(
        equilibrium.scenario, equilibrium, inputs=("device_position",),
        outputs=("device_torque",), include_human=False, break_at="device_position",
        extra_cuts=[("coupling", "human_force")], jacobians=jacobians,
    )
    H = -minimal_realization(sys)
    return H


def colgate_index(H: ct.StateSpace, b_d: Sequence[float], **kw) -> Any:
    """Smallest extra scalar damping ``ν`` with ``b_d + ν I`` passive for ``H`` (Colgate).

    ``He{(1 − e^{−jθ})((B_d + ν I) − (T/2) H)} ⪰ 0`` is Colgate's condition for
    ``H' = H − (2/T) B_d`` with device damping ``ν``: returns
    ``min_device_damping(H', ...)`` (its ``b_min`` is ``ν``, negative when ``b_d`` has excess).
    """
    T = H.dt
    Bd = np.diag(np.asarray(b_d, float))
    Hp = ct.ss(H.A, H.B, H.C, np.asarray(H.D) - (2.0 / T) * Bd, T)
    return min_device_damping(Hp, **kw)


# ---------------------------------------------------------------------------------------------
# passivity at the human's port, lifted


@dc.dataclass
class PortPassivity:
    """Passivity index of the human's port from the lifted model with ``N`` sub-steps.

    ``index`` (N m s/rad): smallest extra device damping ``ν`` for which
    ``∫ F_hᵀ q̇ dt + ν ∫ q̇ᵀ q̇ dt ≥ −β`` (storage ``xᵀ P x``, ``P ⪰ 0``). ``passive`` iff the LMI
    solved, verified, and ``index <= 0`` (to ``tol``).
    """

    N: int
    index: float
    passive: bool
    status: str
    verified: bool
    order: int
    lmi: LmiResult | None
    solve_time: float
    index_sweep: float = float("nan")
    omega_worst: float = float("nan")
    method: str = "sweep"


def _dissipativity_lmi(A, B, C, D, solvers=("CLARABEL", "SCS")) -> LmiResult:
    """min ν s.t. ∃ P ⪰ 0: [AᵀPA−P, AᵀPB; BᵀPA, BᵀPB] ⪯ ½[0 Cᵀ; C D+Dᵀ] + ν [C D]ᵀ[C D]."""
    n, m = B.shape
    # normalise the output so that ν is in units of the original
    P = cp.Variable((n, n), symmetric=True, name="P")
    nu = cp.Variable(name="nu")
    CD = np.hstack([C, D])
    G = CD.T @ CD
    S = 0.5 * np.block([[np.zeros((n, n)), C.T], [C, D + D.T]])
    AB = np.hstack([A, B])
    E = np.vstack([np.eye(n), np.zeros((m, n))])  # picks x
    lhs = AB.T @ P @ AB - E @ P @ E.T
    F = S + nu * G - lhs
    F = 0.5 * (F + F.T)
    sc = max(float(np.max(np.abs(S))), 1e-300)
    prob = cp.Problem(cp.Minimize(nu), [P >> 0, F / sc >> 0])
    out = solve(prob, solvers)
    res = LmiResult.from_outcome(out, order=n)
    if out.status in ("optimal", "optimal_inaccurate") and P.value is not None:
        Pv = 0.5 * (P.value + P.value.T)
        nv = float(nu.value)
        Fv = S + nv * G - (AB.T @ Pv @ AB - E @ Pv @ E.T)
        tol = 1e-7 * max(1.0, float(np.max(np.abs(Fv))))
        res.value = nv
        res.certificate = {"P": Pv}
        res.margin = min(min_eig(Fv) / sc, min_eig(Pv))
        res.verified = bool(min_eig(Fv) >= -tol * sc * 10 and min_eig(Pv) >= -1e-6 * max(
            1.0, float(np.max(np.abs(Pv)))))
    elif out.status == "infeasible":
        res.value = float("inf")
    return res


def lifted_index_sweep(R: ct.StateSpace, n_freq: int = 400) -> tuple[float, float]:
    """``sup_θ min{ν : He G(e^{jθ}) + ν G^H G ⪰ 0}`` of a stable lifted ``G`` (and its θ/T).

    The frequency-domain form of the same dissipativity (supply ``wᵀy + ν yᵀy``) as the LMI.
    With ``G`` invertible (the lifted feedthrough is) it is ``λmax(−He G⁻¹)``: the extra
    damping that makes the lifted impedance positive real.
    """
    from analysis.lmi import ss_freqresp

    A, B, C, D = (np.asarray(m, float) for m in (R.A, R.B, R.C, R.D))
    # θ = 0 excluded: with a contact the DC admittance is singular (the impedance infinite)
    th = np.unique(np.concatenate([np.linspace(0.0, np.pi, n_freq)[1:],
                                   np.logspace(-4, np.log10(np.pi), n_freq // 2)]))
    G = ss_freqresp(A, B, C, D, np.exp(1j * th))
    # He G + ν GᴴG ⪰ 0  <=>  He(G⁻¹) + ν I ⪰ 0  (congruence by G⁻¹): ν ≥ λmax(−He Z), Z = G⁻¹
    best, arg = -np.inf, 0.0
    for k in range(th.size):
        Z = np.linalg.inv(G[k])
        lam = np.linalg.eigvalsh(-0.5 * (Z + Z.conj().T))[-1]
        if lam > best:
            best, arg = float(lam), float(th[k])
    return best, arg / R.dt


def port_passivity_index(
    equilibrium: Equilibrium,
    N: int = 16,
    *,
    jacobians: LoopJacobians | None = None,
    solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
    tol: float = 1e-7,
    method: str = "sweep",
    n_freq: int = 400,
) -> PortPassivity:
    """Passivity index of the human's port (force in, device velocity out), ``N`` sub-steps.

    The lifted model (:func:`~analysis.linearize.lifted_port_model`, human cut out of the
    loop) is reduced to its minimal part, and the discrete KYP LMI of the supply rate
    ``h Σ (w_iᵀ y_i + ν y_iᵀ y_i)`` is solved for the smallest ``ν``. As ``N → ∞`` the supply
    tends to ``∫ F_hᵀ q̇ + ν q̇ᵀ q̇ dt`` and ``ν*`` to the extra damping needed (for vc it tends
    to :func:`colgate_index` of :func:`environment_tf`).
    """
    t0 = time.perf_counter()
    J = jacobians or LoopJacobians(equilibrium)
    L = lifted_port_model(equilibrium, N, jacobians=J)
    R = minimal_realization(L)
    A, B, C, D = (np.asarray(m, float) for m in (R.A, R.B, R.C, R.D))
    if A.shape[0] == 0:
        A, B, C = np.zeros((1, 1)), np.zeros((1, B.shape[1])), np.zeros((C.shape[0], 1))
    if method not in ("sweep", "lmi", "both"):
        raise ValueError(f"method={method!r} must be 'sweep', 'lmi' or 'both'")
    nu_s, om = (lifted_index_sweep(ct.ss(A, B, C, D, R.dt), n_freq) if method != "lmi"
                else (float("nan"), float("nan")))
    lmi = _dissipativity_lmi(A, B, C, D, solvers) if method != "sweep" else None
    if lmi is not None:
        ok = lmi.status in ("optimal", "optimal_inaccurate") and lmi.verified
        if method == "both":  # the LMI value must also agree with the sweep's
            ok = ok and abs(lmi.value - nu_s) <= 1e-2 * max(abs(nu_s), 1e-6)
        index, status, verified = float(lmi.value), lmi.status, bool(ok)
    else:
        index, status, verified = nu_s, "sweep", bool(np.isfinite(nu_s))
    return PortPassivity(
        N=int(N), index=index, passive=bool(verified and index <= tol),
        status=status, verified=verified, order=int(A.shape[0]), lmi=lmi,
        solve_time=time.perf_counter() - t0, index_sweep=nu_s, omega_worst=om, method=method,
    )


# ---------------------------------------------------------------------------------------------
# stability


def _closed_loop(equilibrium, jacobians=None) -> ct.StateSpace:
    """The autonomous loop (human included), minimal w.r.t. the physical outputs."""
    sys = linearize_loop(
        equilibrium.scenario, equilibrium, inputs=("human_torque",),
        outputs=("device_position", "device_velocity", "proxy_position", "human_torque_estimate"),
        include_human=True, jacobians=jacobians,
    )
    return sys


def critical_mode(A: np.ndarray, T: float) -> dict:
    """The largest-modulus eigenvalue: modulus, angle, frequency (rad/s), rate (1/s)."""
    lam = np.linalg.eigvals(A)
    i = int(np.argmax(np.abs(lam) + 1e-12 * np.abs(np.angle(lam))))
    z = lam[i]
    return {
        "eigenvalue": [float(z.real), float(z.imag)],
        "modulus": float(abs(z)),
        "frequency_rad_s": float(abs(np.angle(z)) / T),
        "rate_per_s": float(np.log(abs(z)) / T) if abs(z) > 0 else float("-inf"),
    }


@dc.dataclass
class LoopStability:
    spectral_radius: float
    stable: bool
    critical: dict
    lyapunov: LmiResult
    margins: list[dict]
    eigenvalues: np.ndarray
    order: int


def loop_stability(
    equilibrium: Equilibrium, *, jacobians: LoopJacobians | None = None,
    disk_method: str = "both",
    solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
) -> LoopStability:
    """Spectral radius, Lyapunov certificate and per-joint margins at the device torque input.

    The loop is broken at one joint's motor-torque input at a time (the other joints closed):
    ``L_j = −(∂ τ_cmd,j / ∂ u_j)`` with negative-feedback convention, then
    :func:`~analysis.stability.loop_margins` and :func:`~analysis.stability.disk_margin`.
    The Lyapunov LMI is solved on the minimal realisation of the closed loop (the spectral
    radius is from the full model minus inert states and agrees with it).
    """
    J = jacobians or LoopJacobians(equilibrium)
    full = _closed_loop(equilibrium, J)
    cl = minimal_realization(full)
    A = np.asarray(cl.A, float)
    rho = spectral_radius(A)
    lyap = lyapunov_certificate(A, solvers=solvers)
    n = J.n
    margins = []
    for j in range(n):
        Lsys = _broken_loop(J, j)
        Lr = minimal_realization(Lsys)
        try:
            lm = loop_margins(Lr)
            lmd = dc.asdict(lm)
        except Exception as exc:  # noqa: BLE001 - python-control raises various errors
            lmd = {"error": str(exc)}
        try:
            dm = disk_margin(Lr, method=disk_method, solvers=solvers)
            dmd = {k: v for k, v in dc.asdict(dm).items() if k != "lmi"}
            dmd["lmi_status"] = None if dm.lmi is None else dm.lmi.status
        except Exception as exc:  # noqa: BLE001
            dmd = {"error": str(exc)}
        margins.append({"joint": j, "loop": lmd, "disk": dmd, "order": int(Lr.nstates)})
    return LoopStability(
        spectral_radius=rho, stable=bool(rho < 1.0), critical=critical_mode(A, J.T),
        lyapunov=lyap, margins=margins, eigenvalues=np.linalg.eigvals(A), order=A.shape[0],
    )


def _broken_loop(J: LoopJacobians, j: int) -> ct.StateSpace:
    """SISO ``L_j(z)`` at joint ``j``'s device torque input (negative-feedback convention)."""
    sl = J.u_off[("device", "torque")]
    E = np.zeros((J.nU, 1))
    E[sl.start + j, 0] = 1.0
    W = J.W.copy()
    W[sl.start + j, :] = 0.0
    M = np.eye(J.nY) - J.Dy @ W
    Yx = np.linalg.solve(M, J.Cy)
    Yu = np.linalg.solve(M, J.Dy @ E)
    Px, Pu = W @ Yx, W @ Yu + E
    nc, nd = J.smap.nc, J.smap.nd
    Tx, Tu = J.Gx + J.Gu @ Px, J.Gu @ Pu
    Fx, Au = J.Fx + J.Fu @ Px, J.Fu @ Pu
    Phi, Gd, Gu = J.zoh(Fx[:, :nc], Fx[:, nc:], Au, J.T)
    S = np.vstack([np.hstack([np.eye(nc), np.zeros((nc, nd))]), Tx])
    R = np.vstack([np.zeros((nc, 1)), Tu])
    Fl = np.block([[Phi, Gd], [np.zeros((nd, nc)), np.eye(nd)]])
    Flu = np.vstack([Gu, np.zeros((nd, 1))])
    A = Fl @ S
    B = Fl @ R + Flu
    so = J.y_off[("coupling", "device_torque")]
    sel = np.zeros((1, J.nY))
    sel[0, so.start + j] = 1.0
    C = sel @ Yx @ S
    D = sel @ (Yx @ R + Yu)
    return ct.ss(A, B, -C, -D, J.T)


# ---------------------------------------------------------------------------------------------
# robust stability over a sampled grid


@dc.dataclass
class RobustStability:
    """Stability over a sampled grid of vertices (NOT a proof between grid points)."""

    vertices: list[dict]
    all_stable: bool
    worst_spectral_radius: float
    common_lyapunov: LmiResult | None
    common_lyapunov_note: str


def _with_human(s: Scenario, K: Sequence[float], B: Sequence[float]) -> Scenario:
    s = copy.deepcopy(s)
    s.human.stiffness = [float(k) for k in K]
    s.human.damping = [float(b) for b in B]
    return s.validate()


def robust_stability(
    scenario: Scenario,
    *,
    hand_setpoint: Sequence[float],
    inertia_scales: Sequence[float] = (0.7, 1.0, 1.3),
    human_stiffness: Sequence[float] = (0.05, 0.1, 0.2),
    human_damping: Sequence[float] = (0.005, 0.01, 0.02),
    solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
) -> RobustStability:
    """Spectral radius at every vertex of a grid, and one Lyapunov matrix for all of them.

    Each vertex has its own equilibrium (found anew) and linear model; the state coordinates
    are the same (same diagram structure), so a common ``P`` is meaningful. A common ``P`` over
    the vertices certifies the polytope of the *vertex matrices* (and arbitrary switching among
    them) — the true parameter dependence is nonlinear, so this is a sampled check.
    """
    n = scenario.num_joints
    verts, As = [], []
    for sc in inertia_scales:
        for K in human_stiffness:
            for B in human_damping:
                s = _with_human(scenario, [K] * n, [B] * n)
                s.device.inertia_estimate_scale = float(sc)
                eq = find_equilibrium(s, hand_setpoint=hand_setpoint)
                J = LoopJacobians(eq)
                sys = _closed_loop(eq, J)
                from analysis.linearize import reduce_inert

                red, _ = reduce_inert(sys)
                rho = spectral_radius(red)
                verts.append({"inertia_estimate_scale": sc, "K_h": K, "B_h": B,
                              "spectral_radius": rho, "stable": bool(rho < 1.0),
                              "equilibrium_converged": eq.converged})
                As.append(np.asarray(red.A, float))
    shapes = {A.shape for A in As}
    cl, note = None, ""
    if len(shapes) == 1:
        # common balancing of the vertex matrices for conditioning
        _, (sc_, _) = matrix_balance(As[len(As) // 2], permute=False, separate=True)
        Ab = [A * (1.0 / sc_)[:, None] * sc_[None, :] for A in As]
        cl = common_lyapunov(Ab, solvers=solvers)
        note = ("common P over the sampled vertex matrices (in a balanced basis); a sampled "
                "check, not a proof for parameters between the grid points")
    else:
        note = "vertex models have different reduced orders: no common Lyapunov LMI"
    return RobustStability(
        vertices=verts, all_stable=all(v["stable"] for v in verts),
        worst_spectral_radius=max(v["spectral_radius"] for v in verts),
        common_lyapunov=cl, common_lyapunov_note=note,
    )


# ---------------------------------------------------------------------------------------------
# the human-stiffness stability boundary


@dc.dataclass
class StiffnessBoundary:
    K_critical: float
    frequency_rad_s: float
    critical_eigenvalue: list
    bracket: tuple[float, float]
    iterations: int
    B_h: float
    history: list[tuple[float, float]]


def _rho_at(eq0: Equilibrium, K: float, B: float, n: int) -> tuple[float, dict, Equilibrium]:
    s = _with_human(eq0.scenario, [K] * n, [B] * n)
    eq = dc.replace(eq0, scenario=s)
    d = build_diagram(s, track_energy=False, log=False)
    rc, rd = equilibrium_residual(d, LoopStateMap(d, s), eq.x)
    if max(rc, rd) > 1e-9:  # the equilibrium moved with K_h: find it again
        eq = find_equilibrium(s, hand_setpoint=eq0.hand_setpoint)
    J = LoopJacobians(eq)
    from analysis.linearize import reduce_inert

    red, _ = reduce_inert(_closed_loop(eq, J))
    A = np.asarray(red.A, float)
    return spectral_radius(A), critical_mode(A, s.period), eq


def human_stiffness_boundary(
    scenario: Scenario,
    *,
    hand_setpoint: Sequence[float] | None = None,
    B_h: float | None = None,
    K_lo: float = 0.0,
    K_hi: float = 2.0,
    rtol: float = 1e-3,
) -> StiffnessBoundary:
    """Smallest human stiffness ``K_h`` (same on every joint) making the loop unstable.

    Bisection on ``K_h`` with the spectral radius of the exact sampled-data model (human
    impedance ``K_h I``, ``B_h I`` in the loop) at the equilibrium with the hand at
    ``hand_setpoint`` (default: the device's start). Returns the boundary and the frequency of
    the critical eigenvalue there. Raises if ``[K_lo, K_hi]`` does not bracket a change.
    """
    n = scenario.num_joints
    B = float(scenario.human.damping[0] if B_h is None else B_h)
    qh = list(scenario.device.q0) if hand_setpoint is None else list(hand_setpoint)
    s = _with_human(scenario, [max(K_lo, 1e-6)] * n, [B] * n)
    eq0 = find_equilibrium(s, hand_setpoint=qh)
    hist = []
    r_lo, m_lo, _ = _rho_at(eq0, max(K_lo, 1e-6), B, n)
    r_hi, m_hi, _ = _rho_at(eq0, K_hi, B, n)
    hist += [(K_lo, r_lo), (K_hi, r_hi)]
    if not (r_lo < 1.0 <= r_hi):
        raise ValueError(
            f"K_h in [{K_lo}, {K_hi}] does not bracket the boundary: spectral radius "
            f"{r_lo:.6f} .. {r_hi:.6f}"
        )
    lo, hi, it = K_lo, K_hi, 0
    m = m_hi
    while hi - lo > rtol * hi and it < 60:
        mid = 0.5 * (lo + hi)
        r, mm, _ = _rho_at(eq0, mid, B, n)
        hist.append((mid, r))
        if r < 1.0:
            lo = mid
        else:
            hi, m = mid, mm
        it += 1
    return StiffnessBoundary(
        K_critical=0.5 * (lo + hi), frequency_rad_s=m["frequency_rad_s"],
        critical_eigenvalue=m["eigenvalue"], bracket=(lo, hi), iterations=it, B_h=B,
        history=hist,
    )
