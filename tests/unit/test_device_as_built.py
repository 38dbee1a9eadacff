"""The device as built, simulated: encoder-only sensing with a velocity estimator, the
actuator's compute delay, DAC and amplifier lag (docs/model.md, The device as built)."""

import copy
import math

import numpy as np
import pytest
import scipy.signal

from analysis.lti import estimators as est
from vtc_drake.config import (
    ActuatorConfig,
    BackwardDifference,
    DiscreteEstimator,
    EncoderSensing,
    FilteredDifference,
    with_coupling,
)
from vtc_drake.errors import ConfigError
from vtc_drake.loop.simulate import simulate
from vtc_drake.scenarios import get_scenario
from vtc_drake.systems.device_as_built import VelocityEstimator

T = 1e-3


# ------------------------------------------------------------------ the estimators' closed forms
def test_first_order_lowpass_is_the_prewarped_bilinear_closed_form():
    fc = 80.0
    W = math.tan(math.pi * fc * T)
    b, a = est.lowpass(1, fc, T)
    b_cf = np.array([W, W]) / (1 + W)
    a_cf = np.array([1.0, (W - 1) / (1 + W)])
    np.testing.assert_allclose(b, b_cf, rtol=1e-12)
    np.testing.assert_allclose(a, a_cf, rtol=1e-12)


@pytest.mark.parametrize("order", [1, 2])
def test_lowpass_unit_dc_gain_and_half_power_at_cutoff(order):
    fc = 120.0
    b, a = est.lowpass(order, fc, T)
    _, h = scipy.signal.freqz(b, a, worN=[0.0, 2 * math.pi * fc * T])
    assert abs(h[0]) == pytest.approx(1.0, rel=1e-12)
    assert abs(h[1]) == pytest.approx(1 / math.sqrt(2), rel=1e-9)


@pytest.mark.parametrize("estimator", [BackwardDifference(), FilteredDifference(60.0, 1),
                                       FilteredDifference(150.0, 2)])
def test_estimator_reads_a_ramp_as_its_slope(estimator):
    b, a = est.estimator_coefficients(estimator, T)
    k = np.arange(3000)
    v = scipy.signal.lfilter(b, a, 0.7 * k * T, zi=None)
    assert v[-1] == pytest.approx(0.7, rel=1e-9)  # a differentiator with unit gain
    assert abs(np.sum(b)) < 1e-9 * np.max(np.abs(b))  # no velocity at rest


@pytest.mark.parametrize("estimator", [BackwardDifference(), FilteredDifference(90.0, 2),
                                       FilteredDifference(40.0, 1)])
