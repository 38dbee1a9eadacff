"""Beyond the paper: nonlinear stability maps against the linear analysis's boundary (sweeps
on Dask): both couplings over the hand's impedance (K_h, B_h) at a contact hold, and the
standard coupling over its own gains (K_vc, B_vc): which coupling impedances the sampled loop
renders stably (its Z-width, in the coupling's terms).

The scenario is ``contact-hold``: the hand moves into the wall and holds its set-point 2 rad
past it. Each case sets the hand's stiffness K_h and damping B_h (every joint) and the
coupling, simulates 6 s (the verdict: the device speed's envelope decays faster than 0.1/s
over the last 4.5 s, or has settled) and linearises the loop at that hold (the verdict:
spectral radius < 1). The maps show the simulated verdict and growth rate with the linear
verdict's boundary drawn between cells; the measured numbers count where the two agree and
list the cases where they do not. The second map holds the paper's hand and sweeps the VC
gains over four decades of K_vc and B_vc up to 0.1 N m s/rad, where the device-side damper,
sampled, overpowers the light distal joint.

Run: ``python diagrams/stability_map.py [--out DIR] [--quick]`` from a checkout (``vtc reproduce
--full`` runs it too). It starts a Dask LocalCluster of the machine's cores.
"""

from __future__ import annotations

import os
from pathlib import Path

from vtc_drake.studies import experiments as ex

NAME = "stability_map"
#: the title the index shows
TITLE = ("Beyond the paper — nonlinear stability maps against the linear boundary: both "
         "couplings over the hand's impedance (K_h, B_h), VC over its gains (K_vc, B_vc) "
         "(sweeps)")

#: the grid: hand stiffness [N m/rad], hand damping [N m s/rad], the couplings
GRID = ["human.stiffness=0.5:8:16", "human.damping=0:0.1:6",
        "coupling=[!VirtualCoupling {}, !TransparentCoupling {}]"]
QUICK_GRID = ["human.stiffness=[0.5, 2.5, 6.0]", "human.damping=[0.0, 0.05]",
              "coupling=[!VirtualCoupling {}, !TransparentCoupling {}]"]
#: the second map: the standard coupling's gains [N m/rad], [N m s/rad]
GAINS = ["coupling.K_vc=log:0.1:100:7", "coupling.B_vc=[0.0, 0.01, 0.03, 0.1]"]
QUICK_GAINS = ["coupling.K_vc=[0.1, 100.0]", "coupling.B_vc=[0.0, 0.1]"]


def spec(quick: bool = False, which: str = "hand"):
    from vtc_drake.scenarios import get_scenario
    from vtc_drake.studies.sweep import make_spec

    if which == "hand":
        grid = QUICK_GRID if quick else GRID
    else:
        grid = QUICK_GAINS if quick else GAINS
    return make_spec(get_scenario("contact-hold"), grid=grid, metrics=["stability", "linear"],
                     duration=4.0 if quick else None)


def run(out_dir, quick: bool = False, workers: int | None = None) -> dict:
    from distributed import Client

    from vtc_drake.studies.sweep import local_cluster, run_sweep

    out = Path(out_dir)
    cluster = local_cluster(workers or os.cpu_count() or 1)
    client = Client(cluster)
    try:
        hs, gs = spec(quick, "hand"), spec(quick, "gains")
        hand = run_sweep(hs, out / "sweep", client=client)
        gains = run_sweep(gs, out / "gains", client=client)
    finally:
        client.close()
        cluster.close()
    measured = _measured(hand, hs)
    measured["gains"] = _measured(gains, gs)
    path = ex.write_json(out / f"{NAME}.json", measured)
    figures = [str(Path("sweep") / f) for f in hand.figures]
    figures += [str(Path("gains") / f) for f in gains.figures]
    return {"name": NAME, "figures": figures, "json": path, "measured": measured, "runs": {},
            "pages": ["sweep/index.html", "gains/index.html"]}


def _measured(s, sp) -> dict:
    from vtc_drake.studies.sweep import agreement

    t = s.table.copy()
    if "coupling" not in t:  # one coupling: the scenario's
        t["coupling"] = {"vc": "VirtualCoupling"}.get(sp.scenario().coupling.kind,
                                                      sp.scenario().coupling.kind)
    ag = agreement(t)
    cols = [a.path for a in sp.grid if a.path != "coupling"] + [
        "coupling", "stable", "growth_rate", "decay_ratio", "spectral_radius", "linear_stable"]
    disagree = t[t["case"].isin(ag.get("disagree_cases", []))][cols].to_dict("records")
    unstable = t[(t["status"] == "ok") & (t["linear_stable"] == False)]  # noqa: E712
    return {
        "cases": s.cases, "failed": s.failed, "workers": s.workers,
        "wall_time_s": s.wall_time,
        "agree": ag.get("agree"), "compared": ag.get("cases"), "disagree": disagree,
        "linear_unstable_by_coupling": {str(k): int(v) for k, v in
                                        unstable.groupby("coupling").size().items()},
        "simulated_unstable_by_coupling": {
            str(k): int(v) for k, v in t[t["stable"] == False]  # noqa: E712
            .groupby("coupling").size().items()},
        "not_verified": t.loc[t["linear_stable"].isna(), cols + ["analysis_note"]]
        .to_dict("records") if "linear_stable" in t else [],
    }

