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
    loop_stability,
    port_passivity_index,
    port_passivity_study,
    robust_stability,
)
from analysis.passivity import colgate_function, min_device_damping
from analysis.zwidth import zwidth_map
from vtc_drake._io import atomic_write_text, to_jsonable
from vtc_drake.params import Scenario

__all__ = ["analyze", "contact_setpoint"]


def contact_setpoint(scenario: Scenario) -> list[float]:
    """The hand set-point to analyse: the waypoint deepest inside the first wall, or with
    objects the waypoint that pushes farthest past the first contact on the straight way to it
    from the start (else q0)."""
    q0 = list(scenario.device.q0)
    if scenario.human.kind != "impedance":
        return q0
    if scenario.objects:
        from vtc_drake.geometry import first_contact, scenario_geometry

        g = scenario_geometry(scenario)
        best, beyond = q0, 0.0
        start = np.asarray(scenario.proxy.q0, float)
        for wp in scenario.human.waypoints:
            lam = first_contact(g, start, wp[1:])
            if lam is not None:
                past = (1.0 - lam) * float(np.linalg.norm(np.asarray(wp[1:]) - start))
                if past > beyond:
                    best, beyond = list(wp[1:]), past
        return best
    if not scenario.walls:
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


def _line_chart(rows, x, y, color, title, *, xlog=False, ylog=False, rules=None,
                x_title=None, y_title=None) -> str:
    base = alt.Chart(alt.Data(values=rows)).mark_line().encode(
        x=alt.X(f"{x}:Q", scale=alt.Scale(type="log" if xlog else "linear"),
                title=x_title or x),
        y=alt.Y(f"{y}:Q", scale=alt.Scale(type="log" if ylog else "linear", zero=False),
                title=y_title or y),
        color=alt.Color(f"{color}:N", title=None),
    )
    layers = [base]
    if rules:
        layers.append(alt.Chart(alt.Data(values=rules)).mark_rule(strokeDash=[6, 3]).encode(
            y="value:Q", color="label:N"))
    return _svg(alt.layer(*layers).properties(width=460, height=260, title=title))


def _eig_chart(eigs, title) -> str:
    """The z-plane zoomed on the eigenvalues (with the unit circle's arc through the view)."""
    z = np.asarray(eigs, complex)
    re, im = z.real, z.imag
    pad = 0.1 * max(re.max() - re.min(), im.max() - im.min(), 1e-3)
    x0, x1 = float(re.min() - pad), float(min(re.max() + pad, 1.05))
    y0, y1 = float(im.min() - pad), float(im.max() + pad)
    x1 = max(x1, 1.0 + pad / 4)
    th = np.linspace(0, 2 * np.pi, 20001)
    circle = [{"re": float(np.cos(t)), "im": float(np.sin(t)), "k": i}
              for i, t in enumerate(th) if x0 <= np.cos(t) <= x1 and y0 <= np.sin(t) <= y1]
    pts = [{"re": float(v.real), "im": float(v.imag), "modulus": float(abs(v))} for v in z]
    xs = alt.Scale(domain=[x0, x1], zero=False, nice=False)
    ys = alt.Scale(domain=[y0, y1], zero=False, nice=False)
    c = alt.Chart(alt.Data(values=circle)).mark_line(color="#999", clip=True).encode(
        x=alt.X("re:Q", scale=xs, title="Re z"), y=alt.Y("im:Q", scale=ys, title="Im z"),
        order="k:Q")
    p = alt.Chart(alt.Data(values=pts)).mark_point(color="#D55E00", shape="cross", size=60,
                                                    clip=True).encode(
        x=alt.X("re:Q", scale=xs), y=alt.Y("im:Q", scale=ys), tooltip=["modulus:Q"])
    return _svg(alt.layer(c, p).properties(width=420, height=320, title=title))


def _modes_table(eigs, T, k: int = 10) -> str:
    """The ``k`` slowest-decaying modes: modulus, frequency, damping ratio, time constant."""
    z = np.asarray(eigs, complex)
    z = z[np.abs(z) > 1e-12]
    z = z[np.argsort(-np.abs(z))]
    rows, seen = [], []
    for v in z:
        if v.imag < -1e-12 or any(abs(v - w) < 1e-12 for w in seen):
            continue  # one of each conjugate pair
        seen.append(v)
        sv = np.log(v) / T
        wn = abs(sv)
        zeta = -sv.real / wn if wn > 0 else float("nan")
        rows.append(f"<tr><td>{abs(v):.6f}</td><td>{abs(sv.imag):.4g}</td>"
                    f"<td>{_fmt(zeta, 3)}</td><td>{_fmt(-1.0 / sv.real if sv.real else float('inf'), 3)}"
                    "</td></tr>")
        if len(rows) >= k:
            break
    return ("<table><tr><th>|z|</th><th>frequency (rad/s)</th><th>damping ratio ζ</th>"
            "<th>time constant (s)</th></tr>" + "".join(rows) + "</table>")


