"""Geometric environments (issue 14): SceneGraph's contacts against closed forms, the contact
row's gradient against finite differences of the penalty energy, the NPMI's discrete energy
identity with many moving contacts, and a Cartesian wall against the joint-space wall it
equals."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.common.schema import Transform
from pydrake.math import RigidTransform, RollPitchYaw

from vtc_drake.config import ArmConfig, Box, Cylinder, HalfSpace, Mesh, Sphere
from vtc_drake.errors import ConfigError
from vtc_drake.models.geometry import ProxyGeometry
from vtc_drake.plan import arm_model
from vtc_drake.servo import kernels
from vtc_drake.systems.common import model_terms

L1, L2, R = 1.0, 0.8, 0.03  # link lengths and the links' capsule radius


def arm(n=2):
    lengths = [L1, L2, 0.6][:n]
    return ArmConfig(masses=[0.5, 0.3, 0.2][:n], inertias=[0.02, 0.01, 0.005][:n],
                     lengths=lengths)


def pose(xyz, rpy_deg=(0.0, 0.0, 0.0)):
    return Transform(RigidTransform(RollPitchYaw(np.deg2rad(rpy_deg)), list(xyz)))


def geometry(objects, n=2, margin=0.5):
    for i, o in enumerate(objects):
        o.validate(f"objects[{i}]")
    return ProxyGeometry(arm(n), objects, link_radius=R, margin=margin)


def segment(q):
    """The axis of link 1 and link 2 of the planar chain at ``q``: (start, end) pairs."""
    a = np.array([0.0, 0.0, 0.0])
    b = a + L1 * np.array([np.cos(q[0]), np.sin(q[0]), 0.0])
    c = b + L2 * np.array([np.cos(q[0] + q[1]), np.sin(q[0] + q[1]), 0.0])
    return [(a, b), (b, c)]


def closest_on_segment(a, b, p):
    t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return a + t * (b - a)


def only(contacts, obj, link):
    found = [c for c in contacts if c.obj == obj and c.link == link]
    assert len(found) == 1, contacts
    return found[0]


# ------------------------------------------------------------------ closed forms
@pytest.mark.parametrize("q", [[0.3, 0.2], [0.45, -0.4], [0.6, 0.1]])
@pytest.mark.parametrize("link", [0, 1])
def test_sphere_against_a_capsule_link_matches_the_closed_form(q, link):
    """Distance, normal and point of a sphere and a capsule: the segment's closest point ``s``
    to the centre ``c``: ``d = R_s + r − |s − c|``, ``n = (s − c)/|s − c|``, point ``s − r n``,
    separated or penetrating."""
    q = np.array(q)
    c = np.array([0.9, 0.45, 0.0]) if link == 0 else np.array([1.5, 0.9, 0.0])
    rs = 0.15
    g = geometry([Sphere(radius=rs, pose=pose(c))], margin=1.0)
    a, b = segment(q)[link]
    s = closest_on_segment(a, b, c)
    dist = np.linalg.norm(s - c)
    ct = only(g.contacts(q), 0, f"link{link + 1}")
    assert ct.depth == pytest.approx(rs + R - dist, abs=1e-12)
    np.testing.assert_allclose(ct.normal, (s - c) / dist, atol=1e-12)
    np.testing.assert_allclose(ct.point, s - R * (s - c) / dist, atol=1e-12)


@pytest.mark.parametrize("tilt_deg", [0.0, 25.0, -40.0])
@pytest.mark.parametrize("offset", [0.2, -0.05])  # separated, penetrating
def test_half_space_against_a_capsule_link_matches_the_closed_form(tilt_deg, offset):
    """A half-space with outward normal ``u`` through the point ``p0``: the link's deeper
    end ``e`` gives ``d = r − u·(e − p0)``, normal ``u``, point ``e − r u``."""
    q = np.array([0.4, 0.3])
    _, (b, tip) = segment(q)
    th = np.deg2rad(tilt_deg)
    u = np.array([np.sin(th), -np.cos(th), 0.0])  # pointing back at the arm, tilted
    p0 = tip - (R + offset) * u  # the tip's sphere clears the plane by `offset`
    # the half-space of the frame whose z axis is u: roll about x by 90° then yaw by tilt
    X = RigidTransform(RollPitchYaw(np.deg2rad([90.0, 0.0, tilt_deg])), p0)
    np.testing.assert_allclose(X.rotation().matrix()[:, 2], u, atol=1e-15)
    g = geometry([HalfSpace(pose=Transform(X))], margin=1.0)
    ct = only(g.contacts(q), 0, "link2")
    e = min((b, tip), key=lambda p: u @ (p - p0))
    assert ct.depth == pytest.approx(R - u @ (e - p0), abs=1e-12)
    np.testing.assert_allclose(ct.normal, u, atol=1e-15)
    np.testing.assert_allclose(ct.point, e - R * u, atol=1e-12)


@pytest.mark.parametrize("gap", [0.1, -0.02])
def test_box_face_against_a_capsule_link_matches_the_closed_form(gap):
    """Link 1 tilted up towards the bottom face ``y = h`` of a box: its end is the nearest
    point, ``d = r − (h − y_end)``, normal ``−y`` (to FCL's GJK/EPA tolerance, which SceneGraph
    uses for a capsule and a box: a few 1e-6 m in distance, so ~√(2 r · 3e-6) ≈ 4e-4 m along
    the round cap for the point)."""
    q = np.array([0.05, -0.4])
    _, end = segment(q)[0]
    h = end[1] + R + gap
    box = Box(size=[1.0, 0.4, 0.4], pose=pose([0.9, h + 0.2, 0.0]))
    g = geometry([box], margin=1.0)
    ct = only(g.contacts(q), 0, "link1")
    assert ct.depth == pytest.approx(-gap, abs=1e-5)
    np.testing.assert_allclose(ct.normal, [0.0, -1.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(ct.point, end + [0.0, R, 0.0], atol=1e-3)


def test_a_convex_mesh_is_its_hull_and_equals_the_same_box(tmp_path):
    """An OBJ cube, scaled, touches the link where the box of the same size does."""
    v = [(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]
    faces = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    obj = tmp_path / "cube.obj"
    obj.write_text("".join(f"v {a} {b} {c}\n" for a, b, c in v)
                   + "".join("f " + " ".join(map(str, f)) + "\n" for f in faces))
    q = np.array([0.3, 0.2])
    at = pose([0.8, 0.45, 0.0], (0, 0, 15))
    mesh = geometry([Mesh(file=str(obj), scale=0.3, pose=at)]).contacts(q)
    box = geometry([Box(size=[0.3, 0.3, 0.3], pose=at)]).contacts(q)
    assert [c.link for c in mesh] == [c.link for c in box]
    for a, b in zip(mesh, box):
        assert a.depth == pytest.approx(b.depth, abs=1e-6)
        np.testing.assert_allclose(a.normal, b.normal, atol=1e-5)


# ------------------------------------------------------------------ the row's gradient
@pytest.mark.parametrize("shape", ["sphere", "cylinder", "half-space"])
def test_the_contact_force_is_minus_the_gradient_of_the_penalty_energy(shape):
    """``f = −Jᵀ k d`` against central differences of ``U(q) = ½ k d(q)²`` (and ``J`` against
    differences of ``d``), at a configuration penetrating on link 2."""
    k = 30.0
    q = np.array([0.5, 0.35])
    # 0.21 m from link 2's middle, perpendicular to it: 2 cm deep
    centre = [0.9838, 0.9186, 0.0]
    if shape == "sphere":
        o = Sphere(radius=0.2, pose=pose(centre))
    elif shape == "cylinder":  # its axis along z: a disc in the plane
        o = Cylinder(radius=0.2, length=0.5, pose=pose(centre))
    else:
        o = HalfSpace(pose=pose([0.0, 1.35, 0.0], (90.0, 0.0, -15.0)))
    o.point_contact_stiffness = k
    g = geometry([o])
    ct = only(g.contacts(q), 0, "link2")
    assert ct.depth > 0.0

    def depth(qq):
        return only(g.contacts(qq), 0, "link2").depth

    h = 1e-5
    dd = np.array([(depth(q + h * e) - depth(q - h * e)) / (2 * h) for e in np.eye(2)])
    dU = np.array([(0.5 * k * depth(q + h * e) ** 2 - 0.5 * k * depth(q - h * e) ** 2)
                   / (2 * h) for e in np.eye(2)])
    tol = 1e-6 if shape == "sphere" else 2e-3  # GJK/EPA's noise over the step h
    np.testing.assert_allclose(ct.J, dd, atol=tol)
    np.testing.assert_allclose(-ct.J * k * ct.depth, -dU, atol=k * ct.depth * tol)
    # the row carries it: g(q) = J q − g0 is the depth at q
    row = g.rows(q)[ct.pair]
    assert row[kernels.W_J:] @ q - row[kernels.W_G0] == pytest.approx(ct.depth, abs=1e-14)
    assert row[kernels.W_K] == k


def test_a_pair_beyond_the_margin_is_an_inert_row():
    g = geometry([Sphere(radius=0.1, pose=pose([5.0, 5.0, 0.0]))], margin=0.1)
    rows = g.rows(np.zeros(2))
    assert not rows[:, kernels.W_J:].any() and (rows[:, kernels.W_G0] == 1.0).all()
    J, engaged, onset, _ = kernels.walls_engage(rows, 2, 1e-3, np.zeros(2), np.ones(2),
                                                np.ones(len(rows)))
    assert not engaged.any()


# ------------------------------------------------------------------ the NPMI's energy identity
def test_npmi_energy_identity_with_many_moving_contacts():
    """A 3-link proxy dragged by a random spring through four objects (several touching at
    once, a link touching two, contacts sliding along links): ``Σ Δqᵀ(τ + f_env) = Δκ`` to
    1e-9, and each pushing row's work is exactly the discrete gradient of its linearised
    spring, ``f_rowᵀ Δq = −½ k (g(q_{k+1})² − g(q_k)²) − b T (J w)²``."""
    rng = np.random.default_rng(4)
    objects = [  # a ceiling, a floor, a sphere and two boxes the arm sweeps through
        HalfSpace(pose=pose([0.0, 1.1, 0.0], (90.0, 0.0, 10.0)), point_contact_stiffness=200.0),
        HalfSpace(pose=pose([0.0, -0.9, 0.0], (-90.0, 0.0, 0.0)), point_contact_stiffness=150.0,
                  hunt_crossley_dissipation=0.3),
        Sphere(radius=0.15, pose=pose([0.6, 0.75, 0.0]), point_contact_stiffness=400.0),
        Box(size=[0.3, 0.3, 0.3], pose=pose([1.1, -0.55, 0.0], (0, 0, 20)),
            point_contact_stiffness=300.0, hunt_crossley_dissipation=0.5),
        # a box under the ceiling: a link pressed up there touches both
        Box(size=[0.3, 0.3, 0.3], pose=pose([1.0, 0.95, 0.0]), point_contact_stiffness=250.0),
    ]
    g = geometry(objects, n=3, margin=0.1)
    model = arm_model(arm(3), "arm")
    n, T = 3, 1e-3
    q = np.array([0.2, 0.3, 0.1])
    nu = np.zeros(n)
    v_prev = np.zeros(n)
    since = g.inert_rows()[:, kernels.W_REFRACTORY].copy()
    kappa0 = 0.0
    work = 0.0
    most = 0
    two_on_one = False
    slid = 0.0
    last_point = {}
    worst_row = 0.0
    K = np.diag([3.0, 2.0, 1.0])
    D = np.diag([0.05, 0.03, 0.02])
    target = q.copy()
    for k in range(3000):
        if k % 300 == 0:  # first into the corner of the ceiling and the upper box
            target = np.array([0.75, 0.6, 0.1]) if k == 0 else \
                rng.uniform([-0.4, -1.2, -1.2], [1.4, 1.2, 1.2])
        rows = g.rows(q)
        J, engaged, onset, _ = kernels.walls_engage(rows, n, T, q, v_prev, since)
        M, dM = model_terms(model, q)
        f0 = K @ target
        q_next, nu_next, w, tau, f_env, f_wall, lam = kernels.npmi(
            M, dM, T, q, nu, f0, D, K, J, rows[:, kernels.W_G0].copy(),
            rows[:, kernels.W_K].copy(), rows[:, kernels.W_B].copy(), engaged, onset)
        dq = q_next - q
        work += dq @ (tau + f_env)
        assert (lam >= 0).all(), "a contact pulled"
        pushing = (lam > 0) & ~onset
        most = max(most, int((lam > 0).sum()))
        links = [g.pairs[p][1] for p in np.flatnonzero(lam > 0)]
        two_on_one = two_on_one or len(links) > len(set(links))
        for j in np.flatnonzero(pushing):
            a = J[j] @ q - rows[j, kernels.W_G0]
            b = J[j] @ q_next - rows[j, kernels.W_G0]
            f_row = -J[j] * lam[j]
            expect = -0.5 * rows[j, kernels.W_K] * (b * b - a * a) \
                - rows[j, kernels.W_B] * T * (J[j] @ w) ** 2
            worst_row = max(worst_row, abs(f_row @ dq - expect))
        for c in g.contacts(q):
            if c.pair in last_point and c.depth > 0:
                slid = max(slid, np.linalg.norm(c.point - last_point[c.pair]))
            last_point[c.pair] = c.point
        since = np.where(engaged, 0.0, np.minimum(since + 1, rows[:, kernels.W_REFRACTORY]))
        q, nu, v_prev = q_next, nu_next, w
    kappa = 0.5 * nu @ nu
    assert most >= 2, "never two contacts at once"
    assert two_on_one, "no link ever touched two objects at once"
    assert slid > 0.0
    assert abs(work - (kappa - kappa0)) <= 1e-9 * max(1.0, abs(work))
    assert worst_row < 1e-12


def test_bad_geometry_inputs_are_named():
    with pytest.raises(ConfigError, match=r"objects\[0\].radius"):
        Sphere(radius=-1.0).validate("objects[0]")
    with pytest.raises(ConfigError, match=r"objects\[2\].file"):
        Mesh(file="/no/such.obj").validate("objects[2]")
    with pytest.raises(ConfigError, match="no collision elements"):
        ProxyGeometry(ArmConfig(model_file="planar7.urdf"), [Sphere()], margin=0.1)


@pytest.mark.parametrize("kind", ["sphere", "capsule", "cylinder", "box"])
def test_half_space_support_points_equal_scenegraphs_penetration(kind):
    """SceneGraph has no signed distance between a half-space and a capsule, cylinder or box;
    the half-space pairs are evaluated by the shape's support point instead. Where SceneGraph
    does answer (a penetration, ``ComputePointPairPenetration``), the two agree: depth,
    normal and the link's deepest point, for random poses."""
    from pydrake.geometry import Box as DBox
    from pydrake.geometry import Capsule as DCapsule
    from pydrake.geometry import Cylinder as DCylinder
    from pydrake.geometry import (
        FramePoseVector,
        GeometryFrame,
        GeometryInstance,
        ProximityProperties,
        SceneGraph,
    )
    from pydrake.geometry import HalfSpace as DHalfSpace
    from pydrake.geometry import Sphere as DSphere
    from pydrake.math import RotationMatrix

    from vtc_drake.models.geometry import _link_shape, _support

    rng = np.random.default_rng({"sphere": 1, "capsule": 2, "cylinder": 3, "box": 4}[kind])
    shape = {"sphere": DSphere(0.1), "capsule": DCapsule(0.05, 0.3),
             "cylinder": DCylinder(0.08, 0.25), "box": DBox(0.2, 0.1, 0.3)}[kind]
    hits = 0
    for _ in range(20):
        sg = SceneGraph()
        src = sg.RegisterSource("test")
        frame = sg.RegisterFrame(src, GeometryFrame("link"))
        gi = GeometryInstance(RigidTransform(), shape, "link")
        gi.set_proximity_properties(ProximityProperties())
        gid = sg.RegisterGeometry(src, frame, gi)
        X_WP = RigidTransform(RotationMatrix(RollPitchYaw(rng.uniform(-np.pi, np.pi, 3))),
                              rng.normal(0, 0.05, 3))
        hp = GeometryInstance(X_WP, DHalfSpace(), "plane")
        hp.set_proximity_properties(ProximityProperties())
        sg.RegisterAnchoredGeometry(src, hp)
        ctx = sg.CreateDefaultContext()
        X_WG = RigidTransform(RotationMatrix(RollPitchYaw(rng.uniform(-np.pi, np.pi, 3))),
                              rng.normal(0, 0.03, 3))
        poses = FramePoseVector()
        poses.set_value(frame, X_WG)
        sg.get_source_pose_port(src).FixValue(ctx, poses)
        pen = sg.get_query_output_port().Eval(ctx).ComputePointPairPenetration()
        u = X_WP.rotation().matrix()[:, 2]
        c = u @ X_WP.translation()
        k, dims = _link_shape(shape, gid)
        R_WG = X_WG.rotation().matrix()
        p_G, h = _support(k, dims, R_WG.T @ u)
        phi = h + u @ X_WG.translation() - c
        if not pen:
            assert phi >= -1e-12
            continue
        (pp,) = pen
        hits += 1
        assert -phi == pytest.approx(pp.depth, abs=1e-12)
        link_is_a = pp.id_A == gid
        n_out = pp.nhat_BA_W if link_is_a else -pp.nhat_BA_W
        np.testing.assert_allclose(n_out, u, atol=1e-12)
        p_link = pp.p_WCa if link_is_a else pp.p_WCb
        # for a face or an edge the deepest point is not unique: compare its height
        assert u @ (X_WG.multiply(p_G)) == pytest.approx(u @ p_link, abs=1e-12)
    assert hits >= 5  # most poses penetrate


