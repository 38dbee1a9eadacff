"""Sweeps end to end: on a Dask LocalCluster of 2 workers the table is the serial run's; a
worker killed mid-sweep loses and duplicates no case; an interrupted sweep resumes with only
the missing cases; the folder holds one sweep; the command line's bad input is a clear error
with nothing written; the figures and the page are written. What the figures show, on
synthetic tables: the maps' and lines' axes are the grid's values and nothing else, a verdict
over the draws is counted (bars of true, false, empty), a histogram's ticks are legible."""

import json
import os
import signal
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from vtc_drake.cli import main
from vtc_drake.scenarios import get_scenario
from vtc_drake.studies.sweep import cases, make_spec, read_results, resolve_metrics, run_sweep

#: the sweeps that simulate (the figures' tests below draw synthetic tables: not slow)
slow = pytest.mark.slow

#: the columns that differ between runs of the same case (when and where it ran)
RUN_COLUMNS = ["wall_time", "worker"]


def _spec(grid=("human.stiffness=[0.5, 2.5]",), random=(), samples=0, duration=2.0,
          metrics=("simulation",)):
    s = get_scenario("contact-hold")
    return make_spec(s, grid=list(grid), random=list(random), samples=samples, seed=3,
                     metrics=list(metrics), duration=duration)


def _same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(a.drop(columns=RUN_COLUMNS).reset_index(drop=True),
                                  b.drop(columns=RUN_COLUMNS).reset_index(drop=True))


@pytest.fixture(scope="module")
def client():
    from distributed import Client

    from vtc_drake.studies.sweep import local_cluster

    cluster = local_cluster(2)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def mc_spec():
    return _spec(grid=("human.stiffness=[0.5, 2.5]", "coupling=[!VirtualCoupling {}, "
                       "!TransparentCoupling {}]"),
                 random=("device.arm.masses*=normal(1, 0.05)",), samples=2)


@pytest.fixture(scope="module")
def serial_table(tmp_path_factory, mc_spec):
    out = tmp_path_factory.mktemp("serial")
    s = run_sweep(mc_spec, out, serial=True, figures=False)
    assert s.status == "complete" and s.computed == 8 and s.failed == 0
    return s.table


@slow
def test_grid_and_monte_carlo_on_two_workers_give_the_serial_table(client, mc_spec,
                                                                   serial_table, tmp_path):
    s = run_sweep(mc_spec, tmp_path / "dask", client=client, batch_size=1, figures=False)
    assert s.status == "complete" and s.computed == 8 and len(s.table) == 8
    _same(s.table, serial_table)
    assert s.table["worker"].nunique() == 2  # both workers ran cases
    # the table on disk is the one returned, one row per case
    disk = pd.read_parquet(tmp_path / "dask" / "results.parquet")
    _same(disk, s.table)
    assert list(disk["case"]) == list(range(8))


