"""Tests of analysis.lti.passivity and analysis.lti.zwidth (Colgate's condition, paper eq (2))."""

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose

from analysis.lti.passivity import (
    colgate_function,
    min_device_damping,
    min_device_damping_lmi,
    vc_passivity_margins,
)
from analysis.lti.zwidth import wall, zwidth_boundary, zwidth_map

# Paper section 4 / docs/model.md, Parameters
PAPER = {
    "b_d": np.diag([0.0025, 0.002]),
    "B_vc": np.diag([0.001, 0.0008]),
    "K_vc": np.diag([0.14, 0.12]),
    "b_v": np.diag([0.0015, 0.0013]),
    "T": 1e-3,
}

TABLE = [
    (K, B, T) for K in (1.0, 20.0, 1000.0) for B in (0.0, 0.01, 0.03) for T in (1e-3, 5e-4, 2e-3)
]


# ---------------------------------------------------------------------------- eq (2)
def test_paper_gains_satisfy_eq2_at_1khz():
    r = vc_passivity_margins(**PAPER)
    assert r.passive
    assert_allclose(r.device_margin, [0.0025 - 0.00214, 0.002 - 0.00172], rtol=1e-12)
    assert_allclose(r.proxy_margin, [0.0015 - 0.00007, 0.0013 - 0.00006], rtol=1e-12)


def test_ten_times_paper_stiffness_violates_eq2():
    args = dict(PAPER, K_vc=10 * PAPER["K_vc"])
    r = vc_passivity_margins(**args)
    assert not r.passive
    assert not r.device_ok.any()
    assert np.all(r.device_margin < -5e-4)


def test_variable_rate_tightens_eq2_when_the_period_grows():
    base = vc_passivity_margins(**PAPER)
    slow = vc_passivity_margins(**dict(PAPER, T=1.5e-3), T_prev=1e-3)
    assert np.all(slow.device_margin < base.device_margin)
    # hand value, joint 1: 0.0025 - [0.001 (1 + 1.5) + 0.14 * 1.5e-3]
    assert_allclose(slow.device_margin[0], 0.0025 - (0.0025 + 0.00021), rtol=1e-12)
    assert_allclose(slow.proxy_margin[0], 0.0015 - (0.0005 * 0.5 + 0.07 * 1.5e-3), rtol=1e-12)


@pytest.mark.parametrize(
    "kwargs, word",
    [
        (dict(PAPER, T=0.0), "T=0.0"),
        (dict(PAPER, T_prev=-1.0), "T_prev=-1.0"),
        (dict(PAPER, K_vc=np.array([[0.14, 0.01], [0.0, 0.12]])), "K_vc="),
    ],
)
def test_eq2_rejects_bad_input_naming_the_argument(kwargs, word):
    with pytest.raises(ValueError, match=word.replace("(", r"\(").replace("[", r"\[")):
        vc_passivity_margins(**kwargs)


# ---------------------------------------------------------------------------- Colgate
@pytest.mark.parametrize("K, B, T", TABLE)
def test_wall_b_min_equals_KT_over_2_plus_B_by_lmi_and_sweep(K, B, T):
    r = min_device_damping(wall(K, B, T), method="both")
    exact = K * T / 2 + B
    assert r.status == "optimal" and r.verified
    assert_allclose(r.b_lmi, exact, rtol=1e-5)
    assert_allclose(r.b_sweep, exact, rtol=1e-4)
    assert r.agreement < 1e-5


def test_colgate_function_of_the_wall_is_KT_over_2_minus_B_cos():
    K, B, T = 20.0, 0.03, 1e-3
    w = np.linspace(1.0, np.pi / T, 200)
    assert_allclose(colgate_function(wall(K, B, T), w), K * T / 2 - B * np.cos(w * T), rtol=1e-9)
    # the omega -> 0 limit is K T/2 - B
    assert_allclose(colgate_function(wall(K, B, T), 0.0), K * T / 2 - B, rtol=1e-9)


def test_augmented_formulation_also_matches_the_wall_oracle():
    for K, B, T in [(20.0, 0.03, 1e-3), (1000.0, 0.01, 5e-4)]:
        r = min_device_damping_lmi(wall(K, B, T), formulation="augmented")
        assert r.status == "optimal" and r.verified
        assert_allclose(r.value, K * T / 2 + B, rtol=1e-5)


def test_delayed_spring_needs_three_halves_KT_by_both_methods():
    K, T = 20.0, 1e-3
    r = min_device_damping(ct.tf([K], [1.0, 0.0], T), method="both")
    assert r.verified and r.agreement < 1e-2
    assert_allclose(r.b_sweep, 1.5 * K * T, rtol=1e-9)  # sup at omega -> 0
    assert_allclose(r.b_lmi, 1.5 * K * T, rtol=1e-4)
    assert r.omega_worst == 0.0


