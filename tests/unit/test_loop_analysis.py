"""Passivity and stability of the linearised loop: Colgate vs lifted KYP, the paper's gains,
and the human-stiffness boundary checked against nonlinear simulations."""


import numpy as np
import pytest
from conftest import dominant_mode

from analysis.lti.passivity import min_device_damping
from analysis.sampled_loop.equilibrium import find_equilibrium
from analysis.sampled_loop.linearize import LoopJacobians, linearize_loop, nonlinear_response
from analysis.sampled_loop.loop_passivity import (
    colgate_index,
    critical_mode,
    environment_tf,
    human_stiffness_boundary,
    loop_stability,
    port_passivity_index,
    robust_stability,
)
from vtc_drake.config import with_coupling
from vtc_drake.scenarios import contact_task, inertia_scaling


@pytest.fixture(scope="module")
def vc():
    e = find_equilibrium(contact_task("vc"), hand_setpoint=[1.75, 0.0])
    return e, LoopJacobians(e)


@pytest.fixture(scope="module")
def tc():
    e = find_equilibrium(contact_task("transparent"), hand_setpoint=[1.75, 0.0])
    return e, LoopJacobians(e)


def test_vc_environment_b_min_lmi_and_sweep_agree_and_b_d_suffices(vc):
    e, J = vc
    H = environment_tf(e, jacobians=J)
    r = min_device_damping(H, method="both")
    assert r.status == "optimal" and r.verified
    # worst case at Nyquist: the spring-damper bound K T/2 + B of joint 0
    assert r.b_min == pytest.approx(0.14 * 1e-3 / 2 + 0.001, rel=1e-3)
    assert r.b_min < min(e.scenario.device.damping)


def test_lifted_index_converges_to_colgate_on_vc(vc):
    e, J = vc
    H = environment_tf(e, jacobians=J)
    ci = colgate_index(H, e.scenario.device.damping, method="both")
    assert ci.verified
    idx = [port_passivity_index(e, N, jacobians=J).index for N in (4, 8, 16)]
    err = [abs(i - ci.b_min) for i in idx]
    assert err[0] > err[1] > err[2]  # converges monotonically
    assert err[2] < 0.06 * abs(ci.b_min)
    assert all(i < 0 for i in idx)  # passive with excess damping


def test_lifted_kyp_lmi_matches_its_frequency_sweep(vc):
    e, J = vc
    p = port_passivity_index(e, 2, jacobians=J, method="both")
    # the solver's word is not the test: its point must satisfy the LMI (verified)
    assert p.status in ("optimal", "optimal_inaccurate") and p.verified and p.passive
    assert p.index == pytest.approx(p.index_sweep, rel=1e-3)


def test_transparent_human_port_is_not_passive(tc):
    e, J = tc
    p = port_passivity_index(e, 8, jacobians=J)
    assert not p.passive
    assert p.index > 1.0  # orders of magnitude above b_d: far from passive
    # the LMI must not report a pass
    q = port_passivity_index(e, 2, jacobians=J, method="both", solvers=("CLARABEL",))
    assert not q.passive


@pytest.mark.parametrize("fix", ["vc", "transparent"])
def test_paper_gains_loop_is_stable_with_a_verified_lyapunov_certificate(fix, vc, tc):
    e, J = vc if fix == "vc" else tc
    st = loop_stability(e, jacobians=J, solvers=("CLARABEL",))
    assert st.stable and st.spectral_radius < 1
    assert st.lyapunov.ok
    for m in st.margins:
        assert m["loop"]["closed_loop_stable"]
        assert m["disk"]["alpha_sweep"] > 0


def test_vc_disk_margin_lmi_agrees_with_sweep(vc):
    e, J = vc
    st = loop_stability(e, jacobians=J)
    for m in st.margins:
        assert m["disk"]["agreement"] < 1e-3


def test_sampled_robust_grid_is_stable_for_vc():
    r = robust_stability(contact_task("vc"), hand_setpoint=[1.75, 0.0],
                         inertia_scales=(0.7, 1.3), human_stiffness=(0.05, 0.2),
                         human_damping=(0.01,), solvers=("CLARABEL",))
    assert r.all_stable and r.worst_spectral_radius < 1
    assert r.common_lyapunov is not None and "sampled" in r.common_lyapunov_note
    if r.common_lyapunov.status == "optimal":
        assert r.common_lyapunov.verified


def _free_tc(K):
    s = inertia_scaling(1.0)
    s.human.sine = None
    s.human.stiffness = [K, K]
    return s.validate()


@pytest.fixture(scope="module")
def boundary():
    return human_stiffness_boundary(_free_tc(0.1), hand_setpoint=[0.0, 0.0], K_hi=2.0)


def test_transparent_human_stiffness_boundary_in_the_documented_range(boundary):
    assert 0.15 < boundary.K_critical < 0.4
    assert 5.0 < boundary.frequency_rad_s < 12.0
    # VC stays stable far beyond it
    s = _free_tc(1.0)
    s.coupling = with_coupling(s.coupling, "vc")
    e = find_equilibrium(s, hand_setpoint=[0.0, 0.0])
    assert loop_stability(e, disk_method="sweep").stable


