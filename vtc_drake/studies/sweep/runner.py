"""Running a sweep's cases: one case's row, a batch of them (a Dask task), the whole sweep.

Each case is simulated and/or analysed, and its metrics (:mod:`~vtc_drake.studies.sweep.metrics`) become one row of
the sweep's table (:mod:`~vtc_drake.studies.sweep.store`), with its parameters, seed, status and wall time; a case
that fails is a row with its error.

Where it runs (:func:`run_sweep`): a Dask ``LocalCluster`` of ``workers`` processes (default),
a running Dask scheduler (``scheduler="tcp://host:8786"``), or in this process
(``serial=True``). Tasks carry plain data (the base scenario as YAML, the cases' overrides):
each worker builds its own diagrams (pydrake objects do not pickle). Cases go in batches, so
that a 0.5 s case is not dominated by scheduling. A worker that dies has its batch run again
elsewhere (Dask reschedules it); a batch whose worker dies repeatedly is split, and a case that
kills its worker on its own is a failed row.
"""

from __future__ import annotations

import dataclasses as dc
import itertools
import math
import os
import socket
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from vtc_drake.errors import ConfigError

from .figures import write_figures
from .metrics import CaseData, Metric, resolve_metrics
from .spec import Case, SweepSpec, case_scenario, cases
from .store import (
    PARTS,
    RESULTS,
    check_folder,
    part_files,
    read_manifest,
    read_results,
    write_manifest,
    write_table,
)

__all__ = ["run_case", "run_batch", "run_sweep", "SweepSummary", "auto_batch_size",
           "local_cluster"]


# ---------------------------------------------------------------------------------------------
# running cases


def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def run_case(spec: SweepSpec, case: Case, metrics: Sequence[Metric]) -> dict:
    """One case's row: ``case``, ``key``, the swept values, ``sample``, ``seed``, ``status``
    (``ok`` or ``failed``), ``error``, the metrics' columns, ``wall_time`` and ``worker``.
    Never raises for the case's own faults (a Ctrl-C still stops it)."""
    from vtc_drake.loop.guard import SimulationInterrupted, SimulationStopped
    from vtc_drake.loop.simulate import simulate

    t0 = time.perf_counter()
    row: dict[str, Any] = {"case": case.index, "key": case.key, **dict(case.values),
                           "sample": case.sample, "seed": case.seed}
    for m in metrics:
        row.update({c: math.nan for c in m.columns})
    try:
        s = case_scenario(spec, case)
        data = CaseData(s)
        if any(m.needs == "simulation" for m in metrics):
            try:
                data.result = simulate(s, backend=spec.backend)
            except SimulationInterrupted:
                raise KeyboardInterrupt from None
            except SimulationStopped as stop:  # diverged, timed out: its partial log
                data.result = stop.result
        for m in metrics:
            got = m.fn(data)
            extra = set(got) - set(m.columns)
            if extra:
                raise RuntimeError(f"metric {m.name!r} returned columns it did not declare: "
                                   f"{sorted(extra)}")
            row.update(got)
        row.update(status="ok", error="")
    except KeyboardInterrupt:
        raise
    except Exception as e:  # noqa: BLE001 - the case's fault is its row
        row.update(status="failed", error=f"{type(e).__name__}: {' '.join(str(e).split())}"[:500])
    row["wall_time"] = time.perf_counter() - t0
    row["worker"] = _worker_name()
    return row


def run_batch(spec: SweepSpec, batch: Sequence[Case], metrics: Sequence[Metric]) -> list[dict]:
    """The rows of a batch of cases (a Dask task)."""
    return [run_case(spec, c, metrics) for c in batch]


# ---------------------------------------------------------------------------------------------
# the sweep


@dc.dataclass
class SweepSummary:
    """What :func:`run_sweep` did: the folder, the table, how many cases there are, how many
    were computed now and skipped (already in the table), how many failed, the status
    (``complete`` or ``interrupted``), the wall time, the dashboard's address."""

    out: Path
    table: Any
    cases: int
    computed: int
    skipped: int
    failed: int
    status: str
    wall_time: float
    dashboard: str = ""
    workers: int = 0
    batch_size: int = 0
    figures: list = dc.field(default_factory=list)


def auto_batch_size(n: int, workers: int) -> int:
    """Cases per task: about 8 tasks per worker (balance, and little lost to a dead worker),
    at most 16 cases (a 0.5 s case: 8 s per task, progress seen often)."""
    return int(min(16, max(1, math.ceil(n / (8 * max(workers, 1))))))


