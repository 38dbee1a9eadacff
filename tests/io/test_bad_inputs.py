"""A corpus of bad, hostile and faulty inputs (issue 13): each case runs the `vtc` command (in
process, so a traceback would fail the test) and asserts its exit code, a one-line message
that names the field or the path, and what is left on disk (nothing, for bad input; a folder
marked partial, for a run that stopped)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vtc_drake.cli import main

EXIT_INPUT, EXIT_UNSTABLE = 2, 3


def _run(argv, capsys):
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("vtc: error:")]
    assert lines, err
    assert "Traceback" not in err and "internal error" not in err, err
    return lines[0]


def _nothing_left(folder: Path, out: Path) -> None:
    assert not out.exists(), list(out.iterdir()) if out.is_dir() else out
    leftovers = [p.name for p in folder.iterdir() if ".vtc-tmp-" in p.name]
    assert not leftovers, leftovers


# ------------------------------------------------------------------ the YAML scenario file

# (case id, file text, words the error line must contain)
YAML_CASES = [
    ("syntax-colon", "name: x\nduration: [1, 2\n", ["line"]),
    ("syntax-tab", "name: x\n\tduration: 1\n", ["line"]),
    ("syntax-unclosed-quote", "name: 'x\n", ["line"]),
    ("duplicate-key", "duration: 1\nduration: 2\n", ["appears twice", "duration"]),
    ("duplicate-nested", "device: {damping: [0.1, 0.1], damping: [0.2, 0.2]}\n", ["damping"]),
    ("unknown-key", "durration: 1\n", ["durration"]),
    ("unknown-nested-key", "device: {dampng: [0.1, 0.1]}\n", ["dampng"]),
    ("string-for-number", "duration: abc\n", ["duration"]),
    ("string-for-period", "period: fast\n", ["period"]),
    ("negative-duration", "duration: -1\n", ["duration"]),
    ("zero-period", "period: 0\n", ["period"]),
    ("nan-period", "period: .nan\n", ["period"]),
    ("inf-duration", "duration: .inf\n", ["duration"]),
    ("duration-below-period", "duration: 0.0001\n", ["duration"]),
    ("scalar-for-list", "device: {damping: 0.1}\n", ["damping"]),
    ("mapping-for-list", "device: {damping: {a: 1}}\n", ["damping"]),
    ("short-damping", "device: {damping: [0.1]}\n", ["device.damping"]),
    ("long-damping", "device: {damping: [0.1, 0.1, 0.1]}\n", ["device.damping"]),
    ("negative-damping", "device: {damping: [-0.1, 0.1]}\n", ["device.damping"]),
    ("nan-damping", "device: {damping: [.nan, 0.1]}\n", ["device.damping"]),
    ("string-in-list", "device: {damping: [abc, 0.1]}\n", ["damping"]),
    ("negative-torque-limit", "device: {torque_limit: [-1, 1]}\n", ["torque_limit"]),
    ("zero-estimate-scale", "device: {inertia_estimate_scale: 0}\n",
     ["inertia_estimate_scale"]),
    ("nan-q0", "device: {q0: [.nan, 0]}\n", ["device.q0"]),
    ("short-proxy-q0", "proxy: {q0: [0]}\n", ["proxy.q0"]),
    ("negative-mass", "device: {arm: {masses: [-1, 1]}}\n", ["mass"]),
    ("zero-length", "device: {arm: {lengths: [0, 0.1]}}\n", ["length"]),
    ("unknown-coupling-tag", "coupling: !Nonsense {}\n", ["Nonsense"]),
    ("old-coupling-kind", "coupling: {kind: pd}\n", ["kind"]),
    ("coupling-negative-K", "coupling: !VirtualCoupling {K_vc: [-1, 0.1]}\n", ["K_vc"]),
    ("coupling-nan-B", "coupling: !VirtualCoupling {B_vc: [.nan, 0.1]}\n", ["B_vc"]),
    ("coupling-short-b_v", "coupling: !VirtualCoupling {b_v: [0.1]}\n", ["b_v"]),
    ("coupling-matrix-untagged",
     "coupling: !VirtualCoupling {K_vc: [[0.1, 0.05], [0.05, 0.1]]}\n", ["K_vc", "!GainMatrix"]),
    ("coupling-matrix-asymmetric",
     "coupling: !VirtualCoupling {K_vc: !GainMatrix {rows: [[0.1, 0.05], [0.0, 0.1]]}}\n",
     ["K_vc", "symmetric"]),
    ("coupling-matrix-indefinite",
     "coupling: !VirtualCoupling {B_vc: !GainMatrix {rows: [[0.1, 0.5], [0.5, 0.1]]}}\n",
     ["B_vc", "semidefinite"]),
    ("coupling-matrix-shape",
     "coupling: !VirtualCoupling {b_v: !GainMatrix {rows: [[0.1, 0.0, 0.0]]}}\n", ["b_v"]),
    ("coupling-matrix-nan",
     "coupling: !VirtualCoupling {K_vc: !GainMatrix {rows: [[.nan, 0], [0, 0.1]]}}\n",
     ["K_vc"]),
    ("transparent-eta-zero", "coupling: !TransparentCoupling {eta: 0}\n", ["eta"]),
    ("transparent-eta-negative", "coupling: !TransparentCoupling {eta: -0.5}\n", ["eta"]),
    ("transparent-human-force", "coupling: !TransparentCoupling {human_force: guessed}\n",
     ["human_force"]),
    ("eta-on-vc", "coupling: !VirtualCoupling {eta: 0.5}\n", ["eta"]),
    ("custom-no-module", "coupling: !CustomCoupling {system: 'nosuchmodule:make'}\n",
     ["nosuchmodule"]),
    ("custom-bad-spec", "coupling: !CustomCoupling {system: 'nocolon'}\n", ["system"]),
    ("observer-c-negative", "observer: {c: -1}\n", ["observer.c"]),
    ("observer-sampling", "observer: {sampling: sometimes}\n", ["sampling"]),
    ("observer-gain-shape", "observer: {gain: [[1, 2, 3]]}\n", ["observer.gain"]),
    ("wall-joint-out-of-range", "walls: [{joint: 5, position: 0.5}]\n", ["walls[0]"]),
    ("wall-side-zero", "walls: [{position: 0.5, side: 0}]\n", ["walls[0].side"]),
    ("wall-nan-position", "walls: [{position: .nan}]\n", ["walls[0].position"]),
    ("wall-negative-stiffness", "walls: [{position: 0.5, stiffness: -1}]\n", ["walls[0]"]),
    ("walls-not-a-list", "walls: {position: 0.5}\n", ["walls"]),
    ("human-unknown-tag", "human: !Robot {}\n", ["Robot"]),
    # the environment's objects (issue 14)
    ("object-unknown-shape", "objects: [!Torus {radius: 0.1}]\n", ["objects[0]", "Torus"]),
    ("object-negative-radius",
     "objects: [!Sphere {radius: -0.1, pose: {translation: [1, 1, 0]}}]\n",
     ["objects[0].radius"]),
    ("object-zero-box-edge",
     "objects: [!Box {size: [0.1, 0, 0.1], pose: {translation: [1, 1, 0]}}]\n",
     ["objects[0].size"]),
    ("object-negative-stiffness",
     "objects: [!Sphere {point_contact_stiffness: -5, pose: {translation: [1, 1, 0]}}]\n",
     ["objects[0].point_contact_stiffness"]),
    ("object-nan-pose", "objects: [!Sphere {pose: {translation: [.nan, 1, 0]}}]\n",
     ["objects[0].pose"]),
    ("object-missing-mesh", "objects: [!Mesh {file: nosuchfile.obj}]\n",
     ["objects[0].file", "nosuchfile.obj"]),
    ("object-inside-proxy-at-start",
     "objects: [!Sphere {name: rock, radius: 0.1, pose: {translation: [0.5, 0, 0]}}]\n",
     ["objects[0]", "rock", "overlaps", "link1"]),
    ("object-not-a-list", "objects: !Sphere {radius: 0.1}\n", ["objects"]),
    ("object-duplicate-name",
     "objects: [!Sphere {name: a, pose: {translation: [1, 1, 0]}}, "
     "!Sphere {name: a, pose: {translation: [-1, 1, 0]}}]\n", ["objects[1].name", "objects[0]"]),
    ("object-name-with-comma",
     "objects: [!Sphere {name: 'a,b', pose: {translation: [1, 1, 0]}}]\n", ["objects[0].name"]),
    ("proxy-negative-link-radius", "proxy: {link_radius: -0.01}\n", ["proxy.link_radius"]),
    ("proxy-zero-margin", "proxy: {contact_margin: 0}\n", ["proxy.contact_margin"]),
    ("human-waypoint-width", "human: !ImpedanceHand {waypoints: [[0, 1]]}\n", ["waypoints"]),
    ("human-waypoints-backwards", "human: !ImpedanceHand {waypoints: [[1, 0, 0], [0, 0, 0]]}\n",
     ["waypoints"]),
    ("human-negative-stiffness", "human: !ImpedanceHand {stiffness: [-1, 0]}\n", ["stiffness"]),
    ("simulator-scheme", "simulator: {integration_scheme: warp_drive}\n",
     ["integration_scheme"]),
    ("simulator-accuracy", "simulator: {accuracy: -1}\n", ["accuracy"]),
    ("simulator-old-key", "integrator: rk3\n", ["integrator"]),
    ("faults-counts-negative", "faults: {encoder_counts: -1}\n", ["faults.encoder_counts"]),
    ("faults-counts-float", "faults: {encoder_counts: 100.5}\n", ["encoder_counts"]),
    ("faults-noise-nan", "faults: {velocity_noise: .nan}\n", ["faults.velocity_noise"]),
    ("faults-delay-negative", "faults: {torque_delay: -2}\n", ["faults.torque_delay"]),
    ("faults-dropped-one", "faults: {dropped_ticks: 1.0}\n", ["faults.dropped_ticks"]),
    ("faults-unknown", "faults: {jitter: 0.1}\n", ["jitter"]),
    ("alias-bomb", "a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(
        f"{x}: &{x} [{', '.join(['*' + p] * 10)}]\n" for p, x in zip("abcde", "bcdef")),
     ["aliases expand"]),
    ("top-level-list", "- 1\n- 2\n", []),
    ("top-level-scalar", "42\n", []),
    ("urdf-missing", "device: {arm: {model_file: nowhere.urdf}}\n", ["nowhere.urdf"]),
]


@pytest.mark.parametrize("text,words", [c[1:] for c in YAML_CASES],
                         ids=[c[0] for c in YAML_CASES])
def test_bad_yaml_is_one_line_naming_the_field_and_writes_nothing(tmp_path, capsys, text,
                                                                  words):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    out = tmp_path / "out"
    code, _, err = _run(["simulate", p, "--out", out], capsys)
    assert code == EXIT_INPUT, err
    line = _one_error_line(err)
    for w in words:
        assert w in line or w in err, (w, err)
    _nothing_left(tmp_path, out)


def test_bad_urdf_names_the_file_and_the_problem(tmp_path, capsys):
    urdf = tmp_path / "broken.urdf"
    urdf.write_text("<robot name='x'><link name='a'></robot")
    p = tmp_path / "s.yaml"
    p.write_text(f"device: {{arm: {{model_file: {urdf}}}}}\n")
    code, _, err = _run(["simulate", p, "--out", tmp_path / "o"], capsys)
    assert code == EXIT_INPUT
    assert "broken.urdf" in _one_error_line(err) or "broken.urdf" in err
    urdf.write_text("<robot name='x'><link name='a'/></robot>")  # no joint at all
    code, _, err = _run(["simulate", p, "--out", tmp_path / "o"], capsys)
    assert code == EXIT_INPUT and "broken.urdf" in err
    _nothing_left(tmp_path, tmp_path / "o")


@pytest.mark.parametrize("where", ["dir", "devnull", "devzero", "missing", "empty", "huge",
                                   "binary"])
def test_a_scenario_that_is_not_a_yaml_file_is_named(tmp_path, capsys, where):
    path = {"dir": tmp_path, "devnull": Path("/dev/null"), "devzero": Path("/dev/zero"),
            "missing": tmp_path / "no.yaml", "empty": tmp_path / "empty.yaml",
            "huge": tmp_path / "huge.yaml", "binary": tmp_path / "bin.yaml"}[where]
    if where == "empty":
        path.write_text("")
    elif where == "huge":
        with open(path, "w") as f:
            f.write("# padding\n" * 60_000)
    elif where == "binary":
        path.write_bytes(bytes(range(256)) * 10)
    code, _, err = _run(["simulate", path, "--out", tmp_path / "o"], capsys)
    assert code == EXIT_INPUT
    assert str(path) in _one_error_line(err) or path.name in err


def test_matrix_gains_are_accepted_as_documented_and_round_trip(tmp_path, capsys):
    """A full gain matrix in YAML (!GainMatrix) and on the command line (a nested list): the
    run's scenario.yaml holds it and loads back to the same scenario."""
    from vtc_drake.config import load_scenario

    p = tmp_path / "m.yaml"
    p.write_text("duration: 0.05\ncoupling: !VirtualCoupling\n  K_vc: !GainMatrix {rows: "
                 "[[0.14, 0.01], [0.01, 0.12]]}\n")
    assert _run(["simulate", p, "--out", tmp_path / "a"], capsys)[0] == 0
    a = load_scenario(tmp_path / "a" / "scenario.yaml")
    assert np.allclose(a.coupling.matrices(2)[1], [[0.14, 0.01], [0.01, 0.12]])
    code, _, err = _run(["simulate", "contact-task", "--duration", "0.05", "--set",
                         "coupling.K_vc=[[0.14, 0.01], [0.01, 0.12]]", "--out", tmp_path / "b"],
                        capsys)
    assert code == 0, err
    b = load_scenario(tmp_path / "b" / "scenario.yaml")
    assert np.array_equal(a.coupling.matrices(2)[1], b.coupling.matrices(2)[1])


