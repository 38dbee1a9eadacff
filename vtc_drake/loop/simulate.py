"""Simulate a scenario and return the log as plain numpy arrays (one row per tick)."""

from __future__ import annotations

import dataclasses as dc
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from vtc_drake.config import Scenario
from vtc_drake.config import finite
from vtc_drake.errors import ConfigError
from vtc_drake.files import atomic_write_text
from vtc_drake.loop.diagram import build_loop, initialize_context
from vtc_drake.loop.guard import (
    SimulationStopped,
    advance,
    advance_scheduled,
    configure_integrator,
)
from vtc_drake.plan import LoopPlan, plan_of
from vtc_drake.servo.layouts import proxy_layout

__all__ = ["SimulationResult", "simulate", "make_simulator", "check_size", "CSV_COLUMNS",
           "MAX_LOG_TICKS", "MAX_TICKS"]

#: the most ticks a logged run keeps (each costs ~0.5 kB in memory and ~0.8 kB of CSV)
MAX_LOG_TICKS = 500_000
#: the most ticks any run may take (about 10 minutes at the fast backend's ~20 000 ticks/s; a
#: longer run is a sweep of shorter ones)
MAX_TICKS = 10_000_000


def check_size(scenario: Scenario, *, log: bool = True, where: str = "duration") -> None:
    """A :class:`ConfigError` before any work when ``duration/period`` is more ticks than the
    log (:data:`MAX_LOG_TICKS`) or a run (:data:`MAX_TICKS`) holds."""
    N = scenario.duration / scenario.period
    if log and N > MAX_LOG_TICKS:
        raise ConfigError(
            f"{where}={scenario.duration:g} s at period={scenario.period:g} s is {N:.3g} ticks; "
            f"the log holds at most {MAX_LOG_TICKS} (shorten it, or run without the log: "
            "--no-log, simulate(log=False))")
    if N > MAX_TICKS:
        raise ConfigError(
            f"{where}={scenario.duration:g} s at period={scenario.period:g} s is {N:.3g} ticks; "
            f"a run takes at most {MAX_TICKS} (shorten it or lengthen the period)")

#: per-joint columns of the CSV log, in order (then proxy_energy, contact)
CSV_COLUMNS = (
    "q_device",
    "qd_device",
    "q_proxy",
    "v_proxy",
    "tau_device",
    "tau_device_cmd",
    "tau_proxy",
    "f_env",
    "f_human",
    "f_human_est",
)


