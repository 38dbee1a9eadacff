"""A sweep's definition: the grid's axes, the random draws, the spec, its cases.

A sweep is a base :class:`~vtc_drake.config.Scenario` and a set of cases. Each case is the base
with some fields overridden (by their YAML paths, as ``vtc simulate --set`` takes them): the
points of a **grid** (the product of every ``--grid`` axis) and, for a **Monte Carlo** study,
``samples`` random **draws** of the ``--random`` fields per grid point.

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
two grid points are compared on the same uncertain devices). The draws are numpy's:
``pydrake.common.schema``'s ``Gaussian`` and ``Uniform`` sample only from Drake's
``RandomGenerator`` (an mt19937 seeded by one integer), not from numpy's seeded ``[seed, j]``
streams, so they would change every number drawn.
"""

from __future__ import annotations

import dataclasses as dc
import functools
import hashlib
import itertools
import json
import math
import re
from typing import Any, Sequence

import numpy as np

from vtc_drake.config import Scenario
from vtc_drake.errors import ConfigError

from .metrics import resolve_metrics

__all__ = ["Axis", "Draw", "SweepSpec", "Case", "DISTRIBUTIONS", "MAX_CASES", "MAX_AXIS",
           "parse_grid", "parse_random", "make_spec", "cases", "case_scenario"]

#: the most cases one sweep may have
MAX_CASES = 1_000_000
#: the most values one grid axis may have
MAX_AXIS = 10_000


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
            from vtc_drake.config import parse_scenario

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
    from vtc_drake.config import path_step, path_tokens

    obj = s
    for tok in path_tokens(path, item):
        obj = path_step(obj, tok, item)
    return obj


def _is_number_list(v) -> bool:
    return isinstance(v, list) and bool(v) and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)


def _label(text: str):
    from vtc_drake.config import yaml_value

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
    # each value applied to the base and the result validated (apply_overrides checks types
    # only), so that a wrong one is an error now; of a range, its two ends (every field's
    # bounds are intervals: the values between them are inside)
    for t in (texts if not m else sorted({texts[0], texts[-1]}, key=texts.index)):
        try:
            apply_overrides(base, [f"{path}={t}"]).validate()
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

    from vtc_drake.config import finite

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
        raise ConfigError("--random: a field drawn twice or also on the grid "
                          f"({', '.join(sorted(set(dpaths)))})")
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
