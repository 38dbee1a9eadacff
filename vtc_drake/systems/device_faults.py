"""What a real device does to the servo's samples: encoder quantisation and velocity noise
(:class:`~vtc_drake.config.DeviceFaults`; the torque delay is Drake's ``DiscreteTimeDelay``
and dropped ticks are the fused servo's; see :func:`vtc_drake.loop.diagram.add_sensors` and
:func:`vtc_drake.loop.diagram.add_torque_delay`)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from vtc_drake.systems.common import NO_TIME_DERIVATIVES

__all__ = ["DeviceSensors", "fault_draws", "jittered_tick_times"]


def fault_draws(faults, n: int, ticks: int):
    """The velocity noise ``(ticks, n)`` (rad/s) and the dropped-tick mask ``(ticks,)`` of
    ``faults``, drawn from its seed (the same scenario gives the same faults)."""
    rng = np.random.default_rng(faults.seed)
    noise = (faults.velocity_noise * rng.standard_normal((ticks, n))
             if faults.velocity_noise > 0 else np.zeros((ticks, n)))
    dropped = (rng.random(ticks) < faults.dropped_ticks if faults.dropped_ticks > 0
               else np.zeros(ticks, bool))
    dropped[0] = False  # the first tick always runs (it primes the servo)
    return noise, dropped


def jittered_tick_times(period: float, duration: float, jitter: float, seed: int):
    """Tick times ``t_0 = 0, t_k+1 = t_k + T (1 + u_k)``, ``u_k`` uniform in ``[−j, j]``:
    the ticks up to ``duration`` and the first one past it (where the last tick's row is
    logged). Drawn from its own stream of ``seed`` (the noise and the drops keep theirs)."""
    rng = np.random.default_rng([seed, 1])
    times = [0.0]
    while len(times) < 2 or times[-1] <= duration:
        times.append(times[-1] + period * (1.0 + jitter * (2.0 * rng.random() - 1.0)))
    return np.array(times)


class DeviceSensors(LeafSystem):
    """``measured_state = [Δ·round(q/Δ), v + noise_k]``: the device state ``[q, v]`` as the
    servo samples it, with ``Δ = 2π/counts`` (``counts = 0``: exact) and the noise of tick
    ``k = round(t/T)`` (a table drawn once; zero past its end). Stateless, direct
    feedthrough."""

    def __init__(self, n: int, period: float, counts: int = 0, noise=None):
        super().__init__()
        self.n, self.period = int(n), float(period)
        self.step = 2.0 * math.pi / counts if counts else 0.0
        self.noise = np.zeros((0, n)) if noise is None else np.asarray(noise, float)
        self.device_state_input = self.DeclareVectorInputPort("device_state", 2 * n)
        self.measured_state_output = self.DeclareVectorOutputPort(
            "measured_state", 2 * n, self._calc,
            prerequisites_of_calc={self.device_state_input.ticket(), self.time_ticket()})

    if NO_TIME_DERIVATIVES is not None:  # see systems._common
        DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

    def measure(self, t: float, x: np.ndarray) -> np.ndarray:
        n = self.n
        y = np.array(x, float)
        if self.step:
            y[:n] = self.step * np.round(y[:n] / self.step)
        k = int(round(t / self.period))
        if 0 <= k < len(self.noise):
            y[n:] += self.noise[k]
        return y

    def _calc(self, context, output):
        output.SetFromVector(self.measure(context.get_time(),
                                          self.device_state_input.Eval(context)))
