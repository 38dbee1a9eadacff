"""Closed-form device conditions for a sampled 1-DOF virtual wall, and an exact route to check
them (docs/analysis.md, "Closed-form device conditions", has the derivations).

The setting: a device of mass ``m`` and physical damping ``b`` touched by a human; the servo
samples the position ``x_k`` every ``T`` s and renders the wall
``H(z) = z^{-d} (K + B F(z) (1 - z^{-1})/T)`` (backward-difference velocity through the
low-pass ``F``, ``d`` whole ticks of delay); the torque is held over one period, applied
``frac T`` after the tick (``0 <= frac < 1``: a compute delay). ``H`` is the torque that
*opposes* the motion (``tau_k = H(z) x_k`` pushes the device back).

Closed forms (status as proved in the docs and checked in tests/unit/test_device_bounds.py):

* :func:`colgate_bound` ``K T/2 + |B|``: exact (Colgate & Schenkel 1997).
* :func:`filter_damping_factors`, :func:`filtered_bound`: exact,
  ``b_min = K T/2 + B rho_minus(F)`` for ``B >= 0`` and ``K T/2 + |B| rho_plus(F)`` for
  ``B < 0``, ``rho_minus = -min Re{e^{-j theta} F}``, ``rho_plus = max Re{e^{-j theta} F}``
  (``rho_minus = tanh(pi f_c T)`` for the matched first-order filter).
  :func:`filtered_bound_sufficient` ``K T/2 + |B| ||F||_inf``: sufficient.
* :func:`exact_damping_bound`: exact ``b_min`` of any rational stable ``H`` with a whole and a
  fractional delay, as the largest of finitely many values (the ends of ``[0, pi/T]`` and the
  real roots of one polynomial in ``cos(omega T)``).
* :func:`delay_bounds`: the low-frequency and Nyquist necessary conditions, the exact value
  and a sufficient closed form for the delayed, filtered wall.
* :func:`abbott_okamura_bound`: the quantised wall with Coulomb friction,
  ``K <= min(2 b/T, 2 f_c/Delta)``: exact (necessary and sufficient) for a pure spring.
* :func:`stability_limit_low_frequency` ``K < (b + B_h + B)/(T (d + frac + 1/2))``: the
  largest stable stiffness in the limit ``b T/m -> 0`` (a stability, not a passivity, limit).

Exact route: :func:`device_loop` (the sampled-data loop, ``control.StateSpace``, ``dt = T``),
:func:`stable_stiffness_intervals` (every stable interval of ``K``), :func:`port_damping`
(the smallest passive device damping: :func:`~analysis.lti.passivity.min_device_damping` for
``frac = 0``, the lifted frequency test :func:`lifted_damping` otherwise) and, for the
quantised wall, :func:`quantised_wall_min_cycle` (a negative-cycle search over sampled
motions on a position grid).

This module imports nothing of vtc_drake.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import control as ct
import numpy as np
import scipy.linalg
import scipy.signal
from numpy.polynomial import chebyshev as cheb
from scipy.optimize import brentq, minimize_scalar

from analysis.lti.estimators import lowpass
from analysis.lti.lmi import check_discrete, freqresp, ss_data
from analysis.lti.passivity import colgate_function, min_device_damping
from analysis.lti.stability import spectral_radius

__all__ = [
    "DampingBound",
    "DelayBounds",
    "PortDamping",
    "QuantisedWallBound",
    "StableIntervals",
    "FILTER_METHODS",
    "abbott_okamura_bound",
    "colgate_bound",
    "colgate_cos_polynomials",
    "damping_function",
    "delay_bound",
    "delay_bounds",
    "device_loop",
    "estimator_tf",
    "exact_damping_bound",
    "filter_damping_factors",
    "filter_peak_gain",
    "filtered_bound",
    "filtered_bound_sufficient",
    "lifted_damping",
    "lowpass_tf",
    "port_damping",
    "quantised_wall_k_max_on_grid",
    "quantised_wall_min_cycle",
    "stability_limit_low_frequency",
    "stable_intervals",
    "stable_stiffness_intervals",
    "wall_tf",
]

#: Discretisations of the low-pass: ``"tustin"`` (default, the project's velocity estimator:
#: the bilinear transform with the cut-off prewarped, zeros at ``z = -1``; with
#: ``zeta = 1/sqrt(2)`` it is ``scipy.signal.butter``) and ``"matched"`` (poles ``e^{s_i T}``,
#: every zero at ``z = 0``: order 1 is the exponential average
#: ``v_f,k = a v_f,k-1 + (1 - a) v_k``, ``a = e^{-2 pi f_c T}``).
FILTER_METHODS = ("tustin", "matched")
BUTTERWORTH_ZETA = 1.0 / np.sqrt(2.0)


# ---------------------------------------------------------------------------------------------
# Checks
# ---------------------------------------------------------------------------------------------


def _check_T(T: float) -> float:
    if not (np.isfinite(T) and T > 0):
        raise ValueError(f"T={T!r} must be > 0")
    return float(T)


def _check_gains(K: float, B: float) -> None:
    if not (np.isfinite(K) and K >= 0):
        raise ValueError(f"K={K!r} must be >= 0 (a negative static stiffness is not passive)")
    if not np.isfinite(B):
        raise ValueError(f"B={B!r} must be finite")


def _check_delay(d: int, frac: float) -> tuple[int, float]:
    if int(d) != d or d < 0:
        raise ValueError(f"d={d!r} must be a whole number of ticks >= 0")
    if not (np.isfinite(frac) and 0.0 <= frac < 1.0):
        raise ValueError(f"frac={frac!r} must be in [0, 1)")
    return int(d), float(frac)


def _siso_tf(H: Any, name: str = "H") -> tuple[float, np.ndarray, np.ndarray]:
    """``(T, num, den)`` (descending powers of ``z``, leading zeros trimmed) of a SISO system."""
    T = check_discrete(H, name)
    if H.ninputs != 1 or H.noutputs != 1:
        raise ValueError(f"{name} is {H.noutputs}x{H.ninputs}: a SISO system is required")
    if isinstance(H, ct.StateSpace):
        H = ct.ss2tf(H)
    num = np.trim_zeros(np.atleast_1d(np.asarray(H.num[0][0], dtype=float)), "f")
    den = np.trim_zeros(np.atleast_1d(np.asarray(H.den[0][0], dtype=float)), "f")
    if den.size == 0:
        raise ValueError(f"{name} has a zero denominator")
    if num.size == 0:
        num = np.zeros(1)
    return T, num / den[0], den / den[0]  # type: ignore[return-value]


# ---------------------------------------------------------------------------------------------
# The velocity estimator and the wall
# ---------------------------------------------------------------------------------------------


def lowpass_tf(
    order: int, cutoff_hz: float | None, T: float, *, method: str = "tustin",
    zeta: float = BUTTERWORTH_ZETA,
) -> ct.TransferFunction:
    """The discrete low-pass ``F(z)`` of the velocity estimator, unit DC gain, ``dt = T``.

    ``order`` 0 (``F = 1``), 1 (continuous prototype ``w_c/(s + w_c)``) or 2
    (``w_c^2/(s^2 + 2 zeta w_c s + w_c^2)``, Butterworth by default), ``w_c = 2 pi cutoff_hz``.
    ``method`` (see :data:`FILTER_METHODS`):

    ``"tustin"``
        Bilinear transform with the cut-off prewarped (``w_c -> (2/T) tan(w_c T/2)``), so the
        discrete gain at the cut-off equals the prototype's (``1/sqrt 2`` for Butterworth) and
        ``F(-1) = 0``; needs ``cutoff_hz < 1/(2T)``. With the default ``zeta`` this is
        ``scipy.signal.butter(order, cutoff_hz, fs=1/T)``, the project's estimator filter.
    ``"matched"``
        Poles ``e^{s_i T}`` of the prototype's poles ``s_i``, all zeros at ``z = 0`` (no added
        delay), scaled to ``F(1) = 1``. Order 1: ``F = (1 - a) z/(z - a)``, ``a = e^{-w_c T}``.
    """
    T = _check_T(T)
    if order not in (0, 1, 2):
        raise ValueError(f"order={order!r} must be 0, 1 or 2")
    if order == 0:
        return ct.tf([1.0], [1.0], T)
    if method not in FILTER_METHODS:
        raise ValueError(f"method={method!r} must be one of {FILTER_METHODS!r}")
    if cutoff_hz is None or not (np.isfinite(cutoff_hz) and cutoff_hz > 0):
        raise ValueError(f"cutoff_hz={cutoff_hz!r} must be > 0")
    if not (np.isfinite(zeta) and zeta > 0):
        raise ValueError(f"zeta={zeta!r} must be > 0")
    wc = 2.0 * np.pi * cutoff_hz
    unit = np.array([-1.0 + 0j]) if order == 1 else \
        np.array([-zeta + np.sqrt(complex(zeta**2 - 1)), -zeta - np.sqrt(complex(zeta**2 - 1))])
    if method == "matched":
        den = np.real(np.poly(np.exp(wc * unit * T)))
        num = np.zeros(order + 1)
        num[0] = np.sum(den)
    elif zeta == BUTTERWORTH_ZETA:  # the project's estimator filter: from its one place
        if not cutoff_hz < 0.5 / T:
            raise ValueError(f"cutoff_hz={cutoff_hz!r} must be below 1/(2T) = {0.5 / T!r}")
        num, den = lowpass(order, cutoff_hz, T)
    else:
        if not cutoff_hz < 0.5 / T:
            raise ValueError(f"cutoff_hz={cutoff_hz!r} must be below 1/(2T) = {0.5 / T!r}")
        wp = 2.0 / T * np.tan(0.5 * wc * T)
        p = wp * unit
        zd, pd, kd = scipy.signal.bilinear_zpk([], p, np.real(np.prod(-p)), fs=1.0 / T)
        num, den = scipy.signal.zpk2tf(zd, pd, kd)
        num, den = np.real(num), np.real(den)
        num = num * (np.sum(den) / np.sum(num))
    return ct.tf(num, den, T)


def estimator_tf(
    order: int, cutoff_hz: float | None, T: float, *, method: str = "tustin",
    zeta: float = BUTTERWORTH_ZETA,
) -> ct.TransferFunction:
    """The velocity estimator ``E(z) = F(z) (1 - z^{-1})/T`` (position to velocity), ``F`` =
    :func:`lowpass_tf`; ``order = 0`` is the plain backward difference."""
    F = lowpass_tf(order, cutoff_hz, T, method=method, zeta=zeta)
    _, nF, dF = _siso_tf(F, "F")
    return ct.tf(np.polymul([1.0, -1.0], nF), np.polymul([T, 0.0], dF), T)


def wall_tf(
    K: float, B: float, T: float, *, order: int = 0, cutoff_hz: float | None = None,
    d: int = 0, method: str = "tustin", zeta: float = BUTTERWORTH_ZETA,
) -> ct.TransferFunction:
    """The sampled wall ``H(z) = z^{-d} (K + B E(z))``, ``E`` = :func:`estimator_tf`."""
    T = _check_T(T)
    _check_gains(K, B)
    d, _ = _check_delay(d, 0.0)
    F = lowpass_tf(order, cutoff_hz, T, method=method, zeta=zeta)
    _, nF, dF = _siso_tf(F, "F")
    nF = np.concatenate([np.zeros(len(dF) - len(nF)), nF])
    # H = [K T z dF + B (z - 1) nF] / (T z^{d+1} dF)
    num = np.polyadd(K * T * np.polymul([1.0, 0.0], dF), B * np.polymul([1.0, -1.0], nF))
    den = np.polymul(T * np.polymul([1.0, 0.0], dF), np.concatenate([[1.0], np.zeros(d)]))
    return ct.tf(num, den, T)


# ---------------------------------------------------------------------------------------------
# Polynomials in x = cos(theta)
# ---------------------------------------------------------------------------------------------
# A real Laurent polynomial L(z) = sum_i c_i z^(lo + i) is (c, lo). On |z| = 1,
# Re L(e^{j theta}) = sum_i c_i cos((lo + i) theta) = sum_i c_i T_|lo+i|(x): a Chebyshev series.


def _lz(desc: np.ndarray) -> tuple[np.ndarray, int]:
    """``p(z)`` (descending coefficients) as a Laurent polynomial."""
    return np.asarray(desc, float)[::-1], 0


def _lzinv(desc: np.ndarray) -> tuple[np.ndarray, int]:
    """``p(1/z)``."""
    return np.asarray(desc, float), -(len(desc) - 1)


def _lmul(a: tuple[np.ndarray, int], b: tuple[np.ndarray, int]) -> tuple[np.ndarray, int]:
    return np.convolve(a[0], b[0]), a[1] + b[1]


def _re_cheb(L: tuple[np.ndarray, int]) -> np.ndarray:
    c, lo = L
    out = np.zeros(max(abs(lo), abs(lo + len(c) - 1)) + 1)
    for i, ci in enumerate(c):
        out[abs(lo + i)] += ci
    return out


def colgate_cos_polynomials(H: Any, frac: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chebyshev series ``(C, D, N)`` in ``x = cos(omega T)`` with, on ``[0, pi/T]``,

    * ``C(x)/D(x) = (T/2) Re{(1 - e^{-j theta}) H_frac(e^{j theta})} / (1 - cos theta)``:
      Colgate's function of ``H_frac(z) = ((1 - frac) + frac z^{-1}) H(z)``;
    * ``N(x)/D(x) = |H(e^{j theta})|^2``.

    ``D = |den(e^{j theta})|^2 > 0``. The factor ``1 - x`` is divided out exactly (the
    numerator vanishes at ``theta = 0``), so ``C/D`` is smooth on ``[-1, 1]``.
    """
    T, num, den = _siso_tf(H)
    n, a, at = _lz(num), _lz(den), _lzinv(den)
    D = _re_cheb(_lmul(a, at))
    w = (np.array([frac, 1.0 - frac]), -1)  # (1 - frac) + frac z^-1
    P = _lmul(_lmul((np.array([-1.0, 1.0]), -1), w), _lmul(n, at))
    quot, _ = cheb.chebdiv(_re_cheb(P), np.array([1.0, -1.0]))  # / (1 - x)
    N = _re_cheb(_lmul(n, _lzinv(num)))
    return 0.5 * T * quot, D, N


