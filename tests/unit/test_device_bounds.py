"""Closed-form device conditions (analysis.lti.device_bounds) against the exact route: each
closed form equals the exact sampled-data computation where it is exact (to 1e-6 relative) and
is on its stated side (necessary below, sufficient above) on 20 random gain sets.

The exact routes: Colgate's condition by analysis.lti.passivity.min_device_damping (sweep plus
a KYP storage), the fractional-delay hold by the lifted frequency test, stability by the
spectral radius of the exact sampled-data loop, the quantised wall by a negative-cycle search
and by integrating the energy of a prescribed motion.
"""

import control as ct
import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from numpy.testing import assert_allclose
from scipy.optimize import brentq

from analysis.lti.device_bounds import (
    abbott_okamura_bound,
    colgate_bound,
    colgate_cos_polynomials,
    damping_function,
    delay_bound,
    delay_bounds,
    device_loop,
    estimator_tf,
    exact_damping_bound,
    filter_damping_factors,
    filter_peak_gain,
    filtered_bound,
    filtered_bound_sufficient,
    lifted_damping,
    lowpass_tf,
    port_damping,
    quantised_wall_k_max_on_grid,
    quantised_wall_min_cycle,
    stability_limit_low_frequency,
    stable_intervals,
    stable_stiffness_intervals,
    wall_tf,
)
from analysis.lti.lmi import freqresp
from analysis.lti.passivity import colgate_function

REL = 1e-6


