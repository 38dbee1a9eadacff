"""The plan: a scenario validated once and decoded into everything the loop is built from.

:func:`resolve` is the edge between configuration and the loop. It checks the scenario's
values once (:meth:`~vtc_drake.config.Scenario.validate`, then what needs a model: the arms'
mass matrices, a model file's joint count, the objects against the proxy's start), builds each
arm model once, and returns a frozen :class:`LoopPlan`:

* the device, estimate and proxy models;
* the walls as the servo's rows, the objects' geometry, the number of contact rows;
* the hand's trajectory and the observer's gain matrix;
* the fault draws (velocity noise, dropped ticks) and, at a variable rate, the tick times;
* the choice of the continuous half and of the servo.

The diagram builder, the simulation, the equilibrium search and the live player read the
plan; none of them re-checks the scenario. A caller that holds a :class:`Scenario` passes it
to :func:`resolve` (or to a function that takes either, which resolves it).
"""

from __future__ import annotations

import copy
import dataclasses as dc

import numpy as np

from vtc_drake.config import ObserverConfig, Scenario
from vtc_drake.errors import ConfigError
from vtc_drake.models import ClosedFormPlanarChain, ManipulatorModel, MultibodyManipulator
from vtc_drake.models.contact import Wall, check_walls, wall_table
from vtc_drake.models.hand import HandTrajectory

__all__ = [
    "BACKENDS",
    "CONTINUOUS",
    "SERVOS",
    "ArmModels",
    "CouplingParams",
    "LoopPlan",
    "ObserverParams",
    "ServoParams",
    "arm_model",
    "as_square",
    "as_vector",
    "arm_models",
    "compilable",
    "fault_draws",
    "jittered_tick_times",
    "num_contact_rows",
    "plant_device",
    "plan_of",
    "resolve",
    "resolve_choices",
    "scenario_warnings",
    "symbolic_supported",
    "tick_schedule",
]

#: the usual pairs of choices: reference + modular, compiled + modular, fastest + fused
BACKENDS = ("python", "symbolic", "fast")
#: the continuous half: Python reference LeafSystems, compiled Drake systems built from the
#: same equations (closed-form chains, n <= 3), or the device as a ``MultibodyPlant``
CONTINUOUS = ("reference", "compiled", "plant")
#: the discrete half: one LeafSystem per element, or all of them fused into one HapticServo
SERVOS = ("modular", "fused")


def as_vector(name: str, x, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,):
        raise ConfigError(f"{name} has shape {np.shape(x)}, expected ({n},)")
    if np.isnan(a).any():
        raise ConfigError(f"{name}={a.tolist()!r} contains NaN")
    return a


