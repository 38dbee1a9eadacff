"""Growth and decay measured on a simulated signal: the envelope of an oscillation and its
exponential rate (the sweep's stability metric and the analysis's ground truth both read it
from here)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["SETTLED", "envelope_growth"]

#: a device velocity [rad/s] below which the run has settled (the envelope is at rounding)
SETTLED = 1e-7


def envelope_growth(t: np.ndarray, v: np.ndarray, T: float) -> tuple[float, bool, float, float]:
    """The envelope of ``v`` (peaks over windows of 0.1 s, or 1/20 of the span): its
    exponential rate, fitted by least squares in log over the windows above :data:`SETTLED`;
    whether the last window is below it; the ratio of the largest peak of the last third to
    that of the first third, and the time between the two thirds' starts."""
    nan = (math.nan, False, math.nan, math.nan)
    if len(t) < 4:
        return nan
    span = t[-1] - t[0]
    w = max(int(round(min(0.1, span / 20) / T)), 2)
    k = len(v) // w
    if k < 3:
        return nan
    peaks = v[: k * w].reshape(k, w).max(axis=1)
    mid = t[: k * w].reshape(k, w).mean(axis=1)
    settled = bool(peaks[-1] < SETTLED)
    third = k // 3
    first, last = peaks[:third].max(), peaks[k - third:].max()
    ratio = float(last / first) if first > 0 else (0.0 if last == 0 else math.inf)
    sep = float(mid[k - third] - mid[0])
    ok = np.isfinite(peaks) & (peaks > SETTLED)
    if ok.sum() < 3:
        return (-math.inf if settled else math.nan), settled, ratio, sep
    slope = np.polyfit(mid[ok], np.log(peaks[ok]), 1)[0]
    return float(slope), settled, ratio, sep
