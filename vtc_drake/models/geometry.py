"""The proxy's world as geometry: environment objects and the proxy's links in Drake's
SceneGraph, and the contacts between them as the rows the NPMI step takes.

The proxy's kinematics (its URDF/SDFormat file, or the URDF of a planar chain with a capsule
along each link) is parsed into a ``MultibodyPlant`` registered with a ``SceneGraph``; every
object of the scenario is anchored geometry of the same scene, with its contact law in its
``ProximityProperties`` (Drake's names: ``("material", "point_contact_stiffness")``,
``("material", "hunt_crossley_dissipation")``). At each tick, at the proxy's configuration
``q_k``:

* SceneGraph gives, for every (object, link geometry) pair closer than the contact margin, the
  signed distance ``φ``, the unit normal ``n`` (out of the object, towards the link) and the
  witness point ``p`` on the link (``ComputeSignedDistancePairwiseClosestPoints``);
* the plant gives the witness point's translational Jacobian ``J_p`` (the point fixed in the
  link's frame);
* the pair becomes one contact row (:mod:`vtc_drake.servo.equations`, columns ``W_*``) with the gap
  (the depth) linearised at ``q_k``: ``g(q) = d_k + J (q − q_k)``, ``d_k = −φ``,
  ``J = −nᵀ J_p`` (by the envelope theorem the gradient of the signed distance of two convex
  shapes is ``nᵀ J_p`` at the witness point), ``g0 = J q_k − d_k``; the stiffness ``k`` and the
  damping ``k c d_k`` (Hunt-Crossley's ``k d (1 + c ḋ)`` with the depth frozen at ``q_k``).

The NPMI step then takes the row like a joint-space wall: implicitly, only while it pushes,
with the onset impulse along the normal. A pair farther than the margin is the inert row
``J = 0, g0 = 1`` (never engaged), so the table has a fixed size: one row per pair.

SceneGraph has no signed distance between a half-space and a capsule, box or cylinder (it has
their penetration, ``ComputePointPairPenetration``, but a contact must be seen before it
begins). A half-space is registered in SceneGraph as what it is (drawn, and filtered out of the
distance query), and its pairs are evaluated from SceneGraph's pose of each link geometry by the
shape's support point: the signed distance of a convex shape ``G`` to the plane ``u·x = c`` is
``min_{x ∈ G} u·x − c``, attained at a cap centre minus the radius (capsule), a rim point
(cylinder), a corner (box) or the centre minus the radius (sphere). This is exact; the tests
check it against SceneGraph's penetration query. (A cube standing in for the half-space would
put FCL's GJK/EPA on a 100 m shape: 1e-3 m off at 0.2 m.)
"""

from __future__ import annotations

import dataclasses as dc
import functools
import os

import numpy as np
from pydrake.geometry import (
    AddContactMaterial,
    CollisionFilterDeclaration,
    GeometrySet,
    ProximityProperties,
    Rgba,
)
from pydrake.geometry import Box as _Box
from pydrake.geometry import Capsule as _Capsule
from pydrake.geometry import Convex as _Convex
from pydrake.geometry import Cylinder as _Cylinder
from pydrake.geometry import HalfSpace as _HalfSpace
from pydrake.geometry import Sphere as _Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import BodyIndex, JacobianWrtVariable
from pydrake.systems.framework import DiagramBuilder

from vtc_drake.config import Box, Capsule, Cylinder, HalfSpace, Mesh, Sphere
from vtc_drake.errors import ConfigError
from vtc_drake.servo import kernels

__all__ = ["Contact", "ProxyGeometry", "check_start_clear",
           "environment_log",
           "first_contact",
           "num_link_geometries", "scenario_geometry"]


@dc.dataclass(frozen=True)
class Contact:
    """One (object, link) pair at a configuration: ``depth`` [m] (> 0 penetrating),
    ``normal`` (world, out of the object, the direction the link is pushed), ``point`` (the
    witness point on the link, world), ``J`` (the depth's gradient, n)."""

    pair: int
    obj: int
    link: str
    depth: float
    normal: np.ndarray
    point: np.ndarray
    J: np.ndarray


def _shape(o):
    if isinstance(o, HalfSpace):
        return _HalfSpace(), RigidTransform()
    if isinstance(o, Box):
        return _Box(*o.size), RigidTransform()
    if isinstance(o, Sphere):
        return _Sphere(o.radius), RigidTransform()
    if isinstance(o, Cylinder):
        return _Cylinder(o.radius, o.length), RigidTransform()
    if isinstance(o, Capsule):
        return _Capsule(o.radius, o.length), RigidTransform()
    if isinstance(o, Mesh):
        path = os.path.expandvars(os.path.expanduser(o.file))  # as params validated it
        return _Convex(path, o.scale), RigidTransform()
    raise ConfigError(f"object {o!r} is not one of HalfSpace, Box, Sphere, Cylinder, Capsule, "
                      "Mesh")


