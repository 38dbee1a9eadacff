"""The one source of the discrete half (:mod:`vtc_drake.servo.equations`), run plainly and compiled
(:mod:`vtc_drake.servo.kernels`): both copies give the same floats, the plain copy gives exact
AutoDiff gradients, and the pieces meet their closed forms (whole runs of every way of building
the loop: tests/equivalence/test_matrix.py)."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from scipy.linalg import expm as scipy_expm
from scipy.linalg import solve_sylvester, sqrtm

from vtc_drake.scenarios import contact_task
from vtc_drake.errors import ConfigError
from vtc_drake.loop.simulate import simulate
from vtc_drake.models import ClosedFormPlanarChain
from vtc_drake.models.contact import Wall, wall_table
from vtc_drake.plan import CouplingParams, ServoParams
from vtc_drake.servo import equations, kernels
from vtc_drake.servo.layouts import ServoLayout, observer_layout, servo_options
from vtc_drake.systems.haptic_servo import HapticServo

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
def test_spd_sqrt_and_its_rate_meet_their_definitions(n):
    for _ in range(5):
        A = RNG.normal(size=(n, n))
        M = A @ A.T + n * np.eye(n)
        Md = RNG.normal(size=(n, n))
        Md = Md + Md.T
        for eq in (kernels, equations):  # compiled (eigh for n > 2) and plain (Denman-Beavers)
            R, Rinv, U, s = eq.spd_sqrt(M)
            X = eq.sqrt_rate(R, U, s, Md)
            np.testing.assert_allclose(R, sqrtm(M).real, rtol=1e-11)
            np.testing.assert_allclose(R @ Rinv, np.eye(n), atol=1e-11)
            np.testing.assert_allclose(X, solve_sylvester(R, R, Md), rtol=1e-9, atol=1e-11)
    with pytest.raises(ValueError, match="not positive definite"):
        kernels.spd_sqrt(-np.eye(2))


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_expm_matches_scipy_in_both_copies(n):
    for scale in (1e-8, 0.05, 0.4, 3.0):
        for _ in range(4):
            A = scale * RNG.normal(size=(n, n))
            ref = scipy_expm(A)
            tol = 1e-12 * max(1.0, np.abs(ref).max())
            assert np.abs(kernels.expm(A) - ref).max() < tol
            assert np.abs(equations.expm(A) - ref).max() < tol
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


def _wall_rows(n, case, q):
    walls = []
    if case != "none":
        walls.append(Wall(joint=0, position=q[0] - 1e-3 if case != "pulling" else q[0] + 0.05,
                          onset=case == "onset", pulse_gain=0.1, pulse_ticks=3))
    if case == "two" and n > 1:
        walls.append(Wall(joint=1, position=q[1] + 1e-3, side=-1, onset=True, pulse_gain=0.2,
                          pulse_ticks=2))
    return wall_table(walls, n)


def _servo_inputs(n, case, transparent, observer):
    """Random inputs of one fused tick (and so of every function it calls)."""
    chain_ = chain(n)
    q1, v1, F, ta = RNG.normal(size=(4, n)) * 0.2
    walls = _wall_rows(n, case, np.zeros(n))
    lay = ServoLayout(n, walls.shape[0])
    x = RNG.normal(size=lay.size) * 0.05
    x[lay.walls.since] = RNG.integers(0, 4, walls.shape[0])
    x[lay.walls.index("pulse_left")] = 1.0
    x[lay.observer.index("primed")] = 1.0
    opts = servo_options(transparent=transparent, coupling_terms=transparent, period=1e-3,
                         eta=0.7, own_observer=observer, input_force=not observer)
    mats = np.stack([np.diag(RNG.uniform(1e-3, 2e-3, n)), np.diag(RNG.uniform(0.1, 0.2, n)),
                     np.diag(RNG.uniform(1e-3, 2e-3, n)), 0.03 * np.tril(np.ones((n, n)))])
    M1, dM1 = kernels.chain_tables_terms(chain_.kernel_tables(), q1)
    M2, dM2 = kernels.chain_tables_terms(chain_.kernel_tables(), x[lay.proxy.q])
    return (opts, mats, RNG.uniform(1e-3, 3e-3, n), walls, lay.at, x, q1, v1, F, ta, M1, dM1,
            M2, dM2)


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("case", ["none", "penalty", "onset", "pulling", "two"])
@pytest.mark.parametrize("transparent", [False, True])
def test_the_plain_and_compiled_copies_of_a_servo_tick_agree(n, case, transparent):
    """The whole tick (observer, coupling with its C terms, walls, NPMI with the active set)
    run plainly on floats and compiled: numba's semantics are Python's, to rounding."""
    for observer in (True, False):
        args = _servo_inputs(n, case, transparent, observer)
        x_c, tau_c = kernels.servo_tick(*args)
        x_p, tau_p = equations.servo_tick(*args)
        # n = 3 takes the one branch that differs (the square root: eigh vs Denman-Beavers)
        tol = 1e-13 if n == 2 else 1e-9
        np.testing.assert_allclose(x_p, x_c, rtol=tol, atol=tol)
        np.testing.assert_allclose(tau_p, tau_c, rtol=tol, atol=tol)


@pytest.mark.parametrize("case", ["none", "onset", "two"])
def test_the_plain_copy_gives_exact_gradients_on_autodiff(case):
    """The same code on AutoDiffXd arrays: its gradients of the tick with respect to the state
    equal central differences of the compiled floats (what the analysis linearises)."""
    args = list(_servo_inputs(2, case, True, True))
    x = args[5]
    xa = InitializeAutoDiff(x).reshape(-1)
    args_ad = list(args)
    args_ad[5] = xa
    # the proxy's model terms follow the state: recompute them inside, as the systems do
    lay = ServoLayout(2, args[3].shape[0])
    chain_ = chain(2)

    def tick(eq, xx, terms):
        a = list(args_ad if eq is equations else args)
        a[5] = xx
        a[12], a[13] = terms(xx[lay.proxy.q])
        return eq.servo_tick(*a)[0]

    xn = tick(equations, xa, lambda q: (chain_.mass_matrix(q), chain_.mass_matrix_partials(q)))
    G = ExtractGradient(xn)
    np.testing.assert_allclose(ExtractValue(xn).ravel(),
                               tick(kernels, x, lambda q: kernels.chain_tables_terms(
                                   chain_.kernel_tables(), q)), rtol=1e-12, atol=1e-14)
    h = 1e-6
    f = lambda xx: tick(kernels, xx, lambda q: kernels.chain_tables_terms(  # noqa: E731
        chain_.kernel_tables(), q))
    f0 = f(x)
    smooth = 0
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        up, down = (f(x + e) - f0) / h, (f0 - f(x - e)) / h
        if np.abs(up - down).max() > 1e-3 * max(1.0, np.abs(up).max()):
            continue  # a switch (engagement, onset, active set) within h: no derivative
        smooth += 1
        fd = 0.5 * (up + down)
        assert np.abs(G[:, i] - fd).max() < 1e-5 * max(1.0, np.abs(G).max()), i
    assert smooth >= len(x) - 2


def test_observer_sample_converges_to_a_constant_torque():
    """The sampled observer on a resting one-link arm: d̂_k = F (1 − e^{−ckT/M})."""
    model = ClosedFormPlanarChain([0.1], [1e-4], [0.1])
    M = model.mass_matrix(np.zeros(1))[0, 0]
    c, T, F = 0.02, 1e-3, 0.3
    lay = observer_layout(1)
    x = np.zeros(lay.size)
    for k in range(1, 40):
        d, p, cc = kernels.observer_sample(np.array([[c]]), np.zeros(1), T, x[lay.d_hat],
                                           x[lay.q], x[lay.p], x[lay.c], x[lay.index("primed")],
                                           np.zeros(1), np.zeros(1), -np.array([F]),
                                           np.array([[M]]), np.zeros((1, 1, 1)))
        x[lay.d_hat], x[lay.p], x[lay.c], x[lay.index("primed")] = d, p, cc, 1.0
        np.testing.assert_allclose(d[0], F * (1 - np.exp(-c * (k - 1) * T / M)), rtol=1e-12,
                                   atol=1e-15)


def test_servo_tick_is_a_pure_function_a_hardware_loop_can_call():
    """Driving HapticServo.tick by hand (as a servo loop would) gives the same torques as the
    diagram's discrete update, and does not touch the system."""
    s = contact_task("transparent")
    s.duration = 0.2
    r = simulate(s, backend="fast")
    from vtc_drake.loop.diagram import build_diagram

    servo = build_diagram(s, backend="fast", log=False).GetSubsystemByName("servo")
    ctx = servo.CreateDefaultContext()
    x, tau = ctx.get_discrete_state(0).CopyToVector(), ctx.get_discrete_state(1).CopyToVector()
    for k in range(len(r.t)):
        x, tau = servo.tick(x, tau, r.q_device[k], r.qd_device[k], np.zeros(2),
                            r.tau_device[k - 1] if k else np.zeros(2))
        np.testing.assert_allclose(tau, r.tau_device_cmd[k], rtol=1e-12, atol=1e-15)