def as_square(name: str, x, n: int) -> np.ndarray:
    """A gain given as a scalar, a per-joint vector (diagonal) or an n x n matrix."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        a = a * np.eye(n)
    elif a.ndim == 1:
        if a.shape != (n,):
            raise ConfigError(f"{name} has shape {a.shape}, expected ({n},) or ({n}, {n})")
        a = np.diag(a)
    if a.shape != (n, n):
        raise ConfigError(f"{name} has shape {a.shape}, expected ({n}, {n})")
    if not np.isfinite(a).all():
        raise ConfigError(f"{name}={a.tolist()!r} must be finite")
    return a


@dc.dataclass(frozen=True)
class ArmModels:
    """The three arm models of a loop: the true device, the estimate the coupling and the
    observer use, and the proxy."""

    device: ManipulatorModel
    estimate: ManipulatorModel
    proxy: ManipulatorModel

    def __iter__(self):  # (device, estimate, proxy), as the old triple
        return iter((self.device, self.estimate, self.proxy))

    def __getitem__(self, i):
        return (self.device, self.estimate, self.proxy)[i]


@dc.dataclass(frozen=True)
class CouplingParams:
    """What a built-in coupling (:class:`~vtc_drake.systems.coupling.Coupling`, and the
    coupling part of the fused servo) runs with, checked once by :meth:`make` (frozen; the
    arrays are read-only n x n / (n,) floats). ``passivity`` is the transparent coupling's
    passivation (:class:`~vtc_drake.config.NoPassivity` for the standard one);
    ``num_walls`` the proxy's contact rows."""

    kind: str
    period: float
    B_vc: np.ndarray
    K_vc: np.ndarray
    b_v: np.ndarray
    eta: float
    coupling_terms: bool
    q1_0: np.ndarray
    num_walls: int
    passivity: object
    #: the device velocity is the sampled one (a velocity estimator's, encoder-only sensing),
    #: not the coupling's own backward difference
    velocity_input: bool = False

    @property
    def n(self) -> int:
        return self.B_vc.shape[0]

    @classmethod
    def make(cls, kind, n: int, period, B_vc, K_vc, b_v, *, eta=1.0, coupling_terms=False,
             q1_0=None, num_walls=0, passivity=None,
             velocity_input=False) -> "CouplingParams":
        """The parameters, checked (:class:`~vtc_drake.errors.ConfigError` naming the bad
        one): ``kind`` ``"vc"`` or ``"transparent"``, ``period`` and ``eta`` > 0, the gains a
        scalar, a per-joint vector (the diagonal) or an n x n matrix, ``q1_0`` (n,)."""
        from vtc_drake.config import NoPassivity, coupling_kind

        if kind not in ("vc", "transparent"):
            coupling_kind(kind)  # names the current spelling of an old one
            raise ConfigError(f"coupling kind={kind!r} must be 'vc' or 'transparent' "
                              "(the built-in couplings)")
        if not period > 0:
            raise ConfigError(f"period={period!r} must be > 0")
        if not eta > 0:
            raise ConfigError(f"eta={eta!r} must be > 0")
        return cls(
            kind=kind, period=float(period), B_vc=_frozen(as_square("B_vc", B_vc, n)),
            K_vc=_frozen(as_square("K_vc", K_vc, n)), b_v=_frozen(as_square("b_v", b_v, n)),
            eta=float(eta), coupling_terms=bool(coupling_terms),
            q1_0=_frozen(np.zeros(n) if q1_0 is None else as_vector("device.q0", q1_0, n)),
            num_walls=int(num_walls),
            passivity=NoPassivity() if passivity is None or kind != "transparent"
            else passivity, velocity_input=bool(velocity_input))


@dc.dataclass(frozen=True)
class ObserverParams:
    """The fused servo's own sampled observer: gain ``Y`` (n x n), the device damping
    ``b̂_d`` (n,) and whether it reads the applied torque (anti-wind-up)."""

    Y: np.ndarray
    damping: np.ndarray
    antiwindup: bool = True


@dc.dataclass(frozen=True)
class ServoParams:
    """What the fused servo (:class:`~vtc_drake.systems.haptic_servo.HapticServo`) runs with
    beyond its coupling's :class:`CouplingParams`: the proxy's start, its own sampled observer
    (or None), whether the coupling reads the ``human_force`` input, the walls, the dropped
    ticks (a bool per tick, or None) and a variable rate's tick times (or None). Checked once
    by :meth:`make`."""

    coupling: CouplingParams
    proxy_q0: np.ndarray
    proxy_v0: np.ndarray
    observer: ObserverParams | None
    use_input_force: bool
    walls: tuple
    dropped: np.ndarray | None
    tick_times: np.ndarray | None

    @property
    def n(self) -> int:
        return self.coupling.n

    @classmethod
    def make(cls, coupling: CouplingParams, walls=(), *, proxy_q0=None, proxy_v0=None,
             observer=None, antiwindup=True, use_input_force=None, dropped=None,
             tick_times=None) -> "ServoParams":
        """The parameters, checked: ``observer = (Y, b̂_d)`` or None; ``use_input_force``
        defaults to "when there is no own observer" (one of them is needed)."""
        n = coupling.n
        own = observer is not None
        use_input_force = (not own) if use_input_force is None else bool(use_input_force)
        if not (own or use_input_force):
            raise ConfigError("HapticServo needs an observer or use_input_force=True")
        if own:
            Y, b_obs = observer
            observer = ObserverParams(_frozen(as_square("observer gain", Y, n)),
                                      _frozen(as_vector("observer damping", b_obs, n)),
                                      bool(antiwindup))
        vec = (lambda name, x: _frozen(np.zeros(n) if x is None else as_vector(name, x, n)))
        return cls(coupling=coupling, proxy_q0=vec("proxy.q0", proxy_q0),
                   proxy_v0=vec("proxy.v0", proxy_v0), observer=observer,
                   use_input_force=use_input_force, walls=check_walls(walls, n),
                   dropped=None if dropped is None else _frozen(np.asarray(dropped, bool)),
                   tick_times=None if tick_times is None
                   else _frozen(np.asarray(tick_times, float)))