@pytest.mark.parametrize("case", ["planes", "spheres", "both", "three-links"])
def test_the_compiled_planar_contacts_equal_scenegraphs(case):
    """A planar chain among half-spaces and spheres takes the compiled closed forms
    (``kernels.planar_contact_rows``) instead of SceneGraph's query: over random
    configurations the two give the same rows (depth, gradient, damping) to rounding, and
    the plain copy (the one AutoDiff runs) the same as the compiled one."""
    from vtc_drake.servo import equations
    n = 3 if case == "three-links" else 2
    objects = []
    if case in ("planes", "both", "three-links"):
        objects += [HalfSpace(pose=pose([0.0, 1.1, 0.0], (90.0, 0.0, 10.0)),
                              hunt_crossley_dissipation=0.4),
                    HalfSpace(pose=pose([0.0, -0.9, 0.0], (-90.0, 0.0, 0.0)))]
    if case in ("spheres", "both", "three-links"):
        objects += [Sphere(radius=0.15, pose=pose([0.6, 0.75, 0.0]),
                           hunt_crossley_dissipation=0.2),
                    Sphere(radius=0.25, pose=pose([1.2, -0.4, 0.1]))]
    g = geometry(objects, n=n, margin=0.3)
    assert g._fast is not None
    rng = np.random.default_rng(len(case))
    within = 0
    for _ in range(200):
        q = rng.uniform(-1.5, 1.5, n)
        g.use_fast = True
        fast = g.rows(q)
        g.use_fast = False
        slow = g.rows(q)
        np.testing.assert_allclose(fast, slow, atol=1e-12, rtol=0)
        L, r, table, const, hc = g._fast
        plain, _ = equations.planar_contact_rows(q, L, r, table, const, hc, g.margin)
        np.testing.assert_allclose(plain, fast, atol=1e-14, rtol=0)
        within += int((fast[:, kernels.W_J:] != 0).any(axis=1).sum())
    assert within > 50  # many pairs were within the margin


