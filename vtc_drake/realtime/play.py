"""``vtc play``: move the hand and tune the coupling live, in meshcat, in real time.

The scenario's loop (the fast backend: the fused servo) runs at real time in a live meshcat
scene. Meshcat sliders set the hand's target, one per joint (the hand's impedance pulls the
device towards it: a new value is reached along a 0.3 s ramp), and tune the coupling: K_vc and
B_vc as factors of the scenario's, η, and the coupling itself (0: the standard virtual
coupling, 1: the transparent one). The clock starts when a browser has connected (unless
``wait=False``); the run says when it cannot keep up with real time; it ends at ``duration`` or
on Ctrl-C, and what was played is written: ``log.csv`` (the simulation's log), ``events.csv``
(each slider change: time, control, value) and ``scenario.yaml``.

The sliders act on the running servo's own parameter arrays (the compiled tick reads them at
every tick), and the hand's target through its ``TrajectorySource``, between chunks of
``CHUNK`` seconds of simulated time.
"""

from __future__ import annotations

import dataclasses as dc
import time
from pathlib import Path

import numpy as np

from vtc_drake.config import Scenario
from vtc_drake.errors import ConfigError

__all__ = ["CHUNK", "PlayResult", "play", "slider_names"]

#: simulated seconds between two readings of the sliders
CHUNK = 0.02
#: how long a new hand target takes to be reached [s]
RAMP = 0.3


def slider_names(scenario: Scenario) -> dict[str, str]:
    """The sliders, by role: ``hand0..``, ``K``, ``B``, ``eta``, ``transparent``."""
    n = scenario.num_joints
    names = {f"hand{j}": f"hand target q{j} [rad]" for j in range(n)}
    names.update({"K": "K_vc × (the scenario's)", "B": "B_vc × (the scenario's)",
                  "eta": "η (transparent)", "transparent": "coupling (0 VC / 1 transparent)"})
    return names


@dc.dataclass
class PlayResult:
    """What :func:`play` returns: the simulation's result, the slider events ``(t, control,
    value)``, the real-time factor achieved and how the run ended."""

    result: object
    events: list
    realtime_factor: float
    status: str
    lagged_s: float


def play(scenario: Scenario, meshcat, *, duration: float | None = None, wait: bool = True,
         wait_timeout: float = 600.0, say=print, page=None) -> PlayResult:
    """Run ``scenario`` live in ``meshcat`` (module docstring) until ``duration`` simulated
    seconds (default the scenario's) or Ctrl-C. ``page(scene)``, when given, writes a page
    around the live scene (a title and a legend) and returns its path, which is announced."""
    from pydrake.systems.analysis import Simulator

    from vtc_drake.loop.diagram import build_loop, initialize_context
    from vtc_drake.loop.guard import configure_integrator
    from vtc_drake.loop.simulate import collect_result

    s, T_end = _playable(scenario, duration)
    n = s.num_joints
    built = build_loop(s, meshcat=meshcat, backend="fast")
    diagram, servo, source = built.diagram, built.servo, built.hand_source
    if servo is None or source is None:
        raise ConfigError("vtc play needs the fused servo and a hand trajectory source (the "
                          "fast backend of a joint-space impedance hand)")
    names = slider_names(s)
    q0 = np.asarray(s.human.waypoints[0][1:], float)
    _add_sliders(meshcat, names, s, q0)
    controls = _Controls(servo, source, names, n)

    sim = Simulator(diagram)
    sim.set_target_realtime_rate(1.0)
    configure_integrator(sim, s)
    ctx = sim.get_mutable_context()
    initialize_context(diagram, ctx, s)
    controls.src_ctx = source.GetMyMutableContextFromRoot(ctx)

    controls.hold(0.0, q0, q0)
    if page is not None:
        view = Path(page(built.visualizer.scene))
        say(f"vtc play: the scene with its title and legend: {view.resolve().as_uri()} (kept "
            "with the log at the end)")
    if wait:
        _wait_for_browser(meshcat, wait_timeout, say)
    say(f"vtc play: running {s.name} in real time for {T_end:g} s (Ctrl-C stops it and "
        "keeps the log)")
    events, status, lagged, wall = _run_live(sim, diagram, ctx, s, T_end, meshcat, controls,
                                             say)
    t_done = ctx.get_time()
    samples = built.logger.FindLog(ctx).num_samples()
    N = samples - 2  # the rows whose post-tick state was logged too (simulate's convention)
    result = collect_result(built, ctx, max(N, 0), wall)
    meshcat.DeleteAddedControls()
    return PlayResult(result=result, events=events, realtime_factor=t_done / wall if wall else 0,
                      status=status, lagged_s=max(lagged, 0.0))


def _playable(scenario: Scenario, duration):
    """``(scenario, T_end)``: the scenario to play, for ``duration`` (default its own), checked
    for what :func:`play` draws and drives."""
    from vtc_drake.config import ImpedanceHand
    from vtc_drake.loop.simulate import check_size

    s = scenario
    if not isinstance(s.human, ImpedanceHand):
        raise ConfigError(f"vtc play moves an impedance hand in joint space; this scenario's "
                          f"human is {type(s.human).__name__} (human: !ImpedanceHand)")
    if s.objects:
        raise ConfigError("vtc play draws planar arms and joint walls; a scenario with objects "
                          "is not supported yet")
    T_end = float(s.duration if duration is None else duration)
    if not T_end > 0:
        raise ConfigError(f"duration={duration!r} must be > 0")
    s = s.replace(duration=T_end)
    check_size(s)
    return s, T_end