def coupling_params(s: Scenario, n: int, num_walls: int) -> CouplingParams | None:
    """The :class:`CouplingParams` of a validated scenario's built-in coupling (None for a
    ``CustomCoupling``)."""
    cc = s.coupling
    if cc.kind == "custom":
        return None
    B_vc, K_vc, b_v = cc.matrices(n)
    return CouplingParams.make(cc.kind, n, s.period, B_vc, K_vc, b_v, eta=cc.eta,
                               coupling_terms=cc.coupling_terms, q1_0=s.device.q0,
                               num_walls=num_walls, passivity=cc.passivity,
                               velocity_input=s.device.sensing.kind == "encoder")


def servo_params(s: Scenario, coupling: CouplingParams, walls, *, observer_gain=None,
                 dropped=None, tick_times=None) -> ServoParams:
    """The fused servo's :class:`ServoParams` of a validated scenario (its own observer when
    the observer is sampled; ``observer_gain`` the plan's gain matrix)."""
    n = coupling.n
    sampled = s.observer.sampling == "discrete"
    if sampled and observer_gain is None:
        observer_gain = s.observer.gain_matrix(n)
    return ServoParams.make(
        coupling, walls, proxy_q0=s.proxy.q0, proxy_v0=s.proxy.v0,
        observer=(observer_gain, s.device.damping) if sampled else None,
        antiwindup=s.observer.antiwindup,
        use_input_force=s.coupling.human_force == "true" or not sampled,
        dropped=dropped if s.faults.dropped_ticks > 0 else None, tick_times=tick_times)


@dc.dataclass(frozen=True)
class LoopPlan:
    """A scenario resolved: validated once, every decoded object built once (frozen; the
    arrays are read-only). ``scenario`` is the plan's own validated copy: read it, do not
    change it."""

    scenario: Scenario
    n: int
    period: float
    num_ticks: int
    models: ArmModels
    walls: tuple
    wall_rows: np.ndarray
    num_contact_rows: int
    geometry: object  # vtc_drake.models.geometry.ProxyGeometry, or None without objects
    hand: HandTrajectory
    observer_gain: np.ndarray
    velocity_noise: np.ndarray  # (ticks, n) rad/s, the sensor noise of each tick
    dropped: np.ndarray  # (ticks,) bool, the ticks the fused servo skips
    tick_times: np.ndarray | None  # a variable rate's tick times (None: every period)
    continuous: str
    servo: str
    #: the built-in coupling's parameters (None for a ``CustomCoupling``)
    coupling_params: CouplingParams | None = None
    #: the fused servo's parameters (None for a ``CustomCoupling``)
    servo_params: ServoParams | None = None

    @property
    def variable_rate(self) -> bool:
        return self.tick_times is not None


