"""Velocity estimators from sampled positions: the discrete transfer functions a servo's
velocity estimate is made of (one place; the simulated servo's estimator, the analysis and
the closed-form conditions all read them from here).

Every estimator is a causal discrete transfer function ``H(z)`` from position to velocity in
powers of ``z⁻¹``, ``H = (Σ b_i z⁻ⁱ)/(Σ a_i z⁻ⁱ)``:

* the backward difference ``(1 − z⁻¹)/T``;
* the backward difference through a digital Butterworth low-pass of order 1 or 2 (the
  bilinear transform with the cut-off prewarped, so ``|F(e^{jω_c T})| = 1/√2`` exactly at the
  cut-off ``ω_c = 2π f_c``, and ``F(1) = 1``). For order 1, with ``W = tan(π f_c T)``::

      F(z) = W (1 + z⁻¹) / ((1 + W) + (W − 1) z⁻¹)

* any differentiator given by its coefficients.
"""

from __future__ import annotations

import numpy as np
import scipy.signal

__all__ = ["backward_difference", "lowpass", "filtered_difference", "estimator_coefficients",
           "estimator_state_space", "steady_state"]


def backward_difference(T: float) -> tuple[np.ndarray, np.ndarray]:
    """``(b, a)`` of ``(1 − z⁻¹)/T``."""
    return np.array([1.0, -1.0]) / T, np.array([1.0])


def lowpass(order: int, cutoff_hz: float, T: float) -> tuple[np.ndarray, np.ndarray]:
    """``(b, a)`` of the digital Butterworth low-pass of ``order`` (1 or 2), cut-off
    ``cutoff_hz`` below the Nyquist rate ``1/(2T)``, unit DC gain (``scipy.signal.butter``:
    the bilinear transform with the cut-off prewarped)."""
    if order not in (1, 2):
        raise ValueError(f"order={order!r} must be 1 or 2")
    if not 0.0 < cutoff_hz < 0.5 / T:
        raise ValueError(f"cutoff_hz={cutoff_hz!r} must be in (0, 1/(2T) = {0.5 / T!r})")
    b, a = scipy.signal.butter(order, cutoff_hz, btype="low", fs=1.0 / T)
    return np.asarray(b, float), np.asarray(a, float)


def filtered_difference(order: int, cutoff_hz: float, T: float) -> tuple[np.ndarray, np.ndarray]:
    """``(b, a)`` of the backward difference followed by :func:`lowpass`."""
    bd, ad = backward_difference(T)
    bf, af = lowpass(order, cutoff_hz, T)
    return np.convolve(bd, bf), np.convolve(ad, af)


def estimator_coefficients(estimator, T: float) -> tuple[np.ndarray, np.ndarray]:
    """``(b, a)`` of an estimator config (``kind`` ``backward_difference``,
    ``filtered_difference`` with ``order`` and ``cutoff``, or ``discrete_tf`` with
    ``numerator`` and ``denominator``), ``a_0 = 1``."""
    kind = estimator.kind
    if kind == "backward_difference":
        b, a = backward_difference(T)
    elif kind == "filtered_difference":
        b, a = filtered_difference(int(estimator.order), float(estimator.cutoff), T)
    elif kind == "discrete_tf":
        b = np.asarray(estimator.numerator, float)
        a = np.asarray(estimator.denominator, float)
    else:
        raise ValueError(f"estimator kind={kind!r} is not known")
    return b / a[0], a / a[0]


def estimator_state_space(b, a) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A state-space realisation ``x⁺ = A x + B u``, ``y = C x + D u`` of ``(b, a)`` (powers of
    ``z⁻¹``; SISO), of order ``max(len(a), len(b)) − 1``."""
    b = np.asarray(b, float)
    a = np.asarray(a, float)
    r = max(len(a), len(b)) - 1
    num = np.concatenate([b, np.zeros(r + 1 - len(b))])  # in z: b_0 z^r + ... + b_r
    den = np.concatenate([a, np.zeros(r + 1 - len(a))])
    if r == 0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[num[0] / den[0]]])
    A, B, C, D = scipy.signal.tf2ss(num, den)
    return (np.asarray(A, float), np.asarray(B, float).reshape(r, 1),
            np.asarray(C, float).reshape(1, r), np.asarray(D, float).reshape(1, 1))


def steady_state(A, B, u: float) -> np.ndarray:
    """The state at rest under a constant input ``u``: ``(I − A)⁻¹ B u``."""
    r = A.shape[0]
    if r == 0:
        return np.zeros(0)
    return np.linalg.solve(np.eye(r) - A, B[:, 0] * u)