def test_a_model_files_collision_elements_are_counted_and_the_count_is_stable():
    """``arm7.urdf`` has one capsule per link; counting them parses the file into a plant
    registered with a SceneGraph that must outlive the parse (it once did not: a crash)."""
    import gc

    from vtc_drake.models.geometry import num_link_geometries

    for _ in range(5):
        assert num_link_geometries(ArmConfig(model_file="arm7.urdf")) == 7
        gc.collect()
    assert num_link_geometries(arm(3)) == 3


FOLDED = """<?xml version="1.0"?>
<robot name="folded">
  <link name="world"/>
  <link name="l1"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01"
    iyz="0" izz="0.01"/></inertial></link>
  <link name="l2"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01"
    iyz="0" izz="0.01"/></inertial>
    <collision><origin xyz="-0.9 0 0"/><geometry><sphere radius="0.05"/></geometry></collision>
  </link>
  <joint name="j1" type="continuous"><parent link="world"/><child link="l1"/>
    <axis xyz="0 0 1"/></joint>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/>
    <origin xyz="1 0 0"/><axis xyz="0 0 1"/></joint>
</robot>
"""


def test_rows_do_not_depend_on_the_previous_call_for_a_model_files_proxy(tmp_path):
    """A model file's collision geometry need not cover its joints (here a sphere folded
    back near the base, far from joint 2): no far-away skipping there, so the rows at a
    configuration are those of a fresh query whatever came before (the reviewer's case: the
    proxy inside a box with no force)."""
    urdf = tmp_path / "folded.urdf"
    urdf.write_text(FOLDED)
    box = Box(size=[0.2, 0.2, 0.2], pose=pose([0.1, 0.5, 0.0]))
    box.validate("objects[0]")
    a = ProxyGeometry(ArmConfig(model_file=str(urdf)), [box], margin=0.05)
    a.rows(np.zeros(2))
    q = np.array([0.0, -0.45])
    fresh = ProxyGeometry(ArmConfig(model_file=str(urdf)), [box], margin=0.05).rows(q)
    assert fresh[0, kernels.W_J:].any()  # really in contact there
    np.testing.assert_array_equal(a.rows(q), fresh)


