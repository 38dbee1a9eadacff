"""Z-width: the set of passive virtual walls ``H(z) = K + B (1 - z^{-1})/T`` for a device damping.

For that wall Colgate's condition (see :mod:`analysis.lti.passivity`) gives exactly
``b_min = K T/2 + |B|``, so the passive region is ``K <= K_max(B) = 2 (b - |B|)/T``.
:func:`zwidth_map` evaluates the passive mask on a (K, B) grid by that closed form, by the
frequency sweep, or by the KYP LMI (per grid cell), for cross-checking.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import control as ct
import numpy as np

from analysis.lti.passivity import min_device_damping

__all__ = ["ZWidthMap", "wall", "zwidth_boundary", "zwidth_map"]


def _check_bT(b: float, T: float) -> None:
    if not (np.isfinite(T) and T > 0):
        raise ValueError(f"T={T!r} must be > 0")
    if not np.isfinite(b):
        raise ValueError(f"b={b!r} must be finite")


def wall(K: float, B: float, T: float) -> ct.TransferFunction:
    """The sampled wall ``H(z) = K + B (1 - z^{-1})/T = ((K + B/T) z - B/T) / z``."""
    if not (np.isfinite(T) and T > 0):
        raise ValueError(f"T={T!r} must be > 0")
    return ct.tf([K + B / T, -B / T], [1.0, 0.0], T)


def zwidth_boundary(b: float, T: float, B: float | np.ndarray) -> np.ndarray:
    """Largest passive wall stiffness ``K_max(B) = 2 (b - |B|)/T`` (N m/rad).

    Negative values mean no stiffness ``K >= 0`` is passive at that damping ``B``.
    """
    _check_bT(b, T)
    return 2.0 * (b - np.abs(np.asarray(B, dtype=float))) / T


@dataclass
class ZWidthMap:
    """A passivity map over a (K, B) grid.

    Attributes
    ----------
    K, B : ndarray
        Grid vectors (lengths n_K, n_B).
    passive : ndarray of bool, shape (n_K, n_B)
        ``passive[i, j]``: the wall ``(K[i], B[j])`` satisfies ``b >= b_min`` (non-strict).
    b_min : ndarray, shape (n_K, n_B)
        The required damping per cell, by ``method``.
    K_max : ndarray, shape (n_B,)
        Closed-form boundary :func:`zwidth_boundary` at ``B``.
    b, T : float
    method : str
    elapsed_s : float
        Wall-clock time to compute the map.
    """

    K: np.ndarray
    B: np.ndarray
    passive: np.ndarray
    b_min: np.ndarray
    K_max: np.ndarray
    b: float
    T: float
    method: str
    elapsed_s: float


def zwidth_map(
    b: float,
    T: float,
    K_range: tuple[float, float],
    B_range: tuple[float, float],
    n_K: int = 50,
    n_B: int = 50,
    method: Literal["closed_form", "sweep", "lmi"] = "closed_form",
    *,
    n_freq: int = 512,
    rtol: float = 1e-9,
) -> ZWidthMap:
    """Passive region of the wall ``K + B (1 - z^{-1})/T`` for device damping ``b``.

    Parameters
    ----------
    b : float
        Device damping (N m s/rad).
    T : float
        Sampling period (s).
    K_range, B_range : (float, float)
        Closed intervals for the linear grids.
    n_K, n_B : int
        Grid sizes.
    method : {"closed_form", "sweep", "lmi"}
        ``"closed_form"``: ``K T/2 + |B|``; ``"sweep"``: :func:`min_device_damping` with
        ``method="sweep"`` per cell (vectorised over frequency, ``n_freq`` points);
        ``"lmi"``: the KYP LMI per cell (cached DPP problem, slow: ~ms per cell).
    rtol : float
        A cell is passive iff ``b_min <= b (1 + rtol)`` (guards round-off on the boundary).

    Returns
    -------
    ZWidthMap
    """
    _check_bT(b, T)
    for name, r in (("K_range", K_range), ("B_range", B_range)):
        if len(r) != 2 or not (np.isfinite(r[0]) and np.isfinite(r[1])) or r[1] < r[0]:
            raise ValueError(f"{name}={r!r} must be (lo, hi) with lo <= hi")
    for name, v in (("n_K", n_K), ("n_B", n_B)):
        if int(v) != v or v < 1:
            raise ValueError(f"{name}={v!r} must be a positive integer")
    if method not in ("closed_form", "sweep", "lmi"):
        raise ValueError(f"method={method!r} must be 'closed_form', 'sweep' or 'lmi'")
    Kg = np.linspace(K_range[0], K_range[1], int(n_K))
    Bg = np.linspace(B_range[0], B_range[1], int(n_B))
    t0 = time.perf_counter()
    if method == "closed_form":
        bmin = Kg[:, None] * T / 2.0 + np.abs(Bg)[None, :]
    else:
        bmin = np.empty((Kg.size, Bg.size))
        for i, K in enumerate(Kg):
            for j, B in enumerate(Bg):
                r = min_device_damping(
                    wall(K, B, T), method="sweep" if method == "sweep" else "lmi", n_freq=n_freq
                )
                bmin[i, j] = (
                    r.b_min
                    if r.status in ("optimal", "optimal_inaccurate", "infeasible")
                    else np.nan
                )
    elapsed = time.perf_counter() - t0
    passive = bmin <= b * (1.0 + rtol) + 1e-300
    return ZWidthMap(
        K=Kg,
        B=Bg,
        passive=passive,
        b_min=bmin,
        K_max=zwidth_boundary(b, T, Bg),
        b=float(b),
        T=float(T),
        method=method,
        elapsed_s=elapsed,
    )
