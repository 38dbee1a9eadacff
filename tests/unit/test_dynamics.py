"""Oracle tests for vtc_drake.models: manipulator models and the passive decomposition."""

from __future__ import annotations

import re

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

from vtc_drake.models import (
    MODELS_DIR,
    PLANAR7_PARAMETERS,
    ClosedFormPlanarChain,
    MultibodyManipulator,
    arm7_urdf,
    coriolis_from_partials,
    decode_controls,
    mass_matrix_rate_from_partials,
    passive_decomposition,
    planar_chain_urdf,
    transform_forces,
)

HD = {"masses": (0.05352, 0.03277), "inertias": (8.2e-5, 2.1e-5), "lengths": (0.1356, 0.0877)}
VP = {"masses": (0.00167, 0.001), "inertias": (2.5589e-4, 6.4094e-5), "lengths": (1.356, 0.877)}


def random_chain_params(n: int, rng: np.random.Generator) -> dict:
    lengths = rng.uniform(0.1, 0.4, n)
    return {
        "masses": rng.uniform(0.1, 1.0, n),
        "inertias": rng.uniform(1e-4, 1e-2, n),
        "lengths": lengths,
        "coms": lengths * rng.uniform(0.1, 0.9, n),
    }


def sym(A: np.ndarray) -> np.ndarray:
    return 0.5 * (A + A.T)


@pytest.fixture(scope="module")
def rng() -> np.random.Generator:
    return np.random.default_rng(20130414)


@pytest.fixture(scope="module")
def planar7_mb() -> MultibodyManipulator:
    return MultibodyManipulator.from_file(MODELS_DIR / "planar7.urdf")


@pytest.fixture(scope="module")
def arm7_mb() -> MultibodyManipulator:
    return MultibodyManipulator.from_file(MODELS_DIR / "arm7.urdf")


def closed_chain(n: int, seed: int) -> ClosedFormPlanarChain:
    if n == 7:
        return ClosedFormPlanarChain(**PLANAR7_PARAMETERS)
    return ClosedFormPlanarChain(**random_chain_params(n, np.random.default_rng(seed)))


# ---------------------------------------------------------------- skew symmetry


@pytest.mark.parametrize("n", [1, 2, 3, 7])
def test_mdot_minus_2c_is_skew_for_closed_form_chain(n, rng):
    model = closed_chain(n, seed=n)
    for _ in range(5):
        q, v = rng.uniform(-np.pi, np.pi, n), rng.uniform(-3, 3, n)
        N = model.mass_matrix_rate(q, v) - 2 * model.coriolis_matrix(q, v)
        scale = np.abs(model.mass_matrix_rate(q, v)).max() + 1e-12
        assert np.abs(sym(N)).max() <= 1e-12 * scale
        assert np.abs(model.coriolis_matrix(q, v)).max() > 0 or n == 1


@pytest.mark.parametrize("which", ["planar7_mb", "arm7_mb"])
def test_mdot_minus_2c_is_skew_for_multibody_models(which, request, rng):
    model = request.getfixturevalue(which)
    for _ in range(3):
        q, v = rng.uniform(-np.pi, np.pi, 7), rng.uniform(-3, 3, 7)
        Mdot = model.mass_matrix_rate(q, v)
        N = Mdot - 2 * model.coriolis_matrix(q, v)
        assert np.abs(sym(N)).max() <= 1e-12 * np.abs(Mdot).max()


# ---------------------------------------------------------------- agreement with Drake


@pytest.mark.parametrize("which", ["planar7_mb", "arm7_mb"])
def test_coriolis_times_v_equals_drake_bias_term_for_multibody_models(which, request, rng):
    model = request.getfixturevalue(which)
    for _ in range(3):
        q, v = rng.uniform(-np.pi, np.pi, 7), rng.uniform(-3, 3, 7)
        expected = model.calc_bias_term(q, v)
        assert_allclose(model.coriolis_matrix(q, v) @ v, expected, rtol=1e-9, atol=1e-13)
        assert_allclose(model.bias(q, v), expected, rtol=1e-9, atol=1e-13)


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_closed_form_chain_matches_multibody_plant_mass_matrix_and_bias(n, rng):
    params = random_chain_params(n, np.random.default_rng(100 + n))
    closed = ClosedFormPlanarChain(**params)
    plant_model = MultibodyManipulator.from_planar_chain(**params)
    assert plant_model.n == n
    for _ in range(4):
        q, v = rng.uniform(-np.pi, np.pi, n), rng.uniform(-3, 3, n)
        assert_allclose(closed.mass_matrix(q), plant_model.mass_matrix(q), rtol=1e-10, atol=1e-15)
        assert_allclose(closed.bias(q, v), plant_model.calc_bias_term(q, v), rtol=1e-9, atol=1e-14)
        assert_allclose(
            closed.coriolis_matrix(q, v) @ v,
            plant_model.calc_bias_term(q, v),
            rtol=1e-9,
            atol=1e-14,
        )