def _random_sets(seed: int, n: int = 20):
    """``n`` random wall gain sets: T, K, B (either sign), a filter, whole and fractional delay."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        T = float(rng.choice([5e-4, 1e-3, 2e-3]))
        K = float(10 ** rng.uniform(0, 4))
        B = float(rng.choice([-1, 1]) * rng.uniform(0, 3) * K * T)
        order = int(rng.integers(0, 3))
        out.append(dict(
            T=T, K=K, B=B, order=order,
            cutoff_hz=float(10 ** rng.uniform(1, np.log10(0.4 / T))) if order else None,
            method=str(rng.choice(["tustin", "matched"])),
            d=int(rng.integers(0, 4)), frac=float(rng.choice([0.0, rng.uniform(0, 1)])),
        ))
    return out


def _wall(s, d=None):
    return wall_tf(s["K"], s["B"], s["T"], order=s["order"], cutoff_hz=s["cutoff_hz"],
                   d=s["d"] if d is None else d, method=s["method"])


# ---------------------------------------------------------------------------- the estimator
@pytest.mark.parametrize("order", [1, 2])
def test_tustin_lowpass_is_the_projects_butterworth(order):
    T, fc = 1e-3, 80.0
    F = lowpass_tf(order, fc, T)
    b, a = scipy.signal.butter(order, fc, fs=1 / T)
    assert_allclose(np.asarray(F.num[0][0]), b, rtol=1e-12)
    assert_allclose(np.asarray(F.den[0][0]), a, rtol=1e-12)
    g = freqresp(F, np.array([0.0, 2 * np.pi * fc * T, np.pi]))[:, 0, 0]
    assert_allclose(abs(g[0]), 1.0, rtol=1e-12)  # unit DC gain
    assert_allclose(abs(g[1]), 1 / np.sqrt(2), rtol=1e-12)  # prewarped cut-off
    assert abs(g[2]) < 1e-12  # zeros at z = -1
    try:  # the project's estimator module, when it is there
        from analysis.lti.estimators import lowpass
    except ImportError:
        return
    be, ae = lowpass(order, fc, T)
    assert_allclose(np.asarray(F.num[0][0]), be, rtol=1e-12)
    assert_allclose(np.asarray(F.den[0][0]), ae, rtol=1e-12)


def test_matched_first_order_is_the_exponential_average():
    T, fc = 1e-3, 30.0
    a = np.exp(-2 * np.pi * fc * T)
    F = lowpass_tf(1, fc, T, method="matched")
    v = np.random.default_rng(0).normal(size=50)
    _, y = ct.forced_response(F, U=v)
    ref = np.zeros_like(v)
    for k in range(v.size):
        ref[k] = a * (ref[k - 1] if k else 0.0) + (1 - a) * v[k]
    assert_allclose(y, ref, rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("order, method", [(0, "tustin"), (1, "tustin"), (2, "matched")])
def test_estimator_is_the_backward_difference_through_the_filter(order, method):
    T, fc = 1e-3, 60.0
    E = estimator_tf(order, fc, T, method=method)
    F = lowpass_tf(order, fc, T, method=method)
    th = np.linspace(1e-3, np.pi, 200)
    ref = (1 - np.exp(-1j * th)) / T * freqresp(F, th)[:, 0, 0]
    assert_allclose(freqresp(E, th)[:, 0, 0], ref, rtol=1e-10)
    x = np.arange(200) * 0.01  # a ramp of slope 0.01/T reads 0.01/T once the filter settles
    _, y = ct.forced_response(E, U=x)
    assert_allclose(y[-1], 0.01 / T, rtol=1e-6)


# ---------------------------------------------------------------------------- Colgate
def test_colgate_bound_equals_the_exact_route():
    for s in _random_sets(1):
        H = wall_tf(s["K"], s["B"], s["T"])
        route = port_damping(H)
        closed = colgate_bound(s["K"], s["B"], s["T"])
        assert_allclose(closed, route.b_min, rtol=REL)
        assert closed <= route.b_upper * (1 + 1e-12)  # the KYP storage's damping
        assert_allclose(exact_damping_bound(H).b_min, closed, rtol=1e-12)


def test_colgate_functions_of_the_filtered_and_the_delayed_wall_are_the_derived_ones():
    """c(theta) = K T/2 - B Re{e^{-j theta} F} (filter) and
    (K T/2) sin((d + 1/2) theta)/sin(theta/2) - B cos((d + 1) theta) (whole delay)."""
    T, K, B, fc = 1e-3, 300.0, 0.04, 70.0
    th = np.linspace(1e-3, np.pi, 400)
    for method in ("tustin", "matched"):
        F = lowpass_tf(2, fc, T, method=method)
        H = wall_tf(K, B, T, order=2, cutoff_hz=fc, method=method)
        ref = K * T / 2 - B * np.real(np.exp(-1j * th) * freqresp(F, th)[:, 0, 0])
        assert_allclose(colgate_function(H, th / T), ref, rtol=1e-9)
    for d in range(4):
        H = wall_tf(K, B, T, d=d)
        ref = K * T / 2 * np.sin((d + 0.5) * th) / np.sin(th / 2) - B * np.cos((d + 1) * th)
        assert_allclose(colgate_function(H, th / T), ref, rtol=1e-9, atol=1e-12)
    # the Chebyshev form in x = cos theta is the same function
    Cq, D, _ = colgate_cos_polynomials(wall_tf(K, B, T, order=1, cutoff_hz=fc, d=2))
    c = np.polynomial.chebyshev.chebval(np.cos(th), Cq) / np.polynomial.chebyshev.chebval(
        np.cos(th), D)
    assert_allclose(c, colgate_function(wall_tf(K, B, T, order=1, cutoff_hz=fc, d=2), th / T),
                    rtol=1e-9)


# ---------------------------------------------------------------------------- filter
def test_filter_factor_closed_forms():
    T = 1e-3
    for fc in (5.0, 40.0, 200.0):
        rm, rp = filter_damping_factors(lowpass_tf(1, fc, T, method="matched"))
        assert_allclose(rm, np.tanh(np.pi * fc * T), rtol=1e-12)
        assert_allclose(rp, 1.0, rtol=1e-12)
        # Tustin, order 1: the minimum at cos theta* = ((1 + a^2) - (1 + a) sqrt(1 - a))/(2a)
        F = lowpass_tf(1, fc, T)
        W = np.tan(np.pi * fc * T)
        a = (1 - W) / (1 + W)
        x = ((1 + a * a) - (1 + a) * np.sqrt(1 - a)) / (2 * a)
        g = np.real(np.exp(-1j * np.arccos(x)) * freqresp(F, np.array([np.arccos(x)]))[0, 0, 0])
        assert_allclose(filter_damping_factors(F)[0], -g, rtol=1e-10)


def test_filtered_bound_equals_the_exact_route():
    for s in _random_sets(2):
        if not s["order"]:
            s = dict(s, order=1, cutoff_hz=50.0)
        H = _wall(s, d=0)
        closed = filtered_bound(s["K"], s["B"], s["T"], s["order"], s["cutoff_hz"],
                                method=s["method"])
        route = port_damping(H)
        assert_allclose(closed, route.b_min, rtol=REL)
        assert closed <= route.b_upper * (1 + 1e-12)


def test_filtered_sufficient_bound_is_conservative():
    for s in _random_sets(3):
        if not s["order"]:
            s = dict(s, order=2, cutoff_hz=80.0)
        args = (s["K"], s["B"], s["T"], s["order"], s["cutoff_hz"])
        exact = filtered_bound(*args, method=s["method"])
        suf = filtered_bound_sufficient(*args, method=s["method"])
        assert suf >= exact * (1 - 1e-12)
        gain = filter_peak_gain(lowpass_tf(s["order"], s["cutoff_hz"], s["T"],
                                           method=s["method"]))
        if s["method"] == "tustin" or s["order"] == 1:  # |F| <= 1: Colgate's own bound
            assert_allclose(gain, 1.0, rtol=1e-12)
            assert_allclose(suf, colgate_bound(s["K"], s["B"], s["T"]), rtol=1e-12)
        else:  # the matched Butterworth overshoots a little
            assert 1.0 <= gain < 1.01


def test_matched_second_order_overshoots():
    """Its peak gain is above 1 (so K T/2 + |B| is not a bound for it); the Tustin one's is 1."""
    T = 1e-3
    assert filter_peak_gain(lowpass_tf(2, 150.0, T, method="matched")) > 1.002
    assert_allclose(filter_peak_gain(lowpass_tf(2, 150.0, T)), 1.0, rtol=1e-12)


