"""Generic stability tools for discrete-time linear systems.

Spectral radius, Lyapunov certificates (single and common), loop margins with a delay margin,
H-infinity norm by the bounded-real lemma and by a frequency sweep, and the balanced disk
margin. All LMIs are solved with :func:`analysis.lti.lmi.solve` (status always read) and their
certificates re-verified numerically.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import control as ct
import cvxpy as cp
import numpy as np
from scipy.optimize import minimize_scalar

from analysis.lti.lmi import (
    LmiResult,
    check_discrete,
    min_eig,
    solve,
    ss_data,
    ss_freqresp,
)

__all__ = [
    "DiskMargin",
    "LoopMargins",
    "common_lyapunov",
    "critical_mode",
    "disk_margin",
    "hinf_norm_exact",
    "hinf_norm_lmi",
    "hinf_norm_sweep",
    "loop_crossovers",
    "loop_margins",
    "lyapunov_certificate",
    "MultiloopDiskMargin",
    "multiloop_disk_margin",
    "spectral_radius",
]


def _as_A(sys_or_A: Any, name: str) -> np.ndarray:
    if isinstance(sys_or_A, ct.StateSpace):
        check_discrete(sys_or_A, name, need_dt=False)
        return np.array(sys_or_A.A, dtype=float)
    if isinstance(sys_or_A, ct.TransferFunction):
        check_discrete(sys_or_A, name, need_dt=False)
        return ss_data(sys_or_A, name)[0]
    A = np.atleast_2d(np.asarray(sys_or_A, dtype=float))
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"{name} has shape {A.shape!r}: a square matrix is required")
    return A


def spectral_radius(sys: Any) -> float:
    """Largest pole magnitude of a discrete system (or of a square matrix ``A``).

    Parameters
    ----------
    sys : control.StateSpace, control.TransferFunction or array_like (n, n)

    Returns
    -------
    float
        ``max |lambda_i(A)|`` (0.0 for a static system).
    """
    if isinstance(sys, ct.TransferFunction):
        check_discrete(sys, "sys", need_dt=False)
        p = np.atleast_1d(sys.poles())
        return float(np.max(np.abs(p))) if p.size else 0.0
    A = _as_A(sys, "sys")
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def critical_mode(A: np.ndarray, T: float) -> dict:
    """The largest-modulus eigenvalue of the one-period matrix ``A`` (period ``T`` s):
    modulus, angle, frequency (rad/s), rate (1/s)."""
    lam = np.linalg.eigvals(A)
    i = int(np.argmax(np.abs(lam) + 1e-12 * np.abs(np.angle(lam))))
    z = lam[i]
    return {
        "eigenvalue": [float(z.real), float(z.imag)],
        "modulus": float(abs(z)),
        "frequency_rad_s": float(abs(np.angle(z)) / T),
        "rate_per_s": float(np.log(abs(z)) / T) if abs(z) > 0 else float("-inf"),
    }


def _check_P(P: np.ndarray, A_list, rho: float) -> tuple[float, list[float]]:
    """Scale-free margin ``min(λmin(P), λmin(ρ²P − AᵀPA)) / ‖P‖`` and the per-vertex ones."""
    P = 0.5 * (P + P.T)
    nP = float(np.linalg.norm(P, 2))
    dec = [min_eig(rho**2 * P - A.T @ P @ A) / nP for A in A_list]
    return min(min_eig(P) / nP, *dec), dec


def _lyap_equation(A_list, rho: float) -> LmiResult | None:
    """A certificate from the discrete Lyapunov equation ``(A/ρ)ᵀP(A/ρ) − P = −I`` of each
    vertex (scipy), checked on every vertex: the structure first, the LMI only if none holds."""
    from scipy.linalg import solve_discrete_lyapunov

    cands = []
    for A in A_list:
        if spectral_radius(A) >= rho:
            return None
        try:
            cands.append(solve_discrete_lyapunov((A / rho).T, np.eye(A.shape[0])))
        except (np.linalg.LinAlgError, ValueError):
            continue
    if len(cands) > 1:
        cands.append(sum(cands) / len(cands))
    for P in cands:
        if not np.all(np.isfinite(P)):
            continue
        margin, dec = _check_P(P, A_list, rho)
        if margin > 1e-12:
            P = 0.5 * (P + P.T)
            return LmiResult(status="optimal", value=float(np.trace(P)), margin=margin,
                             verified=True, certificate={"P": P}, solver="scipy",
                             info={"decay": rho, "vertex_margins": dec,
                                   "method": "discrete Lyapunov equation (scipy), checked"})
    return None


def _lyap_lmi(A_list: Sequence[np.ndarray], decay: float | None, solvers,
              method: str = "auto") -> LmiResult:
    n = A_list[0].shape[0]
    rho = 1.0 if decay is None else float(decay)
    if not (np.isfinite(rho) and rho > 0):
        raise ValueError(f"decay={decay!r} must be > 0")
    if method not in ("auto", "lmi"):
        raise ValueError(f"method={method!r} must be 'auto' (Lyapunov equation first) or 'lmi'")
    if n == 0:
        return LmiResult(status="optimal", value=0.0, margin=float("inf"), verified=True)
    if method == "auto":
        eq = _lyap_equation(A_list, rho)
        if eq is not None:
            return eq
    P = cp.Variable((n, n), symmetric=True, name="P")
    I = np.eye(n)
    # Homogeneous in P: strict feasibility (P ≻ 0, rho^2 P - A^T P A ≻ 0) <=> this is feasible.
    cons = [P >> I]
    for A in A_list:
        M = rho**2 * P - A.T @ P @ A
        cons.append(0.5 * (M + M.T) >> I)
    prob = cp.Problem(cp.Minimize(cp.trace(P)), cons)
    out = solve(prob, solvers)
    res = LmiResult.from_outcome(out, decay=rho)
    if out.status in ("optimal", "optimal_inaccurate") and P.value is not None:
        Pv = np.array(P.value)
        Pv = 0.5 * (Pv + Pv.T)
        nP = float(np.linalg.norm(Pv, 2))
        dec = [min_eig(rho**2 * Pv - A.T @ Pv @ A) for A in A_list]
        res.certificate = {"P": Pv}
        res.margin = min(min_eig(Pv), *dec) / nP
        res.value = float(np.trace(Pv))
        res.verified = bool(res.margin > 1e-12)
        res.info["vertex_margins"] = [d / nP for d in dec]
        if not res.verified:
            res.info["note"] = "solver returned a point that fails the strict inequalities"
    elif out.status == "infeasible":
        res.value = float("inf")
    return res


def lyapunov_certificate(
    sys_or_A: Any,
    decay: float | None = None,
    *,
    solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
    method: str = "auto",
) -> LmiResult:
    """Discrete Lyapunov certificate ``P ≻ 0``, ``A^T P A - rho^2 P ≺ 0``.

    ``method="auto"``: ``P`` from the discrete Lyapunov equation (scipy), checked; the LMI
    only if that check fails. ``"lmi"``: the LMI in the homogeneous form ``P ⪰ I``,
    ``rho^2 P - A^T P A ⪰ I``, minimise ``trace P``.

    Parameters
    ----------
    sys_or_A : control.StateSpace, control.TransferFunction or array_like (n, n)
        Discrete system or its state matrix.
    decay : float, optional
        Decay rate ``rho`` (the certificate proves ``spectral_radius < rho``); default 1.

    Returns
    -------
    LmiResult
        ``status`` ``"infeasible"`` when no certificate exists (e.g. spectral radius >= rho);
        ``certificate["P"]``; ``margin = min(lambda_min(P), lambda_min(rho^2 P - A^T P A)) /
        ||P||`` at the returned ``P`` (scale-free); ``verified`` iff ``margin > 1e-12``.
    """
    A = _as_A(sys_or_A, "sys_or_A")
    return _lyap_lmi([A], decay, solvers, method)


def common_lyapunov(
    A_list: Sequence[Any],
    decay: float | None = None,
    *,
    solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
    method: str = "auto",
) -> LmiResult:
    """One Lyapunov matrix for a list of discrete vertex matrices (``method`` as
    :func:`lyapunov_certificate`: each vertex's Lyapunov-equation solution and their mean are
    tried on every vertex before the LMI).

    Feasible iff there is ``P ≻ 0`` with ``A_i^T P A_i - rho^2 P ≺ 0`` for every ``i`` (which
    proves stability of the polytope / arbitrary switching among the vertices).

    Returns
    -------
    LmiResult
        As :func:`lyapunov_certificate`; ``info["vertex_margins"]`` per vertex. An infeasible
        LMI is reported ``status="infeasible"``, ``verified=False``.
    """
    if len(A_list) == 0:
        raise ValueError(f"A_list={A_list!r} must hold at least one matrix")
    As = [_as_A(A, f"A_list[{i}]") for i, A in enumerate(A_list)]
    shapes = {A.shape for A in As}
    if len(shapes) != 1:
        raise ValueError(f"A_list has matrices of shapes {sorted(shapes)!r}: all must agree")
    return _lyap_lmi(As, decay, solvers, method)


# ---------------------------------------------------------------------------------------------
# H-infinity norm
# ---------------------------------------------------------------------------------------------


def _stable_ss(sys: Any, name: str) -> tuple[np.ndarray, ...]:
    check_discrete(sys, name, need_dt=False)
    return ss_data(sys, name)


def _theta_grid(n: int) -> np.ndarray:
    n_log = n // 2
    g = np.concatenate(
        [
            [0.0],
            np.logspace(np.log10(np.pi) - 6.0, np.log10(np.pi), n_log),
            np.linspace(0.0, np.pi, n - n_log),
        ]
    )
    return np.unique(g)


def _sigma_max(A, B, C, D, theta: np.ndarray) -> np.ndarray:
    G = ss_freqresp(A, B, C, D, np.exp(1j * np.atleast_1d(theta)))
    if G.shape[1] == 1 and G.shape[2] == 1:
        return np.abs(G[:, 0, 0])
    return np.linalg.svd(G, compute_uv=False)[:, 0]


def hinf_norm_sweep(sys: Any, n: int = 4000, *, n_refine: int = 3) -> tuple[float, float]:
    """H-infinity norm of a stable discrete system by a frequency sweep.

    Largest singular value on a grid of ``n`` points (log-spaced and linear on
    ``[0, pi]`` in ``theta = omega T``), then the ``n_refine`` largest local maxima refined by a
    bounded scalar search.

    Returns
    -------
    (gamma, omega_peak) : (float, float)
        ``omega_peak`` in rad/s when ``dt`` is a number, else in rad/sample.
        ``gamma = inf`` when the system is not stable (spectral radius >= 1).
    """
    A, B, C, D = _stable_ss(sys, "sys")
    dt = sys.dt if not isinstance(sys.dt, bool) else 1.0
    if A.size and spectral_radius(A) >= 1.0:
        return float("inf"), float("nan")
    theta = _theta_grid(n)
    s = _sigma_max(A, B, C, D, theta)
    best, best_t = float(s.max()), float(theta[int(np.argmax(s))])
    ext = np.concatenate([[-np.inf], s, [-np.inf]])
    idx = np.flatnonzero((ext[1:-1] >= ext[:-2]) & (ext[1:-1] >= ext[2:]))
    idx = idx[np.argsort(s[idx])[::-1][:n_refine]]
    for i in idx:
        lo = theta[max(i - 1, 0)]
        hi = theta[min(i + 1, theta.size - 1)]
        if hi <= lo:
            continue
        r = minimize_scalar(
            lambda t: -float(_sigma_max(A, B, C, D, np.array([t]))[0]),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-12 * np.pi},
        )
        if -r.fun > best:
            best, best_t = float(-r.fun), float(r.x)
    return best, best_t / dt


def hinf_norm_exact(sys: Any, tol: float = 1e-10) -> tuple[float, float]:
    """H-infinity norm of a stable discrete system by SLICOT's AB13DD (Bruinsma-Steinbuch
    level-set iteration, through python-control's ``linfnorm``), and its peak frequency
    (rad/s when ``dt`` is a number). ``inf`` when the system is not stable."""
    A, B, C, D = _stable_ss(sys, "sys")
    if A.size and spectral_radius(A) >= 1.0:
        return float("inf"), float("nan")
    g, f = ct.linfnorm(ct.ss(A, B, C, D, sys.dt if sys.dt else True), tol)
    return float(g), float(f)


def _have_slycot() -> bool:
    try:
        import slycot  # noqa: F401
    except ImportError:
        return False
    return True


def hinf_norm_lmi(sys: Any, *, solvers: tuple[str, ...] = ("CLARABEL", "SCS")) -> LmiResult:
    """H-infinity norm of a stable discrete system by the bounded-real lemma.

    Minimise ``gamma`` subject to ``P ⪰ 0`` and

        [[A^T P A - P, A^T P B, C^T], [B^T P A, B^T P B - gamma I, D^T], [C, D, -gamma I]] ⪯ 0,

    which holds iff ``||G||_inf <= gamma`` (A Schur stable). ``C`` and ``D`` are scaled by a
    coarse 64-point estimate of the norm for conditioning.

    Returns
    -------
    LmiResult
        ``value = gamma`` (``inf`` and status ``"infeasible"`` if ``A`` is not Schur stable);
        ``certificate["P"]`` (scaled problem); ``margin = lambda_min(-F)`` in the scaled
        problem; ``verified`` iff ``margin >= -1e-7 max(1, ||P||)`` and ``P ⪰ 0`` to the same
        tolerance.
    """
    A, B, C, D = _stable_ss(sys, "sys")
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if n and spectral_radius(A) >= 1.0:
        return LmiResult(
            status="infeasible",
            value=float("inf"),
            info={"reason": f"A is not Schur stable (spectral radius {spectral_radius(A)!r})"},
        )
    if n == 0:
        g = float(np.linalg.norm(D, 2))
        return LmiResult(
            status="optimal", value=g, margin=0.0, verified=True, info={"static": True}
        )
    est = float(_sigma_max(A, B, C, D, np.linspace(0, np.pi, 64)).max())
    s = est if est > 0 else 1.0
    Cs, Ds = C / s, D / s
    P = cp.Variable((n, n), symmetric=True, name="P")
    g = cp.Variable(name="gamma")
    F = cp.bmat(
        [
            [A.T @ P @ A - P, A.T @ P @ B, Cs.T],
            [B.T @ P @ A, B.T @ P @ B - g * np.eye(m), Ds.T],
            [Cs, Ds, -g * np.eye(p)],
        ]
    )
    prob = cp.Problem(cp.Minimize(g), [0.5 * (F + F.T) << 0, P >> 0])
    out = solve(prob, solvers)
    res = LmiResult.from_outcome(out, scale=s)
    if out.status in ("optimal", "optimal_inaccurate") and g.value is not None:
        Pv = np.array(P.value)
        gv = float(g.value)
        Fv = np.block(
            [
                [A.T @ Pv @ A - Pv, A.T @ Pv @ B, Cs.T],
                [B.T @ Pv @ A, B.T @ Pv @ B - gv * np.eye(m), Ds.T],
                [Cs, Ds, -gv * np.eye(p)],
            ]
        )
        tol = 1e-7 * max(1.0, float(np.linalg.norm(Pv, 2)))
        res.value = gv * s
        res.certificate = {"P": Pv}
        res.margin = min_eig(-Fv)
        res.verified = bool(res.margin >= -tol and min_eig(Pv) >= -tol)
    elif out.status == "infeasible":
        res.value = float("inf")
    return res


# ---------------------------------------------------------------------------------------------
# Loop margins
# ---------------------------------------------------------------------------------------------


@dataclass
class LoopMargins:
    """Classical margins of a discrete SISO loop ``L`` (negative feedback).

    Attributes
    ----------
    gain_margin : float
        Factor by which the loop gain can grow (``inf`` if no phase crossover).
    gain_margin_db : float
    phase_margin_deg : float
    omega_pc, omega_gc : float
        Phase- and gain-crossover frequencies (rad/s).
    delay_margin_s : float
        Smallest extra loop delay (s) that makes the loop marginally stable:
        ``min_i PM_i / omega_gc,i`` over all gain crossovers (``PM_i`` wrapped to ``[0, 2 pi)``).
    delay_margin_samples : float
        ``delay_margin_s / T`` (fractional samples).
    closed_loop_stable : bool
        Spectral radius of the nominal closed loop < 1 (the margins mean something only then).
    """

    gain_margin: float
    gain_margin_db: float
    phase_margin_deg: float
    omega_pc: float
    omega_gc: float
    delay_margin_s: float
    delay_margin_samples: float
    closed_loop_stable: bool


def _siso_closed_loop_A(L: Any) -> np.ndarray:
    A, B, C, D = ss_data(L, "L")
    if abs(1.0 + D[0, 0]) < 1e-14:
        raise ValueError("L has D = -1: the feedback loop is not well posed")
    return A - B @ C / (1.0 + D[0, 0])


def _roots_on_grid(f, theta: np.ndarray, values: np.ndarray) -> list[float]:
    """Roots of the real function ``f`` on ``[0, π]``: its sign changes between the grid
    points (``values = f(theta)``), each refined by Brent's method, and exact zeros on the
    grid. A sign change through a pole (|f| large on both sides, not small at the root) is
    dropped by the caller's check."""
    from scipy.optimize import brentq

    roots = []
    ok = np.isfinite(values)
    for i in range(len(theta) - 1):
        a, b = values[i], values[i + 1]
        if not (ok[i] and ok[i + 1]):
            continue
        if a == 0.0:
            roots.append(float(theta[i]))
        elif a * b < 0.0:
            # the grid may come from a faster, slightly less exact evaluation: bracket with f
            fa, fb = f(theta[i]), f(theta[i + 1])
            if fa == 0.0:
                roots.append(float(theta[i]))
            elif fa * fb < 0.0:
                roots.append(float(brentq(f, theta[i], theta[i + 1], xtol=1e-15, rtol=1e-13)))
    if ok[-1] and values[-1] == 0.0:
        roots.append(float(theta[-1]))
    return roots


