"""Sweeps and Monte Carlo studies: many cases of one scenario, run on Dask.

A sweep is a base :class:`~vtc_drake.config.Scenario` and a set of cases, each the base with
some fields overridden: the points of a grid and, for a Monte Carlo study, random draws per
grid point. Each case is simulated and/or analysed, and its metrics become one row of a
Parquet table, with its parameters, seed, status and wall time; a case that fails is a row
with its error. The package's modules, each depending only on those before it:

* :mod:`~vtc_drake.studies.sweep.metrics`: the metric registry (:data:`METRICS`, :func:`register_metric`) and the
  built-in metrics;
* :mod:`~vtc_drake.studies.sweep.spec`: the definition (:class:`SweepSpec`, its axes, draws and cases; the
  ``--grid`` and ``--random`` languages, the seeding of the draws);
* :mod:`~vtc_drake.studies.sweep.store`: the sweep's folder (``results.parquet``, ``sweep.json``, the parts of an
  unfinished sweep; :func:`read_results`);
* :mod:`~vtc_drake.studies.sweep.figures`: the figures and ``index.html`` (a Jinja2 template);
* :mod:`~vtc_drake.studies.sweep.runner`: one case's row, a batch (a Dask task), the whole sweep (:func:`run_sweep`:
  a Dask ``LocalCluster``, a running scheduler, or this process), resumable.
"""

from .figures import BOOL_LABELS, TITLES, UNITS, agreement, is_bool_column, write_figures
from .metrics import (
    GROWTH_TOLERANCE,
    HOLD_SETTLE,
    METRIC_SETS,
    METRICS,
    MIN_HOLD,
    SETTLED,
    CaseData,
    Metric,
    contact_holds,
    envelope_growth,
    register_metric,
    resolve_metrics,
)
from .runner import SweepSummary, auto_batch_size, local_cluster, run_batch, run_case, run_sweep
from .spec import (
    DISTRIBUTIONS,
    MAX_AXIS,
    MAX_CASES,
    Axis,
    Case,
    Draw,
    SweepSpec,
    case_scenario,
    cases,
    make_spec,
    parse_grid,
    parse_random,
)
from .store import MANIFEST, PARTS, RESULTS, read_results

__all__ = ["Axis", "Draw", "SweepSpec", "Case", "CaseData", "Metric", "METRICS", "METRIC_SETS",
           "register_metric", "resolve_metrics", "contact_holds", "envelope_growth",
           "parse_grid", "parse_random", "make_spec", "cases", "case_scenario", "run_case",
           "run_batch", "run_sweep", "auto_batch_size", "read_results", "SweepSummary",
           "MAX_CASES", "MAX_AXIS", "DISTRIBUTIONS", "GROWTH_TOLERANCE", "MIN_HOLD", "SETTLED",
           "HOLD_SETTLE", "RESULTS", "MANIFEST", "PARTS", "local_cluster", "write_figures",
           "agreement", "is_bool_column", "UNITS", "TITLES", "BOOL_LABELS"]