def test_a_model_files_levers_are_the_path_lengths_through_its_tree(tmp_path):
    """The folded arm's closed form: joint 2 swings the sphere (0.9 m from its axis, radius
    0.05) at 0.95 m/rad; joint 1 reaches it through joint 2 (1 m away) at 1.95 m/rad."""
    urdf = tmp_path / "folded.urdf"
    urdf.write_text(FOLDED)
    g = ProxyGeometry(ArmConfig(model_file=str(urdf)), [Sphere(radius=0.1, pose=pose([3, 0, 0]))])
    np.testing.assert_allclose(g.lever, [1.95, 0.95], rtol=1e-12)


def test_levers_bound_how_far_the_arm7_geometry_moves():
    """The oracle of the far-away skip: between any two configurations, the distance from a
    fixed probe to the proxy's nearest link geometry (SceneGraph's query) changes by no more
    than ``lever · |Δq|``; random pairs, near and far apart, probes all around the arm."""
    from vtc_drake.scenarios import get_scenario

    proxy = get_scenario("cluttered-7dof").proxy.arm
    rng = np.random.default_rng(7)
    worst = 0.0
    for probe in rng.uniform([-1.2, -1.2, 0.0], [1.2, 1.2, 1.8], size=(4, 3)):
        ball = Sphere(radius=0.02, pose=pose(probe))
        ball.validate("objects[0]")
        g = ProxyGeometry(proxy, [ball], margin=1.0)  # watched up to 4 m: every distance seen
        for _ in range(25):
            q1 = rng.uniform(-np.pi, np.pi, 7)
            q2 = q1 + rng.normal(0.0, rng.choice([0.02, 0.3, 1.5]), 7)
            phi1, phi2 = g._query(q1, points=False)[2], g._query(q2, points=False)[2]
            bound = float(g.lever @ np.abs(q2 - q1))
            assert abs(phi2 - phi1) <= bound + 1e-12
            worst = max(worst, abs(phi2 - phi1) / bound)
    assert worst > 0.1  # the bound is a real one, not a vacuous one


