"""``analyze(scenario, out_dir)``: the steps in order, then the verdicts, then the page."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from analysis.report import charts, compute
from analysis.report.page import render_not_verified, render_report
from analysis.report.verdicts import build_verdicts, consistency, verdict_sentences
from vtc_drake.config import Scenario
from vtc_drake.files import atomic_write_text, to_jsonable

__all__ = ["analyze", "compute_report", "page_of", "NotVerified"]

#: the report.json format (2: verdicts as records with status, evidence and conditions)
FORMAT = "vtc-analysis-report/2"


class _OverBudget(Exception):
    pass


def _jsonable(x: Any) -> Any:
    return to_jsonable(x, nonfinite="string")


def _write(out: Path, rep: dict, html: str) -> dict:
    data = _jsonable(rep)
    atomic_write_text(out / "report.json", json.dumps(data, indent=1))
    atomic_write_text(out / "report.html", html)
    return data


def _not_verified(out: Path, rep: dict, error: str) -> dict:
    """A report that says why nothing (more) is verified."""
    rep["error"] = error
    rep.setdefault("verdicts", {})
    rep.setdefault("verdict_sentences", [f"not verified: {error}"])
    out.mkdir(parents=True, exist_ok=True)
    return _write(out, rep, render_not_verified(error))


def _provenance(scenario: Scenario, out: Path, given: dict | None) -> dict:
    """What made this report: the command and overrides (as the caller gives them), the
    commit, versions and date; the scenario as analysed is written beside it."""
    from vtc_drake.config import save_scenario
    from vtc_drake.provenance import provenance

    out.mkdir(parents=True, exist_ok=True)
    save_scenario(scenario, out / "scenario.yaml")
    p = provenance()
    given = dict(given or {})
    p.update(given)
    p.setdefault("command", "analysis.report.analyze (Python)")
    p.setdefault("overrides", [])
    p["scenario_file"] = "scenario.yaml"
    return p


def analyze(scenario: Scenario, out_dir, *, coupling: str | None = None,
            robust: bool = True, boundary: bool = True, progress=None,
            K_range: tuple[float, float] = (0.0, 20.0),
            budget_s: float | None = None, provenance: dict | None = None,
            zwidth_n: int | None = None, stiffness_budget: bool | str = "auto") -> dict:
    """Analyse ``scenario`` at its contact equilibrium; write ``report.html``,
    ``report.json``, ``scenario.yaml`` (the scenario as analysed: ``vtc analyze
    OUT/scenario.yaml`` reruns it) and the linear models (``loop.npz`` + ``loop.json``).

    Steps: the equilibrium with the hand held at :func:`~analysis.report.compute.
    contact_setpoint` and its contacts; the exact sampled-data model; stability (spectral
    radius, Lyapunov LMI; for a stable loop, margins at each joint's zero-order hold and the
    multi-loop disk margin); Colgate's ``b_min`` through the coupling (for a stable
    environment); the human port's passivity index (for a stable port system); eq (2); the
    loop's Z-width at a joint-wall contact; a sampled robust grid (``robust``); with
    ``boundary``, every stable ``K_h`` interval at every hold and the ``(K_h, B_h)`` region,
    and the stiffness budget (:mod:`analysis.report.stiffness_budget`; its sentence opens
    the report; ``stiffness_budget`` "auto": for up to 3 joints without objects, True:
    always, False: never).
    Then the verdicts (:mod:`analysis.report.verdicts`), checked for consistency. Within
    ``budget_s`` wall-clock seconds: past it the report says which steps ran and that the
    rest is not verified. ``progress`` (a callable taking a string) hears each step.
    ``provenance`` (``command``, ``overrides``, ...) is recorded as given.

    Returns the dict written to ``report.json``.
    """
    t0 = time.perf_counter()
    done: list[str] = []

    def say(msg: str) -> None:
        if budget_s is not None and time.perf_counter() - t0 > budget_s:
            raise _OverBudget(msg)
        done.append(msg)
        if progress is not None:
            progress(msg)

    out = Path(out_dir)
    prov = _provenance(compute.switched(scenario, coupling), out, provenance)
    try:
        return _analyze(scenario, out, coupling=coupling, robust=robust, boundary=boundary,
                        say=say, K_range=K_range, prov=prov,
                        deadline=None if budget_s is None else t0 + budget_s,
                        zwidth_n=zwidth_n if zwidth_n is not None else (10 if robust else 6),
                        stiffness_budget=stiffness_budget)
    except _OverBudget as e:
        return _not_verified(out, {"format": FORMAT, "scenario": scenario.name,
                                   "coupling": scenario.coupling.kind, "provenance": prov,
                                   "steps_done": done},
                             f"the {budget_s:g} s budget ran out before '{e}' "
                             f"({len(done)} steps done; pass a larger budget)")


def _prepare(scenario, coupling, prov):
    s, mechanism, left_out = compute.as_analysed(scenario, coupling)
    rep: dict[str, Any] = {"format": FORMAT, "scenario": s.name, "coupling": s.coupling.kind,
                           "period_s": s.period, "device_damping_N_m_s_rad": list(s.device.damping),
                           "provenance": prov, "thresholds": compute.THRESHOLDS,
                           "joint_numbering": "joints are numbered from 0 (joint 0 = the "
                           "shoulder) in every table, figure, CSV column and YAML field"}
    if mechanism.kind != "none":
        rep["passivity_mechanism"] = compute.passivity_mechanism(s, mechanism)
    parts = compute.device_parts(s)
    rep["device_as_analysed"] = {"ideal": not parts, "parts": parts, "set_aside": left_out}
    if left_out:
        rep["faults_note"] = ("set aside, NOT in this analysis (not smooth): "
                              + "; ".join(left_out))
    return s, mechanism, left_out, rep


def _geometry_gate(s, eq) -> str | None:
    """Why a contact from SceneGraph's query has no exact local model (None: all have)."""
    if not s.objects:
        return None
    from vtc_drake.models.geometry import scenario_geometry

    g = scenario_geometry(s)
    if g.fast:
        return None
    near = {c.pair for c in g.contacts(eq.q_proxy)}
    missing = sorted(near - set(g.local_contacts(eq.q_proxy)))
    if not missing:
        return None
    return ("at this equilibrium the contact(s) "
            f"{', '.join(g.pair_label(p) for p in missing)} come from SceneGraph's "
            "query, which gives no derivatives, and have no exact local model here "
            "(a capsule or sphere link against a half-space, a sphere, or a box's "
            "face or corner): the linearisation would miss the rate of the contact "
            "Jacobian (the geometric stiffness of a contact that slides or rolls), so "
            "no margin of this loop is verified")