def test_servo_rejects_bad_parameters_naming_them():
    """The checks run when the parameters are made (the plan's layer), not in the system."""
    m = chain(2)

    def servo(kind="vc", period=1e-3, B_vc=1, walls=(), *, eta=1.0, **kw):
        c = CouplingParams.make(kind, 2, period, B_vc, 1, 1, eta=eta)
        return HapticServo(ServoParams.make(c, walls, **kw), m, m)

    assert servo().n == 2
    with pytest.raises(ConfigError, match="kind='x'"):
        servo("x")
    with pytest.raises(ConfigError, match="period=0"):
        servo(period=0.0)
    with pytest.raises(ConfigError, match="eta=-1"):
        servo("transparent", eta=-1.0)
    with pytest.raises(ConfigError, match=r"walls\[0\].joint=5"):
        servo(walls=[Wall(joint=5, position=0.0)])
    with pytest.raises(ConfigError, match="B_vc has shape"):
        servo(B_vc=np.ones(3))
    with pytest.raises(ConfigError, match="observer or use_input_force"):
        servo(use_input_force=False)
    with pytest.raises(ConfigError, match="proxy model has 3 joints"):
        HapticServo(ServoParams.make(CouplingParams.make("vc", 2, 1e-3, 1, 1, 1)), m, chain(3))
