"""Sweeps and Monte Carlo studies: many cases of one scenario, run on Dask.

A sweep is a base :class:`~vtc_drake.config.Scenario` and a set of cases. Each case is the base
with some fields overridden (by their YAML paths, as ``vtc simulate --set`` takes them): the
points of a **grid** (the product of every ``--grid`` axis) and, for a **Monte Carlo** study,
``samples`` random **draws** of the ``--random`` fields per grid point. Each case is simulated
and/or analysed, and its **metrics** (:data:`METRICS`, extensible with
:func:`register_metric`) become one row of a Parquet table, with its parameters, seed, status
and wall time; a case that fails is a row with its error.

Grid axes (``PATH=VALUES``)::

    coupling.K_vc=0.05:0.5:20        20 values from 0.05 to 0.5 (both ends included)
    walls[0].stiffness=log:1:100:9   9 values spaced evenly in log from 1 to 100
    human.damping=[0.0, 0.02, 0.1]   these values (YAML; a tagged variant works:
                                     coupling=[!VirtualCoupling {}, !TransparentCoupling {}])

A number on a per-joint list field sets every joint (``human.stiffness=2.0`` is
``[2.0, 2.0]``); index it to sweep one joint (``human.stiffness[0]=...``).

Random draws (``PATH=DIST(ARGS)`` absolute, ``PATH*=DIST(ARGS)`` a factor on the base value):
``normal(mean, std)``, ``uniform(low, high)``, ``lognormal(mu, sigma)`` (of the log),
``loguniform(low, high)``. On a per-joint list field every joint gets its own draw (a column
each: ``device.arm.masses[0]``, ...). Draw ``j`` of every case comes from
``numpy.random.default_rng([seed, j])``: reproducible, independent of how the cases are
batched or ordered, and the same draws at every grid point (common random numbers, so that
two grid points are compared on the same uncertain devices).

Where it runs (:func:`run_sweep`): a Dask ``LocalCluster`` of ``workers`` processes (default),
a running Dask scheduler (``scheduler="tcp://host:8786"``), or in this process
(``serial=True``). Tasks carry plain data (the base scenario as YAML, the cases' overrides):
each worker builds its own diagrams (pydrake objects do not pickle). Cases go in batches, so
that a 0.5 s case is not dominated by scheduling. A worker that dies has its batch run again
elsewhere (Dask reschedules it); a batch whose worker dies repeatedly is split, and a case that
kills its worker on its own is a failed row.

The folder (``out``): ``results.parquet`` (one row per case, sorted by ``case``),
``sweep.json`` (the sweep's definition, status and counts), ``figures/`` (heatmaps, histograms,
:mod:`vtc_drake.studies.sweep_figures`) and ``index.html``. Finished batches are saved as they come
(``parts/``, atomic files), so an interrupted or killed sweep resumes: run the same sweep into
the same folder, and the cases already in its table are skipped.
"""

from __future__ import annotations

import dataclasses as dc
import functools
import hashlib
import itertools
import json
import math
import os
import re
import socket
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from vtc_drake.config import Scenario
from vtc_drake.errors import ConfigError

__all__ = ["Axis", "Draw", "SweepSpec", "Case", "CaseData", "Metric", "METRICS", "METRIC_SETS",
           "register_metric", "resolve_metrics", "contact_holds", "parse_grid", "parse_random",
           "make_spec", "cases", "case_scenario", "run_case", "run_batch", "run_sweep",
           "read_results", "SweepSummary", "MAX_CASES", "GROWTH_TOLERANCE", "HOLD_SETTLE",
           "local_cluster"]

#: the most cases one sweep may have
MAX_CASES = 1_000_000
#: the most values one grid axis may have
MAX_AXIS = 10_000
#: a run is judged stable when its oscillation decays faster than this [1/s] over the hold
#: after the hand's last waypoint (or has settled, :data:`SETTLED`); a slower decay, a
#: sustained oscillation or growth is not shown stable in a finite run
GROWTH_TOLERANCE = 0.1
#: the shortest hold [s] (constant hand input up to the end of the run) whose growth rate
#: judges stability; a run without one is not judged (``stable`` empty) unless it diverged or
#: settled
MIN_HOLD = 1.0
#: a device velocity [rad/s] below which the run has settled (the envelope is at rounding)
SETTLED = 1e-7


# ---------------------------------------------------------------------------------------------
# the definition: axes, draws, the spec


@dc.dataclass(frozen=True)
class Axis:
    """One grid axis: the field's path, the override text of each value (``PATH=TEXT``) and
    each value's label in the table (a number, or the text of a non-numeric value)."""

    path: str
    texts: tuple[str, ...]
    labels: tuple[Any, ...]


