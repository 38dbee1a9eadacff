"""Wire the haptic loop: device, observer, coupling, proxy, walls and human in one Diagram."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, Multiplexer

from vtc_drake.params import ConfigError, Scenario
from vtc_drake.systems.coupling import Coupling
from vtc_drake.systems.force_observer import DiscreteForceObserver, ForceObserver
from vtc_drake.systems.haptic_device import ENERGY_STATES, HapticDevice
from vtc_drake.systems.haptic_servo import HapticServo
from vtc_drake.systems.human import ForceProfileHuman, HandTrajectory, ImpedanceHuman
from vtc_drake.systems.virtual_proxy import VirtualProxy
from vtc_drake.systems.virtual_wall import VirtualWalls, Wall

__all__ = [
    "BACKENDS",
    "LOGGED_PORTS",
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
    backend (n > 3) as the URDF of the same chain (:func:`~vtc_drake.dynamics.planar_chain_urdf`;
    its ``M`` equals the closed form to rounding)."""
    return _plant_device(device_models(scenario)[0], symbolic_supported(scenario))


def _plant_device(model, symbolic_ok: bool):
    from vtc_drake.dynamics import ClosedFormPlanarChain, MultibodyManipulator

    if isinstance(model, MultibodyManipulator):
        return model
    if isinstance(model, ClosedFormPlanarChain) and not symbolic_ok:
        return MultibodyManipulator.from_planar_chain(model.masses, model.inertias,
                                                      model.lengths, model.coms)
    return None


