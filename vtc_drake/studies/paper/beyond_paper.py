"""Beyond the paper: the transparent (passive-decomposition) coupling with a device inertia
estimate off by -30 % and +30 % (docs/model.md, Couplings, last paragraph). phi and the observer
use the wrong model, yet at a static contact F_L = 0, so the steady coordination error stays
near zero whatever the estimate; only the transients change.

Run: ``python diagrams/beyond_paper.py [--out DIR] [--quick]`` (from a checkout).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vtc_drake.output.figures import Panel, Series, time_series_figure
from vtc_drake.studies import experiments as ex

NAME = "beyond_paper"
#: the title the index shows
TITLE = "Beyond the paper — the transparent coupling with a ±30 % device inertia estimate"
SCALES = (0.7, 1.0, 1.3)


def run(out_dir, quick: bool = False) -> dict:
    out = Path(out_dir)
    runs = {f"estimate × {s:g}": ex.run_scenario(ex.contact_scenario("transparent", quick=quick,
                                                                     estimate_scale=s))
            for s in SCALES}
    vc = ex.run_scenario(ex.contact_scenario("vc", quick=quick))
    panels = [
        Panel("error q0,device − q0,proxy [rad]",
              [Series(k, r.t, r.error[:, 0]) for k, r in runs.items()]),
        Panel("contact torque 0 [N m]",
              [Series(k, r.t, ex.contact_torque(r)) for k, r in runs.items()]),
        Panel("human torque estimate 0 [N m]",
              [Series(k, r.t, r.f_human_est[:, 0]) for k, r in runs.items()]),
    ]
    figures = ex.save_figures(time_series_figure(
        panels, title="Transparent coupling with a wrong device inertia estimate (±30 %)",
        shade=ex.phases(next(iter(runs.values())), label="estimate × 0.7")), out,
        "beyond_inertia_estimate")
    fits = {s: ex.steady_error_fit(r) for s, r in zip(SCALES, runs.values())}
    measured = {
        "scales": list(SCALES),
        "transparent_slope": {f"{s:g}": fits[s]["slope"] for s in SCALES},
        "transparent_hold_errors": {f"{s:g}": [h["error"] for h in fits[s]["holds"]]
                                    for s in SCALES},
        "transparent_max_abs_error": {f"{s:g}": float(np.abs(r.error[:, 0]).max())
                             for s, r in zip(SCALES, runs.values())},
        "vc_slope": ex.steady_error_fit(vc)["slope"],
    }
    path = ex.write_json(out / f"{NAME}.json", measured)
    return {"name": NAME, "figures": figures, "json": path, "measured": measured, "runs": runs}

