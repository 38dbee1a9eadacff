"""Tests of analysis.lti.stability: known answers and LMI-vs-sweep cross-checks."""

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose

from analysis.lti.stability import (
    common_lyapunov,
    disk_margin,
    hinf_norm_lmi,
    hinf_norm_sweep,
    loop_margins,
    lyapunov_certificate,
    spectral_radius,
)

T = 1e-3


def _random_stable(seed: int, n: int = 4, m: int = 2, p: int = 2, rho: float = 0.95):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= rho / np.max(np.abs(np.linalg.eigvals(A)))
    return ct.ss(
        A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m)), T
    )


@pytest.mark.parametrize(
    "A, rho",
    [
        (np.array([[0.5, 1.0], [0.0, -0.8]]), 0.8),
        (np.array([[0.0, -0.9], [0.9, 0.0]]), 0.9),  # rotation-like, |lambda| = 0.9
        (np.diag([1.2, 0.1]), 1.2),
    ],
)
def test_spectral_radius_known_matrices(A, rho):
    assert_allclose(spectral_radius(A), rho, rtol=1e-12)
    assert_allclose(
        spectral_radius(ct.ss(A, np.ones((2, 1)), np.ones((1, 2)), 0, T)), rho, rtol=1e-12
    )


def test_stable_system_is_certified_and_certificate_verifies():
    A = np.array([[0.9, 1.0], [0.0, 0.5]])
    r = lyapunov_certificate(A)
    assert r.status == "optimal" and r.verified and r.margin > 0
    P = r.certificate["P"]
    assert np.linalg.eigvalsh(P)[0] > 0
    assert np.linalg.eigvalsh(A.T @ P @ A - P)[-1] < 0


def test_unstable_system_is_reported_infeasible_not_a_pass():
    r = lyapunov_certificate(np.array([[1.01, 1.0], [0.0, 0.5]]))
    assert r.status == "infeasible" and not r.verified and not r.ok


def test_decay_rate_certificate_brackets_the_spectral_radius():
    A = np.array([[0.9, 1.0], [0.0, 0.5]])
    assert lyapunov_certificate(A, decay=0.92).ok
    assert lyapunov_certificate(A, decay=0.88).status == "infeasible"


def test_common_lyapunov_feasible_and_infeasible_vertex_sets():
    feas = [np.diag([0.5, -0.3]), np.array([[0.2, 0.3], [0.3, -0.4]])]  # symmetric: P = I works
    r = common_lyapunov(feas)
    assert r.ok
    # each vertex is stable but A1 A2 has spectral radius > 4: no common P can exist
    infeas = [np.array([[0.5, 2.0], [0.0, 0.5]]), np.array([[0.5, 0.0], [2.0, 0.5]])]
    assert spectral_radius(infeas[0] @ infeas[1]) > 1
    r = common_lyapunov(infeas)
    assert r.status == "infeasible" and not r.verified


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_hinf_lmi_matches_sweep_on_random_stable_systems(seed):
    s = _random_stable(seed)
    r = hinf_norm_lmi(s)
    g, _ = hinf_norm_sweep(s)
    assert r.status == "optimal" and r.verified
    assert_allclose(r.value, g, rtol=1e-2)
    assert_allclose(r.value, g, rtol=1e-5)  # in practice much better than 1 %


def test_hinf_of_lightly_damped_mode_lmi_matches_sweep():
    wn, zeta = 2 * np.pi * 50, 0.005
    G = ct.c2d(ct.tf([wn**2], [1, 2 * zeta * wn, wn**2]), T)
    r = hinf_norm_lmi(G)
    g, w = hinf_norm_sweep(G)
    assert r.verified
    assert_allclose(r.value, g, rtol=1e-2)
    assert_allclose(g, 1 / (2 * zeta * np.sqrt(1 - zeta**2)), rtol=2e-2)  # continuous-time peak
    assert_allclose(w, wn, rtol=1e-2)


def test_hinf_of_unstable_system_is_not_a_pass():
    s = ct.ss([[1.1]], [[1.0]], [[1.0]], [[0.0]], T)
    assert hinf_norm_lmi(s).status == "infeasible"
    assert np.isinf(hinf_norm_sweep(s)[0])


