"""Helpers shared by the LeafSystems (scalar-type generic)."""

from __future__ import annotations

import numpy as np

from vtc_drake.params import ConfigError

__all__ = ["as_vector", "as_square", "clip", "check_n"]


def as_vector(name: str, x, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,):
        raise ConfigError(f"{name} has shape {np.shape(x)}, expected ({n},)")
    if np.isnan(a).any():
        raise ConfigError(f"{name}={a.tolist()!r} contains NaN")
    return a


def as_square(name: str, x, n: int) -> np.ndarray:
    """A gain given as a scalar, a per-joint vector (diagonal) or an n x n matrix."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        a = a * np.eye(n)
    elif a.ndim == 1:
        if a.shape != (n,):
            raise ConfigError(f"{name} has shape {a.shape}, expected ({n},) or ({n}, {n})")
        a = np.diag(a)
    if a.shape != (n, n):
        raise ConfigError(f"{name} has shape {a.shape}, expected ({n}, {n})")
    if not np.isfinite(a).all():
        raise ConfigError(f"{name}={a.tolist()!r} must be finite")
    return a


def clip(x: np.ndarray, lim: np.ndarray) -> np.ndarray:
    """Per-joint saturation to [-lim, lim]; works for float and AutoDiffXd arrays."""
    if x.dtype != object:
        return np.clip(x, -lim, lim)
    out = x.copy()
    for i in range(len(x)):
        if x[i] > lim[i]:
            out[i] = x[i] * 0.0 + lim[i]
        elif x[i] < -lim[i]:
            out[i] = x[i] * 0.0 - lim[i]
    return out


def check_n(name: str, model, n: int) -> None:
    if model.n != n:
        raise ConfigError(f"{name} has {model.n} joints, expected {n}")
