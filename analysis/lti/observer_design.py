"""Design of the human-force disturbance observer gain (docs/model.md, Human-force observer).

The observer (:class:`vtc_drake.systems.force_observer.ForceObserver`) uses ``p = Y q̇`` and
``L = Y M⁻¹``; for a slowly varying human torque its error obeys ``ė = −Y M(q)⁻¹ e``.

Sufficient condition (Mohammadi et al. 2013, paper ref [21], with ``Y = X⁻¹``). Take
``V = eᵀ Xᵀ M(q) X e`` (positive definite for ``X`` nonsingular). Along the error dynamics,
``Xᵀ M X ė = −Xᵀ e``, so

    V̇ = −eᵀ (X + Xᵀ − Xᵀ Ṁ(q, q̇) X) e.

Multiplying ``X + Xᵀ − Xᵀ Ṁ X ≻ 0`` by ``Yᵀ`` on the left and ``Y`` on the right (a
congruence, ``XY = I``) gives the equivalent condition, *linear in Y*:

    Y + Yᵀ − Ṁ(q, q̇) ≻ 0     for every (q, q̇) in the operating box.

``Ṁ(q, q̇) = Σ_i ∂M/∂q_i q̇_i`` is linear in ``q̇``, so for each ``q`` it is enough to impose it
at the ``2ⁿ`` vertices of the velocity box (exact); the dependence on ``q`` is trigonometric
and is imposed on a grid of the position box (sampled; :func:`design_observer` re-checks a
finer grid and random points). With the condition holding with margin ``2ε``
(``⪰ 2ε I``), ``V̇ ≤ −2ε |e|²`` and the error converges exponentially.

Two-link check (Chen et al. 2000): ``Y = c [[1, 0], [1, 1]]`` satisfies the condition iff
``c > X |sin q2 q̇2|`` over the box, hence the sufficient ``c ≥ X q̇2,max``
(:func:`chen_condition`), with ``X`` from ``ClosedFormPlanarChain.two_link_constants()``.
"""

from __future__ import annotations

import dataclasses as dc
import itertools
from typing import Callable, Sequence

import cvxpy as cp
import numpy as np

from analysis.lti.lmi import LmiResult, min_eig, solve

__all__ = [
    "ObserverDesign",
    "chen_condition",
    "observer_condition_margin",
    "design_observer",
    "simulate_error_dynamics",
]


def chen_condition(model, qd2_max: float, c: float) -> dict:
    """Chen's two-link condition ``c ≥ X q̇2,max`` and the exact LMI margin of that gain.

    Returns ``{"X", "c", "c_min" = X q̇2,max, "satisfied", "lmi_margin"}`` where
    ``lmi_margin`` is the smallest eigenvalue of ``Y + Yᵀ − Ṁ`` over ``sin q2 = ±1``,
    ``q̇2 = ±q̇2,max`` (the worst case of the box).
    """
    Y1, Y2, Y3, X = model.two_link_constants()
    Y = c * np.array([[1.0, 0.0], [1.0, 1.0]])
    worst = np.inf
    for s in (-1.0, 1.0):
        for v in (-qd2_max, qd2_max):
            Md = -X * s * v * np.array([[2.0, 1.0], [1.0, 0.0]])
            worst = min(worst, min_eig(Y + Y.T - Md))
    return {"X": float(X), "c": float(c), "c_min": float(X * qd2_max),
            "satisfied": bool(c >= X * qd2_max), "lmi_margin": float(worst)}


def _grid(box: Sequence[tuple[float, float]], k: int) -> np.ndarray:
    axes = [np.linspace(lo, hi, k) for lo, hi in box]
    return np.array(list(itertools.product(*axes)))


def _vertices(box: Sequence[tuple[float, float]]) -> np.ndarray:
    return np.array(list(itertools.product(*box)), float)


def observer_condition_margin(model, Y, q_points, qd_box) -> float:
    """``min λmin(Y + Yᵀ − Ṁ(q, q̇))`` over ``q_points`` × the velocity-box vertices, / 2."""
    Y = np.asarray(Y, float)
    worst = np.inf
    for q in np.atleast_2d(q_points):
        for v in _vertices(qd_box):
            worst = min(worst, min_eig(Y + Y.T - model.mass_matrix_rate(q, v)))
    return 0.5 * float(worst)


@dc.dataclass
class ObserverDesign:
    """Result of :func:`design_observer`.

    ``Y`` is usable as ``ObserverConfig.gain`` (``p = Y q̇``, ``L = Y M⁻¹``). ``margin_grid``:
    the condition's margin (ε) on the design grid; ``margin_check``: on a finer grid plus random
    points. ``ok``: LMI solved, and both margins > 0.
    """

    Y: np.ndarray
    lmi: LmiResult
    margin_grid: float
    margin_check: float
    ok: bool
    note: str = ""