def _real_roots(p: np.ndarray) -> np.ndarray:
    """Real roots of a Chebyshev series in ``[-1, 1]`` (near-real ones kept: a double root)."""
    p = np.asarray(p, float)
    scale = float(np.max(np.abs(p))) if p.size else 0.0
    if scale == 0.0:
        return np.zeros(0)
    p = cheb.chebtrim(p / scale, 1e-13)
    if p.size < 2:
        return np.zeros(0)
    r = cheb.chebroots(p)
    r = r[np.abs(r.imag) <= 1e-6 * (1.0 + np.abs(r.real))].real
    return np.clip(r[(r >= -1.0 - 1e-9) & (r <= 1.0 + 1e-9)], -1.0, 1.0)


def _ratio_stationary(N: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Candidate ``x`` of the extremes of ``N(x)/D(x)`` on ``[-1, 1]``: both ends and the real
    roots of ``N' D - N D'``."""
    Ns = N / max(float(np.max(np.abs(N))), 1e-300)
    Ds = D / max(float(np.max(np.abs(D))), 1e-300)
    stat = cheb.chebsub(cheb.chebmul(cheb.chebder(Ns), Ds), cheb.chebmul(Ns, cheb.chebder(Ds)))
    return np.concatenate([[-1.0, 1.0], _real_roots(stat)])


def _frac_stationary(Cq: np.ndarray, D: np.ndarray, E: np.ndarray) -> np.ndarray:
    """Candidate ``x`` of the maximum of the larger root ``b`` of ``D b^2 - C b - E = 0``.

    At an interior maximum ``db/dx = 0``, so ``D' b^2 - C' b - E' = 0`` as well: the two
    quadratics share the root ``b``, their resultant vanishes,
    ``(D'E - DE')^2 - (D'C - DC')(CE' - C'E) = 0``. Its real roots and both ends.
    """
    s = max(float(np.max(np.abs(Cq))) / float(np.max(np.abs(D))),
            np.sqrt(float(np.max(np.abs(E))) / float(np.max(np.abs(D)))), 1e-300)
    d0 = float(np.max(np.abs(D)))
    Dn, Cn, En = D / d0, Cq / (s * d0), E / (s * s * d0)
    dD, dC, dE = cheb.chebder(Dn), cheb.chebder(Cn), cheb.chebder(En)
    mul, sub = cheb.chebmul, cheb.chebsub
    t1 = sub(mul(dD, En), mul(Dn, dE))
    t2 = sub(mul(dD, Cn), mul(Dn, dC))
    t3 = sub(mul(Cn, dE), mul(dC, En))
    res = sub(mul(t1, t1), mul(t2, t3))
    roots = _real_roots(res)
    if not np.any(np.abs(res) > 1e-12 * max(1.0, float(np.max(np.abs(t2))) ** 2)):
        roots = np.cos(np.linspace(0.0, np.pi, 4001))  # degenerate: one branch constant
    return np.concatenate([[-1.0, 1.0], roots])


# ---------------------------------------------------------------------------------------------
# The exact b_min of a rational H with a whole and a fractional delay
# ---------------------------------------------------------------------------------------------


@dataclass
class DampingBound:
    """An exact ``b_min`` and where it is attained.

    ``b_min`` (N m s/rad); ``omega_worst`` (rad/s, 0.0: the ``omega -> 0`` limit);
    ``n_candidates``: how many frequencies were evaluated (the ends and the stationary points).
    """

    b_min: float
    omega_worst: float
    n_candidates: int


def _damping_evaluator(H: Any, frac: float) -> Callable[[np.ndarray], np.ndarray]:
    """``theta -> b(theta)`` of :func:`damping_function`, with ``H_frac`` built once."""
    T, _, _ = _siso_tf(H)
    if frac == 0.0:
        return lambda theta: colgate_function(H, np.asarray(theta, float) / T)
    Heff = H * ct.tf([1.0 - frac, frac], [1.0, 0.0], T)
    kappa = frac * (1.0 - frac) * T**2

    def fun(theta: np.ndarray) -> np.ndarray:
        theta = np.atleast_1d(np.asarray(theta, float))
        c = colgate_function(Heff, theta / T)
        e = kappa * np.abs(freqresp(H, np.minimum(theta, np.pi))[:, 0, 0]) ** 2
        root = np.sqrt(c * c + e)
        # (c + root)/2 without cancellation when c < 0
        return np.where(c >= 0, 0.5 * (c + root), 0.5 * e / np.maximum(root - c, 1e-300))

    return fun


def damping_function(H: Any, frac: float, omega: Any) -> np.ndarray:
    """The device damping needed at ``omega`` (rad/s):
    ``b(omega) = (c + sqrt(c^2 + frac (1 - frac) T^2 |H|^2))/2`` with ``c`` Colgate's function
    (:func:`~analysis.lti.passivity.colgate_function`) of ``((1 - frac) + frac z^{-1}) H(z)``;
    ``frac = 0`` gives Colgate's function of ``H`` itself. ``b_min = sup b(omega)``."""
    T, _, _ = _siso_tf(H)
    _, frac = _check_delay(0, frac)
    return _damping_evaluator(H, frac)(np.atleast_1d(np.asarray(omega, float)) * T)


def exact_damping_bound(H: Any, frac: float = 0.0) -> DampingBound:
    """Exact smallest passive device damping for the sampled environment ``H`` applied
    ``frac T`` late (``H`` may contain whole-tick delays ``z^{-d}``), ``H`` rational and stable.

    ``frac = 0``: Colgate & Schenkel's ``sup_theta C(x)/D(x)`` (:func:`colgate_cos_polynomials`)
    is attained at ``x = cos theta = +-1`` or at a real root of ``C' D - C D'``. ``frac > 0``:
    the sup of :func:`damping_function`, attained at an end or at a real root of one resultant
    (:func:`_frac_stationary`). Each candidate is evaluated on ``H``'s frequency response; the
    largest is ``b_min``. Exact up to the roots' rounding (the value is stationary there).
    ``frac > 0`` assumes ``b > 0`` (the derivation divides by ``b``).
    """
    T, _, _ = _siso_tf(H)
    _, frac = _check_delay(0, frac)
    Cq, D, N = colgate_cos_polynomials(H, frac)
    E = 0.25 * frac * (1.0 - frac) * T**2 * N  # b^2 D - b C - E = 0 on the boundary
    if frac == 0.0 or not np.any(E):
        xs = _ratio_stationary(Cq, D)
    else:
        xs = _frac_stationary(Cq, D, E)
    theta = np.unique(np.arccos(np.clip(xs, -1.0, 1.0)))
    theta, vals = _polish(_damping_evaluator(H, frac), theta)
    i = int(np.argmax(vals))
    return DampingBound(b_min=float(vals[i]), omega_worst=float(theta[i] / T),
                        n_candidates=int(theta.size))


def _polish(fun: Callable, theta: np.ndarray, sign: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Values of ``fun`` at the candidate frequencies, each candidate polished towards the local
    maximum of ``sign * fun`` within half the distance to its neighbours (a local grid of 11
    points, shrunk fourfold 18 times, all candidates at once): a root of a polynomial whose
    zeros cluster (poles near ``z = 1`` make ``D(x)`` nearly vanish at ``x = 1``) is only known
    to a few digits, the value at the stationary point it stands for to all of them. A point
    is kept only if its value is larger, so every value returned is ``fun`` at some frequency
    (never above the sup)."""
    theta = np.unique(np.clip(theta, 0.0, np.pi))
    v = sign * np.asarray(fun(theta), float)
    gaps = np.diff(np.concatenate([[-np.pi], theta, [2.0 * np.pi]]))
    w = 0.5 * np.minimum(gaps[:-1], gaps[1:])
    steps = np.linspace(-1.0, 1.0, 11)
    for _ in range(18):
        grid = np.clip(theta[:, None] + w[:, None] * steps[None, :], 0.0, np.pi)
        vals = sign * np.asarray(fun(grid.ravel()), float).reshape(grid.shape)
        j = np.argmax(vals, axis=1)
        best = vals[np.arange(theta.size), j]
        up = best > v
        theta = np.where(up, grid[np.arange(theta.size), j], theta)
        v = np.where(up, best, v)
        w = 0.25 * w
    return theta, sign * v


def _extremes_on_circle(N: np.ndarray, D: np.ndarray, fun: Callable) -> tuple[float, float]:
    theta = np.unique(np.arccos(_ratio_stationary(N, D)))
    _, vmin = _polish(fun, theta, -1.0)
    _, vmax = _polish(fun, theta, 1.0)
    return float(np.min(vmin)), float(np.max(vmax))


def filter_damping_factors(F: Any) -> tuple[float, float]:
    """``(rho_minus, rho_plus) = (-min, max)`` over ``theta in [0, pi]`` of
    ``g(theta) = Re{e^{-j theta} F(e^{j theta})}``, exactly (ends and the real roots of one
    polynomial in ``cos theta``). The filtered wall's ``b_min`` is ``K T/2 - B g`` at its worst:
    ``K T/2 + B rho_minus`` (``B >= 0``) or ``K T/2 + |B| rho_plus`` (``B < 0``).

    Closed forms (docs): matched order 1, ``rho_minus = tanh(pi f_c T)``, ``rho_plus = 1``;
    Tustin order 1 (``F = W (1 + z^-1)/((1 + W) + (W - 1) z^-1)``, ``a = (1 - W)/(1 + W)``):
    the minimum is at ``cos theta* = ((1 + a^2) - (1 + a) sqrt(1 - a))/(2a)``.
    """
    _, num, den = _siso_tf(F, "F")
    g = _lmul(_lmul(_lz(num), (np.array([1.0]), -1)), _lzinv(den))  # F(z) z^-1 conj(den)
    Nc, Dc = _re_cheb(g), _re_cheb(_lmul(_lz(den), _lzinv(den)))

    def fun(theta):
        return np.real(np.exp(-1j * theta) * freqresp(F, theta)[:, 0, 0])

    lo, hi = _extremes_on_circle(Nc, Dc, fun)
    return -lo, hi


def filter_peak_gain(F: Any) -> float:
    """``||F||_inf = max_theta |F(e^{j theta})|``, exactly (stationary points of ``|F|^2``)."""
    _, num, den = _siso_tf(F, "F")
    Nc = _re_cheb(_lmul(_lz(num), _lzinv(num)))
    Dc = _re_cheb(_lmul(_lz(den), _lzinv(den)))
    return _extremes_on_circle(Nc, Dc, lambda th: np.abs(freqresp(F, th)[:, 0, 0]))[1]


# ---------------------------------------------------------------------------------------------
# The closed forms
# ---------------------------------------------------------------------------------------------


def colgate_bound(K: float, B: float, T: float) -> float:
    """Colgate & Schenkel (1997): the wall ``K + B (1 - z^{-1})/T`` held by a zero-order hold is
    passive iff ``b >= K T/2 + |B|``. Exact (necessary and sufficient)."""
    T = _check_T(T)
    _check_gains(K, B)
    return 0.5 * K * T + abs(B)


def filtered_bound(
    K: float, B: float, T: float, order: int, cutoff_hz: float | None, *,
    method: str = "tustin", zeta: float = BUTTERWORTH_ZETA,
) -> float:
    """Exact ``b_min`` of the wall with a low-pass velocity filter,
    ``H = K + B F(z) (1 - z^{-1})/T``: Colgate's function is ``K T/2 - B Re{e^{-j theta} F}``,
    so ``b_min = K T/2 + B rho_minus(F)`` for ``B >= 0`` and ``K T/2 + |B| rho_plus(F)`` for
    ``B < 0`` (:func:`filter_damping_factors`). Exact (necessary and sufficient)."""
    T = _check_T(T)
    _check_gains(K, B)
    rho_m, rho_p = filter_damping_factors(lowpass_tf(order, cutoff_hz, T, method=method, zeta=zeta))
    return 0.5 * K * T + (B * rho_m if B >= 0 else -B * rho_p)


def filtered_bound_sufficient(
    K: float, B: float, T: float, order: int, cutoff_hz: float | None, *,
    method: str = "tustin", zeta: float = BUTTERWORTH_ZETA,
) -> float:
    """``K T/2 + |B| ||F||_inf`` (``|Re{e^{-j theta} F}| <= |F|``): sufficient, conservative.
    For a filter with ``|F| <= 1`` it is Colgate's unfiltered ``K T/2 + |B|``."""
    T = _check_T(T)
    _check_gains(K, B)
    return 0.5 * K * T + abs(B) * filter_peak_gain(
        lowpass_tf(order, cutoff_hz, T, method=method, zeta=zeta))


def delay_bound(
    K: float, B: float, T: float, d: int = 0, frac: float = 0.0, *, order: int = 0,
    cutoff_hz: float | None = None, method: str = "tustin", zeta: float = BUTTERWORTH_ZETA,
) -> float:
    """Exact ``b_min`` of the (filtered) wall delayed by ``d`` ticks and ``frac T``
    (:func:`exact_damping_bound` of :func:`wall_tf`). Exact."""
    d, frac = _check_delay(d, frac)
    H = wall_tf(K, B, T, order=order, cutoff_hz=cutoff_hz, d=d, method=method, zeta=zeta)
    return exact_damping_bound(H, frac).b_min


@dataclass
class DelayBounds:
    """The delayed wall's device conditions (N m s/rad).

    ``low_frequency``: ``b(omega -> 0) = (c0 + sqrt(c0^2 + frac (1 - frac) K^2 T^2))/2``,
    ``c0 = K T (d + frac + 1/2) - B``; necessary, exact when ``B = 0`` (and when ``frac = 0``,
    ``B <= 0``, ``||F|| <= 1``). ``nyquist``: ``b(omega = pi/T)``, necessary. ``necessary``:
    the larger. ``exact``: :func:`delay_bound`. ``sufficient``: the same formula with
    ``c_s = K T (d + frac + 1/2) + |B| ||F||`` and ``|H| <= K + 2 |B| ||F||/T``; for
    ``frac = 0`` it is ``K T (d + 1/2) + |B| ||F||``.
    """

    low_frequency: float
    nyquist: float
    necessary: float
    exact: float
    sufficient: float


def _quad_root(c: float, e: float) -> float:
    """The larger root ``(c + sqrt(c^2 + e))/2`` of ``b^2 - c b - e/4 = 0`` (``e >= 0``)."""
    r = np.sqrt(c * c + e)
    return float(0.5 * (c + r)) if c >= 0 else float(0.5 * e / (r - c)) if e > 0 else 0.0


def delay_bounds(
    K: float, B: float, T: float, d: int = 0, frac: float = 0.0, *, order: int = 0,
    cutoff_hz: float | None = None, method: str = "tustin", zeta: float = BUTTERWORTH_ZETA,
) -> DelayBounds:
    """Necessary, exact and sufficient device damping of the delayed (filtered) wall (see
    :class:`DelayBounds`; derivations in docs/analysis.md)."""
    T = _check_T(T)
    _check_gains(K, B)
    d, frac = _check_delay(d, frac)
    F = lowpass_tf(order, cutoff_hz, T, method=method, zeta=zeta)
    kappa = frac * (1.0 - frac) * T**2
    low = K * T * (d + frac + 0.5) - B
    F_nyq = float(np.real(freqresp(F, np.array([np.pi]))[0, 0, 0]))
    H_nyq = (-1.0) ** d * (K + 2.0 * B * F_nyq / T)  # H(-1), real
    c_nyq = 0.5 * T * (1.0 - 2.0 * frac) * H_nyq
    gain = filter_peak_gain(F)
    c_s = K * T * (d + frac + 0.5) + abs(B) * gain
    b_low = _quad_root(low, kappa * K * K) if frac else low
    b_nyq = _quad_root(c_nyq, kappa * H_nyq**2) if frac else c_nyq
    b_suf = _quad_root(c_s, kappa * (K + 2.0 * abs(B) * gain / T) ** 2) if frac else c_s
    exact = delay_bound(K, B, T, d, frac, order=order, cutoff_hz=cutoff_hz, method=method,
                        zeta=zeta)
    return DelayBounds(low_frequency=b_low, nyquist=b_nyq, necessary=max(b_low, b_nyq),
                       exact=exact, sufficient=b_suf)


def stability_limit_low_frequency(
    b: float, B: float, T: float, d: int = 0, frac: float = 0.0, Bh: float = 0.0,
) -> float:
    """``K_lf = (b + B_h + B)/(T (d + frac + 1/2))``: the largest stable wall stiffness of the
    loop (mass ``m``, any filter, any human spring ``K_h``) in the limit ``b T/m -> 0``, where
    the loop's mode is slow and the sampled, delayed wall acts as ``K x - K t_e v + B v`` with
    ``t_e = (d + frac + 1/2) T``. A stability limit, not a passivity one; at finite ``m`` it
    is neither necessary nor sufficient in general (tests check the limit)."""
    T = _check_T(T)
    d, frac = _check_delay(d, frac)
    return (b + Bh + B) / (T * (d + frac + 0.5))


# ---------------------------------------------------------------------------------------------
# Quantised wall with Coulomb friction
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class QuantisedWallBound:
    """``K_max = min(K_viscous, K_coulomb)`` (N m/rad) and which binds (``"viscous"``,
    ``"coulomb"`` or ``"both"``); ``K_viscous = 2 b/T``, ``K_coulomb = 2 f_c/Delta``
    (``inf`` without quantisation)."""

    K_max: float
    binding: str
    K_viscous: float
    K_coulomb: float


def abbott_okamura_bound(b: float, T: float, coulomb: float, delta: float) -> QuantisedWallBound:
    """Largest passive stiffness of the quantised, sampled spring ``tau_k = K q(x_k)`` held
    over the period, on a device with viscous ``b`` and Coulomb friction ``coulomb`` (N m).

    Passive iff ``K T/2 <= b`` **and** ``K delta/2 <= coulomb`` (derived in docs/analysis.md:
    the storage ``(K/2)(x - c)^2`` gives sufficiency for any uniform quantiser of step
    ``delta``; a two-sample oscillation across one quantisation boundary needs the Coulomb
    term, a large two-sample jump the viscous one). Assumes: no virtual damping (``B = 0``), no
    delay, stiction dissipates like sliding friction, the human imposes any motion. With
    ``delta > 0`` and no Coulomb friction no ``K > 0`` is passive (``K_max = 0``).
    """
    T = _check_T(T)
    for name, v in (("b", b), ("coulomb", coulomb), ("delta", delta)):
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"{name}={v!r} must be >= 0")
    kv = 2.0 * b / T
    kc = 2.0 * coulomb / delta if delta > 0 else float("inf")
    binding = "both" if kv == kc else ("viscous" if kv < kc else "coulomb")
    return QuantisedWallBound(K_max=float(min(kv, kc)), binding=binding, K_viscous=float(kv),
                              K_coulomb=float(kc))


def quantised_wall_min_cycle(
    K: float, b: float, T: float, coulomb: float, delta: float, *, n_per_cell: int = 20,
    n_cells: int = 4,
) -> float:
    """The least energy the device (viscous ``b``, Coulomb ``coulomb``) plus the quantised,
    sampled spring absorb over a closed motion whose samples lie on the grid
    ``x = i delta/n_per_cell`` (``0 <= x <= n_cells delta``; quantiser ``delta floor(x/delta)``).

    Between samples the cheapest motion is at constant velocity (it minimises ``∫ b v^2`` and
    ``∫ f_c |v|`` at once), so a sample step ``x -> y`` absorbs exactly
    ``f_c |y - x| + b (y - x)^2/T + K q(x) (y - x)``; Floyd–Warshall finds the least closed
    walk. ``< 0``: a cycle that generates energy (not passive); ``0``: none on this grid.
    """
    n = n_cells * n_per_cell + 1
    idx = np.arange(n)
    x = idx * (delta / n_per_cell)
    q = delta * (idx // n_per_cell)
    dx = x[None, :] - x[:, None]
    W = coulomb * np.abs(dx) + (b / T) * dx**2 + K * q[:, None] * dx
    Dm = W.copy()
    for k in range(n):
        np.minimum(Dm, Dm[:, k : k + 1] + Dm[k : k + 1, :], out=Dm)
    return float(np.min(np.diag(Dm)))


def quantised_wall_k_max_on_grid(
    b: float, T: float, coulomb: float, delta: float, *, n_per_cell: int = 20,
    n_cells: int = 4, rtol: float = 1e-6,
) -> float:
    """Largest ``K`` with no energy-generating cycle on the grid of
    :func:`quantised_wall_min_cycle`, by bisection (the feasible set is an interval
    ``[0, K_max]``: each cycle's energy is affine in ``K`` and non-negative at ``K = 0``)."""

    def passive(K: float) -> bool:
        scale = (coulomb * delta + b * delta**2 / T + K * delta**2) * n_cells**2
        m = quantised_wall_min_cycle(K, b, T, coulomb, delta, n_per_cell=n_per_cell,
                                     n_cells=n_cells)
        return m >= -1e-12 * scale

    hi = 4.0 * max(b / T, coulomb / max(delta, 1e-300), 1e-300)
    while passive(hi):
        hi *= 4.0
        if hi > 1e300:
            return float("inf")
    lo = 0.0
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if passive(mid) else (lo, mid)
    return lo


# ---------------------------------------------------------------------------------------------
# The exact route: the sampled-data loop, its stable K intervals, the port's damping
# ---------------------------------------------------------------------------------------------


def _hold_integrals(Ac: np.ndarray, bc: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e^{A t}, ∫_0^t e^{A s} ds b)`` by one block exponential."""
    n = Ac.shape[0]
    M = np.zeros((n + bc.shape[1], n + bc.shape[1]))
    M[:n, :n], M[:n, n:] = Ac, bc
    E = scipy.linalg.expm(M * t)
    return E[:n, :n], E[:n, n:]


def device_loop(
    m: float, b: float, T: float, H: Any, *, frac: float = 0.0, Kh: float = 0.0,
    Bh: float = 0.0,
) -> ct.StateSpace:
    """The exact sampled-data loop (``dt = T``): device ``m q'' + (b + B_h) q' + K_h q =
    w - tau`` (the human's spring-damper ``K_h, B_h`` and a held human torque ``w``), position
    sampled at the tick, ``u_k = H(z) x_k`` (any discrete SISO ``H``, delays and filter
    included), the hold split at ``frac T``:
    ``xi_{k+1} = Phi xi_k - Gamma_0 u_k - Gamma_1 u_{k-1} + Gamma_w w_k`` with
    ``Gamma_0 = ∫_0^{T - frac T} e^{A s} ds b_c`` and
    ``Gamma_1 = e^{A (T - frac T)} ∫_0^{frac T} e^{A s} ds b_c``.

    States ``[q, v, H's states, u_{k-1}]``; input ``w``; outputs ``[q, v]`` at the tick.
    """
    T = _check_T(T)
    _, frac = _check_delay(0, frac)
    if not (np.isfinite(m) and m > 0):
        raise ValueError(f"m={m!r} must be > 0")
    if abs(check_discrete(H, "H") - T) > 1e-12 * T:
        raise ValueError(f"H.dt={H.dt!r} differs from T={T!r}")
    Ac = np.array([[0.0, 1.0], [-Kh / m, -(b + Bh) / m]])
    bc = np.array([[0.0], [1.0 / m]])
    Phi, Gw = _hold_integrals(Ac, bc, T)
    E0, G0 = _hold_integrals(Ac, bc, T - frac * T)
    _, Gf = _hold_integrals(Ac, bc, frac * T)
    G1 = E0 @ Gf
    Ah, Bh_, Ch, Dh = ss_data(H, "H")
    nh = Ah.shape[0]
    Cq = np.array([[1.0, 0.0]])
    n = 3 + nh
    A = np.zeros((n, n))
    A[:2, :2] = Phi - G0 @ Dh @ Cq
    A[:2, 2 : 2 + nh] = -G0 @ Ch
    A[:2, -1:] = -G1
    A[2 : 2 + nh, :2] = Bh_ @ Cq
    A[2 : 2 + nh, 2 : 2 + nh] = Ah
    A[-1:, :2] = Dh @ Cq
    A[-1:, 2 : 2 + nh] = Ch
    Bw = np.vstack([Gw, np.zeros((nh + 1, 1))])
    C = np.zeros((2, n))
    C[0, 0] = C[1, 1] = 1.0
    return ct.ss(A, Bw, C, np.zeros((2, 1)), T)


@dataclass
class StableIntervals:
    """Every interval of ``[lo, hi]`` on which the spectral radius is below 1.

    ``intervals``: ``[(a, b), ...]``, each end a refined crossing of ``rho = 1`` or an end of
    the searched range (``lo`` or ``hi``: a range end, not a limit); ``crossings``: all refined
    crossings; ``lo, hi``: the range searched.
    """

    intervals: list[tuple[float, float]]
    crossings: list[float]
    lo: float
    hi: float


def _stepped_over(f: Callable, xs: np.ndarray, r: np.ndarray, i: int, xtol: float) -> list:
    """A pair of crossings between ``xs[i-1]`` and ``xs[i+1]`` that the grid stepped over
    (``xs[i]`` a local extremum of ``r`` with all three on one side of 0)."""
    a, c = xs[i - 1], xs[i + 1]
    sign = 1.0 if r[i] > 0 else -1.0
    res = minimize_scalar(lambda x: sign * f(x), bounds=(a, c), method="bounded",
                          options={"xatol": xtol})
    if res.fun >= 0:  # sign * f never changes sign between the three points
        return []
    xm = float(res.x)
    return [brentq(f, a, xm, xtol=xtol, rtol=1e-14), brentq(f, xm, c, xtol=xtol, rtol=1e-14)]


def stable_intervals(
    rho: Callable[[float], float], lo: float, hi: float, *, n_grid: int = 200, log: bool = True,
    rtol: float = 1e-12,
) -> StableIntervals:
    """Every stable interval of a scalar parameter: ``rho(p) - 1`` on a grid (log-spaced by
    default), each sign change refined (Brent's bracketed root, to ``rtol`` relative), and each
    local extremum of the grid searched for a pair of crossings it stepped over."""
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi) or (log and lo <= 0):
        raise ValueError(f"range ({lo!r}, {hi!r}) must satisfy 0 < lo < hi (0 <= lo if linear)")
    xs = np.geomspace(lo, hi, n_grid) if log else np.linspace(lo, hi, n_grid)

    def f(x: float) -> float:
        return float(rho(x)) - 1.0

    r = np.array([f(x) for x in xs])
    cross: list[float] = []
    for i in range(n_grid - 1):
        if (r[i] < 0) != (r[i + 1] < 0):
            cross.append(brentq(f, xs[i], xs[i + 1], xtol=rtol * xs[i + 1], rtol=1e-14))
    for i in range(1, n_grid - 1):
        same = (r[i - 1] < 0) == (r[i] < 0) == (r[i + 1] < 0)
        ext = (abs(r[i]) <= abs(r[i - 1])) and (abs(r[i]) <= abs(r[i + 1]))
        if same and ext:
            cross += _stepped_over(f, xs, r, i, rtol * xs[i + 1])
    cross = sorted(cross)
    stable = r[0] < 0
    intervals, start = [], (lo if stable else None)
    for x in cross:
        if stable:
            intervals.append((float(start), float(x)))
        else:
            start = x
        stable = not stable
    if stable:
        intervals.append((float(start), float(hi)))
    return StableIntervals(intervals=intervals, crossings=[float(c) for c in cross],
                           lo=float(lo), hi=float(hi))


def stable_stiffness_intervals(
    m: float, b: float, T: float, B: float = 0.0, *, d: int = 0, frac: float = 0.0,
    order: int = 0, cutoff_hz: float | None = None, method: str = "tustin",
    zeta: float = BUTTERWORTH_ZETA, Kh: float = 0.0, Bh: float = 0.0,
    K_range: tuple[float, float] | None = None, n_grid: int = 200,
) -> StableIntervals:
    """Every stable interval of the wall stiffness ``K`` for the loop :func:`device_loop` with
    the wall :func:`wall_tf` (``K_range`` defaults to ``[1e-3, 1e2] (b + B_h + |B|)/T``)."""
    T = _check_T(T)
    if K_range is None:
        k0 = max(b + Bh + abs(B), 1e-12) / T
        K_range = (1e-3 * k0, 1e2 * k0)

    def rho(K: float) -> float:
        H = wall_tf(K, B, T, order=order, cutoff_hz=cutoff_hz, d=d, method=method, zeta=zeta)
        return spectral_radius(device_loop(m, b, T, H, frac=frac, Kh=Kh, Bh=Bh))

    return stable_intervals(rho, K_range[0], K_range[1], n_grid=n_grid)


def _theta_grid(n: int) -> np.ndarray:
    return np.unique(np.concatenate([[0.0], np.geomspace(1e-6 * np.pi, np.pi, n // 2),
                                     np.linspace(0.0, np.pi, n - n // 2)]))


def lifted_damping(
    H: Any, frac: float = 0.0, n_sub: int = 2, *, n_freq: int = 4000, n_refine: int = 3,
) -> tuple[float, float]:
    """Smallest passive device damping when the held torque switches from ``u_{k-1}`` to
    ``u_k`` at ``frac T``, by a lifted frequency test independent of the closed form.

    The period is cut into sub-steps (``n_sub`` equal ones, the switch at ``frac T`` inserted),
    of lengths ``h_i``; the human moves by ``r_i`` on each, at constant velocity (the cheapest
    way: constant torque on each piece). The energy absorbed per period,
    ``sum b r_i^2/h_i + u_k sum r_i + (u_{k-1} - u_k) sum_{i in first part} r_i``, is, at
    ``theta``, the Hermitian form ``R^H (b diag(1/h) - M0(theta)) R`` with
    ``M0 = (c_H/T) 1 1^T + He{e_p g 1^T}``, ``g = e^{-j theta} H``, ``c_H`` Colgate's function
    of ``H``. Passive iff ``b >= sup_theta lambda_max(diag(sqrt h) M0 diag(sqrt h))``: a grid
    plus Brent refinement of the ``n_refine`` largest local maxima. Returns
    ``(b_min, omega_worst)``.
    """
    T, _, _ = _siso_tf(H)
    _, frac = _check_delay(0, frac)
    edges = np.linspace(0.0, 1.0, int(n_sub) + 1)
    if frac > 0 and np.min(np.abs(edges - frac)) > 1e-12:
        edges = np.sort(np.append(edges, frac))
    h = T * np.diff(edges)
    first = (edges[1:] <= frac + 1e-12).astype(float)
    sq = np.sqrt(h)

    def bvals(theta: np.ndarray) -> np.ndarray:
        cH = colgate_function(H, theta / T)
        g = np.exp(-1j * theta) * freqresp(H, theta)[:, 0, 0]
        one = np.ones_like(h)
        Y = g[:, None, None] * np.outer(first, one)[None]
        M0 = (cH / T)[:, None, None] * np.outer(one, one)[None] + 0.5 * (
            Y + np.conj(np.swapaxes(Y, 1, 2)))
        S = sq[None, :, None] * M0 * sq[None, None, :]
        return np.linalg.eigvalsh(S)[:, -1]

    theta = _theta_grid(n_freq)
    v = bvals(theta)
    best_v, best_t = float(np.max(v)), float(theta[int(np.argmax(v))])
    ext = np.concatenate([[-np.inf], v, [-np.inf]])
    idx = np.flatnonzero((ext[1:-1] >= ext[:-2]) & (ext[1:-1] >= ext[2:]))
    for i in idx[np.argsort(v[idx])[::-1][:n_refine]]:
        a, c = theta[max(i - 1, 0)], theta[min(i + 1, theta.size - 1)]
        if c <= a:
            continue
        res = minimize_scalar(lambda t: -float(bvals(np.array([t]))[0]), bounds=(a, c),
                              method="bounded", options={"xatol": 1e-12 * np.pi})
        if -res.fun > best_v:
            best_v, best_t = float(-res.fun), float(res.x)
    return best_v, best_t / T


@dataclass
class PortDamping:
    """The smallest device damping for which the device port is passive, by the exact route.

    ``b_min``: the frequency sweep's sup (refined); ``b_upper``: a verified storage function's
    damping (``frac = 0``: the Riccati/KYP certificate of
    :func:`~analysis.lti.passivity.min_device_damping`; ``nan`` if none); ``omega_worst``
    (rad/s); ``method``.
    """

    b_min: float
    b_upper: float
    omega_worst: float
    method: str


def port_damping(H: Any, frac: float = 0.0, *, n_sub: int = 2) -> PortDamping:
    """The exact route for the device port's damping: ``frac = 0``,
    :func:`~analysis.lti.passivity.min_device_damping` (sweep, then a KYP storage just above
    it); ``frac > 0``, :func:`lifted_damping` with ``n_sub`` sub-steps."""
    _, frac = _check_delay(0, frac)
    if frac == 0.0:
        r = min_device_damping(H, method="both")
        up = float(r.b_lmi) if (r.verified and r.b_lmi is not None) else float("nan")
        return PortDamping(b_min=float(r.b_sweep), b_upper=up,
                           omega_worst=float(r.omega_worst), method="colgate sweep + KYP")
    b, om = lifted_damping(H, frac, n_sub)
    return PortDamping(b_min=b, b_upper=float("nan"), omega_worst=om,
                       method=f"lifted sweep, {n_sub} sub-steps")
