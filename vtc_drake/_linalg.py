"""Small dense linear algebra that works for float and for AutoDiffXd/Expression (object) arrays.

The float path calls LAPACK through numpy; the object path is plain arithmetic so that gradients
propagate (used when a system is scalar-converted for linearisation).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["is_float", "solve", "inv", "SpdSqrt", "sqrtm_and_rate", "expm"]


def is_float(*arrays) -> bool:
    """True when every array has a floating (non-object) dtype."""
    return all(np.asarray(a).dtype != object for a in arrays)


def solve(A, b):
    """Solve ``A x = b`` (``b`` a vector or a matrix)."""
    if is_float(A, b):
        if A.shape == (2, 2):  # closed form: LAPACK's call overhead dominates at this size
            a11, a12, a21, a22 = A[0, 0], A[0, 1], A[1, 0], A[1, 1]
            det = a11 * a22 - a12 * a21
            if det != 0.0 and abs(det) > 1e-14 * (abs(a11 * a22) + abs(a12 * a21)):
                inv = np.array([[a22, -a12], [-a21, a11]]) / det
                return inv @ b
        return np.linalg.solve(A, b)
    return _solve_object(np.asarray(A, dtype=object), np.asarray(b, dtype=object))


def inv(A):
    """Matrix inverse."""
    if is_float(A):
        return np.linalg.inv(A)
    n = len(A)
    return _solve_object(np.asarray(A, dtype=object), np.eye(n, dtype=object) + 0.0)


def _solve_object(A, b):
    """Gaussian elimination with partial pivoting on object arrays (small n only)."""
    n = A.shape[0]
    vec = b.ndim == 1
    B = b.reshape(n, -1).copy()
    A = A.copy()
    for col in range(n):
        try:
            piv = max(range(col, n), key=lambda r: abs(_value(A[r, col])))
        except (TypeError, RuntimeError, ValueError):
            piv = col  # symbolic entries: no numeric pivoting (our matrices are SPD)
        if piv != col:
            A[[col, piv]] = A[[piv, col]]
            B[[col, piv]] = B[[piv, col]]
        p = A[col, col]
        for r in range(col + 1, n):
            f = A[r, col] / p
            A[r, col:] = A[r, col:] - f * A[col, col:]
            B[r] = B[r] - f * B[col]
    X = np.empty_like(B)
    for r in range(n - 1, -1, -1):
        acc = B[r].copy()
        for c in range(r + 1, n):
            acc = acc - A[r, c] * X[c]
        X[r] = acc / A[r, r]
    return X[:, 0] if vec else X


def _value(x):
    v = getattr(x, "value", None)
    return float(v()) if callable(v) else float(x)


class SpdSqrt:
    """``R = M^{1/2}`` and ``R_inv = M^{-1/2}`` of a symmetric positive definite ``M``, with
    :meth:`rate` giving ``d/dt M^{1/2}`` from ``d/dt M`` (the Sylvester equation
    ``R X + X R = Mdot``). Float input uses one ``eigh``; object input a Denman-Beavers
    iteration and a Kronecker-form solve, so AutoDiff gradients propagate.
    """

    __slots__ = ("R", "R_inv", "_U", "_s")

    def __init__(self, M):
        if is_float(M) and M.shape == (2, 2):
            # closed form: R = (M + sI)/t, s = sqrt(det M), t = sqrt(tr M + 2s)
            a, b, d = float(M[0, 0]), 0.5 * float(M[0, 1] + M[1, 0]), float(M[1, 1])
            det = a * d - b * b
            if not (a > 0.0 and det > 0.0):
                raise ValueError(f"mass matrix is not positive definite: {M.tolist()}")
            s = math.sqrt(det)
            t = math.sqrt(a + d + 2.0 * s)
            r11, r12, r22 = (a + s) / t, b / t, (d + s) / t
            self._U = None
            self._s = (r11, r12, r22)
            self.R = np.array([[r11, r12], [r12, r22]])
            self.R_inv = np.array([[r22, -r12], [-r12, r11]]) / s  # det R = sqrt(det M)
        elif is_float(M):
            lam, U = np.linalg.eigh(M)
            if not lam[0] > 0.0:
                raise ValueError(f"mass matrix is not positive definite (eigenvalues {lam})")
            s = np.sqrt(lam)
            self._U, self._s = U, s
            self.R = (U * s) @ U.T
            self.R_inv = (U / s) @ U.T
        else:
            M = np.asarray(M, dtype=object)
            n = M.shape[0]
            Y = M.copy()
            Z = np.eye(n, dtype=object) + 0.0
            # fixed iteration count: the same smooth map for every call
            for _ in range(40):
                Yi, Zi = inv(Y), inv(Z)
                Y, Z = 0.5 * (Y + Zi), 0.5 * (Z + Yi)
            self._U = self._s = None
            self.R, self.R_inv = Y, Z

    def rate(self, Mdot):
        """Solve ``R X + X R = Mdot`` for ``X``."""
        if self._U is None and isinstance(self._s, tuple) and is_float(Mdot):
            # 2x2, symmetric Mdot: X = [[x, y], [y, w]] from three linear equations
            r11, r12, r22 = self._s
            m11, m12, m22 = Mdot[0, 0], 0.5 * (Mdot[0, 1] + Mdot[1, 0]), Mdot[1, 1]
            tr = r11 + r22
            # 2 r11 x + 2 r12 y = m11;  r12 x + tr y + r12 w = m12;  2 r12 y + 2 r22 w = m22
            y = (m12 - 0.5 * r12 * (m11 / r11 + m22 / r22)) / (tr - r12 * r12 * (1.0 / r11 + 1.0 / r22))
            x = (0.5 * m11 - r12 * y) / r11
            w = (0.5 * m22 - r12 * y) / r22
            return np.array([[x, y], [y, w]])
        if self._U is not None and is_float(Mdot):
            U, s = self._U, self._s
            return U @ ((U.T @ Mdot @ U) / (s[:, None] + s[None, :])) @ U.T
        R = self.R
        n = R.shape[0]
        eye = np.eye(n)
        K = np.kron(eye, R) + np.kron(R.T, eye)
        x = solve(K.astype(object), np.asarray(Mdot, dtype=object).reshape(-1, order="F"))
        return x.reshape((n, n), order="F")


def sqrtm_and_rate(M, Mdot):
    """Return ``(R, R_inv, R_dot)``: ``M^{1/2}``, ``M^{-1/2}`` and the solution of
    ``R X + X R = Mdot``."""
    f = SpdSqrt(M)
    return f.R, f.R_inv, f.rate(Mdot)


def expm(A):
    """``exp(A)`` of a small square matrix by scaling and squaring of a degree-12 Taylor
    series (``‖A/2^s‖₁ ≤ 1/2``, truncation below 3e-14 relative). Float and object
    (AutoDiff) arrays; :func:`vtc_drake.kernels.expm` is the compiled twin of this code."""
    A = np.asarray(A)
    n = A.shape[0]
    nrm = max((sum(abs(_value(A[i, j])) for i in range(n)) for j in range(n)), default=0.0)
    s = 0
    while nrm > 0.5:
        nrm *= 0.5
        s += 1
    As = A * (0.5**s)
    E = np.eye(n) + As
    term = As
    for k in range(2, 13):
        term = (term @ As) * (1.0 / k)
        E = E + term
    for _ in range(s):
        E = E @ E
    return E
