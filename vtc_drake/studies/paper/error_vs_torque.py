"""Paper fig 4: coordination error against contact torque, one point per steady hold (as the
paper's), for virtual coupling (VC: error = torque / K_vc, the dashed reference line) and the
transparent (passive-decomposition) coupling (error near zero at any torque). The hand
presses the wall at several forces (a ladder of set-points, :data:`LADDER`); each point is the
mean over the hold's steady window (:func:`vtc_drake.studies.experiments.hold_windows`). The
in-contact samples' slope (samples within ``SETTLE`` s of a contact onset left out) is kept in
the JSON.

Run: ``python diagrams/error_vs_torque.py [--out DIR] [--quick]`` (from a checkout).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vtc_drake.output.figures import RefLine, Series, scatter_figure
from vtc_drake.studies import experiments as ex

NAME = "error_vs_torque"
#: the title the index shows
TITLE = "Fig. 4 — coordination error vs. contact torque"
SETTLE = 0.5  # s after each contact onset (the bounce on the wall dies out)
EVERY = 10  # plot every 10th sample (1 kHz log)


def _in_contact(r) -> np.ndarray:
    """Samples in contact for at least SETTLE s."""
    c = r.contact.astype(bool)
    n = int(round(SETTLE / r.scenario.period))
    run_len = np.zeros(c.size, int)
    for k in range(c.size):
        run_len[k] = run_len[k - 1] + 1 if c[k] and k else int(c[k])
    return run_len > n


#: the hand's set-points [rad] of the press ladder: one steady hold each, a point each
LADDER = (1.25, 1.5, 1.75, 2.0, 2.25, 2.5, 2.75)
QUICK_LADDER = (1.5, 2.0, 2.75)


def ladder_scenario(coupling: str, *, quick: bool = False):
    """The contact task's device, wall and hand pressing at several forces: approach, then a
    1.2 s hold at each set-point of :data:`LADDER`, release."""
    s = ex.contact_scenario(coupling)
    steps = QUICK_LADDER if quick else LADDER
    wps, t = [[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]], 1.2
    for q in steps:
        wps += [[t, q, 0.0], [t + 1.2, q, 0.0]]
        t += 1.6
    wps.append([t + 0.8, 0.0, 0.0])
    s.human.waypoints = wps
    s.name = "contact-ladder"
    return s.replace(duration=t + 2.0).validate()


def run(out_dir, quick: bool = False) -> dict:
    out = Path(out_dir)
    runs = {label: ex.run_scenario(ladder_scenario(k, quick=quick))
            for label, k in (("VC", "vc"), ("transparent", "transparent"))}
    K_vc = float(runs["VC"].scenario.coupling.matrices(2)[1][0, 0])
    series, measured = [], {"K_vc": K_vc, "expected_vc_slope": 1.0 / K_vc}
    for k, r in runs.items():
        fit = ex.steady_error_fit(r)
        x = np.array([h["torque"] for h in fit["holds"]])
        y = np.array([h["error"] for h in fit["holds"]])
        series.append(Series(f"{k} (one point per hold)", x, y))
        m = _in_contact(r)
        xs, ys = ex.contact_torque(r)[m], r.error[m, 0]
        measured[f"{k.lower()}_slope_holds"] = fit["slope"]
        measured[f"{k.lower()}_holds"] = fit["holds"]
        measured[f"{k.lower()}_slope_all_samples"] = float(xs @ ys / (xs @ xs))
        measured[f"{k.lower()}_max_abs_error_in_contact"] = float(np.abs(ys).max())
    chart = scatter_figure(series, lines=[RefLine("1/K_vc (VC prediction)", 1.0 / K_vc)],
                           point_size=70, zero=True,
                           x_title="contact torque, joint 0, steady mean per hold [N m]",
                           y_title="coordination error, joint 0, steady mean [rad]",
                           title="Coordination error vs. contact torque (steady state of "
                                 "each hold)")
    figures = ex.save_figures(chart, out, "fig4_error_vs_torque")
    path = ex.write_json(out / f"{NAME}.json", measured)
    return {"name": NAME, "figures": figures, "json": path, "measured": measured, "runs": runs}

