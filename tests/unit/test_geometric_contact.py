"""Geometric contact in the whole loop (issue 14): a Cartesian wall against the joint-space
wall it equals, the elbow case against its closed form, the modular systems against the fused
servo, and the energy checks of the loop among objects, from the log."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.common.schema import Transform
from pydrake.math import RigidTransform, RollPitchYaw

from vtc_drake.config import (
    ArmConfig,
    DeviceConfig,
    HalfSpace,
    ImpedanceHand,
    OnsetConfig,
    ProxyConfig,
    Scenario,
    Sphere,
    VirtualCoupling,
    WallConfig,
    with_coupling,
)
from vtc_drake.scenarios import get_scenario
from vtc_drake.loop.simulate import simulate
from vtc_drake.plan import arm_models as device_models

GANTRY = """<?xml version="1.0"?>
<robot name="gantry">
  <link name="world"/>
  <link name="carriage">
    <inertial><mass value="0.05"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0"
      izz="1e-5"/></inertial>
  </link>
  <link name="tool">
    <inertial><mass value="0.03"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0"
      izz="1e-5"/></inertial>
    <collision><geometry><sphere radius="0.05"/></geometry></collision>
  </link>
  <joint name="x" type="prismatic"><parent link="world"/><child link="carriage"/>
    <axis xyz="1 0 0"/><limit lower="-10" upper="10" effort="100" velocity="100"/></joint>
  <joint name="y" type="prismatic"><parent link="carriage"/><child link="tool"/>
    <axis xyz="0 1 0"/><limit lower="-10" upper="10" effort="100" velocity="100"/></joint>
