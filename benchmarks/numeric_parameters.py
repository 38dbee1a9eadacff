"""What a Drake numeric parameter would cost the fused servo's tick.

The issue asked for the coupling's gains as Drake numeric parameters (``DeclareNumericParameter``,
changed in the Context), kept only if the tick stays within 5 %. This measures, in a Python
LeafSystem's periodic discrete update run by the Simulator, the cost per tick of reading one
small numeric parameter from the Context (``.value()``, a view; ``CopyToVector()``), against
reading an attribute, and prints it beside the fused servo's tick (``HapticServo.tick``).

Run: ``python benchmarks/numeric_parameters.py [--ticks 20000] [--repeat 3]``. Nothing is
asserted; the medians are printed.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import vtc_drake  # noqa: E402,F401  (one BLAS thread before numpy works)
from pydrake.systems.analysis import Simulator  # noqa: E402
from pydrake.systems.framework import BasicVector, LeafSystem  # noqa: E402

N = 2


class _Reader(LeafSystem):
    """A discrete update that reads an n x n gain: from an attribute (``mode`` 0), or from a
    numeric parameter as a view (1) or a copy (2)."""

    def __init__(self, mode: int):
        super().__init__()
        self.mode = mode
        self.K = np.eye(N) * 0.14
        self._p = self.DeclareNumericParameter(BasicVector(self.K.reshape(-1)))
        self.DeclareDiscreteState(N)
        self.DeclarePeriodicDiscreteUpdateEvent(1e-3, 0.0, self._update)

    def _update(self, context, state):
        if self.mode == 1:
            K = context.get_numeric_parameter(self._p).value()
        elif self.mode == 2:
            K = context.get_numeric_parameter(self._p).CopyToVector()
        else:
            K = self.K
        state.set_value(0, state.value(0) + K[0])


def per_tick_us(mode: int, ticks: int) -> float:
    system = _Reader(mode)
    sim = Simulator(system)
    sim.Initialize()
    sim.AdvanceTo(0.2)
    t0 = time.perf_counter()
    sim.AdvanceTo(0.2 + ticks * 1e-3)
    return (time.perf_counter() - t0) / ticks * 1e6


def servo_tick_us(calls: int = 20000) -> float:
    from vtc_drake.loop.diagram import build_loop
    from vtc_drake.scenarios import contact_task

    servo = build_loop(contact_task("transparent"), backend="fast", log=False).servo
    ctx = servo.CreateDefaultContext()
    x, tau = ctx.get_discrete_state(0).CopyToVector(), ctx.get_discrete_state(1).CopyToVector()
    z = np.zeros(2)
    servo.tick(x, tau, z, z, human_force=z, applied_torque=z)  # load the kernels
    t0 = time.perf_counter()
    for _ in range(calls):
        servo.tick(x, tau, z, z, human_force=z, applied_torque=z)
    return (time.perf_counter() - t0) / calls * 1e6


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    runs = {m: [] for m in (0, 1, 2)}
    for _ in range(args.repeat):  # interleaved, so the machine's load falls on all alike
        for m in runs:
            runs[m].append(per_tick_us(m, args.ticks))
    attr, view, copy = (statistics.median(runs[m]) for m in (0, 1, 2))
    tick = statistics.median(servo_tick_us() for _ in range(args.repeat))
    print(f"a discrete update per tick: attribute {attr:.2f} µs, numeric parameter .value() "
          f"{view:.2f} µs (+{view - attr:.2f}), CopyToVector() {copy:.2f} µs "
          f"(+{copy - attr:.2f})")
    print(f"the fused servo's tick (2 joints, transparent): {tick:.2f} µs; one parameter read "
          f"adds {100 * (view - attr) / tick:.1f} % (view) to {100 * (copy - attr) / tick:.1f} % "
          "(copy) of it; the gains B_vc, K_vc, b_v, Y and eta are five")


if __name__ == "__main__":
    main()
