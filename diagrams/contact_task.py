"""Paper fig 3: the contact task with standard virtual coupling (VC) and the transparent
passive-decomposition coupling (PD): joint-1 angles of device and proxy, coordination error,
device and contact torques. A second figure compares PD fed the observer's human-torque
estimate with PD fed the true human torque (an ideal force sensor).

Run: ``python diagrams/contact_task.py [--out DIR] [--quick]``.
"""

from __future__ import annotations

import sys
from pathlib import Path

try:
    import vtc_drake  # noqa: F401
except ModuleNotFoundError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from vtc_drake.output.figures import Panel, Series, time_series_figure
from vtc_drake.studies import experiments as ex

NAME = "contact_task"


def run(out_dir, quick: bool = False) -> dict:
    out = Path(out_dir)
    runs = {label: ex.run_scenario(ex.contact_scenario(k, quick=quick))
            for label, k in (("VC", "vc"), ("PD", "transparent"))}
    pd_true = ex.run_scenario(ex.contact_scenario("transparent", quick=quick,
                                                  human_force="true"))
    figures = ex.save_figures(
        time_series_figure(ex.time_panels(runs, contact=True),
                           title="Contact task: virtual coupling vs. passive decomposition",
                           shade=ex.phases(runs["VC"], label="VC")),
        out, "fig3_contact_task")
    pd = runs["PD"]
    force_runs = {"PD with estimated F1": pd, "PD with true F1": pd_true}
    figures += ex.save_figures(time_series_figure(
        [Panel("error q0,device − q0,proxy [rad]",
               [Series(k, r.t, r.error[:, 0]) for k, r in force_runs.items()]),
         Panel("human torque 0 [N m]",
               [Series("true", pd.t, pd.f_human[:, 0]),
                Series("observer estimate", pd.t, pd.f_human_est[:, 0], dash=True)])],
        title="PD coupling: observer-estimated vs. true human torque",
        shade=ex.phases(pd, label="PD")), out, "fig3b_human_force")
    K_vc = float(runs["VC"].scenario.coupling.matrices(2)[1][0, 0])
    fits = {k: ex.steady_error_fit(r) for k, r in runs.items()}
    measured = {
        "K_vc": K_vc,
        "vc_slope": fits["VC"]["slope"],
        "vc_slope_expected": 1.0 / K_vc,
        "pd_slope": fits["PD"]["slope"],
        "holds": {k: f["holds"] for k, f in fits.items()},
        "max_abs_error": {k: float(np.abs(r.error[:, 0]).max()) for k, r in runs.items()},
        "pd_max_abs_error_estimated_force": float(np.abs(pd.error[:, 0]).max()),
        "pd_max_abs_error_true_force": float(np.abs(pd_true.error[:, 0]).max()),
        "pd_rms_error_estimated_force": float(np.sqrt(np.mean(pd.error[:, 0] ** 2))),
        "pd_rms_error_true_force": float(np.sqrt(np.mean(pd_true.error[:, 0] ** 2))),
        "max_contact_torque": {k: float(ex.contact_torque(r).max()) for k, r in runs.items()},
        "duration": pd.scenario.duration,
    }
    path = ex.write_json(out / f"{NAME}.json", measured)
    runs["PD true F1"] = pd_true
    return {"name": NAME, "figures": figures, "json": path, "measured": measured, "runs": runs}


if __name__ == "__main__":
    ex.script_main(run, NAME, __doc__)
