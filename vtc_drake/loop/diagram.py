"""Wire the haptic loop: device, observer, coupling, proxy, walls and human in one Diagram."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    Demultiplexer,
    LogVectorOutput,
    Multiplexer,
)

from vtc_drake.config import Scenario
from vtc_drake.errors import ConfigError
from vtc_drake.models.contact import Wall
from vtc_drake.systems.coupling import Coupling
from vtc_drake.systems.force_observer import DiscreteForceObserver, ForceObserver
from vtc_drake.systems.haptic_device import ENERGY_STATES, HapticDevice
from vtc_drake.systems.haptic_servo import HapticServo
from vtc_drake.systems.human import ForceProfileHuman, HandTrajectory, ImpedanceHuman
from vtc_drake.systems.virtual_proxy import VirtualProxy
from vtc_drake.systems.virtual_wall import VirtualWalls

__all__ = [
    "BACKENDS",
    "CONTINUOUS",
    "COUPLING_PORTS",
    "SERVOS",
    "make_coupling_system",
    "tick_schedule",
    "add_continuous_observer",
    "add_device",
    "add_fused_servo",
    "add_human",
    "add_loggers",
    "add_modular_servo",
    "add_visualizer",
    "resolve_choices",
    "LOGGED_PORTS",
    "build_device_diagram",
    "build_diagram",
    "device_models",
    "initialize_context",
    "multibody_device_model",
    "symbolic_supported",
]

#: ``build_diagram`` backends
BACKENDS = ("python", "symbolic", "fast")

#: logger system name -> (system name, output port name)
LOGGED_PORTS = {
    "log_device": ("device", "state"),
    "log_proxy": ("proxy", "state"),
    "log_observer": ("observer", "human_torque_estimate"),
    "log_human": ("human", "human_torque"),
    "log_command": ("coupling", "device_torque"),
    "log_applied": ("device", "applied_torque"),
    "log_energy": ("energy", "y0"),
    "log_passivity": ("coupling", "passivity"),
}


def device_models(scenario: Scenario):
    """(true device model, the estimate the coupling and observer use, proxy model)."""
    dev = scenario.device
    true_model = dev.arm.build()
    if dev.estimate_arm is not None:
        est = dev.estimate_arm.build()
    else:
        est = dev.arm.build(scale=dev.inertia_estimate_scale)
    return true_model, est, scenario.proxy.arm.build()


def symbolic_supported(scenario: Scenario) -> bool:
    """Whether the continuous half of ``scenario`` can be compiled (closed-form planar chains
    with n <= 3; the estimated model only matters for a continuous observer)."""
    from vtc_drake.systems.symbolic_backend import supports

    true_model, est_model, _ = device_models(scenario)
    return supports(true_model) and (
        scenario.observer.sampling == "discrete" or supports(est_model))


def multibody_device_model(scenario: Scenario):
    """The ``MultibodyManipulator`` the fast backend runs as a continuous ``MultibodyPlant``
    device, or None: a URDF/SDFormat arm itself, and a planar chain too long for the symbolic
    backend (n > 3) as the URDF of the same chain (:func:`~vtc_drake.models.planar_chain_urdf`;
    its ``M`` equals the closed form to rounding)."""
    return _plant_device(device_models(scenario)[0], symbolic_supported(scenario))


def _plant_device(model, symbolic_ok: bool):
    from vtc_drake.models import ClosedFormPlanarChain, MultibodyManipulator

    if isinstance(model, MultibodyManipulator):
        return model
    if isinstance(model, ClosedFormPlanarChain) and not symbolic_ok:
        return MultibodyManipulator.from_planar_chain(model.masses, model.inertias,
                                                      model.lengths, model.coms)
    return None


#: the continuous half: Python reference LeafSystems, compiled Drake systems built from the
#: same equations (closed-form chains, n <= 3), or the device as a ``MultibodyPlant``
CONTINUOUS = ("reference", "compiled", "plant")
#: the discrete half: one LeafSystem per element, or all of them fused into one HapticServo
SERVOS = ("modular", "fused")


def resolve_choices(scenario: Scenario, backend: str = "python", continuous: str | None = None,
                    servo: str | None = None, *,
                    variable_rate: bool = False) -> tuple[str, str]:
    """``(continuous, servo)`` for a scenario: the two independent choices of
    :func:`build_diagram`, from ``backend`` (``"python"`` = reference + modular,
    ``"symbolic"`` = compiled + modular, ``"fast"`` = the fastest continuous half the arms
    allow + fused) unless given."""
    if backend not in BACKENDS:
        raise ConfigError(f"backend={backend!r} must be one of {BACKENDS}")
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
    if continuous is None:
        if backend == "python":
            continuous = "reference"
        elif backend == "symbolic":
            continuous = "compiled"
        elif symbolic_supported(scenario):
            continuous = "compiled"
        else:
            continuous = "plant" if _plant_device(device_models(scenario)[0], False) else \
                "reference"
    if continuous not in CONTINUOUS:
        raise ConfigError(f"continuous={continuous!r} must be one of {CONTINUOUS}")
    if servo not in SERVOS:
        raise ConfigError(f"servo={servo!r} must be one of {SERVOS}")
    if continuous == "compiled" and not symbolic_supported(scenario):
        raise ConfigError(
            "backend='symbolic' (continuous='compiled') needs closed-form planar chains with "
            "n <= 3; use backend='python' or 'fast' for this arm")
    if continuous == "plant" and _plant_device(device_models(scenario)[0], False) is None:
        raise ConfigError("continuous='plant' needs a URDF/SDFormat arm or a planar chain")
    return continuous, servo


@dc.dataclass
class _Loop:
    """What the steps of :func:`build_diagram` share: the scenario decoded once, and the
    loop's signals as they are added."""

    scenario: Scenario
    continuous: str
    servo: str
    track_energy: bool
    builder: DiagramBuilder
    n: int = 0
    period: float = 0.0
    models: tuple = ()
    traj: object = None
    observer_gain: object = None  # Y of the observer
    device_state: object = None  # [q, v, energies]
    energy: object = None  # the device's energy integrals (ENERGY_STATES)
    applied_torque: object = None
    torque_in: object = None  # where the commanded torque goes
    human_ins: tuple = ()  # the device's inputs of the human torque
    human_torque: object = None
    estimate: object = None  # a continuous observer's estimate
    observer_torque_in: object = None
    device_torque: object = None  # the commanded torque (the servo's output)
    device_state_measured: object = None  # what the servo samples (add_sensors)
    tick_times: object = None  # a variable rate's tick times (None: every period)
    proxy_state: object = None
    proxy_layout: object = None
    geometry: object = None  # the objects' contacts (vtc_drake.models.geometry.ProxyGeometry)

    def __post_init__(self):
        from vtc_drake.models.geometry import scenario_geometry

        s = self.scenario
        self.n = s.num_joints
        self.period = s.period
        self.geometry = scenario_geometry(s)
        self.models = device_models(s)
        self.traj = HandTrajectory(s.human.waypoints, s.human.sine)
        self.observer_gain = s.observer.gain_matrix(self.n)

    @property
    def discrete_observer(self) -> bool:
        return self.scenario.observer.sampling == "discrete"

    def add(self, name, system):
        return self.builder.AddNamedSystem(name, system)

    def connect(self, a, b):
        self.builder.Connect(a, b)


