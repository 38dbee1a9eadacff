"""Reproduce the paper's experiments in one call: ``reproduce(out_dir)`` (``vtc reproduce``).

Runs every experiment registered in :mod:`vtc_drake.studies.paper` (figs 3-7 of Kim & Lee,
WHC 2013, and the experiments beyond the paper), saves a self-contained meshcat replay of each
simulated run, a picture of each experiment's Drake diagram, the formal analysis report of the
contact task with both couplings, and writes ``index.html`` (figures, replays, diagrams, reports
and a table of the paper's claims with the numbers measured in this run, from
``templates/index.html.j2``) and ``claims.json`` (the same numbers, the wall time).
"""

from __future__ import annotations

import html
import shutil
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vtc_drake.files import atomic_write_bytes, atomic_write_text
from vtc_drake.output.pages import render
from vtc_drake.studies import experiments as ex
from vtc_drake.studies import paper

__all__ = [
    "EXPERIMENTS",
    "FULL_STUDY",
    "claims_markdown",
    "claims_table",
    "diagram_svg",
    "index_html",
    "load_experiment",
    "num_steps",
    "provenance",
    "reproduce",
]

#: experiment name -> title shown in the index, in order (the registry
#: :data:`vtc_drake.studies.paper.EXPERIMENTS`)
EXPERIMENTS = {name: m.TITLE for name, m in paper.EXPERIMENTS.items()}


def load_experiment(name: str):
    """The registered module of experiment (or study) ``name``: its ``run(out_dir,
    quick=False)`` (:func:`vtc_drake.studies.paper.get`)."""
    return paper.get(name)


# ------------------------------------------------------------------------------ diagram pictures


def diagram_svg(scenario, backend: str = "fast") -> str:
    """An SVG picture of the scenario's Drake diagram (``GetGraphvizString(max_depth=1)``) as
    it ran: ``backend`` is what ``simulate`` used (its default, the fast one, for every
    experiment here).

    Rendered by graphviz ``dot`` if installed, else laid out here (subsystems in a row, one
    arrow per connection).
    """
    from vtc_drake.loop.diagram import build_diagram

    diagram = build_diagram(scenario, backend=backend)
    dot = shutil.which("dot")
    if dot:
        res = subprocess.run([dot, "-Tsvg"], input=diagram.GetGraphvizString(max_depth=1),
                             capture_output=True, text=True, timeout=60, check=False)
        if res.returncode == 0 and "<svg" in res.stdout:
            return res.stdout
    return _fallback_svg(diagram)


def _fallback_svg(diagram) -> str:
    systems = [s for s in diagram.GetSystems()]
    names = [s.get_name() for s in systems]
    w, h, gap = 150, 40, 40
    x = {n: 20 + i * (w + gap) for i, n in enumerate(names)}
    width = 40 + len(names) * (w + gap)
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="360" '
             'font-family="sans-serif" font-size="12">',
             '<defs><marker id="a" markerWidth="8" markerHeight="8" refX="8" refY="4" '
             'orient="auto"><path d="M0,0 L8,4 L0,8 z"/></marker></defs>']
    for n in names:
        parts.append(f'<rect x="{x[n]}" y="160" width="{w}" height="{h}" fill="#eef" '
                     f'stroke="#333"/><text x="{x[n] + w / 2}" y="185" text-anchor="middle">'
                     f"{html.escape(n)}</text>")
    for k, ((dst, _i), (src, _o)) in enumerate(diagram.connection_map().items()):
        x0, x1 = x[src.get_name()] + w / 2, x[dst.get_name()] + w / 2
        y = 160 - 10 - 12 * (k % 12) if k % 2 else 200 + 10 + 12 * (k % 12)
        y0 = 160 if k % 2 else 200
        parts.append(f'<path d="M{x0},{y0} C{x0},{y} {x1},{y} {x1},{y0}" fill="none" '
                     'stroke="#555" marker-end="url(#a)"/>')
    parts.append("</svg>")
    return "\n".join(parts)