#: how meshcat draws the proxy's collision geometry and the objects (SceneGraph's
#: ``("phong", "diffuse")`` property, read by ``MeshcatVisualizer``)
LINK_RGBA = Rgba(1.0, 0.55, 0.10, 0.35)
OBJECT_RGBA = Rgba(0.45, 0.55, 0.62, 0.85)


def _segment_params(p0, p1, q0, q1):
    """``(s, t)`` of the closest points ``p0 + s (p1 − p0)`` and ``q0 + t (q1 − q0)`` of two
    segments (Ericson, Real-Time Collision Detection, 5.1.9), clamped to [0, 1]."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    c, b = d1 @ r, d1 @ d2
    den = a * e - b * b
    s = float(np.clip((b * f - c * e) / den, 0.0, 1.0)) if den > 1e-18 else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        t, s = 0.0, float(np.clip(-c / a, 0.0, 1.0))
    elif t > 1.0:
        t, s = 1.0, float(np.clip((b - c) / a, 0.0, 1.0))
    return s, float(t)


def _support(kind, dims, u):
    """The point of a convex shape (in its own frame) lowest along the unit ``u`` (same
    frame), and its height ``u·p``: capsule/cylinder along z, box centred."""
    if kind == "sphere":
        p = -dims[0] * u
    elif kind == "capsule":
        p = np.array([0.0, 0.0, -0.5 * dims[1] if u[2] > 0 else 0.5 * dims[1]]) - dims[0] * u
    elif kind == "cylinder":
        r, half = dims[0], 0.5 * dims[1]
        radial = np.array([u[0], u[1], 0.0])
        nr = np.linalg.norm(radial)
        p = np.array([0.0, 0.0, -half if u[2] > 0 else half])
        if nr > 0.0:
            p = p - r * radial / nr
    else:  # box
        p = -0.5 * np.asarray(dims) * np.sign(u)
    return p, float(u @ p)


def _link_shape(shape, where):
    """``(kind, dims)`` of a link's collision shape for the half-space pairs."""
    if isinstance(shape, _Sphere):
        return "sphere", (shape.radius(),)
    if isinstance(shape, _Capsule):
        return "capsule", (shape.radius(), shape.length())
    if isinstance(shape, _Cylinder):
        return "cylinder", (shape.radius(), shape.length())
    if isinstance(shape, _Box):
        return "box", (shape.width(), shape.depth(), shape.height())
    return None, ()


def object_label(i: int, o) -> str:
    return o.name or f"{o.kind}{i}"


def _add_visualizer(builder, sg, meshcat, prefix):
    """Drake's own drawing of the SceneGraph ``sg`` (its proximity geometry: what is touched)
    in ``meshcat``, under ``prefix``."""
    from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role

    params = MeshcatVisualizerParams()
    params.role = Role.kProximity
    params.prefix = prefix
    params.delete_on_initialization_event = False
    params.default_color = Rgba(1.0, 0.55, 0.10, 0.6)
    return MeshcatVisualizer.AddToBuilder(builder, sg, meshcat, params)