def tick_schedule(scenario: Scenario, tick_times=None):
    """The tick times of a variable-rate loop: ``tick_times`` as given (checked), or drawn
    from ``faults.period_jitter``; ``None`` for the constant rate. The times start at 0,
    increase, and end with the first tick past ``duration``."""
    if tick_times is None:
        j = scenario.faults.period_jitter
        if not j:
            return None
        from vtc_drake.systems.device_faults import jittered_tick_times

        return jittered_tick_times(scenario.period, scenario.duration, j, scenario.faults.seed)
    t = np.asarray(tick_times, float).reshape(-1)
    if len(t) < 2 or not np.isfinite(t).all() or t[0] != 0.0 or not (np.diff(t) > 0).all():
        raise ConfigError(f"tick_times (length {len(t)}) must start at 0 and increase")
    if t[-1] <= scenario.duration:
        raise ConfigError(f"tick_times end at {t[-1]:g} s: they must reach past "
                          f"duration={scenario.duration:g} s")
    return t


def build_diagram(scenario: Scenario, *, meshcat=None, track_energy: bool = True,
                  log: bool = True, scene=None, backend: str = "python",
                  continuous: str | None = None, servo: str | None = None, tick_times=None):
    """Build the sampled-data haptic loop of ``scenario`` as a Drake ``Diagram``.

    Two independent choices (:func:`resolve_choices`; ``backend`` names common pairs):

    * ``continuous`` (:data:`CONTINUOUS`): ``"reference"`` the Python LeafSystems
      ``device`` (:class:`HapticDevice`), ``observer`` (:class:`ForceObserver`) and ``human``;
      ``"compiled"`` Drake systems built from the same equations
      (:mod:`vtc_drake.systems.symbolic_backend`: ``device`` an ``Integrator`` of
      ``device_dynamics``, the hand a ``TrajectorySource`` and a ``MatrixGain``);
      ``"plant"`` the device as a continuous ``MultibodyPlant`` (``device_plant``, with
      ``device_damping``, ``device_force``) for URDF arms and long chains
      (:func:`multibody_device_model`). The device state is ``[q, v]`` in every case; with
      ``track_energy``, the energy integrals are their own system ``energy``
      (:data:`~vtc_drake.systems.haptic_device.ENERGY_STATES`).
    * ``servo`` (:data:`SERVOS`): ``"modular"`` the discrete systems ``coupling``
      (:class:`Coupling`), ``proxy`` (:class:`VirtualProxy`), ``walls`` (:class:`VirtualWalls`,
      absent without walls) and, when sampled, ``observer`` (:class:`DiscreteForceObserver`);
      ``"fused"`` all of them as one ``servo`` (:class:`HapticServo`, compiled kernels). The
      human is compiled whenever the servo is fused or the continuous half compiled.

    Both servos give the commanded torque and the proxy's state (``device_torque``,
    ``proxy_state`` of :class:`_Loop`), so logging and drawing are one path. With ``log``,
    loggers sample every period (:data:`LOGGED_PORTS`; one multiplexed ``log`` for the fused
    servo). With ``meshcat``, a ``visualizer`` draws device, proxy and walls live. With a
    compiled or plant continuous half, call :func:`initialize_context` on a new context
    (``simulate`` does).
    """
    scenario.validate()
    schedule = tick_schedule(scenario, tick_times)
    continuous, servo = resolve_choices(scenario, backend, continuous, servo,
                                        variable_rate=schedule is not None)
    loop = _Loop(scenario, continuous, servo, track_energy, DiagramBuilder())
    loop.tick_times = schedule
    add_device(loop)
    add_human(loop)
    if track_energy:
        add_energy_meter(loop)
    add_continuous_observer(loop)
    add_sensors(loop)
    if servo == "fused":
        add_fused_servo(loop)
    else:
        add_modular_servo(loop)
    add_torque_delay(loop)
    if log:
        add_loggers(loop)
    if meshcat is not None or scene is not None:
        add_visualizer(loop, meshcat, scene)
    diagram = loop.builder.Build()
    diagram.set_name(f"haptic_loop[{scenario.name}]")
    return diagram


