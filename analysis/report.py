"""One-call formal analysis of a scenario: ``analyze(scenario, out_dir)`` writes
``report.html`` (verdicts first, then tables and inline SVG figures) and ``report.json`` (every
number in the report). Figures are Altair charts rendered offline with ``vl_convert``.
"""

from __future__ import annotations

import copy
import dataclasses as dc
import html
import json
import time
from pathlib import Path
from typing import Any

import altair as alt
import numpy as np
import vl_convert

from analysis.equilibrium import find_equilibrium
from analysis.linearize import LoopJacobians
from analysis.loop_passivity import (
    colgate_index,
    environment_tf,
    human_stiffness_boundary,
    loop_stability,
    port_passivity_index,
    robust_stability,
)
from analysis.passivity import colgate_function, min_device_damping
from analysis.zwidth import zwidth_map
from vtc_drake._io import atomic_write_text, to_jsonable
from vtc_drake.params import Scenario

__all__ = ["analyze", "contact_setpoint"]


def contact_setpoint(scenario: Scenario) -> list[float]:
    """The hand set-point to analyse: the waypoint deepest inside the first wall (else q0)."""
    q0 = list(scenario.device.q0)
    if not scenario.walls or scenario.human.kind != "impedance":
        return q0
    w = scenario.walls[0]
    best, depth = q0, 0.0
    for wp in scenario.human.waypoints:
        q = list(wp[1:])
        d = w.side * (q[w.joint] - w.position)
        if d > depth:
            best, depth = q, d
    return best


def _jsonable(x: Any) -> Any:
    return to_jsonable(x, nonfinite="string")


def _svg(chart) -> str:
    return vl_convert.vegalite_to_svg(chart.to_dict())


def _line_chart(rows, x, y, color, title, *, xlog=False, ylog=False, rules=None) -> str:
    base = alt.Chart(alt.Data(values=rows)).mark_line().encode(
        x=alt.X(f"{x}:Q", scale=alt.Scale(type="log" if xlog else "linear")),
        y=alt.Y(f"{y}:Q", scale=alt.Scale(type="log" if ylog else "linear", zero=False)),
        color=f"{color}:N",
    )
    layers = [base]
    if rules:
        layers.append(alt.Chart(alt.Data(values=rules)).mark_rule(strokeDash=[6, 3]).encode(
            y="value:Q", color="label:N"))
    return _svg(alt.layer(*layers).properties(width=460, height=260, title=title))


def _eig_chart(eigs, title) -> str:
    th = np.linspace(0, 2 * np.pi, 361)
    circle = [{"re": float(np.cos(t)), "im": float(np.sin(t)), "k": i} for i, t in enumerate(th)]
    pts = [{"re": float(z.real), "im": float(z.imag), "modulus": float(abs(z))} for z in eigs]
    c = alt.Chart(alt.Data(values=circle)).mark_line(color="#999").encode(
        x=alt.X("re:Q", scale=alt.Scale(domain=[-1.1, 1.1])),
        y=alt.Y("im:Q", scale=alt.Scale(domain=[-1.1, 1.1])), order="k:Q")
    p = alt.Chart(alt.Data(values=pts)).mark_point(color="#D55E00", shape="cross").encode(
        x="re:Q", y="im:Q", tooltip=["modulus:Q"])
    return _svg(alt.layer(c, p).properties(width=320, height=320, title=title))


def _zwidth_chart(zw, point, title) -> str:
    rows = []
    for i, K in enumerate(zw.K):
        for j, B in enumerate(zw.B):
            rows.append({"K": float(K), "B": float(B), "passive": bool(zw.passive[i, j])})
    heat = alt.Chart(alt.Data(values=rows)).mark_rect().encode(
        x=alt.X("B:Q", bin=alt.Bin(maxbins=len(zw.B))), y=alt.Y("K:Q", bin=alt.Bin(maxbins=len(zw.K))),
        color=alt.Color("passive:N", scale=alt.Scale(range=["#f4c7b8", "#bfe3d5"])))
    bnd = [{"B": float(B), "K": float(k)} for B, k in zip(zw.B, zw.K_max) if k >= 0]
    line = alt.Chart(alt.Data(values=bnd)).mark_line(color="black").encode(x="B:Q", y="K:Q")
    pt = alt.Chart(alt.Data(values=[point])).mark_point(color="black", size=80, filled=True).encode(
        x="B:Q", y="K:Q")
    return _svg(alt.layer(heat, line, pt).properties(width=420, height=300, title=title))