# ------------------------------------------------------------------ command-line flags

FLAG_CASES = [
    ("duration-abc", ["--duration", "abc"], "duration"),
    ("duration-negative", ["--duration", "-1"], "duration"),
    ("duration-zero", ["--duration", "0"], "duration"),
    ("duration-nan", ["--duration", "nan"], "duration"),
    ("duration-huge", ["--duration", "1e12"], "ticks"),
    ("duration-log-limit", ["--duration", "1e4"], "--no-log"),
    ("eta-on-vc", ["--eta", "0.5"], "--eta"),
    ("eta-negative", ["--coupling", "transparent", "--eta", "-1"], "eta"),
    ("eta-nan", ["--coupling", "transparent", "--eta", "nan"], "eta"),
    ("coupling-unknown", ["--coupling", "magic"], "coupling"),
    ("coupling-old-pd", ["--coupling", "pd"], "transparent"),
    ("antiwindup-maybe", ["--antiwindup", "maybe"], "antiwindup"),
    ("set-no-equals", ["--set", "duration"], "duration"),
    ("set-unknown-path", ["--set", "device.nothing=1"], "device.nothing"),
    ("set-bad-index", ["--set", "walls[7].position=0.5"], "walls[7]"),
    ("set-bad-type", ["--set", "duration=abc"], "duration"),
    ("set-bad-yaml", ["--set", "coupling.K_vc=[1,"], "coupling.K_vc"),
    ("set-nan", ["--set", "period=nan"], "period"),
    ("set-tiny-period", ["--set", "period=1e-9"], "ticks"),
    ("set-unknown-tag", ["--set", "coupling=!Nope {}"], "Nope"),
    ("set-faults-drop-modular", ["--set", "faults.dropped_ticks=0.1", "--servo", "modular"],
     "faults.dropped_ticks"),
    ("scenario-unknown", None, "not a built-in scenario"),
    ("fused-custom", ["--set", "coupling=!CustomCoupling {system: 'diagrams.custom_coupling:make'}",
                      "--servo", "fused"], "fused"),
    ("html-no-log", ["--html", "{tmp}/r.html", "--no-log"], "--html"),
    ("html-overwrites-run-file", ["--html", "{tmp}/out/scenario.yaml"], "scenario.yaml"),
    ("eta-and-set-eta", ["--coupling", "transparent", "--eta", "0.5", "--set",
                         "coupling.eta=0.9"], "both set coupling.eta"),
    ("duration-and-set-duration", ["--duration", "1", "--set", "duration=2"],
     "both set duration"),
    ("out-empty", ["--out", ""], "--out=''"),
    ("set-wall-scalar", ["--set", "walls[0]=5"], "walls"),
    ("set-faults-jitter-range", ["--set", "faults.period_jitter=1.5"], "faults.period_jitter"),
    ("set-jitter-with-delay", ["--set", "faults.period_jitter=0.1", "--set",
                               "faults.torque_delay=1"], "torque_delay"),
    ("set-bool-for-number", ["--set", "duration=true"], "duration"),
    ("passivity-unknown", ["--coupling", "transparent", "--passivity", "magic"], "--passivity"),
    ("passivity-on-vc", ["--passivity", "tank"], "--passivity"),
    ("passivity-and-set", ["--coupling", "transparent", "--passivity", "tank", "--set",
                           "coupling.passivity=!PoPc {}"], "both set coupling.passivity"),
    ("passivity-bad-harvest", ["--coupling", "transparent", "--passivity", "tank", "--set",
                               "coupling.passivity.harvest=2"], "coupling.passivity.harvest"),
    ("passivity-unknown-tag", ["--coupling", "transparent", "--set",
                               "coupling.passivity=!Flywheel {}"], "Flywheel"),
]