def build_device_diagram(scenario: Scenario):
    """The continuous half alone (device, torque saturation, human; the fast backend's
    choice of how it is built), as a device behind a servo of its own: input port ``torque``
    (the command held over each period), output ports ``device_state`` ``[q, v]``,
    ``applied_torque`` (after saturation) and ``human_torque``. What
    :class:`~vtc_drake.realtime.device_io.StandInDevice` runs."""
    continuous, _ = resolve_choices(scenario, "fast", None, None)
    loop = _Loop(scenario, continuous, "fused", False, DiagramBuilder())
    add_device(loop)
    add_human(loop)
    b = loop.builder
    b.ExportInput(loop.torque_in, "torque")
    b.ExportOutput(loop.device_state, "device_state")
    b.ExportOutput(loop.applied_torque, "applied_torque")
    b.ExportOutput(loop.human_torque, "human_torque")
    diagram = b.Build()
    diagram.set_name(f"device[{scenario.name}]")
    return diagram


def add_device(loop: _Loop) -> None:
    """The device (continuous), its torque saturation and its state ``[q, v]``."""
    from vtc_drake.systems import symbolic_backend as sb

    dev = loop.scenario.device
    true_model = loop.models[0]
    if loop.continuous == "reference":
        device = loop.add("device", HapticDevice(true_model, dev.damping, dev.torque_limit,
                                                 dev.q0, dev.v0))
        loop.device_state = device.GetOutputPort("state")
        loop.applied_torque = device.GetOutputPort("applied_torque")
        loop.torque_in = device.GetInputPort("torque")
        loop.human_ins = (device.GetInputPort("human_torque"),)
        return
    sat = loop.add("saturation", sb.saturation_system(dev.torque_limit))
    loop.applied_torque = sat.get_output_port()
    loop.torque_in = sat.get_input_port()
    if loop.continuous == "plant":  # its forward dynamics in C++
        plant_model = _plant_device(true_model, False)
        loop.device_state, tau_in, human_in = sb.add_multibody_device(
            loop.builder, plant_model, dev.damping)
        loop.connect(sat.get_output_port(), tau_in)
        loop.human_ins = (human_in,)
        return
    # compiled: an Integrator holding [q, v] fed by its (stateless) dynamics ẋ = f(x, τ, F_h),
    # whose one evaluation also gives the powers the energy integrals integrate
    n = loop.n
    device = loop.add("device", sb.integrator(2 * n))
    dev_in = loop.add("device_input", sb.multiplexer([2 * n, n, n]))
    dynamics = loop.add("device_dynamics", sb.device_dynamics_system(
        true_model, dev.damping, track_energy=loop.track_energy))
    loop.connect(device.get_output_port(), dev_in.get_input_port(0))
    loop.connect(dev_in.get_output_port(), dynamics.get_input_port())
    if loop.track_energy:
        split = loop.add("device_rates", Demultiplexer([2 * n, len(ENERGY_STATES)]))
        energy = loop.add("energy", sb.integrator(len(ENERGY_STATES)))
        loop.connect(dynamics.get_output_port(), split.get_input_port(0))
        loop.connect(split.get_output_port(0), device.get_input_port())
        loop.connect(split.get_output_port(1), energy.get_input_port())
        loop.energy = energy.get_output_port()
    else:
        loop.connect(dynamics.get_output_port(), device.get_input_port())
    loop.connect(sat.get_output_port(), dev_in.get_input_port(1))
    loop.device_state = device.get_output_port()
    loop.human_ins = (dev_in.get_input_port(2),)


