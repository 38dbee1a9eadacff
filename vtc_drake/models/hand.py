"""The hand's target trajectory: minimum-jerk segments through waypoints, and an optional
sinusoid (the impedance hand and the task-space hand follow it; the plan builds it once)."""

from __future__ import annotations

import bisect
import math

import numpy as np

from vtc_drake.errors import ConfigError

__all__ = ["HandTrajectory"]


class HandTrajectory:
    """A smooth profile through waypoints ``[[t, x_0, ..., x_{n-1}], ...]``.

    Consecutive waypoints are joined by minimum-jerk segments
    ``x_a + (x_b − x_a)(10s³ − 15s⁴ + 6s⁵)``, so velocity and acceleration are continuous and
    zero at every waypoint; the profile holds the first value before the first waypoint and the
    last value after the last. An optional sinusoid ``amplitude · sin(2π f (t − start))``
    with smooth fade-in/out over ``ramp`` seconds is added between ``start`` and ``stop``.
    """

    def __init__(self, waypoints, sine=None):
        w = np.asarray(waypoints, dtype=float)
        if w.ndim != 2 or w.shape[0] < 1 or w.shape[1] < 2:
            raise ConfigError(f"waypoints has shape {w.shape}, expected (k >= 1, 1 + n)")
        if not np.isfinite(w).all():
            raise ConfigError("waypoints must be finite")
        if (np.diff(w[:, 0]) < 0).any():
            raise ConfigError(f"waypoint times {w[:, 0].tolist()} must be non-decreasing")
        self.times = w[:, 0].tolist()
        self.values = w[:, 1:]
        self.n = w.shape[1] - 1
        self.sine = sine
        if sine is not None:
            amp = np.asarray(sine.amplitude, dtype=float).reshape(-1)
            if amp.shape != (self.n,) or not np.isfinite(amp).all():
                raise ConfigError(f"sine.amplitude={np.asarray(sine.amplitude).tolist()!r} must "
                                  f"be {self.n} finite numbers (one per joint)")
            self._amp = amp

    def __call__(self, t: float) -> np.ndarray:
        times, vals = self.times, self.values
        i = bisect.bisect_right(times, t)
        if i == 0:
            x = vals[0].copy()
        elif i >= len(times):
            x = vals[-1].copy()
        else:
            t0, t1 = times[i - 1], times[i]
            s = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
            h = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
            x = vals[i - 1] + (vals[i] - vals[i - 1]) * h
        sn = self.sine
        if sn is not None and sn.start < t < sn.stop:
            env = 1.0
            if sn.ramp > 0.0:
                a = min((t - sn.start) / sn.ramp, (sn.stop - t) / sn.ramp, 1.0)
                env = a * a * a * (10.0 + a * (-15.0 + 6.0 * a))
            x = x + self._amp * (env * math.sin(2.0 * math.pi * sn.frequency * (t - sn.start)))
        return x