@pytest.mark.parametrize("flags,word", [c[1:] for c in FLAG_CASES],
                         ids=[c[0] for c in FLAG_CASES])
def test_bad_flags_are_one_line_naming_the_flag_and_write_nothing(tmp_path, capsys, flags, word):
    out = tmp_path / "out"
    argv = ["simulate", "nope" if flags is None else "contact-task"]
    flags = [f.replace("{tmp}", str(tmp_path)) for f in (flags or [])]
    argv += flags + ([] if "--out" in flags else ["--out", out])
    try:
        code, _, err = _run(argv, capsys)
    except SystemExit as e:  # argparse's own errors: usage + one line, exit 2
        code, err = e.code, capsys.readouterr().err
        assert "Traceback" not in err
    assert code == EXIT_INPUT, err
    assert word in err, err
    _nothing_left(tmp_path, out)


# ------------------------------------------------------------------ output paths

def test_out_that_is_a_file_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    import analysis.report

    def no_work(*a, **k):
        raise AssertionError("the analysis started before the output path was checked")

    monkeypatch.setattr(analysis.report, "analyze", no_work)
    f = tmp_path / "afile"
    f.write_text("keep me")
    code, _, err = _run(["analyze", "contact-task", "--out", f], capsys)
    assert code == EXIT_INPUT and str(f) in _one_error_line(err)
    assert f.read_text() == "keep me"