def add_human(loop: _Loop) -> None:
    """The human: a Python LeafSystem, or Drake primitives when the rest is compiled (it is
    evaluated at every derivative)."""
    s, h = loop.scenario, loop.scenario.human
    if h.kind == "task_space":  # the device's kinematics: a Python LeafSystem on any backend
        from vtc_drake.systems.human import TaskSpaceHuman

        human = loop.add("human", TaskSpaceHuman(s.device.arm, h.stiffness, h.damping,
                                                 loop.traj, h.point))
        loop.human_torque = human.GetOutputPort("human_torque")
        loop.connect(loop.device_state, human.GetInputPort("device_state"))
    elif loop.continuous == "compiled" or loop.servo == "fused":
        loop.human_torque = _compiled_human(loop.builder, s, loop.traj, loop.device_state)
    else:
        if h.kind == "impedance":
            human = ImpedanceHuman(h.stiffness, h.damping, loop.traj)
        else:
            human = ForceProfileHuman(loop.traj)
        human = loop.add("human", human)
        loop.human_torque = human.GetOutputPort("human_torque")
        loop.connect(loop.device_state, human.GetInputPort("device_state"))
    for port in loop.human_ins:
        loop.connect(loop.human_torque, port)


def add_energy_meter(loop: _Loop) -> None:
    """The device's energy integrals (:data:`~vtc_drake.systems.haptic_device.ENERGY_STATES`)
    as their own system ``energy``; the compiled device's dynamics give them already."""
    if loop.energy is not None:
        return
    from vtc_drake.systems import symbolic_backend as sb

    loop.energy = sb.add_energy_meter(loop.builder, loop.device_state, loop.applied_torque,
                                      loop.human_torque, loop.scenario.device.damping, loop.n)