def _fmt(v, p=4) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(v)
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.{p}g}"
    return html.escape(str(v))


def _table(rows: list[tuple[str, Any]]) -> str:
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{_fmt(v)}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def analyze(scenario: Scenario, out_dir, *, coupling: str | None = None,
            robust: bool = True, boundary: bool = True) -> dict:
    """Analyse ``scenario`` at its contact equilibrium; write ``report.html`` and ``report.json``.

    Steps: the equilibrium with the hand held at :func:`contact_setpoint`; the exact
    sampled-data model; stability (spectral radius, Lyapunov LMI, margins at each joint's
    torque input, disk margins by LMI and sweep); Colgate's ``b_min`` of the environment through
    the coupling; the lifted passivity index at the human's port; a Z-width map; a sampled
    robust-stability grid; for pd the human-stiffness boundary in free space.

    Returns the dict written to ``report.json``.
    """
    t_start = time.perf_counter()
    s = copy.deepcopy(scenario)
    if coupling is not None:
        s.coupling.kind = coupling
        s.validate()
    out = Path(out_dir)
    times: dict[str, float] = {}
    rep: dict[str, Any] = {"scenario": s.name, "coupling": s.coupling.kind,
                           "period": s.period, "device_damping": list(s.device.damping)}

    t0 = time.perf_counter()
    qh = contact_setpoint(s)
    eq = find_equilibrium(s, hand_setpoint=qh)
    rep["equilibrium"] = eq.as_dict()
    J = LoopJacobians(eq)
    times["equilibrium_and_model"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    st = loop_stability(eq, jacobians=J, solvers=("CLARABEL",))
    rep["stability"] = {
        "spectral_radius": st.spectral_radius, "stable": st.stable, "critical": st.critical,
        "order": st.order,
        "lyapunov": {"status": st.lyapunov.status, "verified": st.lyapunov.verified,
                     "margin": st.lyapunov.margin},
        "margins": st.margins,
        "eigenvalues": [[float(z.real), float(z.imag)] for z in st.eigenvalues],
    }
    times["stability"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    colg: dict[str, Any] = {}
    try:
        H = environment_tf(eq, jacobians=J)
        r = min_device_damping(H, method="both")
        ci = colgate_index(H, s.device.damping, method="both")
        om = np.logspace(-1, np.log10(np.pi / s.period), 300)
        bw = colgate_function(H, om)
        colg = {"b_min": r.b_min, "b_lmi": r.b_lmi, "b_sweep": r.b_sweep, "status": r.status,
                "verified": r.verified, "omega_worst": r.omega_worst,
                "extra_damping_needed": ci.b_min, "extra_damping_status": ci.status,
                "extra_damping_verified": ci.verified, "order": H.nstates,
                "observer_frozen": s.coupling.kind == "pd",
                "device_damping_ok": bool(r.verified and r.b_min <= min(s.device.damping)),
                "omega": om, "b_of_omega": bw}
    except ValueError as exc:
        colg = {"error": str(exc)}
    rep["colgate"] = colg
    times["colgate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    port = []
    for N, method in ((2, "both"), (8, "sweep"), (16, "sweep")):
        p = port_passivity_index(eq, N, jacobians=J, method=method, solvers=("CLARABEL",))
        port.append({"N": N, "method": method, "index": p.index, "index_sweep": p.index_sweep,
                     "status": p.status, "verified": p.verified, "passive": p.passive,
                     "omega_worst": p.omega_worst, "order": p.order})
    rep["port_passivity"] = {"lifted": port, "passive": bool(port[-1]["passive"]),
                             "index": port[-1]["index"]}
    times["port_passivity"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    T = s.period
    b_dev = float(min(s.device.damping))
    zw = zwidth_map(b_dev, T, (0.0, 4.0 * b_dev / T), (0.0, 1.5 * b_dev), n_K=30, n_B=30)
    w = s.walls[0] if s.walls else None
    rep["zwidth"] = {"b": b_dev, "K_max_at_B0": float(zw.K_max[0]),
                     "wall": None if w is None else {"K": w.stiffness, "B": w.damping,
                                                     "passive_at_device": bool(
                                                         w.stiffness * T / 2 + w.damping <= b_dev)}}
    times["zwidth"] = time.perf_counter() - t0

    if robust:
        t0 = time.perf_counter()
        rb = robust_stability(s, hand_setpoint=qh, inertia_scales=(0.7, 1.0, 1.3),
                              human_stiffness=(0.05, 0.2), human_damping=(0.005, 0.02),
                              solvers=("CLARABEL",))
        rep["robust"] = {"vertices": rb.vertices, "all_stable": rb.all_stable,
                         "worst_spectral_radius": rb.worst_spectral_radius,
                         "common_lyapunov_status": None if rb.common_lyapunov is None
                         else rb.common_lyapunov.status,
                         "common_lyapunov_verified": None if rb.common_lyapunov is None
                         else rb.common_lyapunov.verified,
                         "note": rb.common_lyapunov_note}
        times["robust"] = time.perf_counter() - t0
    if boundary and s.coupling.kind == "pd":
        t0 = time.perf_counter()
        free = dc.replace(copy.deepcopy(s), walls=[])
        try:
            b = human_stiffness_boundary(free, hand_setpoint=list(s.device.q0), K_hi=3.0)
            rep["human_stiffness_boundary"] = {"K_critical": b.K_critical, "B_h": b.B_h,
                                               "frequency_rad_s": b.frequency_rad_s,
                                               "bracket": b.bracket}
        except ValueError as exc:
            rep["human_stiffness_boundary"] = {"error": str(exc)}
        times["human_stiffness_boundary"] = time.perf_counter() - t0

    # ---- figures
    t0 = time.perf_counter()
    figs = {}
    if "b_of_omega" in colg:
        rows = [{"omega": float(o), "b": float(b), "curve": "Colgate b(ω)"}
                for o, b in zip(colg["omega"], colg["b_of_omega"]) if np.isfinite(b)]
        rules = [{"value": float(v), "label": f"b_d[{i}]"} for i, v in enumerate(s.device.damping)]
        figs["colgate"] = _line_chart(rows, "omega", "b", "curve",
                                      "Colgate function of the environment through the coupling",
                                      xlog=True, rules=rules)
    figs["eigenvalues"] = _eig_chart(st.eigenvalues, "Closed-loop eigenvalues (z-plane)")
    figs["zwidth"] = _zwidth_chart(zw, {"B": w.damping if w else 0.0, "K": w.stiffness if w else 0.0},
                                   f"Z-width at b = {b_dev:g} (closed form K = 2(b − B)/T)")
    times["figures"] = time.perf_counter() - t0
    times["total"] = time.perf_counter() - t_start
    rep["times_s"] = times

    # ---- verdicts
    passive_vc = colg.get("device_damping_ok")
    verdicts = [
        ("loop stable (spectral radius < 1)", st.stable),
        ("Lyapunov certificate (LMI, verified)", st.lyapunov.ok),
        ("human port passive (lifted, N=16)", rep["port_passivity"]["passive"]),
        ("Colgate: b_d ≥ b_min through the coupling", passive_vc),
    ]
    if "robust" in rep:
        verdicts.append(("sampled robust grid all stable", rep["robust"]["all_stable"]))
    rep["verdicts"] = {k: v for k, v in verdicts}
    data = _jsonable(rep)
    atomic_write_text(out / "report.json", json.dumps(data, indent=1))

    def badge(v):
        if v is None:
            return "<span class='na'>n/a</span>"
        return "<span class='ok'>YES</span>" if v else "<span class='bad'>NO</span>"

    vt = "".join(f"<tr><th>{html.escape(k)}</th><td>{badge(v)}</td></tr>" for k, v in verdicts)
    mrows = []
    for m in st.margins:
        lp, dk = m["loop"], m["disk"]
        mrows.append(f"<tr><td>{m['joint']}</td><td>{_fmt(lp.get('gain_margin_db'))}</td>"
                     f"<td>{_fmt(lp.get('phase_margin_deg'))}</td>"
                     f"<td>{_fmt(lp.get('delay_margin_s'))}</td>"
                     f"<td>{_fmt(dk.get('alpha_lmi'))}</td><td>{_fmt(dk.get('alpha_sweep'))}</td>"
                     f"<td>{_fmt(dk.get('phase_margin_deg'))}</td></tr>")
    prow = "".join(f"<tr><td>{p['N']}</td><td>{p['method']}</td><td>{_fmt(p['index'])}</td>"
                   f"<td>{_fmt(p['index_sweep'])}</td><td>{p['status']}</td>"
                   f"<td>{_fmt(p['verified'])}</td></tr>" for p in port)
    eqd = rep["equilibrium"]
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>Analysis: {html.escape(s.name)} ({s.coupling.kind})</title>",
        "<style>body{font-family:sans-serif;max-width:1000px;margin:auto}"
        "table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #ccc;padding:3px 8px;"
        "text-align:left}.ok{color:#fff;background:#009E73;padding:1px 6px}"
        ".bad{color:#fff;background:#D55E00;padding:1px 6px}.na{background:#ddd;padding:1px 6px}"
        "</style></head><body>",
        f"<h1>{html.escape(s.name)} — coupling {s.coupling.kind}</h1>",
        "<h2>Verdicts</h2>", f"<table>{vt}</table>",
        "<h2>Equilibrium</h2>",
        _table([("hand set-point", str(qh)), ("q device", str(np.round(eqd["q_device"], 6))),
                ("q proxy", str(np.round(eqd["q_proxy"], 6))),
                ("coordination error", str(eqd["error"])),
                ("wall force", str(eqd["wall_force"])),
                ("residual max|ẋ_c|", eqd["residual_continuous"]),
                ("residual max|x_d⁺−x_d|", eqd["residual_discrete"])]),
        "<h2>Stability</h2>",
        _table([("spectral radius", st.spectral_radius),
                ("critical eigenvalue frequency (rad/s)", st.critical["frequency_rad_s"]),
                ("critical decay rate (1/s)", st.critical["rate_per_s"]),
                ("model order (minimal)", st.order),
                ("Lyapunov LMI status", st.lyapunov.status),
                ("Lyapunov verified", st.lyapunov.verified)]),
        "<h3>Margins at each joint's device-torque input</h3>",
        "<table><tr><th>joint</th><th>GM (dB)</th><th>PM (deg)</th><th>delay margin (s)</th>"
        "<th>disk α (LMI)</th><th>disk α (sweep)</th><th>disk PM (deg)</th></tr>"
        + "".join(mrows) + "</table>",
        figs["eigenvalues"],
        "<h2>Passivity</h2>",
        "<h3>Colgate: environment through the coupling</h3>",
        _table([(k, colg.get(k)) for k in ("b_min", "b_lmi", "b_sweep", "status", "verified",
                                           "omega_worst", "extra_damping_needed",
                                           "observer_frozen", "error") if k in colg]),
        figs.get("colgate", ""),
        "<h3>Lifted passivity index at the human port (extra damping needed; ≤ 0 passive)</h3>",
        "<table><tr><th>N</th><th>method</th><th>index</th><th>sweep</th><th>status</th>"
        "<th>verified</th></tr>" + prow + "</table>",
        "<h3>Z-width</h3>", figs["zwidth"],
    ]
    if "robust" in rep:
        rb_rows = "".join(
            f"<tr><td>{v['inertia_estimate_scale']}</td><td>{v['K_h']}</td><td>{v['B_h']}</td>"
            f"<td>{_fmt(v['spectral_radius'], 8)}</td><td>{_fmt(v['stable'])}</td></tr>"
            for v in rep["robust"]["vertices"])
        parts += ["<h2>Robust stability (sampled grid)</h2>",
                  f"<p>{html.escape(rep['robust']['note'])}; common Lyapunov: "
                  f"{rep['robust']['common_lyapunov_status']}, verified "
                  f"{rep['robust']['common_lyapunov_verified']}</p>",
                  "<table><tr><th>inertia estimate scale</th><th>K_h</th><th>B_h</th>"
                  "<th>spectral radius</th><th>stable</th></tr>" + rb_rows + "</table>"]
    if "human_stiffness_boundary" in rep:
        parts += ["<h2>Human-stiffness boundary (free space)</h2>",
                  _table(list(rep["human_stiffness_boundary"].items()))]
    parts += ["<h2>Timing (s)</h2>", _table(list(times.items())), "</body></html>"]
    atomic_write_text(out / "report.html", "\n".join(parts))
    return data
