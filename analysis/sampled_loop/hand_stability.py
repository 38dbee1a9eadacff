"""Stability of the loop against the hand's impedance, at every equilibrium a scenario visits.

A haptic loop that is stable with one hand may not be with a stiffer one: the transparent
coupling's feedforward is not passive, so the human's stiffness ``K_h`` and damping ``B_h``
decide. And the answer is not a single threshold: at a contact hold the loop can be unstable,
then stable again, then unstable as ``K_h`` grows. This module finds **every** stable interval.

The parametrisation: an equilibrium (free space, or a contact hold) is the state the loop rests
in with the hand pressing with a given force. The hand's impedance is its linearisation there;
changing ``(K_h, B_h)`` with the hold's force fixed (the hand set-point moves to
``q + F/K_h``) leaves the equilibrium state unchanged and changes only the hand's rows of the
linear model. So :class:`HandLoop` linearises the diagram once per equilibrium and evaluates the
exact sampled-data loop for any ``(K_h, B_h)`` in about a millisecond; :meth:`HandLoop.scenario_for`
gives the nonlinear scenario (hand set-point) with that impedance and the same equilibrium,
which the tests simulate to check the predicted growth and decay.

* :func:`visited_holds` — the equilibria a scenario's hand trajectory dwells at.
* :func:`stiffness_intervals` — all stable intervals of ``K_h`` on a range, every crossing
  refined by Brent's method on the spectral radius, and every local extremum of the spectral
  radius on the grid searched for a crossing pair the grid stepped over.
* :func:`stability_map` — the spectral radius on a ``(K_h, B_h)`` grid.
"""

from __future__ import annotations

import copy
import dataclasses as dc
from typing import Sequence

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from analysis.lti.stability import critical_mode
from analysis.sampled_loop.equilibrium import Equilibrium, find_equilibrium
from analysis.sampled_loop.linearize import LoopJacobians, inert_states
from vtc_drake.config import Scenario

__all__ = [
    "Hold",
    "visited_holds",
    "HandLoop",
    "StiffnessIntervals",
    "HandRegion",
    "hand_region",
    "min_over_K",
    "stiffness_intervals",
    "stability_intervals",
    "stability_map",
    "hand_loops",
    "intervals_1d",
]


# ---------------------------------------------------------------------------------------------
# where the scenario rests


@dc.dataclass
class Hold:
    """An equilibrium the scenario's hand dwells at: its set-point, and whether it is in
    contact (the set-point lies beyond a wall)."""

    label: str
    hand_setpoint: list[float]
    in_contact: bool


def _beyond_wall(s: Scenario, q: Sequence[float]) -> bool:
    return any(w.side * (q[w.joint] - w.position) > 0.0 for w in s.walls)


def visited_holds(scenario: Scenario) -> list[Hold]:
    """Free space (the device's start, when it is outside every wall) and every hold of the
    hand's trajectory: consecutive waypoints at the same position, or the last waypoint.

    Only an impedance hand has holds; a force-profile human gives free space only.
    """
    s = scenario
    n = s.num_joints
    out: list[Hold] = []
    seen: list[list[float]] = []

    def add(q, why):
        q = [float(v) for v in q]
        if any(np.allclose(q, p, atol=1e-12) for p in seen):
            return
        seen.append(q)
        contact = _beyond_wall(s, q)
        joint = ", ".join(f"{v:g}" for v in q)
        label = (f"contact hold, hand set-point [{joint}] rad" if contact
                 else f"free space, hand at [{joint}] rad")
        out.append(Hold(label=label, hand_setpoint=q, in_contact=contact))

    add(list(s.device.q0)[:n], "start")
    if s.human.kind == "impedance":
        wps = [list(w[1:]) for w in s.human.waypoints]
        for a, b in zip(wps, wps[1:]):
            if np.allclose(a, b, atol=1e-12):
                add(a, "hold")
        add(wps[-1], "end")
    return out


# ---------------------------------------------------------------------------------------------
# the loop as a function of the hand's impedance