</robot>
"""


def gantry_scenario(tmp_path, environment: str, coupling: str = "vc") -> Scenario:
    """A 2-axis Cartesian gantry (prismatic x, y; a sphere tool) pushed in x into a wall at
    x = 0.3: the joint-space wall ``q_0 > 0.3`` or the half-space ``x ≥ 0.35`` whose face the
    tool's sphere (radius 0.05) meets at the same q_0."""
    urdf = tmp_path / "gantry.urdf"
    urdf.write_text(GANTRY)
    on = OnsetConfig(enabled=True, pulse_gain=0.02, pulse_duration=0.01)
    s = Scenario(
        name=f"gantry-{environment}",
        duration=2.5,
        device=DeviceConfig(arm=ArmConfig(model_file=str(urdf)), damping=[0.05, 0.05]),
        proxy=ProxyConfig(arm=ArmConfig(model_file=str(urdf))),
        coupling=VirtualCoupling(B_vc=[0.02, 0.02], K_vc=[2.0, 2.0], b_v=[0.02, 0.02]),
        human=ImpedanceHand(stiffness=[1.0, 1.0], damping=[0.2, 0.2],
                            waypoints=[[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [1.0, 0.5, 0.1],
                                       [1.8, 0.5, -0.1], [2.4, 0.0, 0.0]]),
    )
    if environment == "joint":
        s.walls = [WallConfig(joint=0, position=0.3, side=1, stiffness=40.0, damping=0.0,
                              onset=on)]
    else:  # the half-space of the frame whose z is −x: x ≥ 0.35
        X = RigidTransform(RollPitchYaw(0.0, -0.5 * np.pi, 0.0), [0.35, 0.0, 0.0])
        s.objects = [HalfSpace(name="wall", pose=Transform(X), point_contact_stiffness=40.0,
                               hunt_crossley_dissipation=0.0, onset=on)]
    if coupling != "vc":
        s.coupling = with_coupling(s.coupling, coupling)
    return s.validate()


@pytest.mark.parametrize("coupling", ["vc", "transparent"])
def test_a_cartesian_wall_along_a_joint_reproduces_the_joint_space_wall(tmp_path, coupling):
    """The half-space's normal is along prismatic joint 0's motion, so its contact row is the
    joint wall's row (J = e_0, the same gap): the two runs agree to rounding, onset impulse
    and device pulse included."""
    a = simulate(gantry_scenario(tmp_path, "joint", coupling))
    b = simulate(gantry_scenario(tmp_path, "cartesian", coupling))
    assert a.contact.mean() > 0.2  # really in contact
    np.testing.assert_array_equal(a.contact, b.contact)
    np.testing.assert_allclose(b.q_proxy, a.q_proxy, atol=1e-9)
    np.testing.assert_allclose(b.q_device, a.q_device, atol=1e-9)
    np.testing.assert_allclose(b.f_env, a.f_env, atol=1e-9)
    np.testing.assert_allclose(b.objects["wall"]["force"][:, 0], b.f_env[:, 0], atol=1e-9)


def _hold(r, t0, t1):
    i = (r.t >= t0) & (r.t <= t1)
    return i


def test_elbow_contact_acts_on_link_1_only_and_its_steady_error_matches_the_closed_form():
    """The obstacle touches link 1 only: the contact force loads joint 0 alone (exactly), the
    tip (link 2) never touches, and at the holds VC's error is the contact torque over the
    coupling stiffness, the torque being the normal force times the closed-form lever of the
    sphere's centre about joint 0, ``ρ cos(θ − q_0)``; the transparent coupling's error is
    ≈ 0."""
    s = get_scenario("elbow-contact")
    sphere = s.objects[0]
    c = np.asarray(sphere.pose.translation)
    rho, theta = np.hypot(c[0], c[1]), np.arctan2(c[1], c[0])
    K0 = s.coupling.K_vc[0]
    r = simulate(s)
    assert np.all(r.f_env[:, 1] == 0.0)
    lam = r.contact_force  # rows: (obstacle, link1), (obstacle, link2)
    assert lam[:, 1].max() == 0.0 and lam[:, 0].max() > 0.0
    touched = r.objects["obstacle"]["link"]
    assert set(np.unique(touched)) <= {-1, 0}
    errors = {}
    for t0, t1 in [(2.0, 2.5), (3.7, 4.2)]:
        i = _hold(r, t0, t1)
        lever = rho * np.cos(theta - r.q_proxy[i, 0])
        tau = lam[i, 0] * lever
        np.testing.assert_allclose(-r.f_env[i, 0], tau, rtol=1e-9)
        e = r.error[i, 0]
        np.testing.assert_allclose(e.mean(), tau.mean() / K0, rtol=0.02)
        errors[t0] = abs(e.mean())
    sp = s.replace(coupling=with_coupling(s.coupling, "transparent"))
    rp = simulate(sp)
    for t0, t1 in [(2.0, 2.5), (3.7, 4.2)]:
        i = _hold(rp, t0, t1)
        assert rp.contact[i].all()
        assert abs(rp.error[i, 0].mean()) < 0.05 * errors[t0]


@pytest.mark.parametrize("name", ["tip-wall", "elbow-contact"])
def test_the_modular_systems_and_the_fused_servo_compute_the_same_contacts(name):
    s = get_scenario(name)
    s.duration = 2.0
    a = simulate(s, backend="python")  # the modular LeafSystems
    b = simulate(s)  # the fused servo
    assert a.contact.mean() > 0.2
    np.testing.assert_allclose(b.q_proxy, a.q_proxy, atol=1e-9)
    np.testing.assert_allclose(b.f_env, a.f_env, atol=1e-9)
    np.testing.assert_allclose(b.contact_force, a.contact_force, atol=1e-9)


@pytest.mark.parametrize("name", ["tip-wall", "cluttered-7dof"])
def test_the_proxy_energy_balance_holds_from_the_log_among_objects(name):
    """The NPMI's identity ``Σ Δq_kᵀ (T2,k + F2,k) = κ_N − κ_0`` from the logged columns alone,
    with the contacts of the built-in geometric scenarios (two objects touched by different
    links in the 7-joint one)."""
    s = get_scenario(name)
    if name == "cluttered-7dof":
        s.duration = 4.5
    r = simulate(s)
    dq = np.diff(r.q_proxy, axis=0)
    work = np.einsum("ki,ki->k", dq, (r.tau_proxy + r.f_env)[:-1])
    dk = r.proxy_energy[-1] - r.proxy_energy[0]
    assert abs(work.sum() - dk) <= 1e-9 * max(1.0, np.abs(work).sum())
    if name == "cluttered-7dof":  # link 3 on the shelf and the tip on the ball, at once
        i = _hold(r, 3.0, 4.4)  # the heavy arm reaches them at ~2.3 s
        shelf, ball = r.objects["shelf"], r.objects["ball"]
        assert (np.linalg.norm(shelf["force"][i], axis=1) > 0).all()
        assert (np.linalg.norm(ball["force"][i], axis=1) > 0).all()
        assert set(np.unique(shelf["link"][i])) == {2}  # link3
        assert set(np.unique(ball["link"][i])) == {6}  # link7, the tip
        assert np.linalg.norm(r.objects["post"]["force"], axis=1).max() == 0.0


# ------------------------------------------------------------------ cluttered-7dof's holds rest
def _contact_holds(s):
    """The hand's holds past the start: ``(t_start, t_end, set-point)`` of each pair of equal
    consecutive waypoints whose set-point is not the rest at 0."""
    w = s.human.waypoints
    return [(a[0], b[0], list(a[1:])) for a, b in zip(w, w[1:])
            if np.allclose(a[1:], b[1:]) and np.any(np.asarray(a[1:]) != 0.0)]


def _cluttered(coupling):
    s = get_scenario("cluttered-7dof")
    s.coupling = with_coupling(s.coupling, coupling)
    return s.validate()


@pytest.mark.slow
@pytest.mark.parametrize("coupling", ["vc", "transparent"])
def test_cluttered_7dofs_holds_pinch_joint_0_and_rest_by_the_linear_analysis(coupling):
    """Each contact hold of ``cluttered-7dof`` is a rest of the frictionless loop: link 3 on
    the turned shelf and the tip beside the ball push joint 0 opposite ways, so their normals
    span joints 0 and 1 (the hand pushes joint 1 alone, along them) and joint 0 needs no hand
    torque; the arm stays straight; and the exact sampled-data loop there is stable with every
    mode decaying faster than 1/s (it slid off the untilted shelf at 2.2/s, VC's spectral
    radius 1.0022). At the rest VC's error is its closed form K_vc⁻¹ Jᵀλ and the transparent
    coupling's is zero, joint by joint."""
    from analysis.sampled_loop.equilibrium import find_equilibrium
    from analysis.sampled_loop.hand_stability import visited_holds
    from analysis.sampled_loop.loop_passivity import closed_loop
    from vtc_drake.models.geometry import scenario_geometry

    s = _cluttered(coupling)
    g = scenario_geometry(s)
    holds = [h.hand_setpoint for h in visited_holds(s) if any(h.hand_setpoint)]
    assert holds == [q for _, _, q in _contact_holds(s)] and len(holds) == 2
    for q_h in holds:
        e = find_equilibrium(s, hand_setpoint=q_h)
        assert e.converged, q_h
        pushing = {g.pair_label(c.pair): c for c in g.contacts(e.q_proxy) if c.depth > 0.0}
        assert set(pushing) == {"shelf/link3", "ball/link7"}, q_h
        shelf, ball = pushing["shelf/link3"].J, pushing["ball/link7"].J
        assert shelf[0] * ball[0] < 0.0  # they push joint 0 opposite ways
        assert abs(np.linalg.det(np.array([shelf[:2], ball[:2]]))) > 0.1  # span joints 0, 1
        assert abs(e.human_torque()[0]) < 0.01 * abs(e.human_torque()[1])
        assert np.abs(e.q_proxy[2:]).max() < 2e-3  # straight: no wrist joint loaded
        if coupling == "vc":
            K = np.asarray(s.coupling.K_vc, float)
            np.testing.assert_allclose(e.error, -e.wall_force / K, atol=1e-9)
            assert e.error[1] > 4e-3
        else:
            assert np.abs(e.error).max() < 1e-9
        # the exact sampled-data loop's spectral radius (loop_stability's, without its margins)
        A = np.asarray(closed_loop(e).A, float)
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
        assert rho < 0.999, (q_h, rho)


@pytest.mark.parametrize("coupling", ["vc", pytest.param("transparent", marks=pytest.mark.slow)])
def test_cluttered_7dofs_holds_do_not_drift_in_the_nonlinear_loop(coupling):
    """The nonlinear loop of ``cluttered-7dof`` comes to rest at each hold: over the last 0.5 s
    of each, every joint of device and proxy moves slower than 1e-3 rad/s (the untilted shelf's
    joint 0 drifted at ~1e-2 rad/s, growing), with link 3 on the shelf and the tip on the ball
    pushing throughout and the post never touched."""
    s = _cluttered(coupling)
    r = simulate(s)
    holds = _contact_holds(s)
    assert len(holds) == 2
    for t0, t1, _ in holds:
        assert t1 - t0 > 2.5
        i = _hold(r, t1 - 0.5, t1)
        assert np.abs(r.qd_device[i]).max() < 1e-3, (t1, np.abs(r.qd_device[i]).max(axis=0))
        assert np.abs(r.v_proxy[i]).max() < 1e-3, (t1, np.abs(r.v_proxy[i]).max(axis=0))
        for obj, link in (("shelf", 2), ("ball", 6)):
            assert (np.linalg.norm(r.objects[obj]["force"][i], axis=1) > 0.0).all(), obj
            assert set(np.unique(r.objects[obj]["link"][i])) == {link}, obj
    assert np.linalg.norm(r.objects["post"]["force"], axis=1).max() == 0.0


def _random_hand_among_objects(duration, **gains):
    """A random passive hand moving the paper's 2-link arm among three objects: ``(result,
    dissipated, stored)``, the energy the loop has dissipated so far being what the hand put
    in minus what is stored (device and proxy kinetic energy, the coupling spring and the
    environment's springs, from the log)."""
    rng = np.random.default_rng(11)
    times = np.arange(0.4, duration, 0.4)
    waypoints = [[0.0, 0.0, 0.0]] + [[float(t), *rng.uniform(-1.2, 1.2, 2).tolist()]
                                     for t in times]

    def pose(xyz, rpy=(0.0, 0.0, 0.0)):
        return Transform(RigidTransform(RollPitchYaw(np.deg2rad(rpy)), list(xyz)))

    on = OnsetConfig(pulse_gain=0.005)
    s = Scenario(
        name="random-hand-among-objects",
        duration=duration,
        device=DeviceConfig(damping=gains["damping"]),
        coupling=VirtualCoupling(b_v=gains["b_v"], B_vc=gains["B_vc"], K_vc=gains["K_vc"]),
        objects=[
            Sphere(name="near", radius=0.1, pose=pose([0.6312, 0.3045, 0.0]), onset=on),
            Sphere(name="below", radius=0.15, pose=pose([1.2, -1.2, 0.0]), onset=on),
            HalfSpace(name="ceiling", pose=pose([0.0, 1.6, 0.0], (90.0, 0.0, -20.0)),
                      point_contact_stiffness=4.0, onset=on),
        ],
        human=ImpedanceHand(stiffness=rng.uniform(0.02, 0.3, 2).tolist(), damping=[0.0, 0.0],
                            waypoints=waypoints),
    ).validate()
    r = simulate(s)
    dev, _, _ = device_models(s)
    kin = np.array([0.5 * v @ dev.mass_matrix(q) @ v for q, v in zip(r.q_device, r.qd_device)])
    e = r.error
    spring = 0.5 * np.einsum("ki,ij,kj->k", e, np.diag(gains["K_vc"]), e)
    stored = kin + r.proxy_energy + spring + r.env_energy
    return r, r.energy["human_work"] - stored, stored


def test_vc_meeting_eq2_never_creates_energy_among_objects():
    """VC with the paper's passive gains (eq (2)), a random passive hand and three objects
    (the tip and the elbow both hit them): the dissipated energy never goes below zero,
    beyond the sampled-data rounding."""
    from analysis.lti.passivity import vc_passivity_margins

    gains = dict(damping=[0.0025, 0.002], b_v=[0.0015, 0.0013], B_vc=[0.001, 0.0008],
                 K_vc=[0.14, 0.12])
    assert vc_passivity_margins(gains["damping"], gains["B_vc"], gains["K_vc"], gains["b_v"],
                                1e-3).passive
    r, dissipated, stored = _random_hand_among_objects(10.0, **gains)
    touched = {k for k, o in r.objects.items() if np.linalg.norm(o["force"], axis=1).max() > 0}
    assert len(touched) >= 2, touched
    assert r.contact.mean() > 0.05
    assert dissipated.min() > -1e-6 * stored.max()


def test_the_same_check_among_objects_catches_vc_violating_eq2():
    """No damping anywhere violates eq (2): the sampled coupling creates energy, and the same
    ledger sees it."""
    gains = dict(damping=[0.0, 0.0], b_v=[0.0, 0.0], B_vc=[0.0, 0.0], K_vc=[0.14, 0.12])
    r, dissipated, stored = _random_hand_among_objects(2.0, **gains)
    assert dissipated.min() < -1e-3 * stored.max()


@pytest.mark.parametrize("name", ["elbow-contact", "tip-wall"])
@pytest.mark.parametrize("kind", ["vc", "transparent"])
def test_geometric_contact_equilibrium_and_its_linearisation_match_the_nonlinear_loop(
        name, kind):
    """The analysis at a geometric contact: the equilibrium balances hand and contact (the
    contact through its Jacobian), and the exact sampled-data linearisation — through the
    contact rows' AutoDiff, so with the Jacobian's own rate, the geometric stiffness of a tip
    sliding on a tilted plane — predicts the nonlinear loop's response from a perturbed
    state."""
    from analysis.report import contact_setpoint
    from analysis.sampled_loop.equilibrium import find_equilibrium
    from analysis.sampled_loop.linearize import LoopJacobians, linearize_loop, nonlinear_response

    s = get_scenario(name)
    s.coupling = with_coupling(s.coupling, kind)
    s.validate()
    e = find_equilibrium(s, hand_setpoint=contact_setpoint(s))
    assert e.converged
    assert np.abs(e.wall_force).max() > 1e-3  # in contact
    np.testing.assert_allclose(e.human_torque(), -e.wall_force, atol=1e-9)
    sys = linearize_loop(e.scenario, e, jacobians=LoopJacobians(e))
    dx = np.zeros(len(e.x))
    dx[e.names.index("device.v0")] = 2e-3
    dx[e.names.index("device.v1")] = -1e-3
    X = nonlinear_response(e, dx=dx, ticks=300)
    A = np.asarray(sys.A)
    x, L = dx.copy(), [dx.copy()]
    for _ in range(300):
        x = A @ x
        L.append(x)
    L = np.array(L)
    for var in ("device.q0", "device.q1", "proxy.q0", "proxy.q1"):
        i = e.names.index(var)
        rel = np.max(np.abs(X[:, i] - L[:, i])) / np.max(np.abs(L[:, i]))
        assert rel < 0.02, (var, rel)


# ------------------------------------------------------------------ a hand in the workspace
def test_the_task_space_hand_is_jacobian_transpose_of_its_cartesian_spring():
    """``F_h = Jᵀ (K_h (x_h − x) − B_h J q̇)`` against the planar chain's closed-form tip and
    Jacobian (``x = Σ L_i (cos θ_i, sin θ_i)``, ``θ = cumsum(q)``)."""
    from vtc_drake.config import paper_device_arm
    from vtc_drake.models.hand import HandTrajectory
    from vtc_drake.systems.human import TaskSpaceHuman

    arm = paper_device_arm()
    L = np.array(arm.lengths)
    K, B = [30.0, 20.0, 10.0], [1.0, 2.0, 3.0]
    target = [0.1, 0.15, 0.02]
    hand = TaskSpaceHuman(arm, K, B, HandTrajectory([[0.0, *target]]))
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, v = rng.uniform(-2, 2, 2), rng.normal(0, 1, 2)
        th = np.cumsum(q)
        x = np.array([L @ np.cos(th), L @ np.sin(th), 0.0])
        J = np.zeros((3, 2))
        for j in range(2):
            J[0, j] = -L[j:] @ np.sin(th[j:])
            J[1, j] = L[j:] @ np.cos(th[j:])
        expect = J.T @ (np.diag(K) @ (np.array(target) - x) - np.diag(B) @ (J @ v))
        np.testing.assert_allclose(hand.torque(0.5, q, v), expect, atol=1e-12)


@pytest.mark.parametrize("backend", ["auto", "python"])
def test_a_task_space_hand_brings_the_device_tip_to_its_target(backend):
    """In free space the loop comes to rest where the hand's spring is relaxed: the device's
    tip at the hand's target (reachable, away from singularities), on either backend; the hand's
    work is what the device meter integrates."""
    from vtc_drake.config import TaskSpaceHand, paper_device_arm
    from vtc_drake.models.hand import HandTrajectory
    from vtc_drake.systems.human import TaskSpaceHuman

    target = [0.12, 0.14, 0.0]
    s = Scenario(name="task-space-hand", duration=8.0,
                 human=TaskSpaceHand(stiffness=[20.0, 20.0, 0.0], damping=[3.0, 3.0, 0.0],
                                     waypoints=[[0.0, 0.2233, 0.0, 0.0], [0.5, 0.2233, 0.0, 0.0],
                                                [2.0, *target]])).validate()
    r = simulate(s, backend=backend)
    hand = TaskSpaceHuman(paper_device_arm(), [1, 1, 1], [0, 0, 0], HandTrajectory([[0, 0, 0, 0]]))
    x, _ = hand.kinematics(r.q_device[-1])
    np.testing.assert_allclose(x, target, atol=2e-4)  # settling: the coupled pair's slow mode
    assert np.abs(r.f_human[-1]).max() < 5e-4
    assert np.abs(r.error[-1]).max() < 1e-3


def test_task_space_hand_inputs_are_checked():
    from vtc_drake.config import TaskSpaceHand, apply_overrides
    from vtc_drake.errors import ConfigError

    with pytest.raises(ConfigError, match=r"human.waypoints\[0\]"):
        Scenario(human=TaskSpaceHand(waypoints=[[0.0, 0.1, 0.2]])).validate()
    with pytest.raises(ConfigError, match=r"human.stiffness"):
        Scenario(human=TaskSpaceHand(stiffness=[1.0, -1.0, 0.0])).validate()
    s = apply_overrides(Scenario(), ["human=!TaskSpaceHand {waypoints: [[0, 0.2, 0.05, 0]]}"])
    assert s.human.kind == "task_space"


@pytest.mark.parametrize("name", ["tip-wall", "cluttered-7dof"])
def test_the_servo_with_objects_fails_safe_on_a_non_finite_state(name):
    """A NaN in the proxy's state reaches neither SceneGraph nor the motors: the tick
    reports the bad input, holds the state and commands zero torque."""
    from vtc_drake.loop.diagram import build_diagram
    from vtc_drake.servo import kernels

    s = get_scenario(name)
    servo = build_diagram(s, backend="fast", log=False).GetSubsystemByName("servo")
    assert servo.geometry is not None
    ctx = servo.CreateDefaultContext()
    x = ctx.get_discrete_state(0).CopyToVector()
    tau = ctx.get_discrete_state(1).CopyToVector()
    n = s.num_joints
    x[servo.layout.proxy.q.start] = np.nan
    x_new, torque, fault = servo.tick_checked(x, tau, np.zeros(n), np.zeros(n), np.zeros(n),
                                              np.zeros(n))
    assert fault == kernels.FAULT_INPUT
    assert np.all(torque == 0.0)
    np.testing.assert_array_equal(x_new[np.isfinite(x)], x[np.isfinite(x)])


def test_the_report_refuses_margins_when_the_linear_model_misses_the_contact(tmp_path,
                                                                              monkeypatch):
    """The analysis checks its linear model against the nonlinear loop at a geometric
    contact. With the contact Jacobian's rate dropped from the rows (as SceneGraph's own rows
    would be), the check fails on `tip-wall` and the report is *not verified*; with it, the
    check passes and the margins are reported."""
    import vtc_drake.models.geometry as geo
    from analysis.report import analyze

    s = get_scenario("tip-wall")
    rep = analyze(s, tmp_path / "ok", robust=False, boundary=False)
    assert rep["linear_vs_nonlinear"]["agrees"] and "error" not in rep
    assert rep["linear_vs_nonlinear"]["worst_relative"] < 1e-3

    def without_rate(self, q):
        q = np.asarray(q)
        if q.dtype == object:
            return self.rows(np.array([a.value() for a in q]))
        return self.rows(q)

    monkeypatch.setattr(geo.ProxyGeometry, "rows_of_scalar", without_rate)
    bad = analyze(s, tmp_path / "bad", robust=False, boundary=False)
    assert not bad["linear_vs_nonlinear"]["agrees"]
    assert "misses the nonlinear loop" in bad["error"]
    assert "stability" not in bad


@pytest.mark.parametrize("where", ["face", "edge"])
def test_scenegraph_contacts_with_local_models_linearise_like_the_nonlinear_loop(where):
    """A box, so SceneGraph's query (not the closed forms): the tool tip pressing its face
    (`tip-wall` with the wall as a thick box), or link 1 pressing its edge (`elbow-contact`
    with the obstacle as a box: a line turning about the base meets a box at an edge). The
    rows' derivatives from the local models make the linear model follow the nonlinear loop
    (the analysis's own check, 2 %)."""
    from analysis.report import contact_setpoint, linear_vs_nonlinear
    from analysis.sampled_loop.equilibrium import find_equilibrium
    from analysis.sampled_loop.linearize import LoopJacobians
    from vtc_drake.config import Box
    from vtc_drake.models.geometry import scenario_geometry

    if where == "face":
        s = get_scenario("tip-wall")
        wall = s.objects[0]
        X = wall.rigid_pose.multiply(RigidTransform([0.0, 0.0, -0.5]))
        s.objects = [Box(name="block", size=[6.0, 6.0, 1.0], pose=Transform(X),
                         point_contact_stiffness=wall.point_contact_stiffness)]
    else:
        s = get_scenario("elbow-contact")
        ball = s.objects[0]
        X = RigidTransform(RollPitchYaw(0.0, 0.0, 0.45), ball.rigid_pose.translation())
        s.objects = [Box(name="block", size=[0.2, 0.2, 0.2], pose=Transform(X),
                         point_contact_stiffness=ball.point_contact_stiffness)]
    s.validate()
    g = scenario_geometry(s)
    assert not g.fast
    e = find_equilibrium(s, hand_setpoint=contact_setpoint(s))
    assert e.converged and np.abs(e.wall_force).max() > 1e-3
    models = g.local_contacts(e.q_proxy)
    assert models and set(models) == {c.pair for c in g.contacts(e.q_proxy)}
    half = 0.5 * np.asarray(s.objects[0].size)
    kinds = {g._box_model(s.objects[0].rigid_pose, half, c)[0]
             for c in g.contacts(e.q_proxy)}
    assert kinds == ({"flat"} if where == "face" else {"edge"})
    chk = linear_vs_nonlinear(e, LoopJacobians(e))
    assert chk["agrees"], chk