def loop_crossovers(L: Any, n_grid: int = 20000) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                           np.ndarray]:
    """Every phase crossover (``L`` real and negative) and gain crossover (``|L| = 1``) of a
    discrete SISO loop on ``θ = ωT ∈ [0, π]``.

    ``L(e^{jθ})`` is evaluated from the state-space data on ``n_grid`` points (log-spaced
    from 1e-6 π, and linear) and each sign change of ``Im L`` (with ``Re L < 0``) or of
    ``|L| − 1`` is refined by Brent's method on the exact response. Returns
    ``(omega_pc, gain_margins, omega_gc, phase_margins_deg)`` (ω in rad/s).
    """
    T = check_discrete(L, "L")
    A, B, C, D = ss_data(L, "L")

    def H(th):
        z = np.exp(1j * np.atleast_1d(th))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            try:
                return ss_freqresp(A, B, C, D, z)[:, 0, 0]
            except np.linalg.LinAlgError:  # a pole on the circle (an integrator at z = 1)
                out = np.full(z.shape, np.nan, dtype=complex)
                for i, zi in enumerate(z):
                    try:
                        out[i] = ss_freqresp(A, B, C, D, zi)[0, 0, 0]
                    except np.linalg.LinAlgError:
                        pass
                return out

    theta = _theta_grid(n_grid)[1:]  # from 1e-6 π: z = 1 is a pole of loops with integrators
    h = H(theta)
    h[~np.isfinite(h)] = np.nan
    pcs, gms = [], []
    for th in _roots_on_grid(lambda t: float(H(t)[0].imag), theta, h.imag):
        v = H(th)[0]
        if np.isfinite(v) and v.real < 0.0 and abs(v.imag) <= 1e-8 * abs(v):
            pcs.append(th / T)
            gms.append(-1.0 / v.real)
    # θ = π: L is real there for a real system; a phase crossover if negative
    if np.isfinite(h[-1]) and h[-1].real < 0.0 and not any(abs(w * T - np.pi) < 1e-12
                                                            for w in pcs):
        pcs.append(np.pi / T)
        gms.append(-1.0 / h[-1].real)
    mag = np.abs(h) - 1.0
    gcs, pms = [], []
    for th in _roots_on_grid(lambda t: float(abs(H(t)[0]) - 1.0), theta, mag):
        v = H(th)[0]
        if np.isfinite(v) and abs(abs(v) - 1.0) <= 1e-8:
            gcs.append(th / T)
            pms.append(float(np.rad2deg(np.angle(-v))))  # 180° + ∠L, in (−180°, 180°]
    return np.array(pcs), np.array(gms), np.array(gcs), np.array(pms)