# ------------------------------------------------------------------------------ claims


def _row(claim: str, expected: str, measured: str, ok: bool | None, *,
         criterion: str = "") -> dict:
    """A claims-table row; ``criterion`` says in words the test ``ok`` is the result of."""
    return {"claim": claim, "expected": expected, "criterion": criterion, "measured": measured,
            "holds": ok}


def claims_table(m: dict[str, dict]) -> tuple[list[dict], dict]:
    """The paper's claims with this run's numbers: (rows for the index, numbers for JSON)."""
    c, i, s, b = (m["contact_task"], m["inertia_scaling"], m["saturation"], m["beyond_paper"])
    g = m.get("geometric_contact")
    tau = max(h["torque"] for h in c["holds"]["VC"])
    numbers = {
        "vc_error_per_torque": c["vc_slope"],
        "vc_error_per_torque_expected": c["vc_slope_expected"],
        "vc_error_per_torque_rel_error": c["vc_slope"] * c["K_vc"] - 1.0,
        "transparent_error_per_torque": c["transparent_slope"],
        "reference_torque": tau,
        "vc_steady_error_at_reference_torque": c["vc_slope"] * tau,
        "transparent_steady_error_at_reference_torque": c["transparent_slope"] * tau,
        "transparent_transient_error_estimated_force":
            c["transparent_max_abs_error_estimated_force"],
        "transparent_transient_error_true_force": c["transparent_max_abs_error_true_force"],
        "apparent_inertia": i["apparent_inertia"],
        "expected_inertia": i["expected_inertia"],
        "inertia_ratio_065_to_1": i["inertia_ratio_065_to_1"],
        "human_torque_rms_ratio_065_to_1": i["human_torque_rms_ratio_065_to_1"],
        "peak_estimate_without_antiwindup": s["without"]["peak_estimate"],
        "peak_estimate_with_antiwindup": s["with"]["peak_estimate"],
        "peak_true_human_torque": s["with"]["peak_true_human_torque"],
        "max_penetration_without_antiwindup": s["without"]["max_penetration"],
        "max_penetration_with_antiwindup": s["with"]["max_penetration"],
        "error_after_release_without_antiwindup": s["without"]["max_abs_error_after_release"],
        "error_after_release_with_antiwindup": s["with"]["max_abs_error_after_release"],
        "after_release_window_s": s["with"]["after_release_window_s"],
        "transparent_error_per_torque_wrong_estimate": b["transparent_slope"],
    }
    n = numbers
    rows = [
        _row("VC: steady error per unit contact torque (joint 0)",
             f"1/K_vc = {n['vc_error_per_torque_expected']:.3f} rad/(N m)",
             f"{n['vc_error_per_torque']:.3f} rad/(N m) "
             f"({100 * n['vc_error_per_torque_rel_error']:+.2f} %)",
             abs(n["vc_error_per_torque_rel_error"]) < 0.05,
             criterion='|slope·K_vc − 1| < 5 %'),
        _row("Transparent: steady error per unit contact torque", "≈ 0 (≪ VC)",
             f"{n['transparent_error_per_torque']:.4f} rad/(N m)",
             abs(n["transparent_error_per_torque"]) < 0.1 * abs(n["vc_error_per_torque"]),
             criterion="|transparent slope| < 10 % of VC's"),
        _row(f"Steady error at the same contact torque ({tau:.3f} N m)", "VC ≫ transparent ≈ 0",
             f"VC {n['vc_steady_error_at_reference_torque']:.4f} rad, "
             f"transparent {n['transparent_steady_error_at_reference_torque']:.4f} rad",
             abs(n["transparent_steady_error_at_reference_torque"])
             < 0.1 * abs(n["vc_steady_error_at_reference_torque"]),
             criterion="|transparent error| < 10 % of VC's"),
        _row("Transparent: transient error, estimated vs. true human torque",
             "deviation from observer lag; smaller with the true torque",
             f"max |e|: estimated {n['transparent_transient_error_estimated_force']:.4f} rad, "
             f"true {n['transparent_transient_error_true_force']:.4f} rad",
             n["transparent_transient_error_true_force"]
             < n["transparent_transient_error_estimated_force"],
             criterion='true-torque max |e| < estimated-torque max |e|'),
        _row("Inertia scaling: apparent inertia η = 0.65 / η = 1 (same shaking)", "0.65",
             f"{n['inertia_ratio_065_to_1']:.3f} (human torque RMS ratio "
             f"{n['human_torque_rms_ratio_065_to_1']:.3f})",
             abs(n["inertia_ratio_065_to_1"] - 0.65) < 0.1,
             criterion='|ratio − 0.65| < 0.1'),
        _row("Inertia scaling: apparent inertia vs. η M_L [kg m²]", "η M_L",
             ", ".join(f"η={k}: {v:.2e} (η M_L {n['expected_inertia'][k]:.2e})"
                       for k, v in n["apparent_inertia"].items()),
             all(abs(v / n["expected_inertia"][k] - 1) < 0.1
                 for k, v in n["apparent_inertia"].items()),
             criterion='each within 10 % of η M_L'),
        _row("Saturation: peak observer estimate, without vs. with anti-wind-up",
             f"winds up without; ≈ true peak {n['peak_true_human_torque']:.3f} N m with",
             f"{n['peak_estimate_without_antiwindup']:.3f} vs. "
             f"{n['peak_estimate_with_antiwindup']:.3f} N m",
             n["peak_estimate_without_antiwindup"] > 5 * n["peak_estimate_with_antiwindup"],
             criterion='without > 5 × with'),
        _row("Saturation: deepest wall penetration of the proxy, without vs. with",
             "proxy sinks in without; shallow with",
             f"{n['max_penetration_without_antiwindup']:.4f} vs. "
             f"{n['max_penetration_with_antiwindup']:.4f} rad",
             n["max_penetration_without_antiwindup"] > 3 * n["max_penetration_with_antiwindup"],
             criterion='without > 3 × with'),
        _row("Saturation: largest error in the second after the release begins "
             f"({n['after_release_window_s'][0]:g}-{n['after_release_window_s'][1]:g} s), "
             "without vs. with",
             "jumps without (proxy thrown out of the wall)",
             f"{n['error_after_release_without_antiwindup']:.3f} vs. "
             f"{n['error_after_release_with_antiwindup']:.3f} rad",
             n["error_after_release_without_antiwindup"]
             > n["error_after_release_with_antiwindup"],
             criterion='without > with'),
        _row("Beyond: transparent steady error per torque with device inertia estimate "
             "× 0.7 / 1 / 1.3",
             "≈ 0 whatever the estimate (F_L = 0 at static contact)",
             ", ".join(f"×{k}: {v:.4f}"
                       for k, v in n["transparent_error_per_torque_wrong_estimate"].items())
             + " rad/(N m)",
             all(abs(v) < 0.1 * abs(n["vc_error_per_torque"])
                 for v in n["transparent_error_per_torque_wrong_estimate"].values()),
             criterion="each |slope| < 10 % of VC's"),
    ]
    if g is not None:
        rows += geometric_rows(g, numbers)
    p = m.get("passivity")
    if p is not None:
        rows += passivity_rows(p, numbers)
    return rows, numbers


