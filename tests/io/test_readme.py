"""Every block of the README runs as written, so that it cannot drift from the code:

* each ```python block on its own, in a fresh namespace, and all of them in order in one
  namespace (what a user pasting them into a session gets);
* each ```yaml block through the project's own loader (``load_scenario``: Drake's
  ``yaml_load_typed``, tagged variants, the schema's checks), a whole scenario as it is, a
  fragment (no ``name:``) in place of those keys of a built-in scenario, then simulated briefly;
* each ``vtc ...`` command of the ```bash blocks and of the indented command blocks, in a
  temporary folder, bounded (short durations, small grids; see :func:`bounded`): the first one
  of each block (and each background one, ``... &``, which runs while the next one does) as a
  subprocess of the installed ``vtc``, so the console entry point is run as the README shows
  it; the others in this process, through ``vtc_drake.cli.main`` (each subprocess pays the
  interpreter, the imports and the kernels' loading, seconds). A command that fails fails its
  block's test with its output.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[2] / "README.md"
TEXT = README.read_text()
#: the venv's console scripts (``vtc``) are beside its python
BIN = Path(sys.executable).parent
#: the simulated seconds of every README run
SHORT = "0.2"
#: the built-in scenario a YAML fragment is merged into: the README's fragment is the
#: "Objects" section's, whose scenarios (tip-wall, elbow-contact) are 2-joint planar chains
FRAGMENT_BASE = "tip-wall"


def _line(offset: int) -> int:
    return TEXT.count("\n", 0, offset) + 1


def fenced(lang: str) -> list[tuple[int, str]]:
    """``(line, code)`` of each fenced block of ``lang``."""
    return [(_line(m.start()), m.group(1))
            for m in re.finditer(rf"^```{lang}\n(.*?)^```", TEXT, flags=re.S | re.M)]


def indented_commands() -> list[tuple[int, str]]:
    """``(line, code)`` of each indented (4-space) block, outside fences, that starts with
    ``vtc ``."""
    blocks, lines, in_fence, i = [], TEXT.splitlines(), False, 0
    while i < len(lines):
        if lines[i].startswith("```"):
            in_fence = not in_fence
        elif (not in_fence and lines[i].startswith("    ") and (i == 0 or not lines[i - 1].strip())
              and lines[i].strip().startswith("vtc ")):
            j = i
            while j < len(lines) and lines[j].startswith("    "):
                j += 1
            blocks.append((i + 1, "\n".join(s[4:] for s in lines[i:j]) + "\n"))
            i = j
            continue
        i += 1
    return blocks


PYTHON = fenced("python")
YAML = fenced("yaml")
COMMANDS = fenced("bash") + indented_commands()
#: the README's whole scenario (the YAML block with a name), the ``my_scenario.yaml`` of its
#: commands
SCENARIO_YAML = next(code for _, code in YAML if re.search(r"^name:", code, flags=re.M))


def test_the_readme_has_the_blocks_this_test_runs():
    assert len(PYTHON) >= 2 and len(YAML) >= 2 and len(COMMANDS) >= 5


# ---------------------------------------------------------------------------------------------
# python


@pytest.mark.parametrize("line,code", PYTHON, ids=[f"python-line{n}" for n, _ in PYTHON])
def test_each_python_block_runs_on_its_own(line, code, tmp_path, monkeypatch):
    """Each block in a fresh namespace (what a user pasting it alone gets), and what it
    computes is what the README says: a complete run, a finite torque from the tick."""
    monkeypatch.chdir(tmp_path)
    ns: dict = {"__name__": "__readme__"}
    exec(compile(code, f"README.md python block at line {line}", "exec"), ns)  # noqa: S102
    if "r" in ns:
        assert ns["r"].status == "complete"
    if "tau" in ns:
        assert ns["tau"].shape == (2,) and (ns["tau"] == ns["tau"]).all()
    assert "r" in ns or "tau" in ns or "diagram" in ns, "the block computed nothing checked"


def test_the_readmes_claims_table_is_the_one_run_in_docs_claims_json():
    """The README's results table is ``claims_markdown`` of ``docs/claims.json`` (one full
    ``vtc reproduce``, every row holding), so its numbers come from one run."""
    import json

    from vtc_drake.studies.reproduce import EXPERIMENTS, claims_markdown

    claims = json.loads((README.parent / "docs" / "claims.json").read_text())
    assert claims["quick"] is False and claims["provenance"]["commit"]
    assert set(claims["experiments"]) == set(EXPERIMENTS)
    assert claims_markdown(claims) in TEXT
    assert all(r["holds"] for r in claims["claims"])


# ---------------------------------------------------------------------------------------------
# yaml


def _top_level_keys(yaml_text: str) -> list[str]:
    return re.findall(r"^([A-Za-z_]\w*):", yaml_text, flags=re.M)


def _merged(base_text: str, fragment: str) -> str:
    """``base_text`` with its top-level keys that ``fragment`` sets replaced by the
    fragment's."""
    keys = set(_top_level_keys(fragment))
    kept, dropping = [], False
    for s in base_text.splitlines():
        m = re.match(r"([A-Za-z_]\w*):", s)
        if m:  # a top-level key starts a block
            dropping = m.group(1) in keys
        elif s and not s[0].isspace() and not s.startswith(("#", "-")):
            dropping = False
        if not dropping:
            kept.append(s)
    return "\n".join(kept) + "\n" + fragment