def loop_margins(L: Any, n_grid: int = 20000) -> LoopMargins:
    """Gain, phase and delay margins of a discrete SISO loop transfer ``L``.

    From every crossover (:func:`loop_crossovers`): the gain margin is the one whose
    ``|log GM|`` is smallest (the crossover nearest to instability, as python-control picks
    it), the phase margin the smallest ``|PM|``, and the delay margin ``PM / ω_c``
    (``PM`` wrapped to ``[0, 2π)``) minimised over every gain crossover.
    ``control.stability_margins`` is not used: on these loops (order ~14, poles near z = 1)
    its polynomial method falls back to a frequency grid and misses or misplaces crossovers
    (``tests/unit/test_stability.py``).

    Parameters
    ----------
    L : control.TransferFunction or control.StateSpace
        Discrete (``dt = T > 0``), SISO.

    Returns
    -------
    LoopMargins
    """
    T = check_discrete(L, "L")
    if L.ninputs != 1 or L.noutputs != 1:
        raise ValueError(f"L is {L.noutputs}x{L.ninputs}: loop_margins needs a SISO loop")
    if not isinstance(L, ct.StateSpace):
        L = ct.ss(L)
    wpc, gms, wgc, pms = loop_crossovers(L, n_grid)
    gm, w_pc = float("inf"), float("nan")
    if gms.size:
        with np.errstate(divide="ignore"):
            k = int(np.argmin(np.abs(np.log(np.abs(gms)))))
        gm, w_pc = float(gms[k]), float(wpc[k])
    pm, w_gc = float("inf"), float("nan")
    if pms.size:
        k = int(np.argmin(np.abs(pms)))
        pm, w_gc = float(pms[k]), float(wgc[k])
    dms = [np.mod(np.deg2rad(p), 2 * np.pi) / w for p, w in zip(pms, wgc) if w > 0]
    dm = float(min(dms)) if dms else float("inf")
    Acl = _siso_closed_loop_A(L)
    stable = bool(Acl.size == 0 or spectral_radius(Acl) < 1.0)
    return LoopMargins(
        gain_margin=gm,
        gain_margin_db=float(20 * np.log10(gm)) if np.isfinite(gm) and gm > 0 else float(gm),
        phase_margin_deg=pm,
        omega_pc=w_pc,
        omega_gc=w_gc,
        delay_margin_s=dm,
        delay_margin_samples=dm / T,  # type: ignore[operator]
        closed_loop_stable=stable,
    )


