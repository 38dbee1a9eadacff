"""The `vtc` command line: simulate writes the documented log; bad input fails cleanly."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vtc_drake.cli import main
from vtc_drake.config import load_scenario


def test_simulate_writes_one_row_per_tick_with_the_documented_columns(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "contact-task", "--coupling", "transparent", "--eta", "0.8",
                 "--antiwindup", "off", "--duration", "0.3", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert str(out / "log.csv") in printed
    lines = (out / "log.csv").read_text().splitlines()
    header = lines[0].split(",")
    expected = ["t"]
    for name in ("q_device", "qd_device", "q_proxy", "v_proxy", "tau_device", "tau_device_cmd",
                 "tau_proxy", "f_env", "f_human", "f_human_est"):
        expected += [f"{name}_0", f"{name}_1"]
    assert header == expected + ["proxy_energy", "contact", "device_human_work",
                                 "device_motor_work", "device_dissipated"]
    data = np.loadtxt(out / "log.csv", delimiter=",", skiprows=1)
    assert data.shape == (301, len(header))  # ticks k = 0..N, t = kT
    assert np.allclose(data[:, 0], np.arange(301) * 1e-3)
    s = load_scenario(out / "scenario.yaml")
    assert s.coupling.kind == "transparent" and s.coupling.eta == 0.8 and not s.observer.antiwindup


def test_simulate_accepts_a_yaml_scenario(tmp_path):
    p = tmp_path / "mine.yaml"
    p.write_text("name: mine\nduration: 0.2\nwalls: [{position: 0.5}]\n")
    assert main(["simulate", str(p), "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "log.csv").exists()


def test_bad_arguments_fail_with_a_message_naming_the_value(tmp_path, capsys):
    assert main(["simulate", "contact-task", "--eta", "-1", "--out", str(tmp_path / "x")]) == 2
    assert "eta=-1" in capsys.readouterr().err
    assert main(["simulate", "nope", "--out", str(tmp_path / "y")]) == 2
    assert "not a built-in scenario" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_console_entry_point_runs_as_a_module(tmp_path):
    r = subprocess.run([sys.executable, "-m", "vtc_drake.cli", "simulate", "inertia-scaling",
                        "--duration", "0.1", "--out", str(tmp_path / "m")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "log.csv" in r.stdout


def test_observer_and_backend_flags_select_the_model_and_backends_agree(tmp_path):
    """--observer continuous is saved in scenario.yaml; the fast and python backends write
    the same log for it (to integration tolerance)."""
    logs = []
    for backend in ("fast", "python"):
        out = tmp_path / backend
        assert main(["simulate", "contact-task", "--coupling", "transparent", "--observer", "continuous",
                     "--backend", backend, "--duration", "1.2", "--out", str(out)]) == 0
        assert load_scenario(out / "scenario.yaml").observer.sampling == "continuous"
        logs.append(np.loadtxt(out / "log.csv", delimiter=",", skiprows=1))
    assert np.abs(logs[0][:, 1]).max() > 0.1  # the hand moved the device
    np.testing.assert_allclose(logs[0], logs[1], atol=1e-7)


# ------------------------------------------------------------------ help, version, progress
def test_version_names_the_package_drake_and_python(capsys):
    import sys
    from importlib.metadata import version

    import pytest

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert f"vtc-drake {version('vtc-drake')}" in out and f"drake {version('drake')}" in out
    assert sys.version.split()[0] in out


def test_every_option_has_help_and_says_its_default():
    """Each option of each command explains itself; one with a default shows it (argparse's
    value, or the help's own words, e.g. "the scenario's")."""
    import argparse

    from vtc_drake.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        text = p.format_help()
        for a in p._actions:
            if not a.option_strings or a.dest == "help":
                continue
            assert a.help, (name, a.option_strings)
            if a.default not in (None, False, []):
                assert f"(default: {a.default})" in " ".join(text.split()), (name, a.dest)
            elif a.default is None:
                assert "default" in a.help, (name, a.dest)


def test_analyze_ends_with_the_report_as_a_file_uri_and_shows_a_progress_bar(
        tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("VTC_PROGRESS", "1")
    out = tmp_path / "an"
    assert main(["analyze", "contact-task", "--quick", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert f"open {(out / 'report.html').resolve().as_uri()}" in cap.out
    assert "analysing: equilibrium" in cap.out  # the step lines, on stdout
    assert "analysing contact-task:" in cap.err and "step" in cap.err  # the bar, on stderr


def test_the_compile_notice_follows_numbas_cache(tmp_path, monkeypatch):
    """The notice is printed when the servo tick's cache is missing or older than the
    equations' source, not otherwise."""
    from pathlib import Path

    from vtc_drake.servo import equations, kernels
    pyc = tmp_path / "__pycache__"
    pyc.mkdir()
    src = tmp_path / "equations.py"
    src.write_text("# stand-in")
    monkeypatch.setattr(kernels._plain, "__file__", str(src))
    assert not kernels.cache_is_warm()
    import os
    import sys

    tag = f"py{sys.version_info.major}{sys.version_info.minor}"
    cache = pyc / f"equations.servo_tick-1.{tag}.nbi"
    cache.write_text("")
    os.utime(src, (1_000, 1_000))
    assert kernels.cache_is_warm()
    os.utime(cache, (500, 500))  # older than the source: stale
    assert not kernels.cache_is_warm()
    assert Path(equations.__file__).exists()


# ------------------------------------------------------------------ live scene, printed paths
def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_simulate_meshcat_no_wait_starts_at_once_and_says_so(tmp_path, capsys):
    """``--no-wait`` (documented in --help): the run starts without a browser and says it
    does not wait; without --meshcat the flag is refused."""
    from vtc_drake.cli import build_parser

    sub = next(a for a in build_parser()._actions if hasattr(a, "choices") and a.choices
               and "simulate" in a.choices)
    text = " ".join(sub.choices["simulate"].format_help().split())
    assert "--no-wait" in text and "when a browser connects" in text
    out = tmp_path / "live"
    assert main(["simulate", "contact-task", "--meshcat", "--no-wait", "--duration", "0.2",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "not waiting for a browser (--no-wait)" in printed and "waiting for a browser:" \
        not in printed
    assert (out / "view.html").is_file() and f"wrote {out / 'view.html'}" in printed
    assert main(["simulate", "contact-task", "--no-wait", "--out", str(tmp_path / "x")]) == 2
    assert "--no-wait is an option of --meshcat" in capsys.readouterr().err


@pytest.mark.slow
def test_simulate_meshcat_waits_for_a_browser_and_runs_when_chromium_connects(tmp_path):
    """Without --no-wait, ``vtc simulate --meshcat`` says it waits, does not start while no
    browser is connected, and runs once headless Chromium opens the live page it printed."""
    import re
    import time

    from conftest import launch_chromium

    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    out = tmp_path / "live"
    proc = subprocess.Popen(
        [sys.executable, "-m", "vtc_drake.cli", "simulate", "contact-task", "--meshcat",
         "--duration", "0.5", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines, deadline = [], time.monotonic() + 120
        while not any("waiting for a browser" in x for x in lines):
            line = proc.stdout.readline()
            assert line, "".join(lines)
            lines.append(line)
            assert time.monotonic() < deadline
        page_uri = re.search(r"(file://\S+?\.html)", "".join(lines)).group(1)
        time.sleep(2.0)
        assert proc.poll() is None  # still waiting: no browser yet
        with sync_api.sync_playwright() as pw:
            browser = launch_chromium(pw)
            try:
                page = browser.new_page(viewport={"width": 900, "height": 600})
                page.goto(page_uri)
                proc.wait(timeout=60)  # it ran, in real time, with the page open
            finally:
                browser.close()
        printed = "".join(lines) + proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, printed
    assert printed.index("a browser connected") < printed.index("simulating contact-task")
    assert ".vtc-tmp" not in printed
    assert (out / "view.html").is_file() and (out / "log.csv").is_file()


@pytest.mark.slow
def test_printed_paths_name_the_final_files_never_a_temporary_folder(tmp_path):
    """What simulate (its live page and a replay inside its folder), play, sweep and analyze
    print names where the files end up, never the ``.vtc-tmp-…`` folder a run is written in
    before it is swapped into place; each printed file is there. (reproduce's progress lines:
    ``tests/io/test_reproduce.py``, on its one in-process run.)"""
    import os
    import re

    runs = {
        "simulate": ["simulate", "contact-task", "--duration", "0.3", "--meshcat",
                     "--no-wait", "--html", str(tmp_path / "sim" / "replay.html"),
                     "--out", str(tmp_path / "sim")],
        "play": ["play", "contact-task", "--no-wait", "--duration", "0.4", "--port",
                 str(_free_port()), "--out", str(tmp_path / "play")],
        "sweep": ["sweep", "contact-task", "--duration", "0.3", "--grid",
                  "human.stiffness=[0.1, 0.2]", "--metrics", "stability", "--serial",
                  "--out", str(tmp_path / "sw")],
        "analyze": ["analyze", "contact-task", "--quick", "--out", str(tmp_path / "an")],
    }
    for name, argv in runs.items():
        r = subprocess.run([sys.executable, "-m", "vtc_drake.cli", *argv], capture_output=True,
                           text=True, timeout=1800, env={**os.environ, "VTC_PROGRESS": "1"})
        printed = r.stdout + r.stderr
        assert r.returncode == 0, (name, printed[-3000:])
        assert ".vtc-tmp" not in printed, (name, [x for x in printed.splitlines()
                                                  if ".vtc-tmp" in x])
        for path in re.findall(r"^wrote (\S+)", r.stdout, flags=re.M):
            assert Path(path).exists(), (name, path)
        for uri in re.findall(r"file://(\S+?\.html)", printed):
            assert Path(uri).is_file(), (name, uri)
