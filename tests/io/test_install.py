"""A non-editable install runs ``vtc reproduce``: the wheel built from this tree, installed in a
fresh venv, reproduces the paper from a folder that is not the checkout.

Nothing of the checkout is on the installed run's path: the wheel is built from a copy of the
sources, the venv is new and its ``vtc_drake`` and ``analysis`` are checked to be the wheel's
(under the new venv), the run's working directory is an empty folder and ``PYTHONPATH`` is
cleared. The dependencies (Drake, NumPy, ...) come from this project's venv by a path line in
the new venv (``deps.pth``, written after the wheel is installed, so pip sees only the new
venv): a path line only adds the folder, it runs none of that folder's ``.pth`` files, so the
editable install of the checkout there is not loaded. So a data file missing from the package
data (a scenario, a URDF, a template) fails here.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: files of the wheel each experiment or page needs (package data)
PACKAGE_DATA = ["vtc_drake/studies/templates/index.html.j2",
                "analysis/report/templates/report.html.j2",
                "vtc_drake/config/scenarios/contact-task.yaml",
                "vtc_drake/config/scenarios/cluttered-7dof.yaml",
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


@pytest.mark.slow
def test_vtc_reproduce_runs_from_a_wheel_installed_in_a_fresh_venv(tmp_path):
    src = _copy_sources(tmp_path / "src")
    wheels = tmp_path / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
          "-w", wheels, src], cwd=tmp_path, timeout=600)
    (wheel,) = wheels.glob("vtc_drake-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert not [p for p in PACKAGE_DATA if p not in names], sorted(names)
    data = {f.relative_to(src).as_posix() for pkg in ("vtc_drake", "analysis")
            for f in (src / pkg).rglob("*") if f.is_file() and f.suffix != ".py"}
    assert not sorted(data - names)  # every data file of the packages is package data
    assert "vtc_drake/studies/paper/contact_task.py" in names
    assert not [n for n in names if n.startswith(("diagrams/", "tests/"))]

    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", venv], timeout=300)
    py = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    _run([py, "-m", "pip", "install", "--no-deps", "--no-index", "-q", wheel], env=env,
         cwd=tmp_path, timeout=300)
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                     env=env, cwd=tmp_path).stdout.strip())
    assert site.is_relative_to(venv)
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")

    work = tmp_path / "elsewhere"
    work.mkdir()
    where = _run([py, "-c", "import analysis, vtc_drake, vtc_drake.studies.paper as p; "
                  "print(vtc_drake.__file__); print(analysis.__file__); print(p.__file__)"],
                 env=env, cwd=work).stdout.split()
    assert len(where) == 3
    for f in where:
        assert Path(f).resolve().is_relative_to(site.resolve()), where
        assert not Path(f).resolve().is_relative_to(ROOT), where

    out = work / "rep"
    res = _run([venv / "bin" / "vtc", "reproduce", "--quick", "--out", out], env=env, cwd=work,
               timeout=1200)
    assert (out / "index.html").is_file(), res.stdout[-2000:]
    claims = json.loads((out / "claims.json").read_text())
    assert claims["quick"] is True and len(claims["claims"]) >= 8
    assert all(r["holds"] for r in claims["claims"]), [r for r in claims["claims"]
                                                       if not r["holds"]]
    page = (out / "index.html").read_text()
    assert "claims-table" in page and "contact_task/fig3_contact_task.svg" in page
    assert sorted(os.listdir(work)) == ["rep"]  # nothing written beside it