@pytest.mark.parametrize("k", [0.25, 0.5, 0.8])
def test_margins_of_integrator_with_one_sample_delay(k):
    # L(z) = k / (z (z - 1)): closed loop z^2 - z + k, marginal at k = 1 -> GM = 1/k.
    # Phase crossover at theta = pi/3; gain crossover 2 sin(theta_c/2) = k,
    # PM = pi/2 - 3 theta_c / 2, delay margin = PM / theta_c samples.
    L = ct.tf([k], [1.0, -1.0, 0.0], T)
    m = loop_margins(L)
    th = 2 * np.arcsin(k / 2)
    pm = np.pi / 2 - 1.5 * th
    assert m.closed_loop_stable
    assert_allclose(m.gain_margin, 1 / k, rtol=1e-6)
    assert_allclose(m.omega_pc, np.pi / 3 / T, rtol=1e-6)
    assert_allclose(m.phase_margin_deg, np.rad2deg(pm), rtol=1e-6)
    assert_allclose(m.delay_margin_samples, pm / th, rtol=1e-6)
    assert_allclose(m.delay_margin_s, pm / th * T, rtol=1e-6)
    # at the delay margin the delayed loop passes through -1 at the crossover
    wc = m.omega_gc
    Lc = L(np.exp(1j * wc * T)) * np.exp(-1j * wc * m.delay_margin_s)
    assert_allclose(Lc, -1.0, atol=1e-6)


def test_delay_of_exactly_the_margin_makes_the_loop_marginally_stable():
    k = 2 * np.sin(np.pi / 10)  # chosen so that the delay margin is exactly one sample
    L = ct.tf([k], [1.0, -1.0, 0.0], T)
    m = loop_margins(L)
    assert_allclose(m.delay_margin_samples, 1.0, rtol=1e-9)
    Ld = L * ct.tf([1.0], [1.0, 0.0], T)
    cl = ct.feedback(Ld, 1)
    assert_allclose(spectral_radius(cl), 1.0, atol=1e-9)
    assert spectral_radius(ct.feedback(L, 1)) < 1


@pytest.mark.parametrize("k", [0.25, 0.5, 0.8])
def test_disk_margin_lmi_matches_sweep_and_sits_inside_classical_margins(k):
    L = ct.tf([k], [1.0, -1.0, 0.0], T)
    d = disk_margin(L, method="sweep+lmi")
    m = loop_margins(L)
    assert d.status == "optimal" and d.lmi.verified
    x = disk_margin(L)  # sweep and SLICOT's H-infinity norm
    assert x.alpha_exact is not None and x.agreement < 1e-6
    assert_allclose(x.alpha, d.alpha_lmi, rtol=1e-5)
    assert d.agreement < 1e-2
    lo, hi = d.gain_range
    assert lo < 1 < hi <= m.gain_margin * (1 + 1e-9)
    assert d.phase_margin_deg <= m.phase_margin_deg * (1 + 1e-9)


def test_disk_margin_of_first_order_loop_by_hand():
    # L = k/(z - 1): S - 1/2 = (z - 1)/(z - 1 + k) - 1/2, peak at z = -1: |(-2)/(k - 2) - 1/2|.
    k = 0.5
    d = disk_margin(ct.tf([k], [1.0, -1.0], T), method="sweep+lmi")
    peak = abs(-2 / (k - 2) - 0.5)
    assert_allclose(d.alpha_sweep, 1 / peak, rtol=1e-9)
    assert_allclose(d.alpha_lmi, 1 / peak, rtol=1e-5)
    assert_allclose(disk_margin(ct.tf([k], [1.0, -1.0], T)).alpha_exact, 1 / peak, rtol=1e-9)
    assert_allclose(d.gain_range[1], (1 + d.alpha / 2) / (1 - d.alpha / 2), rtol=1e-12)


def test_continuous_time_system_is_rejected():
    with pytest.raises(ValueError, match="dt=0"):
        loop_margins(ct.tf([1.0], [1.0, 1.0]))
    with pytest.raises(ValueError, match="dt=0"):
        hinf_norm_lmi(ct.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]))


