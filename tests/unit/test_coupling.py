"""The couplings' algebra against independent formulas: VC is paper eq (1); the transparent
coupling is the decoded passive-decomposition control (16)-(17) with the spring/damper of (1), C_LE/C_EL on or off."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import contact_run

from vtc_drake.config import paper_device_arm, paper_proxy_arm
from vtc_drake.models import passive_decomposition
from vtc_drake.plan import CouplingParams, arm_model
from vtc_drake.servo.layouts import proxy_layout
from vtc_drake.systems.coupling import Coupling

T = 1e-3
B = np.diag([0.001, 0.0008])
K = np.diag([0.14, 0.12])
BV = np.diag([0.0015, 0.0013])


def setup(kind, eta=1.0, terms=False, seed=0):
    rng = np.random.default_rng(seed)
    dev = arm_model(paper_device_arm(), "arm", scale=1.2)  # an estimate, not the true device
    prx = arm_model(paper_proxy_arm(), "arm")
    params = CouplingParams.make(kind, 2, T, B, K, BV, eta=eta, coupling_terms=terms,
                                 num_walls=1)
    c = Coupling(params, dev, prx, device_state_size=4)
    ctx = c.CreateDefaultContext()
    lay = proxy_layout(2, 1)
    q1_prev = rng.normal(0, 0.5, 2)
    q1 = q1_prev + T * rng.normal(0, 1.0, 2)
    xp = np.zeros(lay.size)
    xp[lay.q] = rng.normal(0, 0.5, 2)
    xp[lay.v_rep] = rng.normal(0, 1.0, 2)
    xp[lay.f_wall] = rng.normal(0, 0.1, 2)
    F1 = rng.normal(0, 0.1, 2)
    ctx.SetDiscreteState(np.concatenate([q1_prev, q1_prev, np.zeros(2)]))
    c.GetInputPort("device_state").FixValue(ctx, np.concatenate([q1, rng.normal(0, 1, 2)]))
    c.GetInputPort("proxy_state").FixValue(ctx, xp)
    c.GetInputPort("human_force").FixValue(ctx, F1)
    c.GetInputPort("device_pulse").FixValue(ctx, np.zeros(2))
    return c, ctx, dev, prx, dict(q1=q1, q1_prev=q1_prev, xp=xp, lay=lay, F1=F1, rng=rng)


def proxy_force(c, ctx, w, q2):
    imp = c.GetOutputPort("proxy_impedance").Eval(ctx)
    f0, D, Kc = imp[:2], imp[2:6].reshape(2, 2), imp[6:].reshape(2, 2)
    return f0 - D @ w - Kc @ (q2 + 0.5 * T * w)


def test_vc_proxy_force_is_paper_eq1_for_any_next_state():
    c, ctx, *_, d = setup("vc")
    lay, xp = d["lay"], d["xp"]
    ydot = (d["q1"] - d["q1_prev"]) / T
    for _ in range(5):
        w = d["rng"].normal(0, 1, 2)
        qbar = xp[lay.q] + 0.5 * T * w
        expected = -BV @ w - B @ (w - ydot) - K @ (qbar - d["q1"])
        assert np.allclose(proxy_force(c, ctx, w, xp[lay.q]), expected, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("terms", [False, True])
@pytest.mark.parametrize("eta", [1.0, 0.65])
def test_pd_forces_are_the_decoded_passive_decomposition_control(terms, eta):
    c, ctx, dev, prx, d = setup("transparent", eta=eta, terms=terms, seed=3)
    lay, xp, q1, F1 = d["lay"], d["xp"], d["q1"], d["F1"]
    q2, v2_prev, F2 = xp[lay.q], xp[lay.v_rep], xp[lay.f_wall]
    ydot = (q1 - d["q1_prev"]) / T
    I = np.eye(2)

    def decoded(qd1, qd2):
        """(16)-(17) evaluated at velocities (qd1, qd2), from the decomposition module."""
        dec = passive_decomposition(
            dev.mass_matrix(q1), prx.mass_matrix(q2),
            dev.coriolis_matrix(q1, ydot), prx.coriolis_matrix(q2, v2_prev),
            dev.mass_matrix_rate(q1, ydot), prx.mass_matrix_rate(q2, v2_prev))
        phi = dec.phi
        FL = F1 + F2
        T1 = ((1 - eta) / eta * I - phi.T / eta) @ FL + F2
        T2 = phi.T @ FL / eta - F2
        if terms:
            vE = qd1 - qd2
            vL = (I - phi) @ qd1 + phi @ qd2
            T1 = T1 + (I - phi.T) @ dec.C_LE @ vE + dec.C_EL @ vL
            T2 = T2 + phi.T @ dec.C_LE @ vE - dec.C_EL @ vL
        return T1, T2

    # proxy side: implicit in v2,k = w
    for _ in range(4):
        w = d["rng"].normal(0, 1, 2)
        qbar = q2 + 0.5 * T * w
        vc = -BV @ w - B @ (w - ydot) - K @ (qbar - q1)
        _, T2 = decoded(ydot, w)
        assert np.allclose(proxy_force(c, ctx, w, q2), vc + T2, rtol=1e-10, atol=1e-14)
    # device side: after the tick, with the proxy's new state
    xd_new = c.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector().CopyToVector()
    ctx.SetDiscreteState(xd_new)
    w = d["rng"].normal(0, 1, 2)
    xp2 = xp.copy()
    xp2[lay.q_prev] = q2
    xp2[lay.q] = q2 + T * w
    c.GetInputPort("proxy_state").FixValue(ctx, xp2)
    tau = c.GetOutputPort("device_torque").Eval(ctx)
    qbar = q2 + 0.5 * T * w
    T1, _ = decoded(ydot, v2_prev)
    vc = -B @ (ydot - v2_prev) - K @ (q1 - qbar)
    assert np.allclose(tau, vc + T1, rtol=1e-10, atol=1e-14)


def test_pd_with_coupling_terms_keeps_contact_transparency():
    from vtc_drake.scenarios import contact_task
    from vtc_drake.loop.simulate import simulate

    s = contact_task("transparent")
    s.coupling.coupling_terms = True
    s.duration = 4.8
    r = simulate(s)
    off = contact_run("transparent")
    for a, b in [(2.4, 2.7), (4.4, 4.7)]:
        m = (r.t >= a) & (r.t < b)
        e = np.abs(r.error[m, 0]).mean()
        tau = np.abs(r.tau_device[m, 0]).mean()
        assert e < 0.02 * tau / 0.14
    # the terms act during motion: the run differs from the one without them
    m = (r.t > 0.3) & (r.t < 1.2)
    assert np.abs(r.q_proxy[m] - off.q_proxy[: len(r.t)][m]).max() > 1e-6
