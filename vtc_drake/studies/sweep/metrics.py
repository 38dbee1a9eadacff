"""A sweep's metrics: what each case's row records, by name.

A metric is a function of :class:`CaseData` (the case's scenario, its simulation and, on first
use, its linearisation) that returns its declared columns. The built-in ones are in
:data:`METRICS` (and the named sets of them in :data:`METRIC_SETS`); :func:`register_metric`
adds one of your own.
"""

from __future__ import annotations

import dataclasses as dc
import math
import re
from typing import Any, Callable, Sequence

import numpy as np

from vtc_drake.config import Scenario
from vtc_drake.errors import ConfigError
from vtc_drake.measure.growth import SETTLED, envelope_growth

__all__ = ["CaseData", "Metric", "METRICS", "METRIC_SETS", "register_metric",
           "resolve_metrics", "contact_holds", "envelope_growth", "GROWTH_TOLERANCE",
           "MIN_HOLD", "SETTLED", "HOLD_SETTLE"]

#: a run is judged stable when its oscillation decays faster than this [1/s] over the hold
#: after the hand's last waypoint (or has settled, :data:`SETTLED`); a slower decay, a
#: sustained oscillation or growth is not shown stable in a finite run
GROWTH_TOLERANCE = 0.1
#: the shortest hold [s] (constant hand input up to the end of the run) whose growth rate
#: judges stability; a run without one is not judged (``stable`` empty) unless it diverged or
#: settled
MIN_HOLD = 1.0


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
    rate, settled, ratio, sep = envelope_growth(r.t[sel], v[sel], T)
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