class HandLoop:
    """The exact sampled-data loop at one equilibrium, as a function of ``(K_h, B_h)``.

    The hand's force at the equilibrium is kept (the set-point moves with ``K_h``), so the
    equilibrium state and every other system's linearisation are those of ``equilibrium``;
    only the hand's Jacobian ``∂F_h/∂(q, q̇) = −(K_h, B_h)`` changes.
    """

    def __init__(self, equilibrium: Equilibrium, jacobians: LoopJacobians | None = None):
        s = equilibrium.scenario
        if s.human.kind != "impedance":
            raise ValueError(f"human.kind={s.human.kind!r}: the hand's impedance is defined "
                             "for an impedance human only")
        self.equilibrium = equilibrium
        self.J = J = jacobians or LoopJacobians(equilibrium)
        n = self.n = J.n
        self.T = J.T
        self._rows = J.y_off[("human", "human_torque")]
        self._cols = J.u_off[("human", "device_state")]
        K0 = np.diag(np.asarray(s.human.stiffness, float))
        B0 = np.diag(np.asarray(s.human.damping, float))
        blk = J.Dy[self._rows, self._cols]
        expect = np.hstack([-K0, -B0])
        if blk.shape[1] < 2 * n or not np.allclose(blk[:, : 2 * n], expect, atol=1e-12):
            raise RuntimeError("the human's linearisation is not −(K_h, B_h) on the device "
                               "state: HandLoop does not know this hand model")
        self.K0, self.B0 = np.diag(K0).copy(), np.diag(B0).copy()
        self.force = np.asarray(
            [s.human.stiffness[i] * (equilibrium.hand_setpoint[i] - equilibrium.q_device[i])
             for i in range(n)], float) if equilibrium.hand_setpoint is not None else np.zeros(n)
        self._aff = self._affine()
        # states nothing reads (logged values, a latched pulse): structural, the same for all K
        import control as ct

        A0 = self.A(self.K0, self.B0, reduce=False)
        sel, _ = J._select(["device_position", "device_velocity", "proxy_position"])
        C = sel @ np.linalg.solve(np.eye(J.nY) - J.Dy @ J.W, J.Cy)
        dead = set(inert_states(ct.ss(A0, np.zeros((A0.shape[0], 1)), C,
                                      np.zeros((C.shape[0], 1)), self.T)))
        self._keep = [i for i in range(A0.shape[0]) if i not in dead]

    def _vector(self, v, name) -> np.ndarray:
        a = np.asarray(v, float).reshape(-1)
        if a.size == 1:
            a = np.full(self.n, float(a[0]))
        if a.size != self.n or not np.isfinite(a).all() or (a < 0).any():
            raise ValueError(f"{name}={v!r} must be one finite value >= 0, or {self.n}")
        return a

    def _pieces(self, K, B) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tick map ``Tx`` and flow matrices ``(Ac, Acd)`` with the hand ``(K, B)`` (vectors),
        from the diagram's Jacobians with the hand's rows replaced."""
        J = self.J
        Dy = J.Dy.copy()
        r, c = self._rows, self._cols
        blk = Dy[r, c]
        blk[:, : 2 * self.n] = np.hstack([-np.diag(K), -np.diag(B)])
        Dy[r, c] = blk
        Jk = copy.copy(J)
        Jk.Dy = Dy
        Tx, _, Ac, Acd, _, _, _ = Jk.pieces(["human_torque"], [])
        return Tx, Ac, Acd

    def _affine(self):
        """The pieces are affine in the hand's gains when nothing algebraic loops back through
        the hand (its force only drives the device): ``P0 + Σ K_i P_Ki + Σ B_i P_Bi``, from
        ``2n + 1`` evaluations, checked at a third point; ``None`` if the check fails."""
        n = self.n
        z = np.zeros(n)
        P0 = self._pieces(z, z)
        basis = []
        for i in range(2 * n):
            e = np.zeros(2 * n)
            e[i] = 1.0
            Pi = self._pieces(e[:n], e[n:])
            basis.append(tuple(a - b for a, b in zip(Pi, P0)))
        rng = np.random.default_rng(0)
        Kt, Bt = rng.uniform(0.1, 3.0, n), rng.uniform(0.001, 0.2, n)
        direct = self._pieces(Kt, Bt)
        pred = self._combine(P0, basis, Kt, Bt)
        for a, b in zip(direct, pred):
            if not np.allclose(a, b, rtol=1e-9, atol=1e-9 * max(1.0, float(np.max(np.abs(a))))):
                return None
        return P0, basis

    @staticmethod
    def _combine(P0, basis, K, B):
        w = np.concatenate([K, B])
        return tuple(p0 + sum(wi * bi[k] for wi, bi in zip(w, basis) if wi != 0.0)
                     for k, p0 in enumerate(P0))

    def A(self, K, B, *, reduce: bool = True) -> np.ndarray:
        """Closed-loop one-period matrix with the hand ``(K_h, B_h)`` (scalars: every joint)."""
        K, B = self._vector(K, "K_h"), self._vector(B, "B_h")
        if self._aff is not None:
            Tx, Ac, Acd = self._combine(*self._aff, K, B)
        else:
            Tx, Ac, Acd = self._pieces(K, B)
        J = self.J
        nc, nd = J.smap.nc, J.smap.nd
        Phi, Gd, _ = J.zoh(Ac, Acd, np.zeros((nc, 0)), J.T)
        # x_d⁺ = Tx x; x_c⁺ = Φ x_c + Γd x_d⁺
        A = np.vstack([np.hstack([Phi, np.zeros((nc, nd))]) + Gd @ Tx, Tx])
        if reduce:
            A = A[np.ix_(self._keep, self._keep)]
        return A

    def spectral_radius(self, K, B) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.A(K, B)))))

    def critical(self, K, B) -> dict:
        return critical_mode(self.A(K, B), self.T)

    def scenario_for(self, K: float, B: float | None = None) -> tuple[Scenario, list[float]]:
        """The constant-hand scenario with ``K_h = K`` (every joint) and ``B_h = B`` whose
        equilibrium is this one: the set-point ``q + F/K`` (the hold's force ``F``)."""
        eq = self.equilibrium
        s = copy.deepcopy(eq.scenario)
        Kv = self._vector(K, "K_h")
        Bv = self.B0 if B is None else self._vector(B, "B_h")
        if np.any((Kv == 0) & (np.abs(self.force) > 0)):
            raise ValueError(f"K_h={K!r}: a hand with no stiffness cannot hold the force "
                             f"{self.force.tolist()} N m")
        with np.errstate(divide="ignore", invalid="ignore"):
            qh = np.where(Kv > 0, eq.q_device + self.force / np.where(Kv > 0, Kv, 1.0),
                          eq.q_device)
        s.human.stiffness = Kv.tolist()
        s.human.damping = Bv.tolist()
        s.human.waypoints = [[0.0, *qh.tolist()]]
        return s.validate(), qh.tolist()


# ---------------------------------------------------------------------------------------------
# every stable interval


@dc.dataclass
class StiffnessIntervals:
    """Stable intervals of the hand's stiffness ``K_h`` (same on every joint) at one hold.

    Attributes
    ----------
    hold : str
        Where (free space, or which contact hold).
    hand_force : list of float
        The hold's hand torque (N m), kept while ``K_h`` varies.
    B_h, eta : float
        The hand's damping (N m s/rad) and the coupling's inertia scaling.
    K_range : (float, float)
        The range searched (N m/rad).
    stable : list of (float, float)
        Every stable interval within ``K_range`` (the range's ends are ends of the search, not
        boundaries; see ``crossings`` for the boundaries).
    crossings : list of dict
        Every boundary: ``K``, ``becomes`` ("unstable" or "stable" as ``K_h`` grows), the
        critical mode's ``frequency_rad_s`` and ``rate_per_s`` just on the unstable side,
        ``bracket`` (the refined interval) and ``how`` ("sign change on the grid" or "found
        between grid points" for a pair the grid stepped over).
    grid_K, grid_rho : list of float
        The grid and its spectral radii (the evidence).
    resolution : float
        Largest grid step (N m/rad); every local extremum of the spectral radius on the grid is
        searched for crossings, so an interval is missed only if the spectral radius crosses 1
        twice between two grid points without a local extremum on the grid.
    equilibrium : dict
        Residuals and convergence of the hold's equilibrium; when it did not converge nothing
        else is filled in (``converged`` False, ``stable`` empty, ``note`` says so).
    """

    hold: str
    in_contact: bool
    hand_force: list[float]
    B_h: float
    eta: float
    K_range: tuple[float, float]
    stable: list[tuple[float, float]]
    crossings: list[dict]
    grid_K: list[float]
    grid_rho: list[float]
    resolution: float
    equilibrium: dict
    converged: bool
    marginal: list[float] = dc.field(default_factory=list)
    note: str = ""

    def sentence(self) -> str:
        """The verdict in words, e.g. "stable for K_h in [0, 0.286) N m/rad"."""
        if not self.converged:
            return f"{self.hold}: not verified ({self.note})"
        lo, hi = self.K_range

        def iv(a, b):
            left = "[" if a == lo and a not in self.marginal else "("
            right = "]" if b == hi and b not in self.marginal else ")"
            return f"{left}{a:.4g}, {b:.4g}{right}"

        if not self.stable:
            return f"{self.hold}: unstable for every K_h in [{lo:g}, {hi:g}] N m/rad"
        if len(self.stable) == 1 and self.stable[0] == (lo, hi) and not self.marginal:
            return f"{self.hold}: stable for every K_h in [{lo:g}, {hi:g}] N m/rad"
        parts = " and ".join(iv(a, b) for a, b in self.stable)
        return f"{self.hold}: stable for K_h in {parts} N m/rad (searched [{lo:g}, {hi:g}])"


#: |spectral radius − 1| at or below which a point is marginal (a mode on the unit circle)
MARGINAL = 1e-9


def _grid(lo: float, hi: float, n: int) -> np.ndarray:
    lin = np.linspace(lo, hi, n)
    a = max(lo, hi * 1e-4, 1e-12)
    log = np.geomspace(a, hi, n // 2) if hi > a else np.zeros(0)
    return np.unique(np.concatenate([lin, log]))


def intervals_1d(f, xs: np.ndarray, lo: float, hi: float, tol: float):
    """Every crossing of ``f = ρ − 1`` on ``[lo, hi]``, and the stable intervals between.

    ``f`` on the grid ``xs``; each sign change refined by Brent's method to ``tol``; each local
    extremum on the grid (a minimum above 0, a maximum below 0) searched by a bounded scalar
    search over its two neighbouring steps, and a pair of crossings refined where that search
    passes 0. Returns ``(f on the grid, crossings, stable intervals, marginal ends)``; each
    crossing is a dict with ``x``, ``becomes`` ("unstable" or "stable" as x grows),
    ``bracket`` and ``how``.
    """
    cross: list[dict] = []

    def add(a, b, how):
        x = brentq(f, a, b, xtol=tol)
        becomes = "unstable" if f(a) < 0 else "stable"
        cross.append({"x": float(x), "becomes": becomes, "bracket": (float(a), float(b)),
                      "how": how})

    vals = np.array([f(x) for x in xs])
    g = vals.copy()
    g[np.abs(g) <= MARGINAL] = 0.0  # on the unit circle: neither side
    for i in range(len(xs) - 1):
        if g[i] * g[i + 1] < 0.0:
            add(xs[i], xs[i + 1], "sign change on the grid")
        elif g[i + 1] == 0.0 and 0 < i + 1 < len(xs) - 1 and g[i] * g[i + 2] < 0.0:
            add(xs[i], xs[i + 2], "sign change on the grid")
    # a local extremum on the grid may hide two crossings between its neighbours
    for i in range(1, len(xs) - 1):
        a, b = xs[i - 1], xs[i + 1]
        if g[i] > 0 and g[i] <= g[i - 1] and g[i] <= g[i + 1]:
            r = minimize_scalar(f, bounds=(a, b), method="bounded", options={"xatol": tol})
            sgn = 1.0
        elif g[i] < 0 and g[i] >= g[i - 1] and g[i] >= g[i + 1]:
            r = minimize_scalar(lambda x: -f(x), bounds=(a, b), method="bounded",
                                options={"xatol": tol})
            sgn = -1.0
        else:
            continue
        if sgn * r.fun < -MARGINAL and not any(a <= c["x"] <= b for c in cross):
            fa, fm, fb = f(a), f(r.x), f(b)
            if fa * fm < 0.0 and abs(fa) > MARGINAL:
                add(a, r.x, "found between grid points")
            if fm * fb < 0.0 and abs(fb) > MARGINAL:
                add(r.x, b, "found between grid points")
    cross.sort(key=lambda c: c["x"])
    # an end of the range where the loop is only marginally stable (a mode on the unit circle:
    # with K_h = 0 nothing holds a free joint in place) is not part of a stable interval
    marginal = [x for x in (lo, hi) if abs(f(x)) <= MARGINAL]
    edges = [lo] + [c["x"] for c in cross] + [hi]
    stable = []
    for a, b in zip(edges, edges[1:]):
        if b > a and f(0.5 * (a + b)) < -MARGINAL:
            stable.append((float(a), float(b)))
    merged: list[tuple[float, float]] = []  # touching intervals (a tangency counted twice)
    for a, b in stable:
        if merged and abs(merged[-1][1] - a) <= tol:
            merged[-1] = (merged[-1][0], b)
        else:
            merged.append((a, b))
    return vals, cross, merged, marginal


def stiffness_intervals(
    loop: HandLoop,
    *,
    hold: str = "",
    B_h: float | None = None,
    K_range: tuple[float, float] = (0.0, 20.0),
    n_grid: int = 121,
    xtol: float = 1e-6,
) -> StiffnessIntervals:
    """Every stable interval of ``K_h`` in ``K_range`` at ``loop``'s equilibrium.

    The spectral radius ``ρ(K_h)`` of the exact sampled-data loop on a grid (``n_grid`` linear
    points plus half as many log-spaced ones); each sign change of ``ρ − 1`` refined by Brent's
    method to ``xtol·max(K)``; each local extremum on the grid (a minimum above 1, a maximum
    below 1) searched by a bounded scalar search over its two neighbouring steps, and a pair of
    crossings refined where the search passes 1.
    """
    eq = loop.equilibrium
    s = eq.scenario
    B = float(loop.B0[0] if B_h is None else B_h)
    lo, hi = (float(K_range[0]), float(K_range[1]))
    if not (0.0 <= lo < hi and np.isfinite(hi)):
        raise ValueError(f"K_range={K_range!r} must be 0 <= lo < hi < inf")
    eqd = {"residual_continuous": eq.residual_continuous,
           "residual_discrete": eq.residual_discrete, "converged": eq.converged}
    base = dict(hold=hold, in_contact=_beyond_wall(s, list(eq.hand_setpoint))
                if eq.hand_setpoint is not None else False,
                hand_force=loop.force.tolist(), B_h=B, eta=float(s.coupling.eta),
                K_range=(lo, hi), equilibrium=eqd)
    if not eq.converged:
        return StiffnessIntervals(stable=[], crossings=[], grid_K=[], grid_rho=[],
                                  resolution=float("nan"), converged=False,
                                  note=f"its equilibrium did not converge (residuals "
                                  f"{eq.residual_continuous:.2e}, {eq.residual_discrete:.2e})",
                                  **base)
    Ks = _grid(lo, hi, n_grid)
    f = lambda k: loop.spectral_radius(k, B) - 1.0  # noqa: E731
    g, cross, merged, marginal = intervals_1d(f, Ks, lo, hi, xtol * hi)
    rho = g + 1.0
    for c in cross:  # the critical mode just on the unstable side
        k_uns = (min(hi, c["x"] + xtol * hi) if c["becomes"] == "unstable"
                 else max(lo, c["x"] - xtol * hi))
        m = loop.critical(k_uns, B)
        c.update(K=c.pop("x"), frequency_rad_s=m["frequency_rad_s"], rate_per_s=m["rate_per_s"])
    note = "; ".join(f"K_h = {k:g}: marginally stable (spectral radius 1 to {MARGINAL:g}: a "
                     "mode on the unit circle), an open end of the interval" for k in marginal)
    return StiffnessIntervals(stable=merged, crossings=cross, grid_K=Ks.tolist(),
                              grid_rho=rho.tolist(), resolution=float(np.max(np.diff(Ks))),
                              converged=True, marginal=marginal, note=note, **base)


@dc.dataclass
class HandRegion:
    """The hands ``(K_h, B_h)`` (each the same on every joint) that keep the loop stable at
    one hold, as a verdict can state it.

    Attributes
    ----------
    hold : str
    K_nominal, B_nominal : float
        The scenario's hand (joint 0's values; the parametrisation sets every joint alike).
    nominal_stable : bool
        Whether the scenario's hand is inside the stable region (its spectral radius < 1).
    K_range, B_range : (float, float)
        The ranges searched.
    K_search : (float, float)
        The stiffness range over which "some K_h is stable" is judged for each B_h (from
        ``1e-3 K_range[1]``: at ``K_h = 0`` a free joint drifts, a mode on the unit circle).
    at_nominal_K : list of (float, float)
        Every stable interval of ``B_h`` at ``K_h = K_nominal``; ``crossings_at_nominal_K``
        its refined boundaries (``B``, ``becomes``, ``bracket``, ``how``).
    some_K_stable : list of (float, float)
        The ``B_h`` intervals for which some ``K_h`` in ``K_search`` is stable; outside them
        no hand stiffness in ``K_search`` keeps the loop stable. ``crossings_some_K`` the
        refined boundaries (``B``, ``becomes``), each a crossing of
        ``min_K ρ(K, B_h) = 1``.
    slices : list of dict
        ``B`` and the stable ``K_h`` intervals there (``stable``), at a few dampings.
    """

    hold: str
    K_nominal: float
    B_nominal: float
    nominal_stable: bool
    nominal_spectral_radius: float
    K_range: tuple[float, float]
    B_range: tuple[float, float]
    K_search: tuple[float, float]
    at_nominal_K: list[tuple[float, float]]
    crossings_at_nominal_K: list[dict]
    some_K_stable: list[tuple[float, float]]
    crossings_some_K: list[dict]
    slices: list[dict]

    def sentence(self) -> str:
        """The B_h side of the region in words (the K_h side is
        :meth:`StiffnessIntervals.sentence`)."""
        b0, b1 = self.B_range
        k0, k1 = self.K_search

        def ivs(xs):
            return " and ".join(f"[{a:.4g}, {b:.4g}]" if (a == b0 and b == b1) else
                                f"{'[' if a == b0 else '('}{a:.4g}, {b:.4g}{']' if b == b1 else ')'}"
                                for a, b in xs)

        at_k = (f"with K_h = {self.K_nominal:.4g} N m/rad (the scenario's), "
                + (f"stable for B_h in {ivs(self.at_nominal_K)} N m s/rad"
                   if self.at_nominal_K else "unstable for every B_h")
                + f" (searched [{b0:.4g}, {b1:.4g}])")
        none = _complement(self.some_K_stable, b0, b1)
        if not none:
            anyk = f"for every B_h in [{b0:.4g}, {b1:.4g}] some K_h in [{k0:.3g}, {k1:.3g}] is stable"
        else:
            anyk = (f"for B_h in {ivs(none)} N m s/rad no K_h in [{k0:.3g}, {k1:.3g}] N m/rad is "
                    "stable")
        return f"{at_k}; {anyk}"


def _complement(ivs, lo, hi):
    out, a = [], lo
    for x, y in ivs:
        if x > a:
            out.append((a, x))
        a = max(a, y)
    if a < hi:
        out.append((a, hi))
    return out


def min_over_K(loop: HandLoop, B: float, K_search: tuple[float, float], n: int = 25) -> float:
    """``min_K ρ(K, B) − 1`` over ``K_search``: the smallest spectral radius on a log grid,
    refined by a bounded scalar search between its neighbours."""
    k0, k1 = K_search
    Ks = np.unique(np.concatenate([np.geomspace(k0, k1, n), np.linspace(k0, k1, n // 2)]))
    v = np.array([loop.spectral_radius(k, B) for k in Ks])
    i = int(np.argmin(v))
    a, b = Ks[max(i - 1, 0)], Ks[min(i + 1, len(Ks) - 1)]
    best = float(v[i])
    if b > a:
        r = minimize_scalar(lambda k: loop.spectral_radius(k, B), bounds=(a, b),
                            method="bounded", options={"xatol": 1e-6 * k1})
        best = min(best, float(r.fun))
    return best - 1.0


def hand_region(loop: HandLoop, *, hold: str = "", K_range: tuple[float, float] = (0.0, 20.0),
                B_range: tuple[float, float] | None = None, n_grid: int = 41,
                xtol: float = 1e-6, slices: Sequence[float] | None = None) -> HandRegion:
    """The stable region of the hand's ``(K_h, B_h)`` at ``loop``'s hold: every stable
    interval of ``B_h`` at the scenario's ``K_h``; every boundary ``b*`` past which no
    ``K_h`` (in ``K_search``) is stable, each a refined crossing of ``min_K ρ(K, B) = 1``
    (:func:`min_over_K`); and the stable ``K_h`` intervals at a few dampings (``slices``).
    No boundary is read off a grid: the grids only bracket the crossings.
    """
    K0, B0 = float(loop.K0[0]), float(loop.B0[0])
    if B_range is None:
        B_range = (0.0, max(0.2, 5.0 * B0))
    lo, hi = float(B_range[0]), float(B_range[1])
    if not (0.0 <= lo < hi and np.isfinite(hi)):
        raise ValueError(f"B_range={B_range!r} must be 0 <= lo < hi < inf")
    K_search = (max(K_range[0], 1e-3 * K_range[1]), float(K_range[1]))
    Bs = _grid(lo, hi, n_grid)
    tol = xtol * hi
    _, cx, at_k, _ = intervals_1d(lambda b: loop.spectral_radius(K0, b) - 1.0, Bs, lo, hi, tol)
    Bc = np.unique(np.concatenate([np.linspace(lo, hi, 5), np.geomspace(max(lo, 1e-3 * hi), hi, 6)]))
    _, cm, some, _ = intervals_1d(lambda b: min_over_K(loop, b, K_search), Bc, lo, hi, tol)
    for c in cx + cm:
        c["B"] = c.pop("x")
    if slices is None:  # no damping, the scenario's, and a decade either side of it
        slices = [0.0, B0, *[b for b in (0.1 * B0, 10.0 * B0) if lo < b <= hi]]
        slices = sorted({round(float(b), 12) for b in slices})
    rows = []
    for b in slices:
        si = stiffness_intervals(loop, hold=hold, B_h=float(b), K_range=K_range, n_grid=41)
        rows.append({"B": float(b), "stable": si.stable,
                     "crossings": [c["K"] for c in si.crossings]})
    rho0 = loop.spectral_radius(K0, B0)
    return HandRegion(hold=hold, K_nominal=K0, B_nominal=B0, nominal_stable=bool(rho0 < 1.0),
                      nominal_spectral_radius=float(rho0), K_range=tuple(K_range),
                      B_range=(lo, hi), K_search=K_search, at_nominal_K=at_k,
                      crossings_at_nominal_K=cx, some_K_stable=some, crossings_some_K=cm,
                      slices=rows)


def stability_map(loop: HandLoop, K: Sequence[float], B: Sequence[float]) -> np.ndarray:
    """Spectral radius on the grid ``K × B`` (rows: ``K_h``, columns: ``B_h``)."""
    return np.array([[loop.spectral_radius(k, b) for b in B] for k in K])


def hand_loops(scenario: Scenario, *, eta: float | None = None,
               holds: Sequence[Hold] | None = None, known: dict | None = None):
    """``(hold, equilibrium, HandLoop or None)`` for every hold the scenario visits
    (:func:`visited_holds`), with the coupling's inertia scaling ``eta`` if given; the loop is
    None when the hold's equilibrium did not converge. ``known`` maps a hand set-point (tuple)
    to an ``(equilibrium, LoopJacobians)`` already found for this scenario (not with ``eta``)."""
    s = scenario
    if eta is not None:
        from vtc_drake.config import with_coupling

        s = copy.deepcopy(scenario)
        s.coupling = with_coupling(s.coupling, "transparent", eta=float(eta))
        s.validate()
    out = []
    known = {} if (known is None or eta is not None) else known
    for h in (visited_holds(s) if holds is None else holds):
        key = tuple(float(v) for v in h.hand_setpoint)
        e, J = known.get(key, (None, None))
        if e is None:
            e = find_equilibrium(s, hand_setpoint=h.hand_setpoint)
        out.append((h, e, HandLoop(e, J) if e.converged else None))
    return out


def stability_intervals(
    scenario: Scenario,
    *,
    B_h: float | None = None,
    eta: float | None = None,
    K_range: tuple[float, float] = (0.0, 20.0),
    n_grid: int = 121,
) -> list[StiffnessIntervals]:
    """Every stable interval of ``K_h`` at every hold the scenario visits, with the hand's
    damping ``B_h`` (default: the scenario's) and the coupling's ``eta`` (default: the
    scenario's). A hold whose equilibrium did not converge is returned not verified."""
    out = []
    for h, e, loop in hand_loops(scenario, eta=eta):
        if loop is None:
            out.append(StiffnessIntervals(
                hold=h.label, in_contact=h.in_contact, hand_force=[], B_h=float(
                    e.scenario.human.damping[0] if B_h is None else B_h),
                eta=float(e.scenario.coupling.eta), K_range=tuple(K_range), stable=[],
                crossings=[], grid_K=[], grid_rho=[], resolution=float("nan"),
                equilibrium={"residual_continuous": e.residual_continuous,
                             "residual_discrete": e.residual_discrete, "converged": False},
                converged=False, note=f"its equilibrium did not converge (residuals "
                f"{e.residual_continuous:.2e}, {e.residual_discrete:.2e})"))
            continue
        out.append(stiffness_intervals(loop, hold=h.label, B_h=B_h, K_range=K_range,
                                       n_grid=n_grid))
    return out
