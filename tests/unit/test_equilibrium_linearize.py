"""Contact equilibria (closed forms) and the exact sampled-data linearisation (two routes, and
against the nonlinear Drake simulation)."""

import numpy as np
import pytest

from analysis.sampled_loop.equilibrium import find_equilibrium
from analysis.sampled_loop.linearize import (
    LoopJacobians,
    linearize_loop,
    nonlinear_response,
    period_map_jacobian,
    reduce_inert,
)
from vtc_drake.scenarios import contact_task

PUSH = [0.15, 0.0]


@pytest.fixture(scope="module")
def eqs():
    out = {}
    for kind in ("vc", "transparent"):
        for scale in (0.7, 1.0, 1.3):
            s = contact_task(kind)
            s.device.inertia_estimate_scale = scale
            out[(kind, scale)] = find_equilibrium(s, push=PUSH)
    return out


@pytest.mark.parametrize("kind", ["vc", "transparent"])
@pytest.mark.parametrize("scale", [0.7, 1.0, 1.3])
def test_equilibrium_is_a_fixed_point_of_the_diagram(eqs, kind, scale):
    e = eqs[(kind, scale)]
    assert e.converged
    assert e.residual_continuous < 1e-10
    assert e.residual_discrete < 1e-10
    assert np.allclose(e.v_device, 0.0, atol=1e-12)


@pytest.mark.parametrize("scale", [0.7, 1.0, 1.3])
def test_vc_steady_error_is_minus_command_over_K_vc(eqs, scale):
    e = eqs[("vc", scale)]
    tau = e.device_torque()
    K = np.array([0.14, 0.12])
    np.testing.assert_allclose(e.error, -tau / K, rtol=1e-9, atol=1e-12)
    # the device holds the human's push: commanded torque = -push
    np.testing.assert_allclose(tau, -np.array(PUSH), atol=1e-10)
    np.testing.assert_allclose(e.error[0], PUSH[0] / 0.14, rtol=1e-9)


@pytest.mark.parametrize("scale", [0.7, 1.0, 1.3])
def test_pd_steady_error_vanishes_even_with_a_wrong_inertia_estimate(eqs, scale):
    e = eqs[("transparent", scale)]
    np.testing.assert_allclose(e.error, 0.0, atol=1e-10)
    # and the wall takes the whole push
    np.testing.assert_allclose(e.wall_force, -np.array(PUSH), atol=1e-10)


def test_impedance_human_contact_equilibrium_balances_wall_and_hand():
    e = find_equilibrium(contact_task("vc"), hand_setpoint=[1.75, 0.0])
    assert e.converged
    h = e.human_torque()
    np.testing.assert_allclose(h, -e.wall_force, atol=1e-10)


@pytest.mark.parametrize("kind", ["vc", "transparent"])
def test_per_system_zoh_model_matches_autodiff_of_the_one_period_map(kind):
    e = find_equilibrium(contact_task(kind), hand_setpoint=[1.75, 0.0])
    sys = linearize_loop(e.scenario, e)
    A2 = period_map_jacobian(e, substeps=40)
    assert sys.dt == pytest.approx(e.scenario.period)
    err = np.max(np.abs(np.asarray(sys.A) - A2))
    assert err < 1e-6 * np.max(np.abs(A2))


@pytest.mark.parametrize("kind", ["vc", "transparent"])
def test_linear_model_predicts_nonlinear_response_to_a_human_torque_step(kind):
    e = find_equilibrium(contact_task(kind), push=PUSH)
    sys = linearize_loop(e.scenario, e)
    du = np.array([1e-4, 0.0])
    X = nonlinear_response(e, dpush=du, ticks=250)
    A, B = np.asarray(sys.A), np.asarray(sys.B)
    x = np.zeros(A.shape[0])
    L = [x]
    for _ in range(250):
        x = A @ x + B @ du
        L.append(x)
    L = np.array(L)
    for name in ("device.q0", "device.v0", "device.v1", "proxy.q0"):
        i = e.names.index(name)
        rel = np.max(np.abs(X[:, i] - L[:, i])) / np.max(np.abs(L[:, i]))
        assert rel < 0.02, (name, rel)


