"""Shared logic of the paper's experiments (Kim & Lee, WHC 2013, sec. 4, figs 3-7).

The experiments of :mod:`vtc_drake.studies.paper` stay short by calling these helpers:
scenario variants (full length or ``quick``), a per-process simulation cache (a scenario is
simulated once however many figures use it; the simulation is deterministic, so this changes
nothing), the measurements each experiment reports (steady coordination error per unit contact
torque, apparent inertia by least squares, peak observer estimate, wall penetration) and
figure/JSON output.

The measurements are defined here, one function each. Joint 0 is the joint in contact with the
paper's wall.
"""

from __future__ import annotations

import copy
import dataclasses as dc
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vtc_drake.config import Scenario
from vtc_drake.scenarios import contact_task, inertia_scaling, saturation
from vtc_drake.errors import ConfigError
from vtc_drake.files import atomic_write_text, to_jsonable
from vtc_drake.loop.simulate import SimulationResult, simulate
from vtc_drake.output.figures import Panel, Series, save_figure

__all__ = [
    "QUICK_CONTACT_WAYPOINTS",
    "QUICK_SATURATION_WAYPOINTS",
    "Hold",
    "apparent_inertia",
    "clear_cache",
    "contact_scenario",
    "contact_torque",
    "hold_windows",
    "inertia_scenario",
    "locked_inertia",
    "penetration",
    "record_recording",
    "run_scenario",
    "saturation_scenario",
    "save_figures",
    "scenario_key",
    "script_main",
    "shaking_window",
    "steady_error_fit",
    "time_panels",
    "write_json",
]

#: the contact task compressed for ``quick`` runs: approach, two holds, release (3.8 s). The
#: holds are long enough for the proxy's bounce on the wall to die out (about 0.6 s).
QUICK_CONTACT_WAYPOINTS = [
    [0.0, 0.0, 0.0],
    [0.2, 0.0, 0.0],
    [0.8, 1.75, 0.0],
    [1.9, 1.75, 0.0],
    [2.2, 2.75, 0.0],
    [3.3, 2.75, 0.0],
    [3.8, 0.0, 0.0],
]

#: the saturation press compressed for ``quick`` runs (3.6 s)
QUICK_SATURATION_WAYPOINTS = [
    [0.0, 0.0, 0.0],
    [0.2, 0.0, 0.0],
    [0.9, 2.75, 0.0],
    [2.2, 2.75, 0.0],
    [3.0, 0.0, 0.0],
]


# ------------------------------------------------------------------------------ scenarios


def contact_scenario(coupling: str = "vc", *, quick: bool = False,
                     human_force: str = "estimated", estimate_scale: float = 1.0) -> Scenario:
    """The contact task (figs 3-4) with ``coupling`` ("vc"/"transparent"), shortened when
    ``quick``; ``human_force`` is the transparent coupling's F1 ("estimated"/"true")."""
    s = contact_task(coupling)
    if quick:
        s.human.waypoints = copy.deepcopy(QUICK_CONTACT_WAYPOINTS)
        s = s.replace(duration=4.5)
    if s.coupling.kind == "transparent":
        s.coupling.human_force = human_force
    elif human_force != "estimated":
        raise ConfigError(f"human_force={human_force!r}: only the transparent coupling has a "
                          "human-force feedforward")
    s.device.inertia_estimate_scale = float(estimate_scale)
    return s.validate()


def inertia_scenario(eta: float, *, quick: bool = False) -> Scenario:
    """Free shaking of joint 0 with the transparent coupling and inertia scaling ``eta``
    (fig 5): the built-in ``inertia-scaling`` (0.5 Hz, 1 rad), shortened when ``quick``."""
    s = inertia_scaling(eta)
    if quick:
        s.human.sine = dc.replace(s.human.sine, start=0.2, stop=3.4, ramp=0.4)
        s = s.replace(duration=3.5)
    return s.validate()


def shaking_window(scenario: Scenario) -> tuple[float, float]:
    """The steady part of the shaking (between the fade-in and the fade-out) [s]."""
    sine = scenario.human.sine
    return sine.start + sine.ramp, sine.stop - sine.ramp


