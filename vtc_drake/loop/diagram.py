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
from vtc_drake.plan import LoopPlan, plan_of, plant_device
from vtc_drake.systems.coupling import Coupling
from vtc_drake.systems.force_observer import DiscreteForceObserver, ForceObserver
from vtc_drake.systems.haptic_device import ENERGY_STATES, HapticDevice
from vtc_drake.systems.haptic_servo import HapticServo
from vtc_drake.systems.human import ForceProfileHuman, ImpedanceHuman
from vtc_drake.systems.virtual_proxy import VirtualProxy
from vtc_drake.systems.virtual_wall import VirtualWalls

__all__ = [
    "COUPLING_PORTS",
    "make_coupling_system",
    "add_continuous_observer",
    "add_device",
    "add_fused_servo",
    "add_human",
    "add_loggers",
    "add_modular_servo",
    "add_visualizer",
    "LOOP_PORTS",
    "BuiltLoop",
    "build_loop",
    "add_exports",
    "build_device_diagram",
    "build_diagram",
    "initialize_context",
]


@dc.dataclass
class _Loop:
    """What the steps of :func:`build_diagram` share: the plan (the scenario decoded once),
    and the loop's signals as they are added."""

    plan: LoopPlan
    track_energy: bool
    builder: DiagramBuilder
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
    proxy_state: object = None
    proxy_layout: object = None
    servo_as: str | None = None  # the device diagram's own choice of how the human is built
    passivity: object = None  # the passivity mechanism's columns (a port), when there is one
    fault: object = None  # the fused servo's fault code (a port)
    measured_state: object = None  # encoder-only sensing: [q̃_k, v̂_k] as the servo read them
    compensation: object = None  # the GravityCompensation system, when there is one
    servo_system: object = None  # the fused HapticServo
    exported: dict = dc.field(default_factory=dict)  # LOOP_PORTS name -> the port exported
    estimate_lag: int = 0  # ticks the exported estimate trails the modular observer's
    logger: object = None
    hand_source: object = None  # the compiled hand's TrajectorySource

    def __post_init__(self):
        self.observer_gain = self.plan.observer_gain

    scenario = property(lambda self: self.plan.scenario)
    continuous = property(lambda self: self.plan.continuous)
    servo = property(lambda self: self.servo_as or self.plan.servo)
    n = property(lambda self: self.plan.n)
    period = property(lambda self: self.plan.period)
    models = property(lambda self: self.plan.models)
    traj = property(lambda self: self.plan.hand)
    geometry = property(lambda self: self.plan.geometry)
    tick_times = property(lambda self: self.plan.tick_times)

    @property
    def discrete_observer(self) -> bool:
        return self.scenario.observer.sampling == "discrete"

    def add(self, name, system):
        return self.builder.AddNamedSystem(name, system)

    def connect(self, a, b):
        self.builder.Connect(a, b)


