"""Contact rows: the scenario's joint walls as the servo's constant rows, and the table of
one tick's rows (the walls', then the objects' from :class:`~vtc_drake.models.geometry.ProxyGeometry`).

A row is what :func:`vtc_drake.servo.equations.walls_engage` takes: the columns ``W_*`` of
:mod:`vtc_drake.servo.equations`, then the wall's normal in joint space.
"""

from __future__ import annotations

import dataclasses as dc
from typing import TYPE_CHECKING

import numpy as np

from vtc_drake.errors import ConfigError
from vtc_drake.servo import kernels

if TYPE_CHECKING:  # the annotation only
    from vtc_drake.models.geometry import ProxyGeometry

__all__ = ["Wall", "check_walls", "contact_table", "wall_table"]


@dc.dataclass(frozen=True)
class Wall:
    """Inside when ``side · (q[joint] − position) > 0``; penalty
    ``λ = stiffness · depth + damping · depth_rate``, applied only while ``λ > 0``."""

    joint: int
    position: float
    side: int = 1
    stiffness: float = 20.0
    damping: float = 0.03
    onset: bool = True
    pulse_gain: float = 0.0
    pulse_ticks: int = 0

    @classmethod
    def from_config(cls, cfg, period: float) -> "Wall":
        o = cfg.onset
        return cls(
            joint=cfg.joint,
            position=cfg.position,
            side=cfg.side,
            stiffness=cfg.stiffness,
            damping=cfg.damping,
            onset=o.enabled,
            pulse_gain=o.pulse_gain if o.enabled else 0.0,
            pulse_ticks=int(round(o.pulse_duration / period)) if o.enabled else 0,
        )


def check_walls(walls, n: int) -> tuple:
    """The walls as a tuple, each checked against ``n`` joints (errors name the wall)."""
    walls = tuple(walls)
    for i, w in enumerate(walls):
        if not 0 <= w.joint < n:
            raise ConfigError(f"walls[{i}].joint={w.joint!r} must be in [0, {n})")
        if w.side not in (1, -1):
            raise ConfigError(f"walls[{i}].side={w.side!r} must be +1 or -1")
        if w.stiffness < 0 or w.damping < 0:
            raise ConfigError(f"walls[{i}] stiffness and damping must be >= 0")
    return walls


def wall_table(walls, n: int) -> np.ndarray:
    """The walls as the float table of :func:`vtc_drake.servo.equations.walls_engage` (one row per
    wall; columns ``W_*`` of :mod:`vtc_drake.servo.equations`)."""
    walls = tuple(walls)
    table = np.zeros((len(walls), kernels.W_J + n))
    for j, w in enumerate(walls):
        table[j, : kernels.W_J] = [w.side * w.position, w.stiffness, w.damping, float(w.onset),
                                   w.pulse_gain, w.pulse_ticks, max(1, w.pulse_ticks)]
        table[j, kernels.W_J + w.joint] = w.side
    return np.ascontiguousarray(table)


def contact_table(walls: np.ndarray, geometry: "ProxyGeometry | None", q) -> np.ndarray:
    """The contact rows of one tick, as both servos take them: the walls' constant rows, then
    the objects' at the proxy's ``q`` (:meth:`~vtc_drake.models.geometry.ProxyGeometry.rows_of_scalar`, so AutoDiff
    ``q`` gives rows with derivatives). ``q`` None gives inert object rows; so does a
    non-finite ``q`` on SceneGraph's path (no query at NaN). The closed forms take a NaN
    ``q`` to NaN rows, which the servo tick's own input check refuses before any arithmetic.
    """
    if geometry is None:
        return walls
    if q is None:
        rows = geometry.inert_rows()
    else:
        q = np.asarray(q)
        if not geometry.fast:
            qf = q if q.dtype != object else np.array([a.value() for a in q])
            if not np.isfinite(qf).all():
                rows = geometry.inert_rows()
                return np.vstack((walls, rows)) if len(walls) else rows
        rows = geometry.rows_of_scalar(q)
    return np.vstack((walls, rows)) if len(walls) else rows