def saturation_scenario(antiwindup: bool, *, quick: bool = False) -> Scenario:
    """A press past the motor's torque limit, without/with the observer anti-wind-up (figs 6-7)."""
    s = saturation(antiwindup)
    if quick:
        s.human.waypoints = copy.deepcopy(QUICK_SATURATION_WAYPOINTS)
        s = s.replace(duration=4.5)  # the release at 2.2 s, its 1 s window, 1.3 s to settle
    return s.validate()


# ------------------------------------------------------------------------------ simulation

_CACHE: dict[str, SimulationResult] = {}


def scenario_key(scenario: Scenario) -> str:
    """A canonical text of every parameter of ``scenario`` (its YAML dump)."""
    from pydrake.common.yaml import yaml_dump_typed

    return yaml_dump_typed(scenario)


def run_scenario(scenario: Scenario, *, cache: bool = True) -> SimulationResult:
    """``simulate(scenario)``, once per distinct scenario in this process (when ``cache``)."""
    key = scenario_key(scenario)
    if cache and key in _CACHE:
        return _CACHE[key]
    r = simulate(scenario)
    if cache:
        _CACHE[key] = r
    return r


def clear_cache() -> None:
    """Forget every cached simulation."""
    _CACHE.clear()


# ------------------------------------------------------------------------------ measurements


@dc.dataclass(frozen=True)
class Hold:
    """A time window in which the hand's intended trajectory is held inside a wall."""

    start: float
    stop: float
    target: float


def hold_windows(scenario: Scenario, *, wall: int = 0, settle: float = 0.6) -> list[Hold]:
    """The quasi-static windows of a contact scenario: each hold of the hand's waypoints inside
    ``walls[wall]``, without its first ``settle`` fraction (transient after the push)."""
    w = scenario.walls[wall]
    wps = scenario.human.waypoints
    out = []
    for a, b in zip(wps, wps[1:]):
        qa, qb = a[1 + w.joint], b[1 + w.joint]
        if qa == qb and w.side * (qa - w.position) > 0 and b[0] > a[0]:
            out.append(Hold(a[0] + settle * (b[0] - a[0]), b[0], qa))
    return out


def contact_torque(r: SimulationResult, *, wall: int = 0) -> np.ndarray:
    """The wall's penalty torque on its joint, positive when the wall pushes back [N m].

    The penalty part of the environment force (what a torque sensor on the proxy would read),
    without the onset impulse's equivalent force (a one-tick spike of several N m).
    """
    w = r.scenario.walls[wall]
    return -w.side * r.wall_force[:, w.joint]


def penetration(r: SimulationResult, *, wall: int = 0) -> np.ndarray:
    """How deep the proxy is inside ``walls[wall]`` (0 outside) [rad]."""
    w = r.scenario.walls[wall]
    return np.maximum(w.side * (r.q_proxy[:, w.joint] - w.position), 0.0)


def _window(r: SimulationResult, start: float, stop: float) -> slice:
    T = r.scenario.period
    return slice(int(round(start / T)), int(round(stop / T)) + 1)


def steady_error_fit(r: SimulationResult, *, wall: int = 0) -> dict[str, Any]:
    """Mean coordination error and contact torque over each hold, and the least-squares slope
    ``error = slope * torque`` through the origin [rad/(N m)] (1/K_vc for virtual coupling)."""
    j = r.scenario.walls[wall].joint
    tau = contact_torque(r, wall=wall)
    holds = []
    for h in hold_windows(r.scenario, wall=wall):
        s = _window(r, h.start, h.stop)
        holds.append({"start": h.start, "stop": h.stop, "torque": float(tau[s].mean()),
                      "error": float(r.error[s, j].mean()),
                      "error_std": float(r.error[s, j].std())})
    x = np.array([h["torque"] for h in holds])
    y = np.array([h["error"] for h in holds])
    slope = float(x @ y / (x @ x)) if len(holds) else math.nan
    return {"joint": j, "holds": holds, "slope": slope}


