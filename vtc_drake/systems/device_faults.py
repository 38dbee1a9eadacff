"""What a real device does to the servo's samples: encoder quantisation and velocity noise
(:class:`~vtc_drake.config.DeviceFaults`; the torque delay is Drake's ``DiscreteTimeDelay``
and dropped ticks are the fused servo's; see :func:`vtc_drake.loop.diagram.add_sensors` and
:func:`vtc_drake.loop.diagram.add_torque_delay`)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from vtc_drake.systems.common import NO_TIME_DERIVATIVES

__all__ = ["DeviceSensors"]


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