def geometric_rows(g: dict, numbers: dict) -> list[dict]:
    """The claims of contact anywhere on the links
    (:mod:`vtc_drake.studies.paper.geometric_contact`)."""
    holds = [(name, h) for name, v in g.items() for h in v["holds"]]
    ratio = {f"{name} {h['window'][0]:g}-{h['window'][1]:g} s":
             h["vc_error"] / h["vc_closed_form"] for name, h in holds}
    tr_ratio = {f"{name} {h['window'][0]:g}-{h['window'][1]:g} s":
                h["transparent_error"] / h["vc_error"] for name, h in holds}
    numbers["geometric_vc_error_over_closed_form"] = ratio
    numbers["geometric_transparent_error_over_vc_error"] = tr_ratio
    in_contact = all(h["vc_in_contact"] == 1.0 and h["transparent_in_contact"] == 1.0
                     for _, h in holds)
    return [
        _row("Geometric contact, VC: error at the contact point along its normal, over "
             "J K_vc⁻¹ Jᵀ λ (at each hold)", "1 (the static balance through the contact "
             "Jacobians)",
             ", ".join(f"{k}: {v:.4f}" for k, v in ratio.items()),
             in_contact and all(abs(v - 1.0) < 0.05 for v in ratio.values()),
             criterion='all in contact, each within 5 % of 1'),
        _row("Geometric contact, transparent: the same error over VC's", "≈ 0 (≪ 1)",
             ", ".join(f"{k}: {v:+.4f}" for k, v in tr_ratio.items()),
             in_contact and all(abs(v) < 0.1 for v in tr_ratio.values()),
             criterion='all in contact, each |ratio| < 0.1'),
    ]