def locked_inertia(scenario: Scenario, q: Sequence[float] | None = None) -> np.ndarray:
    """M_L = M1 + M2 of the true device and the proxy at ``q`` (default the start) [kg m^2]."""
    from vtc_drake.plan import arm_models

    true_model, _est, proxy_model = arm_models(scenario)
    q = np.asarray(scenario.device.q0 if q is None else q, dtype=float)
    return true_model.mass_matrix(q) + proxy_model.mass_matrix(q)


def apparent_inertia(r: SimulationResult, start: float, stop: float, *,
                     joint: int = 0) -> dict[str, float]:
    """The inertia the human feels: least squares of the human torque on ``joint`` against the
    device's acceleration, with velocity (damping) and a constant as nuisance regressors.

    Returns ``inertia`` [kg m^2], ``damping`` [N m s/rad], the fit's ``r2`` and the RMS human torque
    and device acceleration over the window.
    """
    T = r.scenario.period
    s = _window(r, start, stop)
    qdd = np.gradient(r.qd_device[:, joint], T)[s]
    qd = r.qd_device[s, joint]
    f = r.f_human[s, joint]
    A = np.column_stack([qdd, qd, np.ones_like(qd)])
    x, *_ = np.linalg.lstsq(A, f, rcond=None)
    resid = f - A @ x
    r2 = 1.0 - float(resid @ resid) / float(((f - f.mean()) ** 2).sum())
    return {"inertia": float(x[0]), "damping": float(x[1]), "r2": r2,
            "rms_human_torque": float(np.sqrt(np.mean(f**2))),
            "rms_acceleration": float(np.sqrt(np.mean(qdd**2)))}


# ------------------------------------------------------------------------------ output


def time_panels(runs: dict[str, SimulationResult], *, joint: int = 0, contact: bool = False,
                command: bool = False, estimate: bool = False) -> list[Panel]:
    """The paper's panels for ``joint`` (numbered from 0, as everywhere in the project: the
    paper's joint 1 is joint 0 here): device
    and proxy angles, coordination error, applied device torque (with ``command`` also the
    commanded one, dashed), with ``contact`` the wall's contact torque, with ``estimate`` the
    true and the observer's estimated human torque."""
    angles, errors, torques, walls, human = [], [], [], [], []
    j = joint
    one = len(runs) == 1
    for label, r in runs.items():
        # the run's label names its main curve in every panel, so it keeps one colour
        dev, prx = ("device", "proxy") if one else (label, f"{label} proxy")
        angles += [Series(dev, r.t, r.q_device[:, j]), Series(prx, r.t, r.q_proxy[:, j], dash=True)]
        errors.append(Series(label, r.t, r.error[:, j]))
        app, cmd = ("applied", "commanded") if one else (label, f"{label} commanded")
        torques.append(Series(app, r.t, r.tau_device[:, j]))
        if command:
            torques.append(Series(cmd, r.t, r.tau_device_cmd[:, j], dash=True))
        if contact:
            walls.append(Series(label, r.t, contact_torque(r)))
        if estimate:
            tru, est = ("true", "estimated") if one else (label, f"{label} estimated")
            human += [Series(tru, r.t, r.f_human[:, j]),
                      Series(est, r.t, r.f_human_est[:, j], dash=True)]
    n = j
    first = next(iter(runs.values())).scenario
    walls_here = [(f"wall at {w.position:g} rad", w.position) for w in first.walls
                  if w.joint == j]
    lim = float(first.device.torque_limit[j])
    limits = [(f"torque limit +{lim:g} N m", lim), (f"−{lim:g} N m", -lim)] \
        if math.isfinite(lim) else []
    panels = [
        Panel(f"angle q{n} [rad]", angles, rules=walls_here),
        Panel(f"error q{n},device − q{n},proxy [rad]", errors),
        Panel(f"device torque {n} [N m]", torques, rules=limits),
    ]
    if contact:
        panels.append(Panel(f"contact torque {n} [N m]", walls))
    if estimate:
        panels.append(Panel(f"human torque {n} [N m]", human))
    return panels