def add_continuous_observer(loop: _Loop) -> None:
    """The continuous human-force observer (when the scenario's observer is continuous); it
    believes the estimated device model, and its damping is the device's nominal b_d."""
    if loop.discrete_observer:
        return
    s = loop.scenario
    n = loop.n
    Y = loop.observer_gain
    est_model = loop.models[1]
    if loop.continuous == "compiled":
        from vtc_drake.systems import symbolic_backend as sb

        obs_in = loop.add("observer_input", sb.multiplexer([2 * n, n]))
        observer = loop.add("observer", sb.observer_system(est_model, Y, s.device.damping,
                                                           2 * n))
        loop.connect(loop.device_state, obs_in.get_input_port(0))
        loop.connect(obs_in.get_output_port(), observer.get_input_port())
        loop.estimate = observer.get_output_port()
        loop.observer_torque_in = obs_in.get_input_port(1)
        return
    observer = loop.add("observer", ForceObserver(est_model, Y, s.device.damping,
                                                  v0=s.device.v0))
    loop.estimate = observer.GetOutputPort("human_torque_estimate")
    loop.connect(loop.device_state, observer.GetInputPort("device_state"))
    loop.observer_torque_in = observer.GetInputPort("torque")


def _observer_torque(loop: _Loop):
    """What the observer reads as the motor torque: the applied (saturated) one for the
    anti-wind-up, else the commanded one."""
    return loop.applied_torque if loop.scenario.observer.antiwindup else loop.device_torque


def add_fused_servo(loop: _Loop) -> None:
    """The whole discrete half as one :class:`HapticServo`."""
    cc = loop.scenario.coupling
    _, est_model, proxy_model = loop.models
    servo = loop.add("servo", HapticServo.from_scenario(
        loop.scenario, est_model, proxy_model, tick_times=loop.tick_times,
        geometry=loop.geometry))
    loop.device_torque = servo.GetOutputPort("device_torque")
    loop.connect(loop.device_state_measured, servo.GetInputPort("device_state"))
    loop.connect(loop.applied_torque, servo.GetInputPort("applied_torque"))
    if cc.human_force == "true":
        loop.connect(loop.human_torque, servo.GetInputPort("human_force"))
    elif not loop.discrete_observer:
        loop.connect(loop.estimate, servo.GetInputPort("human_force"))
    if loop.observer_torque_in is not None:
        loop.connect(_observer_torque(loop), loop.observer_torque_in)
    loop.proxy_state = servo.GetOutputPort("state")
    loop.proxy_layout = servo.layout.proxy


def add_sensors(loop: _Loop) -> None:
    """What the discrete half samples: the device state, or with encoder quantisation or
    velocity noise (:class:`~vtc_drake.config.DeviceFaults`) a ``sensors`` system
    (:class:`~vtc_drake.systems.device_faults.DeviceSensors`)."""
    f = loop.scenario.faults
    loop.device_state_measured = loop.device_state
    if not f.sensing:
        return
    from vtc_drake.systems.device_faults import DeviceSensors, fault_draws

    noise, _ = fault_draws(f, loop.n, loop.scenario.num_ticks + 2)
    sensors = loop.add("sensors", DeviceSensors(loop.n, loop.period, f.encoder_counts, noise))
    loop.connect(loop.device_state, sensors.GetInputPort("device_state"))
    loop.device_state_measured = sensors.GetOutputPort("measured_state")