@pytest.mark.parametrize("line,code", YAML, ids=[f"yaml-line{n}" for n, _ in YAML])
def test_each_yaml_block_loads_as_a_scenario_and_simulates(line, code, tmp_path):
    from vtc_drake.config import load_scenario
    from vtc_drake.scenarios import BUILTIN, BUILTIN_DIR
    from vtc_drake.loop.simulate import simulate

    path = tmp_path / "readme.yaml"
    whole = bool(re.search(r"^name:", code, flags=re.M))  # else a fragment
    if whole:
        path.write_text(code)
    else:  # its keys in place of the built-in scenario's
        path.write_text(_merged((BUILTIN_DIR / BUILTIN[FRAGMENT_BASE]).read_text(), code))
    s = load_scenario(path)
    if not whole and "objects" in _top_level_keys(code):  # the fragment's are the ones loaded
        assert [o.name for o in s.objects] == re.findall(r"name: (\w+)", code)
    r = simulate(s.replace(duration=float(SHORT)))
    assert r.status == "complete", f"README.md yaml block at line {line}: {r.status}"


# ---------------------------------------------------------------------------------------------
# commands

#: commands of the README that are not run, each with the reason (a command is skipped when
#: it contains the key); a ``vtc`` one still has its flags checked by
#: ``test_every_readme_command_is_run_or_skipped_and_its_flags_exist``
SKIPPED = {
    "python3 -m venv": "creates a virtual environment: this test runs in the installed one",
    "pip install": "installs the package: this test runs in the installed one",
    "-m pytest": "the whole test suite, of which this test is part",
    "vtc reproduce": "70-90 s on this machine even with --quick (more than half this test's "
                     "budget); tests/io/test_reproduce.py runs the same reproduce (quick, "
                     "--full included) in process",
}


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _set(argv: list[str], flag: str, value: str | None = None) -> list[str]:
    """``argv`` with ``flag`` (and its value) set: replaced where given, else appended."""
    if flag in argv:
        i = argv.index(flag)
        if value is not None:
            argv[i + 1] = value
        return argv
    return argv + ([flag] if value is None else [flag, value])


def _options(command: str) -> set[str]:
    """The option strings ``vtc COMMAND`` accepts."""
    from vtc_drake.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.choices and command in a.choices)
    return set(sub.choices[command]._option_string_actions)


