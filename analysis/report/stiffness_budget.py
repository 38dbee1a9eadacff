"""The report's stiffness budget: how far the coupling's gains scale on this device, each
limit with its route and its evidence (docs/analysis.md, The stiffness budget)."""

from __future__ import annotations

import math
import time

import altair as alt

from analysis.report.charts import svg
from analysis.sampled_loop.budget import (
    CRITERIA,
    GAINS,
    GainScale,
    measured_growth,
    scale_intervals,
    start_states,
)
from analysis.sampled_loop.loop_passivity import port_passivity_index

__all__ = ["step_stiffness_budget", "budget_sentence", "budget_chart", "closed_forms"]

#: the scale searched, around the scenario's own (1)
SCALE_RANGE = (0.01, 1000.0)


def _certify(gs: GainScale, row: dict) -> dict:
    """A passive row's evidence beyond the sweep: the lifted port's KYP certificate just
    inside the limit (at 0.99 of it), or at the scenario's own scale when there is no
    limit in range."""
    scale = 0.99 * row["largest"] if row["largest"] is not None else 1.0
    eq, J = gs.loop(scale)
    if J is None:
        return {"scale": scale, "verified": False, "why": "no equilibrium there"}
    p = port_passivity_index(eq, gs.N, jacobians=J, method="both", solvers=("CLARABEL",))
    return {"scale": float(scale), "index": float(p.index), "verified": bool(p.verified),
            "passive": bool(p.passive), "status": p.status, "N": gs.N}


def ground_truth(gs: GainScale, full, limit: float, *, duration: float = 2.0) -> list[dict]:
    """The nonlinear simulation at 0.99 and 1.01 of the exact stable limit of ``gs.gain``: the
    smooth loop (what the analysis linearises: its oscillation must decay below, grow above)
    and the ``full`` one (every fault, quantisation and friction on: a steady oscillation is
    a limit cycle, its amplitude and frequency measured), each started at the equilibrium
    with a kick (:func:`~analysis.sampled_loop.budget.measured_growth`; the full loop at
    accuracy 1e-6, its friction's regularisation stalls a tighter one)."""
    from analysis.sampled_loop.equilibrium import smooth_loop

    set_aside = smooth_loop(full)[1]
    out = []
    for f in (0.99, 1.01):
        eq, _ = gs.loop(limit * f)
        start = (eq.q_device, eq.q_proxy)
        for name, scenario, acc in (("smooth", gs.scenario, 1e-9), ("as built", full, 1e-6)):
            if name == "as built" and not set_aside:
                continue  # nothing set aside: the same loop
            m = measured_growth(scenario, gs.hold, gs.gain, limit * f, duration=duration,
                                start=start, start_state=start_states(eq), kick=1e-4,
                                accuracy=acc)
            m.update(loop=name, at=f)
            out.append(m)
    return out


def _truth_text(rows: list[dict]) -> str:
    """The ground truth in words: does the smooth loop confirm the limit to 1 %, and does the
    device as built buzz there."""
    sm = {r["at"]: r for r in rows if r["loop"] == "smooth"}
    ok = (sm[0.99]["rate"] < 0 and not sm[0.99]["diverged"]) and (
        sm[1.01]["rate"] > 0 or sm[1.01]["diverged"])
    text = ("simulation: the smooth loop decays at x0.99 of it and grows at x1.01 (the limit "
            "confirmed to 1 %)" if ok else "simulation DISAGREES with the limit: the smooth "
            f"loop's rate is {sm[0.99]['rate']:.3g}/s at x0.99, {sm[1.01]['rate']:.3g}/s at "
            "x1.01")
    for r in rows:
        if r["loop"] == "as built":
            text += (f"; as built at x{r['at']:g} of it: " + (
                "diverged" if r["diverged"] else
                f"a steady oscillation of {r['amplitude']:.3g} rad/s at {r['frequency']:.3g} Hz"
                f" (envelope rate {r['rate']:.3g}/s)" if r["rate"] > -0.1 else
                f"decays ({r['rate']:.3g}/s)"))
    return text