def arm_model(arm, path: str, scale: float = 1.0) -> ManipulatorModel:
    """The :class:`~vtc_drake.models.ManipulatorModel` of an :class:`~vtc_drake.config.ArmConfig`
    (inertias x ``scale``), checked: a planar chain's mass matrix must be regular at q = 0, a
    model file's joint count must be what its XML says. Errors name ``path``."""
    if arm.model_file:
        model = MultibodyManipulator.from_file(str(arm.resolved_model_file()))
        if model.n != arm.num_joints:
            raise ConfigError(f"{path}.model_file={arm.model_file!r}: Drake finds {model.n} "
                              f"degrees of freedom, its joints list {arm.num_joints}")
    else:
        model = ClosedFormPlanarChain(masses=arm.masses, inertias=arm.inertias,
                                      lengths=arm.lengths, coms=arm.coms or None)
        lam = np.linalg.eigvalsh(model.mass_matrix(np.zeros(model.n)))
        if not lam[0] > 1e-12 * lam[-1] or not lam[0] > 1e-15:
            raise ConfigError(f"{path}: the mass matrix is singular to working precision "
                              f"(eigenvalues {lam[0]:.3g} .. {lam[-1]:.3g} kg m^2 at q = 0): "
                              "give the links real masses and inertias")
    return model if scale == 1.0 else model.scaled(scale)


def arm_models(s: Scenario) -> ArmModels:
    """The device, estimate and proxy models of ``s``, each built once (the estimate is the
    device model scaled when no ``estimate_arm`` is given)."""
    dev = s.device
    true_model = arm_model(dev.arm, "device.arm")
    if dev.estimate_arm is not None:
        est = arm_model(dev.estimate_arm, "device.estimate_arm")
    elif dev.inertia_estimate_scale == 1.0:
        est = true_model
    else:
        est = true_model.scaled(dev.inertia_estimate_scale)
    return ArmModels(true_model, est, arm_model(s.proxy.arm, "proxy.arm"))


def compilable(model) -> bool:
    """Whether the compiled continuous half can run ``model`` (a closed-form planar chain of
    at most 3 joints)."""
    return isinstance(model, ClosedFormPlanarChain) and model.n <= 3


def symbolic_supported(s: Scenario, models: ArmModels | None = None) -> bool:
    """Whether the continuous half of ``s`` can be compiled (closed-form planar chains with
    n <= 3; the estimated model only matters for a continuous observer)."""
    models = models if models is not None else arm_models(s)
    return compilable(models.device) and (
        s.observer.sampling == "discrete" or compilable(models.estimate))


def plant_device(model, symbolic_ok: bool):
    """The ``MultibodyManipulator`` the fast backend runs as a continuous ``MultibodyPlant``
    device, or None: a URDF/SDFormat arm itself, and a planar chain the compiled half cannot
    run as the URDF of the same chain (its ``M`` equals the closed form to rounding)."""
    if isinstance(model, MultibodyManipulator):
        return model
    if isinstance(model, ClosedFormPlanarChain) and not symbolic_ok:
        return MultibodyManipulator.from_planar_chain(model.masses, model.inertias,
                                                      model.lengths, model.coms)
    return None


def resolve_choices(scenario: Scenario, backend: str = "python", continuous: str | None = None,
                    servo: str | None = None, *, variable_rate: bool = False,
                    models: ArmModels | None = None) -> tuple[str, str]:
    """``(continuous, servo)`` for a scenario: the two independent choices of the diagram
    builder, from ``backend`` (``"python"`` = reference + modular, ``"symbolic"`` = compiled +
    modular, ``"fast"`` = the fastest continuous half the arms allow + fused) unless given."""
    if backend not in BACKENDS:
        raise ConfigError(f"backend={backend!r} must be one of {BACKENDS}")
    models = models if models is not None else arm_models(scenario)
    servo = _servo_choice(scenario, backend, servo, variable_rate)
    symbolic = symbolic_supported(scenario, models)
    if continuous is None:
        if backend == "python":
            continuous = "reference"
        elif backend == "symbolic" or symbolic:
            continuous = "compiled"
        else:
            continuous = "plant" if plant_device(models.device, False) else "reference"
    if continuous not in CONTINUOUS:
        raise ConfigError(f"continuous={continuous!r} must be one of {CONTINUOUS}")
    if continuous == "compiled" and not symbolic:
        raise ConfigError(
            "backend='symbolic' (continuous='compiled') needs closed-form planar chains with "
            "n <= 3; use backend='python' or 'fast' for this arm")
    if continuous == "plant" and plant_device(models.device, False) is None:
        raise ConfigError("continuous='plant' needs a URDF/SDFormat arm or a planar chain")
    return continuous, servo