@pytest.mark.slow
@pytest.mark.parametrize("factor", [1.6, 0.6])
def test_nonlinear_simulation_oscillates_at_the_predicted_frequency_and_rate(boundary, factor):
    K = factor * boundary.K_critical
    e = find_equilibrium(_free_tc(K), hand_setpoint=[0.0, 0.0])
    sys = linearize_loop(e.scenario, e, include_human=True)
    A = np.asarray(sys.A)
    T = e.scenario.period
    pred = critical_mode(A, T)
    lam, V = np.linalg.eig(A)
    i = int(np.argmin(np.abs(lam - complex(*pred["eigenvalue"]))))
    v = np.real(V[:, i])
    iq = e.names.index("device.q0")
    dx = 1e-3 * v / np.max(np.abs(v[[iq, iq + 1]]))
    X = nonlinear_response(e, dx=dx, ticks=2000, accuracy=1e-7)
    y = X[:, iq]
    rate, freq = dominant_mode(y, T, skip=200, dec=25)
    assert freq == pytest.approx(pred["frequency_rad_s"], rel=0.10)
    assert rate == pytest.approx(pred["rate_per_s"], rel=0.10)
    if factor > 1:
        assert pred["rate_per_s"] > 0 and np.max(np.abs(y[-300:])) > np.max(np.abs(y[:300]))
    else:
        assert pred["rate_per_s"] < 0 and np.max(np.abs(y[-300:])) < np.max(np.abs(y[:300]))


def test_transparent_environment_lmi_and_sweep_agree_on_min_device_damping():
    """The transparent coupling's environment has a lightly damped mode near the unit circle (|z| ≈ 0.9965); the
    KYP LMI must still agree with the sweep (it did not before input-normal balancing)."""
    from analysis.lti.passivity import min_device_damping
    from analysis.report import contact_setpoint
    from analysis.sampled_loop.equilibrium import find_equilibrium
    from analysis.sampled_loop.loop_passivity import environment_tf
    from vtc_drake.scenarios import contact_task

    s = contact_task("transparent")
    eq = find_equilibrium(s, hand_setpoint=contact_setpoint(s))
    r = min_device_damping(environment_tf(eq), method="both")
    assert r.lmi.status == "optimal" and r.verified
    assert abs(r.b_lmi - r.b_sweep) <= 0.01 * r.b_sweep
    # and the paper's b_d does not satisfy it: the transparent coupling's feedforward is not passive
    assert r.b_min > 0.0025


@pytest.mark.parametrize("fix", ["vc", "transparent"])
def test_passivity_index_dc_limit_is_the_low_frequency_response(fix, vc, tc):
    """The analytic z → 1 limit (Schur split of the impedance's pole at 1) against the lifted
    frequency response evaluated directly just above DC."""
    from analysis.lti.lmi import ss_freqresp
    from analysis.sampled_loop.linearize import lifted_port_model
    from analysis.sampled_loop.loop_passivity import lifted_index_dc_limit, minimal_realization

    e, J = vc if fix == "vc" else tc
    R = minimal_realization(lifted_port_model(e, 8, jacobians=J))
    A, B, C, D = (np.asarray(m, float) for m in (R.A, R.B, R.C, R.D))
    lim = lifted_index_dc_limit(A, B, C, D)
    assert lim["finite"] and lim["poles_at_1"] >= 1  # the wall holds joint 0 at DC
    Z = np.linalg.inv(ss_freqresp(A, B, C, D, np.exp(1j * np.array([1e-6])))[0])
    near_dc = np.linalg.eigvalsh(-0.5 * (Z + Z.conj().T))[-1]
    assert lim["value"] == pytest.approx(near_dc, rel=1e-4, abs=1e-8)


def test_port_index_convergence_in_N_is_reported_honestly():
    from analysis.sampled_loop.loop_passivity import port_passivity_study

    for T, converges in ((1e-3, True), (0.5e-3, False)):
        s = contact_task("transparent")
        s.period = T
        s.validate()
        e = find_equilibrium(s, hand_setpoint=[2.75, 0.0])
        st = port_passivity_study(e)
        assert st["converged"] is converges, st["sentence"]
        assert not st["passive"] and st["verified"]  # every N says "not passive"
        if converges:  # transparent at 1 ms: finite, worst at DC (not at a grid edge)
            assert st["omega_worst"] == 0.0 and 50.0 < st["index"] < 100.0
        else:
            assert "not converged" in st["sentence"]
    s = contact_task("vc")
    st = port_passivity_study(find_equilibrium(s, hand_setpoint=[2.75, 0.0]))
    assert st["converged"] and st["passive"] and st["extrapolated"] < 0


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["vc", "transparent"])
def test_structured_methods_give_the_lmi_answers_on_a_three_joint_chain(kind):
    """The fast path (Lyapunov equations, SLICOT's H-infinity norm) against the LMIs it
    replaced, on a 3-joint chain: the same certificates, disk margins and verdicts."""
    from analysis.lti.stability import lyapunov_certificate
    from analysis.report import contact_setpoint
    from vtc_drake.scenarios import n_joint_contact_task

    s = n_joint_contact_task(3, coupling=kind)
    e = find_equilibrium(s, hand_setpoint=contact_setpoint(s))
    assert e.converged
    J = LoopJacobians(e)
    fast = loop_stability(e, jacobians=J)
    slow = loop_stability(e, jacobians=J, disk_method="sweep+lmi")
    assert fast.stable == slow.stable and fast.lyapunov.ok
    from analysis.sampled_loop.loop_passivity import closed_loop, minimal_realization

    A = np.asarray(minimal_realization(closed_loop(e, J)).A)
    assert lyapunov_certificate(A, method="lmi").ok == lyapunov_certificate(A).ok
    for a, b in zip(fast.margins, slow.margins):
        assert a["disk"]["alpha_exact"] == pytest.approx(b["disk"]["alpha_lmi"], rel=1e-3)
        assert a["disk"]["alpha"] == pytest.approx(a["disk"]["alpha_sweep"], rel=1e-4)