@dc.dataclass
class SimulationResult:
    """One row per tick k = 0..N (t = kT). Arrays are (N+1, n) unless noted.

    ``q_proxy`` is q2,k; ``v_proxy`` the representative velocity (q2,k+1 − q2,k)/T;
    ``tau_device`` the applied motor torque over [t_k, t_k+1) (after saturation, without the
    physical damping); ``tau_device_cmd`` the commanded one; ``tau_proxy`` the coupling torque
    T2,k; ``f_env`` every environment force on the proxy over step k→k+1 (onset impulse as its
    equivalent force); ``proxy_energy`` (N+1,) the kinetic energy κ_k; ``contact`` (N+1,) 1
    while any wall is touched over step k→k+1. ``energy`` holds the device's energy integrals
    (``human_work``, ``motor_work``, ``dissipated``, and ``friction`` with device friction) at
    t_k when tracked. ``status`` is
    ``"complete"`` or, for the partial result of a stopped run, why it stopped
    (``stop_reason`` the message).
    """

    scenario: Scenario
    t: np.ndarray
    q_device: np.ndarray
    qd_device: np.ndarray
    q_proxy: np.ndarray
    v_proxy: np.ndarray
    tau_device: np.ndarray
    tau_device_cmd: np.ndarray
    tau_proxy: np.ndarray
    f_env: np.ndarray
    f_human: np.ndarray
    f_human_est: np.ndarray
    proxy_energy: np.ndarray
    contact: np.ndarray
    wall_force: np.ndarray
    energy: dict
    wall_time: float = 0.0
    #: "complete", or why the run stopped early ("diverged", "interrupted", "timed out")
    status: str = "complete"
    stop_reason: str = ""
    #: the state where the run ended (``t``, device/proxy position and velocity, ...)
    final: dict = dc.field(default_factory=dict)
    #: (N+1, rows) each contact row's normal force over step k→k+1 (walls, then the
    #: (object, link) pairs of :mod:`vtc_drake.models.geometry`)
    contact_force: np.ndarray | None = None
    #: with a passivity mechanism (the transparent coupling's ``passivity``): per tick k, the
    #: columns of :data:`~vtc_drake.servo.layouts.PASSIVITY_COLUMNS` after tick k's settlement (the
    #: level and the ledger through t_k, the scale and PC damping of tick k)
    passivity: dict = dc.field(default_factory=dict)
    #: with encoder-only sensing: per tick k what the servo read, ``q_measured`` (N+1, n) the
    #: encoder's positions and ``v_estimate`` (N+1, n) the velocity estimator's velocity
    measured: dict = dc.field(default_factory=dict)
    #: the environment's columns, computed from ``q_proxy`` and ``contact_force`` when first
    #: read (:attr:`objects`, :attr:`env_energy`)
    _environment: dict | None = dc.field(default=None, repr=False, compare=False)

    def _env(self) -> dict:
        if self._environment is None:
            self._environment = _environment(self.scenario, self.q_proxy, self.contact_force)
        return self._environment

    @property
    def objects(self) -> dict:
        """With ``objects``: per object its force on the proxy (world frame), deepest
        penetration and the link touched, per tick (:func:`vtc_drake.models.geometry.environment_log`;
        computed from the log when first read); else empty."""
        return self._env()["objects"]

    @property
    def env_energy(self) -> np.ndarray | None:
        """With ``objects``: (N+1,) the environment's spring energy at q_k (walls and
        objects); else None."""
        return self._env()["env_energy"]

    @property
    def n(self) -> int:
        return self.q_device.shape[1]

    @property
    def error(self) -> np.ndarray:
        """Coordination error q_device − q_proxy."""
        return self.q_device - self.q_proxy

    def _log(self) -> tuple[dict, set]:
        """The log's columns by name, in order (1-D arrays, views where they can be), and the
        names of the integer ones (``contact``, the objects' ``*_link``)."""
        cols = {"t": self.t}
        for name in CSV_COLUMNS:
            a = getattr(self, name)
            cols.update({f"{name}_{i}": a[:, i] for i in range(self.n)})
        cols["proxy_energy"] = self.proxy_energy
        cols["contact"] = self.contact
        ints = {"contact"}
        cols.update({f"device_{k}": v for k, v in self.energy.items()})  # energy integrals
        cols.update(self.passivity)
        for key, a in self.measured.items():
            cols.update({f"{key}_{i}": a[:, i] for i in range(self.n)})
        if self.objects:  # the environment's columns (with objects)
            cols["env_energy"] = self.env_energy
            for label, o in self.objects.items():
                cols.update({f"{label}_f{x}": o["force"][:, j] for j, x in enumerate("xyz")})
                cols[f"{label}_depth"] = o["depth"]
                cols[f"{label}_link"] = o["link"]
                ints.add(f"{label}_link")
        return cols, ints

    def columns(self) -> list[str]:
        """The log's column names, in order (the header of ``log.csv``)."""
        return list(self._log()[0])

    def table(self) -> np.ndarray:
        """The log as one float array, (N+1, len(columns()))."""
        return np.column_stack([np.asarray(v, float) for v in self._log()[0].values()])

    def frame(self) -> "pd.DataFrame":  # noqa: F821 (pandas, imported when called)
        """The log as a DataFrame: one row per tick, the columns of :meth:`columns` in order;
        ``contact`` and the objects' ``*_link`` as integers (int64), the rest floats."""
        import pandas as pd

        cols, ints = self._log()
        data = {}
        for name, v in cols.items():
            v = np.asarray(v)
            if name in ints and v.dtype.kind != "i":
                if not np.isfinite(v).all():
                    raise ValueError(f"the log's integer column {name} is not finite")
                v = v.astype(np.int64)
            data[name] = v
        return pd.DataFrame(data, columns=list(cols))

    def finite_rows(self) -> "SimulationResult":
        """The leading ticks whose every logged quantity is finite (a diverged run's partial
        log ends where the first non-finite value would be)."""
        bad = ~np.isfinite(self.table()).all(axis=1)
        if not bad.any():
            return self
        k = int(np.argmax(bad))
        cut = {f.name: getattr(self, f.name)[:k] for f in dc.fields(self)
               if isinstance(getattr(self, f.name), np.ndarray)}
        cut["energy"] = {key: v[:k] for key, v in self.energy.items()}
        cut["passivity"] = {key: v[:k] for key, v in self.passivity.items()}
        cut["measured"] = {key: v[:k] for key, v in self.measured.items()}
        cut["_environment"] = None
        return dc.replace(self, **cut)

    def to_csv(self, path) -> Path:
        """Write :meth:`frame` (header + one row per tick), atomically: floats ``%.17g``
        (exact on reading back), integers as integers, ``\\n`` line ends."""
        text = self.frame().to_csv(index=False, float_format="%.17g", na_rep="nan",
                                   lineterminator="\n")
        return atomic_write_text(Path(path), text)