class NotVerified(Exception):
    """The analysis stopped: ``rep`` says how far it got, ``error`` why."""

    def __init__(self, rep: dict, error: str):
        super().__init__(error)
        self.rep, self.error = rep, error


def compute_report(scenario: Scenario, *, coupling: str | None = None, robust: bool = True,
                   boundary: bool = True, K_range: tuple[float, float] = (0.0, 20.0),
                   say=None, deadline=None, zwidth_n: int = 6, prov: dict | None = None,
                   export_to: Path | None = None,
                   stiffness_budget: bool | str = "auto") -> tuple[dict, dict]:
    """Every number and verdict of the report, without writing the page: ``(rep, extra)``,
    ``rep`` as report.json holds it and ``extra`` what the figures need (``stability``,
    ``scenario``, ``maps``). Raises :class:`NotVerified` when the analysis cannot go on (no
    equilibrium, no local contact model, a linear model that misses the nonlinear loop).
    With ``export_to`` the linear models are written there."""
    say = say or (lambda msg: None)
    t_start = time.perf_counter()
    s, mechanism, left_out, rep = _prepare(scenario, coupling, prov or {})
    qh = compute.contact_setpoint(s)
    rep["inputs"] = compute.inputs_table(s, qh, mechanism, left_out)
    if s.human.kind == "task_space":
        raise NotVerified(rep, (
            "the task-space hand (human: !TaskSpaceHand) is not in the linear analysis yet: "
            "analyse the loop with a joint-space hand (human: !ImpedanceHand), whose "
            "stiffness near a configuration q is Jᵀ K_h J"))
    times: dict[str, float] = {}
    eq, J = _checked_equilibrium(rep, s, qh, say, times, deadline)
    st = _stability_steps(rep, eq, J, s, say, times)
    _passivity_steps(rep, eq, J, s, say, times)
    rep["eq2"] = compute.step_eq2(s)
    # the verdicts once (the Z-width marks take Colgate's), again with everything
    rep["verdicts"] = build_verdicts(rep)
    _zwidth_step(rep, eq, s, say, times, zwidth_n)
    if robust:
        _robust_step(rep, s, qh, say, times)
    holds = {"analysed": (rep["hold"]["label"], eq, J, rep["hold"]["in_contact"])}
    maps = _hands_step(rep, s, qh, eq, J, K_range, say, times, holds) if boundary else []
    if stiffness_budget and boundary:  # with the boundaries (not --quick)
        full = compute.switched(scenario, coupling)
        if mechanism.mode:
            full.coupling.passivity = s.coupling.passivity  # the un-passivated loop, as built
        _budget_step(rep, s, qh, say, times, stiffness_budget, full)
    rep["verdicts"] = build_verdicts(rep)
    rep["verdict_sentences"] = verdict_sentences(rep["verdicts"], rep["conditions"]["loop"])
    rep["consistency"] = consistency(rep)
    if export_to is not None:
        _export(rep, holds, export_to, s)
    else:
        rep["loop_model"] = {"text": "not exported (compute_report without export_to)"}
    times["total"] = time.perf_counter() - t_start
    rep["times_s"] = times
    return rep, {"stability": st, "scenario": s, "maps": maps}


