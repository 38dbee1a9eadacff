"""A non-editable install runs ``vtc reproduce``: the wheel built from this tree, installed in a
fresh venv, reproduces the paper from a folder that is not the checkout.

Nothing of the checkout is on the installed run's path: the wheel is built from a copy of the
sources, the venv is new and its ``vtc_drake`` and ``analysis`` are checked to be the wheel's
(under the new venv), the run's working directory is an empty folder and ``PYTHONPATH`` is
cleared. The dependencies (Drake, NumPy, ...) come from this project's venv by a path line in
the new venv (``deps.pth``, written after the wheel is installed, so pip sees only the new
venv): a path line only adds the folder, it runs none of that folder's ``.pth`` files, so the
editable install of the checkout there is not loaded. So a data file missing from the package
data (a scenario, a URDF, a template) fails here. Only numba's cache of the compiled kernels is
copied from the checkout into the install (:func:`_prefill_numba_cache`): kernels compiled there
from the same source are loaded, not compiled again.

The paper is reproduced once per session, by this install: :func:`installed_run` (``vtc
reproduce --quick --full``), whose folder ``tests/io/test_reproduce.py`` checks too (its
``reproduced`` fixture). The build, the install and the run are each made once per session by
a function of this module (:func:`built`, :func:`installed`, :func:`installed_run`), not by
fixtures, so that both test modules share them: a fixture is seen only by the module defining
it (and below), and a conftest module in ``tests/io`` would take the module name ``conftest`` from
``tests/conftest.py``, whose helpers the io tests import (``from conftest import ...``).
Under ``pytest -n 2`` "once per session" is once per worker, and the modules that use these
runs are one unit of work, on one worker (``SHARED_RUNS`` in ``tests/conftest.py``).
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: files of the wheel each experiment or page needs (package data)
PACKAGE_DATA = ["vtc_drake/studies/templates/index.html.j2",
                "analysis/report/templates/report.html.j2",
                "vtc_drake/scenarios/contact-task.yaml",
                "vtc_drake/scenarios/cluttered-7dof.yaml",
                "vtc_drake/models/arm7.urdf"]


def _copy_sources(dst: Path) -> Path:
    """What the build reads (pyproject, README, the packages), without caches or egg-info:
    the build writes its ``build/`` and egg-info there, not in the checkout."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", ".vtc-tmp*")
    dst.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, dst / name)
    for lic in ROOT.glob("LICEN[CS]E*"):
        shutil.copy2(lic, dst / lic.name)
    for pkg in ("vtc_drake", "analysis"):
        shutil.copytree(ROOT / pkg, dst / pkg, ignore=ignore)
    return dst


def _run(cmd, **kw) -> subprocess.CompletedProcess:
    res = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, check=False,
                         **kw)
    assert res.returncode == 0, (f"{cmd}\nstdout:\n{res.stdout[-3000:]}\n"
                                 f"stderr:\n{res.stderr[-3000:]}")
    return res


def _once_per_session(make):
    """``make(tmp_path_factory)`` run once per session (the factory is the session's): later
    calls return its result, or raise its error again (a failed build is not retried by each
    test that needs it)."""
    done: dict[int, tuple[bool, object]] = {}

    @functools.wraps(make)
    def once(tmp_path_factory):
        key = id(tmp_path_factory)
        if key not in done:
            try:
                done[key] = (True, make(tmp_path_factory))
            except Exception as exc:
                done[key] = (False, exc)
                raise
        ok, value = done[key]
        if not ok:
            raise value
        return value

    return once


@dataclass(frozen=True)
class Built:
    src: Path  #: the copy of the sources the wheel is built from
    wheel: Path


@dataclass(frozen=True)
class Installed:
    wheel: Path
    venv: Path
    site: Path  #: the new venv's site-packages, where the wheel is installed
    env: dict  #: the environment of every command run in the new venv
    where: list  #: ``vtc_drake``'s, ``analysis``'s and ``vtc_drake.studies.paper``'s files

    @property
    def python(self) -> Path:
        return self.venv / "bin" / "python"


@dataclass(frozen=True)
class Run:
    work: Path  #: the empty folder (not the checkout) ``vtc reproduce`` ran in
    out: Path  #: its ``--out``
    stdout: str
    stderr: str


@_once_per_session
def built(tmp_path_factory) -> Built:
    """The wheel of a copy of this tree (``pip wheel --no-deps``), once per session."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = _copy_sources(tmp / "src")
    wheels = tmp / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
          "-w", wheels, src], cwd=tmp, timeout=600)
    (wheel,) = wheels.glob("vtc_drake-*.whl")
    return Built(src, wheel)


@_once_per_session
def installed(tmp_path_factory) -> Installed:
    """:func:`built`'s wheel installed (``--no-deps``, no index) in a new venv whose
    ``deps.pth`` adds this project's site-packages; once per session."""
    wheel = built(tmp_path_factory).wheel
    tmp = tmp_path_factory.mktemp("venv")
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", venv], timeout=300)
    py = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    _run([py, "-m", "pip", "install", "--no-deps", "--no-index", "-q", wheel], env=env,
         cwd=tmp, timeout=300)
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                     env=env, cwd=tmp).stdout.strip())
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    probe = tmp_path_factory.mktemp("probe")  # an empty folder, not the checkout
    where = _run([py, "-c", "import analysis, vtc_drake, vtc_drake.studies.paper as p; "
                  "print(vtc_drake.__file__); print(analysis.__file__); print(p.__file__)"],
                 env=env, cwd=probe).stdout.split()
    return Installed(wheel, venv, site, env, where)