@slow
def test_a_worker_killed_mid_sweep_loses_and_duplicates_no_case(client, mc_spec,
                                                                serial_table, tmp_path):
    killed = []

    def kill_one(rows):
        if not killed:  # after the first batch: SIGKILL a worker that is running a case
            pids = client.run(os.getpid)
            addr, pid = sorted(pids.items())[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    s = run_sweep(mc_spec, tmp_path / "killed", client=client, batch_size=1, figures=False,
                  on_batch=kill_one)
    assert killed and s.status == "complete"
    assert len(s.table) == 8 and s.table["case"].is_unique and s.failed == 0
    _same(s.table, serial_table)
    client.wait_for_workers(2, timeout=60)  # the nanny restarted it


@slow
def test_an_interrupted_sweep_resumes_with_only_the_missing_cases(mc_spec, serial_table,
                                                                  tmp_path):
    out = tmp_path / "resume"
    seen = []

    def stop_after_three(rows):
        seen.extend(rows)
        if len(seen) == 3:
            raise KeyboardInterrupt

    first = run_sweep(mc_spec, out, serial=True, figures=False, on_batch=stop_after_three)
    assert first.status == "interrupted" and len(first.table) == 3
    m = json.loads((out / "sweep.json").read_text())
    assert m["status"] == "interrupted" and m["rows"] == 3
    again = run_sweep(mc_spec, out, serial=True, figures=False)
    assert again.status == "complete" and again.skipped == 3 and again.computed == 5
    _same(again.table, serial_table)
    third = run_sweep(mc_spec, out, serial=True, figures=False)
    assert third.computed == 0 and third.skipped == 8
    m = json.loads((out / "sweep.json").read_text())
    assert [h["status"] for h in m["history"]] == ["interrupted", "complete"]
    assert [h["computed"] for h in m["history"]] == [3, 5]
    assert not (out / "parts").exists()
    assert not [p for p in out.iterdir() if ".vtc-tmp-" in p.name]


@slow
def test_a_folder_holds_one_sweep(tmp_path):
    out = tmp_path / "one"
    run_sweep(_spec(duration=0.5), out, serial=True, figures=False)
    from vtc_drake.errors import ConfigError

    with pytest.raises(ConfigError, match="holds another sweep \\(it differs in: grid"):
        run_sweep(_spec(grid=("human.stiffness=[0.5, 3.0]",), duration=0.5), out, serial=True)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not empty and holds no sweep"):
        run_sweep(_spec(duration=0.5), tmp_path / "other", serial=True)


@slow
@pytest.mark.parametrize("args, match", [
    (["--grid", "coupling.nope=0:1:3"], "no field 'nope'"),
    (["--grid", "human.stiffness=1:0:0"], "number of values '0'"),
    (["--grid", "human.stiffness=-2:1:4"], "is not valid"),
    (["--random", "device.arm.masses=normal(1, -1)", "--samples", "3"], "std=-1 must be > 0"),
    (["--random", "device.arm.masses=normal(1, 0.1)"], "needs --samples"),
    ([], "needs at least one --grid"),
    (["--grid", "human.stiffness=[1.0]", "--metrics", "speed"], "not a metric"),
    (["--grid", "human.stiffness=[1.0]", "--workers", "0"], "--workers=0"),
])
def test_bad_sweeps_are_clear_errors_and_write_nothing(tmp_path, capsys, args, match):
    out = tmp_path / "never"
    rc = main(["sweep", "contact-hold", *args, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and match in err and "Traceback" not in err
    assert not out.exists()


@slow
def test_cli_sweep_writes_the_table_the_maps_and_the_page(tmp_path, capsys):
    out = tmp_path / "map"
    rc = main(["sweep", "contact-hold", "--coupling", "transparent",
               "--grid", "human.stiffness=[0.5, 2.5]", "--grid", "human.damping=[0.01, 0.03]",
               "--metrics", "stability,linear", "--duration", "3", "--workers", "2",
               "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "4 cases run now, 0 already in the table" in text and "Dask dashboard: http" in text
    df = read_results(out)
    assert len(df) == 4 and (df["status"] == "ok").all()
    # K_h = 2.5 is unstable at this hold for both dampings, by both verdicts
    assert list(df["linear_stable"]) == [True, True, False, False]
    svg = (out / "figures" / "map_stable.svg").read_text()
    assert "linear analysis: spectral radius 1 between cells" in svg
    axes = _axis_labels(out / "figures" / "map_stable.svg")
    assert axes["human.stiffness [N m/rad]"] == [["0.5", "2.5"]]
    assert axes["human.damping [N m s/rad]"] == [["0.01", "0.03"]]
    page = (out / "index.html").read_text()
    assert "figures/map_stable.svg" in page and "agree on" in page
    rc = main(["sweep", "contact-hold", "--coupling", "transparent",
               "--grid", "human.stiffness=[0.5, 2.5]", "--grid", "human.damping=[0.01, 0.03]",
               "--metrics", "stability,linear", "--duration", "3", "--serial",
               "--out", str(out)])
    assert rc == 0 and "0 cases run now, 4 already in the table" in capsys.readouterr().out


@slow
def test_monte_carlo_histograms(tmp_path):
    spec = _spec(grid=(), random=("device.arm.masses*=normal(1, 0.1)",), samples=6,
                 duration=0.5, metrics=("stability", "error", "torque"))
    s = run_sweep(spec, tmp_path / "mc", serial=True)
    assert s.status == "complete" and len(s.table) == 6
    assert "figures/hist_max_error.svg" in s.figures
    # 0.5 s has no 1 s hold to judge: every draw's verdict is empty, counted as such
    assert s.table["stable"].isna().all()
    assert _bars(tmp_path / "mc" / "figures" / "hist_stable.svg") == {
        ("stable", "all draws"): 0, ("not stable", "all draws"): 0,
        ("not judged", "all draws"): 6}
    m0 = get_scenario("contact-hold").device.arm.masses[0]
    m = s.table["device.arm.masses[0]"].to_numpy() / m0
    assert np.all(m > 0.5) and np.all(m < 1.5) and len(set(m)) == 6


@slow
def test_ctrl_c_stops_the_command_saying_so_and_the_same_command_resumes(tmp_path):
    import subprocess
    import sys
    import time

    out = tmp_path / "ctrlc"
    cmd = [sys.executable, "-m", "vtc_drake.cli", "sweep", "contact-hold",
           "--grid", "human.stiffness=0.5:3:8", "--duration", "2", "--workers", "2",
           "--batch-size", "1", "--out", str(out), "--no-figures"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:
        if (out / "parts").is_dir() and any((out / "parts").glob("*.parquet")):
            break
        time.sleep(0.05)
    assert p.poll() is None, p.communicate()
    p.send_signal(signal.SIGINT)
    so, se = p.communicate(timeout=120)
    assert p.returncode == 130, (so, se)
    assert "interrupted (Ctrl-C)" in se and "run the same command again to resume" in se
    assert "Traceback" not in se
    done = read_results(out)
    assert 1 <= len(done) < 8 and done["case"].is_unique
    assert json.loads((out / "sweep.json").read_text())["status"] == "interrupted"
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"{8 - len(done)} cases run now, {len(done)} already in the table" in res.stdout
    full = read_results(out)
    assert list(full["case"]) == list(range(8)) and (full["status"] == "ok").all()


@slow
def test_resuming_rows_made_by_other_code_says_so(tmp_path):
    out = tmp_path / "old"
    spec = _spec(grid=("human.stiffness=[0.5, 1.0]",), duration=0.5)
    seen = []

    def stop_after_one(rows):
        seen.extend(rows)
        raise KeyboardInterrupt

    run_sweep(spec, out, serial=True, figures=False, on_batch=stop_after_one)
    m = json.loads((out / "sweep.json").read_text())
    m["provenance"]["commit"] = "0123abc"  # as if an older checkout had made the first row
    (out / "sweep.json").write_text(json.dumps(m))
    said = []
    s = run_sweep(spec, out, serial=True, figures=False, say=said.append)
    assert s.status == "complete" and s.skipped == 1 and s.computed == 1
    assert any("made by other code (commit 0123abc ->" in x for x in said), said


@slow
def test_a_running_scheduler_by_its_address(client, tmp_path, capsys):
    """--scheduler: the cases run on an existing cluster's workers (here the fixture's, by its
    scheduler's address), which stays up afterwards; an address with no scheduler is a clear
    error."""
    spec = _spec(grid=("human.stiffness=[0.5, 1.0, 1.5]",), duration=0.5)
    said = []
    s = run_sweep(spec, tmp_path / "remote", scheduler=client.scheduler.address,
                  figures=False, say=said.append)
    assert s.status == "complete" and s.computed == 3 and s.workers == 2
    assert any("connected to the Dask scheduler" in x for x in said)
    assert len(client.scheduler_info()["workers"]) == 2  # not shut down by the sweep
    rc = main(["sweep", "contact-hold", "--grid", "human.stiffness=[1.0]", "--scheduler",
               "tcp://127.0.0.1:9", "--out", str(tmp_path / "none")])
    err = capsys.readouterr().err
    assert rc == 2 and "--scheduler 'tcp://127.0.0.1:9': cannot connect" in err
    assert not (tmp_path / "none").exists()  # nothing written


# ---------------------------------------------------------------------------------------------
# what the figures show (synthetic tables: the rows a sweep would have, no simulation)


def _texts(g, role: str) -> list[str]:
    return [t.text for sub in g.iter() if role in sub.get("class", "").split()
            for t in sub.iter() if t.tag.endswith("text") and t.text]


def _axis_labels(svg) -> dict[str, list[list[str]]]:
    """The tick labels drawn on each axis of an SVG, by the axis's title (a list per panel)."""
    out: dict[str, list[list[str]]] = {}
    for g in ET.parse(svg).getroot().iter():
        title = _texts(g, "role-axis-title")
        if "role-axis" in g.get("class", "").split() and title:  # not a grid's lines alone
            out.setdefault(title[0], []).append(_texts(g, "role-axis-label"))
    return out


def _bars(svg) -> dict[tuple[str, str], int]:
    """A bar chart's bars, (category, group) -> count, from their ARIA labels."""
    out = {}
    for el in ET.parse(svg).getroot().iter():
        if el.get("aria-roledescription") == "bar":
            f = dict(kv.split(": ", 1) for kv in el.get("aria-label").split("; "))
            cat = next(v for k, v in f.items() if k not in ("cases", "series"))
            out[(cat, f["series"])] = int(f["cases"])
    return out


def _table(spec, columns) -> pd.DataFrame:
    """A sweep's table for ``spec``: each case ok, ``columns[name](values, sample)`` its
    metrics."""
    rows = []
    for c in cases(spec):
        v = dict(c.values)
        rows.append({"case": c.index, "key": c.key, **v, "sample": c.sample, "seed": c.seed,
                     "status": "ok", "error": "",
                     **{k: f(v, c.sample) for k, f in columns.items()},
                     "wall_time": 0.1, "worker": "test"})
    return pd.DataFrame(rows)


def _write(spec, table, out):
    from vtc_drake.studies.sweep import write_figures

    return write_figures(table, spec, out, resolve_metrics(spec.metrics))


ERROR_COLUMNS = {"max_error": lambda v, j: 0.2 + v["human.stiffness"] / 10,
                 "hold_error": lambda v, j: 0.1 + v["human.damping"],
                 "final_error": lambda v, j: 0.01 * v["human.stiffness"]}
STABILITY_COLUMNS = {"bounded": lambda v, j: True,
                     "growth_rate": lambda v, j: v["human.stiffness"] - 10 * v["human.damping"],
                     "decay_ratio": lambda v, j: 0.5, "settled": lambda v, j: False,
                     "stable": lambda v, j: v["human.damping"] > 0}


def test_a_maps_axes_are_the_grid_values_and_nothing_else(tmp_path):
    """A grid of damping 0 and 0.1: its axis shows 0 and 0.1, no negative damping (cells
    drawn around the points once reached -0.05 and put -0.04 on the axis), and every map's
    axes are the same; an uneven and a log-spaced axis show their values alike."""
    spec = _spec(grid=("human.stiffness=0.5:4:4", "human.damping=[0, 0.1]"),
                 metrics=("stability", "error"))
    figs = _write(spec, _table(spec, {**STABILITY_COLUMNS, **ERROR_COLUMNS}), tmp_path)
    maps = [f for f in figs if f.startswith("figures/map_")]
    assert {Path(f).stem for f in maps} == {"map_stable", "map_growth_rate", "map_max_error",
                                            "map_hold_error", "map_final_error"}
    for f in maps:
        axes = _axis_labels(tmp_path / f)
        assert axes["human.damping [N m s/rad]"] == [["0", "0.1"]], f
        assert axes["human.stiffness [N m/rad]"] == [["0.5", "1.67", "2.83", "4"]], f

    gains = _spec(grid=("coupling.K_vc=log:0.1:100:7", "coupling.B_vc=[0.0, 0.01, 0.03, 0.1]"),
                  metrics=("error",))
    table = _table(gains, {"max_error": lambda v, j: v["coupling.K_vc"],
                           "hold_error": lambda v, j: 1 / v["coupling.K_vc"],
                           "final_error": lambda v, j: v["coupling.B_vc"]})
    _write(gains, table, tmp_path / "gains")
    axes = _axis_labels(tmp_path / "gains" / "figures" / "map_hold_error.svg")
    assert axes["coupling.K_vc [N m/rad]"] == [["0.1", "0.316", "1", "3.16", "10", "31.6",
                                                "100"]]
    assert axes["coupling.B_vc [N m s/rad]"] == [["0", "0.01", "0.03", "0.1"]]


def test_a_lines_axis_spans_the_grid_ticked_at_its_values(tmp_path):
    spec = _spec(grid=("human.damping=[0, 0.05, 0.1]",), metrics=("stability", "error"))
    cols = {**STABILITY_COLUMNS, "growth_rate": lambda v, j: -v["human.damping"],
            "max_error": lambda v, j: 0.3, "hold_error": lambda v, j: 0.1 + v["human.damping"],
            "final_error": lambda v, j: 0.01}
    figs = _write(spec, _table(spec, cols), tmp_path)
    lines = [f for f in figs if f.startswith("figures/line_")]
    assert "figures/line_stable.svg" in lines and "figures/line_hold_error.svg" in lines
    for f in lines:
        assert _axis_labels(tmp_path / f)["human.damping [N m s/rad]"] == [["0", "0.05", "0.1"]]
    # a verdict's line is drawn between its two values, named
    assert _axis_labels(tmp_path / "figures" / "line_stable.svg")["simulated verdict"] == [
        ["not stable", "stable"]]


def test_a_verdict_over_the_draws_is_counted_and_a_histograms_ticks_are_legible(tmp_path):
    """Five draws per coupling: the verdicts are bars of how many draws are stable, not
    stable, not judged (not a histogram of 0 and 1); a metric that is 0 in every draw is one
    bar ticked "0" (not ticks of 1e-13); the counts are integers."""
    spec = _spec(grid=("coupling=[!VirtualCoupling {}, !TransparentCoupling {}]",),
                 random=("device.arm.masses*=normal(1, 0.1)",), samples=5,
                 metrics=("stability", "torque"))
    tc_stable = [True, False, False, None, True]
    table = _table(spec, {
        "bounded": lambda v, j: True, "decay_ratio": lambda v, j: 0.5,
        "growth_rate": lambda v, j: -1.0 - 0.1 * j, "settled": lambda v, j: False,
        "stable": lambda v, j: True if v["coupling"] == "VirtualCoupling" else tc_stable[j],
        "peak_torque": lambda v, j: 0.1 + 0.013 * j, "saturation_time": lambda v, j: 0.0})
    figs = _write(spec, table, tmp_path)
    assert "figures/hist_stable.svg" in figs and "figures/hist_bounded.svg" in figs
    vc, tc = "coupling = VirtualCoupling", "coupling = TransparentCoupling"
    assert _bars(tmp_path / "figures" / "hist_stable.svg") == {
        ("stable", vc): 5, ("not stable", vc): 0, ("not judged", vc): 0,
        ("stable", tc): 2, ("not stable", tc): 2, ("not judged", tc): 1}
    axes = _axis_labels(tmp_path / "figures" / "hist_stable.svg")
    assert axes["simulated verdict"] == [["stable", "not stable", "not judged"]]
    assert _bars(tmp_path / "figures" / "hist_bounded.svg") == {
        ("bounded", vc): 5, ("diverged", vc): 0, ("bounded", tc): 5, ("diverged", tc): 0}
    axes = _axis_labels(tmp_path / "figures" / "hist_saturation_time.svg")
    assert axes["time in saturation [s]"] == [["0"], ["0"]]
    for f in ("hist_peak_torque", "hist_growth_rate", "hist_saturation_time"):
        axes = _axis_labels(tmp_path / "figures" / f"{f}.svg")
        for panel in axes["cases"]:
            assert panel and all(lab.isdigit() for lab in panel), (f, panel)
        (x_title,) = [k for k in axes if k != "cases"]
        for panel in axes[x_title]:
            assert 1 <= len(panel) <= 8 and all(len(lab) <= 7 for lab in panel), (f, panel)