def _runs_of(mask: np.ndarray, t: np.ndarray) -> list[tuple[float, float]]:
    """The [start, stop] times of each run of True ticks."""
    m = np.asarray(mask, bool)
    if not m.any():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], m.astype(int), [0]])))
    T = float(t[1] - t[0]) if len(t) > 1 else 0.0
    return [(float(t[a]), float(t[b - 1]) + T) for a, b in zip(edges[::2], edges[1::2])]


def phases(r: SimulationResult, *, label: str = "", holds: bool = True,
           saturation: bool = False) -> list[tuple]:
    """The phases to shade in a time figure of ``r``: when the proxy is in contact, with
    ``holds`` each hold's steady window (where the steady error is measured,
    :func:`hold_windows`), with ``saturation`` when the motor saturates (a strip along the
    top). ``label`` names the run the contact is of (several runs in one figure)."""
    of = f" ({label})" if label else ""
    out = [(a, b, f"in contact{of}") for a, b in _runs_of(r.contact, r.t)]
    if holds and r.scenario.walls:
        out += [(h.start, h.stop, "steady window (measured)")
                for h in hold_windows(r.scenario)]
    if saturation:
        lim = np.asarray(r.scenario.device.torque_limit, float)
        sat = (np.abs(r.tau_device_cmd) > lim * (1 - 1e-9)).any(axis=1)
        out += [(a, b, "motor saturated", "strip") for a, b in _runs_of(sat, r.t)]
    return out


def save_figures(chart, out_dir: Path, name: str) -> list[str]:
    """Write ``out_dir/name.svg`` and ``.png``; the file names written."""
    return [p.name for p in save_figure(chart, Path(out_dir) / name)]


def _jsonable(x: Any) -> Any:
    return to_jsonable(x, nonfinite="null")


def write_json(path: Path, data: dict) -> Path:
    """Write ``data`` as indented JSON (non-finite numbers as null), atomically."""
    return atomic_write_text(Path(path), json.dumps(_jsonable(data), indent=2) + "\n")


def script_main(run, name: str, doc: str | None, argv=None) -> dict:
    """The command line of a ``diagrams/`` script (an experiment of
    :mod:`vtc_drake.studies.paper`): ``--out DIR`` (default ``out/<name>``) and ``--quick``; runs
    ``run(out, quick=...)`` and prints what it wrote and measured."""
    import argparse

    p = argparse.ArgumentParser(description=(doc or "").strip().splitlines()[0] if doc else None)
    p.add_argument("--out", default=f"out/{name}", metavar="DIR")
    p.add_argument("--quick", action="store_true", help="shortened runs (tests, first look)")
    args = p.parse_args(argv)
    res = run(Path(args.out), quick=args.quick)
    for f in res["figures"]:
        print(f"wrote {Path(args.out) / f}")
    print(f"wrote {res['json']}")
    print(json.dumps(_jsonable(res["measured"]), indent=2))
    return res


def record_recording(r: SimulationResult, path: Path, meshcat, *, fps: float = 30) -> Path:
    """Save ``r`` as a self-contained meshcat replay (device, proxy, walls, contact arrows).

    ``meshcat`` is reused: the scene is redrawn (``ArmScene`` deletes its previous tree) and the
    previous recording discarded.
    """
    from vtc_drake.output.visualization import (
        ArmScene,
        GeometryScene,
        hand_targets,
        record_html,
        replay_title,
    )

    s = r.scenario
    meshcat.Delete()
    q_hand = hand_targets(s, r.t)
    scene = ArmScene(meshcat, device_lengths=s.device.arm.draw_lengths(),
                     proxy_lengths=s.proxy.arm.draw_lengths(),
                     walls=[(w.joint, w.position, w.side) for w in s.walls],
                     hand_target=q_hand is not None)
    geometry = GeometryScene(meshcat, s) if s.objects else None
    return record_html(scene, r.t, r.q_device, r.q_proxy, r.f_env, path, fps=fps,
                       geometry=geometry, contact_rows=r.contact_force,
                       title=replay_title(s), q_hand=q_hand)