@pytest.mark.parametrize("case", ["under-a-file", "in-proc", "log-dir-is-a-file-parent",
                                  "foreign-folder", "html-is-a-dir", "html-under-a-file",
                                  "read-only"])
def test_unwritable_outputs_are_named_and_nothing_is_written(tmp_path, capsys, case):
    f = tmp_path / "afile"
    f.write_text("x")
    extra = []
    out = tmp_path / "out"
    if case == "under-a-file":
        out = f / "sub"
    elif case == "in-proc":
        out = Path("/proc/vtc-out")
    elif case == "log-dir-is-a-file-parent":
        out = f / "a" / "b"
    elif case == "foreign-folder":
        out = tmp_path / "mine"
        out.mkdir()
        (out / "thesis.tex").write_text("precious")
    elif case == "html-is-a-dir":
        extra = ["--html", tmp_path]
    elif case == "html-under-a-file":
        extra = ["--html", f / "r.html"]
    elif case == "read-only":
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        out = ro / "out"
        if os.access(ro, os.W_OK):  # root writes anywhere
            ro.chmod(0o700)
            pytest.skip("running as root: a read-only folder is writable")
    code, _, err = _run(["simulate", "contact-task", "--duration", "0.05", *extra, "--out", out],
                        capsys)
    assert code == EXIT_INPUT, err
    line = _one_error_line(err)
    assert any(str(p) in line for p in (out, f, tmp_path)), line
    if case == "foreign-folder":
        assert (out / "thesis.tex").read_text() == "precious"
        assert sorted(p.name for p in out.iterdir()) == ["thesis.tex"]
    elif case != "in-proc":
        assert not (tmp_path / "out").exists()