# ---------------------------------------------------------------------------- delay
def test_whole_delay_bound_equals_the_exact_route():
    for s in _random_sets(4):
        closed = delay_bound(s["K"], s["B"], s["T"], s["d"], order=s["order"],
                             cutoff_hz=s["cutoff_hz"], method=s["method"])
        route = port_damping(_wall(s))
        assert_allclose(closed, route.b_min, rtol=REL)
        assert closed <= route.b_upper * (1 + 1e-12)


@pytest.mark.parametrize("n_sub", [2, 8])
def test_fractional_delay_bound_equals_the_lifted_route(n_sub):
    """The closed form minimises the period's energy over the human's position at the switch;
    the lifted route cuts the period into n_sub sub-steps and takes the Hermitian form's
    largest eigenvalue: the same number (the switch is inserted when it is off the grid)."""
    for s in _random_sets(5):
        frac = s["frac"] or 0.375
        closed = delay_bound(s["K"], s["B"], s["T"], s["d"], frac, order=s["order"],
                             cutoff_hz=s["cutoff_hz"], method=s["method"])
        b, _ = lifted_damping(_wall(s), frac, n_sub)
        assert_allclose(closed, b, rtol=REL)


def test_fractional_delay_is_continuous_at_both_ends():
    K, B, T = 800.0, 0.03, 1e-3
    H1, H2 = wall_tf(K, B, T, d=1), wall_tf(K, B, T, d=2)
    assert_allclose(delay_bound(K, B, T, 1, 1e-9), exact_damping_bound(H1).b_min, rtol=1e-6)
    assert_allclose(delay_bound(K, B, T, 1, 1 - 1e-9), exact_damping_bound(H2).b_min, rtol=1e-6)
    assert_allclose(lifted_damping(H1, 0.0, 4)[0], port_damping(H1).b_min, rtol=REL)


def test_delay_bounds_are_on_their_stated_sides():
    for s in _random_sets(6):
        r = delay_bounds(s["K"], s["B"], s["T"], s["d"], s["frac"], order=s["order"],
                         cutoff_hz=s["cutoff_hz"], method=s["method"])
        assert r.low_frequency <= r.exact * (1 + 1e-12)
        assert r.nyquist <= r.exact * (1 + 1e-12)
        assert r.exact <= r.sufficient * (1 + 1e-12)
        # the ends are values of the exact function
        H = _wall(s)
        assert_allclose(r.low_frequency, damping_function(H, s["frac"], [0.0])[0], rtol=1e-9)
        assert_allclose(r.nyquist, damping_function(H, s["frac"], [np.pi / s["T"]])[0],
                        rtol=1e-9, atol=1e-12 * s["K"] * s["T"])


