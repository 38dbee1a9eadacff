"""Tests of the paper-reproduction layer: the diagrams/ scripts, reproduce() and its index page.

Every script runs in ``quick`` mode (shortened simulations). Simulations are cached per process
in :mod:`vtc_drake.experiments`, so the scripts sharing a run (figs 3 and 4, the reproduce
index) simulate it once.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import FIND_NODE_JS, SCENE_HELPERS_JS, launch_chromium

from vtc_drake import experiments as ex
from vtc_drake.reproduce import EXPERIMENTS, load_experiment, reproduce
from vtc_drake.simulate import simulate

K_VC = 0.14  # paper, joint 1 (our joint 0)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """Each script's run(out, quick=True), once for the module."""
    root = tmp_path_factory.mktemp("diagrams")
    return {name: (root / name, load_experiment(name).run(root / name, quick=True))
            for name in EXPERIMENTS}


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory, outputs):
    out = tmp_path_factory.mktemp("reproduce")
    lines: list[str] = []
    index = reproduce(out, quick=True, progress=lines.append)
    return out, index, lines


def _measured(outputs, name):
    out, res = outputs[name]
    return json.loads((out / f"{name}.json").read_text())


# ------------------------------------------------------------------ every script


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_each_script_writes_svg_and_png_figures_and_its_json(outputs, name):
    out, res = outputs[name]
    assert res["figures"], name
    svgs = [f for f in res["figures"] if f.endswith(".svg")]
    assert svgs and len(res["figures"]) == 2 * len(svgs)
    for f in res["figures"]:
        p = out / f
        assert p.is_file() and p.stat().st_size > 5_000, p
    for f in svgs:
        assert (out / f).read_text()[:200].lstrip().startswith("<svg")
    data = json.loads(Path(res["json"]).read_text())
    assert data == json.loads(json.dumps(ex._jsonable(res["measured"])))
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_each_script_runs_from_the_command_line_help(name):
    import subprocess
    import sys

    path = Path(__file__).resolve().parents[1] / "diagrams" / f"{name}.py"
    res = subprocess.run([sys.executable, str(path), "--help"], capture_output=True, text=True,
                         timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    assert "--quick" in res.stdout and "--out" in res.stdout


# ------------------------------------------------------------------ physics of each experiment


def test_vc_steady_error_per_contact_torque_is_one_over_K_vc(outputs):
    m = _measured(outputs, "contact_task")
    assert set(m) >= {"vc_slope", "pd_slope", "holds", "pd_max_abs_error_estimated_force",
                      "pd_max_abs_error_true_force"}
    assert m["vc_slope"] == pytest.approx(1.0 / K_VC, rel=0.05)
    assert len(m["holds"]["VC"]) >= 2


def test_pd_steady_error_is_much_smaller_than_vc_at_any_contact_torque(outputs):
    m = _measured(outputs, "contact_task")
    assert abs(m["pd_slope"]) < 0.05 * m["vc_slope"]
    for h in m["holds"]["PD"]:
        assert h["torque"] > 0.05 and abs(h["error"]) < 0.05


def test_pd_transient_error_is_smaller_with_the_true_human_torque(outputs):
    m = _measured(outputs, "contact_task")
    assert m["pd_max_abs_error_true_force"] < m["pd_max_abs_error_estimated_force"]


def test_error_vs_torque_scatter_follows_one_over_K_vc_for_vc_only(outputs):
    m = _measured(outputs, "error_vs_torque")
    assert m["expected_vc_slope"] == pytest.approx(1.0 / K_VC)
    assert m["vc_slope_all_samples"] == pytest.approx(1.0 / K_VC, rel=0.1)
    assert abs(m["pd_slope_all_samples"]) < 0.1 * m["vc_slope_all_samples"]
    assert m["vc_samples"] > 500 and m["pd_samples"] > 500


def test_inertia_scaling_apparent_inertia_is_eta_times_M_L(outputs):
    m = _measured(outputs, "inertia_scaling")
    a = m["apparent_inertia"]
    assert a["0.65"] < a["1"] < a["1.5"]
    for eta in ("0.65", "1", "1.5"):
        assert m["ratio_to_expected"][eta] == pytest.approx(1.0, abs=0.15), eta
        assert m["fits"][eta]["r2"] > 0.8
    assert m["inertia_ratio_065_to_1"] == pytest.approx(0.65, abs=0.08)


def test_observer_winds_up_without_antiwindup_and_proxy_sinks_into_the_wall(outputs):
    m = _measured(outputs, "saturation")
    wo, w = m["without"], m["with"]
    assert wo["peak_estimate"] > 10 * w["peak_estimate"]
    assert w["peak_estimate"] < 1.5 * w["peak_true_human_torque"]
    assert wo["max_penetration"] > 3 * w["max_penetration"]
    assert wo["max_abs_error_after_saturation"] > w["max_abs_error_after_saturation"]
    assert w["saturated_fraction"] > 0.1  # the experiment does saturate the motor


def test_pd_steady_contact_error_stays_small_with_a_wrong_inertia_estimate(outputs):
    m = _measured(outputs, "beyond_paper")
    for scale in ("0.7", "1", "1.3"):
        assert abs(m["pd_slope"][scale]) < 0.05 * m["vc_slope"], scale


# ------------------------------------------------------------------ determinism


def test_same_scenario_simulated_twice_gives_byte_identical_logs(tmp_path):
    s = ex.contact_scenario("pd", quick=True).replace(duration=1.0)
    a = simulate(s).to_csv(tmp_path / "a.csv")
    b = simulate(s).to_csv(tmp_path / "b.csv")
    assert a.read_bytes() == b.read_bytes()
    assert len(a.read_bytes().splitlines()) == s.num_ticks + 2


# ------------------------------------------------------------------ reproduce and its index


def test_reproduce_writes_index_linking_every_figure_recording_diagram_and_report(reproduced):
    out, index, lines = reproduced
    assert index == out / "index.html"
    page = index.read_text()
    for name in EXPERIMENTS:
        for f in (out / name).glob("*.svg"):
            assert f"{name}/{f.name}" in page
    recordings = sorted((out / "recordings").glob("*.html"))
    assert len(recordings) >= 8
    for rec in recordings:
        assert f"recordings/{rec.name}" in page
        assert rec.stat().st_size > 500_000
    diagrams = sorted((out / "diagrams").glob("*.svg"))
    assert len(diagrams) >= 4
    for d in diagrams:
        assert f"diagrams/{d.name}" in page
        assert "<svg" in d.read_text()[:2000] and "coupling" in d.read_text()
    for kind in ("vc", "pd"):
        assert (out / "analysis" / kind / "report.html").is_file()
        assert f"analysis/{kind}/report.html" in page
    assert "claims-table" in page
    assert all(line.startswith("[") and " s] " in line for line in lines)
    assert len(lines) >= len(EXPERIMENTS) + 4


def test_claims_json_holds_the_measured_numbers_and_wall_time(reproduced):
    out, _index, _lines = reproduced
    c = json.loads((out / "claims.json").read_text())
    assert c["quick"] is True and c["wall_time_s"] > 0
    n = c["numbers"]
    assert n["vc_error_per_torque_expected"] == pytest.approx(1 / K_VC)
    assert n["vc_error_per_torque"] == pytest.approx(1 / K_VC, rel=0.05)
    assert n["peak_estimate_without_antiwindup"] > n["peak_estimate_with_antiwindup"]
    assert n["inertia_ratio_065_to_1"] < 1.0
    assert len(c["claims"]) >= 8
    assert all(row["holds"] for row in c["claims"]), [r for r in c["claims"] if not r["holds"]]


# ------------------------------------------------------------------ browser


@pytest.mark.slow
def test_index_page_shows_loaded_figures_and_the_claims_table_in_chromium(reproduced):
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    out, index, _ = reproduced
    with sync_api.sync_playwright() as pw:
        browser = launch_chromium(pw)
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 900})
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(index.resolve().as_uri())
            page.wait_for_load_state("load")
            imgs = page.evaluate("""() => Array.from(document.images).map(i => ({
                src: i.getAttribute('src'), complete: i.complete,
                w: i.naturalWidth, h: i.naturalHeight}))""")
            rows = page.evaluate(
                "() => document.querySelectorAll('#claims-table tbody tr').length")
            links = page.evaluate(
                "() => Array.from(document.querySelectorAll('a.recording')).length")
        finally:
            browser.close()
    assert errors == []
    figs = [i for i in imgs if "/fig" in i["src"] or i["src"].startswith("beyond")]
    assert len(figs) >= 7
    assert any(i["src"].startswith("diagrams/") for i in imgs)
    for i in imgs:
        assert i["complete"] and i["w"] > 100 and i["h"] > 100, i
    assert rows >= 8
    assert links >= 8