def make_simulator(diagram, scenario: Scenario) -> Simulator:
    """A Simulator configured by the scenario's ``simulator`` (Drake's ``SimulatorConfig``,
    applied by ``ApplySimulatorConfig``)."""
    sim = Simulator(diagram)
    try:
        ApplySimulatorConfig(scenario.simulator, sim)
    except RuntimeError as e:  # an unknown scheme; validate() names it first
        raise ConfigError(f"simulator: {e}") from None
    configure_integrator(sim, scenario)
    return sim


def simulate(scenario: Scenario | LoopPlan, *, duration: float | None = None, meshcat=None,
             realtime_rate: float = 0.0, scene=None, backend: str = "auto",
             continuous: str | None = None, servo: str | None = None,
             log: bool = True, tick_times=None, start_state=None) -> SimulationResult:
    """Simulate ``scenario`` (or its :class:`~vtc_drake.plan.LoopPlan`, resolved once) for
    ``duration`` (default ``scenario.duration``) seconds.

    How the loop is built: ``continuous`` (``"reference"``, ``"compiled"``, ``"plant"``) and
    ``servo`` (``"modular"``, ``"fused"``), see :func:`~vtc_drake.loop.diagram.build_diagram`;
    ``backend`` names the usual pairs: ``"fast"`` (= ``"auto"``, the default: the fastest
    continuous half the arms allow and the fused servo), ``"python"`` (reference + modular:
    the systems the analysis linearises), ``"symbolic"`` (compiled + modular). Every way
    agrees with the reference to rounding and integration tolerance
    (``tests/equivalence/test_matrix.py``).

    The run is guarded (:mod:`vtc_drake.loop.guard`): a loop that runs away raises
    :class:`~vtc_drake.loop.guard.SimulationDiverged` and a Ctrl-C
    :class:`~vtc_drake.loop.guard.SimulationInterrupted`, each carrying the ticks logged before it
    as a partial result (``.result``, ``status`` not ``"complete"``). ``log=False`` keeps no
    per-tick log (the result has no rows; ``final`` holds the last state): for runs longer
    than :data:`MAX_LOG_TICKS`. ``tick_times`` runs the servo at those times (a variable
    rate: a hardware log's, say; ``faults.period_jitter`` draws them), the rows then at the
    ticks (``t``). ``start_state`` maps a subsystem's name to the state it starts in (its
    continuous state, or its one discrete group), e.g. ``{"torque_delay": ...}`` from an
    analysed equilibrium (:attr:`analysis.sampled_loop.equilibrium.Equilibrium.x` by name).
    """
    if isinstance(scenario, LoopPlan) and duration is not None:
        scenario = scenario.scenario  # resolved again below, with the duration
    if not isinstance(scenario, (Scenario, LoopPlan)):
        raise ConfigError(f"simulate: scenario={scenario!r} must be a Scenario (a built-in one: "
                          "vtc_drake.scenarios.get_scenario(name)) or its LoopPlan")
    if duration is not None:
        duration = finite("duration", duration)
        if not duration > 0:
            raise ConfigError(f"duration={duration!r} must be > 0")
        scenario = dc.replace(scenario, duration=float(duration))
    plan = plan_of(scenario, backend="fast" if backend == "auto" else backend,
                   continuous=continuous, servo=servo, tick_times=tick_times)
    scenario = plan.scenario
    check_size(scenario, log=log)
    built = build_loop(plan, meshcat=meshcat, scene=scene, log=log)
    diagram = built.diagram
    scheduled = built.servo if built.plan.tick_times is not None else None
    sim = make_simulator(diagram, scenario)
    initialize_context(diagram, sim.get_mutable_context(), scenario)
    if start_state:
        set_subsystem_states(diagram, sim.get_mutable_context(), start_state)
    if realtime_rate > 0:
        sim.set_target_realtime_rate(realtime_rate)
    T = scenario.period
    N = scenario.num_ticks
    t0 = time.perf_counter()
    sim.Initialize()
    if scheduled is not None:
        N = len(scheduled.tick_times) - 2
    try:
        if scheduled is None:
            advance(sim, diagram, scenario, (N + 1) * T)
        else:
            advance_scheduled(sim, diagram, scenario, scheduled)
    except SimulationStopped as stop:
        stop.result = collect_result(built, sim.get_context(), N, time.perf_counter() - t0,
                                     stopped=stop).finite_rows()
        raise
    wall = time.perf_counter() - t0
    return collect_result(built, sim.get_context(), N, wall)