def test_delay_bounds_are_exact_where_the_derivation_says():
    for s in _random_sets(7):
        # a pure spring: the low-frequency condition is exact, any d and frac
        r = delay_bounds(s["K"], 0.0, s["T"], s["d"], s["frac"])
        assert_allclose(r.low_frequency, r.exact, rtol=REL)
        assert_allclose(r.exact, port_damping(wall_tf(s["K"], 0.0, s["T"], d=s["d"]),
                                              s["frac"]).b_min, rtol=REL)
        # frac = 0, B <= 0, |F| <= 1: necessary = exact = sufficient = K T (d + 1/2) + |B|
        kw = dict(order=s["order"], cutoff_hz=s["cutoff_hz"], method=s["method"])
        r = delay_bounds(s["K"], -abs(s["B"]), s["T"], s["d"], 0.0, **kw)
        ref = s["K"] * s["T"] * (s["d"] + 0.5) + abs(s["B"])
        gain = filter_peak_gain(lowpass_tf(s["order"], s["cutoff_hz"], s["T"],
                                           method=s["method"]))
        assert_allclose(r.sufficient, ref + abs(s["B"]) * (gain - 1), rtol=1e-12)
        assert_allclose(r.necessary, ref, rtol=1e-12)
        if gain <= 1 + 1e-12:
            assert_allclose([r.exact, r.sufficient], [ref] * 2, rtol=REL)


# ---------------------------------------------------------------------------- the loop model
def test_split_hold_is_the_sub_stepped_flow():
    """device_loop's Gamma_0, Gamma_1 against N sub-steps of the continuous flow with the
    torque switching from u_{k-1} to u_k at frac T = 3T/8."""
    m, b, T, K, Kh, Bh, N, p = 0.02, 0.01, 1e-3, 500.0, 20.0, 0.003, 8, 3
    sys = device_loop(m, b, T, ct.tf([K], [1.0], T), frac=p / N, Kh=Kh, Bh=Bh)
    Ac = np.array([[0.0, 1.0], [-Kh / m, -(b + Bh) / m]])
    M = np.zeros((3, 3))
    M[:2, :2], M[1, 2] = Ac, 1.0 / m
    E = scipy.linalg.expm(M * T / N)
    for x0 in np.random.default_rng(8).normal(size=(5, 3)):
        xi, u_prev = x0[:2].copy(), x0[2]
        u = K * xi[0]
        for i in range(N):
            xi = E[:2, :2] @ xi - E[:2, 2] * (u_prev if i < p else u)
        got = sys.A @ x0
        assert_allclose(got[:2], xi, rtol=1e-10, atol=1e-14)
        assert_allclose(got[2], u, rtol=1e-12)


def test_stable_intervals_reports_every_interval():
    """A synthetic radius with three stable intervals, the last a narrow pocket (width 0.05)
    that a grid of spacing 0.3 steps over: found from the grid's local minimum of rho - 1."""
    c = 16.0 - 4.5 * np.pi

    def rho(k):
        return 1.0 + (0.5 * np.sin(k) if k < 4.5 * np.pi else 0.5 * ((k - 16.0) / c) ** 2 - 1e-4)

    si = stable_intervals(rho, 0.5, 18.0, n_grid=60, log=False)
    w = c * np.sqrt(2e-4)
    ref = [(np.pi, 2 * np.pi), (3 * np.pi, 4 * np.pi), (16.0 - w, 16.0 + w)]
    assert len(si.intervals) == 3
    for got, want in zip(si.intervals, ref):
        assert_allclose(got, want, rtol=1e-10)
    # and a narrow unstable spike inside a stable interval splits it
    spike = lambda k: 0.7 + 0.3001 * np.exp(-(((k - 5.0) / 0.05) ** 2))  # noqa: E731
    si = stable_intervals(spike, 0.5, 10.0, n_grid=60, log=False)
    w = 0.05 * np.sqrt(np.log(0.3001 / 0.3))
    assert len(si.intervals) == 2
    assert_allclose(si.intervals, [(0.5, 5.0 - w), (5.0 + w, 10.0)], rtol=1e-9)


def test_negative_hand_stiffness_sets_the_lower_end_exactly():
    si = stable_stiffness_intervals(0.01, 0.01, 1e-3, 0.002, d=1, frac=0.3, Kh=-2.0, Bh=0.001,
                                    K_range=(0.1, 100.0), n_grid=80)
    assert len(si.intervals) == 1
    assert_allclose(si.intervals[0][0], 2.0, rtol=1e-9)  # K + K_h > 0