def test_every_crossover_of_a_resonant_loop_matches_a_brute_force_sweep():
    """A loop with two lightly damped resonances crosses the negative real axis and the unit
    circle several times: loop_crossovers finds each of them (a 100 001-point sweep counts
    them), each refined onto the exact crossing, and loop_margins reports the most critical."""
    from conftest import brute_force_crossover_counts

    from analysis.lti.lmi import ss_freqresp
    from analysis.lti.stability import loop_crossovers

    z = ct.tf([1.0, 0.0], [1.0], T)
    L = 0.8 * z**-2
    for w0, zeta in ((30.0, 0.02), (400.0, 0.01)):  # discretised resonances (ZOH)
        Lc = ct.tf([w0**2], [1.0, 2 * zeta * w0, w0**2])
        L = L * ct.sample_system(Lc, T, method="zoh")
    L = ct.ss(L)
    A, B, C, D = (np.asarray(x, float) for x in (L.A, L.B, L.C, L.D))
    n_pc, n_gc = brute_force_crossover_counts(L)
    w_pc, gms, w_gc, pms = loop_crossovers(L)
    assert n_pc >= 2 and n_gc >= 2
    assert (len(w_pc), len(w_gc)) == (n_pc, n_gc)
    for w, g in zip(w_pc, gms):
        v = ss_freqresp(A, B, C, D, np.exp(1j * w * T))[0, 0, 0]
        assert abs(v.imag) <= 1e-8 * abs(v) and v.real < 0
        assert_allclose(g, -1.0 / v.real, rtol=1e-12)
    m = loop_margins(L)
    k = int(np.argmin(np.abs(np.log(gms))))
    assert m.gain_margin == gms[k] and m.omega_pc == w_pc[k]
    assert abs(m.phase_margin_deg) == np.min(np.abs(pms))


# ---------------------------------------------------------------- multi-loop disk margin


def _mu_by_unitary_search(M, n_phase=181):
    """μ for diagonal complex Δ, as ``max_U ρ(U M)`` over diagonal unitary ``U`` (a global
    search on a phase grid; equal to the D-scaled bound for up to three blocks)."""
    import itertools

    n = M.shape[0]
    ph = np.linspace(0.0, 2 * np.pi, n_phase, endpoint=False)
    best = 0.0
    for p in itertools.product(ph, repeat=n - 1):
        U = np.diag(np.exp(1j * np.concatenate([[0.0], p])))
        best = max(best, float(np.max(np.abs(np.linalg.eigvals(U @ M)))))
    return best


@pytest.mark.parametrize("n, seed", [(2, 0), (2, 1), (3, 2), (3, 3)])
def test_d_scaled_mu_bound_equals_mu_for_up_to_three_blocks(n, seed):
    from analysis.lti.stability import _mu_upper_opt

    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n))
    M[0, -1] *= 8.0  # badly scaled: the unscaled σ̄ is far above μ
    up = _mu_upper_opt(M)
    assert up < np.linalg.svd(M, compute_uv=False)[0] * 0.999
    assert up == pytest.approx(_mu_by_unitary_search(M, 361 if n == 2 else 91), rel=2e-3)


def test_multiloop_disk_margin_of_decoupled_loops_is_the_smallest_single_loop_one():
    from analysis.lti.stability import disk_margin, multiloop_disk_margin

    T = 1e-3
    L1 = ct.tf([0.3, 0.1], [1.0, -0.9], T)
    L2 = ct.tf([0.02, 0.0], [1.0, -1.6, 0.65], T)
    L = ct.ss(ct.append(ct.ss(L1), ct.ss(L2)))
    ml = multiloop_disk_margin(L)
    singles = [disk_margin(Li, method="sweep").alpha for Li in (L1, L2)]
    assert ml.status == "ok" and ml.exact
    assert ml.alpha == pytest.approx(min(singles), rel=1e-4)
    assert ml.alpha_upper == pytest.approx(ml.alpha, rel=1e-4)  # diagonal: the bounds meet
