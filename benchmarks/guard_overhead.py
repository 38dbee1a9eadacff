"""What the divergence guard costs: a guarded ``simulate`` against the same diagram advanced
by one plain ``Simulator.AdvanceTo``, interleaved, min of N (the machine is shared: compare
ratios within one run). Also the variable-rate loop (forced events at the tick times) at
constant times against the periodic one.

    python benchmarks/guard_overhead.py [--repeat 5] [--duration 10]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def plain(s):
    from vtc_drake.loop.diagram import build_diagram, initialize_context
    from vtc_drake.loop.simulate import make_simulator

    d = build_diagram(s, backend="fast")
    sim = make_simulator(d, s)
    initialize_context(d, sim.get_mutable_context(), s)
    t0 = time.perf_counter()
    sim.Initialize()
    sim.AdvanceTo((s.num_ticks + 1) * s.period)
    return time.perf_counter() - t0


def main(argv=None):
    from vtc_drake.scenarios import contact_task
    from vtc_drake.loop.simulate import simulate

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--duration", type=float, default=10.0)
    a = ap.parse_args(argv)
    for kind in ("vc", "transparent"):
        s = contact_task(kind)
        s.duration = a.duration
        times = np.arange(s.num_ticks + 2) * s.period
        simulate(s), plain(s)  # warm the caches
        got = {"plain": [], "guarded": [], "scheduled": []}
        for _ in range(a.repeat):
            got["plain"].append(plain(s))
            got["guarded"].append(simulate(s).wall_time)
            got["scheduled"].append(simulate(s, tick_times=times).wall_time)
        best = {k: min(v) for k, v in got.items()}
        print(f"{kind}: {a.duration:g} s simulated, min of {a.repeat}: plain AdvanceTo "
              f"{best['plain']:.3f} s, guarded {best['guarded']:.3f} s "
              f"({best['guarded'] / best['plain']:.3f}x), scheduled at constant times "
              f"{best['scheduled']:.3f} s ({best['scheduled'] / best['plain']:.2f}x)")


if __name__ == "__main__":
    main()
