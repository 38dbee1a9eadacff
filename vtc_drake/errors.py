"""The project's errors, one module that every layer may import (it imports nothing).

* :class:`ConfigError`: a configuration value is invalid (exit code 2 at the command line);
* :class:`OutputError`: an output path that cannot be written, checked before the work;
* :class:`SimulationStopped` and its kinds: a simulation that ended before its duration;
* :class:`ServoFault`: a servo tick that failed safe;
* :class:`ProtocolError`: a packet on the device wire that is not what the protocol says.
"""

from __future__ import annotations

import math


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field and the value."""


class OutputError(OSError):
    """An output path that cannot be written (checked before any work starts)."""


class SimulationStopped(RuntimeError):
    """A simulation ended before its duration. ``time`` is where it stopped; ``result`` the
    partial :class:`~vtc_drake.loop.simulate.SimulationResult` (every tick logged before ``time``)
    when the caller collected one, else ``None``."""

    status = "stopped"

    def __init__(self, message: str, time: float):
        super().__init__(message)
        self.time = float(time)
        self.result = None


class SimulationDiverged(SimulationStopped):
    """The loop ran away: ``quantity`` (e.g. ``"proxy velocity"``) of ``system`` reached
    ``value`` (``joint``) at ``time``."""

    status = "diverged"

    def __init__(self, message: str, time: float, *, system: str = "", quantity: str = "",
                 value: float = math.nan, joint: int | None = None):
        super().__init__(message, time)
        self.system, self.quantity, self.value, self.joint = system, quantity, value, joint


class SimulationTimedOut(SimulationStopped):
    """The wall-clock budget given to :func:`~vtc_drake.loop.guard.advance` ran out."""

    status = "timed out"


class SimulationInterrupted(SimulationStopped):
    """Ctrl-C (SIGINT) during the run."""

    status = "interrupted"


class ServoFault(RuntimeError):
    """A servo tick that failed safe (zero torque), raised by ``tick(..., strict=True)``."""



class ProtocolError(ValueError):
    """A packet on the device wire that is not what the protocol says (bad magic, length, count
    or a non-finite value); the bridge drops it and counts it, never stops for it."""
