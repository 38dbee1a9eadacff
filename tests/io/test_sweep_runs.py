"""Sweeps end to end: on a Dask LocalCluster of 2 workers the table is the serial run's; a
worker killed mid-sweep loses and duplicates no case; an interrupted sweep resumes with only
the missing cases; the folder holds one sweep; the command line's bad input is a clear error
with nothing written; the figures and the page are written."""

import json
import os
import signal

import numpy as np
import pandas as pd
import pytest

from vtc_drake.cli import main
from vtc_drake.scenarios import get_scenario
from vtc_drake.sweep import make_spec, read_results, run_sweep

pytestmark = pytest.mark.slow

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

    from vtc_drake.sweep import local_cluster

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


def test_a_folder_holds_one_sweep(tmp_path):
    out = tmp_path / "one"
    run_sweep(_spec(duration=0.5), out, serial=True, figures=False)
    from vtc_drake.params import ConfigError

    with pytest.raises(ConfigError, match="holds another sweep \\(it differs in: grid"):
        run_sweep(_spec(grid=("human.stiffness=[0.5, 3.0]",), duration=0.5), out, serial=True)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not empty and holds no sweep"):
        run_sweep(_spec(duration=0.5), tmp_path / "other", serial=True)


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
    page = (out / "index.html").read_text()
    assert "figures/map_stable.svg" in page and "agree on" in page
    rc = main(["sweep", "contact-hold", "--coupling", "transparent",
               "--grid", "human.stiffness=[0.5, 2.5]", "--grid", "human.damping=[0.01, 0.03]",
               "--metrics", "stability,linear", "--duration", "3", "--serial",
               "--out", str(out)])
    assert rc == 0 and "0 cases run now, 4 already in the table" in capsys.readouterr().out


def test_monte_carlo_histograms(tmp_path):
    spec = _spec(grid=(), random=("device.arm.masses*=normal(1, 0.1)",), samples=6,
                 duration=0.5, metrics=("error", "torque"))
    s = run_sweep(spec, tmp_path / "mc", serial=True)
    assert s.status == "complete" and len(s.table) == 6
    assert "figures/hist_max_error.svg" in s.figures
    m = s.table["device.arm.masses[0]"].to_numpy() / get_scenario("contact-hold").device.arm.masses[0]
    assert np.all(m > 0.5) and np.all(m < 1.5) and len(set(m)) == 6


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