def bounded(argv: list[str], port: int) -> list[str]:
    """A README command made short, changed only where it would run long, wait for a person
    or need what this machine has not:

    * every simulation (``simulate``, ``play``, ``device``, ``sweep``) runs ``SHORT`` seconds;
    * ``analyze`` and ``reproduce`` run ``--quick``;
    * a live scene (``play``, ``simulate --meshcat``) starts its clock at once (``--no-wait``,
      where the command has it) instead of waiting for a browser;
    * ``serve`` and ``device`` talk on a free port (another run on this machine may hold the
      README's 9000);
    * ``sweep``: each ``start:stop:num`` grid axis of 2 values, 2 random samples, in this
      process (``--serial``, also in place of the README's example ``--scheduler`` address, a
      cluster this machine has not), no figures (``--no-figures``: they cost more than the
      cases); ``tests/io/test_sweep_runs.py`` runs sweeps on a Dask cluster, with figures.
    """
    argv = list(argv)
    cmd = argv[1] if len(argv) > 1 else ""
    if cmd in ("simulate", "play", "device", "sweep"):
        argv = _set(argv, "--duration", SHORT)
    if cmd in ("analyze", "reproduce"):
        argv = _set(argv, "--quick")
    if (cmd == "play" or "--meshcat" in argv) and "--no-wait" in _options(cmd):
        argv = _set(argv, "--no-wait")
    if cmd == "serve":
        argv = _set(argv, "--listen", f"127.0.0.1:{port}")
    if cmd == "device":
        argv = _set(argv, "--servo", f"127.0.0.1:{port}")
    if cmd == "sweep":
        out, i = [], 0
        while i < len(argv):
            a = argv[i]
            if a == "--grid":
                out += [a, re.sub(r"^([^=]+=(?:log:)?[^:\[]+:[^:]+):\d+$", r"\1:2", argv[i + 1])]
            elif a == "--samples":
                out += [a, "2"]
            elif a != "--scheduler":
                out.append(a)
                i += 1
                continue
            i += 2
        argv = _set(_set(out, "--serial"), "--no-figures")
    return argv


def commands(code: str) -> list[tuple[str, list[str] | None, bool, str | None]]:
    """Each command of a block, in order, as ``(line, argv, background, skipped)``: ``argv``
    the ``vtc`` command (None for another program's), ``background`` whether it ends in ``&``
    (it runs while the next one does), ``skipped`` the reason it is not run (None: run)."""
    out = []
    for line in code.replace("\\\n", " ").splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue  # a comment line
        for part in (p.strip() for p in line.split("&&")):
            part = part.removeprefix(".venv/bin/")
            reason = next((why for key, why in SKIPPED.items() if key in part), None)
            cur: list[str] = []
            for tok in shlex.split(part, comments=True) + [";"]:
                if tok not in ("&", ";"):
                    cur.append(tok)
                    continue
                if cur:
                    assert cur[0] == "vtc" or reason, \
                        f"README line {line!r}: {cur[0]!r} is neither vtc nor in SKIPPED"
                    out.append((line, cur if cur[0] == "vtc" else None, tok == "&", reason))
                cur = []
    return out


def _run(argv, cwd, env, timeout=240):
    res = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True,
                         timeout=timeout, stdin=subprocess.DEVNULL)
    assert res.returncode == 0, (
        f"`{shlex.join(argv)}` exited {res.returncode}\nstderr:\n{res.stderr}\n"
        f"stdout (end):\n{res.stdout[-2000:]}")
    return res


def _run_in_process(argv, cwd) -> None:
    """``argv`` (``vtc ...``) through ``vtc_drake.cli.main`` in this process, in ``cwd``, its
    stdin empty (as a subprocess's ``DEVNULL``) and its output captured for the message; the
    environment is the caller's (:func:`test_each_command_block_runs` sets the subprocesses'
    one in ``os.environ``)."""
    from vtc_drake.cli import main

    out, err, here = io.StringIO(), io.StringIO(), os.getcwd()
    with open(os.devnull) as devnull:
        stdin = sys.stdin
        try:
            os.chdir(cwd)
            sys.stdin = devnull
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    code = main(argv[1:])
                except SystemExit as e:  # argparse's --version (0) or a usage error (2)
                    code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        finally:
            sys.stdin = stdin
            os.chdir(here)
    assert code == 0, (
        f"`{shlex.join(argv)}` (in process) exited {code}\nstderr:\n{err.getvalue()}\n"
        f"stdout (end):\n{out.getvalue()[-2000:]}")


