"""Atomic output: a file is written to a temporary beside it and renamed; a run's folder is
written as a temporary folder beside it and renamed into place with its manifest
(:class:`OutputFolder`), so a reader sees the old run or the whole new one, never a mix."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from vtc_drake.errors import OutputError

__all__ = ["OutputError", "OutputFolder", "atomic_write_bytes", "atomic_write_text",
           "check_output_file", "clean_stale", "progress_bar"]


def progress_bar(desc: str, total: int | None = None, *, unit: str = "step", initial: int = 0,
                 show: bool | None = None, **kw):
    """A tqdm bar on stderr when it is a terminal (or ``VTC_PROGRESS=1``; ``show`` decides
    when given), else a silent one: the step lines on stdout are the log either way."""
    import sys

    from tqdm import tqdm

    if show is None:
        show = sys.stderr.isatty() or os.environ.get("VTC_PROGRESS") == "1"
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, file=sys.stderr,
                disable=not show, dynamic_ncols=True, leave=False, **kw)


#: every temporary this package makes is named ``.<target>.vtc-tmp-<pid>-<random>``
TMP_TAG = ".vtc-tmp-"


def tmp_prefix(name: str) -> str:
    return f".{name}{TMP_TAG}{os.getpid()}-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale(folder: Path | str, *, max_age_s: float = 86400.0) -> list[Path]:
    """Remove the temporaries a killed run left in ``folder`` (``.*.vtc-tmp-<pid>-*`` whose
    process is gone, or older than ``max_age_s``); returns what was removed."""
    import shutil
    import time

    folder = Path(folder)
    gone = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return gone
    for p in entries:
        name = p.name
        if not (name.startswith(".") and TMP_TAG in name):
            continue
        try:
            pid = int(name.split(TMP_TAG, 1)[1].split("-", 1)[0])
        except ValueError:
            continue
        try:
            old = time.time() - p.lstat().st_mtime > max_age_s
        except OSError:
            continue
        if pid == os.getpid() or (_alive(pid) and not old):
            continue
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            gone.append(p)
        except OSError:
            pass
    return gone




def check_output_file(path: Path | str, what: str) -> Path:
    """``path`` can be written as a file: it is not a directory, its parent is (or can be) a
    writable directory. Raises :class:`OutputError` naming ``what`` and the path."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{what}={str(path)!r} is a directory, not a file")
    _check_folder(path.parent, what, path)
    return path


def _check_folder(folder: Path, what: str, shown: Path) -> None:
    for p in [folder, *folder.parents]:
        if p.exists():
            if not p.is_dir():
                raise OutputError(f"{what}={str(shown)!r}: {str(p)!r} is a file, not a folder")
            if not os.access(p, os.W_OK | os.X_OK):
                raise OutputError(f"{what}={str(shown)!r}: {str(p)!r} is not writable")
            return


