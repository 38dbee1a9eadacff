"""Sweeps: the axes and draws as parsed (closed forms: numpy's own grids and generators), the
metrics against independent computations (the growth fit on an exact exponential, the
error-per-torque slope against 1/K_vc, the hold's coordination error against the series
springs' statics, the created energy against the ledger, the simulated verdict against the
linear analysis away from its boundary), and bad input."""

import math

import numpy as np
import pytest

from vtc_drake.scenarios import get_scenario
from vtc_drake.errors import ConfigError
from vtc_drake.studies.sweep import (
    GROWTH_TOLERANCE,
    METRICS,
    CaseData,
    case_scenario,
    cases,
    contact_holds,
    envelope_growth,
    make_spec,
    parse_grid,
    parse_random,
    register_metric,
    resolve_metrics,
    run_case,
)


@pytest.fixture(scope="module")
def hold():
    return get_scenario("contact-hold")


def test_a_range_is_numpys_linspace_and_a_log_range_its_geomspace(hold):
    a = parse_grid("coupling.K_vc[0]=0.05:0.5:20", hold)
    np.testing.assert_array_equal(a.labels, np.linspace(0.05, 0.5, 20))
    b = parse_grid("walls[0].stiffness=log:1:100:9", hold)
    np.testing.assert_allclose(b.labels, np.geomspace(1, 100, 9), rtol=0, atol=0)
    c = parse_grid("human.damping=[0.0, 0.02, 0.1]", hold)
    assert c.labels == (0.0, 0.02, 0.1)


def test_a_number_on_a_per_joint_list_sets_every_joint(hold):
    a = parse_grid("human.stiffness=0:5:3", hold)
    spec = make_spec(hold, grid=["human.stiffness=0:5:3"])
    s = case_scenario(spec, cases(spec)[2])
    assert s.human.stiffness == [5.0, 5.0]
    assert a.texts[1] == "human.stiffness=[2.5, 2.5]"
    one = make_spec(hold, grid=["human.stiffness[1]=[0.3]"])
    assert case_scenario(one, cases(one)[0]).human.stiffness == [0.1, 0.3]


def test_a_variant_axis_switches_the_coupling_and_keeps_the_swept_gain(hold):
    spec = make_spec(hold, grid=["coupling.K_vc=[0.2]",
                                 "coupling=[!VirtualCoupling {}, !TransparentCoupling {eta: 0.8}]"])
    vc, tc = [case_scenario(spec, c) for c in cases(spec)]
    assert (vc.coupling.kind, tc.coupling.kind) == ("vc", "transparent")
    assert tc.coupling.eta == 0.8 and tc.coupling.K_vc == [0.2, 0.2] == vc.coupling.K_vc
    assert [dict(c.values)["coupling"] for c in cases(spec)] == [
        "VirtualCoupling", "TransparentCoupling"]


def test_the_grid_is_the_product_first_axis_slowest_and_keys_are_unique(hold):
    spec = make_spec(hold, grid=["human.stiffness=1:3:3", "human.damping=[0.01, 0.02]"])
    cs = cases(spec)
    assert spec.num_cases == len(cs) == 6
    got = [(dict(c.values)["human.stiffness"], dict(c.values)["human.damping"]) for c in cs]
    assert got == [(k, b) for k in (1.0, 2.0, 3.0) for b in (0.01, 0.02)]
    assert len({c.key for c in cs}) == 6 and [c.index for c in cs] == list(range(6))


def test_draws_are_numpys_per_sample_streams_the_same_at_every_grid_point(hold):
    spec = make_spec(hold, grid=["human.stiffness=[1.0, 2.0]"],
                     random=["device.arm.masses*=normal(1, 0.1)",
                             "walls[0].damping=uniform(0.01, 0.05)"],
                     samples=4, seed=7)
    cs = cases(spec)
    assert len(cs) == 8
    m0, m1 = hold.device.arm.masses
    for c in cs:
        rng = np.random.default_rng([7, c.sample])  # the documented stream, drawn anew
        f0, f1, d = rng.normal(1, 0.1), rng.normal(1, 0.1), rng.uniform(0.01, 0.05)
        v = dict(c.values)
        assert v["device.arm.masses[0]"] == m0 * f0 and v["device.arm.masses[1]"] == m1 * f1
        assert v["walls[0].damping"] == d
        s = case_scenario(spec, c)
        assert s.device.arm.masses == [m0 * f0, m1 * f1] and s.walls[0].damping == d
    # common random numbers: sample j draws the same at both grid points
    assert cs[1].values[1:] == cs[5].values[1:]


