"""The NPMI proxy: exact discrete energy balance (paper eq 15) for any step and any forces."""

from __future__ import annotations

import numpy as np
import pytest

from vtc_drake.models import ClosedFormPlanarChain
from vtc_drake.servo import kernels
from vtc_drake.servo.layouts import proxy_layout
from vtc_drake.systems.virtual_proxy import (
    VirtualProxy,
    contact_row_size,
    impedance_size,
    npmi_step,
)


def chain(n, rng):
    return ClosedFormPlanarChain(
        masses=rng.uniform(0.5, 2.0, n),
        inertias=rng.uniform(0.01, 0.1, n),
        lengths=rng.uniform(0.3, 1.0, n),
    )


def random_impedance(n, rng, scale):
    """Random impedance forces: any f0, a damping with a skew (gyroscopic) part, any PSD K."""
    f0 = rng.normal(0, scale, n)
    P = rng.normal(0, 1, (n, n))
    S = rng.normal(0, 1, (n, n))
    D = scale * (P @ P.T + S - S.T)
    Q = rng.normal(0, 1, (n, n))
    K = scale * (Q @ Q.T)
    return f0, D, K


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("T", [1e-4, 1e-3, 2e-2, 0.3])
def test_npmi_energy_identity_holds_for_any_step_and_random_forces(n, T):
    rng = np.random.default_rng(100 * n + int(T * 1e4))
    model = chain(n, rng)
    q = rng.normal(0, 1, n)
    nu = rng.normal(0, 1, n)
    kappa0 = 0.5 * nu @ nu
    work = 0.0
    scale = 5.0
    for _ in range(300):
        f0, D, K = random_impedance(n, rng, scale)
        r = npmi_step(model, T, q, nu, f0, D, K)
        work += (r["q_next"] - q) @ (r["tau"] + r["f_env"])
        q, nu = r["q_next"], r["nu_next"]
    kappa = 0.5 * nu @ nu
    assert abs(work - (kappa - kappa0)) <= 1e-9 * max(1.0, abs(work), kappa, kappa0)


def test_npmi_energy_identity_holds_with_walls_and_onset_impulses():
    rng = np.random.default_rng(7)
    n = 2
    model = chain(n, rng)
    T = 1e-3
    q = np.array([0.0, 0.0])
    nu = np.zeros(n)
    kappa0 = 0.0
    work = 0.0
    J = np.array([1.0, 0.0])
    onsets = 0
    for k in range(2000):
        # a spring dragging the proxy back and forth through a wall at q0 = 0.3
        target = 0.6 * np.sin(2 * np.pi * k * T)
        K = np.diag([50.0, 50.0])
        f0 = K @ np.array([target, 0.0])
        D = np.diag([0.1, 0.1])
        g = J @ q - 0.3
        onset = g < 0 and g + T * (J @ model_velocity(model, q, nu)) > 0
        walls = []
        if g >= 0 or onset:
            walls = [(J, 0.3, 2000.0, 1.0, bool(onset))]
            onsets += int(onset)
        r = npmi_step(model, T, q, nu, f0, D, K, walls)
        work += (r["q_next"] - q) @ (r["tau"] + r["f_env"])
        assert (r["lam"] >= 0).all(), "a wall pulled"
        q, nu = r["q_next"], r["nu_next"]
    assert onsets >= 1
    kappa = 0.5 * nu @ nu
    assert abs(work - (kappa - kappa0)) <= 1e-9 * max(1.0, abs(work))


def model_velocity(model, q, nu):
    return kernels.spd_sqrt(model.mass_matrix(q))[1] @ nu


def test_onset_impulse_removes_the_approach_velocity_and_only_removes_energy():
    model = ClosedFormPlanarChain(masses=[1.0, 0.5], inertias=[0.02, 0.01], lengths=[1.0, 0.6])
    T = 1e-3
    q = np.array([0.2999, 0.1])
    v = np.array([0.5, -0.2])
    R = kernels.spd_sqrt(model.mass_matrix(q))[0]
    nu = R @ v
    J = np.array([1.0, 0.0])
    zero = np.zeros(2)
    Z = np.zeros((2, 2))
    r = npmi_step(model, T, q, nu, zero, Z, Z, [(J, 0.3, 0.0, 0.0, True)])
    # end-of-step velocity (in the step's metric) has no component into the wall
    v_end = 2 * r["w"] - v
    assert abs(J @ v_end) < 1e-12
    assert r["f_env"][0] < 0  # pushes out
    assert 0.5 * r["nu_next"] @ r["nu_next"] < 0.5 * nu @ nu


def test_proxy_system_update_matches_npmi_and_keeps_energy_balance():
    rng = np.random.default_rng(3)
    model = chain(2, rng)
    T = 5e-3
    proxy = VirtualProxy(model, T, q0=[0.1, -0.2], v0=[0.3, 0.0], num_walls=0)
    lay = proxy_layout(2, 0)
    ctx = proxy.CreateDefaultContext()
    x = ctx.get_discrete_state_vector().CopyToVector()
    kappa0 = proxy.kinetic_energy(x)
    work = 0.0
    for _ in range(200):
        f0, D, K = random_impedance(2, rng, 1.0)
        proxy.get_input_port(0).FixValue(ctx, np.concatenate([f0, D.ravel(), K.ravel()]))
        proxy.get_input_port(1).FixValue(ctx, np.zeros(0))
        xn = proxy.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector().CopyToVector()
        assert np.allclose(xn[lay.q_prev], x[lay.q])
        assert np.allclose(xn[lay.v_rep], (xn[lay.q] - x[lay.q]) / T)
        work += (xn[lay.q] - x[lay.q]) @ (xn[lay.tau] + xn[lay.f_env])
        ctx.SetDiscreteState(xn)
        x = xn
    assert abs(work - (proxy.kinetic_energy(x) - kappa0)) < 1e-10
    assert impedance_size(2) == 10 and contact_row_size(2) == 7


def test_npmi_transformed_coriolis_is_skew_so_free_motion_conserves_energy():
    """With no forces, the proxy's kinetic energy is exactly constant even at a coarse step."""
    rng = np.random.default_rng(11)
    model = chain(3, rng)
    q = rng.normal(0, 1, 3)
    nu = rng.normal(0, 2, 3)
    k0 = 0.5 * nu @ nu
    Z = np.zeros((3, 3))
    for _ in range(500):
        r = npmi_step(model, 0.05, q, nu, np.zeros(3), Z, Z)
        q, nu = r["q_next"], r["nu_next"]
    assert abs(0.5 * nu @ nu - k0) < 1e-11 * k0


def test_closed_form_2x2_square_root_and_sylvester_match_the_general_solution():
    import scipy.linalg

    rng = np.random.default_rng(5)
    for _ in range(200):
        P = rng.normal(size=(2, 2))
        M = P @ P.T + 1e-3 * np.eye(2)
        S = rng.normal(size=(2, 2))
        Mdot = S + S.T
        R, R_inv, U, s = kernels.spd_sqrt(M)
        assert np.allclose(R, scipy.linalg.sqrtm(M).real, rtol=1e-9, atol=1e-12)
        assert np.allclose(R @ R_inv, np.eye(2), atol=1e-9)
        X = kernels.sqrt_rate(R, U, s, Mdot)
        assert np.allclose(X, scipy.linalg.solve_sylvester(R, R, Mdot), rtol=1e-8,
                           atol=1e-10 * np.abs(Mdot).max())
        A = rng.normal(size=(2, 2))
        b = rng.normal(size=(2, 3))
        assert np.allclose(kernels.solve(A, b), np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)