def _analyze(scenario, out: Path, *, coupling, robust, boundary, say, K_range, prov,
             deadline, zwidth_n, stiffness_budget="auto") -> dict:
    try:
        rep, extra = compute_report(scenario, coupling=coupling, robust=robust,
                                    boundary=boundary, K_range=K_range, say=say,
                                    deadline=deadline, zwidth_n=zwidth_n, prov=prov,
                                    export_to=out,
                                    stiffness_budget=stiffness_budget if boundary else False)
    except NotVerified as e:
        return _not_verified(out, e.rep, e.error)
    t0 = time.perf_counter()
    s = extra["scenario"]
    figs = _figures(rep, extra["stability"], s, extra["maps"])
    rep["times_s"]["figures"] = time.perf_counter() - t0
    rep["times_s"]["total"] += rep["times_s"]["figures"]
    return _write(out, rep, page_of(rep, figs, prov, out))


def page_of(rep: dict, figs: dict, prov: dict | None = None, out: Path | None = None) -> str:
    """report.html of a computed report (``figs``: the inline SVG figures by name; any may
    be missing)."""
    rep = dict(rep, provenance_page=_provenance_page(prov or rep.get("provenance", {}),
                                                     out or Path(".")))
    return render_report(rep, figs, title=f"{rep['scenario']} — coupling {rep['coupling']}")


def _stability_steps(rep, eq, J, s, say, times):
    say("stability: spectral radius, Lyapunov LMI, loop and disk margins")
    t0 = time.perf_counter()
    rep["stability"], st = compute.step_stability(eq, J, s)
    times["stability"] = time.perf_counter() - t0
    return st


