"""Paper figs 6-7: a press into the wall beyond the motor's torque limit (0.12 N m), without
(fig 6: the observer is fed the commanded torque and winds up, the proxy sinks into the wall and
the error jumps on release) and with (fig 7) the anti-wind-up (the observer is fed the applied,
saturated torque). Panels: angles, error, applied and commanded device torque, true and
estimated human torque.

The after-release error is measured over a fixed window, the second after the hand starts to
leave the wall (:data:`AFTER_RELEASE`), and the run goes on long enough after it to settle.

Run: ``python diagrams/saturation.py [--out DIR] [--quick]`` (from a checkout).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vtc_drake.output.figures import time_series_figure
from vtc_drake.studies import experiments as ex

NAME = "saturation"
#: the title the index shows
TITLE = "Figs. 6-7 — torque saturation without/with anti-wind-up"


#: the window after the release begins over which the error is measured [s]
AFTER_RELEASE = 1.0


def release_time(scenario) -> float:
    """When the hand's intended trajectory starts to leave the wall: the start of the last
    move of its waypoints [s]."""
    wps = scenario.human.waypoints
    moves = [a[0] for a, b in zip(wps, wps[1:]) if a[1:] != b[1:]]
    return float(moves[-1])


def _measure(r) -> dict:
    limit = r.scenario.device.torque_limit[0]
    saturated = np.abs(r.tau_device_cmd[:, 0]) > limit * (1 - 1e-9)
    end = int(np.flatnonzero(saturated)[-1]) + 1 if saturated.any() else 0  # leaves saturation
    t_r = release_time(r.scenario)
    after = (r.t >= t_r) & (r.t <= t_r + AFTER_RELEASE)
    return {
        "release_s": t_r,
        "after_release_window_s": [t_r, t_r + AFTER_RELEASE],
        "max_abs_error_after_release": float(np.abs(r.error[after, 0]).max()),
        "settle_time_after_window_s": float(r.t[-1] - (t_r + AFTER_RELEASE)),
        "peak_estimate": float(np.abs(r.f_human_est[:, 0]).max()),
        "peak_true_human_torque": float(np.abs(r.f_human[:, 0]).max()),
        "max_penetration": float(ex.penetration(r).max()),
        "max_abs_error": float(np.abs(r.error[:, 0]).max()),
        "saturation_end": float(r.t[min(end, r.t.size - 1)]),
        "saturated_fraction": float(saturated.mean()),
    }


def run(out_dir, quick: bool = False) -> dict:
    out = Path(out_dir)
    runs = {"without anti-wind-up": ex.run_scenario(ex.saturation_scenario(False, quick=quick)),
            "with anti-wind-up": ex.run_scenario(ex.saturation_scenario(True, quick=quick))}
    figures = []
    for (label, r), fig in zip(runs.items(), ("fig6_saturation_windup",
                                              "fig7_saturation_antiwindup")):
        chart = time_series_figure(ex.time_panels({label: r}, command=True, estimate=True),
                                   title=f"Torque saturation, {label}",
                                   shade=ex.phases(r, holds=False, saturation=True))
        figures += ex.save_figures(chart, out, fig)
    m = {k: _measure(r) for k, r in runs.items()}
    measured = {"without": m["without anti-wind-up"], "with": m["with anti-wind-up"],
                "torque_limit": runs["with anti-wind-up"].scenario.device.torque_limit[0]}
    path = ex.write_json(out / f"{NAME}.json", measured)
    return {"name": NAME, "figures": figures, "json": path, "measured": measured, "runs": runs}