def run_sweep(spec: SweepSpec, out, *, metrics: Sequence[str | Metric] | None = None,
              scheduler: str | None = None, workers: int | None = None,
              serial: bool = False, client=None, batch_size: int | None = None,
              progress: bool | None = None, figures: bool = True,
              on_batch: Callable[[list[dict]], Any] | None = None,
              say: Callable[[str], Any] | None = None) -> SweepSummary:
    """Run ``spec``'s cases not yet in ``out``'s table and write the folder.

    Where: ``client`` (a ``distributed.Client``), else ``scheduler`` (an address), else a
    ``LocalCluster`` of ``workers`` processes (default: the machine's cores), or in this
    process with ``serial``. ``metrics`` default to the spec's names; Metric objects (a
    user's) are shipped to the workers with the tasks. ``on_batch(rows)`` is called in this
    process as each batch's rows are saved (tests kill a worker from it). A Ctrl-C stops the
    sweep with what finished saved (status ``interrupted``); run it again to resume.
    """
    say = say or (lambda msg: None)
    t_start = time.perf_counter()
    ms = resolve_metrics(spec.metrics if metrics is None else metrics)
    out = Path(out)
    check_folder(out, spec)
    all_cases = cases(spec)
    done_df = read_results(out) if out.is_dir() else []
    done = set(done_df["key"]) if len(done_df) else set()
    todo = [c for c in all_cases if c.key not in done]
    skipped = len(all_cases) - len(todo)
    own = None
    if todo and not serial and client is None:  # before anything is written: a scheduler
        client, own = _connect(scheduler, workers, say)  # that is not there writes nothing
    try:
        return _run(spec, out, ms, all_cases, todo, skipped, client, serial, batch_size,
                    progress, figures, on_batch, say, scheduler, t_start)
    finally:
        if own is not None:
            _close(*own)


def _start(spec: SweepSpec, out: Path, ms: list[Metric], n_cases: int, skipped: int,
           say) -> dict:
    """The folder made ready (stale temporaries removed) and its manifest written (status
    ``running``, the earlier runs in its history); returns the manifest."""
    from vtc_drake.files import clean_stale

    out.mkdir(parents=True, exist_ok=True)
    clean_stale(out)
    if (out / PARTS).is_dir():
        clean_stale(out / PARTS)
    prov = _provenance()
    before = read_manifest(out) or {}
    # every earlier run's code, the rows of each kept: a resumed table says what made it
    history = list(before.get("history", []))
    if before.get("provenance"):
        history.append({"provenance": before["provenance"], "status": before.get("status"),
                        "computed": before.get("computed_now")})
    if skipped:
        say(f"resuming: {skipped} of {n_cases} cases are in the table already")
        changed = _code_changed(before.get("provenance", {}), prov)
        if changed:
            say(f"warning: the rows in the table were made by other code ({changed}); they are "
                "kept as they are (a new folder recomputes every case)")
    manifest = {"fingerprint": spec.fingerprint(), "spec": spec.as_dict(),
                "metrics": [{"name": m.name, "columns": list(m.columns), "needs": m.needs,
                             "doc": m.doc} for m in ms],
                "cases": n_cases, "status": "running",
                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "provenance": prov,
                "history": history}
    write_manifest(out, manifest)
    return manifest


def _merge(spec: SweepSpec, out: Path):
    """The parts and the earlier table merged into ``results.parquet`` (the parts removed);
    returns the table."""
    table = read_results(out)
    if len(table):
        write_table(table, out / RESULTS, spec)
        for p in part_files(out):
            p.unlink(missing_ok=True)
    if (out / PARTS).is_dir() and not any((out / PARTS).iterdir()):
        (out / PARTS).rmdir()
    return table


def _run(spec, out, ms, all_cases, todo, skipped, client, serial, batch_size, progress,
         figures, on_batch, say, scheduler, t_start) -> SweepSummary:
    from vtc_drake.files import progress_bar

    manifest = _start(spec, out, ms, len(all_cases), skipped, say)
    computed = failed = 0
    status = "complete"
    dashboard = ""
    nworkers = 1
    bar = progress_bar("sweep", len(all_cases), unit="case", initial=skipped, show=progress,
                       smoothing=0.05)
    part_no = itertools.count(len(part_files(out)))

    def save(rows: list[dict]) -> None:
        nonlocal computed, failed
        if not rows:
            return
        write_table(rows, out / PARTS / f"part-{next(part_no):06d}-{os.getpid()}.parquet")
        computed += len(rows)
        failed += sum(r["status"] != "ok" for r in rows)
        bar.update(len(rows))
        if on_batch is not None:
            on_batch(rows)

    try:
        if todo and serial:
            bs = batch_size or 1
            for i in range(0, len(todo), bs):
                save(run_batch(spec, todo[i:i + bs], ms))
        elif todo:
            dashboard = client.dashboard_link or ""
            if dashboard:
                say(f"Dask dashboard: {dashboard}")
            nworkers = max(len(client.scheduler_info().get("workers", {})), 1)
            bs = batch_size or auto_batch_size(len(todo), nworkers)
            _run_on_dask(client, spec, todo, ms, bs, save)
        else:
            bs = batch_size or 0
    except KeyboardInterrupt:
        status = "interrupted"
    finally:
        bar.close()
    table = _merge(spec, out)
    have = len(table)
    nfail = int((table["status"] != "ok").sum()) if have else 0
    if status == "complete" and have < len(all_cases):  # cannot happen: a bug if it does
        raise RuntimeError(f"the sweep finished with {have} of {len(all_cases)} cases")
    wall = time.perf_counter() - t_start
    figs: list[str] = []
    if figures and have and status == "complete":
        figs = write_figures(table, spec, out, ms)
    manifest.update(status=status, finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                    rows=have, failed=nfail, computed_now=computed, skipped_now=skipped,
                    wall_time_s=wall, workers=nworkers, batch_size=bs,
                    scheduler=scheduler or ("serial" if serial else "LocalCluster"),
                    figures=figs)
    write_manifest(out, manifest)
    return SweepSummary(out, table, len(all_cases), computed, skipped, nfail, status, wall,
                        dashboard, nworkers, bs, figs)