@pytest.mark.parametrize("grid, match", [
    ("coupling.nope=0:1:3", "no field 'nope'"),
    ("human.stiffness=0:1:0", "number of values '0'"),
    ("human.stiffness=0:1:2.5", "number of values '2.5'"),
    ("human.stiffness=0:1", "must be start:stop:num"),
    ("human.stiffness=log:0:1:3", "log range needs start > 0"),
    ("human.stiffness=-1:1:3", "the value \\[-1.0, -1.0\\] is not valid"),
    ("walls[3].stiffness=1:2:2", "index \\[3\\] is out of range"),
    ("human.stiffness=[1, 1]", "appears twice"),
    ("human.stiffness=1:2:1", "one value from 1 to 2"),
])
def test_bad_grid_axes_are_clear_errors(hold, grid, match):
    with pytest.raises(ConfigError, match=match):
        parse_grid(grid, hold)


@pytest.mark.parametrize("draw, match", [
    ("device.arm.nope=normal(1, 0.1)", "no field 'nope'"),
    ("device.arm.masses=normal(1, -0.1)", "std=-0.1 must be > 0"),
    ("device.arm.masses=uniform(2, 1)", "low=2 must be < high=1"),
    ("device.arm.masses=gauss(1, 0.1)", "must be one of normal"),
    ("device.arm.masses=normal(1)", "normal takes 2 finite numbers"),
    ("device.arm.masses=normal(a, 1)", "must be numbers"),
    ("coupling=normal(1, 0.1)", "not a number or a per-joint list"),
])
def test_bad_draws_are_clear_errors(hold, draw, match):
    with pytest.raises(ConfigError, match=match):
        parse_random(draw, hold)


def test_draws_need_samples_and_samples_need_draws(hold):
    with pytest.raises(ConfigError, match="needs --samples"):
        make_spec(hold, random=["walls[0].damping=uniform(0.01, 0.05)"])
    with pytest.raises(ConfigError, match="needs a --random"):
        make_spec(hold, grid=["human.stiffness=[1.0]"], samples=3)
    with pytest.raises(ConfigError, match="not a metric"):
        make_spec(hold, grid=["human.stiffness=[1.0]"], metrics=["speed"])
    with pytest.raises(ConfigError, match="swept twice"):
        make_spec(hold, grid=["human.stiffness=[1.0]", "human.stiffness=[2.0]"])


def test_growth_fit_recovers_an_exact_exponential_envelope():
    T = 1e-3
    t = np.arange(0, 4, T)
    for a in (-2.0, -0.3, 0.0, 0.5):
        v = np.exp(a * t) * np.abs(np.sin(2 * np.pi * 7 * t))
        rate, settled, ratio, sep = envelope_growth(t, v, T)
        assert rate == pytest.approx(a, abs=0.02) and not settled
        assert ratio == pytest.approx(np.exp(a * sep), rel=0.05)  # the thirds' peaks
    rate, settled, _, _ = envelope_growth(t, 1e-3 * np.exp(-20 * t), T)  # down to rounding
    assert settled and rate == pytest.approx(-20, rel=0.02)


def test_a_bursting_oscillation_is_not_stable_though_its_fit_falls():
    """Bursts of 1000 between lulls of 10, the last as large as the first: a least-squares
    line through the log-envelope can fall, but the envelope does not decay."""
    T = 1e-3
    t = np.arange(0, 4.5, T)
    burst = np.where((t % 0.5) < 0.25, 1000.0, 10.0) * np.exp(-0.3 * (t % 0.5))
    burst[-800:] = 1000.0 * np.exp(-0.3 * (t[-800:] - t[-800]))  # one last big burst
    rate, _, ratio, sep = envelope_growth(t, burst * np.abs(np.sin(2 * np.pi * 50 * t)), T)
    assert ratio > np.exp(-GROWTH_TOLERANCE * sep)


