"""The loop's Z-width: which walls ``(K, B)`` stay stable, and passive, when they are rendered
through this coupling on this device.

The textbook Z-width (:mod:`analysis.lti.zwidth`) is Colgate's region for a spring-damper applied
*directly* to a device of damping ``b``: ``K T/2 + B <= b``. In vtc-drake a wall never touches
the device: it acts on the proxy, and the device feels it through the coupling. So the region
a user can render is the loop's own. For each wall ``(K, B)`` on a grid, at the analysed
contact hold:

* the wall's position is moved so that the same contact force holds the same rest
  (penetration ``λ/K``): the equilibrium state is unchanged, only the wall's rows of the linear
  model change, so no equilibrium is solved again;
* **stable**: the exact sampled-data loop with the scenario's hand has spectral radius < 1
  (:func:`~analysis.sampled_loop.loop_passivity.closed_loop`, every state kept);
* **passive (Colgate)**: the environment seen by the device through the coupling
  (:func:`~analysis.sampled_loop.loop_passivity.environment_tf`: coupling + proxy + wall, the transparent
  coupling's force estimate frozen) is stable, has no negative static stiffness
  (:func:`~analysis.sampled_loop.loop_passivity.static_stiffness`), and the device's damping ``b_d`` (per
  joint) meets Colgate's condition for it (:func:`~analysis.sampled_loop.loop_passivity.colgate_index`
  ≤ 0).

:func:`loop_zwidth` returns the grid; :func:`wall_cell` evaluates one wall exactly.
"""

from __future__ import annotations

import copy
import dataclasses as dc
from typing import Sequence

import numpy as np

from analysis.sampled_loop.equilibrium import Equilibrium
from analysis.sampled_loop.hand_stability import HandLoop
from analysis.sampled_loop.linearize import LoopJacobians
from analysis.sampled_loop.loop_passivity import (
    UNSTABLE_MODULUS,
    closed_loop,
    colgate_index,
    environment_tf,
    negative_stiffness,
    static_stiffness,
    system_stability,
)

__all__ = ["WallCell", "LoopZWidth", "wall_cell", "loop_zwidth", "contact_wall"]


@dc.dataclass
class WallCell:
    """One wall ``(K, B)`` rendered through the loop."""

    K: float
    B: float
    spectral_radius: float
    stable: bool
    colgate_extra_damping: float
    environment_stable: bool  # stable, and no negative static stiffness
    passive: bool

    @property
    def region(self) -> str:
        if self.passive and self.stable:
            return "stable and passive"
        if self.stable:
            return "stable, not passive"
        if self.passive:
            return "passive (Colgate), loop unstable"
        return "unstable"


@dc.dataclass
class LoopZWidth:
    """The grid: ``cells[i][j]`` is the wall ``(K[i], B[j])``."""

    wall: int
    joint: int
    K: list[float]
    B: list[float]
    cells: list[list[WallCell]]
    hand: dict
    note: str

    def regions(self) -> list[list[str]]:
        return [[c.region for c in row] for row in self.cells]


def contact_wall(eq: Equilibrium) -> int | None:
    """The index of the first joint wall the equilibrium's proxy penetrates (None if none)."""
    s = eq.scenario
    q = eq.q_proxy
    for i, w in enumerate(s.walls):
        if w.side * (q[w.joint] - w.position) > 0.0:
            return i
    return None


def _with_wall(eq: Equilibrium, i: int, K: float, B: float) -> Equilibrium:
    """``eq`` with wall ``i`` of stiffness ``K`` and damping ``B``, moved so that the same
    force holds the proxy where it rests."""
    s = copy.deepcopy(eq.scenario)
    w = s.walls[i]
    lam = float(eq.x[eq.names.index(f"proxy.lam{i}")])
    depth0 = w.side * (eq.q_proxy[w.joint] - w.position)
    if not (lam > 0.0 and depth0 > 0.0):
        raise ValueError(f"walls[{i}] carries no force at this equilibrium (force {lam:g}, "
                         f"penetration {depth0:g})")
    # the rest's penetration under the same force: λ = K d (no velocity at rest)
    d = depth0 * (w.stiffness / K)
    w.stiffness, w.damping = float(K), float(B)
    w.position = float(eq.q_proxy[w.joint] - w.side * d)
    return dc.replace(eq, scenario=s)


def wall_cell(eq: Equilibrium, i: int, K: float, B: float, *, hand=None) -> WallCell:
    """Wall ``i`` as ``(K, B)``: the loop's spectral radius with the hand ``(K_h, B_h)``
    (``hand``; default the scenario's) and Colgate's condition for the environment."""
    e = _with_wall(eq, i, K, B)
    J = LoopJacobians(e)
    if hand is None:  # the scenario's hand: the closed loop as linearised
        A = np.asarray(closed_loop(e, J).A, float)
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
    else:
        rho = HandLoop(e, J).spectral_radius(*hand)
    H = environment_tf(e, jacobians=J)
    env = system_stability(H, H)
    nu = float(colgate_index(H, e.scenario.device.damping, method="sweep").b_min)
    ok_env = bool(env["stable"]) and not negative_stiffness(static_stiffness(H))
    return WallCell(K=float(K), B=float(B), spectral_radius=float(rho), stable=bool(rho < 1.0),
                    colgate_extra_damping=nu, environment_stable=ok_env,
                    passive=bool(ok_env and nu <= 0.0))


def loop_zwidth(eq: Equilibrium, K: Sequence[float], B: Sequence[float], *,
                wall: int | None = None) -> LoopZWidth:
    """Every wall ``(K[i], B[j])`` at the equilibrium's contact with joint wall ``wall``
    (default: the one it penetrates)."""
    i = contact_wall(eq) if wall is None else wall
    if i is None:
        raise ValueError("the equilibrium touches no joint wall: the loop's Z-width is drawn "
                         "at a contact with one")
    cells = [[wall_cell(eq, i, float(k), float(b)) for b in B] for k in K]
    s = eq.scenario
    return LoopZWidth(
        wall=i, joint=int(s.walls[i].joint), K=[float(k) for k in K], B=[float(b) for b in B],
        cells=cells,
        hand={"K_h": list(map(float, s.human.stiffness)), "B_h": list(map(float, s.human.damping))},
        note=(f"walls[{i}] (joint {s.walls[i].joint}) as (K, B), moved so the same contact "
              "force holds the same rest; stable: the sampled-data loop with the scenario's "
              f"hand, spectral radius < 1; passive: Colgate's condition (b_d per joint) for the "
              "environment through the coupling"
              + (" with the human-force estimate frozen" if s.coupling.kind == "transparent"
                 else "") + f", that environment stable (|z| <= {UNSTABLE_MODULUS:g})"))
