"""The contact task as a run: several force levels, a proxy that stays at the wall and only
pushes, a start at rest and a settled end, and the proxy's energy balance from the log alone
(the paper's claims on it are in tests/claims/)."""

from __future__ import annotations

import numpy as np
import pytest

#: last 0.3 s of each of the contact task's three holds (quasi-static contact)
HOLD_WINDOWS = [(2.4, 2.7), (4.4, 4.7), (6.0, 6.3)]
K_VC = np.array([0.14, 0.12])


def window_means(r, a, b):
    m = (r.t >= a) & (r.t < b)
    return r.error[m].mean(axis=0), r.tau_device[m].mean(axis=0), r.contact[m].min()


def test_vc_contact_torques_differ_between_holds(vc_contact):
    taus = [window_means(vc_contact, a, b)[1][0] for a, b in HOLD_WINDOWS]
    assert np.ptp(taus) > 0.02  # several force levels, as the issue asks


def test_contact_task_proxy_stays_near_the_wall_and_contact_flag_matches(vc_contact, tc_contact):
    for r in (vc_contact, tc_contact):
        inside = r.q_proxy[:, 0] - 0.75
        # 20 N m/rad wall, ~0.2 N m: ~0.01 rad static; the onset transient goes deeper
        assert inside.max() < 0.04
        touching = r.contact == 1
        assert touching.any() and (~touching).any()
        # no wall force while not in contact; the wall only pushes out (negative torque)
        assert np.all(r.f_env[~touching] == 0.0)
        assert np.all(r.f_env[touching, 0] <= 0.0)


def test_scenarios_start_at_rest_and_settle_after_release(vc_contact, tc_contact):
    # VC's proxy rings on the coupling spring (damping b_v + B_vc only: zeta ~ 0.05), so it
    # settles more slowly than the transparent coupling; both are well below their peak speed by the end.
    for r, frac in ((vc_contact, 0.1), (tc_contact, 0.02)):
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
    assert header[0] == "t" and header[-5:] == ["proxy_energy", "contact", "device_human_work",
                                                "device_motor_work", "device_dissipated"]