def test_planar7_file_is_the_closed_form_planar7_chain(planar7_mb, rng):
    closed = ClosedFormPlanarChain(**PLANAR7_PARAMETERS)
    q = rng.uniform(-np.pi, np.pi, 7)
    assert_allclose(closed.mass_matrix(q), planar7_mb.mass_matrix(q), rtol=1e-10)


def test_committed_model_files_equal_their_generators():
    assert (MODELS_DIR / "planar7.urdf").read_text() == planar_chain_urdf(
        **PLANAR7_PARAMETERS, name="planar7"
    )
    assert (MODELS_DIR / "arm7.urdf").read_text() == arm7_urdf()


def test_arm7_mass_matrix_is_positive_definite_and_not_planar(arm7_mb, rng):
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 7)
        M = arm7_mb.mass_matrix(q)
        assert_allclose(M, M.T, atol=1e-15)
        assert np.linalg.eigvalsh(M).min() > 0
    # q1 (about z) couples with q2 (about y) only through off-axis inertia: M depends on q1
    # through nothing (base rotation), but on q2 and q3 it does.
    dM = arm7_mb.mass_matrix_partials(rng.uniform(-1, 1, 7))
    assert np.abs(dM[0]).max() < 1e-14
    assert np.abs(dM[1]).max() > 1e-4


# ---------------------------------------------------------------- partial derivatives


def central_fd_partials(model, q, h=1e-6):
    n = q.size
    out = np.empty((n, n, n))
    for k in range(n):
        e = np.zeros(n)
        e[k] = h
        out[k] = (model.mass_matrix(q + e) - model.mass_matrix(q - e)) / (2 * h)
    return out


@pytest.mark.parametrize("n", [1, 2, 3, 7])
def test_closed_form_partials_equal_central_finite_differences(n, rng):
    model = closed_chain(n, seed=10 + n)
    for _ in range(3):
        q = rng.uniform(-np.pi, np.pi, n)
        dM = model.mass_matrix_partials(q)
        fd = central_fd_partials(model, q)
        scale = np.abs(model.mass_matrix(q)).max()
        assert_allclose(dM, fd, rtol=1e-6, atol=1e-8 * scale)


@pytest.mark.parametrize("n", [2, 3, 5])
def test_closed_form_partials_equal_multibody_autodiff_partials(n, rng):
    params = random_chain_params(n, np.random.default_rng(200 + n))
    closed = ClosedFormPlanarChain(**params)
    plant_model = MultibodyManipulator.from_planar_chain(**params)
    q = rng.uniform(-np.pi, np.pi, n)
    assert_allclose(
        closed.mass_matrix_partials(q),
        plant_model.mass_matrix_partials(q),
        rtol=1e-9,
        atol=1e-14,
    )


def test_multibody_autodiff_partials_equal_finite_differences_for_arm7(arm7_mb, rng):
    q = rng.uniform(-np.pi, np.pi, 7)
    fd = central_fd_partials(arm7_mb, q)
    dM = arm7_mb.mass_matrix_partials(q)
    assert_allclose(dM, fd, rtol=1e-6, atol=1e-8 * np.abs(dM).max())


# ---------------------------------------------------------------- paper's two-link form