def test_a_new_run_replaces_the_old_one_whole(tmp_path, capsys):
    out = tmp_path / "run"
    assert _run(["simulate", "contact-task", "--duration", "0.1", "--out", out], capsys)[0] == 0
    first = json.loads((out / "run.json").read_text())
    assert first["status"] == "complete" and first["ticks_logged"] == 101
    code, _, err = _run(["simulate", "contact-task", "--duration", "1.0", "--set",
                         "coupling.K_vc=[3000,3000]", "--out", out], capsys)
    assert code == EXIT_UNSTABLE
    # the folder is the new (partial) run only: no log.csv of the old one beside it
    names = sorted(p.name for p in out.iterdir())
    assert names == ["log.partial.csv", "run.json", "scenario.yaml"], names
    assert json.loads((out / "run.json").read_text())["status"] == "diverged"
    assert not [p for p in tmp_path.iterdir() if ".vtc-tmp-" in p.name]


def test_temporaries_of_a_killed_run_are_removed_by_the_next_one(tmp_path, capsys):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale_dir = tmp_path / f".out.vtc-tmp-{dead.pid}-abc"
    stale_dir.mkdir()
    (stale_dir / "log.csv").write_text("half")
    stale_file = tmp_path / f".report.json.vtc-tmp-{dead.pid}-xyz.tmp"
    stale_file.write_text("half")
    mine = tmp_path / f".other.vtc-tmp-{os.getpid()}-keep"
    mine.mkdir()
    assert _run(["simulate", "contact-task", "--duration", "0.05", "--out", tmp_path / "out"],
                capsys)[0] == 0
    assert not stale_dir.exists() and not stale_file.exists()
    assert mine.exists()  # a live process's temporary stays


