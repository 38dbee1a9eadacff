"""Wire the haptic loop: device, observer, coupling, proxy, walls and human in one Diagram."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from vtc_drake.params import Scenario
from vtc_drake.systems.coupling import Coupling
from vtc_drake.systems.force_observer import ForceObserver
from vtc_drake.systems.haptic_device import ENERGY_STATES, HapticDevice
from vtc_drake.systems.human import ForceProfileHuman, HandTrajectory, ImpedanceHuman
from vtc_drake.systems.virtual_proxy import VirtualProxy
from vtc_drake.systems.virtual_wall import VirtualWalls, Wall

__all__ = ["build_diagram", "LOGGED_PORTS", "device_models"]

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


def build_diagram(scenario: Scenario, *, meshcat=None, track_energy: bool = True,
                  log: bool = True, scene=None):
    """Build the sampled-data haptic loop of ``scenario`` as a Drake ``Diagram``.

    Subsystems (named): ``device`` (:class:`HapticDevice`, continuous), ``observer``
    (:class:`ForceObserver`, continuous), ``coupling`` (:class:`Coupling`, discrete),
    ``proxy`` (:class:`VirtualProxy`, discrete NPMI), ``walls`` (:class:`VirtualWalls`,
    discrete; absent without walls) and ``human``; with ``log``, one ``VectorLogSink`` per
    entry of :data:`LOGGED_PORTS`, sampling every period. With ``meshcat`` (a
    ``pydrake.geometry.Meshcat``), a ``visualizer`` draws device, proxy and walls live.
    """
    scenario.validate()
    n = scenario.num_joints
    T = scenario.period
    dev_cfg = scenario.device
    true_model, est_model, proxy_model = device_models(scenario)
    builder = DiagramBuilder()
    device = builder.AddNamedSystem(
        "device",
        HapticDevice(
            true_model,
            dev_cfg.damping,
            dev_cfg.torque_limit,
            dev_cfg.q0,
            dev_cfg.v0,
            track_energy=track_energy,
        ),
    )
    state_size = 2 * n + (len(ENERGY_STATES) if track_energy else 0)
    # the observer believes the estimated model; its damping is the device's nominal b_d
    observer = builder.AddNamedSystem(
        "observer",
        ForceObserver(
            est_model,
            scenario.observer.gain_matrix(n),
            dev_cfg.damping,
            state_size=state_size,
            v0=dev_cfg.v0,
        ),
    )
    cc = scenario.coupling
    B_vc, K_vc, b_v = cc.matrices(n)
    walls_cfg = scenario.walls
    coupling = builder.AddNamedSystem(
        "coupling",
        Coupling(
            cc.kind,
            est_model,
            proxy_model,
            T,
            B_vc,
            K_vc,
            b_v,
            eta=cc.eta,
            coupling_terms=cc.coupling_terms,
            q1_0=dev_cfg.q0,
            num_walls=len(walls_cfg),
            device_state_size=state_size,
        ),
    )
    proxy = builder.AddNamedSystem(
        "proxy",
        VirtualProxy(proxy_model, T, scenario.proxy.q0, scenario.proxy.v0, len(walls_cfg)),
    )
    h = scenario.human
    traj = HandTrajectory(h.waypoints, h.sine)
    if h.kind == "impedance":
        human = ImpedanceHuman(h.stiffness, h.damping, traj, state_size=state_size)
    else:
        human = ForceProfileHuman(traj, state_size=state_size)
    human = builder.AddNamedSystem("human", human)

    connect = builder.Connect
    connect(coupling.GetOutputPort("device_torque"), device.GetInputPort("torque"))
    connect(human.GetOutputPort("human_torque"), device.GetInputPort("human_torque"))
    connect(device.GetOutputPort("state"), human.GetInputPort("device_state"))
    connect(device.GetOutputPort("state"), observer.GetInputPort("device_state"))
    if scenario.observer.antiwindup:
        connect(device.GetOutputPort("applied_torque"), observer.GetInputPort("torque"))
    else:
        connect(coupling.GetOutputPort("device_torque"), observer.GetInputPort("torque"))
    connect(device.GetOutputPort("state"), coupling.GetInputPort("device_state"))
    connect(proxy.GetOutputPort("state"), coupling.GetInputPort("proxy_state"))
    if cc.human_force == "true":
        connect(human.GetOutputPort("human_torque"), coupling.GetInputPort("human_force"))
    else:
        connect(
            observer.GetOutputPort("human_torque_estimate"), coupling.GetInputPort("human_force")
        )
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
    if log:
        systems = {"device": device, "proxy": proxy, "observer": observer, "human": human,
                   "coupling": coupling}
        for name, (sys_name, port) in LOGGED_PORTS.items():
            sink = LogVectorOutput(systems[sys_name].GetOutputPort(port), builder, T)
            sink.set_name(name)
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
            "visualizer", LiveVisualizer(scene, n, state_size, proxy.layout)
        )
        connect(device.GetOutputPort("state"), vis.GetInputPort("device_state"))
        connect(proxy.GetOutputPort("state"), vis.GetInputPort("proxy_state"))
    diagram = builder.Build()
    diagram.set_name(f"haptic_loop[{scenario.name}]")
    return diagram
