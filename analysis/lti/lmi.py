"""Small shared helpers for the LMIs of the analysis package.

Every LMI in this package is written declaratively in cvxpy, solved with an explicit solver
(Clarabel first, SCS as a fall-back), and its solver status is always read: an LMI whose solver
reports ``infeasible``, ``optimal_inaccurate`` or fails is reported as such, never as a pass.
Certificates are then re-verified numerically (eigenvalues of the LMI matrix at the returned
solution), independently of the solver's own claim.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np

__all__ = [
    "RICCATI_OFFSETS",
    "STATUSES",
    "LmiResult",
    "SolveOutcome",
    "check_discrete",
    "controllable_part",
    "freqresp",
    "max_eig",
    "min_eig",
    "solve",
    "ss_data",
    "ss_freqresp",
    "sym",
]

#: The statuses an :class:`LmiResult` may carry.
STATUSES = ("optimal", "optimal_inaccurate", "infeasible", "unbounded", "failed")

# cvxpy status -> ours.  "*_inaccurate" infeasible/unbounded are still reported as
# infeasible/unbounded (they are not passes); the raw status is kept alongside.
_STATUS_MAP = {
    cp.OPTIMAL: "optimal",
    cp.OPTIMAL_INACCURATE: "optimal_inaccurate",
    cp.INFEASIBLE: "infeasible",
    cp.INFEASIBLE_INACCURATE: "infeasible",
    cp.UNBOUNDED: "unbounded",
    cp.UNBOUNDED_INACCURATE: "unbounded",
}
# Preference when no solver returned "optimal".
_RANK = {"optimal": 0, "optimal_inaccurate": 1, "infeasible": 2, "unbounded": 3, "failed": 4}


def sym(M: np.ndarray) -> np.ndarray:
    """Hermitian part ``(M + M^H)/2`` of a square matrix."""
    M = np.asarray(M)
    return 0.5 * (M + M.conj().T)


def min_eig(M: np.ndarray) -> float:
    """Smallest eigenvalue of the Hermitian part of ``M`` (``+inf`` for an empty matrix)."""
    M = np.atleast_2d(np.asarray(M))
    if M.size == 0:
        return float("inf")
    return float(np.linalg.eigvalsh(sym(M))[0])


def max_eig(M: np.ndarray) -> float:
    """Largest eigenvalue of the Hermitian part of ``M`` (``-inf`` for an empty matrix)."""
    M = np.atleast_2d(np.asarray(M))
    if M.size == 0:
        return float("-inf")
    return float(np.linalg.eigvalsh(sym(M))[-1])


@dataclass
class SolveOutcome:
    """What :func:`solve` found.

    Attributes
    ----------
    status : str
        One of :data:`STATUSES`.
    raw_status : str
        The cvxpy status string of the chosen attempt (or the exception text).
    solver : str
        Name of the solver whose answer is reported ("" if all failed).
    value : float
        ``problem.value`` (``nan`` if none).
    solve_time : float
        Wall-clock seconds spent in :func:`solve` (all attempts, compilation included).
    attempts : list of (str, str)
        ``(solver, raw status or error)`` for every attempt, in order.
    """

    status: str
    raw_status: str
    solver: str
    value: float
    solve_time: float
    attempts: list[tuple[str, str]] = field(default_factory=list)

    @property
    def optimal(self) -> bool:
        """True only for status ``"optimal"``."""
        return self.status == "optimal"


@dataclass
class LmiResult:
    """Result of an LMI-based computation.

    Attributes
    ----------
    status : str
        One of ``"optimal"``, ``"optimal_inaccurate"``, ``"infeasible"``, ``"unbounded"``,
        ``"failed"``.
    value : float
        The optimal value in the units of the question (e.g. ``b_min`` in N m s/rad,
        ``gamma`` for an H-infinity norm); ``nan`` / ``inf`` when not solved.
    certificate : dict of str to ndarray
        The certificate matrices (e.g. ``{"P": P}``) at the returned solution.
    margin : float
        Smallest eigenvalue of the LMI, written in its ``⪰ 0`` form, at the returned solution
        (each function documents its normalisation). ``margin >= 0`` means the inequality holds
        at the returned point; for an optimisation it is ~0 at the optimum.
    verified : bool
        The numeric re-verification passed (see each function for the tolerance). Never True
        unless ``status`` is optimal or optimal_inaccurate.
    solver : str
        Solver that produced the answer.
    raw_status : str
        cvxpy's own status string.
    solve_time : float
        Seconds spent solving (including cvxpy compilation on a first solve).
    info : dict
        Anything else worth reporting (tolerances, reduced orders, ...).
    """

    status: str
    value: float
    certificate: dict[str, np.ndarray] = field(default_factory=dict)
    margin: float = float("nan")
    verified: bool = False
    solver: str = ""
    raw_status: str = ""
    solve_time: float = float("nan")
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_outcome(cls, out, **info) -> "LmiResult":
        """An unverified result for a :func:`solve` outcome (value and certificate still to
        be filled in by the caller); ``info`` is stored beside the solver attempts."""
        return cls(status=out.status, value=float("nan"), solver=out.solver,
                   raw_status=out.raw_status, solve_time=out.solve_time,
                   info={"attempts": out.attempts, **info})

    @property
    def optimal(self) -> bool:
        """True only for status ``"optimal"``."""
        return self.status == "optimal"

    @property
    def ok(self) -> bool:
        """Solved (optimal or optimal_inaccurate) *and* numerically verified."""
        return self.status in ("optimal", "optimal_inaccurate") and self.verified


def solve(
    problem: cp.Problem,
    solvers: Sequence[str] = ("CLARABEL", "SCS"),
    **solver_kwargs: Any,
) -> SolveOutcome:
    """Solve a cvxpy problem, trying ``solvers`` in order.

    The first solver returning ``optimal`` wins. Otherwise every solver is tried and the best
    answer is kept, in the order optimal_inaccurate > infeasible > unbounded > failed; when the
    chosen attempt is not the last one, the problem is re-solved with that solver so that the
    variable values correspond to the reported status.

    Parameters
    ----------
    problem : cvxpy.Problem
        The problem (parameters, if any, already set).
    solvers : sequence of str
        cvxpy solver names, e.g. ``("CLARABEL", "SCS")``.
    **solver_kwargs
        Passed to ``problem.solve`` (e.g. tolerances).

    Returns
    -------
    SolveOutcome
    """
    if len(solvers) == 0:
        raise ValueError(f"solvers={solvers!r} must name at least one solver")
    t0 = time.perf_counter()
    attempts: list[tuple[str, str]] = []
    best: tuple[int, str, str, str] | None = None  # (rank, status, raw, solver)
    last_solver = None
    for name in solvers:
        try:
            with warnings.catch_warnings():  # the status is read below, not warned
                warnings.simplefilter("ignore", UserWarning)
                problem.solve(solver=name, **solver_kwargs)
            raw = str(problem.status)
            status = _STATUS_MAP.get(raw, "failed")
        except (cp.error.SolverError, ValueError, ArithmeticError) as exc:  # pragma: no cover
            raw = f"error: {exc}"
            status = "failed"
        attempts.append((name, raw))
        last_solver = name
        if best is None or _RANK[status] < best[0]:
            best = (_RANK[status], status, raw, name)
        if status == "optimal":
            break
    assert best is not None
    _, status, raw, name = best
    if status in ("optimal_inaccurate",) and name != last_solver:
        # Restore the variable values of the preferred attempt.
        try:
            problem.solve(solver=name, **solver_kwargs)
            raw = str(problem.status)
            status = _STATUS_MAP.get(raw, "failed")
        except (cp.error.SolverError, ValueError, ArithmeticError) as exc:  # pragma: no cover
            raw, status = f"error: {exc}", "failed"
    value = problem.value
    value = float(value) if value is not None and np.isscalar(value) else float("nan")
    return SolveOutcome(
        status=status,
        raw_status=raw,
        solver=name if status != "failed" else "",
        value=value,
        solve_time=time.perf_counter() - t0,
        attempts=attempts,
    )


# ---------------------------------------------------------------------------------------------
# Linear-system plumbing shared by passivity.py, zwidth.py and stability.py.
# ---------------------------------------------------------------------------------------------


def _is_lti(sys: object) -> bool:
    import control as ct

    return isinstance(sys, (ct.StateSpace, ct.TransferFunction))


def check_discrete(sys: object, name: str = "sys", *, need_dt: bool = True) -> float | None:
    """Check that ``sys`` is a discrete-time python-control system and return its ``dt``.

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
    name : str
        Argument name used in error messages.
    need_dt : bool
        If True, ``dt`` must be a positive number (``dt=True``, "unspecified", is rejected).

    Returns
    -------
    float or None
        The sampling period (None if unspecified and ``need_dt`` is False).
    """
    if not _is_lti(sys):
        raise TypeError(f"{name}={sys!r} must be a control.StateSpace or control.TransferFunction")
    dt = sys.dt
    if dt is None or dt is False or (not isinstance(dt, bool) and dt == 0):
        raise ValueError(f"{name} has dt={dt!r}: a discrete-time system (dt = T > 0) is required")
    if isinstance(dt, bool):
        if need_dt:
            raise ValueError(
                f"{name} has dt={dt!r} (unspecified): give the sampling period, dt = T > 0"
            )
        return None
    if not dt > 0:
        raise ValueError(f"{name} has dt={dt!r}: dt must be > 0")
    return float(dt)


def ss_data(
    sys: object, name: str = "sys"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(A, B, C, D)`` of a python-control system as float arrays.

    A MIMO :class:`control.TransferFunction` (which python-control cannot convert without slycot)
    is realised entry by entry and stacked; the result is not minimal, use
    :func:`controllable_part` if that matters.
    """
    import control as ct

    if isinstance(sys, ct.StateSpace):
        return tuple(np.array(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))  # type: ignore[return-value]
    if not isinstance(sys, ct.TransferFunction):
        raise TypeError(f"{name}={sys!r} must be a control.StateSpace or control.TransferFunction")
    p, m = sys.noutputs, sys.ninputs
    blocks = []
    for i in range(p):
        for j in range(m):
            num = np.atleast_1d(np.asarray(sys.num[i][j], dtype=float))
            den = np.atleast_1d(np.asarray(sys.den[i][j], dtype=float))
            num, den = np.trim_zeros(num, "f"), np.trim_zeros(den, "f")
            if num.size <= 1 and den.size == 1:  # a constant entry: no states
                g = float(num[0] / den[0]) if num.size else 0.0
                blocks.append((i, j, np.zeros((0, 0)), None, None, np.array([[g]])))
                continue
            # a plain (controller canonical) realisation of the entry, without python-control's
            # conversion: with slycot installed that one cancels common factors and may hand
            # back a static StateSpace (a NumPy 2.5 deprecation inside python-control)
            from scipy.signal import tf2ss

            Ab, Bb, Cb, Db = tf2ss(num, den)
            blocks.append((i, j, np.atleast_2d(Ab), Bb, Cb, Db))
    n = sum(b[2].shape[0] if b[2].size else 0 for b in blocks)
    A = np.zeros((n, n))
    B = np.zeros((n, m))
    C = np.zeros((p, n))
    D = np.zeros((p, m))
    k = 0
    for i, j, Ab, Bb, Cb, Db in blocks:
        nb = Ab.shape[0] if Ab.size else 0
        if nb:
            A[k : k + nb, k : k + nb] = Ab
            B[k : k + nb, j] = np.asarray(Bb).ravel()
            C[i, k : k + nb] = np.asarray(Cb).ravel()
        D[i, j] = float(np.asarray(Db).ravel()[0])
        k += nb
    return A, B, C, D