def _loop_charts(Ls, T, n: int = 400) -> tuple[str, str]:
    """Bode (magnitude in dB, phase in degrees) and Nyquist charts of the broken loops."""
    from analysis.lmi import ss_freqresp

    om = np.logspace(np.log10(0.1), np.log10(np.pi / T), n)  # rad/s
    bode, nyq = [], []
    for name, L in Ls:
        A, B, C, D = (np.asarray(m, float) for m in (L.A, L.B, L.C, L.D))
        h = ss_freqresp(A, B, C, D, np.exp(1j * om * T))[:, 0, 0]
        ph = np.rad2deg(np.unwrap(np.angle(h)))
        for w, v, p in zip(om, h, ph):
            if np.isfinite(v) and abs(v) > 0:
                bode.append({"omega": float(w), "dB": float(20 * np.log10(abs(v))),
                             "phase": float(p), "loop": name})
                if abs(v) < 20:
                    nyq.append({"re": float(v.real), "im": float(v.imag), "loop": name,
                                "k": len(nyq)})
    base = alt.Chart(alt.Data(values=bode)).encode(
        x=alt.X("omega:Q", scale=alt.Scale(type="log"), title="ω (rad/s)"),
        color=alt.Color("loop:N", title="loop broken at"))
    mag = base.mark_line().encode(y=alt.Y("dB:Q", title="|L| (dB)"))
    zero = alt.Chart(alt.Data(values=[{"y": 0.0}])).mark_rule(strokeDash=[4, 3]).encode(y="y:Q")
    phs = base.mark_line().encode(y=alt.Y("phase:Q", title="∠L (deg)"))
    b = alt.vconcat(alt.layer(mag, zero).properties(width=460, height=180),
                    phs.properties(width=460, height=160)).properties(
        title="Bode diagram of each broken loop")
    th = np.linspace(0, 2 * np.pi, 361)
    circ = [{"re": float(np.cos(t)) - 1.0, "im": float(np.sin(t)), "k": i}
            for i, t in enumerate(th)]
    cp = alt.Chart(alt.Data(values=circ)).mark_line(color="#bbb").encode(
        x="re:Q", y="im:Q", order="k:Q")
    crit = alt.Chart(alt.Data(values=[{"re": -1.0, "im": 0.0}])).mark_point(
        color="black", shape="cross", size=120).encode(x="re:Q", y="im:Q")
    lines = alt.Chart(alt.Data(values=nyq)).mark_line().encode(
        x=alt.X("re:Q", title="Re L"), y=alt.Y("im:Q", title="Im L"),
        color=alt.Color("loop:N", title="loop broken at"), order="k:Q")
    ny = alt.layer(cp, lines, crit).properties(
        width=420, height=320,
        title="Nyquist diagram (|L| < 20 shown; the grey circle is |1 + L| = 1 about −1)")
    return _svg(b), _svg(ny)


def _zwidth_chart(b: float, T: float, points, title) -> str:
    """Colgate's passive region ``K T/2 + B <= b`` of a spring-damper wall at the device
    damping ``b`` (log axes spanning it and the labelled points: the wall, the coupling), its
    boundary ``K = 2(b − B)/T`` drawn."""
    Ks = [p["K"] for p in points if p["K"] > 0] + [2.0 * b / T]
    Bs = [p["B"] for p in points if p["B"] > 0] + [b]
    k0, k1 = 0.3 * min(Ks), 3.0 * max(Ks)
    b0, b1 = 0.3 * min(Bs), 3.0 * max(Bs)
    kg, bg = np.geomspace(k0, k1, 41), np.geomspace(b0, b1, 41)
    rows = [{"K": float(kg[i]), "K2": float(kg[i + 1]), "B": float(bg[j]), "B2": float(bg[j + 1]),
             "passive": "passive" if np.sqrt(kg[i] * kg[i + 1]) * T / 2 + np.sqrt(
                 bg[j] * bg[j + 1]) <= b else "not passive"}
            for i in range(40) for j in range(40)]
    xs = alt.Scale(type="log", domain=[b0, b1], nice=False)
    ys = alt.Scale(type="log", domain=[k0, k1], nice=False)
    heat = alt.Chart(alt.Data(values=rows)).mark_rect(opacity=0.8).encode(
        x=alt.X("B:Q", title="damping B (N m s/rad)", scale=xs), x2="B2:Q",
        y=alt.Y("K:Q", title="stiffness K (N m/rad)", scale=ys), y2="K2:Q",
        color=alt.Color("passive:N", title="at the device",
                        scale=alt.Scale(domain=["passive", "not passive"],
                                        range=["#bfe3d5", "#f4c7b8"])))
    bb = np.geomspace(b0, b * (1 - 1e-6), 200)
    bnd = [{"B": float(x), "K": float(2.0 * (b - x) / T), "k": i} for i, x in enumerate(bb)
           if 2.0 * (b - x) / T >= k0]
    line = alt.Chart(alt.Data(values=bnd)).mark_line(color="black").encode(
        x=alt.X("B:Q", scale=xs), y=alt.Y("K:Q", scale=ys), order="k:Q")
    pts = alt.Chart(alt.Data(values=[p for p in points if p["K"] > 0 and p["B"] > 0]))
    pt = pts.mark_point(color="black", size=90, filled=True).encode(
        x=alt.X("B:Q", scale=xs), y=alt.Y("K:Q", scale=ys))
    lab = pts.mark_text(align="left", dx=8, dy=-8, fontSize=12).encode(
        x=alt.X("B:Q", scale=xs), y=alt.Y("K:Q", scale=ys), text="label:N")
    return _svg(alt.layer(heat, line, pt, lab).properties(width=440, height=320, title=title))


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


#: design thresholds the report flags margins against (the usual classical-control rules)
THRESHOLDS = {"gain_margin_db": 6.0, "phase_margin_deg": 30.0, "delay_margin_periods": 5.0,
              "disk_alpha": 0.5}


def _flag(ok: bool | None) -> str:
    if ok is None:
        return ""
    return "" if ok else " <span class='bad'>below threshold</span>"


def _margin_flags(lp: dict, dk: dict, T: float) -> dict:
    """Which margins are below :data:`THRESHOLDS` (None when the margin is not defined)."""
    gm, pm, dm = lp.get("gain_margin_db"), lp.get("phase_margin_deg"), lp.get("delay_margin_s")
    a = dk.get("alpha")
    return {
        "gain_margin_db": None if gm is None else bool(gm >= THRESHOLDS["gain_margin_db"]),
        "phase_margin_deg": None if pm is None else bool(abs(pm) >= THRESHOLDS["phase_margin_deg"]),
        "delay_margin_periods": None if dm is None else bool(
            dm / T >= THRESHOLDS["delay_margin_periods"]),
        "disk_alpha": None if a is None else bool(a >= THRESHOLDS["disk_alpha"]),
    }


class _OverBudget(Exception):
    pass


def linear_vs_nonlinear(eq, jacobians, *, ticks: int = 300, tolerance: float = 0.02) -> dict:
    """The exact sampled-data linear model against the nonlinear loop from the equilibrium
    kicked by a small device velocity (1e-3 rad/s on every joint, alternating in sign): the
    largest deviation of the device and proxy positions over ``ticks``, relative to each
    one's largest linear excursion. With geometric contacts this checks the contact rows'
    derivatives (the rate of the contact Jacobian) against what the loop does."""
    from analysis.linearize import linearize_loop, nonlinear_response

    sys_ = linearize_loop(eq.scenario, eq, jacobians=jacobians)
    n = eq.scenario.num_joints
    dx = np.zeros(len(eq.x))
    for j in range(n):
        dx[eq.names.index(f"device.v{j}")] = 1e-3 * (-1) ** j
    X = nonlinear_response(eq, dx=dx, ticks=ticks)
    A = np.asarray(sys_.A)
    x, L = dx.copy(), [dx.copy()]
    for _ in range(ticks):
        x = A @ x
        L.append(x)
    L = np.array(L)
    worst, where = 0.0, ""
    for part in ("device", "proxy"):
        for j in range(n):
            i = eq.names.index(f"{part}.q{j}")
            scale = np.max(np.abs(L[:, i]))
            if scale < 1e-12:
                continue
            rel = float(np.max(np.abs(X[:, i] - L[:, i])) / scale)
            if rel > worst:
                worst, where = rel, f"{part}.q{j}"
    return {"ticks": ticks, "kick_rad_s": 1e-3, "worst_relative": worst,
            "worst_variable": where, "tolerance": tolerance, "agrees": worst <= tolerance}