def build_diagram(scenario: Scenario, *, meshcat=None, track_energy: bool = True,
                  log: bool = True, scene=None, backend: str = "python"):
    """Build the sampled-data haptic loop of ``scenario`` as a Drake ``Diagram``.

    Subsystems (named): ``device`` (:class:`HapticDevice`, continuous), ``observer``
    (:class:`ForceObserver`, continuous), ``coupling`` (:class:`Coupling`, discrete),
    ``proxy`` (:class:`VirtualProxy`, discrete NPMI), ``walls`` (:class:`VirtualWalls`,
    discrete; absent without walls) and ``human``; with ``log``, one ``VectorLogSink`` per
    entry of :data:`LOGGED_PORTS`, sampling every period. With ``meshcat`` (a
    ``pydrake.geometry.Meshcat``), a ``visualizer`` draws device, proxy and walls live.

    ``backend="python"`` (default) uses the reference Python LeafSystems throughout;
    ``backend="symbolic"`` replaces the continuous half (device, observer, human) by compiled
    Drake systems built from the same equations (:mod:`vtc_drake.systems.symbolic_backend`),
    for speed; the discrete systems are the same. ``backend="fast"`` fuses the discrete half
    into one :class:`HapticServo` (``servo``) and compiles the continuous half: as the
    symbolic backend for closed-form chains with n <= 3, else with the device as a continuous
    ``MultibodyPlant`` (``device_plant``, its damping, force sum and energy integrals as
    ``device_damping``, ``device_force`` and ``device_energy``; ``device`` multiplexes
    ``[q, v, energies]``) for URDF arms and longer chains (:func:`multibody_device_model`),
    the hand as a ``TrajectorySource`` and a ``MatrixGain``. With the symbolic and fast
    backends, call :func:`initialize_context` on a new context (``simulate`` does).
    """
    scenario.validate()
    n = scenario.num_joints
    T = scenario.period
    dev_cfg = scenario.device
    true_model, est_model, proxy_model = device_models(scenario)
    builder = DiagramBuilder()
    connect = builder.Connect
    state_size = 2 * n + (len(ENERGY_STATES) if track_energy else 0)
    h = scenario.human
    traj = HandTrajectory(h.waypoints, h.sine)
    if backend not in BACKENDS:
        raise ConfigError(f"backend={backend!r} must be one of {BACKENDS}")
    discrete_observer = scenario.observer.sampling == "discrete"
    fused = backend == "fast"
    if backend == "fast":
        # the continuous half compiled when the arms allow it, the discrete half fused
        backend = "symbolic" if symbolic_supported(scenario) else "python"
    plant_model = _plant_device(true_model, backend == "symbolic") if fused else None
    if backend == "symbolic":
        from vtc_drake.systems import symbolic_backend as sb

        if not symbolic_supported(scenario):
            raise ConfigError(
                "backend='symbolic' needs closed-form planar chains with n <= 3; "
                "use backend='python' or 'fast' for this arm"
            )
    # ---- continuous half: device, observer, human (Python reference systems or compiled)
    ports = {}
    if backend == "python":
        if plant_model is not None:
            # the device as a continuous MultibodyPlant: its forward dynamics in C++
            from vtc_drake.systems import symbolic_backend as sb

            sat = builder.AddNamedSystem("saturation",
                                         sb.saturation_system(dev_cfg.torque_limit))
            ports["device_state"], plant_state, tau_ins, human_ins = sb.add_multibody_device(
                builder, plant_model, dev_cfg.damping, track_energy=track_energy)
            for port in tau_ins:
                connect(sat.get_output_port(), port)
            ports["applied_torque"] = sat.get_output_port()
            torque_in = sat.get_input_port()
        else:
            device = builder.AddNamedSystem(
                "device",
                HapticDevice(true_model, dev_cfg.damping, dev_cfg.torque_limit, dev_cfg.q0,
                             dev_cfg.v0, track_energy=track_energy),
            )
            ports["device_state"] = device.GetOutputPort("state")
            ports["applied_torque"] = device.GetOutputPort("applied_torque")
            torque_in = device.GetInputPort("torque")
            human_ins = (device.GetInputPort("human_torque"),)
            plant_state = None
        # the observer believes the estimated model; its damping is the device's nominal b_d
        observer = None
        if not discrete_observer:
            observer = builder.AddNamedSystem(
                "observer",
                ForceObserver(est_model, scenario.observer.gain_matrix(n), dev_cfg.damping,
                              state_size=state_size, v0=dev_cfg.v0))
        if fused and plant_state is not None:  # the hand reads q, v only
            ports["human_torque"] = _compiled_human(builder, scenario, traj, 2 * n,
                                                    plant_state)
        elif fused:  # the human compiled as well (it is evaluated every derivative)
            ports["human_torque"] = _compiled_human(builder, scenario, traj, state_size,
                                                    ports["device_state"])
        else:
            if h.kind == "impedance":
                human = ImpedanceHuman(h.stiffness, h.damping, traj, state_size=state_size)
            else:
                human = ForceProfileHuman(traj, state_size=state_size)
            human = builder.AddNamedSystem("human", human)
            ports["human_torque"] = human.GetOutputPort("human_torque")
            connect(ports["device_state"], human.GetInputPort("device_state"))
        for port in human_ins:
            connect(ports["human_torque"], port)
        observer_torque_in = None
        if observer is not None:
            ports["estimate"] = observer.GetOutputPort("human_torque_estimate")
            connect(ports["device_state"], observer.GetInputPort("device_state"))
            observer_torque_in = observer.GetInputPort("torque")
    else:
        sat = builder.AddNamedSystem("saturation", sb.saturation_system(dev_cfg.torque_limit))
        # the device: an Integrator holding [q, v, energies] fed by its (stateless, compiled)
        # dynamics ẋ = f(x, τ, F_h)
        device = builder.AddNamedSystem("device", sb.integrator(state_size))
        dev_in = builder.AddNamedSystem("device_input", sb.multiplexer([state_size, n, n]))
        dynamics = builder.AddNamedSystem(
            "device_dynamics",
            sb.device_dynamics_system(true_model, dev_cfg.damping, track_energy=track_energy))
        connect(device.get_output_port(), dev_in.get_input_port(0))
        connect(dev_in.get_output_port(), dynamics.get_input_port())
        connect(dynamics.get_output_port(), device.get_input_port())
        observer_torque_in = None
        if not discrete_observer:
            obs_in = builder.AddNamedSystem("observer_input", sb.multiplexer([state_size, n]))
            observer = builder.AddNamedSystem(
                "observer",
                sb.observer_system(est_model, scenario.observer.gain_matrix(n),
                                   dev_cfg.damping, state_size))
            connect(device.get_output_port(), obs_in.get_input_port(0))
            connect(obs_in.get_output_port(), observer.get_input_port())
            ports["estimate"] = observer.get_output_port()
            observer_torque_in = obs_in.get_input_port(1)
        ports["device_state"] = device.get_output_port()
        ports["applied_torque"] = sat.get_output_port()
        ports["human_torque"] = _compiled_human(builder, scenario, traj, state_size,
                                                ports["device_state"])
        torque_in = sat.get_input_port()
        connect(sat.get_output_port(), dev_in.get_input_port(1))
        connect(ports["human_torque"], dev_in.get_input_port(2))
    # ---- discrete half: the reference systems, or all of them fused into one servo
    if discrete_observer and not fused:
        observer = builder.AddNamedSystem(
            "observer",
            DiscreteForceObserver(est_model, scenario.observer.gain_matrix(n), dev_cfg.damping,
                                  T, state_size=state_size))
        connect(ports["device_state"], observer.GetInputPort("device_state"))
        ports["estimate"] = observer.GetOutputPort("human_torque_estimate")
        observer_torque_in = observer.GetInputPort("torque")
    cc = scenario.coupling
    B_vc, K_vc, b_v = cc.matrices(n)
    walls_cfg = scenario.walls
    if fused:
        servo = builder.AddNamedSystem(
            "servo",
            HapticServo(
                cc.kind, est_model, proxy_model, T, B_vc, K_vc, b_v,
                [Wall.from_config(w, T) for w in walls_cfg], eta=cc.eta,
                coupling_terms=cc.coupling_terms, q1_0=dev_cfg.q0, proxy_q0=scenario.proxy.q0,
                proxy_v0=scenario.proxy.v0,
                observer=((scenario.observer.gain_matrix(n), dev_cfg.damping)
                          if discrete_observer else None),
                antiwindup=scenario.observer.antiwindup,
                use_input_force=cc.human_force == "true" or not discrete_observer,
                device_state_size=state_size,
            ),
        )
        connect(servo.GetOutputPort("device_torque"), torque_in)
        connect(ports["device_state"], servo.GetInputPort("device_state"))
        connect(ports["applied_torque"], servo.GetInputPort("applied_torque"))
        if cc.human_force == "true":
            connect(ports["human_torque"], servo.GetInputPort("human_force"))
        elif not discrete_observer:
            connect(ports["estimate"], servo.GetInputPort("human_force"))
        if observer_torque_in is not None:
            connect(ports["applied_torque"] if scenario.observer.antiwindup
                    else servo.GetOutputPort("device_torque"), observer_torque_in)
        servo_state = servo.GetOutputPort("state")
        if log:
            # one logger for the whole tick (a logger per signal costs ~2 µs a tick each)
            signals = [ports["device_state"], servo_state, ports["human_torque"],
                       servo.GetOutputPort("device_torque"), ports["applied_torque"]]
            if not discrete_observer:
                signals.append(ports["estimate"])
            mux = builder.AddNamedSystem("log_mux", Multiplexer([p.size() for p in signals]))
            for i, port in enumerate(signals):
                connect(port, mux.get_input_port(i))
            LogVectorOutput(mux.get_output_port(), builder, T).set_name("log")
        return _finish(builder, scenario, {}, servo_state, servo.layout.proxy,
                       ports["device_state"], state_size, False, meshcat, scene)
    coupling = builder.AddNamedSystem(
        "coupling",
        Coupling(cc.kind, est_model, proxy_model, T, B_vc, K_vc, b_v, eta=cc.eta,
                 coupling_terms=cc.coupling_terms, q1_0=dev_cfg.q0, num_walls=len(walls_cfg),
                 device_state_size=state_size),
    )
    proxy = builder.AddNamedSystem(
        "proxy",
        VirtualProxy(proxy_model, T, scenario.proxy.q0, scenario.proxy.v0, len(walls_cfg)),
    )
    connect(coupling.GetOutputPort("device_torque"), torque_in)
    if scenario.observer.antiwindup:
        connect(ports["applied_torque"], observer_torque_in)
    else:
        connect(coupling.GetOutputPort("device_torque"), observer_torque_in)
    connect(ports["device_state"], coupling.GetInputPort("device_state"))
    connect(proxy.GetOutputPort("state"), coupling.GetInputPort("proxy_state"))
    if cc.human_force == "true":
        connect(ports["human_torque"], coupling.GetInputPort("human_force"))
    else:
        connect(ports["estimate"], coupling.GetInputPort("human_force"))
    connect(coupling.GetOutputPort("proxy_impedance"), proxy.GetInputPort("coupling_impedance"))
    if walls_cfg:
        walls = builder.AddNamedSystem(
            "walls", VirtualWalls([Wall.from_config(w, T) for w in walls_cfg], n, T)
        )
        connect(proxy.GetOutputPort("state"), walls.GetInputPort("proxy_state"))
        connect(walls.GetOutputPort("contacts"), proxy.GetInputPort("contacts"))
        connect(walls.GetOutputPort("device_pulse"), coupling.GetInputPort("device_pulse"))
    else:
        zero = builder.AddNamedSystem("no_pulse", ConstantVectorSource(np.zeros(n)))
        connect(zero.get_output_port(), coupling.GetInputPort("device_pulse"))
        none = builder.AddNamedSystem("no_contacts", ConstantVectorSource(np.zeros(0)))
        connect(none.get_output_port(), proxy.GetInputPort("contacts"))
    logged = {
        "log_device": ports["device_state"],
        "log_proxy": proxy.GetOutputPort("state"),
        "log_observer": ports["estimate"],
        "log_human": ports["human_torque"],
        "log_command": coupling.GetOutputPort("device_torque"),
        "log_applied": ports["applied_torque"],
    }
    return _finish(builder, scenario, logged, proxy.GetOutputPort("state"), proxy.layout,
                   ports["device_state"], state_size, log, meshcat, scene)


