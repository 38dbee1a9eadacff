"""Paper fig 4: coordination error against contact torque over several contacts, for virtual
coupling (VC: error = torque / K_vc, the dashed reference line) and the passive-decomposition
coupling (PD: error near zero at any torque). Samples within ``SETTLE`` s of a contact onset
(the onset impulse and the push transient) are left out.

Run: ``python diagrams/error_vs_torque.py [--out DIR] [--quick]``.
"""

from __future__ import annotations

import sys
from pathlib import Path

try:
    import vtc_drake  # noqa: F401
except ModuleNotFoundError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from vtc_drake import experiments as ex
from vtc_drake.figures import RefLine, Series, scatter_figure

NAME = "error_vs_torque"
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


def run(out_dir, quick: bool = False) -> dict:
    out = Path(out_dir)
    runs = {label: ex.run_scenario(ex.contact_scenario(k, quick=quick))
            for label, k in (("VC", "vc"), ("PD", "transparent"))}
    K_vc = float(runs["VC"].scenario.coupling.matrices(2)[1][0, 0])
    series, measured = [], {"K_vc": K_vc, "expected_vc_slope": 1.0 / K_vc}
    for k, r in runs.items():
        m = _in_contact(r)
        x, y = ex.contact_torque(r)[m], r.error[m, 0]
        series.append(Series(k, x[::EVERY], y[::EVERY]))
        measured[f"{k.lower()}_slope_all_samples"] = float(x @ y / (x @ x))
        measured[f"{k.lower()}_slope_holds"] = ex.steady_error_fit(r)["slope"]
        measured[f"{k.lower()}_samples"] = int(m.sum())
        measured[f"{k.lower()}_max_abs_error_in_contact"] = float(np.abs(y).max())
    chart = scatter_figure(series, lines=[RefLine("1/K_vc (VC prediction)", 1.0 / K_vc)],
                           x_title="contact torque, joint 1 [N m]",
                           y_title="coordination error, joint 1 [rad]",
                           title="Coordination error vs. contact torque")
    figures = ex.save_figures(chart, out, "fig4_error_vs_torque")
    path = ex.write_json(out / f"{NAME}.json", measured)
    return {"name": NAME, "figures": figures, "json": path, "measured": measured, "runs": runs}


if __name__ == "__main__":
    ex.script_main(run, NAME, __doc__)
