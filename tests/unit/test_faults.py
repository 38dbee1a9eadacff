"""Faults a real device has (scenario ``faults:``): the loop survives each, and each does
exactly what it says (the delay's lag, the encoder's step, the noise's spread, the held
torque of a dropped tick); Lee's variable-rate condition against its closed form."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from vtc_drake.config import apply_overrides
from vtc_drake.scenarios import contact_task
from vtc_drake.loop.simulate import simulate


def _run(sets, duration=2.0, backend="fast", kind="vc"):
    return simulate(apply_overrides(contact_task(kind), sets), duration=duration,
                    backend=backend)


@functools.lru_cache(maxsize=None)
def _ideal(kind):
    return _run([], kind=kind)


@pytest.mark.parametrize("sets", [
    ["faults.encoder_counts=2048"],
    ["faults.velocity_noise=0.05"],
    ["faults.torque_delay=1"],
    ["faults.torque_delay=3"],
    ["faults.dropped_ticks=0.05"],
    ["faults.period_jitter=0.1"],
    ["faults.encoder_counts=4096", "faults.velocity_noise=0.02", "faults.torque_delay=1",
     "faults.dropped_ticks=0.02"],
    ["faults.encoder_counts=4096", "faults.velocity_noise=0.02", "faults.period_jitter=0.1",
     "faults.dropped_ticks=0.02"],
], ids=["encoder", "noise", "delay-1", "delay-3", "dropped", "jitter", "all-constant-rate",
        "all-variable-rate"])
@pytest.mark.parametrize("kind", ["vc", "transparent"])
def test_the_contact_task_survives_each_fault_bounded_and_finite(sets, kind):
    r = _run(sets, kind=kind)
    ideal = _ideal(kind)
    assert r.status == "complete" and np.isfinite(r.table()).all()
    # bounded: the faulty run stays near the ideal one (the hand drives both the same way;
    # compared at the same times: a variable rate's rows are at its own ticks)
    q = np.column_stack([np.interp(ideal.t, r.t, r.q_device[:, i]) for i in range(r.n)])
    assert np.abs(q - ideal.q_device).max() < 0.2
    assert np.abs(r.error).max() < 2 * np.abs(ideal.error).max() + 0.05


@pytest.mark.parametrize("d", [1, 2, 3])
def test_a_torque_delay_of_d_ticks_applies_the_command_d_ticks_late(d):
    r = _run([f"faults.torque_delay={d}"], duration=1.0)
    applied, cmd = r.tau_device, r.tau_device_cmd  # no saturation in this task
    assert np.array_equal(applied[d:], cmd[:-d])
    assert not applied[:d].any()  # nothing before the first command arrives


def test_the_encoder_rounds_to_its_counts_and_noise_has_its_spread():
    from vtc_drake.config import DeviceFaults
    from vtc_drake.plan import fault_draws
    from vtc_drake.systems.device_faults import DeviceSensors

    f = DeviceFaults(encoder_counts=1000, velocity_noise=0.1, seed=3)
    noise, _ = fault_draws(f, 2, 20000)
    sensors = DeviceSensors(2, 1e-3, f.encoder_counts, noise)
    step = 2 * math.pi / 1000
    rng = np.random.default_rng(0)
    for k in range(50):
        x = rng.uniform(-3, 3, 4)
        y = sensors.measure(k * 1e-3, x)
        assert np.allclose(y[:2] / step, np.round(y[:2] / step), atol=1e-9)
        assert np.all(np.abs(y[:2] - x[:2]) <= step / 2 + 1e-12)
        assert np.array_equal(y[2:], x[2:] + noise[k])
    assert abs(noise.std() - 0.1) < 0.003 and abs(noise.mean()) < 0.003


def test_a_dropped_tick_holds_the_torque_and_the_proxy():
    from vtc_drake.plan import fault_draws

    s = apply_overrides(contact_task("vc"), ["faults.dropped_ticks=0.1", "faults.seed=7"])
    r = simulate(s, duration=2.0)
    _, dropped = fault_draws(s.faults, 2, s.num_ticks + 2)
    ks = np.flatnonzero(dropped[: len(r.t)])
    ks = ks[ks > 0]
    assert 0.07 < len(ks) / len(r.t) < 0.13
    # tick k did not run: the command over [t_k, t_k+1) is the one of tick k−1, the proxy
    # did not move
    assert np.array_equal(r.tau_device_cmd[ks], r.tau_device_cmd[ks - 1])
    ks = ks[ks + 1 < len(r.t)]
    assert np.array_equal(r.q_proxy[ks + 1], r.q_proxy[ks])


def test_dropped_ticks_need_the_fused_servo():
    from vtc_drake.errors import ConfigError

    with pytest.raises(ConfigError, match="faults.dropped_ticks"):
        _run(["faults.dropped_ticks=0.1"], backend="python")


def _smallest_positive_root(a, b, c):
    """Of a j² + b j + c = 0 (a > 0, c ≥ 0): where a j² + b j + c first turns negative."""
    disc = b * b - 4 * a * c
    if disc < 0:
        return math.inf
    roots = sorted([(-b - math.sqrt(disc)) / (2 * a), (-b + math.sqrt(disc)) / (2 * a)])
    pos = [r for r in roots if r > 0]
    return pos[0] if pos else math.inf


@pytest.mark.parametrize("gains", [
    dict(b_d=[0.0025, 0.002], B=[0.001, 0.0008], K=[0.14, 0.12], b_v=[0.0015, 0.0013]),
    dict(b_d=[0.01], B=[0.002], K=[1.0], b_v=[0.004]),
    dict(b_d=[0.005, 0.003], B=[0.0], K=[2.0, 1.0], b_v=[0.002, 0.001]),
])
def test_lees_variable_rate_bound_is_the_closed_form(gains):
    """eq (2) at T_k = T(1+j) after T_k−1 = T(1−j), multiplied out: the device side is
    K T j² − b_d j + (b_d − 2B − K T) ≥ 0 and the proxy side K T j² − 2(B + b_v) j +
    (2 b_v − K T) ≥ 0; the bound is their first positive root."""
    from analysis.lti.passivity import max_rate_jitter

    T = 1e-3
    n = len(gains["b_d"])
    B, K = (np.broadcast_to(gains[k], (n,)) for k in ("B", "K"))
    j_closed = 1.0
    for b, Bi, Ki, bv in zip(gains["b_d"], B, K, np.broadcast_to(gains["b_v"], (n,))):
        a = Ki * T
        j_closed = min(j_closed, _smallest_positive_root(a, -b, b - 2 * Bi - Ki * T),
                       _smallest_positive_root(a, -2 * (Bi + bv), 2 * bv - Ki * T))
    j = max_rate_jitter(gains["b_d"], B, K, gains["b_v"], T)
    assert j == pytest.approx(j_closed, abs=1e-9)


@pytest.mark.parametrize("kind", ["vc", "transparent"])
def test_the_scheduled_loop_at_constant_tick_times_is_the_periodic_loop(kind):
    """A variable rate runs the servo by forced events at given tick times (guard.
    advance_scheduled); at the constant times it is the periodic diagram, to rounding."""
    s = contact_task(kind)
    r0 = simulate(s, duration=2.0)
    r1 = simulate(s, duration=2.0, tick_times=np.arange(len(r0.t) + 1) * s.period)
    assert np.array_equal(r0.t, r1.t)
    for f in ("q_device", "qd_device", "q_proxy", "v_proxy", "tau_device", "f_human_est",
              "f_env"):
        assert np.abs(getattr(r0, f) - getattr(r1, f)).max() < 1e-9, f


def test_a_variable_rate_is_eq_1_with_the_periods_it_had():
    """From the log alone: the proxy stepped T_k (v2,k = (q2,k+1 − q2,k)/T_k) and the device
    torque is eq (1) with the device velocity over T_{k−1}:
    τ1,k = −B_vc((q1,k − q1,k−1)/T_{k−1} − v2,k−1) − K_vc(q1,k − q̄2,k)."""
    s = apply_overrides(contact_task("vc"), ["faults.period_jitter=0.3", "faults.seed=5",
                                             "walls=[]"])
    r = simulate(s, duration=2.0)
    T = np.diff(r.t)
    assert T.min() < 0.75e-3 and T.max() > 1.25e-3  # the rate really varied
    assert np.allclose(r.v_proxy[:-1], np.diff(r.q_proxy, axis=0) / T[:, None], rtol=1e-9,
                       atol=1e-12)
    B, K = np.diag(s.coupling.B_vc), np.diag(s.coupling.K_vc)
    q1, q2, v2 = r.q_device, r.q_proxy, r.v_proxy
    k = np.arange(1, len(r.t) - 1)
    y_dot = (q1[k] - q1[k - 1]) / T[k - 1][:, None]
    qbar = 0.5 * (q2[k + 1] + q2[k])
    tau = -(y_dot - v2[k - 1]) @ B - (q1[k] - qbar) @ K
    assert np.allclose(r.tau_device_cmd[k], tau, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("jitter", [0.1, 0.14])
def test_vc_meeting_lees_condition_never_creates_energy_at_a_variable_rate(jitter):
    """The paper's gains meet eq (2) for every rate within ±14.1% (max_rate_jitter); at a
    jitter inside it, the energy ledger of tests/unit/test_vc_passivity.py (a random passive
    human, three walls) never shows energy created. (Lee's condition is sufficient: runs
    beyond it, even with no margin at all at the constant rate, did not create energy
    either with this human.)"""
    import test_vc_passivity as ledger

    from analysis.lti.passivity import max_rate_jitter

    gains = dict(damping=[0.0025, 0.002], b_v=[0.0015, 0.0013], B_vc=[0.001, 0.0008],
                 K_vc=[0.14, 0.12])
    assert jitter < max_rate_jitter(gains["damping"], gains["B_vc"], gains["K_vc"],
                                    gains["b_v"], 1e-3)

    from vtc_drake.config import DeviceFaults

    r, dissipated, stored = ledger.random_human_run(
        1, duration=6.0, faults=DeviceFaults(period_jitter=jitter), **gains)
    assert np.diff(r.t).max() > 1e-3 * (1 + 0.9 * jitter)
    assert r.contact.mean() > 0.02
    assert dissipated.min() > -1e-6 * stored.max()
