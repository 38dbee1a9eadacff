"""What produced an output: the commit (and whether it had uncommitted changes), the
versions, the platform, the date."""

from __future__ import annotations

import datetime
import platform
import subprocess
import sys
from pathlib import Path

__all__ = ["provenance", "version_string"]


def version_string() -> str:
    """``vtc-drake X (drake Y, python Z)``, from the installed packages' metadata."""
    from importlib.metadata import PackageNotFoundError, version

    def v(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return "not installed"

    return (f"vtc-drake {v('vtc-drake')} (drake {v('drake')}, python "
            f"{sys.version.split()[0]})")


def provenance() -> dict:
    """The checkout's commit (None when this is not a git checkout, e.g. an installed
    package), whether it had uncommitted changes, the package, Drake's and Python's versions,
    the platform and the date (UTC)."""
    from importlib.metadata import version as _v

    root = Path(__file__).resolve().parents[1]
    commit, dirty = None, None
    if (root / ".git").exists():
        try:
            commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                                    capture_output=True, text=True, timeout=10,
                                    check=True).stdout.strip() or None
            dirty = bool(subprocess.run(["git", "-C", str(root), "status", "--porcelain"],
                                        capture_output=True, text=True, timeout=10,
                                        check=True).stdout.strip())
        except (OSError, subprocess.SubprocessError):
            pass
    return {"commit": commit, "uncommitted_changes": dirty, "versions": version_string(),
            "drake": _v("drake"), "python": sys.version.split()[0],
            "platform": platform.platform(),
            "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