def _servo_choice(scenario: Scenario, backend: str, servo, variable_rate: bool) -> str:
    custom = scenario.coupling.kind == "custom"
    if servo is None and not variable_rate:  # a coupling of one's own: the modular servo
        servo = "fused" if backend == "fast" and not custom else "modular"
    if servo == "fused" and custom:
        raise ConfigError("servo='fused' runs the built-in couplings; a CustomCoupling "
                          "needs servo='modular'")
    if variable_rate and servo is None:
        servo = "fused" if not custom else "modular"
    if variable_rate and servo != "fused":
        raise ConfigError("a variable servo rate (faults.period_jitter, tick_times) runs in "
                          f"the fused servo (servo='fused'); this loop's servo is {servo!r}"
                          + (" (a CustomCoupling)" if custom else ""))
    if variable_rate and scenario.faults.torque_delay:
        raise ConfigError(f"faults.torque_delay={scenario.faults.torque_delay!r} with a "
                          "variable servo rate is not supported (the delay line samples at "
                          "the constant period)")
    if scenario.faults.dropped_ticks > 0 and servo != "fused":
        raise ConfigError(f"faults.dropped_ticks={scenario.faults.dropped_ticks!r} runs in the "
                          "fused servo (servo='fused', the default backend); this loop's servo "
                          f"is {servo!r}" + (" (a CustomCoupling)" if custom else ""))
    if servo not in SERVOS:
        raise ConfigError(f"servo={servo!r} must be one of {SERVOS}")
    _check_as_built(scenario, variable_rate)
    return servo


def _check_as_built(scenario: Scenario, variable_rate: bool) -> None:
    """The device as built's parts that need a constant rate or the sampled observer."""
    dev = scenario.device
    if dev.sensing.kind == "encoder":
        if scenario.observer.sampling != "discrete" and scenario.coupling.kind == \
                "transparent" and scenario.coupling.human_force == "estimated":
            raise ConfigError(
                "device.sensing: !EncoderSensing with observer.sampling='continuous': a "
                "continuous observer reads the device's true velocity, which an encoder-only "
                "servo does not have; use observer.sampling: discrete")
        if variable_rate:
            raise ConfigError("device.sensing: !EncoderSensing with a variable servo rate "
                              "(tick_times) is not supported: the estimator runs at the "
                              "constant period")
    if dev.actuator.any and variable_rate:
        raise ConfigError("device.actuator with a variable servo rate (tick_times) is not "
                          "supported: the compute delay and the DAC sample at the constant "
                          "period")


def fault_draws(faults, n: int, ticks: int):
    """The velocity noise ``(ticks, n)`` (rad/s) and the dropped-tick mask ``(ticks,)`` of
    ``faults``, drawn from its seed (the same scenario gives the same faults)."""
    rng = np.random.default_rng(faults.seed)
    noise = (faults.velocity_noise * rng.standard_normal((ticks, n))
             if faults.velocity_noise > 0 else np.zeros((ticks, n)))
    dropped = (rng.random(ticks) < faults.dropped_ticks if faults.dropped_ticks > 0
               else np.zeros(ticks, bool))
    dropped[0] = False  # the first tick always runs (it primes the servo)
    return noise, dropped


def jittered_tick_times(period: float, duration: float, jitter: float, seed: int):
    """Tick times ``t_0 = 0, t_k+1 = t_k + T (1 + u_k)``, ``u_k`` uniform in ``[−j, j]``:
    the ticks up to ``duration`` and the first one past it (where the last tick's row is
    logged). Drawn from its own stream of ``seed`` (the noise and the drops keep theirs)."""
    rng = np.random.default_rng([seed, 1])
    times = [0.0]
    while len(times) < 2 or times[-1] <= duration:
        times.append(times[-1] + period * (1.0 + jitter * (2.0 * rng.random() - 1.0)))
    return np.array(times)