def _prefill_numba_cache(src: Path, site: Path) -> int:
    """Copy the checkout's numba cache of the compiled equations (``vtc_drake/servo/
    __pycache__``) beside the installed copy of the same source, so that the installed run
    loads the kernels instead of compiling them again (about a minute of the run).

    An index (``*.nbi``) holds the stamp of the source it was compiled from, and numba uses its
    entries only when the installed file has that stamp, else it compiles the kernel itself:
    numba 0.68 stamps the file's contents (a SHA-256), older versions its time and size, so the
    installed ``equations.py`` is given the time of the copy the wheel was built from (``src``,
    whose time is the checkout's). An entry compiled from an edited checkout is not used. The
    data files (``*.nbc``) are copied before the indexes: numba writes an entry's index before
    its data, so an entry copied before its data was written finds no data file, and numba
    compiles it. Returns the number of files copied."""
    cache = ROOT / "vtc_drake" / "servo" / "__pycache__"
    dst = site / "vtc_drake" / "servo" / "__pycache__"
    st = (src / "vtc_drake" / "servo" / "equations.py").stat()
    os.utime(site / "vtc_drake" / "servo" / "equations.py", ns=(st.st_atime_ns, st.st_mtime_ns))
    if not cache.is_dir():
        return 0
    dst.mkdir(exist_ok=True)
    n = 0
    for pattern in ("*.nbc", "*.nbi"):
        for f in sorted(cache.glob(pattern)):
            try:
                shutil.copyfile(f, dst / f.name)
                n += 1
            except FileNotFoundError:  # replaced meanwhile by another process of the checkout
                pass
    return n


@_once_per_session
def installed_run(tmp_path_factory) -> Run:
    """``vtc reproduce --quick --full --out rep`` by :func:`installed`'s ``vtc``, run in an empty
    folder outside the checkout, with the checkout's numba cache copied in first
    (:func:`_prefill_numba_cache`); once per session."""
    inst = installed(tmp_path_factory)
    _prefill_numba_cache(built(tmp_path_factory).src, inst.site)
    work = tmp_path_factory.mktemp("elsewhere")
    out = work / "rep"
    res = _run([inst.venv / "bin" / "vtc", "reproduce", "--quick", "--full", "--out", out],
               env=inst.env, cwd=work, timeout=1800)
    return Run(work, out, res.stdout, res.stderr)


# ------------------------------------------------------------------ the wheel


@pytest.mark.slow
def test_the_wheel_holds_every_data_file_of_the_packages_and_nothing_else(tmp_path_factory):
    b = built(tmp_path_factory)
    names = set(zipfile.ZipFile(b.wheel).namelist())
    assert not [p for p in PACKAGE_DATA if p not in names], sorted(names)
    data = {f.relative_to(b.src).as_posix() for pkg in ("vtc_drake", "analysis")
            for f in (b.src / pkg).rglob("*") if f.is_file() and f.suffix != ".py"}
    assert not sorted(data - names)  # every data file of the packages is package data
    assert "vtc_drake/studies/paper/contact_task.py" in names
    assert not [n for n in names if n.startswith(("diagrams/", "tests/"))]


@pytest.mark.slow
def test_the_fresh_venv_imports_the_wheel_not_the_checkout(tmp_path_factory):
    inst = installed(tmp_path_factory)
    assert inst.site.is_relative_to(inst.venv)
    assert len(inst.where) == 3
    for f in inst.where:
        assert Path(f).resolve().is_relative_to(inst.site.resolve()), inst.where
        assert not Path(f).resolve().is_relative_to(ROOT), inst.where


# ------------------------------------------------------------------ its run


@pytest.mark.slow
def test_vtc_reproduce_runs_from_the_installed_wheel_and_its_claims_hold(tmp_path_factory):
    run = installed_run(tmp_path_factory)
    assert (run.out / "index.html").is_file(), run.stdout[-2000:]
    claims = json.loads((run.out / "claims.json").read_text())
    assert claims["quick"] is True and claims["full"] is True and len(claims["claims"]) >= 8
    assert all(r["holds"] for r in claims["claims"]), [r for r in claims["claims"]
                                                       if not r["holds"]]
    page = (run.out / "index.html").read_text()
    assert "claims-table" in page and "contact_task/fig3_contact_task.svg" in page
    assert sorted(os.listdir(run.work)) == ["rep"]  # nothing written beside it