def test_estimator_system_equals_its_transfer_function(estimator):
    """The Drake system (a state-space realisation run by the simulator's periodic update)
    against scipy's direct-form filter of the same coefficients, from rest at q0."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    b, a = est.estimator_coefficients(estimator, T)
    q0 = 0.3
    ticks = np.arange(400) * T
    q = q0 + 0.2 * np.sin(2 * np.pi * 7.0 * ticks) + 0.05 * ticks
    builder = DiagramBuilder()
    src = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        ticks, q.reshape(1, -1))))
    sys = builder.AddSystem(VelocityEstimator(1, T, b, a, [q0]))
    builder.Connect(src.get_output_port(), sys.GetInputPort("position"))
    log = LogVectorOutput(sys.GetOutputPort("last_velocity"), builder, T)
    d = builder.Build()
    sim = Simulator(d)
    sim.AdvanceTo(ticks[-1] + 0.5 * T)
    got = log.FindLog(sim.get_context()).data()[0]  # row j: the estimate of tick j − 1
    zi = scipy.signal.lfiltic(b, a, [0.0] * (len(a) - 1), x=[q0] * (len(b) - 1))
    want = scipy.signal.lfilter(b, a, q, zi=zi)[0]
    np.testing.assert_allclose(got[1:len(ticks)], want[: len(ticks) - 1], atol=1e-10)


def test_estimator_state_is_named_in_its_layout():
    sys = VelocityEstimator(2, T, *est.filtered_difference(2, 100.0, T))
    assert sys.order == 3  # the difference and a second-order filter
    assert sys.layout.names() == ["x0_0", "x0_1", "x0_2", "x1_0", "x1_1", "x1_2",
                                  "velocity0", "velocity1"]


# ------------------------------------------------------------------ the loop with them
def _task(duration=1.6, coupling="vc"):
    s = get_scenario("contact-task")
    s.duration = duration
    if coupling != "vc":
        s.coupling = with_coupling(s.coupling, coupling)
    return s


@pytest.mark.parametrize("coupling", ["vc", "transparent"])
def test_servo_velocity_is_the_estimator_on_the_logged_encoder_positions(coupling):
    """On the log: the velocity the servo read equals the estimator applied to the logged
    quantised positions, to rounding; the fused and the modular servo agree."""
    s = _task(coupling=coupling)
    s.device.sensing = EncoderSensing(counts=4096, estimator=FilteredDifference(80.0, 2))
    fused = simulate(s, servo="fused")
    modular = simulate(s, servo="modular", backend="python")
    m = fused.measured
    step = 2 * np.pi / 4096
    q = m["q_measured"]
    assert np.abs(q / step - np.round(q / step)).max() < 1e-9  # what the encoder gives
    b, a = est.estimator_coefficients(s.device.sensing.estimator, T)
    v = np.column_stack([scipy.signal.lfilter(
        b, a, q[:, i], zi=scipy.signal.lfiltic(b, a, [0.0] * (len(a) - 1),
                                               x=[q[0, i]] * (len(b) - 1)))[0]
        for i in range(2)])
    scale = np.abs(m["v_estimate"]).max()
    assert scale > 0.5
    assert np.abs(v - m["v_estimate"]).max() < 1e-12 * scale / T
    np.testing.assert_allclose(modular.q_device, fused.q_device, atol=1e-10)
    np.testing.assert_allclose(modular.measured["v_estimate"], m["v_estimate"], atol=1e-8)


def test_backward_difference_encoder_without_quantisation_is_the_papers_coupling():
    """The paper's coupling already differences the sampled positions (eq 1): encoder-only
    sensing with the backward difference and exact positions runs the same loop, to
    rounding (the standard coupling does not read the observer)."""
    ideal = simulate(_task())
    s = _task()
    s.device.sensing = EncoderSensing(counts=0, estimator=BackwardDifference())
    enc = simulate(s)
    np.testing.assert_allclose(enc.q_device, ideal.q_device, atol=1e-12)
    assert not ideal.measured and set(enc.measured) == {"q_measured", "v_estimate"}
    assert "v_estimate_0" in enc.columns() and "v_estimate_0" not in ideal.columns()


def test_dac_applies_only_its_levels():
    s = _task()
    s.device.torque_limit = [0.5, 0.5]
    s.device.actuator = ActuatorConfig(dac_bits=10)
    r = simulate(s)
    step = s.device.actuator.dac_step(s.device.torque_limit)
    assert step[0] == pytest.approx(0.5 / 511)
    levels = r.tau_device / step
    assert np.abs(levels - np.round(levels)).max() < 1e-9
    assert np.unique(np.round(levels[:, 0])).size > 20  # it does move


def _actuated_loop(actuator: ActuatorConfig):
    """The contact task's modular loop with ``actuator``, in a simulator: ``(simulator,
    context, applied torque port, command port)``."""
    from pydrake.systems.analysis import Simulator

    from vtc_drake.loop.diagram import build_loop

    s = _task(0.6)
    s.device.actuator = actuator
    d = build_loop(s, backend="python", servo="modular").diagram
    sim = Simulator(d)
    return sim, sim.get_context(), d.GetOutputPort("applied_torque"), \
        d.GetOutputPort("device_torque")


def test_compute_delay_applies_each_command_late_by_its_fraction():
    """The applied torque over [t_k, t_k + δT) is the last command, over [t_k + δT, t_k+1) the
    new one."""
    delta = 0.4
    sim, ctx, torque, command = _actuated_loop(ActuatorConfig(compute_delay=delta))
    k = 450
    sim.AdvanceTo(k * T + 0.5 * delta * T)  # inside the first piece
    before = torque.Eval(ctx).copy()
    cmd_k = command.Eval(ctx).copy()
    sim.AdvanceTo(k * T + (0.5 + 0.5 * delta) * T)  # inside the second piece
    after = torque.Eval(ctx).copy()
    assert np.abs(cmd_k).max() > 1e-4
    np.testing.assert_allclose(after, cmd_k, rtol=1e-12)  # tick k's command, now applied
    assert np.abs(before - cmd_k).max() > 1e-9  # the last command until t_k + δT


def test_amplifier_lag_is_first_order_with_its_bandwidth():
    """Within a period the command is held, so the amplifier's torque closes on it as
    ``τ(t) = u + (τ(t_k) − u) e^{−(t − t_k)/τ_a}``, ``τ_a = 1/(2π f_a)``."""
    f_a = 150.0
    sim, ctx, torque, command = _actuated_loop(ActuatorConfig(bandwidth=f_a))
    sim.get_mutable_integrator().set_target_accuracy(1e-10)
    k = 450
    sim.AdvanceTo(k * T + 1e-9)  # just after tick k
    tau_k, u = torque.Eval(ctx).copy(), command.Eval(ctx).copy()
    h = 0.6 * T
    sim.AdvanceTo(k * T + 1e-9 + h)
    want = u + (tau_k - u) * math.exp(-h * 2 * math.pi * f_a)
    assert np.abs(tau_k - u).max() > 1e-5  # it lags
    np.testing.assert_allclose(torque.Eval(ctx), want, rtol=1e-6, atol=1e-9)


# ------------------------------------------------------------------ config errors name the field
@pytest.mark.parametrize("change, needle", [
    (lambda s: setattr(s.device, "sensing", EncoderSensing(counts=-1)),
     "device.sensing.counts=-1"),
    (lambda s: setattr(s.device, "sensing", EncoderSensing(
        estimator=FilteredDifference(cutoff=600.0))), "device.sensing.estimator.cutoff=600.0"),
    (lambda s: setattr(s.device, "sensing", EncoderSensing(
        estimator=FilteredDifference(order=3))), "device.sensing.estimator.order=3"),
    (lambda s: setattr(s.device, "sensing", EncoderSensing(
        estimator=DiscreteEstimator([1.0, -0.5], [1.0]))), "must sum to 0"),
    (lambda s: setattr(s.device, "sensing", EncoderSensing(
        estimator=DiscreteEstimator([2000.0, -2000.0], [1.0]))), "a ramp of slope 1 reads"),
    (lambda s: setattr(s.device.actuator, "compute_delay", 1.0),
     "device.actuator.compute_delay=1.0"),
    (lambda s: setattr(s.device.actuator, "dac_bits", 8), "device.actuator.dac_bits=8 needs"),
    (lambda s: setattr(s.device.actuator, "bandwidth", -5.0), "device.actuator.bandwidth=-5.0"),
    (lambda s: setattr(s.device.friction, "coulomb", [0.1]), "device.friction.coulomb=[0.1]"),
    (lambda s: setattr(s.device, "gravity", [0.0, -9.81]), "device.gravity="),
])
def test_bad_device_as_built_names_the_field(change, needle):
    s = copy.deepcopy(get_scenario("contact-task"))
    change(s)
    with pytest.raises(ConfigError, match=None) as e:
        s.validate()
    assert needle in str(e.value)


def test_encoder_sensing_and_sensing_faults_do_not_both_speak():
    s = get_scenario("contact-task")
    s.device.sensing = EncoderSensing(counts=1000)
    s.faults.encoder_counts = 1000
    with pytest.raises(ConfigError, match="set the counts once"):
        s.validate()


# ------------------------------------------------------------------ gravity compensation
def test_exact_gravity_compensation_keeps_the_horizontal_equilibrium():
    """At rest the tick's compensation −τ̂_g(q̃_k) is exact: with the true model as the
    estimate, the contact hold in a vertical plane is the horizontal one, to rounding."""
    from analysis.report.compute import contact_setpoint
    from analysis.sampled_loop.equilibrium import find_equilibrium

    s0 = _task()
    qh = contact_setpoint(s0)
    e0 = find_equilibrium(s0, hand_setpoint=qh)
    s = _task()
    s.device.gravity = [0.0, -9.81, 0.0]
    e1 = find_equilibrium(s.validate(), hand_setpoint=qh)
    assert e1.converged
    np.testing.assert_allclose(e1.q_device, e0.q_device, atol=1e-12)
    np.testing.assert_allclose(e1.q_proxy, e0.q_proxy, atol=1e-12)


def test_a_wrong_gravity_estimate_moves_the_equilibrium_by_the_residual_torque():
    """With the estimate's masses 20 % heavy, the device's balance at the hold carries the
    residual τ_g(q1) − τ̂_g(q1): the equilibrium moves, and the analysis linearises there
    (its model predicts the nonlinear loop)."""
    from analysis.report.compute import contact_setpoint, linear_vs_nonlinear
    from analysis.sampled_loop.equilibrium import find_equilibrium
    from analysis.sampled_loop.linearize import LoopJacobians
    from vtc_drake.config import ArmConfig
    from vtc_drake.plan import arm_models

    s = _task()
    g = [0.0, -9.81, 0.0]
    s.device.gravity = g
    a = s.device.arm
    s.device.estimate_arm = ArmConfig(masses=[1.2 * m for m in a.masses],
                                      inertias=list(a.inertias), lengths=list(a.lengths))
    s.validate()
    qh = contact_setpoint(s)
    eq = find_equilibrium(s, hand_setpoint=qh)
    true, est, _ = arm_models(s)
    q1, q2 = eq.q_device, eq.q_proxy
    K = np.diag(s.coupling.K_vc)
    hand = np.diag(s.human.stiffness) @ (np.asarray(qh) - q1)
    residual = np.asarray(true.gravity_torque(q1, g)) - np.asarray(est.gravity_torque(q1, g))
    assert np.abs(residual).max() > 1e-4
    # the device at rest: spring + hand + gravity's residual = 0 (damping and inertia idle)
    np.testing.assert_allclose(-K @ (q1 - q2) + hand + residual, 0.0, atol=1e-9)
    check = linear_vs_nonlinear(eq, LoopJacobians(eq))
    assert check["agrees"] and check["worst_relative"] < 1e-5