def passivity_rows(p: dict, numbers: dict) -> list[dict]:
    """The claims of the passivated transparent coupling
    (:mod:`vtc_drake.studies.paper.passivity`)."""
    f = p["stiff_free_space"]
    bare, tank, popc = f["un-passivated"], f["tank"], f["PO/PC"]
    K = p["stiff_hand_N_m_per_rad"]
    kept = p["reduction_kept"]
    press = p["stiff_press_excess_energy_J"]
    rough = p["contact_task_torque_roughness_N_m"]
    cb, cb_K = p["contact_band"], p["band_hand_N_m_per_rad"]
    fits, M = p["apparent_inertia_fit_eta_065"], p["expected_inertia_eta_065"]
    ratio = {k: v["inertia"] / M for k, v in fits.items()}
    numbers["passivity"] = {"stiff_free_space": f, "reduction_kept": kept,
                            "stiff_press_excess_energy_J": press,
                            "apparent_inertia_over_eta_M_L": ratio, "contact_band": cb}
    return [
        _row(f"Passivated transparency, a {K:g} N m/rad hand in free space (the transparent "
             "coupling's boundary is ≈ 0.29): largest error, and the device's speed over the "
             "last 2 s against 2-6 s", "un-passivated runs away; tank and PO/PC bounded, dying "
             "out",
             f"un-passivated {bare['max_abs_error']:.1f} rad; tank {tank['max_abs_error']:.3f} "
             f"rad ({tank['max_speed_2_to_6s']:.2f} → {tank['max_speed_last_2s']:.2f} rad/s); "
             f"PO/PC {popc['max_abs_error']:.2f} rad ({popc['max_speed_2_to_6s']:.2f} → "
             f"{popc['max_speed_last_2s']:.2f} rad/s)",
             bare["max_abs_error"] > 5 and tank["max_abs_error"] < 0.5
             and popc["max_abs_error"] < 3
             and tank["max_speed_last_2s"] < 0.2 * tank["max_speed_2_to_6s"]
             and popc["max_speed_last_2s"] < 0.7 * popc["max_speed_2_to_6s"],
             criterion='un-passivated > 5 rad; tank < 0.5 rad, last-2-s speed < 20 % of its 2-6 s peak; PO/PC < 3 rad, < 70 %'),
        _row("Passive by the ledger (the same runs, from their logs): most energy the hand "
             "received beyond what the loop held at t = 0", "un-passivated > 0; tank and PO/PC "
             "≤ 0", f"un-passivated {bare['excess_energy_J']:+.3g} J, tank "
             f"{tank['excess_energy_J']:+.3g} J, PO/PC {popc['excess_energy_J']:+.3g} J",
             bare["excess_energy_J"] > 1e-3 and tank["excess_energy_J"] <= 1e-9
             and popc["excess_energy_J"] <= 1e-9,
             criterion='un-passivated > 1 mJ; tank and PO/PC ≤ 1e-9 J'),
        _row(f"A {cb_K:g} N m/rad hand (inside the analysis's unstable band in contact) "
             "pressing and holding: device speed over the last 2 s, and the time in contact "
             "after 3 s", "un-passivated bounces off the wall; tank and PO/PC at rest in "
             "contact",
             "; ".join(f"{k} {v['max_speed_last_2s']:.3g} rad/s, "
                       f"{100 * v['contact_fraction_after_3s']:.0f} %" for k, v in cb.items()),
             cb["un-passivated"]["max_speed_last_2s"] > 5
             and cb["un-passivated"]["contact_fraction_after_3s"] < 0.9
             and all(cb[k]["max_speed_last_2s"] < 0.1
                     and cb[k]["contact_fraction_after_3s"] == 1.0 for k in ("tank", "PO/PC")),
             criterion='un-passivated > 5 rad/s and < 90 % in contact; tank and PO/PC < 0.1 rad/s and 100 % in contact'),
        _row("Transparency kept at the default hand: share of the transparent coupling's "
             "reduction of VC's steady error per torque", "≥ 90 % (the aim)",
             f"tank {100 * kept['tank']:.1f} %, PO/PC {100 * kept['PO/PC']:.1f} %",
             kept["tank"] >= 0.9 and kept["PO/PC"] >= 0.9,
             criterion='both ≥ 90 %'),
        _row("Inertia scaling η = 0.65 under passivation: apparent inertia over η M_L (the "
             "fit's r²)", "≈ 1 un-passivated; the tank keeps most of it (a lighter feel needs "
             "energy, which it rations); lost with PO/PC (the hand feels its dampers)",
             ", ".join(f"{k} {ratio[k]:.2f} (r² {fits[k]['r2']:.2f})" for k in fits),
             abs(ratio["un-passivated"] - 1) < 0.1 and 0.7 < ratio["tank"] < 1.1
             and fits["PO/PC"]["r2"] < 0.5,
             criterion='un-passivated within 10 % of 1; tank in (0.7, 1.1); PO/PC r² < 0.5'),
        _row(f"Where PO/PC falls short: the {K:g} N m/rad hand pressing the wall (energy "
             "received beyond the start)", "PO/PC > 0 (its bounded dampers cannot pay a "
             "creeping hold); tank ≤ 0",
             f"PO/PC {press['PO/PC']:+.3g} J, tank {press['tank']:+.3g} J (un-passivated "
             f"{press['un-passivated']:+.3g} J)",
             press["PO/PC"] > 0 and press["tank"] <= 1e-9,
             criterion='PO/PC > 0; tank ≤ 1e-9 J'),
        _row("Chattering: RMS change of the device torque per tick, contact task (default "
             f"hand) and the {K:g} N m/rad hand", "PO/PC rougher than the tank",
             f"contact: tank {rough['tank']:.2e}, PO/PC {rough['PO/PC']:.2e} N m; stiff: tank "
             f"{tank['torque_roughness_N_m']:.2e}, PO/PC {popc['torque_roughness_N_m']:.2e} "
             "N m", rough["PO/PC"] > rough["tank"]
             and popc["torque_roughness_N_m"] > tank["torque_roughness_N_m"],
             criterion='PO/PC > tank in both'),
    ]