def test_a_failed_case_is_a_row_with_its_error(hold):
    spec = make_spec(hold, random=["device.arm.masses[0]=normal(0, 1)"], samples=6, seed=1,
                     duration=0.2)
    ms = resolve_metrics(["stability"])
    rows = [run_case(spec, c, ms) for c in cases(spec)]
    draws = [np.random.default_rng([1, j]).normal(0, 1) for j in range(6)]
    assert [r["status"] for r in rows] == ["ok" if m > 0 else "failed" for m in draws]
    assert {r["status"] for r in rows} == {"ok", "failed"}  # the seed gives both
    bad = next(r for r in rows if r["status"] == "failed")
    assert "masses" in bad["error"] and math.isnan(bad["growth_rate"])


def _series_springs_error(s, set_point: float) -> float:
    """The standard coupling's coordination error at rest in a hold of the impedance hand at
    ``set_point`` past the wall (joint 0): the hand's spring K_h, the coupling's K_vc and the
    wall's k_w in series across the set-point's depth d past the wall carry one torque
    tau = d / (1/K_h + 1/K_vc + 1/k_w), and the coupling's spring stretches by tau / K_vc."""
    w, K_h, K_vc = s.walls[0], s.human.stiffness[0], s.coupling.K_vc[0]
    tau = (set_point - w.position) / (1 / K_h + 1 / K_vc + 1 / w.stiffness)
    return tau / K_vc


def test_the_holds_are_the_constant_inputs_past_the_wall_without_their_transient(hold):
    """contact-task (its YAML): holds at 1.75, 2.75, 2.25 rad over [1.2, 2.7], [3.2, 4.7],
    [5.1, 6.3], each without its first 60 %; the rest at 0 after the release is outside the
    wall. contact-hold: one hold from its last waypoint (1.5 s) to the end of the run."""
    task = get_scenario("contact-task")
    got = contact_holds(task, 10.0)
    want = [(1.2 + 0.6 * 1.5, 2.7), (3.2 + 0.6 * 1.5, 4.7), (5.1 + 0.6 * 1.2, 6.3)]
    assert len(got) == 3 and np.allclose(got, want, rtol=0, atol=1e-12)
    assert np.allclose(contact_holds(hold, 6.0), [(1.5 + 0.6 * 4.5, 6.0)], rtol=0, atol=1e-12)
    assert contact_holds(hold, 1.4) == []  # the run ends before the hold


def test_the_error_metric_declares_the_hold_and_final_errors_not_a_steady_one():
    assert METRICS["error"].columns == ("max_error", "hold_error", "final_error")
    assert not any("steady_error" in m.columns for m in METRICS.values())


def test_hold_error_of_vc_at_the_contact_hold_is_the_series_springs_statics(hold):
    """The 4.5 s hold of contact-hold settles (to ~1e-9 rad): its error is the closed form,
    and so is the error over the run's last tenth, inside the same hold."""
    spec = make_spec(hold, grid=["coupling=[!VirtualCoupling {}]"], metrics=["error"])
    row = run_case(spec, cases(spec)[0], resolve_metrics(spec.metrics))
    assert row["status"] == "ok", row["error"]
    assert hold.coupling.kind == "vc"
    want = _series_springs_error(hold, 2.75)  # 0.8309 rad
    assert row["hold_error"] == pytest.approx(want, rel=1e-6)
    assert row["final_error"] == pytest.approx(want, rel=1e-6)
    assert row["max_error"] >= row["hold_error"]


@pytest.fixture(scope="module")
def contact_rows():
    s = get_scenario("contact-task")
    spec = make_spec(s, grid=["coupling=[!VirtualCoupling {}, !TransparentCoupling {}]"],
                     metrics=["simulation"])
    ms = resolve_metrics(spec.metrics)
    return s, [run_case(spec, c, ms) for c in cases(spec)]


def test_error_per_torque_is_one_over_K_vc_for_vc_and_near_zero_for_transparent(contact_rows):
    s, (vc, tc) = contact_rows
    assert vc["status"] == tc["status"] == "ok"
    assert vc["error_per_torque"] == pytest.approx(1 / s.coupling.K_vc[0], rel=0.03)
    assert abs(tc["error_per_torque"]) < 0.05 * vc["error_per_torque"]