def passivity_mechanism(s: Scenario, mechanism) -> dict:
    """What the linear analysis can say of a passivated transparent coupling
    (``coupling.passivity``), and what it cannot: the guarantee is the energy ledger's.

    The tank at scale 1 (never short) and the PO/PC with its observer non-negative (its
    dampers off) are the un-passivated transparent coupling: that loop is what the rest of the
    report analyses. The empty tank (scale 0) is the standard coupling (``vtc analyze
    --coupling vc``). Between them, and while the PO/PC's dampers act, the loop is switched by
    its own state (a level, a deficit): no linearisation covers it, and none is claimed. What
    the mechanism guarantees rests on one condition checked here: the standard coupling with
    the proxy damping the harvest leaves, ``(1 − harvest) b_v``, still meets paper eq (2)."""
    from analysis.passivity import vc_passivity_margins

    n = s.num_joints
    B, K, bv = s.coupling.matrices(n)
    m = vc_passivity_margins(s.device.damping, B, K, (1.0 - mechanism.harvest) * bv, s.period)
    name = {"tank": "energy tank", "po_pc": "PO/PC"}[mechanism.kind]
    linear = ("the un-passivated transparent coupling: the tank at scale 1 (never short); the "
              "empty tank (scale 0) is the standard coupling, `vtc analyze --coupling vc`"
              if mechanism.kind == "tank" else
              "the un-passivated transparent coupling: the PO/PC with its observer "
              "non-negative (its dampers off)")
    ok = bool(m.passive)
    return {
        "mechanism": mechanism.kind, "settings": dc.asdict(mechanism),
        "linear_analysis_of": linear,
        "guarantee": ("from the energy ledger, not from this linearisation: the feedforward "
                      "spends only what the level holds, the level is filled by a fraction of "
                      "b_v's dissipation, and with the rest of b_v the standard coupling meets "
                      "eq (2); so the hand never receives more than the loop held at t = 0 "
                      "while the level stays ≥ 0 (vtc_drake.ledger checks a run's log)"),
        "harvest_keeps_eq2": ok,
        "eq2_with_harvest": {"device_margin": m.device_margin.tolist(),
                             "proxy_margin": m.proxy_margin.tolist()},
        "sentence": (f"The {name} passivates the feedforward: its guarantee is the ledger's "
                     f"(check a run's log), the analysis below is of {linear}. "
                     + ("With the harvest's share of b_v taken, eq (2) still holds (proxy "
                        f"margins {', '.join(f'{x:.3g}' for x in m.proxy_margin)} N m s/rad)."
                        if ok else
                        "With the harvest's share of b_v taken, eq (2) FAILS: the harvested "
                        "energy is not dissipation the standard coupling can spare, and the "
                        "mechanism's guarantee does not hold (lower coupling.passivity."
                        "harvest).")),
    }


def _mechanism_html(sec) -> list[str]:
    if not sec:
        return []
    rows = [("mechanism", sec["mechanism"]),
            *[(f"  {k}", v) for k, v in sec["settings"].items()],
            ("the linear analysis below is of", sec["linear_analysis_of"]),
            ("the guarantee", sec["guarantee"]),
            ("eq (2) with (1 − harvest) b_v: device margin (N m s/rad)",
             sec["eq2_with_harvest"]["device_margin"]),
            ("eq (2) with (1 − harvest) b_v: proxy margin (N m s/rad)",
             sec["eq2_with_harvest"]["proxy_margin"]),
            ("the harvest leaves eq (2) met", sec["harvest_keeps_eq2"])]
    return ["<h2>Passivity mechanism</h2>", f"<p>{html.escape(sec['sentence'])}</p>",
            _table(rows)]


def _not_verified(out: Path, rep: dict, error: str) -> dict:
    """A report that says why nothing (more) is verified."""
    rep["error"] = error
    rep.setdefault("verdicts", {})
    data = _jsonable(rep)
    atomic_write_text(out / "report.json", json.dumps(data, indent=1))
    atomic_write_text(out / "report.html", "<!doctype html><html><head><meta charset='utf-8'>"
                      f"<title>Analysis: not verified</title></head><body><h1>Not verified"
                      f"</h1><p>{html.escape(error)}</p></body></html>")
    return data


def analyze(scenario: Scenario, out_dir, *, coupling: str | None = None,
            robust: bool = True, boundary: bool = True, progress=None,
            K_range: tuple[float, float] = (0.0, 20.0),
            budget_s: float | None = None) -> dict:
    """:func:`_analyze` (below) within ``budget_s`` wall-clock seconds: when a step starts
    past the budget, the report says which steps ran and that the rest is not verified."""
    t0 = time.perf_counter()
    done: list[str] = []

    def say(msg: str) -> None:
        if budget_s is not None and time.perf_counter() - t0 > budget_s:
            raise _OverBudget(msg)
        done.append(msg)
        if progress is not None:
            progress(msg)

    try:
        return _analyze(scenario, out_dir, coupling=coupling, robust=robust, boundary=boundary,
                        progress=say, K_range=K_range,
                        deadline=None if budget_s is None else t0 + budget_s)
    except _OverBudget as e:
        return _not_verified(Path(out_dir), {"scenario": scenario.name,
                                             "coupling": scenario.coupling.kind,
                                             "steps_done": done},
                             f"the {budget_s:g} s budget ran out before '{e}' "
                             f"({len(done)} steps done; pass a larger budget)")