def claims_markdown(claims: dict) -> str:
    """The claims table of a ``claims.json`` as Markdown (the README's, from one run)."""
    def cell(x) -> str:
        return str(x).replace("|", "\\|").replace("\n", " ")

    lines = ["| claim | expected | holds when | measured | holds |", "|---|---|---|---|---|"]
    for r in claims["claims"]:
        lines.append("| " + " | ".join(cell(r[k]) for k in ("claim", "expected", "criterion",
                                                             "measured"))
                     + f" | {'yes' if r['holds'] else '**no**'} |")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------ index page



def provenance() -> dict:
    """What produced a run (:func:`vtc_drake.provenance.provenance`)."""
    from vtc_drake.provenance import provenance as _p

    return _p()


def index_html(title: str, rows, sections, diagrams, reports, wall: float, quick: bool,
               prov: dict | None = None) -> str:
    """The index page (``templates/index.html.j2``, autoescaped): the verdicts of the formal
    analyses (``reports``: label -> (path, sentences)), the claims table (``rows``,
    :func:`claims_table`), each experiment's section (its figures, replays and JSON), the Drake
    diagrams' pictures (``diagrams``: label -> path) and what made the run (``prov``)."""
    prov = prov or {}
    made = (f"commit {prov.get('commit') or 'unknown (not a git checkout)'}"
            + (" with uncommitted changes" if prov.get("uncommitted_changes") else "")
            + f"; {prov.get('versions', '')}; {prov.get('date_utc', '')}")
    return render(Path(__file__).parent / "templates", "index.html.j2",
        title=title, rows=rows, sections=sections, diagrams=diagrams, reports=reports,
        wall=wall, quick=quick, made=made)