def build_loop(scenario: Scenario | LoopPlan, *, meshcat=None, track_energy: bool = True,
                  log: bool = True, scene=None, backend: str = "python",
                  continuous: str | None = None, servo: str | None = None,
                  tick_times=None) -> "BuiltLoop":
    """Build the sampled-data haptic loop of ``scenario`` as a Drake ``Diagram``: from its
    :class:`~vtc_drake.plan.LoopPlan` (resolved here from a Scenario, with the choices below;
    a plan carries its own).

    Two independent choices (:func:`~vtc_drake.plan.resolve_choices`; ``backend`` names common pairs):

    * ``continuous`` (:data:`~vtc_drake.plan.CONTINUOUS`): ``"reference"`` the Python LeafSystems
      ``device`` (:class:`HapticDevice`), ``observer`` (:class:`ForceObserver`) and ``human``;
      ``"compiled"`` Drake systems built from the same equations
      (:mod:`vtc_drake.systems.symbolic_backend`: ``device`` an ``Integrator`` of
      ``device_dynamics``, the hand a ``TrajectorySource`` and a ``MatrixGain``);
      ``"plant"`` the device as a continuous ``MultibodyPlant`` (``device_plant``, with
      ``device_damping``, ``device_force``) for URDF arms and long chains
      (:func:`~vtc_drake.plan.plant_device`). The device state is ``[q, v]`` in every case; with
      ``track_energy``, the energy integrals are their own system ``energy``
      (:data:`~vtc_drake.systems.haptic_device.ENERGY_STATES`).
    * ``servo`` (:data:`~vtc_drake.plan.SERVOS`): ``"modular"`` the discrete systems ``coupling``
      (:class:`Coupling`), ``proxy`` (:class:`VirtualProxy`), ``walls`` (:class:`VirtualWalls`,
      absent without walls) and, when sampled, ``observer`` (:class:`DiscreteForceObserver`);
      ``"fused"`` all of them as one ``servo`` (:class:`HapticServo`, compiled kernels). The
      human is compiled whenever the servo is fused or the continuous half compiled.

    Whichever way it is built, the diagram exports the output ports of :data:`LOOP_PORTS`
    (the same names, sizes and meaning for both servos); callers read the loop through them.
    With ``log``, one logger samples them every period (:class:`BuiltLoop`'s ``log_layout``
    names its columns). With ``meshcat``, a ``visualizer`` draws device, proxy and walls live.
    With a compiled or plant continuous half, call :func:`initialize_context` on a new context
    (``simulate`` does). Returns the :class:`BuiltLoop`: the diagram and the handles of the
    systems a caller drives (the fused servo, the hand's trajectory source, the logger).
    """
    plan = plan_of(scenario, backend=backend, continuous=continuous, servo=servo,
                   tick_times=tick_times)
    loop = _Loop(plan, track_energy, DiagramBuilder())
    servo = plan.servo
    add_device(loop)
    add_human(loop)
    if track_energy:
        add_energy_meter(loop)
    add_continuous_observer(loop)
    add_sensors(loop)
    add_gravity_compensation(loop)
    if servo == "fused":
        add_fused_servo(loop)
    else:
        add_modular_servo(loop)
    add_torque_delay(loop)
    add_exports(loop)
    if log:
        add_loggers(loop)
    visualizer = None
    if meshcat is not None or scene is not None:
        visualizer = add_visualizer(loop, meshcat, scene)
    diagram = loop.builder.Build()
    diagram.set_name(f"haptic_loop[{plan.scenario.name}]")
    return BuiltLoop(
        diagram=diagram, plan=plan, servo=loop.servo_system,
        hand_source=loop.hand_source,
        visualizer=visualizer, logger=loop.logger,
        log_layout=_log_layout(loop) if log else {}, estimate_lag=loop.estimate_lag)


def build_diagram(scenario: Scenario | LoopPlan, **kw):
    """The Drake ``Diagram`` of :func:`build_loop` (the same arguments): the loop, its output
    ports those of :data:`LOOP_PORTS`."""
    return build_loop(scenario, **kw).diagram


@dc.dataclass(frozen=True)
class BuiltLoop:
    """A built loop: the diagram, the plan it was built from, and stored handles of the
    systems a caller drives (so no caller looks a system up by its name). ``log_layout``
    maps each logged port of :data:`LOOP_PORTS` to its columns of the logger's data;
    ``estimate_lag`` is 1 when the exported estimate is the fused servo's own (its state
    after tick k, read at t_k+1), 0 when it is an observer's output at t_k."""

    diagram: object
    plan: LoopPlan
    servo: object  # the fused HapticServo, or None
    hand_source: object  # the hand's TrajectorySource (compiled hands), or None
    visualizer: object  # the LiveVisualizer, or None
    logger: object  # the VectorLogSink of the exported ports, or None
    log_layout: dict
    estimate_lag: int = 0


def build_device_diagram(scenario: Scenario):
    """The continuous half alone (device, torque saturation, human; the fast backend's
    choice of how it is built), as a device behind a servo of its own: input port ``torque``
    (the command held over each period), output ports ``device_state`` ``[q, v]``,
    ``applied_torque`` (after saturation) and ``human_torque``. What
    :class:`~vtc_drake.realtime.device_io.StandInDevice` runs."""
    plan = plan_of(scenario, backend="fast")
    loop = _Loop(plan, False, DiagramBuilder(), servo_as="fused")
    add_device(loop)
    add_human(loop)
    b = loop.builder
    b.ExportInput(loop.torque_in, "torque")
    b.ExportOutput(loop.device_state, "device_state")
    b.ExportOutput(loop.applied_torque, "applied_torque")
    b.ExportOutput(loop.human_torque, "human_torque")
    diagram = b.Build()
    diagram.set_name(f"device[{plan.scenario.name}]")
    return diagram