def _passivity_steps(rep, eq, J, s, say, times):
    say("passivity: Colgate's b_min through the coupling")
    t0 = time.perf_counter()
    rep["colgate"], rep["environment_system"], _ = compute.step_colgate(eq, J, s)
    times["colgate"] = time.perf_counter() - t0
    say("passivity: the human port's system, then its index, lifted N = 4, 8, 16, and the "
        "N = 2 KYP LMI")
    t0 = time.perf_counter()
    rep["port_system"], rep["port_passivity"] = compute.step_port(eq, J)
    times["port_passivity"] = time.perf_counter() - t0


def _checked_equilibrium(rep, s, qh, say, times, deadline):
    """The equilibrium and its sampled-data model ``(eq, J)``, with ``rep``'s equilibrium,
    hold and conditions; :class:`NotVerified` when it did not converge, a contact has no local
    model, or the linear model misses the nonlinear loop at a contact."""
    say("equilibrium and the sampled-data model")
    eq, J, times["equilibrium_and_model"] = compute.equilibrium(s, qh, deadline)
    rep["equilibrium"] = eq.as_dict()
    if not eq.converged:
        err = (f"the equilibrium with the hand at {qh} did not converge (residuals "
               f"{eq.residual_continuous:.3g}, {eq.residual_discrete:.3g}): no linear "
               "analysis is reported")
        if eq.info.get("settle_stopped"):
            err += f"; the settling simulation stopped: {eq.info['settle_stopped']}"
        raise NotVerified(rep, err)
    rep["hold"] = compute.hold_of(eq, qh)
    rep["conditions"] = compute.conditions(s, rep["hold"])
    why = _geometry_gate(s, eq)
    if why:
        raise NotVerified(rep, why)
    if s.objects:  # the contact rows' derivatives, checked against the nonlinear loop
        say("the linear model against the nonlinear loop at the contact")
        t0 = time.perf_counter()
        chk = rep["linear_vs_nonlinear"] = compute.linear_vs_nonlinear(eq, J)
        times["linear_vs_nonlinear"] = time.perf_counter() - t0
        if not chk["agrees"]:
            raise NotVerified(rep, (
                f"the linear model misses the nonlinear loop at this contact by "
                f"{100 * chk['worst_relative']:.1f} % ({chk['worst_variable']}, over "
                f"{chk['ticks']} ticks from a small velocity kick; the check allows "
                f"{100 * chk['tolerance']:g} %): no margin from it is verified"))
    return eq, J


def _zwidth_step(rep, eq, s, say, times, zwidth_n):
    say("the loop's Z-width: walls (K, B) through the coupling")
    t0 = time.perf_counter()
    rep["zwidth"] = compute.step_zwidth(eq, s, rep["hold"], rep["verdicts"]["colgate"]["status"],
                                        zwidth_n)
    times["zwidth"] = time.perf_counter() - t0


def _robust_step(rep, s, qh, say, times):
    say("robust stability: a sampled grid of inertia estimates and hand impedances")
    t0 = time.perf_counter()
    rep["robust"] = compute.step_robust(s, qh)
    times["robust"] = time.perf_counter() - t0


def _hands_step(rep, s, qh, eq, J, K_range, say, times, holds) -> list:
    """Every hold's stable hand-stiffness intervals and regions; the maps (``holds`` gains the
    holds analysed, for the export)."""
    t0 = time.perf_counter()
    rep["hand_stiffness"], maps = compute.step_hands(s, qh, eq, J, K_range, say, loops=holds)
    rep["hand_stiffness_maps"] = maps
    times["hand_stiffness"] = time.perf_counter() - t0
    return maps


def _budget_step(rep, s, qh, say, times, stiffness_budget, full):
    """The stiffness budget (:mod:`analysis.report.stiffness_budget`) and its sentence, which
    the report opens with."""
    from analysis.report.stiffness_budget import step_stiffness_budget

    t0 = time.perf_counter()
    if stiffness_budget == "auto" and (s.num_joints > 3 or s.objects):
        rep["stiffness_budget"] = {"not_computed": (
            f"not computed by default for {s.num_joints} joints"
            + (" with objects" if s.objects else "") + ": each scale is a new equilibrium "
            "and model; vtc analyze --stiffness-budget computes it")}
        rep["headline"] = "stiffness budget " + rep["stiffness_budget"]["not_computed"]
        return
    rep["stiffness_budget"] = step_stiffness_budget(s, qh, say, full=full)
    rep["headline"] = rep["stiffness_budget"]["sentence"]
    times["stiffness_budget"] = time.perf_counter() - t0


