"""The paper's claims, each asserted once.

Contact transparency (figs 3-4): the virtual coupling's steady coordination error is −τ/K_vc;
the transparent coupling's is ~0, even with a wrong device inertia estimate, and its transient
is smaller with the true human force. Inertia scaling (fig 5): the apparent inertia is η M_L.
Saturation (figs 6-7): without anti-wind-up the observer winds up and the proxy sinks into the
wall. The contact claims are checked on the full contact task, the others on the numbers the
experiments of :mod:`vtc_drake.studies.paper` publish (``vtc reproduce``'s claims).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import contact_run, measured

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


@pytest.mark.parametrize("scale", [1.0, 0.7, 1.3])
def test_transparent_steady_error_is_below_two_percent_of_vcs_at_the_same_force(scale):
    r = contact_run("transparent", estimate_scale=scale)
    for a, b in HOLD_WINDOWS:
        e, tau, in_contact = window_means(r, a, b)
        assert in_contact == 1
        vc_error_at_this_force = abs(tau[0]) / K_VC[0]
        assert abs(e[0]) < 0.02 * vc_error_at_this_force, (scale, a, e, tau)


def test_transparent_coupling_fed_the_true_human_force_has_a_smaller_transient_error():
    est = contact_run("transparent")
    true = contact_run("transparent", human_force="true")
    # the transient window: approach and first press
    m = (est.t > 0.3) & (est.t < 2.0)
    assert np.abs(true.error[m, 0]).max() < np.abs(est.error[m, 0]).max()


def test_inertia_scaling_apparent_inertia_is_eta_times_M_L(outputs):
    m = measured(outputs, "inertia_scaling")
    a = m["apparent_inertia"]
    assert a["0.65"] < a["1"] < a["1.5"]
    for eta in ("0.65", "1", "1.5"):
        assert m["ratio_to_expected"][eta] == pytest.approx(1.0, abs=0.15), eta
        assert m["fits"][eta]["r2"] > 0.8
    assert m["inertia_ratio_065_to_1"] == pytest.approx(0.65, abs=0.08)


def test_observer_winds_up_without_antiwindup_and_proxy_sinks_into_the_wall(outputs):
    m = measured(outputs, "saturation")
    wo, w = m["without"], m["with"]
    assert wo["peak_estimate"] > 10 * w["peak_estimate"]
    assert w["peak_estimate"] < 1.5 * w["peak_true_human_torque"]
    assert wo["max_penetration"] > 3 * w["max_penetration"]
    assert wo["max_abs_error_after_release"] > w["max_abs_error_after_release"]
    # a fixed window just after the release begins, and the run settles after it
    assert w["after_release_window_s"][1] - w["after_release_window_s"][0] == 1.0
    assert w["settle_time_after_window_s"] >= 0.75
    assert w["saturated_fraction"] > 0.1  # the experiment does saturate the motor
