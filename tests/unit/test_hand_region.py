"""The hands that keep the loop stable, in the (K_h, B_h) plane: every B_h boundary refined
(no grid value), each one confirmed by the nonlinear loop on its two sides, and b* (past which
no hand stiffness is stable) agreeing with the K_h intervals at the dampings either side."""

import numpy as np
import pytest

from analysis.sampled_loop.equilibrium import find_equilibrium
from analysis.sampled_loop.hand_stability import (
    HandLoop,
    hand_region,
    min_over_K,
    stiffness_intervals,
)
from analysis.sampled_loop.linearize import nonlinear_response
from vtc_drake.scenarios import contact_task


@pytest.fixture(scope="module")
def free_loop():
    eq = find_equilibrium(contact_task("transparent"), hand_setpoint=[0.0, 0.0])
    return HandLoop(eq)


@pytest.fixture(scope="module")
def region(free_loop):
    return hand_region(free_loop, hold="free space")


def test_the_damping_boundaries_are_refined_crossings_not_grid_values(free_loop, region):
    (c,) = region.crossings_at_nominal_K
    assert c["becomes"] == "unstable"
    f = lambda b: free_loop.spectral_radius(region.K_nominal, b) - 1.0  # noqa: E731
    assert abs(f(c["B"])) < 1e-7  # on the boundary, to the solver's tolerance
    assert f(c["B"] * 0.999) < 0 < f(c["B"] * 1.001)
    (bs,) = [c for c in region.crossings_some_K if c["becomes"] == "unstable"]
    assert abs(min_over_K(free_loop, bs["B"], region.K_search)) < 1e-6
    # either side of b*: a stable K_h interval just below, none just above (own search)
    lo = stiffness_intervals(free_loop, B_h=bs["B"] * 0.98, K_range=region.K_search)
    hi = stiffness_intervals(free_loop, B_h=bs["B"] * 1.02, K_range=region.K_search)
    assert lo.stable and not hi.stable
    assert region.nominal_stable and region.at_nominal_K[0][0] == 0.0
    assert "no K_h in" in region.sentence() and f"{bs['B']:.4g}" in region.sentence()


def _growth(loop, K, B, ticks=5000):
    """The nonlinear Drake loop at the same equilibrium with the hand (K, B), kicked: the
    device speed's largest value over its last second against the second after the kick's
    fast transient (1-2 s)."""
    s, qh = loop.scenario_for(K, B)
    e = find_equilibrium(s, hand_setpoint=qh)
    assert e.converged
    dx = np.zeros(len(e.x))
    dx[e.names.index("device.v0")] = 1e-3
    X = nonlinear_response(e, dx=dx, ticks=ticks)
    v = np.abs(X[:, [e.names.index("device.v0"), e.names.index("device.v1")]]).max(axis=1)
    n = round(1.0 / s.period)
    return v[-n:].max() / v[n:2 * n].max()


@pytest.mark.slow
def test_the_nonlinear_loop_decays_below_the_damping_boundary_and_grows_above_it(free_loop,
                                                                                 region):
    """The transparent coupling in free space with the scenario's K_h = 0.1: the linear
    boundary b1 ≈ 0.0455 N m s/rad; at 0.8 b1 the modes decay (ρ < 1), at 1.25 b1 the slow
    mode grows (ρ − 1 ≈ 3e-4 a tick, ≈ 0.29/s), in the nonlinear loop as in the linear one."""
    (c,) = region.crossings_at_nominal_K
    K = region.K_nominal
    below, above = _growth(free_loop, K, 0.8 * c["B"]), _growth(free_loop, K, 1.25 * c["B"])
    rate_b = free_loop.critical(K, 0.8 * c["B"])["rate_per_s"]
    rate_a = free_loop.critical(K, 1.25 * c["B"])["rate_per_s"]
    assert rate_b < 0 < rate_a
    assert below < 0.7 and above > 1.5, (below, above)
    # three seconds apart: the linear rate predicts the nonlinear growth to 20 %
    assert abs(np.log(above) / 3.0 - rate_a) < 0.2 * abs(rate_a)