# ------------------------------------------------------------------ physics: divergence

@pytest.mark.parametrize("sets,backend,word", [
    (["coupling.K_vc=[3000,3000]"], "fast", "K_vc = [3000, 3000]"),
    (["coupling.K_vc=[1e7,1e7]"], "python", "K_vc = [1e+07, 1e+07]"),
    (["coupling=!TransparentCoupling {}", "observer.gain=[[-50,0],[0,-50]]"], "python",
     "human-force estimate"),
    (["coupling=!TransparentCoupling {}", "observer.gain=[[-50,0],[0,-50]]"], "fast",
     "servo faulted"),
    (["simulator.use_error_control=false", "coupling.K_vc=[3000,3000]"], "fast", "unstable"),
], ids=["vc-stiff-fused", "vc-huge-modular", "negative-observer-modular",
        "negative-observer-fused", "fixed-step"])
def test_an_unstable_loop_stops_fast_naming_the_quantity_and_keeps_a_partial_log(
        tmp_path, capsys, sets, backend, word):
    out = tmp_path / "run"
    argv = ["simulate", "contact-task", "--backend", backend, "--out", out]
    for s in sets:
        argv += ["--set", s]
    code, _, err = _run(argv, capsys)
    assert code == EXIT_UNSTABLE, err
    line = _one_error_line(err)
    assert "unstable" in line and word in line and "t = " in line, line
    man = json.loads((out / "run.json").read_text())
    assert man["status"] == "diverged" and man["stopped_at_s"] < 1.0
    assert not (out / "log.csv").exists()
    data = np.loadtxt(out / "log.partial.csv", delimiter=",", skiprows=1, ndmin=2)
    assert np.isfinite(data).all()  # no NaN or inf leaves in a log
    assert len(data) == man["ticks_logged"]


def test_analyze_of_an_unstable_loop_reports_unstable_instead_of_hanging(tmp_path, capsys):
    out = tmp_path / "a"
    code, printed, err = _run(["analyze", "contact-task", "--quick", "--set",
                               "coupling.K_vc=[3000,3000]", "--out", out], capsys)
    assert code == 0, err
    text = (out / "report.json").read_text()
    assert not re.search(r"\bnan\b", text.lower())  # an undefined value is null
    rep = json.loads(text)
    assert rep["stability"]["stable"] is False and rep["stability"]["spectral_radius"] > 1
    assert "loop stable (spectral radius < 1): NO" in printed
    # the margins and the Lyapunov certificate of an unstable loop certify nothing
    assert rep["verdicts"]["margins"]["status"] == "not applicable"
    assert rep["verdicts"]["lyapunov"]["status"] == "not applicable"
    assert rep["consistency"] == []
    assert "eq (2) fails" in err  # warned before the work
    assert json.loads((out / "run.json").read_text())["status"] == "complete"


@pytest.mark.parametrize("budget", ["0", "-1", "nan", "inf"])
def test_analyze_budget_must_be_positive_seconds(tmp_path, capsys, budget):
    code, _, err = _run(["analyze", "contact-task", "--budget", budget, "--out", tmp_path / "a"],
                        capsys)
    assert code == EXIT_INPUT and "--budget" in _one_error_line(err)
    _nothing_left(tmp_path, tmp_path / "a")


def test_analyze_budget_bounds_the_work_and_says_not_verified(tmp_path, capsys):
    out = tmp_path / "a"
    code, _, err = _run(["analyze", "contact-task", "--budget", "0.001", "--out", out], capsys)
    assert code == EXIT_UNSTABLE
    assert "not verified" in err and "budget" in err
    rep = json.loads((out / "report.json").read_text())
    assert "budget" in rep["error"]
    assert json.loads((out / "run.json").read_text())["status"] == "not verified"


# ------------------------------------------------------------------ warnings

@pytest.mark.parametrize("sets,word", [
    (["device.damping=[0.0, 0.002]"], "eq (2) fails on joint 0"),
    (["period=0.05"], "eq (2) fails"),
    (["observer.c=0.05"], "observer.c has no effect"),
    (["device.inertia_estimate_scale=0.7"], "inertia_estimate_scale has no effect"),
    (["coupling=!TransparentCoupling {human_force: 'true'}", "observer.antiwindup=false"],
     "observer.antiwindup has no effect"),
])
def test_physics_at_risk_and_options_without_effect_are_warned(tmp_path, capsys, sets, word):
    argv = ["simulate", "contact-task", "--duration", "0.1", "--out", tmp_path / "o"]
    for s in sets:
        argv += ["--set", s]
    code, _, err = _run(argv, capsys)
    assert code in (0, EXIT_UNSTABLE), err
    assert any(ln.startswith("vtc: warning:") and word in ln for ln in err.splitlines()), err