def test_the_far_away_skip_of_a_model_files_proxy_gives_fresh_query_rows():
    """cluttered-7dof's proxy moved towards its shelf and ball and back, in small random
    steps: the rows of the skipping geometry equal those of a fresh query at every step."""
    from vtc_drake.scenarios import get_scenario
    from vtc_drake.models.geometry import scenario_geometry

    s = get_scenario("cluttered-7dof")
    g, fresh = scenario_geometry(s), scenario_geometry(s)
    rng = np.random.default_rng(3)
    tilt = np.concatenate([np.linspace(0.0, 0.43, 300), np.linspace(0.43, 0.0, 300)])
    queries, query = [], g._query
    g._query = lambda q, points=True: queries.append(1) or query(q, points)
    touched = 0
    for t in tilt:
        q = rng.normal(0.0, 0.01, 7)
        q[1] += t
        fresh._free_at = None
        rows = g.rows(q)
        np.testing.assert_array_equal(rows, fresh.rows(q))
        touched += bool(rows[:, kernels.W_J:].any())
    assert touched > 50 and len(queries) < len(tilt) - 50  # contacts, and skipped queries


def test_a_sphere_centred_on_a_link_axis_pushes_across_the_link():
    """The closed forms' one singular case: the sphere's centre on the link's axis, where the
    normal is any direction across the link; it must be finite (and push out)."""
    from vtc_drake.servo import equations
    g = geometry([Sphere(radius=0.1, pose=pose([0.5, 0.0, 0.0]))])
    L, r, table, const, hc = g._fast
    for impl in (kernels, equations):
        rows, _ = impl.planar_contact_rows(np.zeros(2), L, r, table, const, hc, g.margin)
        assert np.isfinite(rows).all()
        assert rows[0, kernels.W_J:] @ np.zeros(2) - rows[0, kernels.W_G0] == pytest.approx(
            0.1 + R)