def tick_schedule(scenario: Scenario, tick_times=None):
    """The tick times of a variable-rate loop: ``tick_times`` as given (checked), or drawn
    from ``faults.period_jitter``; ``None`` for the constant rate. The times start at 0,
    increase, and end with the first tick past ``duration``."""
    if tick_times is None:
        j = scenario.faults.period_jitter
        if not j:
            return None
        return jittered_tick_times(scenario.period, scenario.duration, j, scenario.faults.seed)
    t = np.asarray(tick_times, float).reshape(-1)
    if len(t) < 2 or not np.isfinite(t).all() or t[0] != 0.0 or not (np.diff(t) > 0).all():
        raise ConfigError(f"tick_times (length {len(t)}) must start at 0 and increase")
    if t[-1] <= scenario.duration:
        raise ConfigError(f"tick_times end at {t[-1]:g} s: they must reach past "
                          f"duration={scenario.duration:g} s")
    return t


def num_contact_rows(s: Scenario) -> int:
    """The proxy's contact rows: one per wall, then one per (object, link geometry) pair
    (:mod:`vtc_drake.models.geometry`)."""
    if not s.objects:
        return len(s.walls)
    from vtc_drake.models.geometry import num_link_geometries

    return len(s.walls) + len(s.objects) * num_link_geometries(s.proxy.arm)


def _checked_geometry(s: Scenario):
    """The objects' :class:`~vtc_drake.models.geometry.ProxyGeometry` (None without
    objects), checked: none overlaps the proxy at its start (errors name the object)."""
    if not s.objects:
        return None
    from vtc_drake.models.geometry import check_start_clear, scenario_geometry

    g = scenario_geometry(s)
    check_start_clear(g, s)
    return g


def scenario_warnings(s: Scenario) -> list[str]:
    """Where the physics is at risk, or an option does nothing: one line each.

    * the paper's eq (2) (passivity of the standard coupling's spring and damper against the
      device damping b_d and the proxy damping b_v), per joint, and Colgate's condition of the
      coupling as an environment (``b_d ≥ K_vc T/2 + B_vc``) when even that fails;
    * observer settings changed from their defaults that the loop never reads (the standard
      coupling, or the transparent one fed the true human force, only log the estimate);
    * a device inertia estimate for the standard coupling (only the observer uses it).
    """
    from analysis.lti.passivity import vc_passivity_margins

    out = []
    n, T = s.num_joints, s.period
    c = s.coupling
    B, K, bv = (np.diag(m) if np.ndim(m) == 2 else m for m in c.matrices(n))
    offdiag = any(np.ndim(m) == 2 and np.any(m - np.diag(np.diag(m))) for m in c.matrices(n))
    if not offdiag:
        m = vc_passivity_margins(s.device.damping, B, K, bv, T)
        for j in range(n):
            if not m.device_ok[j]:
                need = s.device.damping[j] - m.device_margin[j]
                colgate = K[j] * T / 2 + B[j]
                tail = ("" if s.device.damping[j] >= colgate else
                        f"; Colgate's b_d >= K_vc T/2 + B_vc = {colgate:.3g} fails too")
                out.append(f"eq (2) fails on joint {j}: device.damping[{j}] = "
                           f"{s.device.damping[j]:.3g} < 2 B_vc + K_vc T = {need:.3g} N m s "
                           f"(the coupling is not guaranteed passive{tail})")
            if not m.proxy_ok[j]:
                need = bv[j] - m.proxy_margin[j]
                out.append(f"eq (2) fails on joint {j}: coupling.b_v[{j}] = {bv[j]:.3g} < "
                           f"K_vc T/2 = {need:.3g} N m s (the proxy side is not guaranteed "
                           "passive)")
    if c.kind == "vc" or (c.kind == "transparent" and c.human_force == "true"):
        why = ("the standard coupling" if c.kind == "vc"
               else "the transparent coupling fed the true human force")
        d = ObserverConfig()
        changed = [f for f in ("c", "gain", "antiwindup")
                   if getattr(s.observer, f) != getattr(d, f)]
        if changed:
            out.append(f"observer.{', observer.'.join(changed)} has no effect on the loop: "
                       f"{why} does not use the force estimate (it is only logged)")
        if c.kind == "vc" and s.device.inertia_estimate_scale != 1.0:
            out.append("device.inertia_estimate_scale has no effect on the loop: the standard "
                       "coupling does not use the device model (only the logged observer does)")
    return out


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.flags.writeable = False
    return a


