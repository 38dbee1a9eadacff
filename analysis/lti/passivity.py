"""Passivity of sampled-data haptic loops.

* :func:`vc_passivity_margins` — the paper's condition (2) for the standard virtual coupling
  (Kim & Lee, WHC 2013; docs/model.md, Couplings), per joint, with variable rate.
* :func:`colgate_function` — Colgate & Schenkel's frequency-wise bound on the device damping
  for a sampled environment ``tau_k = -H(z) y_k`` (docs/analysis.md).
* :func:`min_device_damping` — the smallest device damping ``b`` for which that condition holds,
  by the discrete KYP (positive-real) lemma in cvxpy and/or by a refined frequency sweep.

Colgate's condition
-------------------
Device (mass, physical damping ``b``) + zero-order hold + sampled environment
``tau_k = -H(z) y_k`` is passive iff, for ``0 <= omega <= pi/T`` (``theta = omega T``),

    He{ (1 - e^{-j theta}) (b I - (T/2) H(e^{j theta})) } ⪰ 0,

i.e. ``b >= lambda_max(He{(T/2)(1 - e^{-j theta}) H}) / (1 - cos theta)`` (SISO: the real part).
At ``theta -> 0`` the bound tends to ``T lambda_max(sym(H(1)/2 - H'(1)))`` when ``H(1)`` is
symmetric, and to ``+inf`` when it is not (a non-symmetric static stiffness is circulatory).

Assumption: ``H`` is asymptotically stable (all poles strictly inside the unit circle). An
integrator in ``H`` makes every sampled environment of this form non-passive for any finite ``b``
unless its residue is negative semidefinite; such ``H`` are rejected with a ``ValueError``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

import control as ct
import cvxpy as cp
import numpy as np
import scipy.linalg
from scipy.optimize import minimize_scalar

from analysis.lti.lmi import (
    RICCATI_OFFSETS,
    LmiResult,
    check_discrete,
    controllable_part,
    dissipativity_certificate,
    freqresp,
    min_eig,
    solve,
    ss_data,
    sym,
)

__all__ = [
    "DampingResult",
    "KypProblem",
    "VcPassivityMargins",
    "colgate_function",
    "min_device_damping",
    "min_device_damping_lmi",
    "min_device_damping_sweep",
    "vc_passivity_margins",
    "max_rate_jitter",
]


# ---------------------------------------------------------------------------------------------
# Paper eq (2)
# ---------------------------------------------------------------------------------------------


@dataclass
class VcPassivityMargins:
    """Margins of the paper's eq (2), per joint.

    Attributes
    ----------
    device_margin : ndarray
        ``b_d - [B_vc (1 + T_k/T_{k-1}) + K_vc T_k]`` per joint (N m s/rad); ``>= 0`` holds.
    proxy_margin : ndarray
        ``b_v - [(B_vc/2)(T_k/T_{k-1} - 1) + K_vc T_k/2]`` per joint.
    device_ok, proxy_ok : ndarray of bool
        Per-joint verdicts (non-strict inequalities, as in the paper).
    passive : bool
        All joints satisfy both inequalities.
    T, T_prev : float
        The periods used (``T_prev = T`` at constant rate).
    """

    device_margin: np.ndarray
    proxy_margin: np.ndarray
    device_ok: np.ndarray
    proxy_ok: np.ndarray
    passive: bool
    T: float
    T_prev: float


def _per_joint(x: Any, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        return a.reshape(1)
    if a.ndim == 1:
        return a
    if a.ndim == 2:
        if a.shape[0] != a.shape[1]:
            raise ValueError(f"{name}={x!r} must be a vector or a square diagonal matrix")
        if np.any(np.abs(a - np.diag(np.diag(a))) > 0):
            raise ValueError(f"{name}={x!r} must be diagonal (eq (2) is stated per joint)")
        return np.diag(a).copy()
    raise ValueError(f"{name}={x!r} must be a scalar, a vector or a diagonal matrix")


def vc_passivity_margins(
    b_d: Any,
    B_vc: Any,
    K_vc: Any,
    b_v: Any,
    T: float,
    T_prev: float | None = None,
) -> VcPassivityMargins:
    """Check the paper's passivity condition (2) for the standard virtual coupling.

    ``b_d >= B_vc (1 + T_k/T_{k-1}) + K_vc T_k`` and
    ``b_v >= (B_vc/2)(T_k/T_{k-1} - 1) + K_vc T_k / 2``, per joint.

    Parameters
    ----------
    b_d, B_vc, K_vc, b_v : scalar, array (n,) or diagonal array (n, n)
        Device damping, coupling damping, coupling stiffness, proxy damping.
    T : float
        Current period ``T_k`` (s), > 0.
    T_prev : float, optional
        Previous period ``T_{k-1}`` (s); defaults to ``T`` (constant rate).

    Returns
    -------
    VcPassivityMargins
    """
    if not (np.isfinite(T) and T > 0):
        raise ValueError(f"T={T!r} must be > 0")
    if T_prev is None:
        T_prev = T
    if not (np.isfinite(T_prev) and T_prev > 0):
        raise ValueError(f"T_prev={T_prev!r} must be > 0")
    arrs = [
        _per_joint(v, n) for v, n in ((b_d, "b_d"), (B_vc, "B_vc"), (K_vc, "K_vc"), (b_v, "b_v"))
    ]
    try:
        bd, Bvc, Kvc, bv = np.broadcast_arrays(*arrs)
    except ValueError as exc:
        shapes = {n: a.shape for n, a in zip(("b_d", "B_vc", "K_vc", "b_v"), arrs)}
        raise ValueError(f"joint counts differ: {shapes!r}") from exc
    r = T / T_prev
    dev = bd - (Bvc * (1.0 + r) + Kvc * T)
    prx = bv - (0.5 * Bvc * (r - 1.0) + 0.5 * Kvc * T)
    dev_ok = dev >= 0
    prx_ok = prx >= 0
    return VcPassivityMargins(
        device_margin=dev,
        proxy_margin=prx,
        device_ok=dev_ok,
        proxy_ok=prx_ok,
        passive=bool(np.all(dev_ok) and np.all(prx_ok)),
        T=float(T),
        T_prev=float(T_prev),
    )


def max_rate_jitter(b_d: Any, B_vc: Any, K_vc: Any, b_v: Any, T: float) -> float:
    """The largest ``j`` for which eq (2) holds at every rate with ``T_k ∈ [T(1−j), T(1+j)]``
    (Lee's variable-rate extension of Colgate's condition, the paper's ref [15]).

    Both of eq (2)'s right-hand sides grow with ``T_k`` and with ``T_k/T_{k−1}``, so the worst
    pair is ``T_k = T(1+j)`` after ``T_{k−1} = T(1−j)``, and the worst margin falls
    monotonically in ``j``: one crossing, found by bisection to 1e-12. Returns ``0.0`` when eq
    (2) fails at the constant rate already, and ``1.0`` (any jitter below a full period)
    when it holds for every ``j < 1``.
    """

    def worst(j: float) -> float:
        m = vc_passivity_margins(b_d, B_vc, K_vc, b_v, T * (1 + j), T * (1 - j))
        return float(min(np.min(m.device_margin), np.min(m.proxy_margin)))

    if worst(0.0) < 0:
        return 0.0
    hi = 1.0 - 1e-12
    if worst(hi) >= 0:
        return 1.0
    lo = 0.0
    while hi - lo > 1e-12:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if worst(mid) >= 0 else (lo, mid)
    return lo


# ---------------------------------------------------------------------------------------------
# Colgate's function
# ---------------------------------------------------------------------------------------------


def _check_env(H: Any, name: str = "H") -> tuple[float, int]:
    T = check_discrete(H, name)
    if H.ninputs != H.noutputs:
        raise ValueError(
            f"{name} is {H.noutputs}x{H.ninputs}: the environment must be square (torque per joint)"
        )
    poles = np.atleast_1d(H.poles()) if _order(H) else np.zeros(0)
    if poles.size and np.max(np.abs(poles)) >= 1.0 - 1e-12:
        bad = poles[np.argmax(np.abs(poles))]
        raise ValueError(
            f"{name} has a pole at z={bad!r} on or outside the unit circle: H must be stable"
        )
    return T, H.ninputs  # type: ignore[return-value]


def _order(H: Any) -> int:
    if isinstance(H, ct.StateSpace):
        return H.nstates
    return max(len(np.atleast_1d(d)) - 1 for row in H.den for d in row)


def _bound_theta(H: Any, T: float, theta: np.ndarray) -> np.ndarray:
    """Colgate bound at normalised frequencies ``theta`` in (0, pi]."""
    Hz = freqresp(H, theta)
    # 1 - e^{-j theta} and 1 - cos theta without cancellation at small theta
    one_m_cos = 2.0 * np.sin(0.5 * theta) ** 2
    w = (one_m_cos + 1j * np.sin(theta))[:, None, None]
    Phi = 0.5 * T * w * Hz
    if Phi.shape[1] == 1:
        num = Phi[:, 0, 0].real
    else:
        num = np.linalg.eigvalsh(0.5 * (Phi + np.conj(np.swapaxes(Phi, 1, 2))))[:, -1]
    return num / one_m_cos


def _bound_at_zero(H: Any, T: float) -> float:
    """Limit of the Colgate bound as omega -> 0 (H stable)."""
    A, B, C, D = ss_data(H, "H")
    n = A.shape[0]
    if n:
        X = np.linalg.solve(np.eye(n) - A, B)
        H1 = C @ X + D
        dH1 = -C @ np.linalg.solve(np.eye(n) - A, X)
    else:
        H1, dH1 = D, np.zeros_like(D)
    skew = 0.5 * (H1 - H1.T)
    # a circulatory DC stiffness (skew part) makes the bound grow without limit; rounding in
    # H(1) = C (I − A)⁻¹ B + D with a pole near z = 1 leaves a skew part of ~1e-12 (7 joints)
    if np.linalg.norm(skew) > 1e-8 * max(1.0, np.linalg.norm(H1)):
        return float("inf")
    return float(T * np.linalg.eigvalsh(sym(0.5 * H1 - dH1))[-1])


def colgate_function(H: Any, omega: Any) -> np.ndarray:
    """Colgate & Schenkel's bound ``b(omega)`` on the device damping.

    For a sampled environment ``tau_k = -H(z) y_k`` (SISO)
    ``b(omega) = (T/2) Re{(1 - e^{-j omega T}) H(e^{j omega T})} / (1 - cos omega T)``; MIMO: the
    largest eigenvalue of the Hermitian part of ``(T/2)(1 - e^{-j omega T}) H / (1 - cos omega T)``.
    The loop is passive iff ``b >= sup_omega b(omega)``.

    Parameters
    ----------
    H : control.TransferFunction or control.StateSpace
        Discrete-time (``dt = T > 0``), square, stable.
    omega : float or array_like
        Frequencies in rad/s, ``0 <= omega <= pi/T`` (``omega = 0`` returns the limit).

    Returns
    -------
    ndarray
        ``b(omega)`` in N m s/rad (same shape as ``omega``).
    """
    T, _ = _check_env(H)
    om = np.asarray(omega, dtype=float)
    flat = np.atleast_1d(om).ravel()
    if np.any(~np.isfinite(flat)) or np.any(flat < 0) or np.any(flat > np.pi / T * (1 + 1e-12)):
        raise ValueError(f"omega={omega!r} must lie in [0, pi/T] = [0, {np.pi / T!r}]")
    theta = np.minimum(flat * T, np.pi)
    out = np.empty(flat.shape)
    zero = theta == 0
    if np.any(~zero):
        out[~zero] = _bound_theta(H, T, theta[~zero])
    if np.any(zero):
        out[zero] = _bound_at_zero(H, T)
    return out.reshape(om.shape)


# ---------------------------------------------------------------------------------------------
# Sweep
# ---------------------------------------------------------------------------------------------


def _theta_grid(n_freq: int) -> np.ndarray:
    n_log = n_freq // 2
    n_lin = n_freq - n_log
    g = np.concatenate(
        [
            np.logspace(np.log10(np.pi) - 6.0, np.log10(np.pi), n_log),
            np.linspace(0, np.pi, n_lin + 1)[1:],
        ]
    )
    return np.unique(g)


def min_device_damping_sweep(
    H: Any, n_freq: int = 2000, *, n_refine: int = 3
) -> tuple[float, float]:
    """Sup of :func:`colgate_function` by a dense grid plus bounded refinement.

    The grid is the union of ``n_freq/2`` log-spaced points on ``[1e-6, 1] pi/T`` and
    ``n_freq/2`` linear points on ``(0, pi/T]``, plus the analytic ``omega -> 0`` limit; the
    ``n_refine`` largest local maxima are refined with a bounded scalar search (Brent) between
    their grid neighbours.

    Returns
    -------
    (b_min, omega_worst) : (float, float)
        ``omega_worst`` in rad/s (0.0 when the sup is the ``omega -> 0`` limit).
    """
    T, _ = _check_env(H)
    if n_freq < 16:
        raise ValueError(f"n_freq={n_freq!r} must be >= 16")
    theta = _theta_grid(n_freq)
    vals = _bound_theta(H, T, theta)
    best_v, best_t = float(vals.max()), float(theta[int(np.argmax(vals))])
    # local maxima (including the right end point)
    ext = np.concatenate([[-np.inf], vals, [-np.inf]])
    is_max = (ext[1:-1] >= ext[:-2]) & (ext[1:-1] >= ext[2:])
    idx = np.flatnonzero(is_max)
    idx = idx[np.argsort(vals[idx])[::-1][:n_refine]]
    for i in idx:
        lo = theta[i - 1] if i > 0 else theta[i] * 0.5
        hi = theta[i + 1] if i + 1 < theta.size else theta[i]
        if hi <= lo:
            continue
        res = minimize_scalar(
            lambda t: -float(_bound_theta(H, T, np.array([t]))[0]),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-12 * np.pi},
        )
        if -res.fun > best_v:
            best_v, best_t = float(-res.fun), float(res.x)
    v0 = _bound_at_zero(H, T)
    if v0 >= best_v:
        best_v, best_t = v0, 0.0
    return best_v, best_t / T


# ---------------------------------------------------------------------------------------------
# LMI (discrete KYP / positive-real lemma), parametric for fast re-solves
# ---------------------------------------------------------------------------------------------


class KypProblem:
    """A DPP-compliant cvxpy problem ``min beta`` s.t. ``Q_beta(z)`` is positive real.

    ``Q_beta(z) = C_beta (zI - A)^{-1} B + D_beta`` with ``C_beta = C0 + beta C1`` and
    ``D_beta = D0 + beta D1`` (all parameters). The discrete positive-real lemma (KYP) reads:
    there is ``P = P^T`` with

        F(P, beta) = [[A^T P A - P, A^T P B - C^T], [B^T P A - C, B^T P B - (D + D^T)]] ⪯ 0.

    ``A^T P A`` with a parametric ``A`` is not DPP, so the problem is built in Schur form,

        [[-P, -C^T, A^T P], [-C, -(D + D^T), B^T P], [P A, P B, -P]] ⪯ 0,

    which is DPP (every product is parameter x variable) and equivalent to ``F ⪯ 0`` whenever
    ``P ⪰ 0`` (generalised Schur complement: ``P P^+ P = P``). ``P ⪰ 0`` is implied by
    ``F ⪯ 0`` when ``A`` is Schur stable (``P = sum (A^T)^k Q A^k``), which is assumed.

    Build once per shape ``(n, m)``; set parameters and call :meth:`solve` repeatedly: cvxpy
    then skips canonicalisation.
    """

    def __init__(self, n: int, m: int) -> None:
        self.n, self.m = n, m
        self.A = cp.Parameter((n, n), name="A")
        self.B = cp.Parameter((n, m), name="B")
        self.C0 = cp.Parameter((m, n), name="C0")
        self.C1 = cp.Parameter((m, n), name="C1")
        self.D0s = cp.Parameter((m, m), name="D0s")  # D0 + D0^T
        self.D1s = cp.Parameter((m, m), name="D1s")  # D1 + D1^T
        self.P = cp.Variable((n, n), symmetric=True, name="P")
        self.beta = cp.Variable(name="beta")
        C = self.C0 + self.beta * self.C1
        Ds = self.D0s + self.beta * self.D1s
        F = cp.bmat(
            [
                [-self.P, -C.T, self.A.T @ self.P],
                [-C, -Ds, self.B.T @ self.P],
                [self.P @ self.A, self.P @ self.B, -self.P],
            ]
        )
        self.problem = cp.Problem(cp.Minimize(self.beta), [0.5 * (F + F.T) << 0])
        assert self.problem.is_dcp(dpp=True)
        self.n_solves = 0

    def solve(
        self,
        A: np.ndarray,
        B: np.ndarray,
        C0: np.ndarray,
        C1: np.ndarray,
        D0: np.ndarray,
        D1: np.ndarray,
        solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
    ) -> LmiResult:
        """Set the parameters, solve, and verify ``F(P, beta) ⪯ 0`` numerically.

        ``margin`` is ``lambda_min(-F)`` at the solution; ``verified`` requires
        ``margin >= -1e-7 * max(1, ||data||)``.
        """
        self.A.value, self.B.value = A, B
        self.C0.value, self.C1.value = C0, C1
        self.D0s.value, self.D1s.value = D0 + D0.T, D1 + D1.T
        out = solve(self.problem, solvers)
        self.n_solves += 1
        res = LmiResult.from_outcome(out)
        if out.status in ("optimal", "optimal_inaccurate") and self.beta.value is not None:
            beta = float(self.beta.value)
            P = np.array(self.P.value)
            C = C0 + beta * C1
            Ds = D0 + D0.T + beta * (D1 + D1.T)
            F = np.block(
                [[A.T @ P @ A - P, A.T @ P @ B - C.T], [B.T @ P @ A - C, B.T @ P @ B - Ds]]
            )
            scale = max(1.0, *(float(np.linalg.norm(M)) for M in (A, B, C, Ds)))
            res.value = beta
            res.certificate = {"P": P}
            res.margin = min_eig(-F)
            res.verified = bool(res.margin >= -1e-7 * scale * max(1.0, np.linalg.norm(P)))
            res.info["min_eig_P"] = min_eig(P)
        elif out.status == "infeasible":
            res.value = float("inf")
        return res


_KYP_CACHE: dict[tuple[int, int], KypProblem] = {}


def _kyp_problem(n: int, m: int) -> tuple[KypProblem, bool]:
    key = (n, m)
    fresh = key not in _KYP_CACHE
    if fresh:
        _KYP_CACHE[key] = KypProblem(n, m)
    return _KYP_CACHE[key], fresh


def _kyp_data(
    H: Any, T: float, formulation: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State-space data (A, B, C0, C1, D0, D1) affine in b, and H(1)."""
    A, B, C, D = ss_data(H, "H")
    n, m = A.shape[0], B.shape[1]
    if n:
        X = np.linalg.solve(np.eye(n) - A, B)
        H1 = C @ X + D
    else:
        X, H1 = B, D
    if formulation == "reduced":
        # Q_b(z) = b/2 I - (T/4) H(1) + (T/2) E(z),  E(z) = (H(z) - H(1))/(z - 1)
        #        = -C (zI - A)^{-1} (I - A)^{-1} B.
        Aq, Bq = A, X
        C0 = -(T / 2.0) * C
        C1 = np.zeros_like(C0)
        D0 = -(T / 4.0) * H1
        D1 = 0.5 * np.eye(m)
    elif formulation == "augmented":
        # G_b(z) = (1 - z^{-1})(b I - (T/2) H(z)); states [x_H; w], w_{k+1} = u_k.
        Aq = np.block([[A, -B], [np.zeros((m, n)), np.zeros((m, m))]])
        Bq = np.vstack([B, np.eye(m)])
        C0 = np.hstack([-(T / 2.0) * C, (T / 2.0) * D])
        C1 = np.hstack([np.zeros((m, n)), -np.eye(m)])
        D0 = -(T / 2.0) * D
        D1 = np.eye(m)
    else:
        raise ValueError(f"formulation={formulation!r} must be 'reduced' or 'augmented'")
    # remove uncontrollable modes (non-strict KYP needs (A, B) controllable)
    Ar, Br, Cr = controllable_part(Aq, Bq, np.vstack([C0, C1]))
    C0r, C1r = Cr[:m], Cr[m:]
    if Ar.shape[0] == 0:  # static: keep one dummy (uncontrollable, unobservable) state
        Ar, Br = np.zeros((1, 1)), np.zeros((1, m))
        C0r, C1r = np.zeros((m, 1)), np.zeros((m, 1))
    return Ar, Br, C0r, C1r, D0, D1, H1


def _input_normal(A, B, C0, C1):
    """Similarity transform to input-normal coordinates (controllability Gramian = I).

    The KYP LMI is invariant under a change of state coordinates, but its conditioning is not:
    a lightly damped mode near the unit circle (the transparent coupling + observer loop) left
    Clarabel failing and SCS inaccurate in the raw coordinates. Returns the data unchanged when
    A is not stable or the Gramian is numerically singular.
    """
    if A.shape[0] == 0 or np.abs(np.linalg.eigvals(A)).max() >= 1.0:
        return A, B, C0, C1
    try:
        Wc = scipy.linalg.solve_discrete_lyapunov(A, B @ B.T)
        Wc = 0.5 * (Wc + Wc.T)
        lam = np.linalg.eigvalsh(Wc)
        if lam[0] <= 1e-12 * lam[-1]:
            Wc = Wc + 1e-12 * lam[-1] * np.eye(len(A))
        L = np.linalg.cholesky(Wc)
    except (np.linalg.LinAlgError, ValueError):
        return A, B, C0, C1
    Li = np.linalg.inv(L)
    return Li @ A @ L, Li @ B, C0 @ L, C1 @ L


def min_device_damping_lmi(
    H: Any,
    *,
    formulation: Literal["reduced", "augmented"] = "reduced",
    solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
) -> LmiResult:
    """Smallest device damping by the discrete positive-real (KYP) lemma.

    Two equivalent formulations of Colgate's condition:

    ``"augmented"``
        ``G_b(z) = (1 - z^{-1})(b I - (T/2) H(z))`` positive real, realised on the states
        ``[x_H; w]`` with ``w_{k+1} = u_k`` (the ``(1 - z^{-1})`` factor), ``C`` and ``D``
        affine in ``b``. Exact, but ``G_b(1) = 0`` for every ``b``: the LMI has no strictly
        feasible point (no Slater point), which costs interior-point accuracy.
    ``"reduced"`` (default)
        Dividing by ``1 - cos theta = |1 - e^{-j theta}|^2 / 2 > 0`` (theta != 0, then
        continuity), the condition is ``b I ⪰ T He{H(e^{j theta}) / (1 - e^{j theta})}``. With
        ``E(z) = (H(z) - H(1))/(z - 1) = -C (zI - A)^{-1} (I - A)^{-1} B`` (stable, same poles as
        ``H``) and ``Re 1/(e^{j theta} - 1) = -1/2``, this is positive realness of
        ``Q_b(z) = (b/2) I - (T/4) H(1) + (T/2) E(z)``, which has strictly feasible points, plus
        the requirement that ``H(1)`` be symmetric (otherwise the bound is infinite at
        ``omega -> 0``: reported ``infeasible``).

    ``b`` is scaled by ``s = (T/2) max_theta ||H||`` (16-point estimate) for conditioning; the
    problem is taken from a per-shape cache of :class:`KypProblem` (DPP), so a second call with
    the same state and input dimensions skips cvxpy's compilation.

    Returns
    -------
    LmiResult
        ``value = b_min`` (``inf`` if infeasible); ``certificate["P"]`` for the scaled problem;
        ``margin = lambda_min(-F)`` (scaled units); ``info`` has ``scale``, ``first_solve``,
        ``order`` (reduced state dimension) and ``formulation``.
    """
    T, m = _check_env(H)
    Aq, Bq, C0, C1, D0, D1, H1 = _kyp_data(H, T, formulation)
    if formulation == "reduced":
        skew = 0.5 * (H1 - H1.T)
        if np.linalg.norm(skew) > 1e-8 * max(1.0, np.linalg.norm(H1)):  # as _bound_at_zero
            return LmiResult(
                status="infeasible",
                value=float("inf"),
                info={"reason": "H(1) is not symmetric: circulatory static stiffness"},
            )
    Aq, Bq, C0, C1 = _input_normal(Aq, Bq, C0, C1)
    est = np.abs(freqresp(H, np.linspace(0, np.pi, 16))).max()
    s = max(0.5 * T * float(est), 1e-300)
    prob, fresh = _kyp_problem(Aq.shape[0], m)
    res = prob.solve(Aq, Bq, C0 / s, C1, D0 / s, D1, solvers)
    if np.isfinite(res.value):
        res.value = res.value * s
    res.info.update(
        {"scale": s, "first_solve": fresh, "order": Aq.shape[0], "formulation": formulation}
    )
    return res


def kyp_certificate_at(H: Any, b: float) -> LmiResult:
    """Certify Colgate's condition at device damping ``b`` without an LMI solver: a Riccati
    storage for the positive-real lemma of the reduced ``Q_b(z)`` (see
    :func:`min_device_damping_lmi`), checked on the KYP inequality. ``value = b`` when
    verified (then ``b_min <= b``)."""
    T, _ = _check_env(H)
    Aq, Bq, C0, C1, D0, D1, H1 = _kyp_data(H, T, "reduced")
    skew = 0.5 * (H1 - H1.T)
    if np.linalg.norm(skew) > 1e-8 * max(1.0, np.linalg.norm(H1)):
        return LmiResult(status="infeasible", value=float("inf"),
                         info={"reason": "H(1) is not symmetric: circulatory static stiffness"})
    Aq, Bq, C0, C1 = _input_normal(Aq, Bq, C0, C1)
    C, D = C0 + b * C1, D0 + b * D1
    n = Aq.shape[0]
    res = dissipativity_certificate(Aq, Bq, np.zeros((n, n)), C.T, D + D.T)
    res.value = float(b) if res.verified else float("nan")
    res.info.update({"formulation": "reduced", "order": n, "at": float(b)})
    return res


# ---------------------------------------------------------------------------------------------
# Front end
# ---------------------------------------------------------------------------------------------


@dataclass
class DampingResult:
    """Smallest device damping for Colgate's condition.

    Attributes
    ----------
    b_min : float
        The answer (N m s/rad): the LMI value when the LMI ran and succeeded, else the sweep's.
        ``inf`` when no finite damping suffices.
    method : str
        ``"lmi"``, ``"sweep"`` or ``"both"``.
    b_lmi, b_sweep : float or None
        Per-method values (None if not run).
    status : str
        LMI status when the LMI ran, ``"optimal"`` for a sweep-only run with a finite value,
        ``"unbounded"`` when the sweep's bound is infinite.
    verified : bool
        LMI certificate re-verified (and, for ``"both"``, the two methods agree within
        ``rtol``); a sweep-only result is ``verified`` when finite.
    omega_worst : float or None
        Frequency (rad/s) of the worst case, from the sweep (0.0: the ``omega -> 0`` limit).
    agreement : float or None
        ``|b_lmi - b_sweep| / max(|b_sweep|, tiny)`` when both ran.
    lmi : LmiResult or None
        The full LMI result.
    times : dict
        Seconds per method.
    """

    b_min: float
    method: str
    b_lmi: float | None
    b_sweep: float | None
    status: str
    verified: bool
    omega_worst: float | None
    agreement: float | None
    lmi: LmiResult | None = None
    times: dict[str, float] = field(default_factory=dict)


def min_device_damping(
    H: Any,
    *,
    method: Literal["lmi", "sweep", "both"] = "lmi",
    n_freq: int = 2000,
    formulation: Literal["reduced", "augmented"] = "reduced",
    rtol: float = 1e-2,
    solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
) -> DampingResult:
    """Smallest device damping ``b`` for which Colgate's passivity condition holds.

    Parameters
    ----------
    H : control.TransferFunction or control.StateSpace
        Sampled environment ``tau_k = -H(z) y_k``: discrete (``dt = T``), square, stable.
    method : {"lmi", "sweep", "both"}
        KYP LMI (:func:`min_device_damping_lmi`), frequency sweep
        (:func:`min_device_damping_sweep`), or both (cross-checked).
    n_freq : int
        Sweep grid size.
    formulation : {"reduced", "augmented"}
        LMI formulation (see :func:`min_device_damping_lmi`).
    rtol : float
        Agreement required between the two methods for ``verified`` with ``method="both"``.
    solvers : tuple of str
        cvxpy solvers, in order.

    Returns
    -------
    DampingResult

    Notes
    -----
    Oracle: ``H(z) = K + B (1 - z^{-1})/T`` gives ``b_min = K T/2 + |B|``.

    References
    ----------
    J. E. Colgate and G. G. Schenkel, "Passivity of a class of sampled-data systems: application
    to haptic interfaces", J. Robotic Systems 14(1), 1997.
    """
    if method not in ("lmi", "sweep", "both"):
        raise ValueError(f"method={method!r} must be 'lmi', 'sweep' or 'both'")
    _check_env(H)
    times: dict[str, float] = {}
    b_lmi = b_sw = om = None
    lmi = None
    if method in ("sweep", "both"):
        t0 = time.perf_counter()
        b_sw, om = min_device_damping_sweep(H, n_freq)
        times["sweep"] = time.perf_counter() - t0
    if method in ("lmi", "both"):
        t0 = time.perf_counter()
        lmi = None
        if b_sw is not None and np.isfinite(b_sw):
            # a Riccati storage just above the sweep's value, checked on the KYP inequality:
            # with the sweep's lower bound it brackets b_min in [b_sweep, b_sweep (1 + rel)]
            for rel in [r for r in RICCATI_OFFSETS if r <= min(1e-3, rtol)] or [rtol]:
                cert = kyp_certificate_at(H, b_sw + max(rel * abs(b_sw), 1e-15))
                if cert.verified:
                    cert.info["bracket"] = (float(b_sw), float(cert.value))
                    lmi = cert
                    break
        if lmi is None:
            lmi = min_device_damping_lmi(H, formulation=formulation, solvers=solvers)
        times["lmi"] = time.perf_counter() - t0
        b_lmi = lmi.value
    agreement = None
    if lmi is not None:
        status = lmi.status
        ok = lmi.status in ("optimal", "optimal_inaccurate")
        verified = bool(lmi.verified) if ok else False
        b_min = float(b_lmi) if ok or status == "infeasible" else float("nan")
        if b_sw is not None:
            if np.isfinite(b_sw) and b_lmi is not None and np.isfinite(b_lmi):
                agreement = abs(b_lmi - b_sw) / max(abs(b_sw), 1e-300)
            elif b_lmi is not None and not np.isfinite(b_sw) and not np.isfinite(b_lmi):
                agreement = 0.0
            else:
                agreement = float("inf")
            verified = verified and agreement <= rtol
            if not ok and status != "infeasible":
                b_min = float(b_sw)
    else:
        b_min = float(b_sw)  # type: ignore[arg-type]
        status = "optimal" if np.isfinite(b_min) else "unbounded"
        verified = bool(np.isfinite(b_min))
    return DampingResult(
        b_min=b_min,
        method=method,
        b_lmi=b_lmi,
        b_sweep=b_sw,
        status=status,
        verified=verified,
        omega_worst=om,
        agreement=agreement,
        lmi=lmi,
        times=times,
    )