def test_linear_model_predicts_nonlinear_free_response_from_a_perturbed_state():
    e = find_equilibrium(contact_task("transparent"), hand_setpoint=[1.75, 0.0])
    J = LoopJacobians(e)
    sys = linearize_loop(e.scenario, e, jacobians=J)
    dx = np.zeros(len(e.x))
    dx[e.names.index("device.v0")] = 1e-3
    dx[e.names.index("device.v1")] = -5e-4
    X = nonlinear_response(e, dx=dx, ticks=250)
    A = np.asarray(sys.A)
    x, L = dx.copy(), [dx.copy()]
    for _ in range(250):
        x = A @ x
        L.append(x)
    L = np.array(L)
    for name in ("device.q0", "device.v0", "device.q1"):
        i = e.names.index(name)
        rel = np.max(np.abs(X[:, i] - L[:, i])) / np.max(np.abs(L[:, i]))
        assert rel < 0.02, (name, rel)


@pytest.mark.parametrize("sampling", ["continuous", "discrete"])
def test_inert_states_are_dead_ends_and_reduction_keeps_the_io_map(sampling):
    s = contact_task("vc")
    s.observer.sampling = sampling
    e = find_equilibrium(s, hand_setpoint=[1.75, 0.0])
    sys = linearize_loop(e.scenario, e)
    red, info = reduce_inert(sys)
    assert "proxy_tau0" in info["removed"]
    if sampling == "continuous":
        # the latched pulse value reaches nothing; the sampled observer reads the torque
        # held over the last period, pulse included, so there it is not a dead end
        assert "walls_pulse0" in info["removed"]
    else:
        assert "walls_pulse0" not in info["removed"]
    assert red.nstates < sys.nstates
    import control as ct

    w = np.array([1.0, 10.0, 300.0]) * e.scenario.period
    np.testing.assert_allclose(ct.frequency_response(sys, w / sys.dt).complex,
                               ct.frequency_response(red, w / sys.dt).complex, rtol=1e-8,
                               atol=1e-12)


@pytest.mark.parametrize("coupling, K_h, B_h", [
    ("transparent", 7.5, 0.02), ("transparent", 8.0, 0.02), ("transparent", 5.5, 0.0),
    ("vc", 6.5, 0.0)])
def test_stiff_hand_contact_hold_is_the_series_springs_rest_not_a_stuck_pulse(coupling, K_h,
                                                                             B_h):
    """A hand of stiffness K_h holding its set-point q_h past the wall (stiffness K_w at q_w)
    rests where the springs in series balance: the hand's, the coupling's K_vc (none for the
    transparent coupling, whose device and proxy rest together) and the wall's, with no onset
    pulse running. (With the pulse states free, Newton balanced these holds with a pulse that
    never ends: its counter pushed to 1e7-1e16, where "minus one tick" rounds to itself; at
    K_h = 8 the rounding floor then grew with the counter and the false state was reported
    converged.)"""
    from vtc_drake.config import apply_overrides
    from vtc_drake.scenarios import get_scenario

    tag = "!TransparentCoupling {}" if coupling == "transparent" else "!VirtualCoupling {}"
    s = apply_overrides(get_scenario("contact-hold"),
                        [f"coupling={tag}", f"human.stiffness=[{K_h}, {K_h}]",
                         f"human.damping=[{B_h}, {B_h}]"])
    w = s.walls[0]
    qh = 2.75
    e = find_equilibrium(s, hand_setpoint=[qh, 0.0])
    assert e.converged, e.info
    compliance = 1 / K_h + 1 / w.stiffness + (1 / s.coupling.K_vc[0] if coupling == "vc" else 0)
    F = (qh - w.position) / compliance
    assert e.q_device[0] == pytest.approx(qh - F / K_h, abs=1e-9)
    assert e.q_proxy[0] == pytest.approx(w.position + F / w.stiffness, abs=1e-9)
    pulse = [v for n, v in zip(e.names, e.x) if "pulse" in n]
    assert pulse and np.all(np.abs(pulse) < 1e-12)
