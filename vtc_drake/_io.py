"""Atomic file output: write to a temporary file in the target folder, then rename."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["atomic_write_bytes", "atomic_write_text"]


def atomic_write_bytes(path: Path | str, data: bytes) -> Path:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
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
    numbers (``[re, im]``), dataclasses and paths. Non-finite floats become ``"inf"``/``"nan"``
    strings (``nonfinite="string"``, so an infinite bound stays readable) or ``null``."""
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
        return str(v) if nonfinite == "string" else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, Path):
        return str(x)
    if dc.is_dataclass(x) and not isinstance(x, type):
        return rec({f.name: getattr(x, f.name) for f in dc.fields(x)})
    return x