def _export(rep, holds, out: Path, s) -> None:
    """The linear models at each hold analysed (``holds``: name -> (label, eq, J, in
    contact)), for python-control (``analysis.load_loop``)."""
    from analysis.sampled_loop.loop_export import hold_metadata, loop_models, save_loop

    models = {k: loop_models(e, jacobians=J) for k, (_, e, J, _) in holds.items()}
    meta = {k: hold_metadata(e, label, in_contact=c) for k, (label, e, _, c) in holds.items()}
    save_loop(out, models, {"scenario": s.name, "coupling": s.coupling.kind,
                            "conditions": rep["conditions"]["gains"], "holds": meta})
    names = sorted(next(iter(models.values())))
    rep["loop_model"] = {
        "files": ["loop.npz", "loop.json"],
        "holds": {k: label for k, (label, _, _, _) in holds.items()}, "models": names,
        "text": (f"The exact sampled-data models at {len(holds)} hold(s) "
                 f"({'; '.join(f'{k}: {v[0]}' for k, v in holds.items())}) are in loop.npz "
                 f"(arrays) and loop.json (names, units, each hold): {', '.join(names)}. In "
                 "Python, analysis.load_loop(FOLDER)['analysed']['closed_loop'] is a "
                 "python-control StateSpace (docs/analysis.md, 'The linear model, exported').")}


def _provenance_page(prov: dict, out: Path) -> dict:
    made = (f"commit {prov.get('commit') or 'unknown (not a git checkout)'}"
            + (" with uncommitted changes" if prov.get("uncommitted_changes") else "")
            + f"; {prov.get('versions', '')}; {prov.get('date_utc', '')}")
    return {"command": prov.get("command", ""), "overrides": prov.get("overrides", []),
            "made": made, "folder": prov.get("out", str(out)), "flags": prov.get("flags", "")}


def _figures(rep, st, s, maps) -> dict[str, str]:
    T = s.period
    figs: dict[str, str] = {}
    c = rep.get("colgate", {})
    if "b_of_omega" in c:
        rows = [{"omega": float(o), "b": float(b), "curve": "Colgate b(ω)"}
                for o, b in zip(c["omega"], c["b_of_omega"]) if np.isfinite(b)]
        rules = [{"value": float(v), "label": f"b_d[{i}]"} for i, v in enumerate(s.device.damping)]
        figs["colgate"] = charts.line_chart(
            rows, "omega", "b", "curve", "Colgate function of the environment through the "
            "coupling", xlog=True, rules=rules, x_title="ω (rad/s)",
            y_title="device damping needed b(ω) (N m s/rad)")
    figs["eigenvalues"] = charts.eig_chart(st.eigenvalues, "Closed-loop eigenvalues (z-plane, zoomed)")
    if st.stable:
        figs["bode"], figs["nyquist"] = charts.loop_charts(
            [(f"joint {j}", L) for j, L in enumerate(st.loops)], T,
            margins=[m["loop"] for m in st.margins])
    if "rows" in rep.get("stiffness_budget", {}):
        from analysis.report.stiffness_budget import budget_chart

        figs["stiffness_budget"] = budget_chart(rep["stiffness_budget"])
    zw = rep["zwidth"]
    if "regions" in zw:
        figs["zwidth"] = charts.zwidth_chart(
            zw, T, s.device.damping, zw["marks"],
            f"Z-width of this loop: walls[{zw['wall']}] (joint {zw['joint']}) rendered through "
            f"the {s.coupling.kind} coupling")
    for i, m in enumerate(maps):
        figs[f"map{i}"] = charts.map_chart(m)
    return figs