def design_observer(
    model,
    q_box: Sequence[tuple[float, float]],
    qd_box: Sequence[tuple[float, float]],
    *,
    margin: float = 0.01,
    n_grid: int = 7,
    n_check: int = 13,
    n_random: int = 200,
    seed: int = 0,
    solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
) -> ObserverDesign:
    """Observer gain ``Y`` with ``Y + Yᵀ − Ṁ(q, q̇) ⪰ 2 margin I`` over the box, smallest ``‖Y‖₂``.

    Parameters
    ----------
    model : ManipulatorModel
        The (estimated) device model; needs ``mass_matrix_rate(q, v)``.
    q_box, qd_box : sequence of (lo, hi)
        Operating box per joint (rad, rad/s).
    margin : float
        Required ε (N m s): ``V̇ ≤ −2ε|e|²``.
    n_grid : int
        Grid points per joint on the position box for the LMI (velocity: the box vertices,
        exact by linearity).
    """
    n = model.n
    if len(q_box) != n or len(qd_box) != n:
        raise ValueError(f"q_box and qd_box must have {n} intervals (one per joint)")
    Yv = cp.Variable((n, n), name="Y")
    t = cp.Variable(name="t")
    I = np.eye(n)
    cons = [cp.bmat([[t * I, Yv], [Yv.T, t * I]]) >> 0]
    grid = _grid(q_box, n_grid)
    verts = _vertices(qd_box)
    for q in grid:
        for v in verts:
            Md = model.mass_matrix_rate(q, v)
            F = Yv + Yv.T - 0.5 * (Md + Md.T) - 2.0 * margin * I
            cons.append(0.5 * (F + F.T) >> 0)
    prob = cp.Problem(cp.Minimize(t), cons)
    out = solve(prob, solvers)
    res = LmiResult.from_outcome(out, grid_points=len(grid), velocity_vertices=len(verts))
    if out.status not in ("optimal", "optimal_inaccurate") or Yv.value is None:
        return ObserverDesign(np.full((n, n), np.nan), res, float("nan"), float("nan"), False,
                              note=f"LMI {out.status}")
    Y = np.array(Yv.value, float)
    res.value = float(np.linalg.norm(Y, 2))
    res.certificate = {"Y": Y}
    m_grid = observer_condition_margin(model, Y, grid, qd_box)
    rng = np.random.default_rng(seed)
    lo = np.array([b[0] for b in q_box])
    hi = np.array([b[1] for b in q_box])
    pts = np.vstack([_grid(q_box, n_check) if n <= 3 else _grid(q_box, 5),
                     lo + (hi - lo) * rng.random((n_random, n))])
    m_check = observer_condition_margin(model, Y, pts, qd_box)
    res.margin = m_grid
    res.verified = bool(m_grid >= margin * (1 - 1e-6) and m_check > 0)
    return ObserverDesign(Y, res, m_grid, m_check, bool(res.verified),
                          note="q-dependence imposed on a grid (sampled), velocity box exact")


def simulate_error_dynamics(
    model,
    Y,
    q_of_t: Callable[[float], tuple[np.ndarray, np.ndarray]],
    e0,
    t_end: float,
    dt: float = 1e-4,
) -> dict:
    """Integrate ``ė = −Y M(q(t))⁻¹ e`` (RK4) along a trajectory ``q_of_t(t) -> (q, q̇)``.

    Returns times, ``|e|`` and ``V = eᵀ Xᵀ M X e`` (``X = Y⁻¹``), and whether ``V`` decreased
    at every step.
    """
    Y = np.asarray(Y, float)
    X = np.linalg.inv(Y)
    e = np.asarray(e0, float).copy()

    def f(t, e):
        q, _ = q_of_t(t)
        return -Y @ np.linalg.solve(model.mass_matrix(q), e)

    def V(t, e):
        q, _ = q_of_t(t)
        Xe = X @ e
        return float(Xe @ model.mass_matrix(q) @ Xe)

    ts, es, Vs = [0.0], [np.linalg.norm(e)], [V(0.0, e)]
    k = int(round(t_end / dt))
    for i in range(k):
        t = i * dt
        k1 = f(t, e)
        k2 = f(t + dt / 2, e + dt / 2 * k1)
        k3 = f(t + dt / 2, e + dt / 2 * k2)
        k4 = f(t + dt, e + dt * k3)
        e = e + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ts.append(t + dt)
        es.append(np.linalg.norm(e))
        Vs.append(V(t + dt, e))
    Vs = np.array(Vs)
    return {"t": np.array(ts), "e_norm": np.array(es), "V": Vs,
            "V_monotone": bool(np.all(np.diff(Vs) <= 1e-12 * Vs[0]))}
