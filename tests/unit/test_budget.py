"""The loop as built, analysed: the exact sampled-data model with the velocity estimator, the
integer and the fractional (compute) delay and the amplifier's lag, and the stiffness budget
against the nonlinear simulation's ground truth."""

import math

import numpy as np
import pytest

from analysis.report.compute import contact_setpoint, linear_vs_nonlinear
from analysis.sampled_loop.budget import (
    GainScale,
    measured_growth,
    scale_intervals,
    start_states,
)
from analysis.sampled_loop.equilibrium import find_equilibrium, smooth_loop
from analysis.sampled_loop.linearize import (
    LoopJacobians,
    lifted_port_model,
    lifted_sub_steps,
    linearize_loop,
    period_map_jacobian,
)
from vtc_drake.config import (
    ActuatorConfig,
    EncoderSensing,
    FilteredDifference,
    FrictionConfig,
    with_coupling,
)
from vtc_drake.loop.simulate import simulate
from vtc_drake.scenarios import get_scenario


def _as_built(coupling="vc", d=1, delta=0.0, bandwidth=math.inf, counts=0):
    s = get_scenario("contact-task")
    if coupling != "vc":
        s.coupling = with_coupling(s.coupling, coupling)
    s.device.sensing = EncoderSensing(counts=counts, estimator=FilteredDifference(80.0, 2))
    s.device.actuator = ActuatorConfig(compute_delay=delta, bandwidth=bandwidth)
    s.faults.torque_delay = d
    return s.validate()


@pytest.fixture(scope="module")
def built_loop():
    s = _as_built("vc", d=1, delta=0.3, bandwidth=300.0)
    eq = find_equilibrium(s, hand_setpoint=contact_setpoint(s))
    return s, eq, LoopJacobians(eq)


def test_every_linear_part_is_in_the_model(built_loop):
    _, eq, J = built_loop
    names = set(J.smap.names)
    for part in ("velocity_estimator.x0_0", "torque_delay.d0", "compute_delay.d0" if any(
            nm.startswith("compute_delay.") for nm in names) else "compute_delay.x0",
                 "amplifier.x0"):
        assert any(nm.startswith(part.split(".")[0] + ".") for nm in names), part
    assert sorted(set(J.offsets)) == [0.0, pytest.approx(0.3)]  # the hold at t_k + 0.3 T


def test_period_model_with_split_hold_equals_the_diagrams_own_period_map(built_loop):
    """Two routes to ∂x_{k+1}/∂x_k: per-system Jacobians assembled with the hold split at
    t_k + δT (expm of each piece), and AutoDiff through the whole diagram's updates and RK4."""
    s, eq, J = built_loop
    A = linearize_loop(s, eq, jacobians=J).A
    A2 = period_map_jacobian(eq, substeps=400)
    assert np.abs(A - A2).max() < 1e-8 * np.abs(A).max()


def test_linear_model_predicts_the_nonlinear_loop_as_built(built_loop):
    _, eq, J = built_loop
    check = linear_vs_nonlinear(eq, J, ticks=400)
    assert check["agrees"] and check["worst_relative"] < 1e-5


def test_lifted_model_steps_through_the_compute_delay(built_loop):
    """The lifted port model's one-period state map is the period model's, whatever the
    sub-steps (the update at t_k + δT falls on a sub-step's end)."""
    s, eq, J = built_loop
    A = linearize_loop(s, eq, jacobians=J, include_human=False).A
    N = lifted_sub_steps(s, 4)
    assert N == 10  # δ = 3/10
    L = lifted_port_model(eq, N, jacobians=J)
    np.testing.assert_allclose(L.A, A, atol=1e-9 * np.abs(A).max())
    with pytest.raises(ValueError, match="sub-steps do not end"):
        lifted_port_model(eq, 4, jacobians=J)


def test_smooth_loop_names_what_it_sets_aside():
    s = _as_built(counts=4096)
    s.device.friction = FrictionConfig(coulomb=[0.001, 0.001])
    s.device.torque_limit = [1.0, 1.0]
    s.device.actuator.dac_bits = 12
    smooth, out = smooth_loop(s.validate())
    text = "; ".join(out)
    assert "device.sensing.counts = 4096" in text and "DAC" in text and "Coulomb" in text
    assert smooth.device.sensing.counts == 0 and smooth.device.actuator.dac_bits == 0
    assert not smooth.device.friction.any and smooth.faults.torque_delay == 1
    assert isinstance(smooth.device.sensing.estimator, FilteredDifference)


@pytest.mark.parametrize("servo, backend", [("fused", "fast"), ("modular", "python")])
def test_a_run_started_at_the_equilibrium_stays_there(servo, backend):
    """start_states puts every state of the fused servo (by its layout's names) or of the
    modular systems at the analysed equilibrium: the loop does not move."""
    s = _as_built("transparent", d=2)
    qh = contact_setpoint(s)
    eq = find_equilibrium(s, hand_setpoint=qh)
    s.duration = 0.02
    s.device.q0, s.proxy.q0 = list(eq.q_device), list(eq.q_proxy)
    from vtc_drake.config import make_human

    s.human = make_human("impedance", stiffness=[0.1, 0.1], damping=[0.02, 0.02],
                         waypoints=[[0.0, *qh]])
    for w in s.walls:
        w.onset.enabled = False
    r = simulate(s.validate(), backend=backend, start_state=start_states(eq, servo))
    assert np.abs(r.qd_device).max() < 1e-12
    np.testing.assert_allclose(r.f_human_est[-1], eq.x[[eq.names.index("observer.d_hat0"),
                                                        eq.names.index("observer.d_hat1")]],
                               atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("coupling", ["vc", "transparent"])
@pytest.mark.parametrize("d", [0, 1, 2])
def test_stability_boundary_in_coupling_stiffness_equals_the_simulated_one(coupling, d):
    """With the velocity filter and d ticks of delay: the exact analysis's largest stable
    scale s* of K_vc (every crossing refined) is the nonlinear loop's to 1 %: at 0.99 s* the
    simulated oscillation decays, at 1.01 s* it grows (rates measured on the envelope of the
    device velocity, integrated tightly), each at about the critical mode's rate."""
    s = _as_built(coupling, d=d)
    qh = contact_setpoint(s)
    gs = GainScale(s, qh, "K_vc")
    st = scale_intervals(gs, "stable", lo=0.05, hi=1000.0, n=13)
    assert st.nominal_holds and st.largest is not None, st
    for f, sign in ((0.99, -1), (1.01, +1)):
        scale = st.largest * f
        eq, _ = gs.loop(scale)
        m = measured_growth(s, qh, "K_vc", scale, duration=3.0, start=(eq.q_device,
                            eq.q_proxy), start_state=start_states(eq), kick=1e-5)
        linear = math.log(gs.rho(scale)) / s.period
        assert sign * linear > 0
        if m["diverged"]:
            assert sign > 0, m
            continue
        assert sign * m["rate"] > 0, (f, m, linear)
        if not m["settled"]:  # down at rounding, the faster modes share the fit
            assert abs(m["rate"] - linear) < 0.1 * abs(linear) + 0.02, (f, m, linear)
