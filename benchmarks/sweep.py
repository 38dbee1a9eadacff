"""Sweep benchmarks: the throughput of a Dask sweep on 2 workers against 1, and the overhead per
case of running a case through the sweep (Dask's scheduling, the batches, the Parquet parts)
against running it in a loop in this process.

Run: ``python benchmarks/sweep.py [--cases 24] [--repeat 2] [--out benchmarks/results_sweep.json]``.

The case is the contact task (10 s simulated, about 0.5 s of wall time here) with the
``simulation`` metrics; the grid ``coupling.K_vc=0.10:0.20:N`` makes every case different.
Each cluster is warmed first (a 2-case sweep: the workers' imports and compiled kernels),
then the sweep is timed into a fresh folder; the serial loop runs the same cases with
:func:`vtc_drake.studies.sweep.run_case`. Repeats alternate the three, and the minimum of each is
kept (the machine is shared: the ratios come from one run). Nothing is asserted; the targets
are printed beside the measurements: throughput on 2 workers >= 1.8x one worker, overhead per
case <= 5 % of a 0.5 s case.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from vtc_drake.scenarios import get_scenario  # noqa: E402
from vtc_drake.files import atomic_write_text  # noqa: E402
from vtc_drake.studies.sweep import (  # noqa: E402
    cases,
    local_cluster,
    make_spec,
    resolve_metrics,
    run_case,
    run_sweep,
)


def spec_of(n: int, lo: float = 0.10, hi: float = 0.20):
    return make_spec(get_scenario("contact-task"), grid=[f"coupling.K_vc={lo}:{hi}:{n}"],
                     metrics=["simulation"])


def serial_loop(spec) -> float:
    ms = resolve_metrics(spec.metrics)
    t0 = time.perf_counter()
    rows = [run_case(spec, c, ms) for c in cases(spec)]
    wall = time.perf_counter() - t0
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
    return wall


def timed_sweep(client, spec, batch_size=None) -> tuple[float, int, float]:
    """The sweep's wall time, its batch size, and the sum of its cases' own wall times (each
    measured around the case inside its worker)."""
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        s = run_sweep(spec, Path(d) / "sweep", client=client, figures=False,
                      batch_size=batch_size)
        wall = time.perf_counter() - t0
    assert s.status == "complete" and s.failed == 0 and s.computed == spec.num_cases
    return wall, s.batch_size, float(s.table["wall_time"].sum())


_LOOP = """
import sys, time
sys.path.insert(0, {root!r})
from benchmarks.sweep import spec_of, serial_loop
serial_loop(spec_of(2, 0.3, 0.4))
print(serial_loop(spec_of({n})))
"""


def plain_processes(n_cases: int, k: int) -> float:
    """Wall time of ``k`` plain processes (no Dask) each running ``n_cases`` cases at once."""
    import subprocess

    code = _LOOP.format(root=str(ROOT), n=n_cases)
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
             for _ in range(k)]
    walls = [float(p.communicate()[0].strip().splitlines()[-1]) for p in procs]
    return max(walls)


def main(argv=None) -> int:
    from distributed import Client

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=24)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results_sweep.json"))
    a = ap.parse_args(argv)
    spec = spec_of(a.cases)
    warm = spec_of(2, 0.3, 0.4)
    clusters = {}
    for n in (1, 2):
        cl = local_cluster(n)
        c = Client(cl)
        timed_sweep(c, warm)  # the workers' imports and kernels
        clusters[n] = (cl, c)
    serial_loop(warm)  # this process's
    times = {"serial": [], "1 worker": [], "2 workers": []}
    computing = {"1 worker": [], "2 workers": []}
    batch = {}
    try:
        for _ in range(a.repeat):
            times["serial"].append(serial_loop(spec))
            for n in (1, 2):
                w, bs, inside = timed_sweep(clusters[n][1], spec)
                key = f"{n} worker{'s' if n > 1 else ''}"
                times[key].append(w)
                computing[key].append(inside)
                batch[n] = bs
    finally:
        for cl, c in clusters.values():
            c.close()
            cl.close()
    # the machine's own ceiling: the same cases in one plain process, and in two at once
    alone = [plain_processes(a.cases // 2, 1) for _ in range(a.repeat)]
    pair = [plain_processes(a.cases // 2, 2) for _ in range(a.repeat)]
    ceiling = 2 * min(alone) / min(pair)
    best = {k: min(v) for k, v in times.items()}
    N = spec.num_cases
    i1 = int(min(range(a.repeat), key=lambda i: times["1 worker"][i]))
    inside1 = computing["1 worker"][i1]
    per_case = inside1 / N
    overhead = (best["1 worker"] - inside1) / N
    speedup = best["1 worker"] / best["2 workers"]
    res = {
        "python": platform.python_version(), "cases": N, "repeat": a.repeat,
        "case": "contact-task, 10 s simulated, metrics 'simulation'",
        "wall_s": times, "cases_own_wall_s": computing, "best_s": best, "batch_size": batch,
        "per_case_in_worker_s": per_case, "per_case_serial_loop_s": best["serial"] / N,
        "overhead_per_case_s": overhead, "overhead_fraction_of_case": overhead / per_case,
        "overhead_fraction_of_0.5s_case": overhead / 0.5,
        "throughput_2_over_1_workers": speedup,
        "plain_processes_s": {"one": alone, "two at once": pair},
        "machine_ceiling_2_over_1": ceiling,
        "targets": {"throughput_2_over_1_workers": ">= 1.8",
                    "overhead_fraction_of_0.5s_case": "<= 0.05"},
    }
    print(f"{N} cases of {res['case']}; minimum of {a.repeat}")
    print(f"  serial loop here {best['serial']:7.2f} s  ({best['serial'] / N:.3f} s per case)")
    print(f"  Dask, 1 worker   {best['1 worker']:7.2f} s  (batches of {batch[1]}; the cases' own "
          f"time {inside1:.2f} s, {per_case:.3f} s per case)")
    print(f"  Dask, 2 workers  {best['2 workers']:7.2f} s  (batches of {batch[2]})")
    print(f"  throughput 2/1 workers: {speedup:.2f}x (target >= 1.8x); two plain processes "
          f"at once against one: {ceiling:.2f}x (the machine's ceiling)")
    print(f"  overhead per case: {1e3 * overhead:.1f} ms = {100 * overhead / 0.5:.1f} % of a "
          f"0.5 s case (target <= 5 %); {100 * overhead / per_case:.1f} % of this case")
    atomic_write_text(Path(a.out), json.dumps(res, indent=2) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
