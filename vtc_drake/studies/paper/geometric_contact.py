"""Beyond the paper: contact anywhere on the proxy's links, with objects in Drake's SceneGraph
(issue 14). The built-in ``tip-wall`` (the tool tip on a tilted Cartesian wall),
``elbow-contact`` (link 1 on an obstacle, the tip free: the paper's Fig. 1 case) and
``cluttered-7dof`` (the 7-joint URDF arm with link 3 on a shelf and the tip on a ball), each
with VC and the transparent coupling.

What is measured, at each hold of the hand: the coordination error seen at the contact point
along the contact normal, ``J e`` (``J`` the contact row's gradient, ``e = q_device − q_proxy``),
against VC's closed form. At rest the proxy's coupling torque balances the contact's
generalised force, ``K_vc e = Σ_j J_jᵀ λ_j``, so ``J_i e = Σ_j J_i K_vc⁻¹ J_jᵀ λ_j``: the normal
force (each contact's spring ``λ_j = k_j d_j``) seen through the coupling's compliance and
the contact Jacobians. The transparent coupling's is ≈ 0.

Run: ``python diagrams/geometric_contact.py [--out DIR] [--quick]`` (from a checkout).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vtc_drake.config import with_coupling
from vtc_drake.scenarios import get_scenario
from vtc_drake.models.geometry import scenario_geometry
from vtc_drake.output.figures import Panel, Series, time_series_figure
from vtc_drake.servo import kernels
from vtc_drake.studies import experiments as ex

NAME = "geometric_contact"
#: the title the index shows
TITLE = "Beyond the paper — contact anywhere on the links (SceneGraph objects)"
#: scenario -> (hold windows [s], the object whose contact is reported)
CASES = {
    "tip-wall": ([(2.0, 2.5), (3.7, 4.2)], "wall"),
    "elbow-contact": ([(2.0, 2.5), (3.7, 4.2)], "obstacle"),
    "cluttered-7dof": ([(3.2, 4.4)], "shelf"),
}


def scenario(name: str, coupling: str, quick: bool = False):
    s = get_scenario(name)
    if coupling != s.coupling.kind:
        s.coupling = with_coupling(s.coupling, coupling)
    if quick:  # up to the end of the first hold
        s.duration = CASES[name][0][0][1] + 0.05
    return s.validate()


def normal_errors(r, obj: str):
    """Per tick: the error at the object's most loaded contact along its normal, ``J_i e``,
    and VC's closed form ``Σ_j J_i K_vc⁻¹ J_jᵀ k_j d_j`` over every penetrating pair (the
    springs' static force; NaN when the object does not push)."""
    s = r.scenario
    g = scenario_geometry(s)
    oi = [i for i, o in enumerate(g.objects) if (o.name or "") == obj][0]
    K = s.coupling.matrices(s.num_joints)[1]
    K = np.diag(K) if np.ndim(K) == 1 else np.asarray(K)
    Kinv = np.linalg.inv(K)
    nw = len(s.walls)
    measured = np.full(len(r.t), np.nan)
    predicted = np.full(len(r.t), np.nan)
    for k in range(len(r.t)):
        lam = r.contact_force[k, nw:]
        if not (lam[[p for p, (o, _) in enumerate(g.pairs) if o == oi]] > 0).any():
            continue
        rows = g.rows(r.q_proxy[k])[:, kernels.W_J:]  # each pair's J
        mine = [p for p, (o, _) in enumerate(g.pairs) if o == oi]
        i = max(mine, key=lambda p: lam[p])
        measured[k] = rows[i] @ r.error[k]
        predicted[k] = sum(rows[i] @ Kinv @ rows[c.pair] * g.objects[c.obj].point_contact_stiffness
                           * c.depth for c in g.contacts(r.q_proxy[k]) if c.depth > 0)
    return measured, predicted


def run(out_dir, quick: bool = False) -> dict:
    out = Path(out_dir)
    runs, measured, panels = {}, {}, []
    for name, (holds, obj) in CASES.items():
        vc = ex.run_scenario(scenario(name, "vc", quick))
        tr = ex.run_scenario(scenario(name, "transparent", quick))
        runs[f"{name} VC"] = vc
        runs[f"{name} transparent"] = tr
        m_vc, p_vc = normal_errors(vc, obj)
        m_tr, _ = normal_errors(tr, obj)
        rows = []
        for t0, t1 in holds:
            if t1 > vc.t[-1]:
                continue
            i = (vc.t >= t0) & (vc.t <= t1)
            j = (tr.t >= t0) & (tr.t <= t1)
            rows.append({"window": [t0, t1],
                         "vc_error": float(np.nanmean(m_vc[i])),
                         "vc_closed_form": float(np.nanmean(p_vc[i])),
                         "transparent_error": float(np.nanmean(m_tr[j])),
                         "vc_in_contact": float(np.mean(np.isfinite(m_vc[i]))),
                         "transparent_in_contact": float(np.mean(np.isfinite(m_tr[j])))})
        measured[name] = {"object": obj, "holds": rows}
        fill = lambda a: np.where(np.isfinite(a), a, 0.0)  # noqa: E731 - free: no contact
        panels.append(Panel(
            f"{name}: J e [m]",
            [Series("VC", vc.t, fill(m_vc)), Series("VC closed form (at rest)", vc.t, fill(p_vc), dash=True),
             Series("transparent", tr.t, fill(m_tr))]))
    figures = ex.save_figures(time_series_figure(
        panels, title="Contact anywhere on the links: the error J e at the contact point, along its normal"),
        out, "geometric_contact")
    path = ex.write_json(out / f"{NAME}.json", measured)
    return {"name": NAME, "figures": figures, "json": path, "measured": measured, "runs": runs}