def atomic_write_bytes(path: Path | str, data: bytes) -> Path:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=tmp_prefix(path.name), suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the usual file mode
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(path: Path | str, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def to_jsonable(x, *, nonfinite: str = "string"):
    """Plain-JSON form of nested results: dicts, lists, numpy arrays and scalars, complex
    numbers (``[re, im]``), dataclasses and paths. NaN (a value that is not defined: no
    crossover, no certificate) becomes ``null``; ±inf becomes ``"inf"``/``"-inf"``
    (``nonfinite="string"``, so an infinite bound stays readable) or ``null``."""
    import dataclasses as dc
    import math

    import numpy as np

    rec = lambda v: to_jsonable(v, nonfinite=nonfinite)  # noqa: E731
    if isinstance(x, dict):
        return {str(k): rec(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [rec(v) for v in x]
    if isinstance(x, np.ndarray):
        return rec(x.tolist())
    if isinstance(x, (complex, np.complexfloating)):
        return [rec(float(np.real(x))), rec(float(np.imag(x)))]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        if math.isfinite(v):
            return v
        return str(v) if nonfinite == "string" and not math.isnan(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, Path):
        return str(x)
    if dc.is_dataclass(x) and not isinstance(x, type):
        return rec({f.name: getattr(x, f.name) for f in dc.fields(x)})
    return x


MANIFEST = "run.json"


class OutputFolder:
    """A run's output folder, written as one unit.

    Construction checks the path before any work starts (:class:`OutputError`: a file where
    the folder should be, a parent that is a file or not writable, an existing folder that is
    not a previous run's, i.e. holds files but no ``run.json``) and removes the temporaries of
    killed runs beside it. The files go into :attr:`tmp` (``.<name>.vtc-tmp-<pid>-*``);
    :meth:`commit` writes the manifest ``run.json`` (``status``, the files, ``info``) last and
    swaps the folder into place (the old run, if any, is removed after the rename);
    :meth:`discard` drops it. Used as a context manager, an exception discards.
    """

    def __init__(self, path: Path | str, what: str = "--out"):
        self.shown = Path(path)
        # a symlink to a folder: the run replaces the folder it points to
        self.path = Path(os.path.realpath(path)) if Path(path).is_symlink() else Path(path)
        self.what = what
        p = self.path
        if p.exists() and not p.is_dir():
            raise OutputError(f"{what}={str(p)!r} is a file, not a folder")
        _check_folder(p.parent if not p.exists() else p, what, p)
        if p.is_dir():
            try:
                entries = [e for e in p.iterdir() if not (e.name.startswith(".") and TMP_TAG in e.name)]
            except OSError as e:
                raise OutputError(f"{what}={str(p)!r} cannot be read: {e.strerror}") from None
            if entries and not _is_run(p):
                raise OutputError(f"{what}={str(p)!r} holds files that are not a vtc run's (no "
                                  f"{MANIFEST}); give an empty or new folder")
            foreign = _foreign_files(p) if entries else []
            if foreign:
                shown = ", ".join(foreign[:3]) + (" ..." if len(foreign) > 3 else "")
                raise OutputError(f"{what}={str(p)!r} holds {shown}, not part of the run there "
                                  "(a new run replaces the whole folder): move it, or give "
                                  "another folder")
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            clean_stale(p.parent)
            self.tmp = Path(tempfile.mkdtemp(prefix=tmp_prefix(p.name), dir=p.parent))
        except OSError as e:
            raise OutputError(f"{what}={str(p)!r} cannot be created: {e.strerror}") from None
        self.done = False

    def file(self, name: str) -> Path:
        """Where ``name`` goes while the run is written (inside :attr:`tmp`)."""
        return self.tmp / name

    def final(self, tmp_path: Path | str) -> Path:
        """Where a file written under :attr:`tmp` ends up."""
        return self.path / Path(tmp_path).relative_to(self.tmp)

    def commit(self, status: str = "complete", **info) -> Path:
        import json
        import shutil

        files = sorted(str(f.relative_to(self.tmp)) for f in self.tmp.rglob("*") if f.is_file())
        manifest = {"status": status, "files": files, **info}
        atomic_write_text(self.tmp / MANIFEST, json.dumps(manifest, indent=1, default=str) + "\n")
        os.chmod(self.tmp, 0o777 & ~_umask())
        old = None
        if self.path.exists():
            old = Path(tempfile.mkdtemp(prefix=tmp_prefix(self.path.name) + "old-",
                                        dir=self.path.parent))
            os.rmdir(old)
            os.rename(self.path, old)
        os.rename(self.tmp, self.path)
        self.done = True
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.path

    def discard(self) -> None:
        import shutil

        if not self.done:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.done = True

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self.discard()
        return False


def _foreign_files(p: Path) -> list[str]:
    """The files in a previous run's folder that its manifest does not list (with no manifest:
    that no vtc command writes)."""
    import json

    have = sorted(str(f.relative_to(p)) for f in p.rglob("*")
                  if f.is_file() and not any(TMP_TAG in part for part in f.parts))
    try:
        listed = set(json.loads((p / MANIFEST).read_text())["files"]) | {MANIFEST}
    except (OSError, ValueError, KeyError, TypeError):
        return [f for f in have if "/" not in f and f not in KNOWN_FILES]
    return [f for f in have if f not in listed]


#: the files a vtc command writes at the top of its folder (before manifests)
KNOWN_FILES = {"log.csv", "log.partial.csv", "scenario.yaml", "report.json", "report.html",
               "index.html", "claims.json", MANIFEST}


def _is_run(p: Path) -> bool:
    """A folder a vtc command wrote: its manifest, or (before manifests) its known files."""
    known = ({MANIFEST}, {"log.csv", "scenario.yaml"}, {"report.json", "report.html"},
             {"index.html", "claims.json"})
    return any(all((p / f).is_file() for f in k) for k in known)


def _umask() -> int:
    u = os.umask(0)
    os.umask(u)
    return u