def add_torque_delay(loop: _Loop) -> None:
    """The commanded torque to the motors, ``faults.torque_delay`` ticks late (a Drake
    ``ZeroOrderHold`` or ``DiscreteTimeDelay`` named ``torque_delay``) when set; zero torque
    until the first command arrives."""
    d = loop.scenario.faults.torque_delay
    if not d:
        loop.connect(loop.device_torque, loop.torque_in)
        return
    from pydrake.systems.primitives import DiscreteTimeDelay, ZeroOrderHold

    # a periodic sample at t_k reads the servo's output before its tick-k update, which is
    # already one tick: a hold for one tick, a delay line of d − 1 samples for more
    delay = loop.add("torque_delay", ZeroOrderHold(loop.period, loop.n) if d == 1 else
                     DiscreteTimeDelay(loop.period, int(d) - 1, loop.n))
    loop.connect(loop.device_torque, delay.get_input_port())
    loop.connect(delay.get_output_port(), loop.torque_in)


def add_modular_servo(loop: _Loop) -> None:
    """The discrete half as its LeafSystems: sampled observer, coupling, proxy, walls."""
    s, n, T = loop.scenario, loop.n, loop.period
    cc, dev = s.coupling, s.device
    _, est_model, proxy_model = loop.models
    if loop.discrete_observer:
        observer = loop.add("observer", DiscreteForceObserver(
            est_model, loop.observer_gain, dev.damping, T))
        loop.connect(loop.device_state_measured, observer.GetInputPort("device_state"))
        loop.estimate = observer.GetOutputPort("human_torque_estimate")
        loop.observer_torque_in = observer.GetInputPort("torque")
    m = s.num_contact_rows
    coupling = loop.add("coupling", make_coupling_system(
        s, est_model, proxy_model))
    proxy = loop.add("proxy", VirtualProxy(proxy_model, T, s.proxy.q0, s.proxy.v0, m))
    loop.device_torque = coupling.GetOutputPort("device_torque")
    loop.connect(_observer_torque(loop), loop.observer_torque_in)
    loop.connect(loop.device_state_measured, coupling.GetInputPort("device_state"))
    loop.connect(proxy.GetOutputPort("state"), coupling.GetInputPort("proxy_state"))
    force = loop.human_torque if cc.human_force == "true" else loop.estimate
    loop.connect(force, coupling.GetInputPort("human_force"))
    loop.connect(coupling.GetOutputPort("proxy_impedance"),
                 proxy.GetInputPort("coupling_impedance"))
    if m:
        walls = loop.add("walls", VirtualWalls([Wall.from_config(w, T) for w in s.walls], n, T,
                                               loop.geometry))
        loop.connect(proxy.GetOutputPort("state"), walls.GetInputPort("proxy_state"))
        loop.connect(walls.GetOutputPort("contacts"), proxy.GetInputPort("contacts"))
        loop.connect(walls.GetOutputPort("device_pulse"), coupling.GetInputPort("device_pulse"))
        contacts = walls.GetOutputPort("contacts")
    else:
        zero = loop.add("no_pulse", ConstantVectorSource(np.zeros(n)))
        loop.connect(zero.get_output_port(), coupling.GetInputPort("device_pulse"))
        none = loop.add("no_contacts", ConstantVectorSource(np.zeros(0)))
        loop.connect(none.get_output_port(), proxy.GetInputPort("contacts"))
        contacts = none.get_output_port()
    if coupling.HasInputPort("contacts"):  # a passivated coupling solves the proxy's step
        loop.connect(contacts, coupling.GetInputPort("contacts"))
    loop.proxy_state = proxy.GetOutputPort("state")
    loop.proxy_layout = proxy.layout