def _start(argv, cwd, env) -> subprocess.Popen:
    """``argv`` in the background; a servo once it answers (what the README's comment
    says: ``vtc serve`` warms the kernels up, then answers)."""
    p = subprocess.Popen(argv, cwd=cwd, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL)
    if argv[1] == "serve":
        printed = []
        while "warmed up" not in (line := p.stdout.readline()):
            printed.append(line)
            assert line, f"`{shlex.join(argv)}` ended before it was ready:\n{''.join(printed)}"
    return p


def _run_block(code: str, cwd: Path, env: dict) -> int:
    """The block's commands, bounded; a background command is waited for after the next
    foreground one. The first command run and each background one as a subprocess of the
    installed ``vtc``, the others in this process (:func:`_run_in_process`). The number of
    commands run."""
    vtc = shutil.which("vtc", path=str(BIN))
    assert vtc, f"no vtc beside {sys.executable}"
    port, ran, background = _free_port(), 0, []
    try:
        for _, argv, bg, skipped in commands(code):
            if skipped:
                continue  # for the reason in SKIPPED
            argv = [vtc] + bounded(argv, port)[1:]
            ran += 1
            if bg:
                background.append((argv, _start(argv, cwd, env)))
                continue
            if ran == 1:  # the console entry point, as the README shows it
                _run(argv, cwd, env)
            else:
                _run_in_process(argv, cwd)
            for a, p in background:
                printed, _ = p.communicate(timeout=60)
                assert p.returncode == 0, f"`{shlex.join(a)}` exited {p.returncode}:\n{printed}"
            background = []
        assert not background, "a background command with nothing after it"
    finally:
        for _, p in background:
            if p.poll() is None:
                p.kill()
                p.wait()
    return ran


N_BASH = len(fenced("bash"))
COMMAND_IDS = [f"{'bash' if i < N_BASH else 'indented'}-line{n}"
               for i, (n, _) in enumerate(COMMANDS)]


@pytest.mark.slow
@pytest.mark.parametrize("line,code", COMMANDS, ids=COMMAND_IDS)
def test_each_command_block_runs(line, code, tmp_path, monkeypatch):
    """Each ``vtc`` command of the block, bounded (:func:`bounded`), in a temporary folder
    holding the README's scenario as ``my_scenario.yaml``; the commands run in this process
    see the subprocesses' environment."""
    (tmp_path / "my_scenario.yaml").write_text(SCENARIO_YAML)
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    env.pop("VTC_PROGRESS", None)
    monkeypatch.setenv("PATH", env["PATH"])
    monkeypatch.delenv("VTC_PROGRESS", raising=False)
    ran = _run_block(code, tmp_path, env)
    if not ran:  # every command skipped, each for its reason
        reasons = [skipped for *_, skipped in commands(code)]
        assert reasons and all(reasons), line
        pytest.skip("; ".join(dict.fromkeys(reasons)))


def test_every_readme_command_is_run_or_skipped_and_its_flags_exist():
    """Fast (not slow): every command is ``vtc`` or skipped for a reason in ``SKIPPED``, and
    each ``vtc`` command's flags, bounded or as written, are ones ``vtc`` knows (a skipped
    ``vtc reproduce`` included)."""
    from vtc_drake.cli import build_parser

    parser = build_parser()
    seen = 0
    for _, code in COMMANDS:
        for _, argv, _, skipped in commands(code):
            assert skipped is None or skipped in SKIPPED.values()
            if argv is None:
                continue
            for a in (argv[1:], bounded(argv, 9000)[1:]):
                if a != ["--version"]:
                    parser.parse_args(a)  # an unknown flag or choice exits 2
            seen += 1
    assert seen >= 10