def add_device(loop: _Loop) -> None:
    """The device (continuous), its torque saturation and its state ``[q, v]``, with the
    scenario's ``device.friction`` and ``device.gravity`` (docs/model.md, Friction, Gravity)."""
    from vtc_drake.systems import symbolic_backend as sb
    from vtc_drake.systems.haptic_device import energy_states

    dev = loop.scenario.device
    true_model = loop.models[0]
    physics = {"friction": dev.friction, "gravity": dev.gravity}
    if loop.continuous == "reference":
        device = loop.add("device", HapticDevice(true_model, dev.damping, dev.torque_limit,
                                                 dev.q0, dev.v0, **physics))
        loop.device_state = device.GetOutputPort("state")
        loop.applied_torque = device.GetOutputPort("applied_torque")
        loop.torque_in = device.GetInputPort("torque")
        loop.human_ins = (device.GetInputPort("human_torque"),)
        return
    sat = loop.add("saturation", sb.saturation_system(dev.torque_limit))
    loop.applied_torque = sat.get_output_port()
    loop.torque_in = sat.get_input_port()
    if loop.continuous == "plant":  # its forward dynamics in C++
        plant_model = plant_device(true_model, False)
        loop.device_state, tau_in, human_in = sb.add_multibody_device(
            loop.builder, plant_model, dev.damping, **physics)
        loop.connect(sat.get_output_port(), tau_in)
        loop.human_ins = (human_in,)
        return
    # compiled: an Integrator holding [q, v] fed by its (stateless) dynamics ẋ = f(x, τ, F_h),
    # whose one evaluation also gives the powers the energy integrals integrate
    n = loop.n
    device = loop.add("device", sb.integrator(2 * n))
    dev_in = loop.add("device_input", sb.multiplexer([2 * n, n, n]))
    dynamics = loop.add("device_dynamics", sb.device_dynamics_system(
        true_model, dev.damping, track_energy=loop.track_energy, **physics))
    loop.connect(device.get_output_port(), dev_in.get_input_port(0))
    loop.connect(dev_in.get_output_port(), dynamics.get_input_port())
    if loop.track_energy:
        energies = len(energy_states(dev.friction))
        split = loop.add("device_rates", Demultiplexer([2 * n, energies]))
        energy = loop.add("energy", sb.integrator(energies))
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
        loop.human_torque, loop.hand_source = _compiled_human(loop.builder, s, loop.traj,
                                                              loop.device_state)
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

    dev = loop.scenario.device
    loop.energy = sb.add_energy_meter(loop.builder, loop.device_state, loop.applied_torque,
                                      loop.human_torque, dev.damping, loop.n,
                                      friction=dev.friction)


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
    anti-wind-up, else the commanded one (without the gravity compensation: the observer
    knows no gravity)."""
    return _applied_without_compensation(loop) if loop.scenario.observer.antiwindup else \
        loop.device_torque


def _applied_without_compensation(loop: _Loop):
    """The applied torque, less the servo's gravity compensation when it has one."""
    return loop.applied_torque if loop.compensation is None else \
        loop.compensation.GetOutputPort("observer_torque")


def add_fused_servo(loop: _Loop) -> None:
    """The whole discrete half as one :class:`HapticServo`."""
    cc = loop.scenario.coupling
    servo = loop.add("servo", HapticServo.from_plan(loop.plan))
    loop.servo_system = servo
    loop.fault = servo.GetOutputPort("fault")
    loop.device_torque = servo.GetOutputPort("device_torque")
    loop.connect(loop.device_state_measured, servo.GetInputPort("device_state"))
    loop.connect(_applied_without_compensation(loop), servo.GetInputPort("applied_torque"))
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
    (:class:`~vtc_drake.systems.device_faults.DeviceSensors`), or with encoder-only sensing
    (:class:`~vtc_drake.config.EncoderSensing`) the encoder's positions and the velocity
    estimator's velocity (:func:`add_encoder`)."""
    f = loop.scenario.faults
    loop.device_state_measured = loop.device_state
    if loop.scenario.device.sensing.kind == "encoder":
        add_encoder(loop)
        return
    if not f.sensing:
        return
    from vtc_drake.systems.device_faults import DeviceSensors

    sensors = loop.add("sensors", DeviceSensors(loop.n, loop.period, f.encoder_counts,
                                                loop.plan.velocity_noise))
    loop.connect(loop.device_state, sensors.GetInputPort("device_state"))
    loop.device_state_measured = sensors.GetOutputPort("measured_state")