def set_subsystem_states(diagram, context, states: dict) -> None:
    """Set each named subsystem's state: an array (its continuous state, or its one discrete
    group), or a dict of discrete group index to array. A
    :class:`~vtc_drake.errors.ConfigError` names a subsystem that is not in the diagram or a
    state of the wrong size."""
    for name, x in states.items():
        if not diagram.HasSubsystemNamed(name):
            raise ConfigError(f"start_state: the loop has no subsystem {name!r}")
        sc = diagram.GetSubsystemByName(name).GetMyMutableContextFromRoot(context)
        if isinstance(x, dict):
            groups = x
        elif sc.num_continuous_states():
            groups = {"continuous": x}
        elif sc.num_discrete_state_groups() == 1:
            groups = {0: x}
        else:
            raise ConfigError(f"start_state[{name!r}]: it has no continuous state and "
                              f"{sc.num_discrete_state_groups()} discrete groups (give a dict "
                              "of group index to state)")
        for g, v in groups.items():
            v = np.asarray(v, float)
            size = (sc.num_continuous_states() if g == "continuous"
                    else sc.get_discrete_state(int(g)).size())
            if v.size != size:
                raise ConfigError(f"start_state[{name!r}][{g!r}] has {v.size} entries, not "
                                  f"{size}")
            if g == "continuous":
                sc.SetContinuousState(v)
            else:
                sc.SetDiscreteState(int(g), v)


def _final_state(diagram, context, scenario) -> dict:
    from vtc_drake.loop.guard import Watch

    got = {"t": float(context.get_time())}
    for _, quantity, _, values, _ in Watch(diagram, scenario).read(context):
        got[quantity.replace(" ", "_").replace("-", "_")] = np.asarray(values, float).tolist()
    return got