def _analyze(scenario: Scenario, out_dir, *, coupling: str | None = None,
             robust: bool = True, boundary: bool = True, progress=None,
             K_range: tuple[float, float] = (0.0, 20.0), deadline=None) -> dict:
    """Analyse ``scenario`` at its contact equilibrium; write ``report.html`` and ``report.json``.

    Steps: the equilibrium with the hand held at :func:`contact_setpoint`; the exact
    sampled-data model; stability (spectral radius, Lyapunov LMI, margins at each joint's
    zero-order hold and the multi-loop disk margin); Colgate's ``b_min`` of the environment
    through the coupling; the human port's passivity index over the whole band and its
    convergence in the lifting ``N``; a Z-width map; a sampled robust-stability grid; with
    ``boundary``, every stable interval of the hand's stiffness at every equilibrium the
    scenario visits (free space and each contact hold). ``progress`` (a callable taking a
    string) hears each step as it starts.

    Returns the dict written to ``report.json``.
    """
    from analysis.hand_stability import hand_loops, stability_map, stiffness_intervals

    say = progress or (lambda msg: None)
    t_start = time.perf_counter()
    s = copy.deepcopy(scenario)
    from vtc_drake.params import DeviceFaults

    faults_ignored = s.faults.any
    s.faults = DeviceFaults()  # quantisation, noise, drops are not smooth: analysed without
    if coupling is not None:
        from vtc_drake.params import coupling_kind, with_coupling

        s.coupling = with_coupling(s.coupling, coupling_kind(coupling))
        s.validate()
    mechanism = s.coupling.passivity
    if mechanism.mode:  # the linear analysis is of the un-passivated loop (see the section)
        from vtc_drake.params import NoPassivity

        s.coupling.passivity = NoPassivity()
    out = Path(out_dir)
    times: dict[str, float] = {}
    rep: dict[str, Any] = {"scenario": s.name, "coupling": s.coupling.kind,
                           "period_s": s.period, "device_damping_N_m_s": list(s.device.damping),
                           "joint_numbering": "joints are numbered from 0 (joint 0 = the "
                           "shoulder) in every table, figure, CSV column and YAML field",
                           "thresholds": THRESHOLDS}
    if mechanism.kind != "none":
        rep["passivity_mechanism"] = passivity_mechanism(s, mechanism)
    if faults_ignored:
        rep["faults_note"] = ("the scenario's device faults (quantisation, noise, delay, dropped "
                              "ticks) are not in this analysis: it is of the ideal loop")

    if s.human.kind == "task_space":
        out.mkdir(parents=True, exist_ok=True)
        return _not_verified(out, rep, (
            "the task-space hand (human: !TaskSpaceHand) is not in the linear analysis yet: "
            "analyse the loop with a joint-space hand (human: !ImpedanceHand), whose "
            "stiffness near a configuration q is Jᵀ K_h J"))
    say("equilibrium and the sampled-data model")
    t0 = time.perf_counter()
    qh = contact_setpoint(s)
    eq = find_equilibrium(s, hand_setpoint=qh, deadline=deadline)
    rep["equilibrium"] = eq.as_dict()
    J = LoopJacobians(eq)
    times["equilibrium_and_model"] = time.perf_counter() - t0
    if not eq.converged:
        rep["error"] = (f"the equilibrium with the hand at {qh} did not converge (residuals "
                        f"{eq.residual_continuous:.3g}, {eq.residual_discrete:.3g}): no linear "
                        "analysis is reported")
        if eq.info.get("settle_stopped"):
            rep["error"] += f"; the settling simulation stopped: {eq.info['settle_stopped']}"
        rep["verdicts"] = {"equilibrium converged": False}
        return _not_verified(out, rep, rep["error"])

    if s.objects:
        from vtc_drake.geometry import scenario_geometry

        g = scenario_geometry(s)
        if not g.fast:  # SceneGraph's rows: every contact needs a local model
            near = {c.pair for c in g.contacts(eq.q_proxy)}
            missing = sorted(near - set(g.local_contacts(eq.q_proxy)))
            if missing:
                out.mkdir(parents=True, exist_ok=True)
                return _not_verified(out, rep, (
                    "at this equilibrium the contact(s) "
                    f"{', '.join(g.pair_label(p) for p in missing)} come from SceneGraph's "
                    "query, which gives no derivatives, and have no exact local model here "
                    "(a capsule or sphere link against a half-space, a sphere, or a box's "
                    "face or corner): the linearisation would miss the rate of the contact "
                    "Jacobian (the geometric stiffness of a contact that slides or rolls), so "
                    "no margin of this loop is verified"))
    if s.objects:  # the contact rows' derivatives, checked against the nonlinear loop
        say("the linear model against the nonlinear loop at the contact")
        t0 = time.perf_counter()
        chk = linear_vs_nonlinear(eq, J)
        rep["linear_vs_nonlinear"] = chk
        times["linear_vs_nonlinear"] = time.perf_counter() - t0
        if not chk["agrees"]:
            rep["verdicts"] = {"linear model matches the nonlinear loop": False}
            return _not_verified(out, rep, (
                f"the linear model misses the nonlinear loop at this contact by "
                f"{100 * chk['worst_relative']:.1f} % ({chk['worst_variable']}, over "
                f"{chk['ticks']} ticks from a small velocity kick; the check allows "
                f"{100 * chk['tolerance']:g} %): no margin from it is verified"))

    say("stability: spectral radius, Lyapunov LMI, loop and disk margins")
    t0 = time.perf_counter()
    st = loop_stability(eq, jacobians=J, solvers=("CLARABEL",))
    for m in st.margins:
        m["below_threshold"] = {k: (v is False) for k, v in
                                _margin_flags(m["loop"], m["disk"], s.period).items()}
    rep["stability"] = {
        "spectral_radius": st.spectral_radius, "stable": st.stable, "critical": st.critical,
        "order": st.order,
        "lyapunov": {"status": st.lyapunov.status, "verified": st.lyapunov.verified,
                     "margin": st.lyapunov.margin},
        "margins": st.margins, "multiloop_disk": st.multiloop_disk,
        "margins_note": "each loop broken at one joint's zero-order hold (the torque held over "
                        "the period), the other joints closed; the multi-loop disk margin "
                        "perturbs every joint's hold at once",
        "eigenvalues": [[float(z.real), float(z.imag)] for z in st.eigenvalues],
    }
    times["stability"] = time.perf_counter() - t0

    # eq (2) at the servo rate and over variable rates (Lee's condition, ref [15])
    from analysis.passivity import max_rate_jitter, vc_passivity_margins

    c = s.coupling
    B, K, bv = (np.diag(m) for m in c.matrices(s.num_joints))
    m2 = vc_passivity_margins(s.device.damping, B, K, bv, s.period)
    rep["eq2"] = {
        "device_margin": m2.device_margin, "proxy_margin": m2.proxy_margin,
        "holds": m2.passive,
        "max_rate_jitter": max_rate_jitter(s.device.damping, B, K, bv, s.period),
        "note": "the paper's eq (2) for the coupling's spring and damper (the diagonal of "
                "B_vc, K_vc, b_v); max_rate_jitter is the largest j for which it holds at "
                "every servo period T_k in [T(1-j), T(1+j)] (Lee's variable-rate condition)"}

    say("passivity: Colgate's b_min through the coupling")
    t0 = time.perf_counter()
    colg: dict[str, Any] = {}
    try:
        H = environment_tf(eq, jacobians=J)
        r = min_device_damping(H, method="both")
        # the extra damping needed, by the sweep (b_min above carries the LMI certificate)
        ci = colgate_index(H, s.device.damping, method="sweep")
        om = np.logspace(-1, np.log10(np.pi / s.period), 300)
        bw = colgate_function(H, om)
        colg = {"b_min": r.b_min, "b_lmi": r.b_lmi, "b_sweep": r.b_sweep, "status": r.status,
                "verified": r.verified, "omega_worst": r.omega_worst,
                "extra_damping_needed": ci.b_min, "extra_damping_status": ci.status,
                "extra_damping_verified": ci.verified, "order": H.nstates,
                "observer_frozen": s.coupling.kind == "transparent",
                # None (not verified) when the LMI and the sweep do not agree
                "device_damping_ok": (bool(r.b_min <= min(s.device.damping)) if r.verified
                                      else None),
                "omega": om, "b_of_omega": bw}
    except ValueError as exc:
        colg = {"error": str(exc)}
    rep["colgate"] = colg
    times["colgate"] = time.perf_counter() - t0

    say("passivity: the human port's index, lifted N = 4, 8, 16, and the N = 2 KYP LMI")
    t0 = time.perf_counter()
    study = port_passivity_study(eq, (4, 8, 16), jacobians=J)
    lmi = port_passivity_index(eq, 2, jacobians=J, method="both", solvers=("CLARABEL",))
    study["lmi_N2"] = {"index": lmi.index, "index_sweep": lmi.index_sweep,
                       "status": lmi.status, "verified": lmi.verified,
                       "method": None if lmi.lmi is None else lmi.lmi.info.get(
                           "method", lmi.lmi.solver),
                       "reason": None if lmi.lmi is None else lmi.lmi.info.get("reason")}
    rep["port_passivity"] = study
    times["port_passivity"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    T = s.period
    b_dev = float(min(s.device.damping))
    w = s.walls[0] if s.walls else None
    Bc, Kc, _ = s.coupling.matrices(s.num_joints)  # (B_vc, K_vc, b_v)
    zw_points = [{"K": float(Kc[0, 0]), "B": float(Bc[0, 0]),
                  "label": f"coupling joint 0 ({s.coupling.kind})"}]
    if w is not None:
        zw_points.append({"K": float(w.stiffness), "B": float(w.damping),
                          "label": f"wall (joint {w.joint})"})
    K_hi = 1.25 * max([2.0 * b_dev / T] + [p["K"] for p in zw_points])
    B_hi = 1.25 * max([b_dev] + [p["B"] for p in zw_points])
    zw = zwidth_map(b_dev, T, (0.0, K_hi), (0.0, B_hi), n_K=40, n_B=40)
    rep["zwidth"] = {"b": b_dev, "K_max_at_B0": float(zw.K_max[0]),
                     "wall": None if w is None else {"K": w.stiffness, "B": w.damping,
                                                     "passive_at_device": bool(
                                                         w.stiffness * T / 2 + w.damping <= b_dev)}}
    times["zwidth"] = time.perf_counter() - t0

    if robust:
        say("robust stability: a sampled grid of inertia estimates and hand impedances")
        t0 = time.perf_counter()
        rb = robust_stability(s, hand_setpoint=qh, inertia_scales=(0.7, 1.0, 1.3),
                              human_stiffness=(0.05, 0.2), human_damping=(0.005, 0.02),
                              solvers=("CLARABEL",), find_common_lyapunov=False)
        rep["robust"] = {"vertices": rb.vertices, "all_stable": rb.all_stable,
                         "worst_spectral_radius": rb.worst_spectral_radius,
                         "common_lyapunov_status": None if rb.common_lyapunov is None
                         else rb.common_lyapunov.status,
                         "common_lyapunov_verified": None if rb.common_lyapunov is None
                         else rb.common_lyapunov.verified,
                         "note": rb.common_lyapunov_note}
        times["robust"] = time.perf_counter() - t0
    maps = []
    if boundary:
        t0 = time.perf_counter()
        holds = []
        # the analysed hold's equilibrium and Jacobians are already at hand
        for h, e, loop in hand_loops(s, known={tuple(qh): (eq, J)}):
            say(f"hand stiffness: every stable interval, {h.label}")
            if loop is None:
                holds.append({"hold": h.label, "in_contact": h.in_contact, "converged": False,
                              "sentence": f"{h.label}: not verified (its equilibrium did not "
                                          f"converge, residuals {e.residual_continuous:.2e}, "
                                          f"{e.residual_discrete:.2e})"})
                continue
            si = stiffness_intervals(loop, hold=h.label, K_range=K_range)
            d = dc.asdict(si)
            d.pop("grid_K"), d.pop("grid_rho")
            d["sentence"] = si.sentence()
            holds.append(d)
            if len(maps) < 2 and (not maps or h.in_contact != maps[0]["in_contact"]):
                Kg = np.geomspace(max(K_range[0], 1e-3 * K_range[1]), K_range[1], 31)
                Bg = np.geomspace(1e-3, 0.2, 13)
                rho = stability_map(loop, Kg, Bg)
                maps.append({"hold": h.label, "in_contact": h.in_contact, "K": Kg, "B": Bg,
                             "rho": rho})
        rep["hand_stiffness"] = {"holds": holds, "K_range": K_range,
                                 "parametrisation": "each hold's hand force is kept; K_h "
                                 "and B_h are the hand's impedance about it (its set-point "
                                 "moves with K_h), same on every joint"}
        rep["hand_stiffness_maps"] = maps
        times["hand_stiffness"] = time.perf_counter() - t0

    # ---- figures
    t0 = time.perf_counter()
    figs = {}
    if "b_of_omega" in colg:
        rows = [{"omega": float(o), "b": float(b), "curve": "Colgate b(ω)"}
                for o, b in zip(colg["omega"], colg["b_of_omega"]) if np.isfinite(b)]
        rules = [{"value": float(v), "label": f"b_d[{i}]"} for i, v in enumerate(s.device.damping)]
        figs["colgate"] = _line_chart(rows, "omega", "b", "curve",
                                      "Colgate function of the environment through the coupling",
                                      xlog=True, rules=rules, x_title="ω (rad/s)",
                                      y_title="device damping needed b(ω) (N m s/rad)")
    figs["eigenvalues"] = _eig_chart(st.eigenvalues, "Closed-loop eigenvalues (z-plane, zoomed)")
    figs["modes"] = _modes_table(st.eigenvalues, T)
    figs["bode"], figs["nyquist"] = _loop_charts(
        [(f"joint {j}", L) for j, L in enumerate(st.loops)], T)
    figs["zwidth"] = _zwidth_chart(
        b_dev, T, zw_points, f"Z-width at b = {b_dev:g} N m s/rad: passive below K = 2(b − B)/T")
    for i, m in enumerate(maps):
        figs[f"map{i}"] = _map_chart(m)
    times["figures"] = time.perf_counter() - t0
    times["total"] = time.perf_counter() - t_start
    rep["times_s"] = times

    # ---- verdicts, in words first
    kind = {"vc": "VC", "transparent": "Transparent"}.get(s.coupling.kind, s.coupling.kind)
    passive = study["passive"] if study["verified"] else None
    sentences = []
    stab = ("stable" if st.stable else "UNSTABLE") + (
        f" (spectral radius {st.spectral_radius:.6f}; Lyapunov certificate "
        f"{'verified' if st.lyapunov.ok else 'not verified: ' + str(st.lyapunov.status)})")
    port_words = ("passive at the human port" if passive else
                  "not passive at the human port" if passive is False else
                  "passivity at the human port not verified")
    sentences.append(f"{kind}: {stab}; {port_words}: index {study['sentence']}.")
    def _words(m):
        lp, dk = m["loop"], m["disk"]
        said = {"gain_margin_db": f"gain margin {_fmt(lp.get('gain_margin_db'), 3)} dB",
                "phase_margin_deg": f"phase margin {_fmt(lp.get('phase_margin_deg'), 3)}°",
                "delay_margin_periods": "delay margin "
                f"{_fmt((lp.get('delay_margin_s') or 0) / T, 3)} periods",
                "disk_alpha": f"disk margin α = {_fmt(dk.get('alpha'), 3)}"}
        return ", ".join(said[k] for k, v in m["below_threshold"].items() if v)

    low = [f"joint {m['joint']}: {_words(m)}" for m in st.margins
           if any(m["below_threshold"].values())]
    if low:
        sentences.append("Margins below the design thresholds: " + "; ".join(low) + ".")
    if "robust" in rep:
        bad = [v for v in rep["robust"]["vertices"] if v["stable"] is False]
        if bad:
            sentences.append(
                f"Sampled robust grid: unstable at {len(bad)} of {len(rep['robust']['vertices'])}"
                " vertices (" + "; ".join(
                    f"estimate ×{v['inertia_estimate_scale']:g}, K_h = {v['K_h']:g}, B_h = "
                    f"{v['B_h']:g}: ρ = {v['spectral_radius']:.6f}" for v in bad)
                + "): those hands are stiffer than this equilibrium's stability boundary.")
    if "hand_stiffness" in rep:
        for hd in rep["hand_stiffness"]["holds"]:
            sentences.append(hd["sentence"] + ".")
    if "passivity_mechanism" in rep:
        sentences.insert(0, rep["passivity_mechanism"]["sentence"])
    verdicts = [
        ("equilibrium converged", eq.converged),
        ("loop stable (spectral radius < 1)", st.stable),
        ("Lyapunov certificate (verified)", st.lyapunov.ok),
        ("human port passive (whole band, converged in N)", passive),
        ("Colgate: b_d ≥ b_min through the coupling", colg.get("device_damping_ok")),
    ]
    if "robust" in rep:
        verdicts.append(("sampled robust grid all stable", rep["robust"]["all_stable"]))
    if "passivity_mechanism" in rep:
        verdicts.append(("the harvest leaves eq (2) met (the mechanism's guarantee needs it)",
                         rep["passivity_mechanism"]["harvest_keeps_eq2"]))
    rep["verdicts"] = {k: v for k, v in verdicts}
    rep["verdict_sentences"] = sentences
    data = _jsonable(rep)
    atomic_write_text(out / "report.json", json.dumps(data, indent=1))

    def badge(v):
        if v is None:
            return "<span class='na'>not verified</span>"
        return "<span class='ok'>YES</span>" if v else "<span class='bad'>NO</span>"

    vt = "".join(f"<tr><th>{html.escape(k)}</th><td>{badge(v)}</td></tr>" for k, v in verdicts)
    mrows = []
    for m in st.margins:
        lp, dk, fl = m["loop"], m["disk"], _margin_flags(m["loop"], m["disk"], T)
        dm = lp.get("delay_margin_s")
        gm, pm = lp.get("gain_margin_db"), lp.get("phase_margin_deg")
        gm_s = ("none (no phase crossover)" if gm is None or not np.isfinite(gm) else
                f"{_fmt(gm)} dB at {_fmt(lp.get('omega_pc'))} rad/s")
        pm_s = ("none (no gain crossover)" if pm is None or not np.isfinite(pm) else
                f"{_fmt(pm)}° at {_fmt(lp.get('omega_gc'))} rad/s")
        dm_s = ("none (no gain crossover)" if dm is None or not np.isfinite(dm) else
                f"{_fmt(dm)} s = {_fmt(dm / T)} periods")
        mrows.append(
            f"<tr><td>{m['joint']}</td>"
            f"<td>{gm_s}{_flag(fl['gain_margin_db'])}</td>"
            f"<td>{pm_s}{_flag(fl['phase_margin_deg'])}</td>"
            f"<td>{dm_s}{_flag(fl['delay_margin_periods'])}</td>"
            f"<td>{_fmt(dk.get('alpha'))} ("
            + (f"SLICOT H∞ {_fmt(dk.get('alpha_exact'))}, " if dk.get("alpha_exact") else "")
            + (f"LMI {_fmt(dk.get('alpha_lmi'))}, " if dk.get("alpha_lmi") else "")
            + f"sweep {_fmt(dk.get('alpha_sweep'))}){_flag(fl['disk_alpha'])}</td></tr>")
    ml = st.multiloop_disk
    mlrow = ("" if "alpha" not in ml else
             f"<tr><td>all at once</td><td colspan='3'>multi-loop disk margin: gains "
             f"{_fmt(ml['gain_range'][0])}–{_fmt(ml['gain_range'][1])}, phases ±"
             f"{_fmt(ml['phase_margin_deg'])}° on every joint simultaneously (worst at "
             f"{_fmt(ml['omega_worst'])} rad/s)</td><td>{_fmt(ml['alpha'])}"
             f"{'' if ml['exact'] else ' (a guaranteed lower bound; at most ' + _fmt(ml['alpha_upper']) + ')'}"
             f"{_flag(ml['alpha'] >= THRESHOLDS['disk_alpha'])}</td></tr>")
    prow = "".join(f"<tr><td>{p['N']}</td><td>{_fmt(p['index'])} N m s/rad</td>"
                   f"<td>{'DC (z → 1 limit)' if p['omega_worst'] == 0 else _fmt(p['omega_worst']) + ' rad/s'}"
                   f"</td><td>{_fmt(p['dc_limit'].get('value'))} N m s/rad</td></tr>"
                   for p in study["lifted"])
    eqd = rep["equilibrium"]
    def units(v, u):
        return "[" + ", ".join(f"{float(x):.5g}" for x in np.asarray(v, float).ravel()) + f"] {u}"

    lyap_words = (
        f"verified ({st.lyapunov.info.get('method', 'LMI, ' + st.lyapunov.solver)})"
        if st.lyapunov.ok else
        f"not verified (the solver returned '{st.lyapunov.status}' and its point fails the "
        "inequality)" if st.lyapunov.status in ("optimal", "optimal_inaccurate") else
        f"none (the LMI is '{st.lyapunov.status}')")
    if colg and "b_min" in colg:
        lm = r.lmi
        how = ("not certified" if lm is None else
               lm.info.get("method", f"KYP LMI ({lm.solver}, '{lm.status}')"))
        col_rows = [
            ("b_min (N m s/rad)", colg["b_min"]),
            ("frequency sweep (N m s/rad)", colg["b_sweep"]),
            ("worst frequency (rad/s)", colg["omega_worst"]),
            ("certificate", f"{'verified' if colg['verified'] else 'not verified'}: {how}"),
            ("extra device damping needed beyond b_d (N m s/rad; ≤ 0: enough)",
             colg["extra_damping_needed"]),
            ("human-force estimate", "frozen (the observer cut out)" if colg["observer_frozen"]
             else "not used by this coupling")]
    else:
        col_rows = [("not computed", colg.get("error", ""))]
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>Analysis: {html.escape(s.name)} ({s.coupling.kind})</title>",
        "<style>body{font-family:sans-serif;max-width:1000px;margin:auto}"
        "table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #ccc;padding:3px 8px;"
        "text-align:left}.ok{color:#fff;background:#009E73;padding:1px 6px}"
        ".bad{color:#fff;background:#D55E00;padding:1px 6px}.na{background:#ddd;padding:1px 6px}"
        "</style></head><body>",
        f"<h1>{html.escape(s.name)} — coupling {s.coupling.kind}</h1>",
        "<h2>Verdicts</h2>",
        "<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in sentences) + "</ul>",
        f"<table>{vt}</table>",
        "<p>Thresholds flagged: gain margin &lt; 6 dB, phase margin &lt; 30°, delay margin "
        "&lt; 5 servo periods, disk margin α &lt; 0.5. Joints are numbered from 0 (joint 0 "
        "is the shoulder, the wall's joint) everywhere.</p>",
        *_mechanism_html(rep.get("passivity_mechanism")),
        "<h2>Equilibrium</h2>",
        _table([("hand set-point", units(qh, "rad")),
                ("q device", units(eqd["q_device"], "rad")),
                ("q proxy", units(eqd["q_proxy"], "rad")),
                ("coordination error", units(eqd["error"], "rad")),
                ("wall torque on the proxy", units(eqd["wall_force"], "N m")),
                ("residual max|ẋ_c|", eqd["residual_continuous"]),
                ("residual max|x_d⁺−x_d|", eqd["residual_discrete"]),
                ("converged", eqd["converged"])]
               + ([("linear model vs. the nonlinear loop (a 1e-3 rad/s kick, "
                    f"{rep['linear_vs_nonlinear']['ticks']} ticks): largest relative "
                    "deviation", rep["linear_vs_nonlinear"]["worst_relative"])]
                  if "linear_vs_nonlinear" in rep else [])),
        "<h2>Stability</h2>",
        _table([("spectral radius", st.spectral_radius),
                ("critical mode frequency (rad/s)", st.critical["frequency_rad_s"]),
                ("critical mode decay rate (1/s)", st.critical["rate_per_s"]),
                ("model order (minimal)", st.order),
                ("Lyapunov certificate", lyap_words)]),
        "<h3>Margins at each joint's zero-order hold</h3>",
        f"<p>{html.escape(rep['stability']['margins_note'])}.</p>",
        "<table><tr><th>joint</th><th>gain margin</th><th>phase margin</th>"
        "<th>delay margin</th><th>disk margin α</th></tr>"
        + "".join(mrows) + mlrow + "</table>",
        figs["bode"], figs["nyquist"],
        "<h3>Closed-loop modes</h3>", figs["eigenvalues"],
        "<p>The slowest-decaying modes (s = ln(z)/T):</p>", figs["modes"],
        "<h2>Passivity</h2>",
        "<h3>Paper eq (2): the coupling's spring and damper, at a constant and a variable "
        "rate</h3>",
        _table([
            ("device side b_d − (2 B_vc + K_vc T), per joint (N m s)",
             ", ".join(_fmt(v) for v in rep["eq2"]["device_margin"])),
            ("proxy side b_v − K_vc T/2, per joint (N m s)",
             ", ".join(_fmt(v) for v in rep["eq2"]["proxy_margin"])),
            ("holds at the constant rate", bool(rep["eq2"]["holds"])),
            ("holds for every period in [T(1−j), T(1+j)] up to j (Lee's condition)",
             _fmt(rep["eq2"]["max_rate_jitter"])),
        ]),
        "<h3>Colgate: environment through the coupling</h3>",
        _table(col_rows),
        figs.get("colgate", ""),
        "<h3>Passivity index at the human port (extra device damping needed; ≤ 0: passive)</h3>",
        f"<p>{html.escape(study['sentence'])}. Converged in N: "
        f"{'yes' if study['converged'] else 'no'}. The sweep runs down to θ = ωT = 1e-6 and "
        "the DC (z → 1) limit is computed analytically.</p>",
        "<table><tr><th>N</th><th>index</th><th>worst at</th><th>DC limit</th></tr>"
        + prow + "</table>",
        "<p>KYP certificate at N = 2: "
        + (f"a storage function verified on the KYP inequality ("
           f"{html.escape(str(study['lmi_N2']['method']))}) bounds the index by "
           f"{_fmt(lmi.index)} N m s/rad; the sweep at N = 2 gives {_fmt(lmi.index_sweep)}."
           "</p>" if lmi.verified and lmi.status != "skipped" else
           f"none sought: {html.escape(str(study['lmi_N2']['reason']))}.</p>"
           if lmi.status == "skipped" else
           f"none: the solver returned '{html.escape(str(lmi.status))}'; the frequency "
           f"sweep's {_fmt(lmi.index_sweep)} N m s/rad is not backed by a certificate.</p>"),
        "<h3>Z-width</h3>", figs["zwidth"],
    ]
    if "robust" in rep:
        rb_rows = "".join(
            f"<tr><td>{v['inertia_estimate_scale']}</td><td>{v['K_h']}</td><td>{v['B_h']}</td>"
            f"<td>{_fmt(v['spectral_radius'], 8)}</td><td>{_fmt(v['stable'])}</td>"
            f"<td>{_fmt(v.get('lyapunov_verified'))}</td>"
            f"<td>{_fmt(v['equilibrium_converged'])}</td></tr>"
            for v in rep["robust"]["vertices"])
        parts += ["<h2>Robust stability (sampled grid)</h2>",
                  f"<p>{html.escape(rep['robust']['note'])}. A spectral radius above 1 at "
                  "a vertex means the loop is unstable with that device estimate and hand "
                  "impedance.</p>",
                  _unstable_vertices_note(rep["robust"]["vertices"]),
                  "<table><tr><th>inertia estimate scale</th><th>K_h (N m/rad)</th>"
                  "<th>B_h (N m s/rad)</th><th>spectral radius</th><th>stable</th>"
                  "<th>Lyapunov certificate</th><th>equilibrium converged</th></tr>"
                  + rb_rows + "</table>"]
    if "hand_stiffness" in rep:
        hrows = "".join(
            f"<tr><td>{html.escape(hd['hold'])}</td><td>{html.escape(hd['sentence'])}</td>"
            "<td>" + "; ".join(f"K = {c['K']:.4g} becomes {c['becomes']} "
                               f"({c['frequency_rad_s']:.3g} rad/s)"
                               for c in hd.get("crossings", [])) + "</td></tr>"
            for hd in rep["hand_stiffness"]["holds"])
        parts += ["<h2>Stability against the hand's stiffness</h2>",
                  f"<p>{html.escape(rep['hand_stiffness']['parametrisation'])}; B_h = "
                  f"{_fmt(s.human.damping[0])} N m s/rad, η = {_fmt(s.coupling.eta)}.</p>",
                  "<table><tr><th>equilibrium</th><th>verdict</th><th>boundaries</th></tr>"
                  + hrows + "</table>"]
        parts += [figs[k] for k in figs if k.startswith("map")]
    parts += ["<h2>Timing (s)</h2>", _table(list(times.items())), "</body></html>"]
    atomic_write_text(out / "report.html", "\n".join(parts))
    return data