def add_gravity_compensation(loop: _Loop) -> None:
    """With gravity and ``device.gravity_compensation``: a ``gravity_compensation`` system
    (:class:`~vtc_drake.systems.device_as_built.GravityCompensation`) on the *estimated*
    model at the servo's sampled position; its command input is wired by
    :func:`add_torque_delay`, its applied-torque input here."""
    dev = loop.scenario.device
    if not (dev.has_gravity and dev.gravity_compensation):
        return
    from vtc_drake.systems.device_as_built import GravityCompensation

    n = loop.n
    comp = loop.add("gravity_compensation", GravityCompensation(
        loop.models[1], dev.gravity, loop.period, dev.q0))
    split = loop.add("compensation_position", Demultiplexer([n, n]))
    loop.connect(loop.device_state_measured, split.get_input_port(0))
    loop.connect(split.get_output_port(0), comp.GetInputPort("position"))
    loop.connect(loop.applied_torque, comp.GetInputPort("applied_torque"))
    loop.compensation = comp


def add_encoder(loop: _Loop) -> None:
    """Encoder-only sensing: the servo reads ``[q̃_k, v̂_k]``, the positions rounded to the
    encoder's step (a ``sensors`` system; none for ``counts = 0``) and a ``velocity_estimator``
    (:class:`~vtc_drake.systems.device_as_built.VelocityEstimator`) on them; the
    ``measured_state`` port exports what it read at each tick."""
    from analysis.lti.estimators import estimator_coefficients
    from vtc_drake.systems.device_as_built import VelocityEstimator
    from vtc_drake.systems.device_faults import DeviceSensors

    sensing, n, T = loop.scenario.device.sensing, loop.n, loop.period
    state = loop.device_state
    if sensing.counts:
        sensors = loop.add("sensors", DeviceSensors(n, T, sensing.counts))
        loop.connect(state, sensors.GetInputPort("device_state"))
        state = sensors.GetOutputPort("measured_state")
    split = loop.add("encoder", Demultiplexer([n, n]))
    loop.connect(state, split.get_input_port(0))
    q = split.get_output_port(0)
    q0 = np.asarray(loop.scenario.device.q0, float)
    if sensing.step:
        q0 = sensing.step * np.round(q0 / sensing.step)
    b, a = estimator_coefficients(sensing.estimator, T)
    est = loop.add("velocity_estimator", VelocityEstimator(n, T, b, a, q0))
    loop.connect(q, est.GetInputPort("position"))
    read = loop.add("servo_reading", Multiplexer([n, n]))
    loop.connect(q, read.get_input_port(0))
    loop.connect(est.GetOutputPort("velocity"), read.get_input_port(1))
    loop.device_state_measured = read.get_output_port()
    logged = loop.add("measured_log", Multiplexer([n, n]))
    loop.connect(q, logged.get_input_port(0))
    loop.connect(est.GetOutputPort("last_velocity"), logged.get_input_port(1))
    loop.measured_state = logged.get_output_port()


def add_torque_delay(loop: _Loop) -> None:
    """The commanded torque to the motors: ``faults.torque_delay`` ticks late (a Drake
    ``ZeroOrderHold`` or ``DiscreteTimeDelay`` named ``torque_delay``) when set, zero torque
    until the first command arrives; then the actuator as built (:func:`add_actuator`)."""
    d = loop.scenario.faults.torque_delay
    command = loop.device_torque
    if loop.compensation is not None:  # the tick's command with the gravity compensation
        loop.connect(command, loop.compensation.GetInputPort("command"))
        command = loop.compensation.GetOutputPort("torque")
    if d:
        from pydrake.systems.primitives import DiscreteTimeDelay, ZeroOrderHold

        # a periodic sample at t_k reads the servo's output before its tick-k update, which
        # is already one tick: a hold for one tick, a delay line of d − 1 samples for more
        delay = loop.add("torque_delay", ZeroOrderHold(loop.period, loop.n) if d == 1 else
                         DiscreteTimeDelay(loop.period, int(d) - 1, loop.n))
        loop.connect(command, delay.get_input_port())
        command = delay.get_output_port()
    loop.connect(add_actuator(loop, command), loop.torque_in)


