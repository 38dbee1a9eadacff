"""analyze(): report files, verdicts with their conditions, provenance, the exported models,
and the time budget."""

import json
import re

import numpy as np
import pytest

from analysis.report import analyze
from vtc_drake.scenarios import contact_task

#: what must never reach a page: an unformatted value
RAW = re.compile(r"\bNone\b|\bnan\b|\bNaN\b|\{'|np\.float|array\(")


def _text(html: str) -> str:
    return re.sub(r"<svg.*?</svg>", "", html, flags=re.S)


@pytest.mark.slow
def test_analyze_contact_task_writes_the_report_its_scenario_and_its_models(tmp_path):
    from pydrake.common.yaml import yaml_dump_typed

    from analysis import load_loop
    from vtc_drake.config import load_scenario

    s = contact_task("vc")
    d = analyze(s, tmp_path)
    html = (tmp_path / "report.html").read_text()
    data = json.loads((tmp_path / "report.json").read_text())
    assert data["verdicts"] == d["verdicts"]
    assert (html.index("What was analysed") < html.index("Verdicts") < html.index("Stability")
            < html.index("Passivity"))
    assert html.count("<svg") >= 5
    assert not RAW.search(_text(html)), RAW.search(_text(html))
    V = d["verdicts"]
    assert V["stable"]["status"] == "yes" and V["port_passive"]["status"] == "yes"
    assert V["colgate"]["status"] == "yes" and V["margins"]["status"] == "yes"
    assert d["consistency"] == []
    for v in V.values():  # each names the gains; the loop's verdicts the hold and the hand
        assert "K_vc = [0.14, 0.12]" in v["conditions"]
    for k in ("stable", "port_passive", "colgate", "margins"):
        assert "B_h = [0.02, 0.02]" in V[k]["conditions"] and "hand set-point" in V[k]["conditions"]
    # the inputs table names the gains, the period, the device damping, the hand and the wall
    rows = dict(d["inputs"])
    assert rows["K_vc (N m/rad)"] == "[0.14, 0.12]" and rows["servo period T (s)"] == "0.001"
    assert "walls[0]" in rows and rows["hand damping B_h (N m s/rad)"] == "[0.02, 0.02]"
    # the scenario as analysed, the provenance, the linear model
    assert yaml_dump_typed(load_scenario(tmp_path / "scenario.yaml")) == yaml_dump_typed(s)
    assert d["provenance"]["date_utc"] and d["provenance"]["versions"]
    m = load_loop(tmp_path)
    rho = max(abs(np.linalg.eigvals(np.asarray(m["analysed"]["closed_loop"].A))))
    assert abs(rho - d["stability"]["spectral_radius"]) < 1e-9
    assert set(m) == {"analysed", "hold_1", "hold_2", "hold_3"}  # free space, three holds
    # the Z-width marks: the coupling's colour is Colgate's verdict, the wall's its own cell
    zw = d["zwidth"]
    assert {mk["status"] for mk in zw["marks"] if mk["kind"] == "coupling"} == {"yes"}
    wall = [mk for mk in zw["marks"] if mk["kind"] != "coupling"][0]
    assert wall["stable"] and abs(wall["spectral_radius"] - d["stability"]["spectral_radius"]) < 1e-9
    assert "textbook" in html and "reference" in html
    assert not list(tmp_path.glob("*.tmp"))
    # the stiffness budget opens the page; each limit is refined inside the search, each
    # passive one certified, and the simulation confirms the stable limit of K_vc to 1 %
    b = d["stiffness_budget"]
    assert d["headline"] == b["sentence"]
    assert html.index("Stiffness budget.") < html.index("What was analysed")
    got = {(r["gain"], r["criterion"]): r for r in b["rows"]}
    assert set(got) == {(g, c) for g in ("K_vc", "B_vc") for c in ("stable", "passive")}
    for r in got.values():
        assert r["nominal_holds"] and r["largest"] is not None and 1.0 < r["largest"] < r["hi"]
    for g in ("K_vc", "B_vc"):  # passivity is the stricter: its limit inside the stable one
        assert got[(g, "passive")]["largest"] < got[(g, "stable")]["largest"]
        assert got[(g, "passive")]["certificate"]["verified"]
    truth = got[("K_vc", "stable")]["ground_truth"]
    assert [t["loop"] for t in truth] == ["smooth", "smooth"]  # nothing set aside
    assert truth[0]["rate"] < 0 < truth[1]["rate"] or truth[1]["diverged"]
    assert "limit confirmed to 1 %" in b["sentence"]
    assert "Colgate" in " ".join(c["name"] for c in b["closed_forms"])


@pytest.mark.slow
def test_transparent_reports_non_passive_every_stable_interval_and_the_damping_boundary(tmp_path):
    d = analyze(contact_task("vc"), tmp_path, coupling="transparent", robust=False,
                stiffness_budget=False)
    assert d["coupling"] == "transparent"
    V = d["verdicts"]
    assert V["port_passive"]["status"] == "no" and d["consistency"] == []
    assert "frozen" in V["colgate"]["conditions"]  # Colgate's model is not the loop that runs
    holds = d["hand_stiffness"]["holds"]
    free = [h for h in holds if not h["in_contact"]]
    contact = [h for h in holds if h["in_contact"]]
    assert len(free) == 1 and len(contact) == 3
    assert len(free[0]["stable"]) == 1 and 0.15 < free[0]["stable"][0][1] < 0.4
    assert all(len(h["stable"]) == 2 for h in contact)  # stable again above a band
    # the free-space region: a refined b* past which no K_h is stable, stated in the verdict
    reg = free[0]["region"]
    bstar = [c["B"] for c in reg["crossings_some_K"] if c["becomes"] == "unstable"]
    assert len(bstar) == 1 and 0.03 < bstar[0] < 0.06
    assert f"{bstar[0]:.4g}" in V["hand_region"]["conditions"]
    assert "walls[0] on joint 0" in contact[0]["hold"]  # named from the equilibrium's contact
    html = (tmp_path / "report.html").read_text()
    assert "diamond marks the scenario" in html  # the scenario's hand and b* on the maps
    maps = d["hand_stiffness_maps"]
    assert len(maps) == 2 and {m["in_contact"] for m in maps} == {False, True}
    assert maps[0]["nominal"] == {"K": 0.1, "B": 0.02} and maps[0]["b_star"] == bstar
    assert not RAW.search(_text(html))


@pytest.mark.slow
def test_an_unstable_hold_gets_no_margins_and_no_passivity_claim(tmp_path):
    """K_h = 2.5 is inside the contact hold's unstable band (1.40-3.99 N m/rad): stability
    first, the margins not applicable, and nothing printed that would contradict it."""
    s = contact_task("transparent")
    s.human.stiffness = [2.5, 2.5]
    d = analyze(s.validate(), tmp_path, robust=False, boundary=False)
    V = d["verdicts"]
    assert V["stable"]["status"] == "no"
    assert V["margins"]["status"] == "not applicable" and "unstable" in V["margins"]["because"]
    assert V["port_passive"]["status"] != "yes" and d["consistency"] == []
    html = (tmp_path / "report.html").read_text()
    assert "gain margin</th>" not in html  # no margins table for an unstable loop
    assert not RAW.search(_text(html))