def _compiled_human(builder, scenario, traj, state_size, device_state):
    """The human as Drake primitives (``TrajectorySource`` + ``MatrixGain``); returns its
    torque port."""
    from vtc_drake.systems import symbolic_backend as sb

    h, n = scenario.human, scenario.num_joints
    src = sb.hand_trajectory_source(traj, scenario.duration + scenario.period, scenario.period)
    if h.kind != "impedance":
        return builder.AddNamedSystem("human", src).get_output_port()
    hand = builder.AddNamedSystem("hand_trajectory", src)
    h_in = builder.AddNamedSystem("human_input", sb.multiplexer([n, state_size]))
    human = builder.AddNamedSystem(
        "human", sb.impedance_human_system(h.stiffness, h.damping, n, state_size))
    builder.Connect(hand.get_output_port(), h_in.get_input_port(0))
    builder.Connect(device_state, h_in.get_input_port(1))
    builder.Connect(h_in.get_output_port(), human.get_input_port())
    return human.get_output_port()


def _finish(builder, scenario, logged, proxy_state, proxy_layout, device_state, state_size,
            log, meshcat, scene):
    """Loggers (one per entry of ``logged``, sampling every period) and the visualizer."""
    connect = builder.Connect
    n = scenario.num_joints
    dev_cfg = scenario.device
    walls_cfg = scenario.walls
    if log:
        for name, port in logged.items():
            LogVectorOutput(port, builder, scenario.period).set_name(name)
    if meshcat is not None or scene is not None:
        from vtc_drake.visualization import ArmScene, LiveVisualizer

        if scene is None:
            scene = ArmScene(
                meshcat,
                device_lengths=dev_cfg.arm.draw_lengths(),
                proxy_lengths=scenario.proxy.arm.draw_lengths(),
                walls=[(w.joint, w.position, w.side) for w in walls_cfg],
            )
        vis = builder.AddNamedSystem(
            "visualizer",
            LiveVisualizer(scene, n, state_size, proxy_layout),
        )
        connect(device_state, vis.GetInputPort("device_state"))
        connect(proxy_state, vis.GetInputPort("proxy_state"))
    diagram = builder.Build()
    diagram.set_name(f"haptic_loop[{scenario.name}]")
    return diagram


