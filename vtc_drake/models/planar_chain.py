"""Closed-form planar n-link revolute serial chain (in the base frame's x-y plane).

Absolute angles ``θ_i = Σ_{j≤i} q_j``; link ``i``'s centre of mass is at
``p_i = Σ_{j<i} l_j e(θ_j) + r_i e(θ_i)`` with ``e(θ) = (cos θ, sin θ)``, and

    M(q) = Σ_i m_i J_iᵀ J_i + I_i j_iᵀ j_i.

Writing ``A[i, j] = l_j`` (j < i), ``r_i`` (j = i), 0 (j > i), ``W = Aᵀ diag(m) A`` and
``T[j, k] = 1`` for ``j ≥ k`` (else 0), the mass matrix is

    M(q) = Tᵀ (W ∘ cos(θ_j − θ_j')) T + M_I,      M_I[k, l] = Σ_{i ≥ max(k, l)} I_i,

and since ``∂θ_j/∂q_k = T[j, k]``,

    ∂M/∂q_k = −Tᵀ (W ∘ sin(θ_j − θ_j') ∘ (T[j, k] − T[j', k])) T.

Gravity ``g`` (base frame): with ``μ = Aᵀ m`` (``μ_j = m_j r_j + l_j Σ_{i>j} m_i``, the mass
moment carried by absolute angle j), ``V(q) = −Σ_j μ_j (g_x cos θ_j + g_y sin θ_j)`` and
``τ_g = −∂V/∂q = Tᵀ w``, ``w_j = μ_j (g_y cos θ_j − g_x sin θ_j)`` (``g_z`` lies along the
joint axes and does nothing).

All methods accept float arrays and numpy object arrays of ``AutoDiffXd`` or ``Expression``.
``M`` and ``∂M/∂q`` come from :func:`vtc_drake.servo.equations.chain_terms` (compiled for floats);
for two links the derived terms (``Ṁ``, ``C``, ``M⁻¹ w``, ``C q̇``) are the scalar closed forms
of the paper's ``Y1, Y2, Y3, X``, in any scalar type.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .base import ManipulatorModel, gravity_vector

__all__ = ["ClosedFormPlanarChain", "validate_chain_parameters"]


def _as_float_list(name: str, values: Sequence[float]) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}={values!r} must be a sequence of real numbers") from err
    if arr.ndim != 1:
        raise ValueError(f"{name}={values!r} must be a 1-D sequence, got shape {arr.shape}")
    for i, x in enumerate(arr):
        if not math.isfinite(x):
            raise ValueError(f"{name}[{i}]={float(x)!r} must be finite")
    return arr


def validate_chain_parameters(
    masses: Sequence[float],
    inertias: Sequence[float],
    lengths: Sequence[float],
    coms: Sequence[float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Check and convert planar-chain parameters; returns float arrays (m, I, l, r).

    Raises
    ------
    ValueError
        Naming the field and value: a non-positive mass, a negative inertia, a non-positive
        length, a centre of mass outside ``[0, length]``, NaN/inf, mismatched list lengths, or
        a last link with zero inertia about its joint (``M`` would be singular).
    """
    m = _as_float_list("masses", masses)
    inertia = _as_float_list("inertias", inertias)
    length = _as_float_list("lengths", lengths)
    n = m.size
    if n < 1:
        raise ValueError(f"masses={masses!r} must have at least one link")
    for name, arr in (("inertias", inertia), ("lengths", length)):
        if arr.size != n:
            raise ValueError(
                f"{name} has {arr.size} entries but masses has {n}: the lists must match"
            )
    if coms is None:
        r = 0.5 * length
    else:
        r = _as_float_list("coms", coms)
        if r.size != n:
            raise ValueError(f"coms has {r.size} entries but masses has {n}: the lists must match")
    for i in range(n):
        if m[i] <= 0.0:
            raise ValueError(f"masses[{i}]={float(m[i])!r} must be > 0")
        if inertia[i] < 0.0:
            raise ValueError(f"inertias[{i}]={float(inertia[i])!r} must be >= 0")
        if length[i] <= 0.0:
            raise ValueError(f"lengths[{i}]={float(length[i])!r} must be > 0")
        if not 0.0 <= r[i] <= length[i]:
            raise ValueError(
                f"coms[{i}]={float(r[i])!r} must be in [0, lengths[{i}]={float(length[i])!r}]"
            )
    if inertia[-1] + m[-1] * r[-1] ** 2 <= 0.0:
        raise ValueError(
            f"inertias[{n - 1}]={float(inertia[-1])!r} with coms[{n - 1}]={float(r[-1])!r}: "
            "the last link has zero inertia about its joint, so M(q) would be singular"
        )
    return m, inertia, length, r


