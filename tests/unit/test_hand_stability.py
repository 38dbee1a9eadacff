"""Every stable interval of the hand's stiffness, at every equilibrium the scenario visits.

Oracles: the hand-impedance model (one linearisation, the hand's rows changed) against the loop
linearised anew from a scenario with that hand and the same equilibrium; the intervals against
a fine brute-force grid; and nonlinear Drake simulations inside and outside each interval,
whose growth or decay rate and frequency must be the predicted ones.
"""

import numpy as np
import pytest
from conftest import dominant_mode

from analysis.sampled_loop.equilibrium import find_equilibrium
from analysis.sampled_loop.hand_stability import HandLoop, stiffness_intervals, visited_holds
from analysis.sampled_loop.linearize import nonlinear_response, reduce_inert
from analysis.sampled_loop.loop_passivity import closed_loop
from vtc_drake.scenarios import contact_task


@pytest.fixture(scope="module")
def tc_holds():
    s = contact_task("transparent")
    out = {}
    for h in visited_holds(s):
        e = find_equilibrium(s, hand_setpoint=h.hand_setpoint)
        assert e.converged, h.label
        out[tuple(h.hand_setpoint)] = (h, HandLoop(e))
    return out


def test_visited_holds_of_the_contact_task():
    holds = visited_holds(contact_task("transparent"))
    assert [h.hand_setpoint for h in holds] == [[0.0, 0.0], [1.75, 0.0], [2.75, 0.0], [2.25, 0.0]]
    assert [h.in_contact for h in holds] == [False, True, True, True]


@pytest.mark.parametrize("where", [(0.0, 0.0), (2.75, 0.0)], ids=["free", "contact"])
@pytest.mark.parametrize("K, B", [(0.05, 0.01), (2.0, 0.02)])
def test_hand_loop_equals_the_loop_linearised_anew(tc_holds, where, K, B):
    _, loop = tc_holds[where]
    s, qh = loop.scenario_for(K, B)
    e = find_equilibrium(s, hand_setpoint=qh)
    assert e.converged
    np.testing.assert_allclose(e.x, loop.equilibrium.x, rtol=0, atol=1e-8)
    red, _ = reduce_inert(closed_loop(e))
    lam_new = np.sort_complex(np.linalg.eigvals(np.asarray(red.A)))
    lam = np.sort_complex(np.linalg.eigvals(loop.A(K, B)))
    assert lam.shape == lam_new.shape
    assert max(abs(np.abs(lam).max() - np.abs(lam_new).max()), 0.0) < 1e-10


def test_contact_hold_is_stable_on_two_intervals_and_brute_force_agrees(tc_holds):
    h, loop = tc_holds[(2.75, 0.0)]
    si = stiffness_intervals(loop, hold=h.label, K_range=(0.0, 20.0))
    assert si.converged and si.in_contact
    # not one threshold: stable, unstable, stable again, unstable again as K_h grows
    # (K_h = 0 is marginal)
    assert len(si.stable) == 2 and si.marginal == [0.0]
    assert [c["becomes"] for c in si.crossings] == ["unstable", "stable", "unstable"]
    K = np.linspace(1e-3, 20.0, 4001)
    stable = np.array([loop.spectral_radius(k, si.B_h) < 1.0 for k in K])
    inside = np.array([any(a < k < b for a, b in si.stable) for k in K])
    near = np.array([min(abs(k - c["K"]) for c in si.crossings) < 1e-5 for k in K])
    assert np.array_equal(stable[~near], inside[~near])
    # and free space has one boundary, the 7 rad/s mode
    hf, lf = tc_holds[(0.0, 0.0)]
    sf = stiffness_intervals(lf, hold=hf.label, K_range=(0.0, 5.0))
    assert len(sf.stable) == 1 and len(sf.crossings) == 1
    assert 0.2 < sf.crossings[0]["K"] < 0.4
    assert sf.crossings[0]["frequency_rad_s"] == pytest.approx(7.0, rel=0.05)


def test_vc_is_stable_for_every_hand_stiffness_in_contact_and_free_space():
    s = contact_task("vc")
    for h in visited_holds(s)[:2]:
        loop = HandLoop(find_equilibrium(s, hand_setpoint=h.hand_setpoint))
        si = stiffness_intervals(loop, hold=h.label, K_range=(0.0, 5.0), n_grid=41)
        assert not si.crossings and len(si.stable) == 1, si.sentence()


@pytest.mark.slow
@pytest.mark.parametrize("K", [1.0, 2.2, 4.7, 18.0],
                         ids=["stable", "unstable", "stable-again", "unstable-again"])
def test_nonlinear_contact_hold_grows_or_decays_at_the_predicted_rate(tc_holds, K):
    _, loop = tc_holds[(2.75, 0.0)]
    s, qh = loop.scenario_for(K)
    e = find_equilibrium(s, hand_setpoint=qh)
    assert e.converged
    A = loop.A(K, loop.B0)
    pred = loop.critical(K, loop.B0)
    # the critical eigenvector in the full state (the reduced model keeps the same coordinates)
    lam, V = np.linalg.eig(A)
    i = int(np.argmin(np.abs(lam - complex(*pred["eigenvalue"]))))
    v = np.zeros(len(e.x))
    v[loop._keep] = np.real(V[:, i])
    iq = [e.names.index(f"device.q{j}") for j in range(2)]
    jmax = iq[int(np.argmax(np.abs(v[iq])))]
    dx = 2e-5 * v / abs(v[jmax])
    T = e.scenario.period
    ticks = 1500 if abs(pred["rate_per_s"]) > 0.5 else 3000
    X = nonlinear_response(e, dx=dx, ticks=ticks, accuracy=1e-8)
    y = X[:, jmax]
    rate, freq = dominant_mode(y, T, skip=100, dec=5)
    assert freq == pytest.approx(pred["frequency_rad_s"], rel=0.05)
    assert rate == pytest.approx(pred["rate_per_s"], abs=0.15 * abs(pred["rate_per_s"]) + 0.05)
    grows = np.max(np.abs(y[-200:])) > np.max(np.abs(y[100:300]))
    assert grows == (pred["rate_per_s"] > 0)


def test_eta_is_a_parameter_and_free_space_ignores_walls_it_does_not_touch():
    """Free space of the contact task at η = 0.65 (a wall present, not touched) has the
    boundary of the wall-less inertia-scaling scenario at η = 0.65, and η moves it."""
    from analysis.sampled_loop.hand_stability import stability_intervals
    from vtc_drake.scenarios import inertia_scaling

    s = contact_task("transparent")
    free = visited_holds(s)[:1]
    a = stability_intervals(s, eta=0.65, K_range=(0.0, 2.0))[0]
    b = stiffness_intervals(HandLoop(find_equilibrium(inertia_scaling(0.65),
                                                      hand_setpoint=[0.0, 0.0])),
                            K_range=(0.0, 2.0))
    assert a.hold == free[0].label and a.eta == 0.65
    assert [c["K"] for c in a.crossings] == pytest.approx([c["K"] for c in b.crossings],
                                                          rel=1e-6)
    one = stability_intervals(s, K_range=(0.0, 2.0))[0]
    assert one.crossings[0]["K"] > a.crossings[0]["K"] * 1.2  # η = 0.65 is less robust