def initialize_context(diagram, context, scenario: Scenario) -> None:
    """Set the initial continuous states that compiled (symbolic-backend) subsystems cannot
    declare themselves: the device's ``[q0, v0, 0...]`` and the observer's ``z0 = −Y v0``.
    A no-op for the Python backend, whose systems declare their own initial state."""
    device = diagram.GetSubsystemByName("device")
    if isinstance(device, HapticDevice):
        return
    n = scenario.num_joints
    dev = scenario.device
    if diagram.HasSubsystemNamed("device_plant"):
        plant = diagram.GetSubsystemByName("device_plant")
        pctx = plant.GetMyMutableContextFromRoot(context)
        plant.SetPositionsAndVelocities(pctx, np.concatenate([dev.q0, dev.v0]))
        if diagram.HasSubsystemNamed("device_energy"):
            ectx = diagram.GetSubsystemByName("device_energy").GetMyMutableContextFromRoot(
                context)
            ectx.SetContinuousState(np.zeros(ectx.num_continuous_states()))
    else:
        dctx = device.GetMyMutableContextFromRoot(context)
        x0 = np.zeros(dctx.num_continuous_states())
        x0[:n] = dev.q0
        x0[n : 2 * n] = dev.v0
        dctx.SetContinuousState(x0)
    if diagram.HasSubsystemNamed("observer"):
        octx = diagram.GetSubsystemByName("observer").GetMyMutableContextFromRoot(context)
        if octx.num_continuous_states():
            octx.SetContinuousState(-scenario.observer.gain_matrix(n) @ np.asarray(dev.v0, float))
