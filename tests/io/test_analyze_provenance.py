"""Every `vtc analyze` folder says what produced it and reruns to the same numbers; `vtc
compare` names what differs between two."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

VTC = str(Path(sys.executable).with_name("vtc"))


def _vtc(*args, cwd):
    r = subprocess.run([VTC, *map(str, args)], cwd=cwd, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    return r.stdout


def _main(argv, capsys) -> str:
    """``vtc ARGV`` in process (what the command prints)."""
    from vtc_drake.cli import main

    capsys.readouterr()
    assert main([str(a) for a in argv]) == 0
    return capsys.readouterr().out


def _numbers(rep: dict) -> dict:
    """report.json without what legitimately differs between two runs: times, provenance."""
    return {k: v for k, v in rep.items() if k not in ("times_s", "provenance")}


@pytest.mark.slow
def test_a_report_records_its_inputs_reruns_identically_and_compares(tmp_path, capsys):
    a, b, c = tmp_path / "A", tmp_path / "B", tmp_path / "C"
    out = _vtc("analyze", "contact-task", "--coupling", "vc", "--quick", "--set",
               "coupling.K_vc=[0.5,0.5]", "--out", a, cwd=tmp_path)
    assert "conditions: " in out and "K_vc = [0.5, 0.5]" in out
    ra = json.loads((a / "report.json").read_text())
    p = ra["provenance"]
    assert p["overrides"] == ["coupling.K_vc=[0.5,0.5]"] and "vtc analyze contact-task" in p["command"]
    assert p["versions"] and p["date_utc"] and "commit" in p
    assert json.loads((a / "run.json").read_text())["provenance"]["command"] == p["command"]
    assert dict(ra["inputs"])["K_vc (N m/rad)"] == "[0.5, 0.5]"
    for name in ("scenario.yaml", "loop.npz", "loop.json", "report.html"):
        assert (a / name).is_file(), name
    # the folder's own scenario reruns to the same numbers
    _vtc("analyze", a / "scenario.yaml", "--quick", "--out", b, cwd=tmp_path)
    rb = json.loads((b / "report.json").read_text())
    assert _numbers(rb) == _numbers(ra)
    # another gain set (in process: the command line is tested above); compare names the
    # differing field and marks the better values
    from analysis.report import analyze
    from vtc_drake.scenarios import contact_task

    analyze(contact_task("vc"), c, robust=False, boundary=False)
    printed = _main(["compare", a, c, "--out", tmp_path / "cmp"], capsys)
    assert "coupling.K_vc: [0.5, 0.5] | [0.14, 0.12]" in printed
    cmp_ = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert [f["path"] for f in cmp_["fields"]] == ["coupling.K_vc"]
    rho = [n for n in cmp_["numbers"] if n["row"].startswith("spectral radius")][0]
    assert rho["best"] == min((0, 1), key=lambda i: rho["values"][i])
    assert (tmp_path / "cmp" / "compare.html").read_text().count("★") >= 3
    # the same folder twice: identical inputs, nothing better
    same = _main(["compare", a, b, "--out", tmp_path / "cmp2"], capsys)
    assert "inputs: identical" in same and " *" not in same


def test_compare_refuses_what_is_not_a_report(tmp_path, capsys):
    from vtc_drake.cli import main

    assert main(["compare", str(tmp_path), str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "no report.json" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
    assert main(["compare", str(tmp_path)]) == 2
    assert "two or more" in capsys.readouterr().err


def test_a_simulate_folder_records_what_produced_it(tmp_path):
    out = tmp_path / "run"
    _vtc("simulate", "contact-task", "--duration", "0.05", "--set", "coupling.K_vc=[0.2,0.1]",
         "--out", out, cwd=tmp_path)
    p = json.loads((out / "run.json").read_text())["provenance"]
    assert p["overrides"] == ["coupling.K_vc=[0.2,0.1]"] and p["source"] == "contact-task"
    assert p["command"].startswith("vtc simulate contact-task") and p["versions"].startswith("vtc-drake")
    assert p["date_utc"] and p["scenario_file"] == "scenario.yaml"
    from vtc_drake.config import load_scenario

    assert load_scenario(out / "scenario.yaml").coupling.K_vc == [0.2, 0.1]  # as run