def test_two_link_constants_reproduce_mass_matrix_of_paper_device(rng):
    model = ClosedFormPlanarChain(**HD)
    Y1, Y2, Y3, X = model.two_link_constants()
    m1, m2 = HD["masses"]
    I1, I2 = HD["inertias"]
    l1, l2 = HD["lengths"]
    r1, r2 = l1 / 2, l2 / 2
    # textbook constants of the two-link arm with mid-link centres of mass
    assert_allclose(
        (Y1, Y2, Y3, X),
        (
            m1 * r1**2 + I1 + m2 * (l1**2 + r2**2) + I2,
            m2 * r2**2 + I2,
            m2 * r2**2 + I2,
            m2 * l1 * r2,
        ),
        rtol=1e-14,
    )
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 2)
        c2 = np.cos(q[1])
        expected = np.array([[Y1 + 2 * X * c2, Y2 + X * c2], [Y2 + X * c2, Y3]])
        assert_allclose(model.mass_matrix(q), expected, rtol=1e-14)


def test_two_link_constants_rejects_other_link_counts():
    with pytest.raises(ValueError, match="n == 2"):
        ClosedFormPlanarChain(**PLANAR7_PARAMETERS).two_link_constants()


def test_two_link_fast_path_equals_generic_formulas(rng):
    model = ClosedFormPlanarChain(**VP)
    for _ in range(5):
        q, v = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-3, 3, 2)
        dM = model.mass_matrix_partials(q)
        fd = central_fd_partials(model, q)
        assert_allclose(dM, fd, rtol=1e-6, atol=1e-12)
        C = coriolis_from_partials(dM, v)
        Mdot = mass_matrix_rate_from_partials(dM, v)
        assert_allclose(model.coriolis_matrix(q, v), C, rtol=1e-14, atol=1e-18)
        assert_allclose(model.mass_matrix_rate(q, v), Mdot, rtol=1e-14, atol=1e-18)
        assert_allclose(model.bias(q, v), C @ v, rtol=1e-13, atol=1e-18)
        M_t, Mdot_t, C_t = model.dynamics_terms(q, v)
        assert_allclose(M_t, model.mass_matrix(q), rtol=0)
        assert_allclose(Mdot_t, Mdot, rtol=1e-14, atol=1e-18)
        assert_allclose(C_t, C, rtol=1e-14, atol=1e-18)


# ---------------------------------------------------------------- AutoDiff


@pytest.mark.parametrize("n", [2, 3])
def test_autodiff_mass_and_coriolis_match_float_values_and_finite_differences(n, rng):
    model = closed_chain(n, seed=30 + n)
    q, v = rng.uniform(-np.pi, np.pi, n), rng.uniform(-3, 3, n)
    x = np.concatenate([q, v])
    x_ad = InitializeAutoDiff(x).reshape(-1)
    q_ad, v_ad = x_ad[:n], x_ad[n:]

    M_ad = model.mass_matrix(q_ad)
    C_ad = model.coriolis_matrix(q_ad, v_ad)
    assert M_ad.dtype == object and C_ad.dtype == object
    assert_allclose(ExtractValue(M_ad.reshape(-1)).reshape(n, n), model.mass_matrix(q), rtol=1e-14)
    assert_allclose(
        ExtractValue(C_ad.reshape(-1)).reshape(n, n),
        model.coriolis_matrix(q, v),
        rtol=1e-13,
        atol=1e-16,
    )

    def flat(xx):
        return np.concatenate(
            [
                model.mass_matrix(xx[:n]).reshape(-1),
                model.coriolis_matrix(xx[:n], xx[n:]).reshape(-1),
            ]
        )

    h = 1e-6
    fd = np.empty((2 * n * n, 2 * n))
    for i in range(2 * n):
        e = np.zeros(2 * n)
        e[i] = h
        fd[:, i] = (flat(x + e) - flat(x - e)) / (2 * h)
    grad = np.vstack([ExtractGradient(M_ad.reshape(-1)), ExtractGradient(C_ad.reshape(-1))])
    assert_allclose(grad, fd, rtol=1e-6, atol=1e-9)

    # the other methods propagate AutoDiff too
    assert model.mass_matrix_partials(q_ad).dtype == object
    assert model.bias(q_ad, v_ad).dtype == object
    assert model.mass_matrix_rate(q_ad, v_ad).dtype == object


