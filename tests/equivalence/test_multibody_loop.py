"""A URDF device in the loop: the MultibodyPlant-backed model gives the same haptic loop as the
closed-form chain of the same arm (two independent implementations of M, C)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import brute_force_crossover_counts

from vtc_drake.config import ArmConfig, paper_device_arm, paper_proxy_arm
from vtc_drake.scenarios import contact_task, n_joint_contact_task
from vtc_drake.loop.simulate import simulate
from vtc_drake.models import planar_chain_urdf
from vtc_drake.plan import arm_model


def test_urdf_device_and_proxy_reproduce_the_closed_form_loop(tmp_path):
    dev, prx = paper_device_arm(), paper_proxy_arm()
    files = {}
    for name, arm in (("device", dev), ("proxy", prx)):
        p = tmp_path / f"{name}.urdf"
        p.write_text(planar_chain_urdf(arm.masses, arm.inertias, arm.lengths, name=name))
        files[name] = str(p)
    closed = contact_task("transparent")
    closed.duration = 1.5  # approach and first contact
    urdf = contact_task("transparent")
    urdf.duration = 1.5
    urdf.device.arm = ArmConfig(model_file=files["device"], lengths=dev.lengths)
    urdf.proxy.arm = ArmConfig(model_file=files["proxy"], lengths=prx.lengths)
    a, b = simulate(closed), simulate(urdf)
    assert a.contact.any()
    assert np.abs(a.q_device - b.q_device).max() < 1e-6
    assert np.abs(a.q_proxy - b.q_proxy).max() < 1e-6


def test_seven_joint_urdf_arm_runs_in_the_loop_and_keeps_the_proxy_energy_balance():
    s = n_joint_contact_task(model_file="arm7.urdf", duration=0.8)
    r = simulate(s)
    assert r.q_device.shape == (801, 7)
    work = np.sum(np.diff(r.q_proxy, axis=0) * (r.tau_proxy[:-1] + r.f_env[:-1]))
    assert abs(work - (r.proxy_energy[-1] - r.proxy_energy[0])) < 1e-9 * max(
        1e-9, np.abs(r.proxy_energy).max())
    assert np.abs(r.q_device[-1, 0]) > 1e-4  # the hand really moved it


@pytest.mark.parametrize("arm", ["arm7.urdf", "planar chain"])
def test_fast_backend_runs_the_device_as_a_multibody_plant_equal_to_the_reference(arm):
    """For a URDF arm and for a chain longer than the symbolic backend takes, the fast
    backend's device is a continuous MultibodyPlant (C++ forward dynamics) with the damping,
    the hand and the energy integrals as Drake primitives; the reference is the Python
    HapticDevice (on CalcMassMatrix/CalcBiasTerm, or the closed-form chain). Both keep the
    device's energy balance ½vᵀM(q)v |₀ᵗ = ∫F_hᵀv + ∫τᵀv − ∫vᵀb_d v."""
    from pydrake.multibody.plant import MultibodyPlant

    from vtc_drake.loop.diagram import build_diagram

    kw = {"model_file": arm} if arm.endswith(".urdf") else {"n": 7}
    s = n_joint_contact_task(coupling="transparent", duration=0.6, **kw)
    if "n" in kw:  # RK3's error control takes other steps on the other state: tighten it
        s.simulator.integration_scheme = "runge_kutta5"
        s.simulator.accuracy = 1e-10
    d = build_diagram(s, backend="fast")
    assert isinstance(d.GetSubsystemByName("device_plant"), MultibodyPlant)
    a, b = simulate(s, backend="python"), simulate(s, backend="fast")
    # the fast backend's hand replays its trajectory as a C2 spline through samples at the
    # period (the reference evaluates it exactly): differences of a few 1e-8
    for key in ("q_device", "qd_device", "f_human", "tau_device", "q_proxy"):
        x, y = getattr(a, key), getattr(b, key)
        assert np.abs(x - y).max() <= 1e-7 * max(1.0, np.abs(x).max()), key
    assert set(a.energy) == set(b.energy) == {"human_work", "motor_work", "dissipated"}
    model = arm_model(s.device.arm, "device.arm")
    for r in (a, b):
        for k in (0, len(r.t) // 2, len(r.t) - 1):
            np.testing.assert_allclose(r.energy["human_work"][k], a.energy["human_work"][k],
                                       rtol=1e-5, atol=1e-12)
        kinetic = [0.5 * v @ model.mass_matrix(q) @ v for q, v in zip(r.q_device, r.qd_device)]
        balance = r.energy["human_work"] + r.energy["motor_work"] - r.energy["dissipated"]
        scale = np.abs(r.energy["dissipated"]).max()
        assert scale > 1e-6  # the hand did work against the damping
        # to integration error: 1.5e-10 J here at RK3 1e-4 or RK5 1e-10 (it scales with
        # the accuracy); a force left out of either side would be O(scale)
        assert np.abs(np.asarray(kinetic) - balance).max() <= 1e-5 * scale


def test_multibody_device_without_energy_tracking_has_the_bare_state():
    from vtc_drake.loop.diagram import build_diagram

    s = n_joint_contact_task(model_file="arm7.urdf", duration=0.1)
    d = build_diagram(s, backend="fast", track_energy=False)
    assert not d.HasSubsystemNamed("energy")
    assert d.GetSubsystemByName("device_plant").get_state_output_port().size() == 14


def test_inertia_scaled_impedances_keep_eq2_per_joint_and_a_fast_explicit_integrator():
    """Every joint's impedances scale with its inertia: Colgate's b_d > K T/2 + B holds
    joint by joint, joint 0 (the wall's) keeps the uniform values, and the run is the same
    contact task (the hand pushes joint 0 into the wall)."""
    from vtc_drake.errors import ConfigError

    s = n_joint_contact_task(model_file="arm7.urdf", impedances="inertia", duration=2.0)
    u = n_joint_contact_task(model_file="arm7.urdf", duration=2.0)
    T = s.period
    M = np.diag(arm_model(s.device.arm, "device.arm").mass_matrix(np.zeros(7)))
    b = np.asarray(s.device.damping)
    np.testing.assert_allclose(b / b[0], M / M[0], rtol=1e-12)
    assert (b > np.asarray(s.coupling.K_vc) * T / 2 + np.asarray(s.coupling.B_vc)).all()
    assert b[0] == u.device.damping[0] and s.coupling.K_vc[0] == u.coupling.K_vc[0]
    assert s.simulator.integration_scheme == "runge_kutta3"
    assert u.simulator.integration_scheme == "radau3"
    rs = simulate(s)
    assert rs.contact.any() and rs.q_device[:, 0].max() > 0.7
    with pytest.raises(ConfigError, match="impedances='mass'"):
        n_joint_contact_task(model_file="arm7.urdf", impedances="mass")


def _urdf_twin(scenario, tmp_path):
    """``scenario`` with its closed-form device and proxy arms replaced by URDF files of the
    same links (MultibodyPlant models)."""
    import copy

    s = copy.deepcopy(scenario)
    for name in ("device", "proxy"):
        arm = getattr(s, name).arm
        p = tmp_path / f"{name}.urdf"
        p.write_text(planar_chain_urdf(arm.masses, arm.inertias, arm.lengths, name=name))
        getattr(s, name).arm = ArmConfig(model_file=str(p), lengths=list(arm.lengths))
    return s


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["vc", "transparent"])
def test_loop_analysis_of_urdf_arms_equals_the_closed_form_chains(kind, tmp_path):
    """The analysis linearises a MultibodyPlant arm through the scalar-generic tree formulas
    (AutoDiffXd through M and ∂M/∂q); the paper's arms as URDF files give the closed-form
    chains' loop: the same equilibrium, spectral radius and margins. The margins are also
    checked against a brute-force sweep of each broken loop (every crossover found)."""
    import control as ct

    from analysis.lti.lmi import ss_freqresp
    from analysis.lti.stability import loop_crossovers
    from analysis.report import contact_setpoint
    from analysis.sampled_loop.equilibrium import find_equilibrium
    from analysis.sampled_loop.linearize import LoopJacobians
    from analysis.sampled_loop.loop_passivity import broken_loop, loop_stability

    closed = contact_task(kind)
    urdf = _urdf_twin(closed, tmp_path)
    qh = contact_setpoint(closed)
    eqs = [find_equilibrium(s, hand_setpoint=qh) for s in (closed, urdf)]
    np.testing.assert_allclose(eqs[1].x, eqs[0].x, rtol=0, atol=1e-10)
    Js = [LoopJacobians(e) for e in eqs]
    st = [loop_stability(e, jacobians=J, disk_method="sweep") for e, J in zip(eqs, Js)]
    assert abs(st[0].spectral_radius - st[1].spectral_radius) < 1e-10
    for ma, mb in zip(st[0].margins, st[1].margins):
        for key in ("gain_margin", "phase_margin_deg", "omega_gc", "omega_pc", "delay_margin_s"):
            a, b = ma["loop"][key], mb["loop"][key]
            same = a == b or (np.isnan(a) and np.isnan(b))
            assert same or abs(a - b) <= 1e-6 * max(1.0, abs(a)), (ma["joint"], key, a, b)
        assert abs(ma["disk"]["alpha"] - mb["disk"]["alpha"]) < 1e-6
    for j in range(2):  # every crossover of the broken loop, against a brute-force sweep
        L = ct.ss(broken_loop(Js[1], [j]))
        A, B, C, D = (np.asarray(x, float) for x in (L.A, L.B, L.C, L.D))
        w_pc, _, w_gc, pms = loop_crossovers(L)
        assert (len(w_pc), len(w_gc)) == brute_force_crossover_counts(L), (j, w_pc, w_gc)
        for w, pm in zip(w_gc, pms):
            v = ss_freqresp(A, B, C, D, np.exp(1j * w * L.dt))[0, 0, 0]
            assert abs(abs(v) - 1.0) < 1e-8
            assert abs(np.rad2deg(np.angle(-v)) - pm) < 1e-8