def _add_sliders(meshcat, names, s, q0) -> None:
    """The sliders of :func:`slider_names`, at the hand's first target ``q0`` and the
    scenario's coupling."""
    for j in range(s.num_joints):
        meshcat.AddSlider(names[f"hand{j}"], -np.pi, np.pi, 0.01, float(q0[j]))
    meshcat.AddSlider(names["K"], 0.1, 3.0, 0.01, 1.0)
    meshcat.AddSlider(names["B"], 0.0, 3.0, 0.01, 1.0)
    meshcat.AddSlider(names["eta"], 0.3, 2.0, 0.01, float(s.coupling.eta))
    meshcat.AddSlider(names["transparent"], 0.0, 1.0, 1.0,
                      1.0 if s.coupling.kind == "transparent" else 0.0)


class _Controls:
    """What the sliders act on: the hand's target (the ``TrajectorySource``; ``src_ctx`` its
    context) and the running servo's parameter arrays."""

    def __init__(self, servo, source, names, n):
        self.servo, self.source, self.names, self.n = servo, source, names, n
        gains = servo.gains()
        self.base_B, self.base_K = gains["B_vc"], gains["K_vc"]
        self.src_ctx = None

    def hold(self, t0, q_from, q_to):
        """The hand's target from now on: a ramp from ``q_from`` to ``q_to`` over RAMP s,
        then held."""
        from pydrake.trajectories import PiecewisePolynomial

        times = [t0, t0 + RAMP, t0 + RAMP + 1e6]
        values = np.column_stack([q_from, q_to, q_to])
        self.source.UpdateTrajectory(PiecewisePolynomial.FirstOrderHold(times, values))

    def current_target(self, t):
        return np.asarray(self.source.get_output_port().Eval(self.src_ctx)[: self.n], float)

    def apply(self, t, now, changed):
        """The sliders ``changed`` at ``t``, at their values ``now``."""
        if any(k.startswith("hand") for k in changed):
            new = np.array([now[f"hand{j}"] for j in range(self.n)])
            self.hold(t, self.current_target(t), new)
        if "K" in changed:
            self.servo.retune(K_vc=self.base_K * now["K"])
        if "B" in changed:
            self.servo.retune(B_vc=self.base_B * now["B"])
        if "eta" in changed:
            self.servo.retune(eta=now["eta"])
        if "transparent" in changed:
            self.servo.retune(transparent=now["transparent"] >= 0.5)


def _wait_for_browser(meshcat, wait_timeout, say) -> None:
    say(f"vtc play: open {meshcat.web_url()} (the clock starts when a browser connects)")
    t_wait = time.monotonic()
    while meshcat.GetNumActiveConnections() == 0:
        if time.monotonic() - t_wait > wait_timeout:
            raise ConfigError(f"no browser connected to {meshcat.web_url()} within "
                              f"{wait_timeout:g} s")
        time.sleep(0.05)


def _run_live(sim, diagram, ctx, s, T_end, meshcat, controls, say):
    """Advance ``sim`` in chunks of CHUNK s to ``T_end`` (or a stop of the guard: Ctrl-C, a
    fault), reading the sliders between chunks: ``(events, status, lagged, wall)``."""
    from vtc_drake.loop.guard import (
        SimulationInterrupted,
        SimulationStopped,
        Watch,
        check_between_chunks,
        SigintFlag,
    )

    names = controls.names
    events: list = []
    last = {k: meshcat.GetSliderValue(v) for k, v in names.items()}
    watch = Watch(diagram, s)
    status = "complete"
    lagged = 0.0
    wall0 = time.perf_counter()
    sim.Initialize()
    t = 0.0
    chunk = 0
    next_lag_report = 1.0
    with SigintFlag() as flag:
        try:
            while t < T_end:
                chunk += 1
                t = min(chunk * CHUNK, T_end)
                sim.AdvanceTo(t)
                now = {k: meshcat.GetSliderValue(v) for k, v in names.items()}
                changed = [k for k in now if now[k] != last[k]]
                for k in changed:
                    events.append((t, names[k], float(now[k])))
                controls.apply(t, now, changed)
                last = now
                behind = (time.perf_counter() - wall0) - t
                if behind > 0.1 and t >= next_lag_report:
                    say(f"vtc play: cannot keep up with real time: {behind:.2f} s behind at "
                        f"t = {t:.1f} s")
                    next_lag_report = t + 1.0
                lagged = max(lagged, behind)
                check_between_chunks(watch, ctx, flag)
        except Exception as e:  # noqa: BLE001 - a stop of the guard: keep what was played
            if not isinstance(e, SimulationStopped):
                raise
            status = "interrupted" if isinstance(e, SimulationInterrupted) else e.status
            say(f"vtc play: {e}")
    return events, status, lagged, time.perf_counter() - wall0


def write_events(events, path: Path) -> Path:
    from vtc_drake.files import atomic_write_text

    lines = ["t,control,value"] + [f"{t:.6f},{name},{value:.17g}" for t, name, value in events]
    return atomic_write_text(Path(path), "\n".join(lines) + "\n")