def test_multibody_model_takes_autodiff_and_rejects_other_dtypes_naming_the_field(planar7_mb):
    """AutoDiffXd goes through the scalar-generic tree formulas (tests/unit/test_tree_kernel.py
    checks their derivatives); other dtypes and shapes are refused with the field named."""
    from pydrake.autodiffutils import ExtractValue

    q = np.linspace(-0.5, 0.5, 7)
    q_ad = InitializeAutoDiff(q).reshape(-1)
    M = planar7_mb.mass_matrix(q_ad)
    np.testing.assert_allclose(ExtractValue(M.reshape(-1)).reshape(7, 7),
                               planar7_mb.mass_matrix(q), rtol=0, atol=1e-14)
    C = planar7_mb.coriolis_matrix(q, InitializeAutoDiff(np.ones(7)).reshape(-1))
    np.testing.assert_allclose(ExtractValue(C.reshape(-1)).reshape(7, 7),
                               planar7_mb.coriolis_matrix(q, np.ones(7)), rtol=0, atol=1e-13)
    with pytest.raises(TypeError, match="q has dtype complex128"):
        planar7_mb.mass_matrix(np.zeros(7, complex))
    with pytest.raises(ValueError, match=r"q has shape \(3,\), expected \(7,\)"):
        planar7_mb.mass_matrix(InitializeAutoDiff(np.zeros(3)).reshape(-1))
    with pytest.raises(ValueError, match=r"v has shape \(2,\)"):
        planar7_mb.coriolis_matrix(q, InitializeAutoDiff(np.zeros(2)).reshape(-1))


# ---------------------------------------------------------------- passive decomposition


def decomposition_at(hd, vp, q1, v1, q2, v2):
    M1, M1dot, C1 = hd.dynamics_terms(q1, v1)
    M2, M2dot, C2 = vp.dynamics_terms(q2, v2)
    return passive_decomposition(M1, M2, C1, C2, M1dot, M2dot), (M1, M2)


@pytest.fixture(scope="module")
def paper_pair():
    return ClosedFormPlanarChain(**HD), ClosedFormPlanarChain(**VP)


def random_states(rng, count=5):
    for _ in range(count):
        yield (
            rng.uniform(-np.pi, np.pi, 2),
            rng.uniform(-3, 3, 2),
            rng.uniform(-np.pi, np.pi, 2),
            rng.uniform(-3, 3, 2),
        )


def test_decomposition_s_times_s_inv_is_identity(paper_pair, rng):
    for q1, v1, q2, v2 in random_states(rng):
        d, _ = decomposition_at(*paper_pair, q1, v1, q2, v2)
        assert_allclose(d.S @ d.S_inv, np.eye(4), atol=1e-12)
        assert_allclose(d.S_inv @ d.S, np.eye(4), atol=1e-12)


def test_decomposition_locked_and_shape_systems_have_skew_mdot_minus_2c(paper_pair, rng):
    hd, vp = paper_pair
    h = 1e-6
    for q1, v1, q2, v2 in random_states(rng):
        d, _ = decomposition_at(hd, vp, q1, v1, q2, v2)
        dp, _ = decomposition_at(hd, vp, q1 + h * v1, v1, q2 + h * v2, v2)
        dm, _ = decomposition_at(hd, vp, q1 - h * v1, v1, q2 - h * v2, v2)
        Mdot_E = (dp.M_E - dm.M_E) / (2 * h)
        Mdot_L = (dp.M_L - dm.M_L) / (2 * h)
        # φ̇ from the formula equals the finite difference of φ along the trajectory
        assert_allclose(d.phidot, (dp.phi - dm.phi) / (2 * h), atol=1e-7)
        scale_E = np.abs(Mdot_E).max() + np.abs(d.C_E).max()
        scale_L = np.abs(Mdot_L).max() + np.abs(d.C_L).max()
        assert np.abs(sym(Mdot_E - 2 * d.C_E)).max() <= 1e-6 * scale_E
        assert np.abs(sym(Mdot_L - 2 * d.C_L)).max() <= 1e-6 * scale_L
        # the oracle is sharp: a wrong C_E (the φ̇ term dropped) is caught
        C_E_wrong = d.C_E - (d.phi.T @ hd.mass_matrix(q1)) @ d.phidot
        assert np.abs(sym(Mdot_E - 2 * C_E_wrong)).max() > 1e-3 * scale_E