#: the ports a coupling system has (:class:`Coupling`; a ``CustomCoupling``'s system too)
COUPLING_PORTS = (("input", ("device_state", "proxy_state", "human_force", "device_pulse")),
                  ("output", ("proxy_impedance", "device_torque")))


def make_coupling_system(scenario: Scenario, device_model, proxy_model):
    """The coupling ``LeafSystem`` of ``scenario.coupling``: :class:`Coupling` for the built-in
    kinds; for a :class:`~vtc_drake.config.CustomCoupling` the system its function returns,
    called as ``function(config, device_model, proxy_model, period, num_walls,
    device_state_size)`` (the device state is ``[q, v]``: ``2 n``), checked for the ports of
    :data:`COUPLING_PORTS`."""
    cc, n, T = scenario.coupling, scenario.num_joints, scenario.period
    m = scenario.num_contact_rows
    if cc.kind != "custom":
        B_vc, K_vc, b_v = cc.matrices(n)
        return Coupling(cc.kind, device_model, proxy_model, T, B_vc, K_vc, b_v, eta=cc.eta,
                        coupling_terms=cc.coupling_terms, q1_0=scenario.device.q0,
                        num_walls=m, passivity=cc.passivity)
    try:
        system = cc.factory()(cc, device_model, proxy_model, T, m, 2 * n)
    except ConfigError:
        raise
    except Exception as e:  # noqa: BLE001 - the user's code: say whose and what
        raise ConfigError(f"coupling.system={cc.system!r} raised {type(e).__name__}: {e}") \
            from None
    missing = []
    for kind, names in COUPLING_PORTS:
        has = system.HasInputPort if kind == "input" else system.HasOutputPort
        missing += [f"{kind} {nm!r}" for nm in names if not has(nm)]
    if missing:
        raise ConfigError(f"coupling.system={cc.system!r} returned a system without the "
                          f"coupling's ports: {', '.join(missing)}")
    return system


def add_loggers(loop: _Loop) -> None:
    """Loggers sampling every period: one per signal of :data:`LOGGED_PORTS` for the modular
    servo, one multiplexed ``log`` for the fused one (a logger per signal costs ~2 µs a tick
    each), read back by :func:`vtc_drake.loop.simulate.simulate`."""
    T = loop.period
    if loop.servo == "fused":
        signals = [loop.device_state, loop.proxy_state, loop.human_torque, loop.device_torque,
                   loop.applied_torque]
        if not loop.discrete_observer:
            signals.append(loop.estimate)
        if loop.energy is not None:
            signals.append(loop.energy)
        mux = loop.add("log_mux", Multiplexer([p.size() for p in signals]))
        for i, port in enumerate(signals):
            loop.connect(port, mux.get_input_port(i))
        if loop.tick_times is None:
            LogVectorOutput(mux.get_output_port(), loop.builder, T).set_name("log")
        else:  # sampled at each tick by the scheduled advance (guard.advance)
            from pydrake.systems.framework import TriggerType

            LogVectorOutput(mux.get_output_port(), loop.builder,
                            {TriggerType.kForced}).set_name("log")
        return
    logged = {
        "log_device": loop.device_state,
        "log_proxy": loop.proxy_state,
        "log_observer": loop.estimate,
        "log_human": loop.human_torque,
        "log_command": loop.device_torque,
        "log_applied": loop.applied_torque,
    }
    if loop.energy is not None:
        logged["log_energy"] = loop.energy
    if loop.builder.HasSubsystemNamed("coupling"):
        coupling = loop.builder.GetSubsystemByName("coupling")
        if coupling.HasOutputPort("passivity"):
            logged["log_passivity"] = coupling.GetOutputPort("passivity")
    for name, port in logged.items():
        LogVectorOutput(port, loop.builder, T).set_name(name)


