"""Paper fig 5: free "shaking" with the transparent (passive-decomposition) coupling and
inertia scaling eta = 0.65, 1 and 1.5. With an impedance human the motion itself changes with
eta, so the apparent inertia is measured (least squares of the human torque against the
device's acceleration over the steady shaking) and compared with eta * M_L (docs/model.md,
Parameters; the measurements in vtc_drake/studies/experiments.py).

Run: ``python diagrams/inertia_scaling.py [--out DIR] [--quick]`` (from a checkout).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vtc_drake.output.figures import Panel, RefLine, Series, scatter_figure, time_series_figure
from vtc_drake.studies import experiments as ex

NAME = "inertia_scaling"
#: the title the index shows
TITLE = "Fig. 5 — inertia scaling in free shaking"
ETAS = (0.65, 1.0, 1.5)


def run(out_dir, quick: bool = False) -> dict:
    out = Path(out_dir)
    runs = {f"η = {eta:g}": ex.run_scenario(ex.inertia_scenario(eta, quick=quick)) for eta in ETAS}
    first = next(iter(runs.values()))
    start, stop = ex.shaking_window(first.scenario)
    M_L = float(ex.locked_inertia(first.scenario)[0, 0])
    fits = {eta: ex.apparent_inertia(r, start, stop) for eta, r in zip(ETAS, runs.values())}
    panels = [
        Panel("angle q0, device [rad]", [Series(k, r.t, r.q_device[:, 0]) for k, r in runs.items()]),
        Panel("human torque 0 [N m]", [Series(k, r.t, r.f_human[:, 0]) for k, r in runs.items()]),
        Panel("error q0,device − q0,proxy [rad]",
              [Series(k, r.t, r.error[:, 0]) for k, r in runs.items()]),
    ]
    figures = ex.save_figures(time_series_figure(
        panels, title="Inertia scaling: free shaking with η = 0.65, 1, 1.5",
        shade=[(start, stop, "steady shaking (measured)")]), out, "fig5_inertia_scaling")
    eta = np.array(ETAS)
    chart = scatter_figure(
        [Series("measured (least squares)", eta, np.array([fits[e]["inertia"] for e in ETAS]))],
        lines=[RefLine("η · M_L", M_L)], x_title="inertia scaling η [-]", point_size=90,
        zero=True, y_title="apparent inertia, joint 0 [kg m²]",
        title=f"Apparent inertia felt by the human; M_L = M1 + M2 = {M_L:.3g} kg m² (the locked "
              "device + proxy inertia, joint 0)")
    figures += ex.save_figures(chart, out, "fig5b_apparent_inertia")
    measured = {
        "M_L": M_L,
        "window": [start, stop],
        "fits": {f"{e:g}": fits[e] for e in ETAS},
        "apparent_inertia": {f"{e:g}": fits[e]["inertia"] for e in ETAS},
        "expected_inertia": {f"{e:g}": e * M_L for e in ETAS},
        "ratio_to_expected": {f"{e:g}": fits[e]["inertia"] / (e * M_L) for e in ETAS},
        "inertia_ratio_065_to_1": fits[0.65]["inertia"] / fits[1.0]["inertia"],
        "human_torque_rms_ratio_065_to_1":
            fits[0.65]["rms_human_torque"] / fits[1.0]["rms_human_torque"],
        "force_per_acceleration_ratio_065_to_1":
            (fits[0.65]["rms_human_torque"] / fits[0.65]["rms_acceleration"])
            / (fits[1.0]["rms_human_torque"] / fits[1.0]["rms_acceleration"]),
    }
    path = ex.write_json(out / f"{NAME}.json", measured)
    return {"name": NAME, "figures": figures, "json": path, "measured": measured, "runs": runs}