# ---------------------------------------------------------------------------------------------
# Disk margin
# ---------------------------------------------------------------------------------------------


@dataclass
class DiskMargin:
    """Balanced (sigma = 0) disk margin of a SISO loop.

    Attributes
    ----------
    alpha : float
        ``alpha_max = 1 / ||S - 1/2||_inf = 2 / ||S - T||_inf`` (0 if the loop is unstable).
    alpha_lmi, alpha_sweep : float or None
        Per-method values.
    gain_range : (float, float)
        ``((1 - alpha/2)/(1 + alpha/2), (1 + alpha/2)/(1 - alpha/2))`` (upper ``inf`` for
        ``alpha >= 2``): simultaneous-free gain variations tolerated.
    phase_margin_deg : float
        ``2 atan(alpha/2)`` in degrees.
    omega_worst : float or None
        Frequency (rad/s) of the peak of ``|S - 1/2|`` (sweep).
    status : str
        LMI status, ``"optimal"`` for a sweep-only run, ``"unstable"`` if the nominal loop is
        unstable.
    agreement : float or None
        ``|alpha_lmi - alpha_sweep| / alpha_sweep`` when both ran.
    lmi : LmiResult or None
    """

    alpha: float
    alpha_lmi: float | None
    alpha_sweep: float | None
    gain_range: tuple[float, float]
    phase_margin_deg: float
    omega_worst: float | None
    status: str
    agreement: float | None
    lmi: LmiResult | None = None
    alpha_exact: float | None = None


