"""Observer gain design (Mohammadi et al. 2013 LMI) and Chen's two-link condition."""

import numpy as np
import pytest

from analysis.lti.observer_design import (
    chen_condition,
    design_observer,
    observer_condition_margin,
    simulate_error_dynamics,
)
from vtc_drake.config import ObserverConfig, paper_device_arm
from vtc_drake.models import ClosedFormPlanarChain
from vtc_drake.plan import arm_model


def test_chen_condition_matches_the_exact_lmi_boundary():
    m = arm_model(paper_device_arm(), "arm")
    X = m.two_link_constants()[3]
    qd2 = 10.0
    ok = chen_condition(m, qd2, 1.01 * X * qd2)
    assert ok["satisfied"] and ok["lmi_margin"] > 0
    bad = chen_condition(m, qd2, 0.99 * X * qd2)
    assert not bad["satisfied"] and bad["lmi_margin"] < 0
    # the paper's c = 0.035 is far above X q̇2,max for |q̇2| <= 10 rad/s
    assert chen_condition(m, qd2, 0.035)["satisfied"]


def _traj(n, seed, qamp, vmax):
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.5, 1.0, n) * vmax / qamp
    ph = rng.uniform(0, 2 * np.pi, n)
    return lambda t: (qamp * np.sin(w * t + ph), qamp * w * np.cos(w * t + ph))


@pytest.mark.parametrize("n", [2, 3])
def test_designed_gain_makes_error_dynamics_converge_on_random_trajectories(n):
    if n == 2:
        m = arm_model(paper_device_arm(), "arm")
    else:
        m = ClosedFormPlanarChain(masses=[0.05, 0.04, 0.03], inertias=[8e-5, 5e-5, 2e-5],
                                  lengths=[0.13, 0.1, 0.08])
    qamp, vmax = 1.0, 5.0
    d = design_observer(m, [(-qamp, qamp)] * n, [(-vmax, vmax)] * n, margin=0.005,
                        n_grid=5 if n == 2 else 4)
    assert d.ok and d.lmi.status == "optimal"
    assert d.margin_grid >= 0.005 * (1 - 1e-6) and d.margin_check > 0
    # usable as ObserverConfig.gain
    cfg = ObserverConfig(gain=d.Y.tolist())
    cfg.validate("observer", n)
    np.testing.assert_allclose(cfg.gain_matrix(n), d.Y)
    for seed in range(3):
        r = simulate_error_dynamics(m, d.Y, _traj(n, seed, qamp, vmax), np.ones(n) * 0.1,
                                    0.5, 2e-4)
        assert r["V_monotone"]
        assert r["e_norm"][-1] < 0.5 * r["e_norm"][0]


def test_condition_fails_for_a_gain_below_the_velocity_term():
    m = arm_model(paper_device_arm(), "arm")
    X = m.two_link_constants()[3]
    Y = 0.5 * X * 10.0 * np.array([[1.0, 0.0], [1.0, 1.0]])
    q = np.array([[0.0, np.pi / 2]])
    assert observer_condition_margin(m, Y, q, [(-10, 10), (-10, 10)]) < 0