@dc.dataclass(frozen=True)
class Draw:
    """One random field: ``path`` (one scalar entry), the distribution and its arguments, and
    whether the draw is a factor on the base value (``relative``, given as ``PATH*=...``)."""

    path: str
    dist: str
    args: tuple[float, ...]
    relative: bool = False
    base: float = math.nan  # the base scenario's value (for a relative draw)

    def sample(self, rng: np.random.Generator) -> float:
        a = self.args
        if self.dist == "normal":
            x = rng.normal(a[0], a[1])
        elif self.dist == "uniform":
            x = rng.uniform(a[0], a[1])
        elif self.dist == "lognormal":
            x = rng.lognormal(a[0], a[1])
        else:  # loguniform
            x = math.exp(rng.uniform(math.log(a[0]), math.log(a[1])))
        return float(x * self.base if self.relative else x)


DISTRIBUTIONS = {"normal": ("mean", "std"), "uniform": ("low", "high"),
                 "lognormal": ("mu", "sigma"), "loguniform": ("low", "high")}


@dc.dataclass(frozen=True)
class SweepSpec:
    """A sweep as plain data (what tasks carry): the base scenario as YAML, the grid axes,
    the random draws and ``samples`` per grid point, the ``seed``, the metric names, the
    simulated ``duration`` (None: the scenario's) and the simulation ``backend``."""

    scenario_yaml: str
    name: str
    grid: tuple[Axis, ...] = ()
    random: tuple[Draw, ...] = ()
    samples: int = 0
    seed: int = 0
    metrics: tuple[str, ...] = ("simulation",)
    duration: float | None = None
    backend: str = "fast"

    @property
    def num_cases(self) -> int:
        n = math.prod(len(a.texts) for a in self.grid)
        return n * (self.samples if self.random else 1)

    def as_dict(self) -> dict:
        d = dc.asdict(self)
        d["grid"] = [{"path": a.path, "texts": list(a.texts), "labels": list(a.labels)}
                     for a in self.grid]
        d["random"] = [dc.asdict(r) for r in self.random]
        return d

    @functools.cached_property
    def _fingerprint(self) -> str:
        text = json.dumps(self.as_dict(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def fingerprint(self) -> str:
        """A hash of everything that decides the cases and their rows (computed once: every
        case's scenario looks its base up by it)."""
        return self._fingerprint

    def scenario(self) -> Scenario:
        """The base scenario (cached per process: a worker reads it once per sweep)."""
        key = self.fingerprint()
        s = _BASE.get(key)
        if s is None:
            from vtc_drake.config.schema import parse_scenario

            s = parse_scenario(self.scenario_yaml, f"sweep {self.name!r}: the base scenario")
            s.validate()
            _BASE.clear()
            _BASE[key] = s
        return s


_BASE: dict[str, Scenario] = {}


@dc.dataclass(frozen=True)
class Case:
    """One case: its index in the sweep, its overrides (``PATH=VALUE`` texts), the values of
    its swept fields by column, the draw index ``sample`` (-1 without draws) and its seed
    (``[spec.seed, sample]``)."""

    index: int
    overrides: tuple[str, ...]
    values: tuple[tuple[str, Any], ...]
    sample: int = -1
    seed: int = 0

    @property
    def key(self) -> str:
        text = json.dumps([self.overrides, self.sample, self.seed])
        return hashlib.sha256(text.encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------------------------
# parsing the command line's axes and draws

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def _split_top(text: str) -> list[str]:
    """Split ``text`` at the commas outside brackets and braces."""
    out, depth, cur = [], 0, []
    for ch in text:
        if ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        if ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    out.append("".join(cur).strip())
    return out


def _resolve(s: Scenario, path: str, item: str):
    """The base scenario's value at ``path`` (the errors name the item)."""
    from vtc_drake.config.schema import path_tokens, path_step

    obj = s
    for tok in path_tokens(path, item):
        obj = path_step(obj, tok, item)
    return obj


def _is_number_list(v) -> bool:
    return isinstance(v, list) and bool(v) and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)


def _label(text: str):
    from vtc_drake.config.schema import yaml_value

    if text.startswith("!"):
        return text.split()[0][1:].split("{")[0]  # the variant's name
    try:
        v = yaml_value(text)
    except Exception:  # noqa: BLE001 - not YAML: the text is the label
        return text
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return text
    return float(v)


def parse_grid(item: str, base: Scenario) -> Axis:
    """One ``--grid PATH=VALUES`` axis against the base scenario (the path must name a field,
    every value must be valid there: each is applied to the base once)."""
    from vtc_drake.config import apply_overrides

    path, eq, spec = item.partition("=")
    path, spec = path.strip(), spec.strip()
    if not eq or not path or not spec:
        raise ConfigError(f"--grid {item!r} must be PATH=VALUES (start:stop:num, "
                          "log:start:stop:num or [v1, v2, ...])")
    current = _resolve(base, path, f"--grid {item}")
    m = re.fullmatch(rf"(log:)?({_NUMBER}):({_NUMBER}):(\S+)", spec)
    if m:
        lo, hi, num = float(m.group(2)), float(m.group(3)), m.group(4)
        if not re.fullmatch(r"\d+", num) or not 1 <= int(num) <= MAX_AXIS:
            raise ConfigError(f"--grid {item!r}: the number of values {num!r} must be an "
                              f"integer from 1 to {MAX_AXIS}")
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ConfigError(f"--grid {item!r}: start and stop must be finite")
        n = int(num)
        if n == 1 and lo != hi:
            raise ConfigError(f"--grid {item!r}: one value from {lo:g} to {hi:g}: give "
                              "start = stop, or more values")
        if m.group(1):
            if lo <= 0 or hi <= 0:
                raise ConfigError(f"--grid {item!r}: a log range needs start > 0 and stop > 0")
            vals = np.geomspace(lo, hi, n)
        else:
            vals = np.linspace(lo, hi, n)
        texts = [repr(float(v)) for v in vals]
    elif spec.startswith("["):
        if not spec.endswith("]"):
            raise ConfigError(f"--grid {item!r}: a list of values must end with ']'")
        texts = [t for t in _split_top(spec[1:-1])]
        if not texts or any(not t for t in texts):
            raise ConfigError(f"--grid {item!r}: an empty value in the list")
        if len(texts) > MAX_AXIS:
            raise ConfigError(f"--grid {item!r}: {len(texts)} values; an axis has at most "
                              f"{MAX_AXIS}")
    else:
        raise ConfigError(f"--grid {item!r}: VALUES {spec!r} must be start:stop:num, "
                          "log:start:stop:num or a list [v1, v2, ...]")
    if len(set(texts)) != len(texts):
        raise ConfigError(f"--grid {item!r}: a value appears twice")
    labels = tuple(_label(t) for t in texts)
    if any(isinstance(x, str) for x in labels):  # one type per column
        labels = tuple(str(t) if not isinstance(x, str) else x for t, x in zip(texts, labels))
    if len(set(labels)) != len(labels):  # two of one variant: the whole texts tell them apart
        labels = tuple(texts)
    # a number on a per-joint list sets every joint
    if _is_number_list(current):
        texts = [f"[{', '.join([t] * len(current))}]" if isinstance(lab, float) else t
                 for t, lab in zip(texts, labels)]
    # each value applied to the base, so that a wrong one is an error now; of a range, its
    # two ends (every field's bounds are intervals: the values between them are inside)
    for t in (texts if not m else sorted({texts[0], texts[-1]}, key=texts.index)):
        try:
            apply_overrides(base, [f"{path}={t}"])
        except ConfigError as e:
            raise ConfigError(f"--grid {item!r}: the value {t} is not valid: {e}") from None
    return Axis(path, tuple(f"{path}={t}" for t in texts), labels)


def parse_random(item: str, base: Scenario) -> list[Draw]:
    """One ``--random PATH=DIST(ARGS)`` (or ``PATH*=``, a factor) against the base scenario:
    one :class:`Draw` per scalar entry (a per-joint list field gives one per joint)."""
    path, eq, spec = item.partition("=")
    relative = path.endswith("*")
    path, spec = path.rstrip("*").strip(), spec.strip()
    if not eq or not path or not spec:
        raise ConfigError(f"--random {item!r} must be PATH=DIST(ARGS) or PATH*=DIST(ARGS), "
                          "e.g. device.arm.masses*=normal(1, 0.1)")
    m = re.fullmatch(r"(\w+)\((.*)\)", spec)
    if not m or m.group(1) not in DISTRIBUTIONS:
        known = ", ".join(f"{k}({', '.join(v)})" for k, v in DISTRIBUTIONS.items())
        raise ConfigError(f"--random {item!r}: {spec!r} must be one of {known}")
    dist = m.group(1)
    try:
        args = tuple(float(a) for a in _split_top(m.group(2)))
    except ValueError:
        raise ConfigError(f"--random {item!r}: the arguments {m.group(2)!r} must be numbers") \
            from None
    names = DISTRIBUTIONS[dist]
    if len(args) != len(names) or not all(math.isfinite(a) for a in args):
        raise ConfigError(f"--random {item!r}: {dist} takes {len(names)} finite numbers "
                          f"({', '.join(names)})")
    if dist in ("normal", "lognormal") and not args[1] > 0:
        raise ConfigError(f"--random {item!r}: {names[1]}={args[1]:g} must be > 0")
    if dist in ("uniform", "loguniform") and not args[0] < args[1]:
        raise ConfigError(f"--random {item!r}: low={args[0]:g} must be < high={args[1]:g}")
    if dist == "loguniform" and not args[0] > 0:
        raise ConfigError(f"--random {item!r}: loguniform needs low > 0")
    current = _resolve(base, path, f"--random {item}")
    if _is_number_list(current):
        paths = [(f"{path}[{i}]", float(v)) for i, v in enumerate(current)]
    elif isinstance(current, (int, float)) and not isinstance(current, bool):
        paths = [(path, float(current))]
    else:
        raise ConfigError(f"--random {item!r}: {path} is {current!r}, not a number or a "
                          "per-joint list of numbers")
    return [Draw(p, dist, args, relative, v) for p, v in paths]


def make_spec(scenario: Scenario, *, grid: Sequence[str] = (), random: Sequence[str] = (),
              samples: int = 0, seed: int = 0, metrics: Sequence[str] = ("simulation",),
              duration: float | None = None, backend: str = "fast") -> SweepSpec:
    """A :class:`SweepSpec` from the command line's texts, every axis and draw checked
    against ``scenario`` (clear errors before any work)."""
    from pydrake.common.yaml import yaml_dump_typed

    from vtc_drake.config.schema import finite

    if not isinstance(scenario, Scenario):
        raise ConfigError(f"sweep: scenario={scenario!r} must be a Scenario")
    axes = tuple(parse_grid(g, scenario) for g in grid)
    paths = [a.path for a in axes]
    if len(set(paths)) != len(paths):
        raise ConfigError(f"--grid: a field swept twice ({', '.join(paths)})")
    draws = tuple(d for r in random for d in parse_random(r, scenario))
    dpaths = [d.path for d in draws]
    clash = set(dpaths) & set(paths) or (len(set(dpaths)) != len(dpaths))
    if clash:
        raise ConfigError(f"--random: a field drawn twice or also on the grid ({', '.join(sorted(set(dpaths)))})")
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 0:
        raise ConfigError(f"--samples={samples!r} must be an integer >= 0")
    if draws and samples < 1:
        raise ConfigError("--random needs --samples N (N >= 1 draws per grid point)")
    if samples and not draws:
        raise ConfigError(f"--samples={samples} needs a --random field to draw")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"--seed={seed!r} must be an integer >= 0")
    if duration is not None:
        duration = finite("--duration", duration)
        if not duration > 0:
            raise ConfigError(f"--duration={duration!r} must be > 0")
    resolve_metrics(metrics)  # the names are checked here
    if backend not in ("fast", "python", "symbolic"):
        raise ConfigError(f"backend={backend!r} must be fast, python or symbolic")
    spec = SweepSpec(yaml_dump_typed(scenario), scenario.name, axes, draws, int(samples),
                     int(seed), tuple(metrics), duration, backend)
    n = spec.num_cases
    if n > MAX_CASES:
        raise ConfigError(f"the sweep has {n} cases; at most {MAX_CASES} (fewer values, or "
                          "several sweeps)")
    return spec


# ---------------------------------------------------------------------------------------------
# cases


def cases(spec: SweepSpec) -> list[Case]:
    """Every case, in order: the grid's product (first axis slowest), then the draws."""
    out = []
    grid = list(itertools.product(*[range(len(a.texts)) for a in spec.grid]))
    reps = range(spec.samples) if spec.random else [-1]
    for point in grid:
        ov = [spec.grid[i].texts[j] for i, j in enumerate(point)]
        vals = [(spec.grid[i].path, spec.grid[i].labels[j]) for i, j in enumerate(point)]
        for r in reps:
            o, v = list(ov), list(vals)
            if r >= 0:
                rng = np.random.default_rng([spec.seed, r])
                drawn = [(d.path, d.sample(rng)) for d in spec.random]
                o += [f"{p}={x!r}" for p, x in drawn]
                v += drawn
            out.append(Case(len(out), tuple(o), tuple(v), r, spec.seed if r >= 0 else 0))
    return out


def case_scenario(spec: SweepSpec, case: Case) -> Scenario:
    """The case's scenario: the base with the case's overrides (and the sweep's duration)."""
    from vtc_drake.config import apply_overrides

    s = apply_overrides(spec.scenario(), list(case.overrides))
    if spec.duration is not None:
        s = dc.replace(s, duration=float(spec.duration))
    return s


# ---------------------------------------------------------------------------------------------
# metrics


@dc.dataclass
class CaseData:
    """What a metric reads: the case's scenario, its simulation (``result``; None when no
    metric needs one) and, on first use, its linearisation (:meth:`linear`)."""

    scenario: Scenario
    result: Any = None
    _linear: dict | None = None
    _log: dict | None = None

    def log(self) -> dict:
        """The run's log columns by their CSV names (:func:`vtc_drake.measure.ledger.log_columns`),
        assembled once per case."""
        if self._log is None:
            from vtc_drake.measure.ledger import log_columns

            self._log = log_columns(self.result)
        return self._log

    def linear(self) -> dict:
        """The equilibrium at the analysis's contact set-point
        (:func:`analysis.report.contact_setpoint`), its Jacobians, or why there is none
        (``note``); computed once per case. The linear analysis is of the ideal, un-passivated
        loop (device faults and a passivity mechanism left out, as ``vtc analyze`` does)."""
        if self._linear is None:
            import copy

            from analysis.report import contact_setpoint
            from analysis.sampled_loop.equilibrium import find_equilibrium
            from analysis.sampled_loop.linearize import LoopJacobians
            from vtc_drake.config import DeviceFaults, NoPassivity

            s = copy.deepcopy(self.scenario)
            s.faults = DeviceFaults()
            if s.coupling.passivity.kind != "none":
                s.coupling.passivity = NoPassivity()
            if s.human.kind == "task_space":
                self._linear = {"note": "the task-space hand is not in the linear analysis"}
            else:
                eq = find_equilibrium(s, hand_setpoint=contact_setpoint(s))
                if not eq.converged:
                    self._linear = {"note": f"the equilibrium did not converge (residuals "
                                    f"{eq.residual_continuous:.2g}, {eq.residual_discrete:.2g})"}
                else:
                    self._linear = {"equilibrium": eq, "jacobians": LoopJacobians(eq), "note": ""}
        return self._linear


@dc.dataclass(frozen=True)
class Metric:
    """A named metric: ``fn(CaseData) -> {column: value}`` (numbers, booleans or text; NaN
    where it does not apply), whether it needs the simulation or the linear analysis, and the
    columns it writes (every row has them, NaN on a failed case)."""

    name: str
    fn: Callable[[CaseData], dict]
    needs: str  # "simulation" or "analysis"
    columns: tuple[str, ...]
    doc: str = ""


def _tail_start(s: Scenario) -> float:
    """When the hand's input is constant from: its last waypoint (and a sine's stop)."""
    h = s.human
    t = float(h.waypoints[-1][0]) if h.waypoints else 0.0
    if getattr(h, "sine", None) is not None:
        t = max(t, float(h.sine.stop))
    return t


def _stability(d: CaseData) -> dict:
    r = d.result
    T = r.scenario.period
    complete = r.status == "complete"
    v = np.abs(r.qd_device).max(axis=1) if len(r.t) else np.zeros(0)
    bounded = complete and all(bool(np.isfinite(c).all()) for c in d.log().values())
    judged = True
    if not complete:  # diverged: the partial log's growth
        t0 = 0.0
    else:
        t0 = _tail_start(r.scenario)
        if r.t[-1] - t0 < MIN_HOLD:  # the input is not constant long enough: not judged
            t0, judged = 0.5 * r.t[-1], False
    sel = r.t >= t0
    rate, settled, ratio, sep = _growth(r.t[sel], v[sel], T)
    # decaying: the fitted rate, and the envelope itself (a bursting oscillation can fit a
    # falling line while its last bursts are as large as its first)
    decaying = (math.isfinite(rate) and rate < -GROWTH_TOLERANCE and math.isfinite(ratio)
                and ratio < math.exp(-GROWTH_TOLERANCE * sep))
    if not bounded:
        stable = False
    elif judged or settled:
        stable = settled or decaying
    else:
        stable = None
    return {"bounded": bounded, "growth_rate": rate, "decay_ratio": ratio, "settled": settled,
            "stable": stable}


def _growth(t: np.ndarray, v: np.ndarray, T: float) -> tuple[float, bool, float, float]:
    """The envelope of ``v`` (peaks over windows of 0.1 s, or 1/20 of the span): its
    exponential rate, fitted by least squares in log over the windows above :data:`SETTLED`;
    whether the last window is below it; the ratio of the largest peak of the last third to
    that of the first third, and the time between the two thirds' starts."""
    nan = (math.nan, False, math.nan, math.nan)
    if len(t) < 4:
        return nan
    span = t[-1] - t[0]
    w = max(int(round(min(0.1, span / 20) / T)), 2)
    k = len(v) // w
    if k < 3:
        return nan
    peaks = v[: k * w].reshape(k, w).max(axis=1)
    mid = t[: k * w].reshape(k, w).mean(axis=1)
    settled = bool(peaks[-1] < SETTLED)
    third = k // 3
    first, last = peaks[:third].max(), peaks[k - third:].max()
    ratio = float(last / first) if first > 0 else (0.0 if last == 0 else math.inf)
    sep = float(mid[k - third] - mid[0])
    ok = np.isfinite(peaks) & (peaks > SETTLED)
    if ok.sum() < 3:
        return (-math.inf if settled else math.nan), settled, ratio, sep
    slope = np.polyfit(mid[ok], np.log(peaks[ok]), 1)[0]
    return float(slope), settled, ratio, sep


#: the fraction of a hold left out of :func:`contact_holds`' windows: the push's transient (as
#: :func:`vtc_drake.studies.experiments.hold_windows`)
HOLD_SETTLE = 0.6


def contact_holds(s: Scenario, end: float, *, wall: int = 0) -> list[tuple[float, float]]:
    """The windows ``(start, stop)`` [s] over which the impedance hand holds still inside
    ``walls[wall]``, up to ``end`` (the run's end): each interval of constant input (between
    two equal waypoints, every joint, and from the last waypoint to ``end``) whose set-point is
    past the wall, after a sine's stop, without its first :data:`HOLD_SETTLE` fraction (the
    push's transient). Empty for another hand or without walls."""
    h = s.human
    if h.kind != "impedance" or not s.walls or not h.waypoints:
        return []
    w = s.walls[wall]
    t_in = float(h.sine.stop) if getattr(h, "sine", None) is not None else -math.inf
    wps = [list(map(float, p)) for p in h.waypoints]
    spans = [(a[0], b[0], a) for a, b in zip(wps, wps[1:]) if a[1:] == b[1:]]
    spans.append((wps[-1][0], float(end), wps[-1]))
    out = []
    for a, b, p in spans:
        a = max(a, t_in)
        if a < b <= end and w.side * (p[1 + w.joint] - w.position) > 0:
            out.append((a + HOLD_SETTLE * (b - a), b))
    return out


def _error(d: CaseData) -> dict:
    r = d.result
    e = np.abs(r.error)
    if not len(e):
        return {"max_error": math.nan, "hold_error": math.nan, "final_error": math.nan}
    tail = max(len(e) // 10, 1)
    hold = math.nan
    if r.status == "complete":
        T = r.scenario.period
        means = []
        for a, b in contact_holds(r.scenario, float(r.t[-1])):
            sel = (r.t >= a - 0.5 * T) & (r.t <= b + 0.5 * T)
            if sel.any():
                means.append(float(e[sel].mean(axis=0).max()))
        hold = max(means) if means else math.nan
    return {"max_error": float(e.max()), "hold_error": hold,
            "final_error": float(e[-tail:].mean(axis=0).max())}


def _error_per_torque(d: CaseData) -> dict:
    from vtc_drake.studies.experiments import hold_windows, steady_error_fit

    r = d.result
    s = r.scenario
    if r.status != "complete" or not s.walls or s.human.kind != "impedance" \
            or not hold_windows(s) or hold_windows(s)[-1].stop > r.t[-1]:
        return {"error_per_torque": math.nan}  # no hold, or one the run does not reach
    return {"error_per_torque": float(steady_error_fit(r)["slope"])}


def _energy(d: CaseData) -> dict:
    from vtc_drake.measure.ledger import energy_ledger

    r = d.result
    if not len(r.t) or not r.energy:
        return {"created_energy": math.nan}
    L = energy_ledger(r.scenario, d.log())
    return {"created_energy": float(max(0.0, -np.nanmin(L["dissipated"])))}


def _torque(d: CaseData) -> dict:
    r = d.result
    if not len(r.t):
        return {"peak_torque": math.nan, "saturation_time": math.nan}
    lim = np.asarray(r.scenario.device.torque_limit, float)
    sat = (np.abs(r.tau_device_cmd) > lim).any(axis=1)
    return {"peak_torque": float(np.abs(r.tau_device).max()),
            "saturation_time": float(sat.sum() * r.scenario.period)}


def _linear(d: CaseData) -> dict:
    from analysis.sampled_loop.linearize import reduce_inert
    from analysis.sampled_loop.loop_passivity import closed_loop

    lin = d.linear()
    if lin["note"]:
        return {"spectral_radius": math.nan, "linear_stable": None, "analysis_note": lin["note"]}
    red, _ = reduce_inert(closed_loop(lin["equilibrium"], lin["jacobians"]))
    A = np.asarray(red.A, float)
    rho = float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0
    return {"spectral_radius": rho, "linear_stable": bool(rho < 1.0), "analysis_note": ""}


def _passivity(d: CaseData) -> dict:
    from analysis.sampled_loop.loop_passivity import port_passivity_index

    lin = d.linear()
    if lin["note"]:
        return {"passivity_margin": math.nan, "passive": None}
    p = port_passivity_index(lin["equilibrium"], jacobians=lin["jacobians"])
    if not p.verified:
        return {"passivity_margin": math.nan, "passive": None}
    return {"passivity_margin": float(-p.index), "passive": bool(p.passive)}


#: the built-in metrics by name
METRICS: dict[str, Metric] = {}
#: named sets of metrics (``--metrics simulation,analysis``)
METRIC_SETS: dict[str, tuple[str, ...]] = {
    "simulation": ("stability", "error", "error_per_torque", "energy", "torque"),
    "analysis": ("linear", "passivity"),
}


def register_metric(name: str, fn: Callable[[CaseData], dict], *, columns: Sequence[str],
                    needs: str = "simulation", doc: str = "") -> Metric:
    """Add a metric by name (its ``fn`` must be importable on the workers, or picklable by
    value: a function of a module on the workers' path, or of ``__main__``)."""
    if not re.fullmatch(r"[A-Za-z_]\w*", name or ""):
        raise ConfigError(f"metric name {name!r} must be an identifier")
    if name in METRIC_SETS:
        raise ConfigError(f"metric name {name!r} is a set's name")
    if needs not in ("simulation", "analysis"):
        raise ConfigError(f"metric {name!r}: needs={needs!r} must be simulation or analysis")
    m = Metric(name, fn, needs, tuple(columns), doc)
    METRICS[name] = m
    return m


for _n, _f, _needs, _cols, _doc in [
    ("stability", _stability, "simulation",
     ("bounded", "growth_rate", "decay_ratio", "settled", "stable"),
     "bounded: the run finished with every value finite (not diverged); growth_rate [1/s]: "
     "the exponential rate of the device speed's envelope after the hand's last waypoint; "
     "decay_ratio: the envelope's largest peak in the last third of that hold over the first "
     "third's; settled: the speed below 1e-7 rad/s at the end; stable: bounded and (settled "
     "or decaying: growth_rate < -0.1/s and decay_ratio below what that rate gives), judged "
     "on a hold of at least 1 s of constant hand input at the end of the run (else empty, "
     "unless it diverged or settled)"),
    ("error", _error, "simulation", ("max_error", "hold_error", "final_error"),
     "max_error [rad]: the largest |q_device - q_proxy| (the coordination error) over the run; "
     "hold_error [rad]: the error while the hand holds still in contact: over each hold (the "
     "impedance hand's set-point constant and past walls[0]: between two equal waypoints, or "
     "from the last waypoint to the end of the run), its mean over the hold's last 40% (the "
     "first 60% is the push's transient), the worst joint; the largest over the holds (empty "
     "without a hold in contact, or for a run that stopped); at rest it is the contact torque / "
     "K_vc for the standard coupling, ~0 for the transparent one; final_error [rad]: the mean "
     "over the last tenth of the run, the worst joint, whatever the hand does then (in "
     "contact-task, after its release, out of contact; in contact-hold, the end of the "
     "hold)"),
    ("error_per_torque", _error_per_torque, "simulation", ("error_per_torque",),
     "[rad/(N m)]: the slope of the mean error against the contact torque over the holds "
     "inside walls[0] (1/K_vc for the standard coupling; ~0 is transparent)"),
    ("energy", _energy, "simulation", ("created_energy",),
     "[J]: the most energy the loop delivered to the hand beyond what it stored, from the "
     "energy ledger (0 when passive at the hand port)"),
    ("torque", _torque, "simulation", ("peak_torque", "saturation_time"),
     "peak_torque [N m]: the largest applied motor torque; saturation_time [s]: the time any "
     "joint's command exceeded its limit"),
    ("linear", _linear, "analysis", ("spectral_radius", "linear_stable", "analysis_note"),
     "the exact sampled-data loop's spectral radius at the contact equilibrium (the analysis "
     "set-point), and whether it is below 1"),
    ("passivity", _passivity, "analysis", ("passivity_margin", "passive"),
     "passivity_margin [N m s/rad]: minus the human port's passivity index (the device "
     "damping that could be removed, > 0 passive; < 0 the damping missing), lifted N = 16"),
]:
    register_metric(_n, _f, columns=_cols, needs=_needs, doc=_doc)


def resolve_metrics(names: Sequence[str | Metric]) -> list[Metric]:
    """Metrics from names, set names and :class:`Metric` objects (duplicates dropped)."""
    if isinstance(names, str):
        names = [n for n in names.split(",") if n.strip()]
    out: list[Metric] = []
    for n in names:
        if isinstance(n, Metric):
            ms = [n]
        elif isinstance(n, str) and n.strip() in METRIC_SETS:
            ms = [METRICS[k] for k in METRIC_SETS[n.strip()]]
        elif isinstance(n, str) and n.strip() in METRICS:
            ms = [METRICS[n.strip()]]
        else:
            known = ", ".join([*METRIC_SETS, *METRICS])
            raise ConfigError(f"--metrics: {n!r} is not a metric or a set of them ({known})")
        for m in ms:
            if all(m.name != o.name for o in out):
                out.append(m)
    if not out:
        raise ConfigError("--metrics: no metric named")
    return out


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
# the folder: parts, the table, the manifest

RESULTS = "results.parquet"
MANIFEST = "sweep.json"
PARTS = "parts"


def _write_table(rows_or_df, path: Path, spec: SweepSpec | None = None) -> Path:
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
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix=tmp_prefix(path.name), dir=path.parent)
    os.close(fd)
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_results(out) -> "Any":
    """The sweep's table (a pandas DataFrame): ``results.parquet`` and any finished batches
    not yet merged into it (an interrupted sweep's), one row per case, sorted by ``case``."""
    import pandas as pd

    out = Path(out)
    frames = []
    if (out / RESULTS).exists():
        frames.append(pd.read_parquet(out / RESULTS))
    parts = sorted((out / PARTS).glob("*.parquet")) if (out / PARTS).is_dir() else []
    frames += [pd.read_parquet(p) for p in parts]
    frames = [f for f in frames if len(f)]
    if not frames:
        return pd.DataFrame()
    df = pd.concat(frames, ignore_index=True)
    df = df.drop_duplicates("key", keep="last").sort_values("case").reset_index(drop=True)
    return df


def _manifest(out: Path) -> dict | None:
    p = out / MANIFEST
    if not p.exists():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        raise ConfigError(f"{p}: not a sweep manifest (unreadable JSON); use another --out")


def _check_folder(out: Path, spec: SweepSpec) -> None:
    """The folder is new, empty, or holds this same sweep (to resume)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {str(out)!r} is a file, not a folder")
    m = _manifest(out)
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
    _check_folder(out, spec)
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


def _run(spec, out, ms, all_cases, todo, skipped, client, serial, batch_size, progress,
         figures, on_batch, say, scheduler, t_start) -> SweepSummary:
    from vtc_drake.files import atomic_write_text, clean_stale, to_jsonable

    out.mkdir(parents=True, exist_ok=True)
    clean_stale(out)
    if (out / PARTS).is_dir():
        clean_stale(out / PARTS)
    prov = _provenance()
    before = _manifest(out) or {}
    # every earlier run's code, the rows of each kept: a resumed table says what made it
    history = list(before.get("history", []))
    if before.get("provenance"):
        history.append({"provenance": before["provenance"], "status": before.get("status"),
                        "computed": before.get("computed_now")})
    if skipped:
        say(f"resuming: {skipped} of {len(all_cases)} cases are in the table already")
        changed = _code_changed(before.get("provenance", {}), prov)
        if changed:
            say(f"warning: the rows in the table were made by other code ({changed}); they are "
                "kept as they are (a new folder recomputes every case)")
    manifest = {"fingerprint": spec.fingerprint(), "spec": spec.as_dict(),
                "metrics": [{"name": m.name, "columns": list(m.columns), "needs": m.needs,
                             "doc": m.doc} for m in ms],
                "cases": len(all_cases), "status": "running",
                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "provenance": prov,
                "history": history}
    atomic_write_text(out / MANIFEST, json.dumps(to_jsonable(manifest), indent=2))

    computed = failed = 0
    status = "complete"
    dashboard = ""
    nworkers = 1
    from vtc_drake.files import progress_bar

    bar = progress_bar("sweep", len(all_cases), unit="case", initial=skipped, show=progress,
                       smoothing=0.05)
    part_no = itertools.count(len(list((out / PARTS).glob("*.parquet"))) if
                              (out / PARTS).is_dir() else 0)

    def save(rows: list[dict]) -> None:
        nonlocal computed, failed
        if not rows:
            return
        _write_table(rows, out / PARTS / f"part-{next(part_no):06d}-{os.getpid()}.parquet")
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
    table = read_results(out)
    if len(table):
        _write_table(table, out / RESULTS, spec)
        for p in sorted((out / PARTS).glob("*.parquet")) if (out / PARTS).is_dir() else []:
            p.unlink(missing_ok=True)
    if (out / PARTS).is_dir() and not any((out / PARTS).iterdir()):
        (out / PARTS).rmdir()
    have = len(table)
    nfail = int((table["status"] != "ok").sum()) if have else 0
    if status == "complete" and have < len(all_cases):  # cannot happen: a bug if it does
        raise RuntimeError(f"the sweep finished with {have} of {len(all_cases)} cases")
    wall = time.perf_counter() - t_start
    figs: list[str] = []
    if figures and have and status == "complete":
        from vtc_drake.studies.sweep_figures import write_figures

        figs = write_figures(table, spec, out, ms)
    manifest.update(status=status, finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                    rows=have, failed=nfail, computed_now=computed, skipped_now=skipped,
                    wall_time_s=wall, workers=nworkers, batch_size=bs,
                    scheduler=scheduler or ("serial" if serial else "LocalCluster"),
                    figures=figs)
    atomic_write_text(out / MANIFEST, json.dumps(to_jsonable(manifest), indent=2))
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
    time on this machine)."""
    import logging

    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.worker.profile.enabled": False}):
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                            dashboard_address=":0", silence_logs=logging.ERROR, **kw)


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