def test_the_paper_defaults_give_no_warning(tmp_path, capsys):
    for extra in ([], ["--coupling", "transparent"]):
        code, _, err = _run(["simulate", "contact-task", "--duration", "0.05", *extra, "--out",
                             tmp_path / "o"], capsys)
        assert code == 0 and "warning" not in err, err


# ------------------------------------------------------------------ the Python API

def test_api_type_errors_are_config_errors_naming_the_field():
    from vtc_drake.config import Scenario, WallConfig
    from vtc_drake.scenarios import contact_task
    from vtc_drake.errors import ConfigError
    from vtc_drake.loop.simulate import simulate
    from vtc_drake.plan import resolve

    s = contact_task("vc")
    with pytest.raises(ConfigError, match="duration"):
        simulate(s, duration="abc")
    with pytest.raises(ConfigError, match="duration"):
        simulate(s, duration=-1.0)
    with pytest.raises(ConfigError, match="period"):
        resolve(Scenario(period="fast"))
    with pytest.raises(ConfigError, match="walls"):
        resolve(Scenario(walls=[WallConfig(joint=7, position=0.5)]))
    w = WallConfig(joint=np.int64(1), position=np.float64(0.4))  # numpy scalars are fine
    resolve(Scenario(walls=[w]))


@pytest.mark.parametrize("make,field", [
    (lambda m: m.Scenario(walls=[m.WallConfig(onset=None)]), "walls[0].onset"),
    (lambda m: m.Scenario(walls=None), "walls"),
    (lambda m: m.Scenario(walls=[{"position": 0.5}]), "walls"),
    (lambda m: m.Scenario(device=None), "device"),
    (lambda m: m.Scenario(observer="fast"), "observer"),
    (lambda m: m.Scenario(faults=None), "faults"),
    (lambda m: m.Scenario(period="abc"), "period"),
    (lambda m: m.Scenario(duration=None), "duration"),
    (lambda m: m.Scenario(human=None), "human"),
    (lambda m: m.Scenario(coupling={"K_vc": [1, 1]}), "coupling"),
    (lambda m: m.Scenario(device=m.DeviceConfig(damping="abc")), "device.damping"),
    (lambda m: m.Scenario(human=m.ImpedanceHand(waypoints=5)), "human.waypoints"),
    (lambda m: m.Scenario(faults=m.DeviceFaults(encoder_counts=2.5)), "faults.encoder_counts"),
    (lambda m: m.Scenario(coupling=m.VirtualCoupling(K_vc=np.ones((3, 3)))), "coupling.K_vc"),
    (lambda m: __import__("vtc_drake.scenarios").scenarios.inertia_scaling(
        eta="abc"), "coupling.eta"),
], ids=["onset-none", "walls-none", "walls-dicts", "device-none", "observer-str",
        "faults-none", "period-str", "duration-none", "human-none", "coupling-dict",
        "damping-str", "waypoints-int", "counts-float", "gain-wrong-shape", "eta-str"])
def test_api_wrong_types_are_config_errors_naming_the_field(make, field):
    import vtc_drake.config as m
    from vtc_drake.plan import resolve

    with pytest.raises(m.ConfigError) as e:
        resolve(make(m))
    assert str(e.value).startswith(field), str(e.value)


def test_the_servo_tick_fails_safe_on_samples_that_are_not_vectors():
    from vtc_drake.scenarios import contact_task
    from vtc_drake.errors import ConfigError
    from vtc_drake.loop.diagram import build_diagram

    servo = build_diagram(contact_task("vc"), backend="fast").GetSubsystemByName("servo")
    ctx = servo.CreateDefaultContext()
    x, tau = ctx.get_discrete_state(0).CopyToVector(), ctx.get_discrete_state(1).CopyToVector()
    z = [0.0, 0.0]
    x1, t1, f = servo.tick_checked(list(x), list(tau), [0.1, 0.0], z, z, z)  # lists work
    assert f == 0 and np.isfinite(t1).all()
    for bad in (None, "ab", [[0.1, 0.0]], 0.1):
        _, t2, f = servo.tick_checked(x, tau, bad, z, z, z)
        assert f != 0 and not t2.any()
        with pytest.raises(ConfigError, match="q1"):
            servo.tick(x, tau, bad, z, z, z)
    _, t3, f = servo.tick_checked(x, tau, np.array([0.1, 0.0], np.float32), z, z, z)
    assert f == 0 and np.allclose(t3, t1)


