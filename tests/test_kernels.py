"""The compiled servo kernels against the reference (scalar-type-generic) code, piece by
piece on random inputs, and the fused HapticServo against the modular diagram on whole runs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm as scipy_expm

from vtc_drake import kernels
from vtc_drake._linalg import SpdSqrt, expm
from vtc_drake.dynamics import ClosedFormPlanarChain
from vtc_drake.params import ConfigError
from vtc_drake.scenarios import contact_task, n_joint_contact_task, saturation
from vtc_drake.simulate import simulate
from vtc_drake.systems.force_observer import SampledObserverLayout, sampled_observer_estimate
from vtc_drake.systems.haptic_servo import HapticServo
from vtc_drake.systems.virtual_proxy import npmi_step
from vtc_drake.systems.virtual_wall import Wall

RNG = np.random.default_rng(7)


def chain(n):
    return ClosedFormPlanarChain(RNG.uniform(0.02, 0.2, n), RNG.uniform(1e-5, 1e-4, n),
                                 RNG.uniform(0.05, 0.2, n))


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7])
def test_chain_terms_coriolis_and_forward_dynamics_match_the_model(n):
    model = chain(n)
    for _ in range(5):
        q, v, tau = RNG.normal(size=(3, n))
        M, dM = kernels.chain_tables_terms(model.kernel_tables(), q)
        np.testing.assert_allclose(M, model.mass_matrix(q), rtol=1e-13, atol=1e-18)
        np.testing.assert_allclose(dM, model.mass_matrix_partials(q), rtol=1e-12, atol=1e-17)
        Md, C = kernels.rate_and_coriolis(dM, v)
        np.testing.assert_allclose(Md, model.mass_matrix_rate(q, v), rtol=1e-12, atol=1e-17)
        np.testing.assert_allclose(C, model.coriolis_matrix(q, v), rtol=1e-12, atol=1e-17)
        # the physics identity the NPMI's passivity rests on: Ṁ − 2C skew
        S = Md - 2 * C
        assert np.abs(S + S.T).max() < 1e-15 * max(1.0, np.abs(Md).max())
        ref = np.linalg.solve(model.mass_matrix(q), tau - model.coriolis_matrix(q, v) @ v)
        np.testing.assert_allclose(model.forward_dynamics(q, v, tau), ref, rtol=1e-10)


@pytest.mark.parametrize("n", [2, 3, 6])
def test_sqrtm_and_its_rate_match_spdsqrt(n):
    for _ in range(5):
        A = RNG.normal(size=(n, n))
        M = A @ A.T + n * np.eye(n)
        Md = RNG.normal(size=(n, n))
        Md = Md + Md.T
        R, Rinv, U, s = kernels.sqrtm(M)
        X = kernels.sqrt_rate(R, U, s, Md)
        ref = SpdSqrt(M)
        np.testing.assert_allclose(R, ref.R, rtol=1e-12)
        np.testing.assert_allclose(Rinv, ref.R_inv, rtol=1e-12)
        np.testing.assert_allclose(R @ R, M, rtol=1e-12)
        np.testing.assert_allclose(R @ X + X @ R, Md, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_expm_twins_match_scipy(n):
    for scale in (1e-8, 0.05, 0.4, 3.0):
        for _ in range(4):
            A = scale * RNG.normal(size=(n, n))
            ref = scipy_expm(A)
            tol = 1e-12 * max(1.0, np.abs(ref).max())
            assert np.abs(kernels.expm(A) - ref).max() < tol
            assert np.abs(expm(A) - ref).max() < tol
    # repeated eigenvalue (the 2x2 closed form's δ → 0 branch)
    A = np.array([[0.3, 0.0], [1e-9, 0.3]])
    np.testing.assert_allclose(kernels.expm(A), scipy_expm(A), rtol=1e-14, atol=1e-20)


def test_solve_matches_lapack_with_pivoting():
    for n in (1, 2, 5, 9):
        A = RNG.normal(size=(n, n))
        if n > 1:
            A[0, 0] = 0.0  # forces a row swap
        b = RNG.normal(size=(n, 3))
        np.testing.assert_allclose(kernels.solve(A, b), np.linalg.solve(A, b), rtol=1e-9)
    with pytest.raises(ValueError, match="singular"):
        kernels.solve(np.zeros((2, 2)), np.ones((2, 1)))


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("walls", ["none", "penalty", "onset", "pulling"])
def test_npmi_matches_npmi_step(n, walls):
    model = chain(n)
    T = 1e-3
    for _ in range(5):
        q, nu, f0 = RNG.normal(size=(3, n))
        D = np.diag(RNG.uniform(0.0, 0.1, n))
        K = np.diag(RNG.uniform(0.0, 5.0, n))
        M, dM = kernels.chain_tables_terms(model.kernel_tables(), q)
        rows = []
        if walls != "none":
            J = np.zeros(n)
            J[0] = 1.0
            g0 = q[0] - 1e-3
            if walls == "pulling":  # the penalty would pull: dropped by the active set
                g0 = q[0] + 0.05
            rows = [(J, g0, 20.0, 0.03, walls == "onset")]
        ref = npmi_step(model, T, q, nu, f0, D, K, rows)
        m = len(rows)
        Jm = np.array([r[0] for r in rows]).reshape(m, n)
        out = kernels.npmi(M, dM, T, q, nu, f0, D, K, Jm,
                           np.array([r[1] for r in rows], float), np.full(m, 20.0),
                           np.full(m, 0.03), np.ones(m, np.bool_),
                           np.array([r[4] for r in rows], np.bool_))
        for got, key in zip(out, ["q_next", "nu_next", "w", "tau", "f_env", "f_wall", "lam"]):
            np.testing.assert_allclose(got, ref[key], rtol=1e-9, atol=1e-12, err_msg=key)


def test_observer_sample_matches_the_reference():
    model = chain(2)
    Y = 0.035 * np.array([[1.0, 0.0], [1.0, 1.0]])
    b = np.array([0.0025, 0.002])
    lay = SampledObserverLayout(2)
    for primed in (0.0, 1.0):
        x = RNG.normal(size=lay.size) * 0.1
        x[lay.primed] = primed
        q, v, tau = RNG.normal(size=(3, 2))
        M, dM = kernels.chain_tables_terms(model.kernel_tables(), q)
        got = kernels.observer_sample(Y, b, 1e-3, x, q, v, tau, M, dM)
        ref = sampled_observer_estimate(model, Y, b, 1e-3, x, q, v, tau)
        for g, r in zip(got, ref):
            np.testing.assert_allclose(g, r, rtol=1e-10, atol=1e-14)


def fused_cases():
    pd_true = contact_task("pd")
    pd_true.coupling.human_force = "true"
    pd_terms = contact_task("pd")
    pd_terms.coupling.coupling_terms = True
    pd_terms.device.inertia_estimate_scale = 0.7
    pd_cont = contact_task("pd")
    pd_cont.observer.sampling = "continuous"
    three = n_joint_contact_task(3, coupling="pd", duration=1.5)
    three.walls.append(type(three.walls[0])(joint=1, position=-0.01, side=-1))
    return {
        "vc": contact_task("vc"),
        "pd": contact_task("pd"),
        "pd-true-force": pd_true,
        "pd-coupling-terms-estimate-0.7": pd_terms,
        "pd-continuous-observer": pd_cont,
        "saturation-windup": saturation(False),
        "saturation-antiwindup": saturation(True),
        "3-joint-pd-two-walls": three,
    }


@pytest.mark.parametrize("name", list(fused_cases()))
def test_fused_servo_reproduces_the_modular_discrete_systems(name):
    """Same continuous half (compiled), discrete half modular (symbolic backend) or fused:
    the runs agree to rounding, through contact onsets, pulses, saturation and wind-up."""
    s = fused_cases()[name]
    s.duration = min(s.duration, 2.5)
    a = simulate(s, backend="symbolic")
    b = simulate(s, backend="fast")
    for key in ("q_device", "q_proxy", "v_proxy", "tau_device", "tau_device_cmd", "tau_proxy",
                "f_env", "f_human", "f_human_est", "proxy_energy"):
        x, y = getattr(a, key), getattr(b, key)
        assert np.abs(x - y).max() <= 1e-9 * max(1.0, np.abs(x).max()), key
    np.testing.assert_array_equal(a.contact, b.contact)
    assert a.contact.any() or name.startswith("saturation")


def test_fused_servo_for_a_urdf_arm_matches_the_python_reference():
    s = n_joint_contact_task(model_file="arm7.urdf", duration=0.7)
    a = simulate(s, backend="python")
    b = simulate(s, backend="fast")
    assert np.abs(a.q_device - b.q_device).max() < 1e-8
    assert np.abs(a.q_proxy - b.q_proxy).max() < 1e-8
    assert np.abs(a.q_device).max() > 1e-3


def test_servo_tick_is_a_pure_function_a_hardware_loop_can_call():
    """Driving HapticServo.tick by hand (as a servo loop would) gives the same torques as the
    diagram's discrete update, and does not touch the system."""
    s = contact_task("pd")
    s.duration = 0.2
    r = simulate(s, backend="fast")
    from vtc_drake.diagram import build_diagram

    servo = build_diagram(s, backend="fast", log=False).GetSubsystemByName("servo")
    ctx = servo.CreateDefaultContext()
    x, tau = ctx.get_discrete_state(0).CopyToVector(), ctx.get_discrete_state(1).CopyToVector()
    for k in range(len(r.t)):
        x, tau = servo.tick(x, tau, r.q_device[k], r.qd_device[k], np.zeros(2),
                            r.tau_device[k - 1] if k else np.zeros(2))
        np.testing.assert_allclose(tau, r.tau_device_cmd[k], rtol=1e-12, atol=1e-15)


def test_servo_rejects_bad_parameters_naming_them():
    m = chain(2)
    with pytest.raises(ConfigError, match="kind='x'"):
        HapticServo("x", m, m, 1e-3, 1, 1, 1)
    with pytest.raises(ConfigError, match="period=0"):
        HapticServo("vc", m, m, 0.0, 1, 1, 1)
    with pytest.raises(ConfigError, match="eta=-1"):
        HapticServo("pd", m, m, 1e-3, 1, 1, 1, eta=-1.0)
    with pytest.raises(ConfigError, match=r"walls\[0\].joint=5"):
        HapticServo("vc", m, m, 1e-3, 1, 1, 1, [Wall(joint=5, position=0.0)])
    with pytest.raises(ConfigError, match="B_vc has shape"):
        HapticServo("vc", m, m, 1e-3, np.ones(3), 1, 1)
    with pytest.raises(ConfigError, match="observer or use_input_force"):
        HapticServo("vc", m, m, 1e-3, 1, 1, 1, use_input_force=False)