def _unstable_vertices_note(vertices) -> str:
    bad = [v for v in vertices if v["stable"] is False]
    if not bad:
        return ""
    items = "; ".join(f"inertia estimate ×{v['inertia_estimate_scale']:g}, K_h = {v['K_h']:g} "
                      f"N m/rad, B_h = {v['B_h']:g} N m s/rad: spectral radius "
                      f"{v['spectral_radius']:.6f}" for v in bad)
    return ("<p class='warn'>Unstable at " + html.escape(items) + ". A spectral radius above 1 "
            "means the loop diverges with that hand (the rate is ln ρ / T per second): the hand "
            "is stiffer than the stability boundary of this equilibrium, see the hand-stiffness "
            "section.</p>")


def _map_chart(m) -> str:
    """Stable / unstable cells of the (K_h, B_h) grid, log axes (cells between geometric
    midpoints of the grid points)."""
    def edges(v):
        v = np.asarray(v, float)
        mid = np.sqrt(v[1:] * v[:-1])
        return np.concatenate([[v[0] ** 2 / mid[0]], mid, [v[-1] ** 2 / mid[-1]]])

    ke, be = edges(m["K"]), edges(m["B"])
    rows = [{"K": float(ke[i]), "K2": float(ke[i + 1]), "B": float(be[j]), "B2": float(be[j + 1]),
             "stable": "stable" if m["rho"][i, j] < 1.0 else "unstable"}
            for i in range(len(m["K"])) for j in range(len(m["B"]))]
    c = alt.Chart(alt.Data(values=rows)).mark_rect().encode(
        x=alt.X("K:Q", title="hand stiffness K_h (N m/rad)",
                scale=alt.Scale(type="log", domain=[float(ke[0]), float(ke[-1])], nice=False)),
        x2="K2:Q",
        y=alt.Y("B:Q", title="hand damping B_h (N m s/rad)",
                scale=alt.Scale(type="log", domain=[float(be[0]), float(be[-1])], nice=False)),
        y2="B2:Q",
        color=alt.Color("stable:N", title=None, scale=alt.Scale(domain=["stable", "unstable"],
                                                                range=["#bfe3d5", "#f4c7b8"])))
    return _svg(c.properties(width=420, height=240, title=f"Stability map, {m['hold']}"))