def step_stiffness_budget(s, qh, say=None, *, n_grid: int = 11, full=None) -> dict:
    """Every gain's (``K_vc``, ``B_vc``) stable and passive scale intervals at the hold ``qh``
    of the scenario as analysed ``s``, by the exact sampled-data analysis; a passive limit
    with its KYP certificate just inside it; with ``full`` (the scenario with everything the
    analysis set aside), the ground truth at the stable limit of K_vc
    (:func:`ground_truth`)."""
    say = say or (lambda msg: None)
    t0 = time.perf_counter()
    rows = []
    for gain in GAINS:
        say(f"stiffness budget: {gain} scaled over [{SCALE_RANGE[0]:g}, {SCALE_RANGE[1]:g}]")
        gs = GainScale(s, qh, gain)
        for crit in CRITERIA:
            r = scale_intervals(gs, crit, lo=SCALE_RANGE[0], hi=SCALE_RANGE[1],
                                n=n_grid).as_dict()
            r["route"] = "exact sampled-data analysis" + (
                " (spectral radius with the scenario's hand)" if crit == "stable" else
                f" (the human port's lifted index, N = {gs.N}, by frequency sweep)")
            if crit == "passive" and r["nominal_holds"]:
                r["certificate"] = _certify(gs, r)
            if crit == "stable" and gain == "K_vc" and full is not None and \
                    r["largest"] is not None:
                say("stiffness budget: the ground truth at K_vc's stable limit (simulation)")
                r["ground_truth"] = ground_truth(gs, full, r["largest"])
                r["ground_truth_text"] = _truth_text(r["ground_truth"])
            rows.append(r)
    out = {"rows": rows, "closed_forms": closed_forms(s, rows), "scale_range": SCALE_RANGE,
           "seconds": time.perf_counter() - t0,
           "parametrisation": "each gain scaled on every joint together (the other fixed); "
           "each scale's equilibrium at the same hand set-point found again"}
    out["sentence"] = budget_sentence(out)
    return out


def _routes(s) -> list[tuple[str, str, str, object]]:
    """The closed forms that speak for this device: ``(name, criterion, assumes, b_min(K, B))``
    with ``b_min`` the device damping a 1-DOF joint needs (docs/analysis.md, Closed-form
    device conditions)."""
    from analysis.lti import device_bounds as db

    T, dev = s.period, s.device
    est = dev.sensing.estimator if dev.sensing.kind == "encoder" else None
    order = int(getattr(est, "order", 0)) if est is not None and est.kind == \
        "filtered_difference" else 0
    fc = float(est.cutoff) if order else None
    d, frac = int(s.faults.torque_delay), float(dev.actuator.compute_delay)
    one = "1-DOF per joint, the proxy held by a stiff wall (the device feels the coupling)"
    out = [("Colgate & Schenkel: b ≥ K T/2 + |B|", "passive",
            one + ", velocity by backward difference, no delay",
            lambda K, B: db.colgate_bound(K, B, T))]
    if order:
        out.append((f"filtered wall: b ≥ K T/2 + ρ(F) B (order {order}, {fc:g} Hz)", "passive",
                    one + ", no delay", lambda K, B: db.filtered_bound(K, B, T, order, fc)))
    if d or frac:
        out.append((f"delayed wall, exact (d = {d}, δ = {frac:g})", "passive",
                    one + (", the velocity filter" if order else ""),
                    lambda K, B: db.delay_bound(K, B, T, d, frac, order=order, cutoff_hz=fc)))
        out.append((f"delayed wall, sufficient closed form (d = {d}, δ = {frac:g})", "passive",
                    one, lambda K, B: db.delay_bounds(K, B, T, d, frac, order=order,
                                                      cutoff_hz=fc).sufficient))
    return out


def _scale_where(bmin, b: float, K0: float, B0: float, gain: str) -> float | None:
    """The scale of ``gain`` at which ``bmin`` reaches the joint's damping ``b`` (None: it is
    above ``b`` already at zero, or never reaches it in the searched range)."""
    from scipy.optimize import brentq

    def g(x):
        return bmin(K0 * x, B0) - b if gain == "K_vc" else bmin(K0, B0 * x) - b

    lo, hi = 0.0, SCALE_RANGE[1]
    if g(lo) > 0:
        return None
    if g(hi) < 0:
        return math.inf
    return float(brentq(g, lo, hi, xtol=1e-9, rtol=1e-10))