def _is_float_array(x: np.ndarray) -> bool:
    return x.dtype.kind in "fiub"


class ClosedFormPlanarChain(ManipulatorModel):
    """Planar revolute serial chain with closed-form ``M(q)`` and ``∂M/∂q``.

    Parameters
    ----------
    masses : sequence of float
        Link masses [kg], each > 0.
    inertias : sequence of float
        Link inertias about each link's centre of mass (z axis) [kg m²], each ≥ 0.
    lengths : sequence of float
        Link lengths (joint to next joint) [m], each > 0.
    coms : sequence of float, optional
        Distance of each link's centre of mass from its proximal joint [m], in
        ``[0, length]``. Default: ``length / 2``.
    """

    def __init__(
        self,
        masses: Sequence[float],
        inertias: Sequence[float],
        lengths: Sequence[float],
        coms: Sequence[float] | None = None,
    ) -> None:
        m, inertia, length, r = validate_chain_parameters(masses, inertias, lengths, coms)
        n = m.size
        self.n = n
        self.masses = m
        self.inertias = inertia
        self.lengths = length
        self.coms = r
        for arr in (m, inertia, length, r):
            arr.setflags(write=False)

        A = np.tril(np.broadcast_to(length, (n, n)), k=-1) + np.diag(r)
        W = A.T @ (m[:, None] * A)
        T = np.tril(np.ones((n, n)))
        # M_I[k, l] = Σ_{i ≥ max(k, l)} I_i
        tail = np.cumsum(inertia[::-1])[::-1]
        M_I = tail[np.maximum.outer(np.arange(n), np.arange(n))]
        # D[k, j, j'] = T[j, k] − T[j', k]
        D = T.T[:, :, None] - T.T[:, None, :]
        self._W = W
        self._T = T
        self._Tt = np.ascontiguousarray(T.T)
        self._M_I = M_I
        self._WD = -W[None, :, :] * D  # ∂G/∂q_k = _WD[k] ∘ sin(θ_j − θ_j')
        self._mu = A.T @ m  # μ_j: the mass moment about joint j carried along θ_j
        if n == 2:
            X = W[0, 1]
            Y3 = W[1, 1] + M_I[1, 1]
            Y2 = Y3
            Y1 = W[0, 0] + W[1, 1] + M_I[0, 0]
            self._Y = (float(Y1), float(Y2), float(Y3), float(X))
        else:
            self._Y = None

    def __repr__(self) -> str:
        return (
            f"ClosedFormPlanarChain(masses={self.masses.tolist()}, "
            f"inertias={self.inertias.tolist()}, lengths={self.lengths.tolist()}, "
            f"coms={self.coms.tolist()})"
        )

    # ------------------------------------------------------------------ helpers
    def _check_shape(self, name: str, x: np.ndarray) -> None:
        if x.shape != (self.n,):
            raise ValueError(f"{name} has shape {x.shape}, expected ({self.n},)")

    def _trig(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        theta = np.cumsum(q)
        return np.cos(theta), np.sin(theta)

    # ------------------------------------------------------------------ API
    def two_link_constants(self) -> tuple[float, float, float, float]:
        """``(Y1, Y2, Y3, X)`` with ``M = [[Y1 + 2X cos q2, Y2 + X cos q2], [Y2 + X cos q2, Y3]]``.

        Only for ``n == 2``. For this chain ``Y2 == Y3``.
        """
        if self._Y is None:
            raise ValueError(f"two_link_constants needs n == 2, this chain has n={self.n}")
        return self._Y

    def _terms(self, q):
        """``(M, ∂M/∂q)`` by :func:`vtc_drake.servo.equations.chain_terms` (compiled for float q)."""
        from vtc_drake.servo import kernels
        q = np.asarray(q)
        self._check_shape("q", q)
        if _is_float_array(q):
            return kernels.chain_tables_terms(self.kernel_tables(), q.astype(float))
        return kernels.impl(q).chain_terms(self._W, self._T, self._Tt, self._M_I, self._WD,
                                           np.asarray(q, dtype=object))

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        return self._terms(q)[0]

    def mass_matrix_partials(self, q: np.ndarray) -> np.ndarray:
        return self._terms(q)[1]

    # two links: the derived terms in closed form (any scalar type: float, AutoDiffXd,
    # Expression, which then stays compact), from the paper's Y1, Y2, Y3, X
    def _two(self, q, v=None):
        q = np.asarray(q)
        self._check_shape("q", q)
        if v is not None:
            v = np.asarray(v)
            self._check_shape("v", v)
        return self._Y, np.cos(q[1]), -self._Y[3] * np.sin(q[1]), v

    @staticmethod
    def _arr(rows, like):
        """``rows`` as a float array when ``like`` is a float, else an object array."""
        return np.array(rows, dtype=float if isinstance(like, (float, np.floating)) else object)

    def mass_matrix_rate(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        if self._Y is None:
            return super().mass_matrix_rate(q, v)
        _, _, h, v = self._two(q, v)
        a = h * v[1]
        return self._arr([[2.0 * a, a], [a, 0.0 * a]], a)

    def coriolis_matrix(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        if self._Y is None:
            return super().coriolis_matrix(q, v)
        _, _, h, v = self._two(q, v)
        return self._arr([[h * v[1], h * (v[0] + v[1])], [-h * v[0], 0.0 * h]], h * v[0])

    def solve_mass(self, q: np.ndarray, w: np.ndarray) -> np.ndarray:
        if self._Y is None:
            return super().solve_mass(q, w)
        (Y1, Y2, Y3, X), c2, _, w = self._two(q, w)
        m11 = Y1 + 2.0 * X * c2
        m12 = Y2 + X * c2
        det = m11 * Y3 - m12 * m12
        return self._arr([(Y3 * w[0] - m12 * w[1]) / det, (m11 * w[1] - m12 * w[0]) / det],
                         det * w[0])

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        q, v, tau = np.asarray(q), np.asarray(v), np.asarray(tau)
        if self.n > 2 and _is_float_array(q) and _is_float_array(v) and _is_float_array(tau):
            self._check_shape("q", q)
            self._check_shape("v", v)
            from vtc_drake.servo import kernels
            return kernels.chain_forward_dynamics(self.kernel_tables(), q.astype(float),
                                                  v.astype(float), tau.astype(float))
        return super().forward_dynamics(q, v, tau)

    def kernel_tables(self) -> np.ndarray:
        """The constant tables ``[W, T, Tᵀ, M_I, ∂G/∂q_0..n−1]`` packed for the compiled
        kernels (:func:`vtc_drake.servo.kernels.chain_tables_terms`)."""
        tables = getattr(self, "_kernel_tables", None)
        if tables is None:
            n = self.n
            tables = np.empty((4 + n, n, n))
            tables[0], tables[1], tables[2], tables[3] = self._W, self._T, self._Tt, self._M_I
            tables[4:] = self._WD
            self._kernel_tables = tables
        return tables

    def bias(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        if self._Y is None:
            return super().bias(q, v)
        _, _, h, v = self._two(q, v)
        return self._arr([h * v[1] * (2.0 * v[0] + v[1]), -h * v[0] * v[0]], h * v[0])

    def dynamics_terms(
        self, q: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._Y is None:
            return super().dynamics_terms(q, v)
        return self.mass_matrix(q), self.mass_matrix_rate(q, v), self.coriolis_matrix(q, v)

    def _gravity_terms(self, q, g):
        q = np.asarray(q)
        self._check_shape("q", q)
        g = gravity_vector(g)
        if not _is_float_array(q):
            q = np.asarray(q, dtype=object)
        c, s = self._trig(q)
        return self._mu, g, c, s

    def potential_energy(self, q: np.ndarray, g) -> object:
        """``V(q) = −Σ_j μ_j (g_x cos θ_j + g_y sin θ_j)`` (module docstring); any scalar type."""
        mu, g, c, s = self._gravity_terms(q, g)
        v = -(mu * (g[0] * c + g[1] * s)).sum()
        return float(v) if isinstance(v, (float, np.floating)) else v

    def gravity_torque(self, q: np.ndarray, g) -> np.ndarray:
        """``τ_g = Tᵀ w``, ``w_j = μ_j (g_y cos θ_j − g_x sin θ_j)``: joint k carries the
        links beyond it (a reversed cumulative sum); any scalar type."""
        mu, g, c, s = self._gravity_terms(q, g)
        w = mu * (g[1] * c - g[0] * s)
        return np.cumsum(w[::-1])[::-1]

    def forward_kinematics(self, q: np.ndarray) -> np.ndarray:
        """Joint positions, shape (n + 1, 2): the base (origin), then each link's distal end."""
        q = np.asarray(q, dtype=float)
        self._check_shape("q", q)
        c, s = self._trig(q)
        pts = np.zeros((self.n + 1, 2))
        pts[1:, 0] = np.cumsum(self.lengths * c)
        pts[1:, 1] = np.cumsum(self.lengths * s)
        return pts

    def scaled(self, factor: float) -> ClosedFormPlanarChain:
        f = self._check_factor(factor)
        return ClosedFormPlanarChain(self.masses * f, self.inertias * f, self.lengths, self.coms)