@pytest.mark.parametrize("d, frac, order, Kh, Bh", [
    (0, 0.0, 0, 0.0, 0.0), (1, 0.5, 0, 5.0, 0.0), (2, 0.3, 2, 0.0, 0.004), (0, 0.7, 1, 50.0, 0.002),
])
def test_low_frequency_stability_limit_is_the_exact_limit(d, frac, order, Kh, Bh):
    """K_max(m) -> (b + B_h + B)/(T (d + frac + 1/2)) as eps = b T/m -> 0, the gap ~ eps."""
    b, B, T = 0.01, 0.002, 1e-3
    K_lf = stability_limit_low_frequency(b, B, T, d, frac, Bh)
    gaps = []
    for eps in (1e-5, 1e-6, 1e-7):
        si = stable_stiffness_intervals(b * T / eps, b, T, B, d=d, frac=frac, order=order,
                                        cutoff_hz=100.0, Kh=Kh, Bh=Bh,
                                        K_range=(1e-3 * K_lf, 3 * K_lf), n_grid=40)
        assert len(si.intervals) == 1
        gaps.append(si.intervals[0][1] / K_lf - 1)
    assert abs(gaps[-1]) < REL
    assert 5 < gaps[0] / gaps[1] < 20  # first order in eps (eps = 1e-7 is near rounding)


def test_passive_stiffness_is_stable_with_every_hand():
    """Passivity is sufficient for stability: the largest K with b >= b_min(K) (the exact
    closed form) lies inside a stable interval of the exact loop, for random hands."""
    rng = np.random.default_rng(9)
    for s in _random_sets(10):
        b = float(10 ** rng.uniform(-3, -1))
        B = float(rng.uniform(0, 0.5) * b)  # b_min(K = 0) < b: some K > 0 is passive
        kw = dict(order=s["order"], cutoff_hz=s["cutoff_hz"], method=s["method"])
        # the passive set {K: b_min(K) <= b} is an interval [0, K_p] (b_min is convex in K)
        Kp = brentq(lambda K: delay_bound(K, B, s["T"], s["d"], s["frac"], **kw) - b, 0.0,
                    2 * b / s["T"], xtol=1e-12 * b / s["T"])
        assert Kp > 0 and delay_bound(Kp * (1 - 1e-9), B, s["T"], s["d"], s["frac"], **kw) <= b
        m = float(10 ** rng.uniform(-3, -1))
        Kh, Bh = float(10 ** rng.uniform(-1, 2)), float(10 ** rng.uniform(-4, -2))
        si = stable_stiffness_intervals(m, b, s["T"], B, d=s["d"], frac=s["frac"], Kh=Kh,
                                        Bh=Bh, K_range=(1e-3 * Kp, 4 * Kp), n_grid=40, **kw)
        assert any(a <= 1e-3 * Kp and Kp * (1 - 1e-9) < c for a, c in si.intervals), si


# ---------------------------------------------------------------------------- quantised wall
def _cycle_energy(K, b, T, coulomb, delta, xs, n_sub=1000):
    """Energy absorbed by the device and the wall over the closed sampled motion ``xs`` (the
    hand's work less the kinetic energy, which returns to its value over a closed periodic
    motion), integrated on ``n_sub`` sub-steps a period: each sample step at constant velocity,
    the wall's torque the quantised position of the last sample, held."""
    e = 0.0
    h = T / n_sub
    for x0, x1 in zip(xs[:-1], xs[1:]):
        tau = K * delta * np.floor(x0 / delta)
        s = x0 + (x1 - x0) * np.linspace(0.0, 1.0, n_sub + 1)
        ds = np.diff(s)
        e += float(np.sum(b * ds * ds / h + coulomb * np.abs(ds) + tau * ds))
    return e


def test_abbott_okamura_binding_term():
    r = abbott_okamura_bound(0.01, 1e-3, 1e-3, 2 * np.pi / 4096)
    assert r.binding == "coulomb" and r.K_max == r.K_coulomb == 2e-3 / (2 * np.pi / 4096)
    r = abbott_okamura_bound(0.001, 1e-3, 0.02, 2 * np.pi / 4096)
    assert r.binding == "viscous" and r.K_max == r.K_viscous == 2.0
    assert abbott_okamura_bound(0.01, 1e-3, 0.0, 1e-3).K_max == 0.0  # no friction: none
    assert abbott_okamura_bound(0.01, 1e-3, 0.0, 0.0).K_max == 20.0  # no quantisation: Colgate