class ProxyGeometry:
    """The proxy's links and the scenario's objects in one SceneGraph (module docstring).

    ``arm``: the proxy's :class:`~vtc_drake.config.ArmConfig`; ``objects``: the scenario's
    objects; ``link_radius``: the capsule radius of a planar chain's links; ``margin``: how far
    contacts are looked for. :meth:`rows` is what the servo calls at every tick;
    :meth:`contacts` the same contacts as records (logs, tests).
    """

    def __init__(self, arm, objects, *, link_radius: float = 0.03, margin: float = 0.05,
                 period: float = 1e-3, meshcat=None, meshcat_prefix: str = "geometry"):
        from vtc_drake.models.multibody import add_arm

        self.objects = tuple(objects)
        self.margin = float(margin)
        builder = DiagramBuilder()
        plant, sg = AddMultibodyPlantSceneGraph(builder, 0.0)
        add_arm(plant, arm)
        links = self._register_geometry(plant, arm, link_radius)
        plant.Finalize()
        self.plant, self.scene_graph = plant, sg
        self.visualizer = None
        if meshcat is not None:  # Drake's own drawing of this SceneGraph (what is touched)
            self.visualizer = _add_visualizer(builder, sg, meshcat, meshcat_prefix)
        self._diagram = builder.Build()
        self._context = self._diagram.CreateDefaultContext()
        self._pc = plant.GetMyContextFromRoot(self._context)
        self._sgc = sg.GetMyContextFromRoot(self._context)
        inspector = sg.model_inspector()
        if arm.model_file:  # the file's own collision elements
            links = [g for b in range(1, plant.num_bodies())
                     for g in plant.GetCollisionGeometriesForBody(plant.get_body(BodyIndex(b)))]
        if not links:
            raise ConfigError(f"proxy.arm.model_file={arm.model_file!r} has no collision "
                              "elements: the objects need the proxy's collision geometry")
        self._index_links(links, inspector)
        self._row_constants(period)
        self._world = plant.world_frame()
        #: rows from the compiled closed forms where they apply (False: always SceneGraph)
        self.use_fast = True
        self._inert = self._const.copy()  # returned as is: never written (numba would
        # type a read-only array anew)
        self._solids = len(self.objects) > len(self._planes)
        #: how far [m] contacts are watched for, beyond the margin, to skip queries when far
        self.watch = 4.0 * self.margin
        #: per joint, a bound [m/rad] on how fast any point of the link geometry moves with
        #: it (:meth:`levers`): no link point moves farther than ``lever @ |Δq|``
        self.lever = self.levers()
        self._bounded = bool(np.isfinite(self.lever).all())  # else every tick is queried
        self._free_at, self._free_slack = None, 0.0
        # a planar chain among half-spaces and spheres: the closed forms, compiled
        # (kernels.planar_contact_rows; equal to SceneGraph's answer, tests/unit/test_geometry)
        self._fast = None
        if not arm.model_file and all(isinstance(o, (HalfSpace, Sphere)) for o in self.objects):
            self._fast = self._closed_form_tables(arm, link_radius)

    # ------------------------------------------------------------------ building the scene
    def _register_geometry(self, plant, arm, link_radius):
        """Register a planar chain's link capsules (returned: their ids; none for a model
        file, whose own collision elements are the links) and every object (``_object_ids``)
        with ``plant``."""
        links = []
        if not arm.model_file:  # a capsule along each link, from its joint to the next
            for i, L in enumerate(arm.lengths):
                body = plant.GetBodyByName(f"link{i + 1}")
                X = RigidTransform(RotationMatrix.MakeYRotation(0.5 * np.pi), [0.5 * L, 0, 0])
                props = ProximityProperties()
                props.AddProperty("phong", "diffuse", LINK_RGBA)  # how meshcat draws it
                links.append(plant.RegisterCollisionGeometry(
                    body, X, _Capsule(link_radius, L), f"link{i + 1}", props))
        self._object_ids = []
        for i, o in enumerate(self.objects):
            shape, X_OG = _shape(o)
            props = ProximityProperties()
            AddContactMaterial(dissipation=o.hunt_crossley_dissipation,
                               point_stiffness=o.point_contact_stiffness, properties=props)
            props.AddProperty("phong", "diffuse", OBJECT_RGBA)
            try:
                gid = plant.RegisterCollisionGeometry(
                    plant.world_body(), o.rigid_pose.multiply(X_OG), shape,
                    f"object{i}:{object_label(i, o)}", props)
            except RuntimeError as e:  # an unreadable mesh
                raise ConfigError(f"objects[{i}]: {' '.join(str(e).split())}") from None
            self._object_ids.append(gid)
        return links

    def _index_links(self, links, inspector):
        """The link geometries ``links``: their poses, shapes, bodies, names and pairs with the
        objects, and the collision filters (links only against objects, half-spaces out of the
        distance query)."""
        plant, sg = self.plant, self.scene_graph
        self._link_ids = links
        self._num_links = len(links)
        self._X_BG = []
        for g in links:  # each link geometry's fixed pose in its body's frame
            X = inspector.GetPoseInFrame(g)
            self._X_BG.append((X.rotation().matrix(), X.translation()))
        # links never collide with each other (only with the objects); half-spaces are not in
        # the distance query (SceneGraph has no capsule/box/cylinder pair with them)
        cfm = sg.collision_filter_manager(self._sgc)
        cfm.Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(links)))
        self._planes = []  # (object index, outward normal u, offset c: u·x = c on the plane)
        for i, o in enumerate(self.objects):
            if isinstance(o, HalfSpace):
                cfm.Apply(CollisionFilterDeclaration().ExcludeBetween(
                    GeometrySet(self._object_ids[i]), GeometrySet(links)))
                X = o.rigid_pose
                u = X.rotation().matrix()[:, 2].copy()
                self._planes.append((i, u, float(u @ X.translation())))
        self._link_shapes = [_link_shape(inspector.GetShape(g), g) for g in links]
        if self._planes:
            for g, (kind, _) in zip(links, self._link_shapes):
                if kind is None:
                    raise ConfigError(
                        f"the proxy's collision geometry {inspector.GetName(g)!r} is a "
                        f"{type(inspector.GetShape(g)).__name__}: against a half-space only "
                        "spheres, capsules, cylinders and boxes are supported")
        self.n = plant.num_velocities()
        self._link_body = {g: plant.GetBodyFromFrameId(inspector.GetFrameId(g)) for g in links}
        self._bodies_of_links = {}
        for li, g in enumerate(links):
            self._bodies_of_links.setdefault(self._link_body[g], set()).add(li)
        self.link_names = [self._link_body[g].name() for g in links]
        self._obj_index = {g: i for i, g in enumerate(self._object_ids)}
        self._link_index = {g: i for i, g in enumerate(links)}
        self.pairs = [(i, j) for i in range(len(self.objects)) for j in range(len(links))]
        nl = len(links)
        self._pair_of = lambda oi, li: oi * nl + li

    def _row_constants(self, period):
        """The constant columns of each pair's row (``_const``), its stiffness and its
        Hunt-Crossley dissipation."""
        m = len(self.pairs)
        self.num_rows = m
        self._const = np.zeros((m, kernels.W_J + self.n))
        for p, (oi, _) in enumerate(self.pairs):
            o = self.objects[oi]
            ticks = int(round(o.onset.pulse_duration / period)) if o.onset.enabled else 0
            self._const[p, : kernels.W_J] = [
                1.0, o.point_contact_stiffness, 0.0, float(o.onset.enabled),
                o.onset.pulse_gain if o.onset.enabled else 0.0, ticks, max(1, ticks)]
        self._stiff = self._const[:, kernels.W_K].copy()
        self._hc = np.array([self.objects[oi].hunt_crossley_dissipation
                             for oi, _ in self.pairs])

    def _closed_form_tables(self, arm, link_radius):
        """The arguments of :func:`kernels.planar_contact_rows` but ``q`` and the margin, for a
        planar chain among half-spaces and spheres."""
        table = np.zeros((len(self.objects), 5))
        for i, o in enumerate(self.objects):
            X = o.rigid_pose
            if isinstance(o, HalfSpace):
                u = X.rotation().matrix()[:, 2]
                table[i] = [kernels.OBJ_PLANE, *u, u @ X.translation()]
            else:
                table[i] = [kernels.OBJ_SPHERE, *X.translation(), o.radius]
        return (np.asarray(arm.lengths, float), float(link_radius),
                np.ascontiguousarray(table), np.ascontiguousarray(self._const),
                np.ascontiguousarray(self._hc, dtype=float))

    # ------------------------------------------------------------------ the queries
    def _query(self, q, points: bool = True):
        """``(q, found, nearest)``: per pair within the margin ``(pair, depth, n, p_W, J)``
        (the normal out of the object, the witness point on the link (None unless
        ``points``), the depth's gradient), and the smallest distance of any pair, looked for
        up to :attr:`watch` (``watch`` when none is nearer)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n,):
            raise ConfigError(f"ProxyGeometry: q has shape {q.shape}, expected ({self.n},)")
        plant, pc = self.plant, self._pc
        plant.SetPositions(pc, q)
        qo = self.scene_graph.get_query_output_port().Eval(self._sgc)
        link_of, obj_of, X_BG, margin = self._link_index, self._obj_index, self._X_BG, \
            self.margin
        hits = []
        nearest = self.watch
        if self._solids:
            for r in qo.ComputeSignedDistancePairwiseClosestPoints(self.watch):
                phi = r.distance
                if phi < nearest:
                    nearest = phi
                if phi >= margin:
                    continue
                a, b = r.id_A, r.id_B
                li = link_of.get(a)
                if li is not None:
                    oi, n_out, p_G = obj_of.get(b), r.nhat_BA_W, r.p_ACa
                else:
                    li, oi, n_out, p_G = link_of.get(b), obj_of.get(a), -r.nhat_BA_W, r.p_BCb
                if li is None or oi is None:
                    continue
                R, p = X_BG[li]
                hits.append((oi * self._num_links + li, -phi, n_out, R @ p_G + p, li))
        if self._planes:  # the half-spaces: the support point of each link shape
            poses = [qo.GetPoseInWorld(g) for g in self._link_ids]
            for oi, u, c in self._planes:
                for li, X_WG in enumerate(poses):
                    R_WG = X_WG.rotation().matrix()
                    kind, dims = self._link_shapes[li]
                    p_G, h = _support(kind, dims, R_WG.T @ u)
                    phi = h + u @ X_WG.translation() - c
                    if phi < nearest:
                        nearest = phi
                    if phi < margin:
                        R, p = X_BG[li]
                        hits.append((oi * self._num_links + li, -phi, u, R @ p_G + p, li))
        found = []
        for body, lis in self._bodies_of_links.items():
            mine = [h for h in hits if h[4] in lis]
            if not mine:
                continue
            p_B = np.array([h[3] for h in mine]).T
            Jv = plant.CalcJacobianTranslationalVelocity(
                pc, JacobianWrtVariable.kV, body.body_frame(), p_B, self._world, self._world)
            p_W = plant.EvalBodyPoseInWorld(pc, body).multiply(p_B) if points else None
            for k, (pair, depth, n_out, _, _) in enumerate(mine):
                found.append((pair, depth, n_out, None if p_W is None else p_W[:, k],
                              -(n_out @ Jv[3 * k : 3 * k + 3])))
        return q, found, nearest

    def rows(self, q) -> np.ndarray:
        """The contact rows at ``q`` (one per pair, columns ``W_*`` of
        :mod:`vtc_drake.servo.equations`): the gap linearised at ``q``.

        Far from every object no query is made: after a query at ``q_s`` whose nearest pair
        was ``φ`` away (looked for up to :attr:`watch`), no point of a link can have come
        within the margin while ``lever · |q − q_s| < φ − margin`` (:meth:`levers`), so the
        rows stay inert until then."""
        if self._fast is not None and self.use_fast:
            if not (isinstance(q, np.ndarray) and q.dtype == np.float64):
                q = np.asarray(q, dtype=float)
            if q.shape != (self.n,):
                raise ConfigError(f"ProxyGeometry: q has shape {q.shape}, expected ({self.n},)")
            L, r, table, const, hc = self._fast
            return kernels.planar_contact_rows(q, L, r, table, const, hc, self.margin)[0]
        q = np.asarray(q, dtype=float)
        if self._free_at is not None and self._bounded and \
                float(self.lever @ np.abs(q - self._free_at)) < self._free_slack:
            return self._inert
        q, found, nearest = self._query(q, points=False)
        if not found:
            self._free_at, self._free_slack = q.copy(), nearest - self.margin
            return self._inert
        self._free_at = None
        t = self._const.copy()
        for pair, depth, _, _, Jrow in found:
            t[pair, kernels.W_J:] = Jrow
            t[pair, kernels.W_G0] = Jrow @ q - depth
            t[pair, kernels.W_B] = self._stiff[pair] * self._hc[pair] * max(depth, 0.0)
        return t

    def _extent(self, li: int) -> float:
        """How far [m] link geometry ``li`` reaches from its own frame's origin (``inf``: a
        shape whose extent is not known)."""
        kind, dims = self._link_shapes[li]
        if kind == "sphere":
            return dims[0]
        if kind == "capsule":
            return dims[0] + 0.5 * dims[1]
        if kind == "cylinder":
            return float(np.hypot(dims[0], 0.5 * dims[1]))
        if kind == "box":
            return 0.5 * float(np.linalg.norm(dims))
        shape = self.scene_graph.model_inspector().GetShape(self._link_ids[li])
        try:  # a mesh: its convex hull's farthest vertex
            hull = shape.GetConvexHull()
            return max(float(np.linalg.norm(hull.vertex(i)))
                       for i in range(hull.num_vertices()))
        except (AttributeError, RuntimeError, ValueError):
            return np.inf

    def levers(self) -> np.ndarray:
        """Per joint ``j``, ``R_j`` [m/rad]: the farthest any point of the link geometry
        moved by joint ``j`` can be from its axis, at any configuration. A point ``p`` moves
        at ``Σ_j |ω_j × (p − o_j)| ≤ Σ_j R_j |q̇_j|``, so between two configurations no point
        moves farther than ``R · |Δq|``. ``R_j`` is a path bound through the kinematic tree:
        the distances between consecutive joint origins are fixed (each body is rigid, a
        revolute joint's two frames share their origin), plus each geometry's own extent from
        its body's joint. A joint that is not revolute (or welded) gets ``inf``: no skipping."""
        from pydrake.multibody.tree import JointIndex, RevoluteJoint, WeldJoint

        plant = self.plant
        geoms = {}
        for li, g in enumerate(self._link_ids):
            R, p = self._X_BG[li]
            geoms.setdefault(self._link_body[g].index(), []).append((p, self._extent(li)))
        joints = [plant.get_joint(JointIndex(i)) for i in range(plant.num_joints())]
        out_of = {}
        for j in joints:
            out_of.setdefault(j.parent_body().index(), []).append(j)
        lever = np.full(self.n, np.inf)
        if any(not isinstance(j, (RevoluteJoint, WeldJoint)) for j in joints):
            return lever

        def reach_from(body, p_in):
            far = max((float(np.linalg.norm(p - p_in)) + e
                       for p, e in geoms.get(body, [])), default=0.0)
            for k in out_of.get(body, []):
                p_k = k.frame_on_parent().GetFixedPoseInBodyFrame().translation()
                jump = float(np.linalg.norm(k.X_FM().translation())) \
                    if isinstance(k, WeldJoint) else 0.0
                child = k.child_body()
                far = max(far, float(np.linalg.norm(p_k - p_in)) + jump + reach_from(
                    child.index(), k.frame_on_child().GetFixedPoseInBodyFrame().translation()))
            return far

        for j in joints:
            if isinstance(j, RevoluteJoint):
                lever[j.velocity_start()] = reach_from(
                    j.child_body().index(),
                    j.frame_on_child().GetFixedPoseInBodyFrame().translation())
        return lever

    def reach(self) -> float:
        """How far [m] the proxy's collision geometry reaches from the world origin at
        q = 0 (for a planar chain, whose capsules run from joint to joint, at any q)."""
        self.plant.SetPositions(self._pc, np.zeros(self.n))
        qo = self.scene_graph.get_query_output_port().Eval(self._sgc)
        far = max(float(np.linalg.norm(qo.GetPoseInWorld(g).translation())) + self._extent(li)
                  for li, g in enumerate(self._link_ids))
        return far or 1.0

    def publish(self, q, time: float = 0.0) -> None:
        """Draw the proxy at ``q`` (with ``meshcat``): Drake's ``MeshcatVisualizer`` publishes
        this SceneGraph's poses at ``time`` (recorded when the meshcat is recording)."""
        if self.visualizer is None:
            raise ConfigError("ProxyGeometry.publish: built without a meshcat")
        self.plant.SetPositions(self._pc, np.asarray(q, dtype=float))
        self._context.SetTime(float(time))
        self._diagram.ForcedPublish(self._context)

    @property
    def fast(self) -> bool:
        """Whether the rows come from the compiled closed forms (a planar chain among
        half-spaces and spheres), which AutoDiff differentiates; else from SceneGraph."""
        return self._fast is not None

    def rows_of_scalar(self, q) -> np.ndarray:
        """:meth:`rows` for ``q`` of any scalar type: AutoDiffXd ``q`` (an object array) gets
        rows whose entries carry their derivatives (the contact Jacobian's own rate, the
        geometric stiffness): from the closed forms of a planar chain among half-spaces and
        spheres, else from each contact's local model (:meth:`local_contacts`) where it has
        one; a contact without one keeps ``J`` constant (the analysis's check against the
        nonlinear loop then decides)."""
        q = np.asarray(q)
        if q.dtype != object:
            return self.rows(q)
        if self._fast is not None:
            from vtc_drake.servo import equations
            L, r, table, const, hc = self._fast
            return equations.planar_contact_rows(q, L, r, table, const, hc, self.margin)[0]
        qf = np.array([a.value() if hasattr(a, "value") else float(a) for a in q])
        rows = self.rows(qf)
        out = rows.astype(object)
        dq = q - qf
        for pair, (_, _, H) in self.local_contacts(qf).items():
            # the values are SceneGraph's (what the simulation takes), the rate the model's
            J0 = rows[pair, kernels.W_J:]
            d0 = J0 @ qf - rows[pair, kernels.W_G0]
            J = [J0[i] + sum(H[i, j] * dq[j] for j in range(self.n)) for i in range(self.n)]
            d = d0 + sum(J0[j] * dq[j] for j in range(self.n))
            for i in range(self.n):
                out[pair, kernels.W_J + i] = J[i]
            out[pair, kernels.W_G0] = sum(J[i] * q[i] for i in range(self.n)) - d
        return out

    def local_contacts(self, q, h: float = 1e-5) -> dict:
        """The contacts at ``q`` that have an exact local model, with the depth's gradient and
        its rate: ``{pair: (d, J, H)}``, ``H[i, j] = ∂J_i/∂q_j`` (central differences of the
        model's exact gradient, step ``h``).

        A capsule or sphere link (its core: the axis segment or the centre, radius ``r``)
        against a flat object (a half-space, or a box touched on a face: the face's plane
        ``n·x = c``) has ``d = r − min_core n·x + c``, gradient ``−nᵀ J_e`` at the lowest core
        point ``e``; against a sphere (centre ``C``, radius ``R``) or a box's corner (``R = 0``)
        ``d = R + r − |s − C|``, ``s`` the core point nearest ``C``, gradient
        ``−((s − C)/|s − C|)ᵀ J_s``; against a box's edge (a segment) ``d = r − |s − e|``,
        ``s, e`` the closest points of the core and the edge. A cylinder, a capsule or a mesh
        object has no model here."""
        from pydrake.multibody.tree import JacobianWrtVariable

        q = np.asarray(q, float)
        models = {}
        for c in self.contacts(q):
            oi, li = self.pairs[c.pair]
            kind, dims = self._link_shapes[li]
            if kind not in ("capsule", "sphere"):
                continue
            o = self.objects[oi]
            R_BG, p_BG = self._X_BG[li]
            half = 0.5 * dims[1] if kind == "capsule" else 0.0
            core = [R_BG @ np.array([0.0, 0.0, z]) + p_BG for z in ((-half, half) if half
                                                                  else (0.0,))]
            X = o.rigid_pose
            if isinstance(o, HalfSpace):
                u = X.rotation().matrix()[:, 2]
                model = ("flat", u, float(u @ X.translation()))
            elif isinstance(o, Sphere):
                model = ("round", X.translation(), o.radius)
            elif isinstance(o, Box):
                model = self._box_model(X, 0.5 * np.asarray(o.size), c)
                if model is None:
                    continue
            else:
                continue
            r = dims[0]
            body = self._link_body[self._link_ids[li]]

            def grad(qq, model=model, core=core, r=r, body=body):
                self.plant.SetPositions(self._pc, qq)
                X_WB = self.plant.EvalBodyPoseInWorld(self._pc, body)
                pts = [X_WB.multiply(b) for b in core]
                if model[0] == "flat":
                    _, u, cc = model
                    k = int(np.argmin([u @ x for x in pts]))
                    pt_B, n_vec = core[k], u
                    d = r - (u @ pts[k]) + cc
                elif model[0] == "edge":
                    _, ea, eb = model
                    if len(pts) == 2:
                        t, u_ = _segment_params(pts[0], pts[1], ea, eb)
                        s_W = pts[0] + t * (pts[1] - pts[0])
                        pt_B = core[0] + t * (core[1] - core[0])
                    else:
                        s_W, pt_B = pts[0], core[0]
                        u_ = float(np.clip((s_W - ea) @ (eb - ea) / ((eb - ea) @ (eb - ea)),
                                           0.0, 1.0))
                    v = s_W - (ea + u_ * (eb - ea))
                    dist = float(np.linalg.norm(v))
                    n_vec = v / dist
                    d = r - dist
                else:
                    _, C, Rad = model
                    if len(pts) == 2:
                        a, b = pts
                        t = float(np.clip((C - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0))
                        s_W = a + t * (b - a)
                        pt_B = core[0] + t * (core[1] - core[0])
                    else:
                        s_W, pt_B = pts[0], core[0]
                    v = s_W - C
                    dist = float(np.linalg.norm(v))
                    n_vec = v / dist
                    d = Rad + r - dist
                Jp = self.plant.CalcJacobianTranslationalVelocity(
                    self._pc, JacobianWrtVariable.kV, body.body_frame(), pt_B, self._world,
                    self._world)
                return d, -(n_vec @ Jp)

            d0, J0 = grad(q)
            H = np.zeros((self.n, self.n))
            for j in range(self.n):
                e = np.zeros(self.n)
                e[j] = h
                H[:, j] = (grad(q + e)[1] - grad(q - e)[1]) / (2.0 * h)
            models[c.pair] = (d0, J0, H)
        self.plant.SetPositions(self._pc, q)
        return models

    @staticmethod
    def _box_model(X, hb, c):
        """A box's local model at a contact: ``("flat", n, c)`` on a face, ``("round",
        corner, 0)`` at a corner, ``("edge", a, b)`` on an edge. The box's witness point is
        the link's witness moved along the normal by the depth (``c.point`` is on the
        link)."""
        # the box's own witness: the link's point moved by the depth along the normal
        p_world = c.point + c.depth * c.normal
        p = X.inverse().multiply(p_world)
        at = np.abs(np.abs(p) - hb) <= 1e-5 + 1e-4 * float(hb.max())
        R = X.rotation().matrix()
        if at.sum() == 1:
            k = int(np.flatnonzero(at)[0])
            n = R[:, k] * np.sign(p[k])
            return ("flat", n, float(n @ (X.translation() + R[:, k] * np.sign(p[k]) * hb[k])))
        if at.sum() == 3:
            return ("round", X.multiply(np.sign(p) * hb), 0.0)
        if at.sum() == 2:  # an edge: the segment along the free axis
            k = int(np.flatnonzero(~at)[0])
            a, b = np.sign(p) * hb, np.sign(p) * hb
            a[k], b[k] = -hb[k], hb[k]
            return ("edge", X.multiply(a), X.multiply(b))
        return None

    def inert_rows(self) -> np.ndarray:
        """Every pair's row as if no object were near (never engaged)."""
        return self._const.copy()

    def contacts(self, q) -> list[Contact]:
        """The pairs within the margin at ``q``, as :class:`Contact` records."""
        _, found, _ = self._query(q)
        return [Contact(pair, self.pairs[pair][0], self.link_names[self.pairs[pair][1]],
                        float(depth), n_out, np.asarray(p_W), Jrow)
                for pair, depth, n_out, p_W, Jrow in found]

    def pair_label(self, pair: int) -> str:
        oi, li = self.pairs[pair]
        return f"{object_label(oi, self.objects[oi])}/{self.link_names[li]}"


def environment_log(s, q_proxy, lam) -> tuple[dict, np.ndarray]:
    """What the log records of the environment, tick by tick, from the proxy's positions
    ``q_proxy`` (N+1, n) and each contact row's normal force ``lam`` (N+1, rows) over step
    k→k+1: ``(objects, env_energy)``.

    ``objects[label]`` has ``force`` (N+1, 3), the object's force on the proxy in the world
    frame (each touching link's ``λ n``, the normal found at ``q_k``), ``depth`` (N+1,), the
    deepest penetration of any link at ``q_k`` (negative: the distance, down to
    ``−contact_margin`` when no link is nearer), and ``link`` (N+1,), the link carrying the
    largest force (its index in :attr:`ProxyGeometry.link_names`, −1 when none pushes).
    ``env_energy`` (N+1,) is the springs' energy at ``q_k``: ``½ K g²`` of every penetrated
    wall and ``½ k d²`` of every penetrated (object, link) pair.
    """
    from vtc_drake.models.contact import Wall, wall_table

    g = scenario_geometry(s)
    N1 = q_proxy.shape[0]
    nw = len(s.walls)
    energy = np.zeros(N1)
    table = wall_table([Wall.from_config(w, s.period) for w in s.walls], s.num_joints)
    for row in table:  # each wall's gap J q − g0, as the tick takes it
        depth = np.maximum(q_proxy @ row[kernels.W_J:] - row[kernels.W_G0], 0.0)
        energy += 0.5 * row[kernels.W_K] * depth**2
    if g is None:
        return {}, energy
    no = len(g.objects)
    force = np.zeros((no, N1, 3))
    deep = np.full((no, N1), -g.margin)
    link = np.full((no, N1), -1, dtype=int)
    best = np.zeros((no, N1))
    for k in range(N1):
        if not np.all(np.isfinite(q_proxy[k])):
            continue
        for c in g.contacts(q_proxy[k]):
            lk = float(lam[k, nw + c.pair]) if k < lam.shape[0] else 0.0
            force[c.obj, k] += lk * c.normal
            deep[c.obj, k] = max(deep[c.obj, k], c.depth)
            if c.depth > 0:
                energy[k] += 0.5 * g.objects[c.obj].point_contact_stiffness * c.depth**2
            if lk > best[c.obj, k]:
                best[c.obj, k] = lk
                link[c.obj, k] = g.pairs[c.pair][1]
    objects = {object_label(i, o): {"force": force[i], "depth": deep[i], "link": link[i]}
               for i, o in enumerate(g.objects)}
    return objects, energy


def num_link_geometries(arm) -> int:
    """How many collision geometries the proxy ``arm`` has: one capsule per link of a planar
    chain, a model file's own collision elements."""
    if not arm.model_file:
        return len(arm.lengths)
    path = arm.resolved_model_file()
    return _file_link_geometries(str(path), path.stat().st_mtime_ns)


@functools.lru_cache(maxsize=32)
def _file_link_geometries(path: str, mtime_ns: int) -> int:
    """:func:`num_link_geometries` of a model file, parsed once per version of the file
    (``Scenario.num_contact_rows`` asks it wherever a layout is sized)."""
    from vtc_drake.config import ArmConfig

    arm = ArmConfig(model_file=path)
    from pydrake.geometry import SceneGraph
    from pydrake.multibody.plant import MultibodyPlant

    from vtc_drake.models.multibody import add_arm

    plant = MultibodyPlant(0.0)
    scene_graph = SceneGraph()  # kept alive while the plant registers into it
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    add_arm(plant, arm)
    return sum(len(plant.GetCollisionGeometriesForBody(plant.get_body(BodyIndex(b))))
               for b in range(1, plant.num_bodies()))


def first_contact(g: "ProxyGeometry", start, target, steps: int = 400):
    """Along the straight joint-space path from ``start`` to ``target``, the fraction
    ``λ ∈ [0, 1]`` where a link first comes within 0.1 mm of an object (a sweep of ``steps``
    then a bisection in the step that crosses), or None when the path stays clear."""
    start, target = np.asarray(start, float), np.asarray(target, float)

    def touching(lam):
        return max((c.depth for c in g.contacts(start + lam * (target - start))),
                   default=-np.inf) > -1e-4

    if touching(0.0):
        return 0.0
    prev = 0.0
    for k in range(1, steps + 1):
        lam = k / steps
        if touching(lam):
            lo, hi = prev, lam
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if touching(mid) else (mid, hi)
            return lo
        prev = lam
    return None


def scenario_geometry(s) -> ProxyGeometry | None:
    """The :class:`ProxyGeometry` of a scenario (None without objects)."""
    if not s.objects:
        return None
    return ProxyGeometry(s.proxy.arm, s.objects, link_radius=s.proxy.link_radius,
                         margin=s.proxy.contact_margin, period=s.period)


def check_start_clear(g: ProxyGeometry, s) -> None:
    """None of the objects of ``g`` (the scenario ``s``'s geometry) overlaps the proxy at its
    start: errors name the object."""
    bad = [c for c in g.contacts(s.proxy.q0) if c.depth > 0.0]
    if bad:
        raise ConfigError("\n".join(
            f"objects[{c.obj}] ({object_label(c.obj, s.objects[c.obj])}) overlaps the proxy's "
            f"{c.link} at the start (proxy.q0 = {list(s.proxy.q0)}): depth {c.depth:.3g} m; "
            "move the object or the start" for c in bad))
