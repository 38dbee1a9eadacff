"""Passive decomposition of two manipulators into locked and shape systems (docs/model.md, Couplings).

    φ = (M1 + M2)^{-1} M2,   v_L = (I − φ) q̇1 + φ q̇2,   v_E = q̇1 − q̇2
    S = [[I − φ, φ], [I, −I]],   S^{-1} = [[I, φ], [I, −(I − φ)]]
    M_L = M1 + M2,   M_E = φᵀ M1 φ + (φᵀ − I) M2 (φ − I)
    C_L = C1 + C2,   C_LE = C1 φ − C2 (I − φ) + M_L φ̇,   C_EL = φᵀ C1 − (I − φᵀ) C2
    C_E = φᵀ C1 φ + (I − φᵀ) C2 (I − φ) + (φᵀ M1 − (I − φᵀ) M2) φ̇
    φ̇ = M_L^{-1} (Ṁ2 − Ṁ_L φ),   Ṁ_L = Ṁ1 + Ṁ2

All functions accept float arrays and numpy object arrays (e.g. of ``AutoDiffXd``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import inv as _drake_inv

__all__ = ["PassiveDecomposition", "decode_controls", "passive_decomposition", "transform_forces"]


def _is_float(*arrays: np.ndarray) -> bool:
    return all(np.asarray(a).dtype.kind in "fiub" for a in arrays)


def _solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A^{-1} B``: ``np.linalg.solve`` for float, ``pydrake.math.inv`` otherwise."""
    if _is_float(A, B):
        return np.linalg.solve(A, B)
    if _is_float(A):
        return np.linalg.inv(A) @ B
    return _drake_inv(A) @ B


@dataclass(frozen=True, eq=False)
class PassiveDecomposition:
    """Locked (L) and shape (E) system matrices of a device (1) / proxy (2) pair.

    ``S`` and ``S_inv`` are (2n, 2n); every other field is (n, n).
    """

    phi: np.ndarray
    phidot: np.ndarray
    S: np.ndarray
    S_inv: np.ndarray
    M_L: np.ndarray
    M_E: np.ndarray
    C_L: np.ndarray
    C_LE: np.ndarray
    C_EL: np.ndarray
    C_E: np.ndarray

    def velocities(self, v1: np.ndarray, v2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(v_L, v_E) = ((I − φ) q̇1 + φ q̇2, q̇1 − q̇2)``."""
        v1 = np.asarray(v1)
        v2 = np.asarray(v2)
        return v1 - self.phi @ (v1 - v2), v1 - v2


def passive_decomposition(
    M1: np.ndarray,
    M2: np.ndarray,
    C1: np.ndarray,
    C2: np.ndarray,
    M1dot: np.ndarray,
    M2dot: np.ndarray,
) -> PassiveDecomposition:
    """Passive decomposition of ``M1 q̈1 + C1 q̇1 = T1 + F1`` and ``M2 q̈2 + C2 q̇2 = T2 + F2``.

    Parameters
    ----------
    M1, M2 : (n, n) arrays
        Mass matrices of the device and the proxy.
    C1, C2 : (n, n) arrays
        Their Christoffel-form Coriolis matrices.
    M1dot, M2dot : (n, n) arrays
        Their mass-matrix rates ``Ṁ = Σ_k ∂M/∂q_k q̇_k``.

    Returns
    -------
    PassiveDecomposition
    """
    M1, M2, C1, C2, M1dot, M2dot = (np.asarray(x) for x in (M1, M2, C1, C2, M1dot, M2dot))
    n = M1.shape[0]
    for name, X in (
        ("M1", M1),
        ("M2", M2),
        ("C1", C1),
        ("C2", C2),
        ("M1dot", M1dot),
        ("M2dot", M2dot),
    ):
        if X.shape != (n, n):
            raise ValueError(f"{name} has shape {X.shape}, expected ({n}, {n})")
    eye = np.eye(n)
    M_L = M1 + M2
    Mdot_L = M1dot + M2dot
    # One solve for M_L^{-1} [M2, Ṁ2, Ṁ_L]; φ̇ = M_L^{-1} Ṁ2 − (M_L^{-1} Ṁ_L) φ.
    X = _solve(M_L, np.hstack([M2, M2dot, Mdot_L]))
    phi = X[:, :n]
    phidot = X[:, n : 2 * n] - X[:, 2 * n :] @ phi
    phiT = phi.T
    I_phi = eye - phi
    I_phiT = I_phi.T
    M_E = phiT @ (M1 @ phi) + I_phiT @ (M2 @ I_phi)
    C_L = C1 + C2
    C_LE = C1 @ phi - C2 @ I_phi + M_L @ phidot
    C_EL = phiT @ C1 - I_phiT @ C2
    C_E = phiT @ (C1 @ phi) + I_phiT @ (C2 @ I_phi) + (phiT @ M1 - I_phiT @ M2) @ phidot
    S = np.empty((2 * n, 2 * n), dtype=phi.dtype)
    S[:n, :n] = I_phi
    S[:n, n:] = phi
    S[n:, :n] = eye
    S[n:, n:] = -eye
    S_inv = np.empty((2 * n, 2 * n), dtype=phi.dtype)
    S_inv[:n, :n] = eye
    S_inv[:n, n:] = phi
    S_inv[n:, :n] = eye
    S_inv[n:, n:] = -I_phi
    return PassiveDecomposition(
        phi=phi,
        phidot=phidot,
        S=S,
        S_inv=S_inv,
        M_L=M_L,
        M_E=M_E,
        C_L=C_L,
        C_LE=C_LE,
        C_EL=C_EL,
        C_E=C_E,
    )


def transform_forces(
    phi: np.ndarray, F1: np.ndarray, F2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(F_L; F_E) = S^{-T} (F1; F2)``: ``F_L = F1 + F2``, ``F_E = φᵀ F1 − (I − φᵀ) F2``."""
    phi = np.asarray(phi)
    F1 = np.asarray(F1)
    F2 = np.asarray(F2)
    return F1 + F2, phi.T @ (F1 + F2) - F2


def decode_controls(
    phi: np.ndarray, T_L: np.ndarray, T_E: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(T1; T2) = Sᵀ (T_L; T_E)``: ``T1 = (I − φᵀ) T_L + T_E``, ``T2 = φᵀ T_L − T_E``."""
    phi = np.asarray(phi)
    T_L = np.asarray(T_L)
    T_E = np.asarray(T_E)
    phiT_TL = phi.T @ T_L
    return T_L - phiT_TL + T_E, phiT_TL - T_E
