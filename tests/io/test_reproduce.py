"""Tests of the paper-reproduction layer: the experiments registered in
:mod:`vtc_drake.studies.paper`, their ``diagrams/`` scripts, reproduce() and its index page.

Every experiment runs in ``quick`` mode (shortened simulations). Simulations are cached per process
in :mod:`vtc_drake.studies.experiments`, so the scripts sharing a run (figs 3 and 4) simulate it
once. The paper is reproduced once per session, by the wheel of ``tests/io/test_install.py``
installed in a fresh venv (``vtc reproduce --quick --full``, in its own process, from a folder
outside the checkout): the ``reproduced`` tests read that run's folder, and are slow.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from conftest import FIND_NODE_JS, SCENE_HELPERS_JS, launch_chromium
from test_install import installed_run

from vtc_drake.loop.simulate import simulate
from vtc_drake.studies import experiments as ex
from vtc_drake.studies import paper
from vtc_drake.studies.reproduce import EXPERIMENTS

#: the transparent coupling's old short name, which no key or label uses
PD = re.compile(r"\bPD\b")
PD_KEY = re.compile(r"(^|_)pd(_|$)", re.IGNORECASE)

K_VC = 0.14  # paper, joint 1 (our joint 0)


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    """``vtc reproduce --quick --full --out DIR`` by the installed wheel
    (:func:`test_install.installed_run`, once per session): (DIR, the index page it printed,
    its progress lines). Its stdout is the progress lines, then ``wrote INDEX`` and ``open
    URI``."""
    run = installed_run(tmp_path_factory)
    *lines, wrote, opened = run.stdout.splitlines()
    assert wrote.startswith("wrote ") and opened.startswith("open "), run.stdout[-2000:]
    return run.out, Path(wrote.removeprefix("wrote ")), lines


@pytest.mark.slow
def test_reproduce_progress_names_no_temporary_folder(reproduced):
    """Its progress lines (the last one names the page) and the page it prints never point
    into the ``.vtc-tmp-…`` folder the run is written in before it is swapped into place."""
    out, index, lines = reproduced
    assert lines and not [ln for ln in lines if ".vtc-tmp" in ln]
    assert Path(index).is_file() and ".vtc-tmp" not in str(index)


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


@pytest.mark.parametrize("name", [*EXPERIMENTS, *paper.STUDIES])
def test_each_script_runs_from_the_command_line_help(name):
    import subprocess
    import sys

    path = Path(__file__).resolve().parents[2] / "diagrams" / f"{name}.py"
    res = subprocess.run([sys.executable, str(path), "--help"], capture_output=True, text=True,
                         timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    assert "--quick" in res.stdout and "--out" in res.stdout


# ------------------------------------------------------------------ physics of each experiment


# ------------------------------------------------------------------ determinism


def test_same_scenario_simulated_twice_gives_byte_identical_logs(tmp_path):
    s = ex.contact_scenario("transparent", quick=True).replace(duration=1.0)
    a = simulate(s).to_csv(tmp_path / "a.csv")
    b = simulate(s).to_csv(tmp_path / "b.csv")
    assert a.read_bytes() == b.read_bytes()
    assert len(a.read_bytes().splitlines()) == s.num_ticks + 2


# ------------------------------------------------------------------ reproduce and its index


@pytest.mark.slow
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
        assert "<svg" in d.read_text()[:2000] and "servo" in d.read_text()  # the fused one ran
    for kind in ("vc", "transparent"):
        assert (out / "analysis" / kind / "report.html").is_file()
        assert f"analysis/{kind}/report.html" in page
    assert "claims-table" in page
    assert all(line.startswith("[") and " s] " in line for line in lines)
    assert len(lines) >= len(EXPERIMENTS) + 4


@pytest.mark.slow
def test_full_adds_the_stability_map_whose_verdicts_agree_with_the_linear_analysis(reproduced):
    """The built-in study (quick: K_h 0.5, 2.5, 6 × B_h 0, 0.05 × both couplings): every case
    ran, the simulated and linear verdicts agree on each, the transparent coupling is
    unstable without hand damping at K_h 0.5 and 2.5 (both verdicts), and VC nowhere."""
    out, index, _ = reproduced
    m = json.loads((out / "stability_map" / "stability_map.json").read_text())
    assert m["cases"] == 12 and m["failed"] == 0
    assert m["compared"] == 12 and m["agree"] == 12 and not m["disagree"]
    assert m["linear_unstable_by_coupling"] == {"TransparentCoupling": 2}
    assert m["simulated_unstable_by_coupling"] == {"TransparentCoupling": 2}
    page = index.read_text()
    assert "stability_map/sweep/figures/map_stable.svg" in page
    assert "stability_map/sweep/index.html" in page
    svg = (out / "stability_map" / "sweep" / "figures" / "map_stable.svg").read_text()
    assert "linear analysis: spectral radius 1 between cells" in svg
    # the coupling's gains (quick: K_vc 0.1, 100 × B_vc 0, 0.1): stable only at the soft,
    # undamped corner, by both verdicts (those the linear analysis could verify)
    g = m["gains"]
    assert g["cases"] == 4 and g["failed"] == 0 and g["agree"] == g["compared"] >= 3
    assert "stability_map/gains/figures/map_stable.svg" in page
    assert "stability_map/gains/index.html" in page
    assert json.loads((out / "claims.json").read_text())["full"] is True


@pytest.mark.slow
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
    assert all(row["criterion"] for row in c["claims"])  # each says what it is tested against


@pytest.mark.slow
def test_claims_and_index_record_what_made_them(reproduced):
    """The Drake version and the date, in claims.json and on the index page; the commit is
    unknown (the run is an installed wheel's, not a git checkout's) and the page says so. (A
    checkout's commit: ``test_a_checkouts_provenance_names_its_commit_on_the_index``.)"""
    import datetime
    from importlib.metadata import version

    out, index, _lines = reproduced
    prov = json.loads((out / "claims.json").read_text())["provenance"]
    assert prov["commit"] is None and prov["uncommitted_changes"] is None
    assert prov["drake"] == version("drake")
    when = datetime.datetime.fromisoformat(prov["date_utc"])
    assert abs((datetime.datetime.now(datetime.timezone.utc) - when).total_seconds()) < 3600
    page = index.read_text()
    assert f"drake {version('drake')}" in page and prov["date_utc"] in page
    assert "commit unknown (not a git checkout)" in page


def test_a_checkouts_provenance_names_its_commit_on_the_index():
    """Run from this checkout, reproduce's provenance is its commit (and whether it had
    uncommitted changes), the Drake version and the date; the index page names them."""
    import datetime
    import subprocess
    from importlib.metadata import version

    from vtc_drake.studies.reproduce import index_html, provenance

    root = Path(__file__).resolve().parents[2]

    def head():
        return subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                              capture_output=True, text=True, check=False).stdout.strip()

    before = head()
    prov = provenance()
    heads = {before, head()}  # a commit may land in between (a shared working tree)
    if before:  # a git checkout (CI's clean clone is one)
        assert prov["commit"] in heads and isinstance(prov["uncommitted_changes"], bool)
    assert prov["drake"] == version("drake")
    when = datetime.datetime.fromisoformat(prov["date_utc"])
    assert abs((datetime.datetime.now(datetime.UTC) - when).total_seconds()) < 3600
    page = index_html("t", [], [], {}, {}, 1.0, True, prov)
    assert f"drake {version('drake')}" in page and prov["date_utc"] in page
    if before:
        assert f"commit {prov['commit']}" in page