def test_api_numpy_values_are_what_they_hold():
    import vtc_drake.config as m
    from vtc_drake.plan import resolve

    given = m.Scenario(period="1e-3", human=m.ImpedanceHand(
        waypoints=np.array([[0.0, 0, 0], [1.0, 1, 0]])),
        coupling=m.VirtualCoupling(K_vc=np.diag([0.14, 0.12])),
        faults=m.DeviceFaults(encoder_counts=np.int64(1024)),
        observer=m.ObserverConfig(gain=0.035 * np.eye(2)))
    s = resolve(given).scenario  # the validated copy holds the normalised values
    assert given.period == "1e-3"  # the scenario given is left as given
    assert s.period == 1e-3 and s.human.waypoints == [[0.0, 0, 0], [1.0, 1, 0]]
    assert np.array_equal(s.coupling.matrices(2)[1], np.diag([0.14, 0.12]))
    assert np.array_equal(s.observer.gain_matrix(2), 0.035 * np.eye(2))


def test_api_size_check_and_unlogged_runs():
    from vtc_drake.scenarios import contact_task
    from vtc_drake.errors import ConfigError
    from vtc_drake.loop.simulate import MAX_LOG_TICKS, simulate

    s = contact_task("vc")
    with pytest.raises(ConfigError, match="no-log"):
        simulate(s, duration=(MAX_LOG_TICKS + 10) * s.period)
    r = simulate(s, duration=0.2, log=False)
    assert len(r.t) == 0 and r.final["t"] == pytest.approx(0.201)
    logged = simulate(s, duration=0.2)
    assert np.allclose(r.final["device_position"], logged.q_device[-1], atol=0.05)


def test_api_divergence_carries_the_partial_result():
    from vtc_drake.config import apply_overrides
    from vtc_drake.scenarios import contact_task
    from vtc_drake.loop.guard import SimulationDiverged
    from vtc_drake.loop.simulate import simulate

    s = apply_overrides(contact_task("vc"), ["coupling.K_vc=[3000,3000]"])
    with pytest.raises(SimulationDiverged) as e:
        simulate(s)
    r = e.value.result
    assert r.status == "diverged" and 0 < len(r.t) < s.num_ticks
    assert np.isfinite(r.table()).all()
    assert e.value.quantity and e.value.time < 1.0


# ------------------------------------------------------------------ signals

def _start(args, tmp_path):
    """The command, once it has said it is simulating (imports and compilation can take a
    minute on a loaded machine), then two seconds more."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")

    def as_from_a_terminal():  # a background job (CI) inherits SIGINT ignored; a shell's not
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    p = subprocess.Popen([sys.executable, "-m", "vtc_drake.cli", *map(str, args)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                         cwd=tmp_path, preexec_fn=as_from_a_terminal)
    line = p.stdout.readline()
    assert line.startswith("simulating"), line + p.stderr.read()
    time.sleep(2)
    return p


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_ends_with_one_line_and_a_log_marked_partial(tmp_path, sig):
    out = tmp_path / "run"
    p = _start(["simulate", "contact-task", "--backend", "python", "--duration", "300",
                "--out", out], tmp_path)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert "interrupted" in err
    man = json.loads((out / "run.json").read_text())
    assert man["status"] == "interrupted"
    assert (out / "log.partial.csv").exists() and not (out / "log.csv").exists()
    assert not [q for q in tmp_path.iterdir() if ".vtc-tmp-" in q.name]


@pytest.mark.slow
def test_sigkill_leaves_no_mixed_folder_and_the_next_run_cleans_up(tmp_path):
    out = tmp_path / "run"
    p = _start(["simulate", "contact-task", "--duration", "300", "--out", out], tmp_path)
    p.kill()
    p.communicate(timeout=30)
    assert not out.exists()  # never half a run where the run should be
    r = subprocess.run([sys.executable, "-m", "vtc_drake.cli", "simulate", "contact-task",
                        "--duration", "0.05", "--out", str(out)], capture_output=True,
                       text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 0, r.stderr
    assert not [q for q in tmp_path.iterdir() if ".vtc-tmp-" in q.name]
