"""Beyond the paper: the nonlinear stability map of both couplings over the hand's impedance
(K_h, B_h) at a contact hold, against the linear analysis's boundary (a sweep on Dask).

The scenario is ``contact-hold``: the hand moves into the wall and holds its set-point 2 rad
past it. Each case sets the hand's stiffness K_h and damping B_h (every joint) and the
coupling, simulates 6 s (the verdict: the device speed's envelope decays faster than 0.1/s
over the last 4.5 s, or has settled) and linearises the loop at that hold (the verdict:
spectral radius < 1). The maps show the simulated verdict and growth rate with the linear
verdict's boundary drawn between cells; the measured numbers count where the two agree and
list the cases where they do not.

Run: ``python diagrams/stability_map.py [--out DIR] [--quick]`` (``vtc reproduce --full`` runs
it too). It starts a Dask LocalCluster of the machine's cores.
"""

from __future__ import annotations

import sys
from pathlib import Path

try:
    import vtc_drake  # noqa: F401
except ModuleNotFoundError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vtc_drake import experiments as ex

NAME = "stability_map"

#: the grid: hand stiffness [N m/rad], hand damping [N m s/rad], the couplings
GRID = ["human.stiffness=0.5:8:16", "human.damping=0:0.1:6",
        "coupling=[!VirtualCoupling {}, !TransparentCoupling {}]"]
QUICK_GRID = ["human.stiffness=[0.5, 2.5, 6.0]", "human.damping=[0.0, 0.05]",
              "coupling=[!VirtualCoupling {}, !TransparentCoupling {}]"]


def spec(quick: bool = False):
    from vtc_drake.scenarios import get_scenario
    from vtc_drake.sweep import make_spec

    return make_spec(get_scenario("contact-hold"), grid=QUICK_GRID if quick else GRID,
                     metrics=["stability", "linear"], duration=4.0 if quick else None)


def run(out_dir, quick: bool = False, workers: int | None = None) -> dict:
    from vtc_drake.sweep import run_sweep
    from vtc_drake.sweep_figures import agreement

    out = Path(out_dir)
    s = run_sweep(spec(quick), out / "sweep", workers=workers)
    t = s.table
    ag = agreement(t)
    cols = ["human.stiffness", "human.damping", "coupling", "stable", "growth_rate",
            "spectral_radius", "linear_stable"]
    disagree = t[t["case"].isin(ag.get("disagree_cases", []))][cols].to_dict("records")
    unstable = t[(t["status"] == "ok") & (t["linear_stable"] == False)]  # noqa: E712
    measured = {
        "cases": s.cases, "failed": s.failed, "workers": s.workers,
        "wall_time_s": s.wall_time,
        "agree": ag.get("agree"), "compared": ag.get("cases"), "disagree": disagree,
        "linear_unstable_by_coupling": {str(k): int(v) for k, v in
                                        unstable.groupby("coupling").size().items()},
        "simulated_unstable_by_coupling": {
            str(k): int(v) for k, v in t[t["stable"] == False]  # noqa: E712
            .groupby("coupling").size().items()},
    }
    path = ex.write_json(out / f"{NAME}.json", measured)
    return {"name": NAME, "figures": [str(Path("sweep") / f) for f in s.figures],
            "json": path, "measured": measured, "runs": {}, "index": "sweep/index.html"}


if __name__ == "__main__":
    ex.script_main(run, NAME, __doc__)