def _disk_quantities(alpha: float) -> tuple[tuple[float, float], float]:
    h = alpha / 2.0
    lo = (1.0 - h) / (1.0 + h)
    hi = (1.0 + h) / (1.0 - h) if h < 1.0 else float("inf")
    return (lo, hi), float(np.rad2deg(2.0 * np.arctan(h)))


def disk_margin(
    L: Any,
    *,
    method: str = "both",
    n: int = 4000,
    solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
) -> DiskMargin:
    """Balanced disk margin of a discrete SISO loop ``L`` (negative feedback).

    With ``S = (1 + L)^{-1}`` and ``T = L (1 + L)^{-1}``, Seiler, Packard and Gahinet define
    the disk margin for skew ``sigma`` as ``alpha_max = 1 / ||S + (sigma - 1)/2||_inf``; for the
    balanced case ``sigma = 0`` this is ``1 / ||S - 1/2||_inf = 2 / ||S - T||_inf`` (since
    ``S - T = 2 S - 1``). The loop then tolerates any multiplicative perturbation ``f`` in the
    disk ``D(alpha, 0)``, i.e. gains in ``[(2 - alpha)/(2 + alpha), (2 + alpha)/(2 - alpha)]``
    or phases within ``±2 atan(alpha/2)``.

    ``||S - 1/2||_inf`` is computed by :func:`hinf_norm_lmi` and/or :func:`hinf_norm_sweep` on
    the realisation ``A_S = A - B C/(1 + D)``, ``B_S = B/(1 + D)``, ``C_S = -C/(1 + D)``,
    ``D_S = 1/(1 + D) - 1/2``.

    Returns
    -------
    DiskMargin

    References
    ----------
    P. Seiler, A. Packard, P. Gahinet, "An introduction to disk margins", IEEE Control Systems
    Magazine 40(5), 2020.
    """
    methods = ("lmi", "sweep", "exact", "sweep+lmi", "sweep+exact", "both")
    if method not in methods:
        raise ValueError(f"method={method!r} must be one of {methods}")
    if method == "both":  # the sweep and an independent second method
        method = "sweep+exact" if _have_slycot() else "sweep+lmi"
    check_discrete(L, "L", need_dt=False)
    if L.ninputs != 1 or L.noutputs != 1:
        raise ValueError(f"L is {L.noutputs}x{L.ninputs}: disk_margin needs a SISO loop")
    A, B, C, D = ss_data(L, "L")
    e = 1.0 + D[0, 0]
    if abs(e) < 1e-14:
        raise ValueError("L has D = -1: the feedback loop is not well posed")
    As, Bs, Cs, Ds = A - B @ C / e, B / e, -C / e, np.array([[1.0 / e - 0.5]])
    if As.size and spectral_radius(As) >= 1.0:
        rng, ph = _disk_quantities(0.0)
        return DiskMargin(0.0, None, None, rng, ph, None, "unstable", None)
    Ssys = ct.ss(As, Bs, Cs, Ds, L.dt)
    a_l = a_s = a_x = om = None
    lmi = None
    if "sweep" in method:
        nrm, om = hinf_norm_sweep(Ssys, n)
        a_s = 1.0 / nrm
    if "exact" in method:
        nrm, om_x = hinf_norm_exact(Ssys)
        a_x = 1.0 / nrm
        om = om_x if om is None else om
    if "lmi" in method:
        lmi = hinf_norm_lmi(Ssys, solvers=solvers)
        a_l = 1.0 / lmi.value if lmi.value and np.isfinite(lmi.value) else float("nan")
    if a_x is not None:
        alpha, status = float(a_x), "optimal"
    elif lmi is not None and lmi.status in ("optimal", "optimal_inaccurate"):
        alpha, status = float(a_l), lmi.status  # type: ignore[arg-type]
    elif a_s is not None:
        alpha, status = float(a_s), ("optimal" if lmi is None else lmi.status)
    else:
        alpha, status = float("nan"), lmi.status if lmi else "failed"
    second = a_x if a_x is not None else a_l
    agreement = (abs(second - a_s) / a_s if (second is not None and a_s is not None
                                             and np.isfinite(second)) else None)
    rng, ph = _disk_quantities(alpha)
    return DiskMargin(alpha, a_l, a_s, rng, ph, om, status, agreement, lmi, alpha_exact=a_x)