def add_actuator(loop: _Loop, command):
    """The actuator between the (delayed) command and the motor (``device.actuator``): the
    compute delay (a ``ZeroOrderHold`` ``compute_delay`` sampling at ``t_k + δT``), the DAC
    (``dac``, :class:`~vtc_drake.systems.device_as_built.TorqueDac`) and the amplifier's lag
    (a ``FirstOrderLowPassFilter`` ``amplifier``, time constant ``1/(2π f_a)``). Returns the
    torque port the motor reads."""
    act, n, T = loop.scenario.device.actuator, loop.n, loop.period
    if act.compute_delay > 0:
        from pydrake.systems.primitives import ZeroOrderHold

        hold = loop.add("compute_delay", ZeroOrderHold(T, n, offset_sec=act.compute_delay * T))
        loop.connect(command, hold.get_input_port())
        command = hold.get_output_port()
    if act.dac_bits:
        from vtc_drake.systems.device_as_built import TorqueDac

        dac = loop.add("dac", TorqueDac(act.dac_step(loop.scenario.device.torque_limit)))
        loop.connect(command, dac.GetInputPort("command"))
        command = dac.GetOutputPort("torque")
    if act.lag:
        from pydrake.systems.primitives import FirstOrderLowPassFilter

        amp = loop.add("amplifier", FirstOrderLowPassFilter(
            1.0 / (2.0 * np.pi * act.bandwidth), n))
        loop.connect(command, amp.get_input_port())
        command = amp.get_output_port()
    return command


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
    m = loop.plan.num_contact_rows
    coupling = loop.add("coupling", make_coupling_system(loop.plan, est_model, proxy_model))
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
        walls = loop.add("walls", VirtualWalls(loop.plan.walls, n, T, loop.geometry))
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
    if coupling.HasOutputPort("passivity"):
        loop.passivity = coupling.GetOutputPort("passivity")
    loop.proxy_state = proxy.GetOutputPort("state")
    loop.proxy_layout = proxy.layout


#: the ports a coupling system has (:class:`Coupling`; a ``CustomCoupling``'s system too)
COUPLING_PORTS = (("input", ("device_state", "proxy_state", "human_force", "device_pulse")),
                  ("output", ("proxy_impedance", "device_torque")))


def make_coupling_system(scenario, device_model, proxy_model, *,
                         num_contact_rows: int | None = None):
    """The coupling ``LeafSystem`` of a plan (:class:`~vtc_drake.plan.LoopPlan`) or of a
    validated ``scenario``: :class:`Coupling` with the plan's ``coupling_params`` for the
    built-in kinds; for a :class:`~vtc_drake.config.CustomCoupling` the system its function
    returns, called as ``function(config, device_model, proxy_model, period, num_walls,
    device_state_size)`` (the device state is ``[q, v]``: ``2 n``), checked for the ports of
    :data:`COUPLING_PORTS`. ``num_contact_rows`` is the plan's (counted from the scenario when
    not given)."""
    from vtc_drake.plan import LoopPlan, coupling_params
    from vtc_drake.plan import num_contact_rows as count_rows

    plan = scenario if isinstance(scenario, LoopPlan) else None
    if plan is not None:
        scenario = plan.scenario
    cc, n, T = scenario.coupling, scenario.num_joints, scenario.period
    if num_contact_rows is not None:
        m = num_contact_rows
    else:
        m = plan.num_contact_rows if plan is not None else count_rows(scenario)
    if cc.kind != "custom":
        params = plan.coupling_params if plan is not None and (
            num_contact_rows is None or num_contact_rows == plan.num_contact_rows) \
            else coupling_params(scenario, n, m)
        return Coupling(params, device_model, proxy_model)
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


#: the output ports every built loop exports, in order, with their meaning; both servos export
#: the same ones (``energy`` with ``track_energy``, ``passivity`` with a passivity mechanism)
LOOP_PORTS = {
    "device_state": "the device's [q, v] (2n)",
    "proxy_state": "the proxy's state, in proxy_layout(n, m) (servo.layouts)",
    "device_torque": "the commanded torque (n), held over each period",
    "applied_torque": "the torque the motors apply, after saturation (n)",
    "human_torque": "the hand's torque on the device (n)",
    "human_torque_estimate": "the observer's estimate of it (n); see BuiltLoop.estimate_lag",
    "energy": "the device's energy integrals (haptic_device.ENERGY_STATES)",
    "passivity": "the passivity mechanism's columns (servo.layouts.PASSIVITY_COLUMNS)",
    "fault": "the fused servo's fault code (1); the modular servo checks nothing: 0",
    "measured_state": "with encoder-only sensing: what the servo read at t_k, [q̃_k, v̂_k] "
                      "(2n)",
}


def _selection(loop: _Loop, name: str, port, part: slice, size: int):
    """A stateless ``MatrixGain`` picking ``part`` of ``port`` (C++: no Python callback)."""
    from pydrake.systems.primitives import MatrixGain

    D = np.zeros((part.stop - part.start, size))
    D[np.arange(D.shape[0]), np.arange(part.start, part.stop)] = 1.0
    pick = loop.add(name, MatrixGain(D))
    loop.connect(port, pick.get_input_port())
    return pick.get_output_port()


