"""The `vtc` command line: simulate writes the documented log; bad input fails cleanly."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from vtc_drake.cli import main
from vtc_drake.params import load_scenario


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