def test_wall_with_low_pass_damping_lmi_and_sweep_agree():
    K, B, T, a = 20.0, 0.03, 1e-3, 0.8  # damping filtered by (1 - a)/(1 - a z^{-1})
    lp = ct.tf([1 - a, 0.0], [1.0, -a], T)
    d = ct.tf([B / T, -B / T], [1.0, 0.0], T)
    H = ct.tf([K], [1.0], T) + lp * d
    r = min_device_damping(H, method="both")
    assert r.status == "optimal" and r.verified
    assert r.agreement < 1e-3
    assert r.b_min < K * T / 2 + B  # filtering the damper's high frequencies helps


def test_diagonal_mimo_wall_is_the_worst_channel():
    T = 1e-3
    walls = [(20.0, 0.01), (300.0, 0.002)]
    num = [[[K + B / T, -B / T], [0.0]] for K, B in walls]
    num[1] = [[0.0], [walls[1][0] + walls[1][1] / T, -walls[1][1] / T]]
    num[0] = [[walls[0][0] + walls[0][1] / T, -walls[0][1] / T], [0.0]]
    den = [[[1.0, 0.0], [1.0]], [[1.0], [1.0, 0.0]]]
    H = ct.tf(num, den, T)
    singles = [K * T / 2 + B for K, B in walls]
    r = min_device_damping(H, method="both")
    assert r.verified
    assert_allclose(r.b_lmi, max(singles), rtol=1e-5)
    assert_allclose(r.b_sweep, max(singles), rtol=1e-4)


def test_coupled_stiffness_matrix_needs_lambda_max_KT_over_2_plus_B():
    T, B = 1e-3, 0.01
    K = np.array([[300.0, 120.0], [120.0, 80.0]])
    Dm = K + B / T * np.eye(2)
    H = ct.ss(np.zeros((2, 2)), np.eye(2), -B / T * np.eye(2), Dm, T)  # K + B(1 - z^-1)/T
    exact = np.linalg.eigvalsh(K)[-1] * T / 2 + B
    r = min_device_damping(H, method="both")
    assert r.verified
    assert_allclose(r.b_lmi, exact, rtol=1e-5)
    assert_allclose(r.b_sweep, exact, rtol=1e-4)


def test_circulatory_stiffness_is_never_passive():
    T = 1e-3
    # a static environment (a constant transfer matrix: python-control's own static StateSpace
    # trips a NumPy 2.5 deprecation inside python-control)
    H = ct.tf([[[10.0], [5.0]], [[-5.0], [10.0]]], [[[1.0], [1.0]], [[1.0], [1.0]]], T)
    r = min_device_damping(H, method="both")
    assert r.status == "infeasible" and np.isinf(r.b_min) and np.isinf(r.b_sweep)
    assert not r.verified or r.agreement == 0.0


@pytest.mark.parametrize(
    "H, word",
    [
        (ct.tf([1.0], [1.0, 0.0]), "dt=0"),
        (ct.tf([1.0], [1.0, -1.0], 1e-3), "pole"),
        (ct.ss([[0.0]], [[1.0, 0.0]], [[1.0]], [[0.0, 0.0]], 1e-3), "square"),
    ],
)
def test_bad_environments_are_rejected_naming_why(H, word):
    with pytest.raises(ValueError, match=word):
        min_device_damping(H)


def test_reused_dpp_problem_resolves_with_the_same_accuracy():
    res = [min_device_damping_lmi(wall(K, 0.01, 1e-3)) for K in (10.0, 50.0, 90.0)]
    assert not res[-1].info["first_solve"]
    for K, r in zip((10.0, 50.0, 90.0), res):
        assert r.verified
        assert_allclose(r.value, K * 1e-3 / 2 + 0.01, rtol=1e-5)


# ---------------------------------------------------------------------------- Z-width
def test_zwidth_boundary_closed_form():
    assert_allclose(zwidth_boundary(0.0025, 1e-3, [0.0, 0.001, 0.003]), [5.0, 3.0, -1.0])


def test_zwidth_sweep_mask_matches_closed_form_off_the_boundary():
    b, T = 0.0025, 1e-3
    kw = {"b": b, "T": T, "K_range": (0.0, 8.0), "B_range": (0.0, 0.003), "n_K": 50, "n_B": 50}
    cf = zwidth_map(**kw)
    sw = zwidth_map(**kw, method="sweep")
    dK, dB = np.diff(cf.K)[0], np.diff(cf.B)[0]
    # distance to the boundary K T/2 + B = b, in cells
    dist = np.abs(cf.K[:, None] * T / 2 + cf.B[None, :] - b) / min(dK * T / 2, dB)
    bad = sw.passive != cf.passive
    assert np.all(dist[bad] <= 1.0)
    assert 0 < cf.passive.sum() < cf.passive.size


def test_zwidth_lmi_mask_matches_closed_form_on_a_small_grid():
    kw = {
        "b": 0.0025,
        "T": 1e-3,
        "K_range": (0.5, 8.0),
        "B_range": (0.0, 0.003),
        "n_K": 5,
        "n_B": 4,
    }
    cf = zwidth_map(**kw)
    lm = zwidth_map(**kw, method="lmi")
    assert_allclose(lm.b_min, cf.b_min, rtol=1e-5)