def test_abbott_okamura_storage_holds_at_the_bound():
    """Sufficiency: with V = (K/2)(x - Delta/2)^2 every sample step absorbs at least
    V(y) - V(x), at K = K_max, for random steps and both binding terms."""
    rng = np.random.default_rng(11)
    delta, T = 1e-3, 1e-3
    for b, fc in [(0.01, 1e-3), (0.001, 0.05), (0.004, 0.004)]:
        K = abbott_okamura_bound(b, T, fc, delta).K_max
        x = rng.uniform(-5, 5, 20000) * delta
        y = x + rng.normal(size=x.size) * delta * rng.choice([0.01, 1, 20], x.size)
        s = fc * abs(y - x) + b * (y - x) ** 2 / T + K * delta * np.floor(x / delta) * (y - x)
        V = lambda z: 0.5 * K * (z - 0.5 * delta) ** 2  # noqa: E731
        assert np.all(s - (V(y) - V(x)) >= -1e-12 * (K * delta * delta + fc * delta))


def test_abbott_okamura_is_tight_for_each_term():
    """Necessity, to 1e-6: at K_max (1 + 1e-6) a two-sample motion generates energy, across
    one quantisation boundary when Coulomb binds, a jump of many cells when viscous binds."""
    delta, T, eta = 1e-3, 1e-3, 1e-6
    # Coulomb binds: oscillate by u across the boundary at x = delta
    b, fc = 0.01, 1e-3
    K = abbott_okamura_bound(b, T, fc, delta).K_max * (1 + eta)
    u = 0.5 * (K * delta - 2 * fc) * T / (2 * b)  # half the largest generating amplitude
    xs = [delta - u / 2, delta + u / 2, delta - u / 2]
    assert _cycle_energy(K, b, T, fc, delta, xs) < 0
    assert _cycle_energy(K / (1 + eta) * (1 - eta), b, T, fc, delta, xs) > 0
    # viscous binds: a jump of m cells and back, m > 2 alpha (1 + eta)/eta
    b, fc = 0.001, 0.05
    K = abbott_okamura_bound(b, T, fc, delta).K_max * (1 + eta)
    m = int(np.ceil(2 * fc * T / (b * delta * eta)))  # generating needs m > f_c T/(b Delta eta)
    xs = [delta * (1 - 1e-3), delta * (1 - 1e-3) + m * delta, delta * (1 - 1e-3)]
    assert _cycle_energy(K, b, T, fc, delta, xs, n_sub=10) < 0
    assert _cycle_energy(K / (1 + eta) * (1 - eta), b, T, fc, delta, xs, n_sub=10) > 0


def test_abbott_okamura_grid_route_converges_to_the_bound():
    """The negative-cycle search over motions sampled on a grid of delta/M: Coulomb binding,
    its K_max is the bound plus the smallest crossing's viscous cost, 2 b/(T M), exactly
    (so two grids extrapolate to the bound); on 20 random sets the bound is passive on the
    grid (sufficiency) and 1 % above it is not."""
    delta, T, b, fc = 1e-3, 1e-3, 0.01, 1e-3
    Kmax = abbott_okamura_bound(b, T, fc, delta).K_max
    k = {M: quantised_wall_k_max_on_grid(b, T, fc, delta, n_per_cell=M, n_cells=3, rtol=1e-10)
         for M in (10, 20)}
    for M, v in k.items():
        assert_allclose(v, Kmax + 2 * b / (T * M), rtol=1e-8)
    assert_allclose(2 * k[20] - k[10], Kmax, rtol=REL)
    rng = np.random.default_rng(12)
    M = 8
    for _ in range(20):
        b, fc = float(10 ** rng.uniform(-4, -2)), float(10 ** rng.uniform(-4, -2))
        r = abbott_okamura_bound(b, T, fc, delta)
        scale = fc * delta + b * delta**2 / T + r.K_max * delta**2
        assert quantised_wall_min_cycle(r.K_max, b, T, fc, delta, n_per_cell=M,
                                        n_cells=3) >= -1e-12 * scale
        if r.binding == "coulomb":  # past the grid's own offset 2 b/(T M) a cycle generates
            K = 1.01 * (r.K_max + 2 * b / (T * M))
            assert quantised_wall_min_cycle(K, b, T, fc, delta, n_per_cell=M, n_cells=3) < 0