# ------------------------------------------------------------------------------ the run


#: the formal analyses reproduce runs (the contact task with both couplings, the shaking, the
#: elbow contact)
NUM_ANALYSES = 4


#: the study ``reproduce(full=True)`` adds (a sweep on Dask; minutes, not in the default run):
#: (name, title) of :data:`vtc_drake.studies.paper.STUDIES`
FULL_STUDY = (paper.stability_map.NAME, paper.stability_map.TITLE)


def num_steps(full: bool = False) -> int:
    """How many steps :func:`reproduce` reports through ``on_step``: each experiment, the
    recordings and diagrams, each analysis, (with ``full`` the study), the index."""
    return len(EXPERIMENTS) + 1 + NUM_ANALYSES + int(full) + 1


def _record_and_draw(results: dict, out: Path, say) -> tuple[list[dict], dict[str, str]]:
    """A meshcat replay of each run (once per distinct scenario) and a picture of each
    experiment's diagram: (the experiments' index sections, label -> diagram picture)."""
    from vtc_drake.output.visualization import start_meshcat

    meshcat = start_meshcat()
    recorded: dict[str, str] = {}  # scenario key -> relative path (runs shared by experiments)
    diagrams: dict[str, str] = {}
    sections = []
    for name, res in results.items():
        recs = {}
        for k, (label, r) in enumerate(res["runs"].items()):
            key = ex.scenario_key(r.scenario)
            if key not in recorded:
                rel = f"recordings/{name}_{k}.html"
                ex.record_recording(r, out / rel, meshcat)
                recorded[key] = rel
                say(f"{name}: recorded '{label}' -> {rel}")
            recs[label] = recorded[key]
        first = next(iter(res["runs"].values())).scenario
        if name != "error_vs_torque":
            rel = f"diagrams/{name}.svg"
            atomic_write_text(out / rel, diagram_svg(first))
            diagrams[f"{EXPERIMENTS[name]}: {first.name} ({first.coupling.kind})"] = rel
            say(f"{name}: diagram -> {rel}")
        sections.append({
            "name": name, "title": EXPERIMENTS[name], "recordings": recs,
            "json": str(Path(res["json"]).relative_to(out)),
            "figures": [f"{name}/{f}" for f in res["figures"] if f.endswith(".svg")],
        })
    meshcat.Delete()
    meshcat.DeleteRecording()
    return sections, diagrams


def _analyses(results: dict, out: Path, quick: bool, say, step) -> dict:
    """The formal analyses (:data:`NUM_ANALYSES` steps): label -> (report path, verdicts)."""
    from analysis.report import analyze

    reports = {}
    contact = results["contact_task"]["runs"]
    todo = [(f"contact task, {label} coupling", k, r.scenario, k)
            for label, k, r in (("VC", "vc", contact["VC"]),
                                ("transparent", "transparent", contact["transparent"]))]
    shaking = next(iter(results["inertia_scaling"]["runs"].values())).scenario
    todo.append((f"inertia scaling (free space), transparent coupling, "
                 f"η = {shaking.coupling.eta:g}", "transparent", shaking, "inertia_scaling"))
    if "geometric_contact" in results:  # a contact on a link, not at the tip
        elbow = results["geometric_contact"]["runs"]["elbow-contact VC"].scenario
        todo.append(("elbow contact (SceneGraph objects), VC coupling", "vc", elbow,
                     "elbow_contact"))
    for label, kind, scen, sub in todo:
        say(f"analysis: {label}")
        rep = analyze(scen, out / "analysis" / sub, coupling=kind,
                      robust=not quick, boundary=not quick,
                      progress=lambda m, label=label: say(f"analysis: {label}: {m}"))
        reports[label] = (f"analysis/{sub}/report.html", rep.get("verdict_sentences", []))
        step()
    assert len(todo) <= NUM_ANALYSES
    for _ in range(NUM_ANALYSES - len(todo)):
        step()
    return reports