@pytest.mark.slow
def test_saved_recording_holds_device_and_proxy_arms_in_chromium(reproduced):
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    out, _index, _ = reproduced
    rec = sorted((out / "recordings").glob("contact_task_*.html"))[0]
    with sync_api.sync_playwright() as pw:
        browser = launch_chromium(pw)
        try:
            page = browser.new_page(viewport={"width": 1000, "height": 700})
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(rec.resolve().as_uri())
            page.wait_for_function(
                "() => window.viewer && viewer.animator && viewer.animator.actions.length > 0",
                timeout=30_000)
            result = page.evaluate(
                "(findSrc) => {" + SCENE_HELPERS_JS + """
                  viewer.animator.pause();
                  viewer.animator.seek(0.0);
                  const a = worldX(["vtc", "proxy", "link1"]);
                  viewer.animator.seek(1.5);  // pressing into the wall
                  const b = worldX(["vtc", "proxy", "link1"]);
                  return {
                    top: Object.keys(find(["vtc"]).children),
                    deviceMeshes: meshes(find(["vtc", "device"])),
                    proxyMeshes: meshes(find(["vtc", "proxy"])),
                    duration: viewer.animator.duration,
                    moved: Math.hypot(b[0] - a[0], b[1] - a[1], b[2] - a[2]),
                  };
                }""", FIND_NODE_JS)
        finally:
            browser.close()
    assert errors == []
    assert {"device", "proxy", "walls"} <= set(result["top"])
    assert result["deviceMeshes"] == 4  # two links x (box + joint cylinder)
    assert result["proxyMeshes"] >= 4
    assert result["duration"] > 2.0
    assert result["moved"] > 0.05
