"""Paper fig 3: the contact task with standard virtual coupling (VC) and the transparent
(passive-decomposition) coupling: joint-1 angles of device and proxy, coordination error,
device and contact torques. A second figure compares the transparent coupling fed the
observer's human-torque estimate with it fed the true human torque (an ideal force sensor).

Run: ``python diagrams/contact_task.py [--out DIR] [--quick]`` (from a checkout).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vtc_drake.output.figures import Panel, Series, time_series_figure
from vtc_drake.studies import experiments as ex

NAME = "contact_task"
#: the title the index shows
TITLE = "Fig. 3 — contact task, VC vs. transparent"


def run(out_dir, quick: bool = False) -> dict:
    out = Path(out_dir)
    runs = {label: ex.run_scenario(ex.contact_scenario(k, quick=quick))
            for label, k in (("VC", "vc"), ("transparent", "transparent"))}
    tr_true = ex.run_scenario(ex.contact_scenario("transparent", quick=quick,
                                                  human_force="true"))
    figures = ex.save_figures(
        time_series_figure(ex.time_panels(runs, contact=True),
                           title="Contact task: virtual coupling vs. passive decomposition",
                           shade=ex.phases(runs["VC"], label="VC")),
        out, "fig3_contact_task")
    tr = runs["transparent"]
    force_runs = {"transparent with estimated F1": tr, "transparent with true F1": tr_true}
    figures += ex.save_figures(time_series_figure(
        [Panel("error q0,device − q0,proxy [rad]",
               [Series(k, r.t, r.error[:, 0]) for k, r in force_runs.items()]),
         Panel("human torque 0 [N m]",
               [Series("true", tr.t, tr.f_human[:, 0]),
                Series("observer estimate", tr.t, tr.f_human_est[:, 0], dash=True)])],
        title="Transparent coupling: observer-estimated vs. true human torque",
        shade=ex.phases(tr, label="transparent")), out, "fig3b_human_force")
    K_vc = float(runs["VC"].scenario.coupling.matrices(2)[1][0, 0])
    fits = {k: ex.steady_error_fit(r) for k, r in runs.items()}
    measured = {
        "K_vc": K_vc,
        "vc_slope": fits["VC"]["slope"],
        "vc_slope_expected": 1.0 / K_vc,
        "transparent_slope": fits["transparent"]["slope"],
        "holds": {k: f["holds"] for k, f in fits.items()},
        "max_abs_error": {k: float(np.abs(r.error[:, 0]).max()) for k, r in runs.items()},
        "transparent_max_abs_error_estimated_force": float(np.abs(tr.error[:, 0]).max()),
        "transparent_max_abs_error_true_force": float(np.abs(tr_true.error[:, 0]).max()),
        "transparent_rms_error_estimated_force": float(np.sqrt(np.mean(tr.error[:, 0] ** 2))),
        "transparent_rms_error_true_force": float(np.sqrt(np.mean(tr_true.error[:, 0] ** 2))),
        "max_contact_torque": {k: float(ex.contact_torque(r).max()) for k, r in runs.items()},
        "duration": tr.scenario.duration,
    }
    path = ex.write_json(out / f"{NAME}.json", measured)
    runs["transparent true F1"] = tr_true
    return {"name": NAME, "figures": figures, "json": path, "measured": measured, "runs": runs}
