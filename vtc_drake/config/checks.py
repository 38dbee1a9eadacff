"""The checks every config field is made of: one value, a per-joint list, a gain matrix.
Each raises :class:`~vtc_drake.errors.ConfigError` naming the field's path and the value.

No ``from __future__ import annotations`` here: Drake's YAML loader reads the dataclasses'
field types (``GainMatrix.rows``) as objects, not strings."""

import dataclasses as dc
import math
from typing import Union

import numpy as np

from vtc_drake.errors import ConfigError

__all__ = ["GainMatrix", "as_gain", "collect_errors", "finite", "matrix_or_diag", "nonneg",
           "positive", "vector"]


# ---------------------------------------------------------------------------------------------
# validation helpers


def collect_errors(*checks) -> None:
    """Run every check; raise one :class:`ConfigError` with all their messages."""
    errors = []
    for check in checks:
        try:
            check()
        except ConfigError as e:
            errors.append(str(e))
    if errors:
        raise ConfigError("\n".join(errors))


def finite(path: str, x) -> float:
    if isinstance(x, (bool, np.bool_)):
        raise ConfigError(f"{path}={x!r} must be a number, not true/false")
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}={x!r} must be a number") from None
    if not math.isfinite(v):
        raise ConfigError(f"{path}={x!r} must be finite")
    return v


def positive(path: str, x) -> float:
    v = finite(path, x)
    if v <= 0.0:
        raise ConfigError(f"{path}={x!r} must be > 0")
    return v


def nonneg(path: str, x) -> float:
    v = finite(path, x)
    if v < 0.0:
        raise ConfigError(f"{path}={x!r} must be >= 0")
    return v


def vector(path: str, xs, n: int | None = None, check=finite) -> list[float]:
    if isinstance(xs, np.ndarray):
        xs = xs.tolist()
    if isinstance(xs, (str, bytes)) or not hasattr(xs, "__len__"):
        raise ConfigError(f"{path}={xs!r} must be a list of numbers")
    if n is not None and len(xs) != n:
        raise ConfigError(f"{path}={list(xs)!r} must have {n} entries (one per joint), has {len(xs)}")
    return [check(f"{path}[{i}]", x) for i, x in enumerate(xs)]


@dc.dataclass
class GainMatrix:
    """A full n x n gain, where a per-joint list means the diagonal:
    ``K_vc: !GainMatrix {rows: [[0.14, 0.01], [0.01, 0.12]]}`` (from Python a nested list or
    an array works too; it is stored as this)."""

    rows: list[list[float]] = dc.field(default_factory=list)


#: a gain of the coupling: per-joint values (the diagonal) or a :class:`GainMatrix`
Gain = Union[list[float], GainMatrix]


def as_gain(x):
    """A gain in its stored form: a nested list or a 2-D array becomes a :class:`GainMatrix`,
    an array a list."""
    if isinstance(x, np.ndarray):
        x = x.tolist()
    if isinstance(x, (list, tuple)) and x and all(isinstance(r, (list, tuple, np.ndarray))
                                                   for r in x):
        return GainMatrix(rows=[[float(v) for v in r] for r in x])
    return x


def matrix_or_diag(path: str, xs, n: int, *, psd: bool) -> np.ndarray:
    """A gain given as a per-joint list (diagonal), as a :class:`GainMatrix` or as an n x n
    nested list."""
    if isinstance(xs, GainMatrix):
        xs = xs.rows
    if isinstance(xs, np.ndarray):
        xs = xs.tolist()
    if not isinstance(xs, (list, tuple)):
        raise ConfigError(f"{path}={xs!r} must be {n} numbers (diagonal) or a {n}x{n} matrix")
    if len(xs) == n and all(not hasattr(x, "__len__") for x in xs):
        d = vector(path, xs, n, nonneg if psd else finite)
        return np.diag(d)
    if len(xs) != n or any(not hasattr(r, "__len__") or len(r) != n for r in xs):
        raise ConfigError(f"{path}={xs!r} must be {n} numbers (diagonal) or a {n}x{n} matrix")
    K = np.array([[finite(f"{path}[{i}][{j}]", x) for j, x in enumerate(r)] for i, r in enumerate(xs)])
    if psd:
        if not np.allclose(K, K.T, rtol=1e-12, atol=1e-15):
            raise ConfigError(f"{path}={xs!r} must be symmetric")
        lam = np.linalg.eigvalsh(K)
        if lam[0] < -1e-12 * max(1.0, abs(lam[-1])):
            raise ConfigError(f"{path}={xs!r} must be positive semidefinite (eigenvalues {lam})")
    return K
