"""A compiled (C++) stand-in for the continuous half of the loop, for fast simulation.

The reference systems (:class:`~vtc_drake.systems.haptic_device.HapticDevice`, :class:`~vtc_drake.systems.force_observer.ForceObserver`, the human models) are
Python LeafSystems: every derivative evaluation costs three Python callbacks. Here the same
equations are written once as Drake symbolic expressions (from the same
:class:`~vtc_drake.models.ClosedFormPlanarChain`, evaluated on ``Expression`` arrays) and
evaluated by ``SymbolicVectorSystem`` (C++): the device is an ``Integrator`` holding
``[q, q̇, energies]`` fed by its stateless dynamics (:func:`device_dynamics_system`), with
Drake's ``Saturation``, ``Multiplexer``, ``MatrixGain`` (the impedance hand) and a
``TrajectorySource`` for the hand's intended trajectory (a C2 cubic spline through the
trajectory sampled at the control period). ``tests/equivalence/test_matrix.py`` checks that
both backends give the same run.

Only closed-form planar chains with n ≤ 3 are compiled this way (the symbolic M⁻¹ grows fast
with n). A ``MultibodyPlant`` arm (:class:`~vtc_drake.models.MultibodyManipulator`) becomes a
continuous ``MultibodyPlant`` in the diagram instead (:func:`add_multibody_device`): its
articulated-body forward dynamics run in C++.
"""

from __future__ import annotations