# ---------------------------------------------------------------------------------------------
# Multi-loop disk margin (all loops perturbed at once, independently)
# ---------------------------------------------------------------------------------------------


@dataclass
class MultiloopDiskMargin:
    """Balanced disk margin of a square MIMO loop for independent, simultaneous perturbations.

    Every loop channel ``i`` may carry its own multiplicative perturbation ``f_i`` in the disk
    ``D(alpha, 0)`` at the same time; ``alpha_max = 1 / sup_ω μ_Δ(S − I/2)`` with ``Δ``
    diagonal complex (Seiler, Packard & Gahinet 2020, section "multiloop disk margins").
    ``μ`` is bracketed at every frequency: below by ``max(ρ(M), max_i |M_ii|)``, above by the
    optimally D-scaled largest singular value ``min_D σ̄(D M D⁻¹)`` (convex in ``log D``), which
    equals ``μ`` for up to three channels.

    Attributes
    ----------
    alpha : float
        ``1 / sup μ_upper``: a guaranteed margin (0 if the nominal loop is unstable).
    alpha_upper : float
        ``1 / sup μ_lower``: no larger margin is possible. ``alpha == alpha_upper`` up to the
        optimisation tolerance when the bound is exact.
    exact : bool
        ``μ`` equals its D-scaled bound (at most three channels).
    gain_range, phase_margin_deg : as :class:`DiskMargin`, for ``alpha``.
    omega_worst : float
        Frequency (rad/s) of the peak of ``μ_upper``.
    status : str
        ``"ok"`` or ``"unstable"`` (nominal closed loop).
    """

    alpha: float
    alpha_upper: float
    exact: bool
    gain_range: tuple[float, float]
    phase_margin_deg: float
    omega_worst: float
    status: str