def test_local_contact_models_have_the_closed_forms_rate():
    """SceneGraph's rows have no derivatives; the analysis takes the rate of each contact's
    Jacobian from its local model (`ProxyGeometry.local_contacts`). On a planar chain it must
    equal what AutoDiff of the closed forms gives (a half-space, a sphere), and a box's face
    the rate of the half-space of the same plane."""
    from pydrake.autodiffutils import AutoDiffXd, ExtractGradient

    plane = HalfSpace(pose=pose([0.0, 1.1, 0.0], (90.0, 0.0, 10.0)))
    ball = Sphere(radius=0.15, pose=pose([0.6, 0.75, 0.0]))
    g = geometry([plane, ball], margin=0.3)
    q = np.array([0.55, 0.45])
    local = g.local_contacts(q)
    assert local
    q_ad = np.array([AutoDiffXd(q[i], np.eye(2)[i]) for i in range(2)], dtype=object)
    rows = g.rows_of_scalar(q_ad)  # the closed forms (this geometry is a fast one)
    for pair, (d, J, H) in local.items():
        Jc = np.array([rows[pair, kernels.W_J + i].value() for i in range(2)])
        Hc = np.array([ExtractGradient(np.array([rows[pair, kernels.W_J + i]]))[0]
                       for i in range(2)])
        np.testing.assert_allclose(J, Jc, atol=1e-9)
        np.testing.assert_allclose(H, Hc, atol=1e-6)
    # a box whose lower face is the same tilted plane: the same local model
    X = plane.rigid_pose
    box = Box(size=[4.0, 4.0, 0.4], pose=Transform(X.multiply(RigidTransform([0, 0, -0.2]))))
    gb = geometry([box], margin=0.3)
    gp = geometry([plane], margin=0.3)
    (lb,), (lp,) = gb.local_contacts(q).values(), gp.local_contacts(q).values()
    np.testing.assert_allclose(lb[1], lp[1], atol=1e-5)  # J (GJK's witness point)
    np.testing.assert_allclose(lb[2], lp[2], atol=1e-4)