import numpy as np
from pydrake.symbolic import Expression, MakeVectorVariable
from pydrake.systems.primitives import (
    Integrator,
    MatrixGain,
    Multiplexer,
    Saturation,
    SymbolicVectorSystem,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial

from vtc_drake.systems.force_observer import observer_derivative
from vtc_drake.systems.haptic_device import (
    device_derivatives,
    device_friction,
    device_gravity,
    device_powers,
    energy_states,
    friction_torque,
)
from vtc_drake.systems.human import hand_impedance_gain

__all__ = [
    "add_energy_meter",
    "add_multibody_device",
    "device_dynamics_system",
    "device_energy_system",
    "friction_system",
    "hand_trajectory_source",
    "impedance_human_system",
    "integrator",
    "observer_system",
    "supports",
]


def supports(model) -> bool:
    from vtc_drake.models import ClosedFormPlanarChain

    return isinstance(model, ClosedFormPlanarChain) and model.n <= 3


def _expr(x):
    return np.array([Expression(xi) for xi in x], dtype=object)


def _quiet(fn):
    """numpy flags float x Expression products as 'invalid' (a spurious FP-status read while
    building object arrays); silence it while expressions are built."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with np.errstate(all="ignore"):
            return fn(*args, **kwargs)

    return wrapper


@_quiet
def device_dynamics_system(model, damping, *, track_energy=True, friction=None,
                           gravity=None) -> SymbolicVectorSystem:
    """Stateless: input ``[x, τ_applied (n), F_human (n)]`` with ``x = [q, v]`` the device
    state; output ``ẋ`` (:func:`~vtc_drake.systems.haptic_device.device_derivatives`, the
    equations of :class:`~vtc_drake.systems.haptic_device.HapticDevice`, with its ``friction``
    and ``gravity``, both off by default) followed, with ``track_energy``, by the powers
    the energy integrals integrate (:func:`~vtc_drake.systems.haptic_device.device_powers`;
    :func:`~vtc_drake.systems.haptic_device.energy_states` names them).
    Feeding ``ẋ`` back into an ``Integrator`` (the ``device``, whose output is its state) costs
    one symbolic evaluation per derivative instead of two: a ``SymbolicVectorSystem``'s state
    output is itself a symbolic evaluation; the powers ride on the same evaluation."""
    n = model.n
    u = MakeVectorVariable(4 * n, "u")
    q, v = _expr(u[:n]), _expr(u[n : 2 * n])
    tau, f_h = _expr(u[2 * n : 3 * n]), _expr(u[3 * n :])
    b = np.asarray(damping, float)
    friction = device_friction(friction, n)
    f = device_derivatives(model, q, v, tau, f_h, b, friction, device_gravity(gravity))
    if track_energy:
        f += device_powers(v, tau, f_h, b, friction)
    # Drake asks every leaf for time derivatives and SymbolicVectorSystem refuses without
    # dynamics: one inert state (ẋ = 0, unused) makes it a valid continuous system
    inert = MakeVectorVariable(1, "inert")
    return SymbolicVectorSystem(state=inert, input=u, dynamics=np.array([Expression(0.0)]),
                                output=np.array(f, dtype=object))


@_quiet
def observer_system(model, gain, damping, device_state_size) -> SymbolicVectorSystem:
    """State z; input ``[device state, τ]``; output ``d̂ = z + Y q̇`` (as :class:`~vtc_drake.systems.force_observer.ForceObserver`)."""
    n = model.n
    z = MakeVectorVariable(n, "z")
    u = MakeVectorVariable(device_state_size + n, "u")
    q = _expr(u[:n])
    v = _expr(u[n : 2 * n])
    tau = _expr(u[device_state_size:])
    Y = np.asarray(gain, float)
    zz = _expr(z)
    zdot = observer_derivative(model, Y, np.asarray(damping, float), q, v, tau, zz)
    return SymbolicVectorSystem(state=z, input=u, dynamics=zdot, output=zz + Y @ v)


def impedance_human_system(stiffness, damping, n, device_state_size) -> MatrixGain:
    """Stateless and linear: input ``[q_h (n), device state]``; output ``K (q_h − q) − B q̇``
    (a ``MatrixGain`` of :func:`~vtc_drake.systems.human.hand_impedance_gain`)."""
    return MatrixGain(hand_impedance_gain(stiffness, damping, n, device_state_size))


def hand_trajectory_source(trajectory, t_end, dt) -> TrajectorySource:
    """A TrajectorySource replaying ``trajectory`` (a :class:`~vtc_drake.systems.human.HandTrajectory`) as a C2 cubic
    spline through its samples every ``dt`` on [0, t_end]."""
    t = np.arange(0.0, t_end + 2 * dt, dt)
    y = np.array([trajectory(ti) for ti in t]).T
    return TrajectorySource(PiecewisePolynomial.CubicWithContinuousSecondDerivatives(t, y))


def saturation_system(torque_limit) -> Saturation:
    lim = np.asarray(torque_limit, float)
    return Saturation(-lim, lim)


def integrator(size: int) -> Integrator:
    return Integrator(int(size))


def multiplexer(sizes) -> Multiplexer:
    return Multiplexer([int(s) for s in sizes])



@_quiet
def device_energy_system(damping, n, *, friction=None) -> SymbolicVectorSystem:
    """State: the energies ``[∫ F_humanᵀ v, ∫ τᵀ v, ∫ vᵀ b_d v]`` and, with ``friction``,
    ``∫ −τ_fᵀ v`` (the device's energy accounting,
    :func:`~vtc_drake.systems.haptic_device.energy_states`); input ``[v, τ_applied (n),
    F_human (n)]``; output the state. Nothing in the loop's dynamics reads the output, so a
    derivative evaluation costs one symbolic evaluation of the powers, and the output is
    evaluated only when logged."""
    u = MakeVectorVariable(3 * n, "u")  # every variable costs a map entry per evaluation
    v = _expr(u[:n])
    tau, f_h = _expr(u[n : 2 * n]), _expr(u[2 * n :])
    friction = device_friction(friction, n)
    z = MakeVectorVariable(len(energy_states(friction)), "energy")
    powers = device_powers(v, tau, f_h, np.asarray(damping, float), friction)
    return SymbolicVectorSystem(state=z, input=u, dynamics=np.array(powers), output=_expr(z))


@_quiet
def friction_system(friction, n) -> SymbolicVectorSystem:
    """Stateless: input the device state ``[q, v]``; output the joints' friction torque
    ``τ_f(v)`` (:func:`~vtc_drake.systems.haptic_device.friction_torque`), for the
    ``MultibodyPlant`` device's applied generalized force."""
    friction = device_friction(friction, n)
    u = MakeVectorVariable(2 * n, "x")
    tau = friction_torque(_expr(u[n:]), friction)
    inert = MakeVectorVariable(1, "inert")  # as in device_dynamics_system
    return SymbolicVectorSystem(state=inert, input=u, dynamics=np.array([Expression(0.0)]),
                                output=np.array(list(tau), dtype=object))


def add_multibody_device(builder, model, damping, *, friction=None, gravity=None):
    """The device as a continuous ``MultibodyPlant`` (``device_plant``, from
    ``model.new_plant()``), its forward dynamics in C++: the generalized force
    ``τ_applied + F_human − b_d v`` is an ``Adder`` (``device_force``) of the two inputs and a
    ``MatrixGain`` (``device_damping``) of the plant's state ``[q, v]`` (the state vector of
    :class:`~vtc_drake.systems.haptic_device.HapticDevice`). With ``friction``, the
    Adder's fourth input is ``device_friction`` (:func:`friction_system`, ``τ_f(v)``); with
    ``gravity`` (the base frame: the world, where the base is welded), the plant's own
    gravity field is that vector (``model.new_plant(gravity)``).

    Returns ``(state port, applied-torque input, human-torque input)``. The model must be
    unscaled (a plant's default parameters are); :func:`vtc_drake.loop.diagram.initialize_context`
    sets the initial state."""
    from pydrake.systems.primitives import Adder

    from vtc_drake.errors import ConfigError

    if model.scale != 1.0:
        raise ConfigError(f"add_multibody_device needs an unscaled model, got scale="
                          f"{model.scale!r}")
    n = model.n
    b = np.asarray(damping, float)
    friction = device_friction(friction, n)
    plant = builder.AddNamedSystem("device_plant", model.new_plant(device_gravity(gravity)))
    gain = np.zeros((n, 2 * n))
    gain[:, n:] = -np.diag(b)
    damp = builder.AddNamedSystem("device_damping", MatrixGain(gain))
    force = builder.AddNamedSystem("device_force", Adder(3 if friction is None else 4, n))
    x = plant.get_state_output_port()
    builder.Connect(x, damp.get_input_port())
    builder.Connect(damp.get_output_port(), force.get_input_port(2))
    if friction is not None:
        fric = builder.AddNamedSystem("device_friction", friction_system(friction, n))
        builder.Connect(x, fric.get_input_port())
        builder.Connect(fric.get_output_port(), force.get_input_port(3))
    builder.Connect(force.get_output_port(), plant.get_applied_generalized_force_input_port())
    return x, force.get_input_port(0), force.get_input_port(1)


def add_energy_meter(builder, device_state, applied_torque, human_torque, damping, n, *,
                     friction=None):
    """The device's energy integrals as their own system (``energy``,
    :func:`device_energy_system`, with ``friction``'s dissipation when it has any), fed the
    device's velocity (``device_velocity``, a ``MatrixGain`` of ``[q, v]``), the applied
    torque and the human's; returns its output."""
    energy = builder.AddNamedSystem("energy", device_energy_system(damping, n,
                                                                   friction=friction))
    energy_in = builder.AddNamedSystem("energy_input", multiplexer([n, n, n]))
    pick_v = np.zeros((n, 2 * n))
    pick_v[:, n:] = np.eye(n)
    velocity = builder.AddNamedSystem("device_velocity", MatrixGain(pick_v))
    builder.Connect(device_state, velocity.get_input_port())
    builder.Connect(velocity.get_output_port(), energy_in.get_input_port(0))
    builder.Connect(applied_torque, energy_in.get_input_port(1))
    builder.Connect(human_torque, energy_in.get_input_port(2))
    builder.Connect(energy_in.get_output_port(), energy.get_input_port())
    return energy.get_output_port()