def _full_study(out: Path, quick: bool, say) -> dict:
    """The study of :data:`FULL_STUDY` (a sweep on a Dask LocalCluster): its index section."""
    name, title = FULL_STUDY
    say(f"{name}: the sweep")
    study = load_experiment(name).run(out / name, quick=quick)
    m = study["measured"]
    say(f"{name}: {m['cases']} cases, simulated and linear verdicts agree on {m['agree']} "
        f"of {m['compared']}")
    return {
        "name": name, "title": title, "recordings": {},
        "json": str(Path(study["json"]).relative_to(out)),
        "figures": [f"{name}/{f}" for f in study["figures"] if f.endswith(".svg")],
        "pages": [f"{name}/{p}" for p in study["pages"]],
        "note": (f"Over the hand's impedance, {m['cases']} cases: the simulated and the "
                 f"linear verdict agree on {m['agree']} of {m['compared']}"
                 + (f" (they differ at {len(m['disagree'])}: see the JSON)"
                    if m["disagree"] else "")
                 + (f"; over the coupling's gains, {m['gains']['cases']} cases: they agree "
                    f"on {m['gains']['agree']} of {m['gains']['compared']}"
                    if "gains" in m else "")),
    }


def reproduce(out_dir, *, quick: bool = False, full: bool = False,
              progress: Callable[[str], Any] | None = print,
              on_step: Callable[[], Any] | None = None) -> Path:
    """Run every experiment and write ``out_dir/index.html`` (returned) and ``claims.json``.

    ``quick`` shortens every simulation (tests, first look). ``full`` adds the study of
    :data:`FULL_STUDY` (a sweep on a Dask LocalCluster). ``progress`` receives one line per
    step with the elapsed wall time (None: silent); ``on_step`` is called as each of the
    :func:`num_steps` steps ends (a progress bar's ``update``).
    """
    step = on_step or (lambda: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if progress is not None:
            progress(f"[{time.perf_counter() - t0:7.1f} s] {msg}")

    results = {}
    for name, experiment in paper.EXPERIMENTS.items():
        say(f"{name}: simulating and plotting")
        res = experiment.run(out / name, quick=quick)
        results[name] = res
        say(f"{name}: wrote {len(res['figures'])} figure files, {Path(res['json']).name}")
        step()
    sections, diagrams = _record_and_draw(results, out, say)
    step()
    reports = _analyses(results, out, quick, say, step)
    if full:
        sections.append(_full_study(out, quick, say))
        step()

    rows, numbers = claims_table({k: v["measured"] for k, v in results.items()})
    wall = time.perf_counter() - t0
    prov = provenance()
    claims = {"quick": quick, "full": full, "wall_time_s": wall, "provenance": prov, "claims": rows,
              "numbers": numbers, "experiments": {k: v["measured"] for k, v in results.items()}}
    ex.write_json(out / "claims.json", claims)
    index = out / "index.html"
    atomic_write_bytes(index, index_html(
        "Kim & Lee (WHC 2013), reproduced with Drake", rows, sections, diagrams, reports, wall,
        quick, prov).encode("utf-8"))
    # the file's name only: ``out_dir`` is where the run is written, not where it ends up
    say(f"wrote {index.name} ({sum(bool(r['holds']) for r in rows)}/{len(rows)} claims hold)")
    step()
    return index
