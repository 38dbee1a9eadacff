"""A sweep's folder: the table of its rows, the parts, the manifest.

The folder (``out``): ``results.parquet`` (one row per case, sorted by ``case``, the spec in
the file's metadata), ``sweep.json`` (the sweep's definition, status and counts), ``figures/``
and ``index.html`` (:mod:`vtc_drake.studies.sweep.figures`). Finished batches are saved as
they come (``parts/``, atomic files), so an interrupted or killed sweep resumes: the cases
already in :func:`read_results`' table are skipped.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from vtc_drake.errors import ConfigError

from .spec import SweepSpec

__all__ = ["RESULTS", "MANIFEST", "PARTS", "part_files", "write_table", "read_results",
           "read_manifest", "write_manifest", "check_folder"]

RESULTS = "results.parquet"
MANIFEST = "sweep.json"
PARTS = "parts"


def part_files(out: Path) -> list[Path]:
    """The finished batches' files in ``out/parts`` (none without the folder), by name."""
    parts = Path(out) / PARTS
    return sorted(parts.glob("*.parquet")) if parts.is_dir() else []


def write_table(rows_or_df, path: Path, spec: SweepSpec | None = None) -> Path:
    """A Parquet file written atomically (a temporary beside it, renamed)."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    from vtc_drake.files import tmp_prefix

    df = rows_or_df if isinstance(rows_or_df, pd.DataFrame) else pd.DataFrame(rows_or_df)
    table = pa.Table.from_pandas(df, preserve_index=False)
    if spec is not None:
        meta = dict(table.schema.metadata or {})
        meta[b"vtc_sweep"] = json.dumps(spec.as_dict(), default=str).encode()
        table = table.replace_schema_metadata(meta)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=tmp_prefix(path.name), dir=path.parent)
    os.close(fd)
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_results(out) -> Any:
    """The sweep's table (a pandas DataFrame): ``results.parquet`` and any finished batches
    not yet merged into it (an interrupted sweep's), one row per case, sorted by ``case``."""
    import pandas as pd

    out = Path(out)
    frames = []
    if (out / RESULTS).exists():
        frames.append(pd.read_parquet(out / RESULTS))
    frames += [pd.read_parquet(p) for p in part_files(out)]
    frames = [f for f in frames if len(f)]
    if not frames:
        return pd.DataFrame()
    df = pd.concat(frames, ignore_index=True)
    df = df.drop_duplicates("key", keep="last").sort_values("case").reset_index(drop=True)
    return df


def read_manifest(out: Path) -> dict | None:
    """The folder's ``sweep.json`` (None without one)."""
    p = Path(out) / MANIFEST
    if not p.exists():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        raise ConfigError(f"{p}: not a sweep manifest (unreadable JSON); use another --out")


def write_manifest(out: Path, manifest: dict) -> Path:
    """``sweep.json`` written atomically."""
    from vtc_drake.files import atomic_write_text, to_jsonable

    return atomic_write_text(Path(out) / MANIFEST, json.dumps(to_jsonable(manifest), indent=2))


def check_folder(out: Path, spec: SweepSpec) -> None:
    """The folder is new, empty, or holds this same sweep (to resume)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {str(out)!r} is a file, not a folder")
    m = read_manifest(out)
    if m is None:
        if out.exists() and any(p for p in out.iterdir() if not p.name.startswith(".")):
            raise ConfigError(f"--out {str(out)!r} is not empty and holds no sweep: give a new "
                              "or empty folder")
        return
    if m.get("fingerprint") != spec.fingerprint():
        old = m.get("spec", {})
        new = spec.as_dict()
        diff = [k for k in new if json.dumps(old.get(k), sort_keys=True, default=str)
                != json.dumps(new[k], sort_keys=True, default=str)]
        raise ConfigError(f"--out {str(out)!r} holds another sweep (it differs in: "
                          f"{', '.join(diff) or 'its definition'}); resume it with the same "
                          "command, or give a new folder")