def closed_forms(s, rows: list[dict]) -> list[dict]:
    """Each closed form's limit on each gain's scale (the worst joint), beside the exact
    analysis's limit of the same criterion: which is conservative, and by how much."""
    import numpy as np

    n = s.num_joints
    B, K, _ = s.coupling.matrices(n)
    b_d = np.asarray(s.device.damping, float)
    out = []
    for gain in GAINS:
        exact = next((r for r in rows if r["gain"] == gain and r["criterion"] == "passive"),
                     None)
        for name, crit, assumes, bmin in _routes(s):
            per = [_scale_where(bmin, b_d[j], K[j, j], B[j, j], gain) for j in range(n)]
            ok = [x for x in per if x is not None]
            scale = min(ok) if len(ok) == n else None
            text = ("no passive scale (the joint's damping is below the bound at zero)"
                    if scale is None else f"x{scale:.4g}")
            vs = "—"
            if exact is not None and exact["largest"] is not None and scale is not None:
                e = exact["largest"]
                rel = (scale - e) / e
                vs = (f"conservative by {100 * -rel:.3g} % (exact x{e:.4g})" if rel < -1e-6 else
                      f"NOT conservative: above the exact limit by {100 * rel:.3g} % (exact "
                      f"x{e:.4g})" if rel > 1e-6 else f"equal (exact x{e:.4g})")
            out.append({"gain": gain, "criterion": crit, "name": name, "assumes": assumes,
                        "scale": scale, "text": text, "versus": vs})
    return out


def _limit(row: dict) -> str:
    unit = "N m/rad" if row["gain"] == "K_vc" else "N m s/rad"
    if not row["nominal_holds"]:
        return f"not {row['criterion']} even at the scenario's own {row['gain']}"
    if row["largest"] is None:
        return (f"{row['criterion']} up to the search's end (x{row['hi']:g}): no limit found "
                "there")
    pj = ", ".join(f"{x:.3g}" for x in row["per_joint"])
    return f"{row['criterion']} up to [{pj}] {unit} (x{row['largest']:.3g})"


def budget_sentence(b: dict) -> str:
    """The budget's verdict in words, e.g. "K_vc: stable up to [13.4, 11.5] N m/rad (x96),
    passive up to [1.24, 1.06] N m/rad (x8.8), exact analysis; ...". A passive limit that its
    certificate does not verify says so."""
    parts = []
    for gain in GAINS:
        rows = [r for r in b["rows"] if r["gain"] == gain]
        texts = []
        for r in rows:
            t = _limit(r)
            if r.get("ground_truth_text"):
                t += f" ({r['ground_truth_text']})"
            cert = r.get("certificate")
            if cert is not None and not cert["verified"]:
                t += " (its KYP certificate did not verify: a sweep value only)"
            texts.append(t)
        parts.append(f"{gain} on this device: " + "; ".join(texts))
    return ". ".join(parts) + " (exact sampled-data analysis, at the analysed hold)"


def budget_chart(b: dict) -> str:
    """Each route's limit as a mark on one log axis of the gain's scale (1: the scenario's),
    one row per gain and criterion."""
    pts, rules = [], [{"x": 1.0}]
    for r in b["rows"]:
        if r["largest"] is None:
            continue
        pts.append({"x": r["largest"], "row": f"{r['gain']} {r['criterion']}",
                    "route": r["route"].split(" (")[0],
                    "status": "yes" if r["criterion"] == "stable" else "no"})
    for c in b.get("closed_forms", []):
        if c.get("scale") is not None and math.isfinite(c["scale"]):
            pts.append({"x": c["scale"], "row": f"{c['gain']} {c['criterion']}",
                        "route": c["name"], "status": "not verified"})
    lo, hi = b["scale_range"]
    xs = alt.Scale(type="log", domain=[lo, hi])
    marks = alt.Chart(alt.Data(values=pts)).mark_point(size=90, filled=True).encode(
        x=alt.X("x:Q", scale=xs, title="scale of the gain (1 = the scenario's)"),
        y=alt.Y("row:N", title=None),
        shape=alt.Shape("route:N", title="route"),
        color=alt.Color("route:N", title="route"),
        tooltip=["route:N", "x:Q"])
    one = alt.Chart(alt.Data(values=rules)).mark_rule(strokeDash=[6, 3], color="#555").encode(
        x=alt.X("x:Q", scale=xs))
    return svg(alt.layer(one, marks).properties(
        width=460, height=40 * max(len({p['row'] for p in pts}), 1) + 40,
        title="Stiffness budget: each route's limit (the dashed line: this scenario)"))