def test_decomposition_cross_coriolis_terms_cancel(paper_pair, rng):
    for q1, v1, q2, v2 in random_states(rng):
        d, _ = decomposition_at(*paper_pair, q1, v1, q2, v2)
        scale = np.abs(d.C_LE).max()
        assert scale > 0
        assert_allclose(d.C_LE + d.C_EL.T, 0.0, atol=1e-12 * scale)


def test_decomposition_block_diagonalises_the_inertia(paper_pair, rng):
    for q1, v1, q2, v2 in random_states(rng):
        d, (M1, M2) = decomposition_at(*paper_pair, q1, v1, q2, v2)
        D = np.zeros((4, 4))
        D[:2, :2], D[2:, 2:] = M1, M2
        B = d.S_inv.T @ D @ d.S_inv
        scale = np.abs(B).max()
        assert_allclose(B[:2, :2], d.M_L, atol=1e-13 * scale)
        assert_allclose(B[2:, 2:], d.M_E, atol=1e-13 * scale)
        assert_allclose(B[:2, 2:], 0.0, atol=1e-13 * scale)
        assert_allclose(B[2:, :2], 0.0, atol=1e-13 * scale)
        assert_allclose(d.M_E, d.M_E.T, atol=1e-13 * scale)
        assert np.linalg.eigvalsh(d.M_E).min() > 0


def test_decomposition_preserves_power_and_kinetic_energy(paper_pair, rng):
    for q1, v1, q2, v2 in random_states(rng):
        d, (M1, M2) = decomposition_at(*paper_pair, q1, v1, q2, v2)
        v_L, v_E = d.velocities(v1, v2)
        assert_allclose(d.S @ np.concatenate([v1, v2]), np.concatenate([v_L, v_E]), atol=1e-13)
        T_L, T_E = rng.normal(size=2), rng.normal(size=2)
        T1, T2 = decode_controls(d.phi, T_L, T_E)
        assert_allclose(T1 @ v1 + T2 @ v2, T_L @ v_L + T_E @ v_E, rtol=1e-12)
        # transform_forces inverts decode_controls and equals S^{-T}
        F_L, F_E = transform_forces(d.phi, T1, T2)
        assert_allclose(np.concatenate([F_L, F_E]), np.concatenate([T_L, T_E]), atol=1e-12)
        assert_allclose(
            np.concatenate([F_L, F_E]),
            np.linalg.solve(d.S.T, np.concatenate([T1, T2])),
            atol=1e-12,
        )
        kinetic = 0.5 * (v1 @ M1 @ v1 + v2 @ M2 @ v2)
        assert_allclose(0.5 * (v_L @ d.M_L @ v_L + v_E @ d.M_E @ v_E), kinetic, rtol=1e-12)


def test_decomposition_accepts_autodiff_matrices(paper_pair, rng):
    hd, vp = paper_pair
    q1, v1, q2, v2 = next(random_states(rng, 1))
    x_ad = InitializeAutoDiff(np.concatenate([q1, v1, q2, v2])).reshape(-1)
    d_ad, _ = decomposition_at(hd, vp, x_ad[:2], x_ad[2:4], x_ad[4:6], x_ad[6:])
    d, _ = decomposition_at(hd, vp, q1, v1, q2, v2)
    for field in ("phi", "phidot", "M_E", "C_E", "C_LE", "C_EL", "S", "S_inv"):
        value = getattr(d_ad, field)
        assert value.dtype == object, field
        shape = value.shape
        assert_allclose(
            ExtractValue(value.reshape(-1)).reshape(shape),
            getattr(d, field),
            rtol=1e-12,
            atol=1e-15,
            err_msg=field,
        )


# ---------------------------------------------------------------- validation, scaling, misc