def controllable_part(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, tol: float = 1e-9
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Restrict ``(A, B, C)`` to the controllable subspace (block Arnoldi, orthonormal basis).

    The transfer function ``C (zI - A)^{-1} B`` is unchanged; uncontrollable modes (for example an
    integrator of ``H`` cancelled by a ``(1 - z^{-1})`` factor in front of it) are removed.
    ``tol`` is relative to ``max(1, ||A||, ||B||)``.
    """
    n = A.shape[0]
    if n == 0:
        return A, B, C
    scale = max(1.0, np.linalg.norm(A, 2), np.linalg.norm(B, 2))
    basis = np.zeros((n, 0))
    block = B.copy()
    for _ in range(n):
        # orthogonalise the new block against the basis (twice, for stability)
        for _ in range(2):
            block = block - basis @ (basis.T @ block)
        if block.size == 0:
            break
        U, s, _ = np.linalg.svd(block, full_matrices=False)
        r = int(np.sum(s > tol * scale))
        if r == 0:
            break
        new = U[:, :r]
        basis = np.hstack([basis, new])
        if basis.shape[1] >= n:
            break
        block = A @ new
    V = basis
    return V.T @ A @ V, V.T @ B, C @ V


def freqresp(sys: object, theta: np.ndarray) -> np.ndarray:
    """Frequency response ``H(e^{j theta})`` at normalised frequencies ``theta = omega T``.

    Vectorised over ``theta``. Returns a complex array of shape ``(len(theta), p, m)``.
    Transfer functions are evaluated from their polynomials, state-space systems by a batched
    linear solve.
    """
    import control as ct

    theta = np.atleast_1d(np.asarray(theta, dtype=float))
    z = np.exp(1j * theta)
    if isinstance(sys, ct.TransferFunction):
        p, m = sys.noutputs, sys.ninputs
        out = np.empty((theta.size, p, m), dtype=complex)
        for i in range(p):
            for j in range(m):
                out[:, i, j] = np.polyval(sys.num[i][j], z) / np.polyval(sys.den[i][j], z)
        return out
    A, B, C, D = ss_data(sys)
    return ss_freqresp(A, B, C, D, z)


def ss_freqresp(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, z: np.ndarray,
    *, method: str = "auto", chunk: int = 256,
) -> np.ndarray:
    """``C (zI - A)^{-1} B + D`` for an array of complex ``z``; shape ``(len(z), p, m)``.

    ``method="solve"``: a batched linear solve per point (in chunks of ``chunk`` points, so
    memory stays ``chunk·n²``). ``"auto"`` (default) uses the modal form
    ``C V (z − Λ)^{-1} V^{-1} B + D`` when there are many points and ``A``'s eigenvector matrix
    is well conditioned (``cond(V) <= 1e4``: about 1e-12 relative error), O(n) a point, and the
    solve otherwise.
    """
    z = np.atleast_1d(z)
    n = A.shape[0]
    if n == 0:
        return np.broadcast_to(D.astype(complex), (z.size,) + D.shape).copy()
    if method not in ("auto", "solve"):
        raise ValueError(f"method={method!r} must be 'auto' or 'solve'")
    if method == "auto" and z.size >= 64 and n >= 6:
        lam, V = np.linalg.eig(A)
        if np.isfinite(lam).all() and np.linalg.cond(V) <= 1e4:
            CV = C @ V
            VB = np.linalg.solve(V, B.astype(complex))
            out = np.empty((z.size,) + D.shape, dtype=complex)
            for k in range(0, z.size, 4 * chunk):
                r = 1.0 / (z[k : k + 4 * chunk, None] - lam[None, :])
                out[k : k + 4 * chunk] = np.einsum("ij,kj,jl->kil", CV, r, VB) + D[None]
            return out
    out = np.empty((z.size,) + D.shape, dtype=complex)
    I = np.eye(n)[None]
    Bc = B.astype(complex)
    for k in range(0, z.size, chunk):
        zk = z[k : k + chunk]
        M = zk[:, None, None] * I - A[None]
        X = np.linalg.solve(M, np.broadcast_to(Bc, (zk.size,) + B.shape))
        out[k : k + chunk] = np.einsum("ij,kjl->kil", C, X) + D[None]
    return out


#: relative offsets above a frequency sweep's value at which a Riccati storage
#: (:func:`dissipativity_certificate`) is tried, smallest first: the first that checks out on
#: the inequality bounds the sweep's value from above
RICCATI_OFFSETS = (1e-6, 3e-6, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2)


def dissipativity_certificate(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, S: np.ndarray, R: np.ndarray,
    *, psd_storage: bool = True,
) -> LmiResult:
    """A storage ``P`` for the discrete dissipation inequality, from a Riccati equation.

    The KYP matrix inequality

        [[AᵀPA − P, AᵀPB], [BᵀPA, BᵀPB]] ⪯ [[Q, S], [Sᵀ, R]]        (and P ⪰ 0)

    has, at its boundary, the solution ``P = −X`` of the discrete algebraic Riccati equation
    ``AᵀXA − X − (AᵀXB + S)(R + BᵀXB)⁻¹(BᵀXA + Sᵀ) + Q = 0`` (scipy's
    ``solve_discrete_are``; its Schur complement is zero, the (2, 2) block positive). The
    candidate is then *checked* on the inequality itself, as any LMI solver's point is:
    ``verified`` iff the matrix is positive semidefinite to ``1e-9`` of its scale (and
    ``P ⪰ 0`` when ``psd_storage``). Milliseconds where an interior-point LMI takes seconds to
    minutes (7 joints); a failed check returns ``verified=False`` and the caller falls back to
    the LMI.
    """
    import scipy.linalg

    A, B, Q, S, R = (np.asarray(M, float) for M in (A, B, Q, S, R))
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            X = scipy.linalg.solve_discrete_are(A, B, sym(Q), sym(R), s=S)
    except (np.linalg.LinAlgError, ValueError) as exc:
        return LmiResult(status="failed", value=float("nan"), solver="scipy DARE",
                         info={"reason": str(exc)}, solve_time=time.perf_counter() - t0)
    P = -sym(X)
    F = np.block([[Q - (A.T @ P @ A - P), S - A.T @ P @ B],
                  [S.T - B.T @ P @ A, R - B.T @ P @ B]])
    F = sym(F)
    scale = max(1.0, float(np.max(np.abs(F))), float(np.max(np.abs(P))))
    mF = min_eig(F)
    mP = min_eig(P) if psd_storage else 0.0
    ok = bool(np.isfinite(mF) and mF >= -1e-9 * scale and mP >= -1e-9 * scale)
    return LmiResult(status="optimal" if ok else "failed", value=float("nan"),
                     certificate={"P": P}, margin=min(mF, mP) / scale, verified=ok,
                     solver="scipy DARE", solve_time=time.perf_counter() - t0,
                     info={"method": "Riccati candidate, checked on the LMI"})