@pytest.mark.slow
def test_the_index_and_every_figure_name_the_transparent_coupling_never_pd(reproduced):
    """What a user reads says "transparent", never "PD": the index (titles, claims, replays,
    analyses), the figures' texts (titles, legends, axes), the claims in claims.json, the
    progress lines; and no key of claims.json (its numbers, each experiment's measurements)."""
    out, index, lines = reproduced
    page = re.sub(r"<[^>]+>", " ", index.read_text())
    assert not PD.findall(page), [m.group(0) for m in re.finditer(r".{40}\bPD\b.{40}", page)]
    assert "transparent" in page
    svgs = sorted(out.rglob("*.svg"))
    assert len(svgs) >= 8
    for svg in svgs:
        texts = " ".join(re.findall(r"<text[^>]*>([^<]*)</text>", svg.read_text()))
        assert not PD.findall(texts), (svg.relative_to(out), texts[:300])
    claims = json.loads((out / "claims.json").read_text())
    for row in claims["claims"]:
        for key in ("claim", "expected", "criterion", "measured"):
            assert not PD.findall(row[key]), row
    assert not _pd_keys(claims)
    assert "transparent_error_per_torque" in claims["numbers"]
    assert not [x for x in lines if PD.search(x)]
    assert not [x for x in lines if ".vtc-tmp" in x]