def add_visualizer(loop: _Loop, meshcat, scene) -> None:
    """A ``visualizer`` drawing device, proxy and walls in meshcat as the simulation runs."""
    from vtc_drake.output.visualization import ArmScene, LiveVisualizer

    s = loop.scenario
    b = loop.builder
    source = b.GetSubsystemByName("hand_trajectory") if b.HasSubsystemNamed(
        "hand_trajectory") else None
    joint_hand = getattr(s.human, "kind", "") == "impedance"
    if scene is None:
        scene = ArmScene(
            meshcat,
            device_lengths=s.device.arm.draw_lengths(),
            proxy_lengths=s.proxy.arm.draw_lengths(),
            walls=[(w.joint, w.position, w.side) for w in s.walls],
            hand_target=joint_hand,
        )
    geometry_scene = None
    if s.objects:  # the objects and the proxy's collision geometry, from SceneGraph
        from vtc_drake.output.visualization import GeometryScene

        geometry_scene = GeometryScene(scene.meshcat, s)
    # the hand's target: the trajectory source's output where there is one (vtc play moves
    # it), else the scenario's trajectory evaluated at the time
    hand = None
    if joint_hand:
        hand = "port" if source is not None else loop.traj
    vis = loop.add("visualizer", LiveVisualizer(scene, loop.n, 2 * loop.n,
                                                loop.proxy_layout,
                                                geometry_scene=geometry_scene, hand=hand))
    loop.connect(loop.device_state, vis.GetInputPort("device_state"))
    loop.connect(loop.proxy_state, vis.GetInputPort("proxy_state"))
    if hand == "port":
        loop.connect(source.get_output_port(), vis.GetInputPort("hand_target"))


def _compiled_human(builder, scenario, traj, device_state):
    """The human as Drake primitives (``TrajectorySource`` + ``MatrixGain``); returns its
    torque port."""
    from vtc_drake.systems import symbolic_backend as sb

    h, n = scenario.human, scenario.num_joints
    src = sb.hand_trajectory_source(traj, scenario.duration + scenario.period, scenario.period)
    if h.kind != "impedance":
        return builder.AddNamedSystem("human", src).get_output_port()
    hand = builder.AddNamedSystem("hand_trajectory", src)
    h_in = builder.AddNamedSystem("human_input", sb.multiplexer([n, 2 * n]))
    human = builder.AddNamedSystem(
        "human", sb.impedance_human_system(h.stiffness, h.damping, n, 2 * n))
    builder.Connect(hand.get_output_port(), h_in.get_input_port(0))
    builder.Connect(device_state, h_in.get_input_port(1))
    builder.Connect(h_in.get_output_port(), human.get_input_port())
    return human.get_output_port()


def initialize_context(diagram, context, scenario: Scenario) -> None:
    """Set the initial continuous states that compiled or plant subsystems cannot declare
    themselves: the device's ``[q0, v0]``, the energy integrals' zeros and the observer's
    ``z0 = −Y v0``. A no-op for the reference systems, which declare their own."""
    n = scenario.num_joints
    dev = scenario.device
    if diagram.HasSubsystemNamed("device_plant"):
        plant = diagram.GetSubsystemByName("device_plant")
        pctx = plant.GetMyMutableContextFromRoot(context)
        plant.SetPositionsAndVelocities(pctx, np.concatenate([dev.q0, dev.v0]))
    else:
        device = diagram.GetSubsystemByName("device")
        if isinstance(device, HapticDevice):
            return
        device.GetMyMutableContextFromRoot(context).SetContinuousState(
            np.concatenate([dev.q0, dev.v0]))
    if diagram.HasSubsystemNamed("energy"):
        ectx = diagram.GetSubsystemByName("energy").GetMyMutableContextFromRoot(context)
        ectx.SetContinuousState(np.zeros(ectx.num_continuous_states()))
    if diagram.HasSubsystemNamed("observer"):
        octx = diagram.GetSubsystemByName("observer").GetMyMutableContextFromRoot(context)
        if octx.num_continuous_states():
            octx.SetContinuousState(-scenario.observer.gain_matrix(n) @ np.asarray(dev.v0, float))