def collect_result(built, context, N, wall, stopped=None) -> SimulationResult:
    """The result of ticks 0..N of a :class:`~vtc_drake.loop.diagram.BuiltLoop` run in
    ``context``, read from its logger by port name (``log_layout``); for a run ``stopped``
    early, of every tick whose row is complete (its post-tick quantities logged), marked with
    the stop. Without the logger (``log=False``): no rows, the final state only."""
    scenario, diagram = built.plan.scenario, built.diagram
    n = scenario.num_joints
    final = _final_state(diagram, context, scenario)
    if built.logger is None:
        z, z1 = np.zeros((0, n)), np.zeros(0)
        return SimulationResult(
            scenario, z1, *([z] * 10), z1, np.zeros(0, int), z,
            {}, wall, "complete" if stopped is None else stopped.status,
            "" if stopped is None else str(stopped), final)
    from vtc_drake.systems.haptic_device import energy_states

    data = built.logger.FindLog(context).data().T
    logs = {name: data[:, sl] for name, sl in built.log_layout.items()}
    lag = {"human_torque_estimate": built.estimate_lag}
    for name, k in lag.items():  # a port that trails by k ticks: row j holds tick j − k
        if name in logs and k:
            logs[name] = logs[name][k:]
    lay = proxy_layout(n, built.plan.num_contact_rows)
    if stopped is not None:  # the ticks whose every quantity was logged
        N = max(min(d.shape[0] - (1 if name == "human_torque_estimate" else 2)
                    for name, d in logs.items()), -1)
    for name, d in logs.items():
        need = N + 1 if name == "human_torque_estimate" else N + 2
        if d.shape[0] < need:
            raise RuntimeError(f"{name} logged {d.shape[0]} samples, expected {need}")
        logs[name] = np.array(d[: N + 2])
    dev, prx = logs["device_state"], logs["proxy_state"]
    nu = prx[: N + 1, lay.nu]
    lam = prx[1 : N + 2, lay.lam]
    energy = {}
    if "energy" in logs:
        names = energy_states(scenario.device.friction)
        if logs["energy"].shape[1] != len(names):
            raise RuntimeError(f"the energy port has {logs['energy'].shape[1]} entries, "
                               f"expected {len(names)} ({names})")
        for i, name in enumerate(names):
            energy[name] = logs["energy"][: N + 1, i]
    passivity = {}
    if "passivity" in logs:  # the state after tick k, logged at t_k+1
        from vtc_drake.servo.layouts import PASSIVITY_COLUMNS

        for name, i in PASSIVITY_COLUMNS.items():
            passivity[name] = logs["passivity"][1 : N + 2, i]
    measured = {}
    if "measured_state" in logs:  # the positions at t_k; the estimate of tick k at t_k+1
        measured = {"q_measured": logs["measured_state"][: N + 1, :n],
                    "v_estimate": logs["measured_state"][1 : N + 2, n : 2 * n]}
    T = scenario.period
    times = built.plan.tick_times
    return SimulationResult(
        scenario=scenario,
        t=np.arange(N + 1) * T if times is None else np.array(times[: N + 1]),
        q_device=dev[: N + 1, :n],
        qd_device=dev[: N + 1, n : 2 * n],
        q_proxy=prx[: N + 1, lay.q],
        v_proxy=prx[1 : N + 2, lay.v_rep],
        tau_device=logs["applied_torque"][1 : N + 2],
        tau_device_cmd=logs["device_torque"][1 : N + 2],
        tau_proxy=prx[1 : N + 2, lay.tau],
        f_env=prx[1 : N + 2, lay.f_env],
        f_human=logs["human_torque"][: N + 1],
        f_human_est=logs["human_torque_estimate"][: N + 1],
        proxy_energy=0.5 * np.einsum("ki,ki->k", nu, nu),
        contact=(lam > 0).any(axis=1).astype(int) if lam.shape[1] else np.zeros(N + 1, int),
        wall_force=prx[1 : N + 2, lay.f_wall],
        energy=energy,
        wall_time=wall,
        status="complete" if stopped is None else stopped.status,
        stop_reason="" if stopped is None else str(stopped),
        final=final,
        contact_force=lam,
        passivity=passivity,
        measured=measured,
    )


def _environment(scenario, q_proxy, lam) -> dict:
    if not scenario.objects or lam is None:
        return {"objects": {}, "env_energy": None}
    from vtc_drake.models.geometry import environment_log

    objects, energy = environment_log(scenario, q_proxy, lam)
    return {"objects": objects, "env_energy": energy}