def add_exports(loop: _Loop) -> None:
    """The ports of :data:`LOOP_PORTS`, exported under their names: the fused servo's state
    sliced into the proxy's part, the sampled observer's estimate and the passivity
    columns (stateless selections), the modular servo's ports as they are."""
    b = loop.builder
    proxy_state, estimate, passivity = loop.proxy_state, loop.estimate, loop.passivity
    fault = loop.fault
    servo = loop.servo_system
    if servo is not None:
        lay, S = servo.layout, servo.layout.size
        p = slice(lay.proxy.offset, lay.proxy.offset + lay.proxy.size)
        proxy_state = _selection(loop, "proxy_state_of_servo", loop.proxy_state, p, S)
        if loop.discrete_observer:  # the servo's own observer: d̂_k in the state after tick k
            d = lay.observer.d_hat
            estimate = _selection(loop, "estimate_of_servo", loop.proxy_state,
                                  slice(d.start, d.stop), S)
            loop.estimate_lag = 1
        pas = lay.coupling.passivity
        if pas.stop > pas.start:
            passivity = _selection(loop, "passivity_of_servo", loop.proxy_state,
                                   slice(pas.start, pas.stop), S)
    if fault is None:
        fault = loop.add("no_fault_check", ConstantVectorSource(np.zeros(1))).get_output_port()
    ports = {"device_state": loop.device_state, "proxy_state": proxy_state,
             "device_torque": loop.device_torque, "applied_torque": loop.applied_torque,
             "human_torque": loop.human_torque, "human_torque_estimate": estimate,
             "energy": loop.energy, "passivity": passivity, "fault": fault,
             "measured_state": loop.measured_state}
    for name in LOOP_PORTS:
        if ports[name] is not None:
            b.ExportOutput(ports[name], name)
            loop.exported[name] = ports[name]


def _log_layout(loop: _Loop) -> dict:
    out, o = {}, 0
    for name, port in loop.exported.items():
        if name == "fault":
            continue
        out[name] = slice(o, o + port.size())
        o += port.size()
    return out


def add_loggers(loop: _Loop) -> None:
    """One logger, ``log``, of the exported ports (:data:`LOOP_PORTS`, the fault code aside)
    sampling every period, or at each tick of a variable rate (the scheduled advance forces
    it); a logger per signal costs ~2 µs a tick each."""
    names = [k for k in loop.exported if k != "fault"]
    mux = loop.add("log_mux", Multiplexer([loop.exported[k].size() for k in names]))
    for i, k in enumerate(names):
        loop.connect(loop.exported[k], mux.get_input_port(i))
    if loop.tick_times is None:
        logger = LogVectorOutput(mux.get_output_port(), loop.builder, loop.period)
    else:  # sampled at each tick by the scheduled advance (guard.advance_scheduled)
        from pydrake.systems.framework import TriggerType

        logger = LogVectorOutput(mux.get_output_port(), loop.builder, {TriggerType.kForced})
    logger.set_name("log")
    loop.logger = logger


def add_visualizer(loop: _Loop, meshcat, scene) -> None:
    """A ``visualizer`` drawing device, proxy and walls in meshcat as the simulation runs."""
    from vtc_drake.output.visualization import ArmScene, LiveVisualizer

    s = loop.scenario
    source = loop.hand_source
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
    return vis


def _compiled_human(builder, scenario, traj, device_state):
    """The human as Drake primitives (``TrajectorySource`` + ``MatrixGain``): ``(its torque
    port, the hand target's TrajectorySource or None)``."""
    from vtc_drake.systems import symbolic_backend as sb

    h, n = scenario.human, scenario.num_joints
    src = sb.hand_trajectory_source(traj, scenario.duration + scenario.period, scenario.period)
    if h.kind != "impedance":
        return builder.AddNamedSystem("human", src).get_output_port(), None
    hand = builder.AddNamedSystem("hand_trajectory", src)
    h_in = builder.AddNamedSystem("human_input", sb.multiplexer([n, 2 * n]))
    human = builder.AddNamedSystem(
        "human", sb.impedance_human_system(h.stiffness, h.damping, n, 2 * n))
    builder.Connect(hand.get_output_port(), h_in.get_input_port(0))
    builder.Connect(device_state, h_in.get_input_port(1))
    builder.Connect(h_in.get_output_port(), human.get_input_port())
    return human.get_output_port(), hand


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