def _pd_keys(x, where: str = "") -> list[str]:
    """The paths of the keys of a JSON tree that spell the transparent coupling "PD"/"pd"."""
    if isinstance(x, dict):
        return [p for k, v in x.items()
                for p in ([f"{where}/{k}"] if PD_KEY.search(k) or PD.search(k) else [])
                + _pd_keys(v, f"{where}/{k}")]
    if isinstance(x, list):
        return [p for i, v in enumerate(x) for p in _pd_keys(v, f"{where}/{i}")]
    return []


def test_the_runs_labels_and_the_measured_keys_say_transparent(outputs):
    """The code's own keys: each experiment's runs (their labels name the replays and the
    figures' series) and its measured numbers."""
    for name, (_out, res) in outputs.items():
        assert not [k for k in res["runs"] if PD.search(k) or PD_KEY.search(k)], name
        assert not _pd_keys(ex._jsonable(res["measured"])), name
    assert "transparent" in outputs["contact_task"][1]["runs"]


def test_docs_claims_json_has_no_pd_key():
    """The stored full run (the README's table) uses the same keys."""
    claims = json.loads((Path(__file__).resolve().parents[2] / "docs" / "claims.json")
                        .read_text())
    assert not _pd_keys(claims)


def test_the_experiments_are_registered_in_the_package_in_order():
    """reproduce runs the modules of :mod:`vtc_drake.studies.paper` (no file loaded by its
    path); each has the name it is registered under and a title, none saying "PD"."""
    from vtc_drake.studies.reproduce import FULL_STUDY, load_experiment

    assert list(EXPERIMENTS) == list(paper.EXPERIMENTS)
    for name, module in {**paper.EXPERIMENTS, **paper.STUDIES}.items():
        assert module.__name__ == f"vtc_drake.studies.paper.{name}"
        assert load_experiment(name) is module
        assert module.NAME == name and callable(module.run)
        assert not PD.search(module.TITLE)
    assert EXPERIMENTS == {k: m.TITLE for k, m in paper.EXPERIMENTS.items()}
    assert FULL_STUDY == ("stability_map", paper.STUDIES["stability_map"].TITLE)
    with pytest.raises(KeyError, match="no experiment 'nope'"):
        load_experiment("nope")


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


def test_the_diagram_pictures_show_the_diagram_that_ran():
    """The experiments simulate with ``simulate``'s default, the fast backend: the picture is
    of that diagram (the fused servo), not of the reference systems."""
    from vtc_drake.scenarios import contact_task
    from vtc_drake.loop.diagram import build_diagram
    from vtc_drake.studies.reproduce import diagram_svg

    s = contact_task("vc")
    svg = diagram_svg(s)
    ran = build_diagram(s, backend="fast")
    for system in ran.GetSystems():
        assert system.get_name() in svg, system.get_name()
    assert "VirtualProxy" not in svg  # the modular proxy did not run