@pytest.mark.parametrize(
    "override, message",
    [
        ({"masses": (0.05, -0.1)}, "masses[1]=-0.1 must be > 0"),
        ({"masses": (0.0, 0.1)}, "masses[0]=0.0 must be > 0"),
        ({"inertias": (-1e-5, 2e-5)}, "inertias[0]=-1e-05 must be >= 0"),
        ({"lengths": (0.1, 0.0)}, "lengths[1]=0.0 must be > 0"),
        ({"coms": (0.2, 0.01)}, "coms[0]=0.2 must be in [0, lengths[0]"),
        ({"coms": (0.05, -0.01)}, "coms[1]=-0.01 must be in [0, lengths[1]"),
        ({"masses": (0.05, float("nan"))}, "masses[1]=nan must be finite"),
        ({"lengths": (float("inf"), 0.1)}, "lengths[0]=inf must be finite"),
        ({"inertias": (1e-5,)}, "inertias has 1 entries but masses has 2"),
        ({"coms": (0.05,)}, "coms has 1 entries but masses has 2"),
        ({"inertias": (1e-5, 0.0), "coms": (0.05, 0.0)}, "M(q) would be singular"),
    ],
)
def test_bad_chain_parameters_raise_value_error_naming_the_field(override, message):
    params = {"masses": (0.05, 0.03), "inertias": (1e-5, 2e-5), "lengths": (0.1, 0.08)}
    params.update(override)
    with pytest.raises(ValueError, match=re.escape(message)):
        ClosedFormPlanarChain(**params)
    with pytest.raises(ValueError, match=re.escape(message)):
        MultibodyManipulator.from_planar_chain(**params)


def test_bad_scale_factor_raises_value_error():
    with pytest.raises(ValueError, match="factor"):
        ClosedFormPlanarChain(**HD).scaled(0.0)


def test_scaled_multiplies_mass_matrix_and_coriolis_by_the_factor(planar7_mb, arm7_mb, rng):
    for model in (
        ClosedFormPlanarChain(**HD),
        ClosedFormPlanarChain(**PLANAR7_PARAMETERS),
        planar7_mb,
        arm7_mb,
    ):
        heavy = model.scaled(1.3)
        light = heavy.scaled(0.7 / 1.3)
        n = model.n
        q, v = rng.uniform(-np.pi, np.pi, n), rng.uniform(-3, 3, n)
        M = model.mass_matrix(q)
        assert_allclose(heavy.mass_matrix(q), 1.3 * M, rtol=1e-13, atol=1e-17)
        assert_allclose(light.mass_matrix(q), 0.7 * M, rtol=1e-13, atol=1e-17)
        assert_allclose(
            heavy.coriolis_matrix(q, v), 1.3 * model.coriolis_matrix(q, v), rtol=1e-12, atol=1e-15
        )
        assert_allclose(model.mass_matrix(q), M, rtol=0)  # the original is unchanged


def test_multibody_loader_welds_an_unattached_base_to_world(tmp_path, rng):
    params = random_chain_params(3, np.random.default_rng(5))
    text = planar_chain_urdf(**params)
    text = text.replace('  <link name="world"/>\n', "")
    text = re.sub(r'  <joint name="base_weld".*?</joint>\n', "", text, flags=re.DOTALL)
    assert "world" not in text
    path = tmp_path / "floating.urdf"
    path.write_text(text)
    model = MultibodyManipulator.from_file(path)
    assert model.n == 3
    assert model.plant.num_positions() == 3
    q = rng.uniform(-1, 1, 3)
    assert_allclose(
        model.mass_matrix(q), ClosedFormPlanarChain(**params).mass_matrix(q), rtol=1e-10
    )
    named = MultibodyManipulator.from_file(path, base_link="base")
    assert named.n == 3
    with pytest.raises(ValueError, match="base_link='nope'"):
        MultibodyManipulator.from_file(path, base_link="nope")


def test_forward_kinematics_returns_base_and_distal_joint_positions():
    model = ClosedFormPlanarChain(**HD)
    l1, l2 = HD["lengths"]
    pts = model.forward_kinematics(np.array([np.pi / 2, -np.pi / 2]))
    assert pts.shape == (3, 2)
    assert_allclose(pts, [[0, 0], [0, l1], [l2, l1]], atol=1e-15)


def test_mass_matrix_is_symmetric_positive_definite(rng):
    for n in (1, 2, 3, 7):
        model = closed_chain(n, seed=50 + n)
        for _ in range(5):
            M = model.mass_matrix(rng.uniform(-np.pi, np.pi, n))
            assert_allclose(M, M.T, atol=1e-16)
            assert np.linalg.eigvalsh(M).min() > 0