def _provenance() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    from vtc_drake.provenance import provenance

    def v(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    p = provenance()
    return {"commit": p["commit"], "uncommitted_changes": p["uncommitted_changes"],
            "python": p["python"], "vtc-drake": v("vtc-drake"), "drake": p["drake"],
            "dask": v("dask"), "distributed": v("distributed"), "host": socket.gethostname()}


def _code_changed(old: dict, new: dict) -> str:
    """What differs between the code that made a folder's rows and this one ('' if nothing
    known does): the commit, uncommitted changes, the package versions."""
    diff = [f"{k} {old.get(k)} -> {new.get(k)}" for k in ("commit", "vtc-drake", "drake")
            if old.get(k) != new.get(k)]
    if new.get("uncommitted_changes") or old.get("uncommitted_changes"):
        diff.append("uncommitted changes")
    return ", ".join(diff)


def _connect(scheduler: str | None, workers: int | None, say):
    """A client of the scheduler at ``scheduler``, or of a new LocalCluster (one process of
    one thread per worker); returns ``(client, (client, cluster))``."""
    from distributed import Client

    if scheduler:
        try:
            c = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as e:
            raise ConfigError(f"--scheduler {scheduler!r}: cannot connect ({e})") from None
        say(f"connected to the Dask scheduler at {scheduler} "
            f"({len(c.scheduler_info().get('workers', {}))} workers)")
        return c, (c, None)
    n = workers or os.cpu_count() or 1
    cluster = local_cluster(n)
    c = Client(cluster)
    say(f"started a Dask LocalCluster of {n} worker process{'es' if n != 1 else ''}")
    return c, (c, cluster)


def local_cluster(n: int, **kw):
    """A Dask ``LocalCluster`` for sweeps: ``n`` worker processes of one thread each (a case
    is one single-threaded simulation), the dashboard on a free port, the workers' statistical
    profiler off (it samples every worker's stack every 10 ms: about a tenth of a case's
    time on this machine), and its logs silenced but for critical ones: a case's own failure
    is its row, and at Ctrl-C a worker whose heartbeat meets the closing scheduler would
    otherwise print Dask's traceback to the user's terminal."""
    import logging

    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.worker.profile.enabled": False}):
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                            dashboard_address=":0", silence_logs=logging.CRITICAL, **kw)


def _close(client, cluster) -> None:
    try:
        client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _run_on_dask(client, spec: SweepSpec, todo: list[Case], ms: list[Metric], bs: int,
                 save: Callable[[list[dict]], None]) -> None:
    """Submit the batches, save each batch's rows as it finishes. A batch whose worker died
    repeatedly (``KilledWorker``) is split into single cases; a single case that did is a
    failed row."""
    from distributed import as_completed
    from distributed.client import FutureCancelledError

    try:
        from distributed import KilledWorker
    except ImportError:  # pragma: no cover - older distributed
        from distributed.scheduler import KilledWorker

    # every task carries the spec and the metrics (a few kB of plain data): a worker that
    # was restarted needs nothing from the others
    spec_f, ms_f = spec, list(ms)
    batches = [todo[i:i + bs] for i in range(0, len(todo), bs)]
    futures = {}
    ac = as_completed()
    for b in batches:
        f = client.submit(run_batch, spec_f, b, ms_f, pure=False)
        futures[f.key] = b
        ac.add(f)
    try:
        for f in ac:
            batch = futures.pop(f.key)
            try:
                rows = f.result()
            except KilledWorker as e:
                if len(batch) > 1:
                    for c in batch:
                        g = client.submit(run_batch, spec_f, [c], ms_f, pure=False)
                        futures[g.key] = [c]
                        ac.add(g)
                    continue
                rows = [_failed_row(batch[0], f"the worker running it died ({e})")]
            except FutureCancelledError:
                raise KeyboardInterrupt from None
            save(rows)
    except KeyboardInterrupt:
        for f in list(ac.futures):
            f.cancel()
        raise


def _failed_row(case: Case, error: str) -> dict:
    return {"case": case.index, "key": case.key, **dict(case.values), "sample": case.sample,
            "seed": case.seed, "status": "failed", "error": error, "wall_time": math.nan,
            "worker": ""}