def resolve(scenario: Scenario, *, backend: str = "python", continuous: str | None = None,
            servo: str | None = None, tick_times=None) -> LoopPlan:
    """Validate ``scenario`` once and decode it into a :class:`LoopPlan` (the arguments are
    those of the diagram builder: ``backend`` names the usual pairs of ``continuous`` and
    ``servo``; ``tick_times`` runs the servo at those times). The scenario itself is not
    changed: the plan holds a validated copy. Raises
    :class:`~vtc_drake.errors.ConfigError` naming every bad field."""
    if isinstance(scenario, LoopPlan):
        raise ConfigError("resolve: this is a plan already (pass its scenario to resolve it "
                          "again with other choices)")
    if not isinstance(scenario, Scenario):
        raise ConfigError(f"scenario={scenario!r} must be a Scenario (a built-in one: "
                          "vtc_drake.scenarios.get_scenario(name))")
    s = copy.deepcopy(scenario).validate()
    models = arm_models(s)
    geometry = _checked_geometry(s)
    schedule = tick_schedule(s, tick_times)
    continuous, servo = resolve_choices(s, backend, continuous, servo,
                                        variable_rate=schedule is not None, models=models)
    n = models.device.n
    walls = tuple(Wall.from_config(w, s.period) for w in s.walls)
    f = s.faults  # drawn only when a fault uses them (a long run's table is large)
    noise, dropped = (fault_draws(f, n, s.num_ticks + 2)
                      if f.velocity_noise > 0 or f.dropped_ticks > 0
                      else (np.zeros((0, n)), np.zeros(0, bool)))
    gain = _frozen(s.observer.gain_matrix(n))
    rows = num_contact_rows(s)
    cparams = coupling_params(s, n, rows)
    sparams = None if cparams is None else servo_params(
        s, cparams, walls, observer_gain=gain, dropped=dropped, tick_times=schedule)
    return LoopPlan(
        scenario=s, n=n, period=float(s.period), num_ticks=s.num_ticks, models=models,
        walls=walls, wall_rows=_frozen(wall_table(walls, n)),
        num_contact_rows=rows,
        geometry=geometry, hand=HandTrajectory(s.human.waypoints, s.human.sine),
        observer_gain=gain,
        velocity_noise=_frozen(noise), dropped=_frozen(dropped),
        tick_times=None if schedule is None else _frozen(schedule),
        continuous=continuous, servo=servo, coupling_params=cparams, servo_params=sparams)


def plan_of(x, **choices) -> LoopPlan:
    """``x`` if it is a :class:`LoopPlan` (then ``choices`` must be unset or agree with it),
    else :func:`resolve` of the scenario ``x`` with ``choices``."""
    if not isinstance(x, LoopPlan):
        return resolve(x, **choices)
    for k in ("continuous", "servo"):
        if choices.get(k) is not None and choices[k] != getattr(x, k):
            raise ConfigError(f"{k}={choices[k]!r}: this plan was resolved with "
                              f"{k}={getattr(x, k)!r} (resolve the scenario again)")
    if choices.get("tick_times") is not None:
        raise ConfigError("tick_times: give them to resolve(), which checks them")
    return x