def _osborne(M: np.ndarray, n_iter: int = 30) -> np.ndarray:
    """Diagonal balancing of a batch ``(k, n, n)`` (Osborne's iteration, all indices at once):
    ``d`` with the off-diagonal row and column norms of ``D M D⁻¹`` near equal."""
    d = np.ones(M.shape[:2])
    absM2 = np.abs(M) ** 2 * (1.0 - np.eye(M.shape[1]))
    for _ in range(n_iter):
        S = absM2 * (d[:, :, None] ** 2) / (d[:, None, :] ** 2)
        row, col = np.sqrt(S.sum(axis=2)), np.sqrt(S.sum(axis=1))
        ok = (row > 0) & (col > 0)
        # all indices at once (Jacobi style): the fourth root, as every d_j moves too
        d = np.where(ok, d * (np.where(ok, col, 1.0) / np.where(ok, row, 1.0)) ** 0.25, d)
    return d


def _mu_bounds(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched ``(upper, lower)`` bounds of μ for diagonal complex ``Δ``: ``σ̄`` after
    Osborne's scaling; ``max(ρ(M), max_i |M_ii|)``."""
    d = _osborne(M)
    up = np.linalg.svd(M * d[:, :, None] / d[:, None, :], compute_uv=False)[:, 0]
    lo = np.maximum(np.max(np.abs(np.linalg.eigvals(M)), axis=1),
                    np.max(np.abs(np.diagonal(M, axis1=1, axis2=2)), axis=1))
    return up, lo


def _mu_upper_opt(M: np.ndarray) -> float:
    """``min_D σ̄(D M D⁻¹)`` over positive diagonal ``D`` (convex in ``log D``; ``d_0 = 1``),
    started from Osborne's scaling."""
    from scipy.optimize import minimize

    n = M.shape[0]
    if n == 1:
        return float(abs(M[0, 0]))
    d = _osborne(M[None])[0]

    def f(x):
        e = np.exp(np.concatenate([[0.0], x]))
        return float(np.linalg.svd(M * e[:, None] / e[None, :], compute_uv=False)[0])

    x0 = np.log(d[1:] / d[0])
    f0 = f(x0)
    r = minimize(f, x0, method="Nelder-Mead",
                 options={"xatol": 1e-10, "fatol": 1e-14 * max(f0, 1e-300), "maxiter": 4000})
    return float(min(r.fun, f0))


def multiloop_disk_margin(L: Any, n: int = 4000, n_refine: int = 3) -> MultiloopDiskMargin:
    """Balanced multi-loop disk margin of a square discrete MIMO loop ``L`` (negative feedback).

    ``S = (I + L)⁻¹``; the peak over ``θ ∈ [0, π]`` of the μ bounds of ``S − I/2`` on a grid of
    ``n`` points (log and linear), the ``n_refine`` highest peaks refined in frequency with the
    optimal D-scaling. See :class:`MultiloopDiskMargin`.
    """
    T = check_discrete(L, "L", need_dt=False)
    A, B, C, D = ss_data(L, "L")
    p = B.shape[1]
    if C.shape[0] != p:
        raise ValueError(f"L is {C.shape[0]}x{p}: a multi-loop disk margin needs a square loop")
    dt = T if T else 1.0
    Einv = np.linalg.inv(np.eye(p) + D)
    As, Bs, Cs, Ds = A - B @ Einv @ C, B @ Einv, -Einv @ C, Einv - 0.5 * np.eye(p)
    if As.size and spectral_radius(As) >= 1.0:
        rng, ph = _disk_quantities(0.0)
        return MultiloopDiskMargin(0.0, 0.0, p <= 3, rng, ph, float("nan"), "unstable")
    theta = _theta_grid(n)
    G = ss_freqresp(As, Bs, Cs, Ds, np.exp(1j * theta))
    up, lo = _mu_bounds(G)
    mu_lo = float(lo.max())
    best, best_t = -np.inf, 0.0
    ext = np.concatenate([[-np.inf], up, [-np.inf]])
    idx = np.flatnonzero((ext[1:-1] >= ext[:-2]) & (ext[1:-1] >= ext[2:]))
    idx = idx[np.argsort(up[idx])[::-1][:n_refine]]

    def mu_at(t):
        return _mu_upper_opt(ss_freqresp(As, Bs, Cs, Ds, np.exp(1j * np.array([t])))[0])

    for i in idx:
        lo_t, hi_t = theta[max(i - 1, 0)], theta[min(i + 1, theta.size - 1)]
        cand = [(mu_at(theta[i]), theta[i])]
        if hi_t > lo_t:
            r = minimize_scalar(lambda t: -mu_at(t), bounds=(lo_t, hi_t), method="bounded",
                                options={"xatol": 1e-10 * np.pi})
            cand.append((-r.fun, r.x))
        for v, t in cand:
            if v > best:
                best, best_t = float(v), float(t)
    mu_up = best
    alpha = 1.0 / mu_up if mu_up > 0 else float("inf")
    alpha_up = 1.0 / max(mu_lo, 1e-300)
    rng, ph = _disk_quantities(alpha)
    return MultiloopDiskMargin(alpha, alpha_up, p <= 3, rng, ph, best_t / dt, "ok")