def test_hold_error_is_the_deepest_holds_and_final_error_the_rest_after_the_release(contact_rows):
    """contact-task: the largest hold error is the 2.75 rad hold's, the series springs' statics
    for VC; ~0 for the transparent coupling (the coordination it is made for). The last tenth
    of the run is 2.5 s after the hand's release, out of contact: no longer the hold's error."""
    s, (vc, tc) = contact_rows
    assert s.coupling.kind == "vc"
    assert vc["hold_error"] == pytest.approx(_series_springs_error(s, 2.75), rel=1e-4)
    assert tc["hold_error"] < 0.02 * vc["hold_error"]
    assert vc["final_error"] < 0.05 * vc["hold_error"]


def test_created_energy_is_the_ledgers_and_torque_the_logs(contact_rows):
    from vtc_drake.loop.simulate import simulate
    from vtc_drake.measure.ledger import energy_ledger, log_columns

    s, (vc, _) = contact_rows
    r = simulate(s)
    L = energy_ledger(s, log_columns(r))
    assert vc["created_energy"] == max(0.0, -float(L["dissipated"].min()))
    assert vc["peak_torque"] == float(np.abs(r.tau_device).max())
    assert vc["saturation_time"] == 0.0  # no torque limit in the contact task
    assert vc["max_error"] == float(np.abs(r.q_device - r.q_proxy).max())


def test_a_coupling_damper_too_stiff_for_the_sampled_device_is_unstable_by_both_verdicts(hold):
    """VC with B_vc = 0.1 N m s/rad: the device-side damper, sampled at T, over the light
    distal joint's inertia is far past the explicit damper's limit; the loop chatters near
    the Nyquist rate in bursts of ~1000 rad/s (a sustained oscillation the fitted rate alone
    called decaying), and the linear analysis finds the mode (|z| ≈ 1.18, ~2160 rad/s)."""
    spec = make_spec(hold, grid=["coupling.B_vc=[0.1]"], metrics=["stability", "linear"])
    row = run_case(spec, cases(spec)[0], resolve_metrics(spec.metrics))
    assert row["status"] == "ok", row["error"]
    assert row["bounded"] and row["stable"] is False and row["decay_ratio"] > 0.5
    assert row["linear_stable"] is False and row["spectral_radius"] > 1.1


@pytest.mark.parametrize("K_h, stable", [(0.5, True), (2.5, False), (6.0, True)])
def test_simulated_verdict_agrees_with_the_linear_analysis_away_from_the_boundary(hold, K_h,
                                                                                  stable):
    """The transparent coupling at a contact hold: stable, unstable, stable again as the hand
    stiffens (the linear analysis's intervals); the nonlinear run's verdict is the same."""
    spec = make_spec(hold, grid=[f"human.stiffness=[{K_h}]",
                                 "coupling=[!TransparentCoupling {}]"],
                     metrics=["stability", "linear"])
    row = run_case(spec, cases(spec)[0], resolve_metrics(spec.metrics))
    assert row["status"] == "ok", row["error"]
    assert row["linear_stable"] is stable and row["stable"] is stable
    if stable:
        assert row["growth_rate"] < -GROWTH_TOLERANCE
    else:
        assert row["spectral_radius"] > 1.0 and row["growth_rate"] > 0


def test_a_users_metric_is_registered_and_its_columns_checked(hold):
    def peak_speed(d: CaseData) -> dict:
        return {"peak_speed": float(np.abs(d.result.qd_device).max())}

    m = register_metric("peak_speed_test", peak_speed, columns=["peak_speed"])
    spec = make_spec(hold, grid=["human.stiffness=[1.0]"], metrics=["peak_speed_test"],
                     duration=0.5)
    row = run_case(spec, cases(spec)[0], [m])
    assert row["status"] == "ok" and row["peak_speed"] > 0
    liar = register_metric("liar_test", lambda d: {"other": 1.0}, columns=["peak"])
    row = run_case(spec, cases(spec)[0], [liar])
    assert row["status"] == "failed" and "did not declare" in row["error"]
    with pytest.raises(ConfigError, match="a set's name"):
        register_metric("simulation", peak_speed, columns=["x"])
