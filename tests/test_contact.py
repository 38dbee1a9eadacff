"""Contact transparency: VC's steady error is −τ/K_vc; PD's is ~0, even with a wrong device
inertia estimate (paper figs 3-4, MATH.md sections 3-4 and 9)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import contact_run

#: last 0.3 s of each of the contact task's three holds (quasi-static contact)
HOLD_WINDOWS = [(2.4, 2.7), (4.4, 4.7), (6.0, 6.3)]
K_VC = np.array([0.14, 0.12])


def window_means(r, a, b):
    m = (r.t >= a) & (r.t < b)
    return r.error[m].mean(axis=0), r.tau_device[m].mean(axis=0), r.contact[m].min()


def test_vc_steady_coordination_error_equals_minus_torque_over_stiffness(vc_contact):
    r = vc_contact
    for a, b in HOLD_WINDOWS:
        e, tau, in_contact = window_means(r, a, b)
        assert in_contact == 1
        assert abs(tau[0]) > 0.05  # a real press, not free space
        expected = -tau / K_VC
        # joint 0 carries the contact torque: within 2%
        assert e[0] == pytest.approx(expected[0], rel=0.02)
        # joint 1 is nearly unloaded: the same law, in absolute terms
        assert abs(e[1] - expected[1]) < 0.02 * abs(expected[0])


def test_vc_contact_torques_differ_between_holds(vc_contact):
    taus = [window_means(vc_contact, a, b)[1][0] for a, b in HOLD_WINDOWS]
    assert np.ptp(taus) > 0.02  # several force levels, as the issue asks


@pytest.mark.parametrize("scale", [1.0, 0.7, 1.3])
def test_pd_steady_error_is_below_two_percent_of_vc_at_the_same_force(scale):
    r = contact_run("pd", estimate_scale=scale)
    for a, b in HOLD_WINDOWS:
        e, tau, in_contact = window_means(r, a, b)
        assert in_contact == 1
        vc_error_at_this_force = abs(tau[0]) / K_VC[0]
        assert abs(e[0]) < 0.02 * vc_error_at_this_force, (scale, a, e, tau)


def test_pd_with_true_human_force_has_smaller_transient_error_than_with_estimate():
    est = contact_run("pd")
    true = contact_run("pd", human_force="true")
    # the transient window: approach and first press
    m = (est.t > 0.3) & (est.t < 2.0)
    assert np.abs(true.error[m, 0]).max() < np.abs(est.error[m, 0]).max()


def test_contact_task_proxy_stays_near_the_wall_and_contact_flag_matches(vc_contact, pd_contact):
    for r in (vc_contact, pd_contact):
        inside = r.q_proxy[:, 0] - 0.75
        # 20 N m/rad wall, ~0.2 N m: ~0.01 rad static; the onset transient goes deeper
        assert inside.max() < 0.04
        touching = r.contact == 1
        assert touching.any() and (~touching).any()
        # no wall force while not in contact; the wall only pushes out (negative torque)
        assert np.all(r.f_env[~touching] == 0.0)
        assert np.all(r.f_env[touching, 0] <= 0.0)


def test_scenarios_start_at_rest_and_settle_after_release(vc_contact, pd_contact):
    # VC's proxy rings on the coupling spring (damping b_v + B_vc only: zeta ~ 0.05), so it
    # settles more slowly than PD; both are well below their peak speed by the end.
    for r, frac in ((vc_contact, 0.1), (pd_contact, 0.02)):
        assert np.abs(r.qd_device[0]).max() == 0.0
        peak = np.abs(r.qd_device[:, 0]).max()
        end = np.abs(r.qd_device[r.t > r.t[-1] - 0.5]).max()
        assert end < frac * peak, (end, peak)


def test_log_alone_verifies_the_proxy_energy_balance(vc_contact, tmp_path):
    path = vc_contact.to_csv(tmp_path / "log.csv")
    header = path.read_text().splitlines()[0].split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    col = {name: i for i, name in enumerate(header)}
    n = 2
    q = data[:, [col[f"q_proxy_{i}"] for i in range(n)]]
    tau = data[:, [col[f"tau_proxy_{i}"] for i in range(n)]]
    f = data[:, [col[f"f_env_{i}"] for i in range(n)]]
    kappa = data[:, col["proxy_energy"]]
    work = np.sum(np.diff(q, axis=0) * (tau[:-1] + f[:-1]))
    assert work == pytest.approx(kappa[-1] - kappa[0], abs=1e-12 + 1e-9 * np.abs(kappa).max())
    # v_proxy is the representative velocity (q_k+1 − q_k)/T
    v = data[:, [col[f"v_proxy_{i}"] for i in range(n)]]
    assert np.allclose(v[:-1], np.diff(q, axis=0) / 1e-3, rtol=1e-9, atol=1e-9)
    assert header[0] == "t" and header[-2:] == ["proxy_energy", "contact"]
