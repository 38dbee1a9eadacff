"""Abstract manipulator model: ``M(q) q̈ + C(q, q̇) q̇ = τ`` (gravity apart).

Every model gives the mass matrix ``M(q)`` and its partial derivatives ``∂M/∂q_k``; from those
the base class derives ``Ṁ(q, v)``, the Christoffel-form Coriolis matrix ``C(q, v)`` (with
``Ṁ − 2C`` skew-symmetric) and the bias ``C(q, v) v``. Gravity is not in ``C v``: every model
gives its potential ``V(q) = −Σ_i m_i gᵀ p_i(q)`` and generalized gravity force
``τ_g(q) = −∂V/∂q`` for a gravity vector ``g`` (m/s², the base frame) on request
(:meth:`ManipulatorModel.gravity_torque`), which the device adds to its equation.
See docs/model.md, Device and Gravity.
"""

from __future__ import annotations

import abc

import numpy as np

__all__ = ["ManipulatorModel", "coriolis_from_partials", "gravity_vector",
           "mass_matrix_rate_from_partials"]


def is_symbolic(a) -> bool:
    """Whether an object array holds ``pydrake.symbolic`` expressions (not comparable: no
    pivoting)."""
    a = np.asarray(a)
    if a.dtype != object or a.size == 0:
        return False
    return type(a.flat[0]).__module__.startswith("pydrake.symbolic")


def gravity_vector(g) -> np.ndarray:
    """``g`` as a float 3-vector (m/s², the arm's base frame), checked."""
    arr = np.asarray(g, dtype=float)
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise ValueError(f"gravity={g!r} must be a finite 3-vector (m/s²)")
    return arr


def _rate_and_coriolis(dM, v):
    from vtc_drake.servo import kernels
    dM, v = np.asarray(dM), np.asarray(v)
    eq = kernels.impl(dM, v)
    if eq is kernels.compiled:
        return eq.rate_and_coriolis(np.asarray(dM, float), np.asarray(v, float))
    return eq.rate_and_coriolis(np.asarray(dM, dtype=object), np.asarray(v, dtype=object))


def mass_matrix_rate_from_partials(dM: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``Ṁ = Σ_k dM[k] v_k`` for ``dM`` of shape (n, n, n) with ``dM[k] = ∂M/∂q_k``
    (:func:`vtc_drake.servo.equations.rate_and_coriolis`)."""
    return _rate_and_coriolis(dM, v)[0]


def coriolis_from_partials(dM: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Christoffel-form Coriolis matrix from the mass-matrix partials,
    ``C_ij = Σ_k ½ (∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i) v_k``
    (:func:`vtc_drake.servo.equations.rate_and_coriolis`)."""
    return _rate_and_coriolis(dM, v)[1]


class ManipulatorModel(abc.ABC):
    """A fully actuated manipulator ``M(q) q̈ + C(q, q̇) q̇ = τ`` with ``n`` joints.

    Subclasses implement :meth:`mass_matrix`, :meth:`mass_matrix_partials`, :meth:`scaled`,
    :meth:`potential_energy` and :meth:`gravity_torque`; the rest has default implementations
    from the partials.
    """

    n: int

    @abc.abstractmethod
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Symmetric positive definite ``M(q)``, shape (n, n)."""

    @abc.abstractmethod
    def mass_matrix_partials(self, q: np.ndarray) -> np.ndarray:
        """``dM`` of shape (n, n, n) with ``dM[k] = ∂M/∂q_k``."""

    @abc.abstractmethod
    def scaled(self, factor: float) -> ManipulatorModel:
        """Same kinematics, every mass and inertia multiplied by ``factor`` (> 0)."""

    @abc.abstractmethod
    def potential_energy(self, q: np.ndarray, g) -> object:
        """The gravitational potential ``V(q) = −Σ_i m_i gᵀ p_i(q)`` (J) of the links' centres
        of mass ``p_i`` (base frame) in the uniform field ``g`` (m/s², a 3-vector in the base
        frame, e.g. ``(0, 0, −9.81)`` for z up). A scalar of ``q``'s type."""

    @abc.abstractmethod
    def gravity_torque(self, q: np.ndarray, g) -> np.ndarray:
        """The generalized gravity force ``τ_g(q) = −∂V/∂q = Σ_i m_i J_iᵀ g``, shape (n,):
        what gravity does to the joints, so that ``M q̈ + C q̇ = τ + τ_g(q)``. A controller
        compensates it by commanding ``−τ_g`` of its *estimated* model."""

    def mass_matrix_rate(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``Ṁ(q, v) = Σ_k ∂M/∂q_k v_k``, shape (n, n)."""
        return mass_matrix_rate_from_partials(self.mass_matrix_partials(q), np.asarray(v))

    def coriolis_matrix(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Christoffel-form ``C(q, v)``, shape (n, n); ``Ṁ − 2C`` is skew-symmetric."""
        return coriolis_from_partials(self.mass_matrix_partials(q), np.asarray(v))

    def solve_mass(self, q: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``M(q)^{-1} w`` (float, AutoDiffXd or Expression; :func:`vtc_drake.servo.equations.solve`);
        forward dynamics is ``solve_mass(q, τ − C q̇)``."""
        from vtc_drake.servo import kernels
        M = self.mass_matrix(q)
        w = np.asarray(w)
        eq = kernels.impl(M, w)
        if eq is kernels.compiled:
            return eq.solve_vec(np.asarray(M, float), np.asarray(w, float))
        M = np.asarray(M, dtype=object)
        return eq.solve_vec(M, np.asarray(w, dtype=object), not is_symbolic(M))

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """``q̈ = M(q)^{-1} (τ − C(q, v) v)``."""
        return self.solve_mass(q, np.asarray(tau) - self.bias(q, v))

    def bias(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Velocity product terms ``C(q, v) v``, shape (n,)."""
        v = np.asarray(v)
        return self.coriolis_matrix(q, v) @ v

    def dynamics_terms(
        self, q: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(M, Ṁ, C)`` at ``(q, v)``, sharing one evaluation of the partials."""
        Mdot, C = _rate_and_coriolis(self.mass_matrix_partials(q), v)
        return self.mass_matrix(q), Mdot, C

    @staticmethod
    def _check_factor(factor: float) -> float:
        f = float(factor)
        if not np.isfinite(f) or f <= 0.0:
            raise ValueError(f"factor={factor!r} must be finite and > 0")
        return f
