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
* the pair becomes one contact row (:mod:`vtc_drake.equations`, columns ``W_*``) with the gap
  (the depth) linearised at ``q_k``: ``g(q) = d_k + J (q − q_k)``, ``d_k = −φ``,
  ``J = −nᵀ J_p`` (by the envelope theorem the gradient of the signed distance of two convex
  shapes is ``nᵀ J_p`` at the witness point), ``g0 = J q_k − d_k``; the stiffness ``k`` and the
  damping ``k c d_k`` (Hunt-Crossley's ``k d (1 + c ḋ)`` with the depth frozen at ``q_k``).

The NPMI step then takes the row like a joint-space wall: implicitly, only while it pushes,
with the onset impulse along the normal. A pair farther than the margin is the inert row
``J = 0, g0 = 1`` (never engaged), so the table has a fixed size: one row per pair.

SceneGraph has no signed distance between a half-space and a capsule (or a box or cylinder), so
a half-space is registered as a cube of edge :data:`HALF_SPACE_SIZE` whose face is the plane
(FCL's GJK/EPA on it is accurate to ~2e-7 m; a sphere's distance to it is exact).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.geometry import (
    AddContactMaterial,
    Box as _Box,
    Capsule as _Capsule,
    CollisionFilterDeclaration,
    Convex as _Convex,
    Cylinder as _Cylinder,
    GeometrySet,
    ProximityProperties,
    Sphere as _Sphere,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import BodyIndex, JacobianWrtVariable
from pydrake.systems.framework import DiagramBuilder

from vtc_drake import kernels
from vtc_drake.params import ConfigError, HalfSpace, Box, Sphere, Cylinder, Capsule, Mesh

__all__ = ["HALF_SPACE_SIZE", "Contact", "ProxyGeometry", "check_scenario_geometry",
           "scenario_geometry"]

#: the edge [m] of the cube that stands for a half-space in SceneGraph
HALF_SPACE_SIZE = 100.0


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
        return _Box(HALF_SPACE_SIZE, HALF_SPACE_SIZE, HALF_SPACE_SIZE), RigidTransform(
            [0.0, 0.0, -0.5 * HALF_SPACE_SIZE])
    if isinstance(o, Box):
        return _Box(*o.size), RigidTransform()
    if isinstance(o, Sphere):
        return _Sphere(o.radius), RigidTransform()
    if isinstance(o, Cylinder):
        return _Cylinder(o.radius, o.length), RigidTransform()
    if isinstance(o, Capsule):
        return _Capsule(o.radius, o.length), RigidTransform()
    if isinstance(o, Mesh):
        return _Convex(o.file, o.scale), RigidTransform()
    raise ConfigError(f"object {o!r} is not one of HalfSpace, Box, Sphere, Cylinder, Capsule, "
                      "Mesh")


def object_label(i: int, o) -> str:
    return o.name or f"{o.kind}{i}"


class ProxyGeometry:
    """The proxy's links and the scenario's objects in one SceneGraph (module docstring).

    ``arm``: the proxy's :class:`~vtc_drake.params.ArmConfig`; ``objects``: the scenario's
    objects; ``link_radius``: the capsule radius of a planar chain's links; ``margin``: how far
    contacts are looked for. :meth:`rows` is what the servo calls at every tick;
    :meth:`contacts` the same contacts as records (logs, tests).
    """

    def __init__(self, arm, objects, *, link_radius: float = 0.03, margin: float = 0.05,
                 period: float = 1e-3, pulse_ticks=None):
        from vtc_drake.dynamics.multibody import MultibodyManipulator, planar_chain_urdf

        self.objects = tuple(objects)
        self.margin = float(margin)
        builder = DiagramBuilder()
        plant, sg = AddMultibodyPlantSceneGraph(builder, 0.0)
        parser = Parser(plant)
        try:
            if arm.model_file:
                models = parser.AddModels(str(arm.resolved_model_file()))
            else:
                models = parser.AddModelsFromString(
                    planar_chain_urdf(arm.masses, arm.inertias, arm.lengths, arm.coms or None),
                    "urdf")
        except RuntimeError as e:
            raise ConfigError(" ".join(str(e).split())) from None
        MultibodyManipulator._weld_base(plant, models, None)
        links = []
        if not arm.model_file:  # a capsule along each link, from its joint to the next
            for i, L in enumerate(arm.lengths):
                body = plant.GetBodyByName(f"link{i + 1}")
                X = RigidTransform(RotationMatrix.MakeYRotation(0.5 * np.pi), [0.5 * L, 0, 0])
                links.append(plant.RegisterCollisionGeometry(
                    body, X, _Capsule(link_radius, L), f"link{i + 1}", ProximityProperties()))
        self._object_ids = []
        for i, o in enumerate(self.objects):
            shape, X_OG = _shape(o)
            props = ProximityProperties()
            AddContactMaterial(dissipation=o.hunt_crossley_dissipation,
                               point_stiffness=o.point_contact_stiffness, properties=props)
            try:
                gid = plant.RegisterCollisionGeometry(
                    plant.world_body(), o.rigid_pose.multiply(X_OG), shape,
                    f"object{i}:{object_label(i, o)}", props)
            except RuntimeError as e:  # an unreadable mesh
                raise ConfigError(f"objects[{i}]: {' '.join(str(e).split())}") from None
            self._object_ids.append(gid)
        plant.Finalize()
        self.plant, self.scene_graph = plant, sg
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
        self._link_ids = links
        self._num_links = len(links)
        self._X_BG = []
        for g in links:  # each link geometry's fixed pose in its body's frame
            X = inspector.GetPoseInFrame(g)
            self._X_BG.append((X.rotation().matrix(), X.translation()))
        # links never collide with each other (only with the objects)
        sg.collision_filter_manager(self._sgc).Apply(
            CollisionFilterDeclaration().ExcludeWithin(GeometrySet(links)))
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
        # the constant columns of each pair's row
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
        self._world = plant.world_frame()

    # ------------------------------------------------------------------ the queries
    def _query(self, q):
        """``(q, found)``: per pair within the margin ``(pair, depth, n, p_W, J)`` (the
        normal out of the object, the witness point on the link, the depth's gradient)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n,):
            raise ConfigError(f"ProxyGeometry: q has shape {q.shape}, expected ({self.n},)")
        plant, pc = self.plant, self._pc
        plant.SetPositions(pc, q)
        qo = self.scene_graph.get_query_output_port().Eval(self._sgc)
        link_of, obj_of, X_BG = self._link_index, self._obj_index, self._X_BG
        hits = []
        for r in qo.ComputeSignedDistancePairwiseClosestPoints(self.margin):
            a, b = r.id_A, r.id_B
            li = link_of.get(a)
            if li is not None:
                oi, n_out, p_G = obj_of.get(b), r.nhat_BA_W, r.p_ACa
            else:
                li, oi, n_out, p_G = link_of.get(b), obj_of.get(a), -r.nhat_BA_W, r.p_BCb
            if li is None or oi is None:
                continue
            R, p = X_BG[li]
            hits.append((oi * self._num_links + li, -r.distance, n_out, R @ p_G + p, li))
        found = []
        for body, lis in self._bodies_of_links.items():
            mine = [h for h in hits if h[4] in lis]
            if not mine:
                continue
            p_B = np.array([h[3] for h in mine]).T
            Jv = plant.CalcJacobianTranslationalVelocity(
                pc, JacobianWrtVariable.kV, body.body_frame(), p_B, self._world, self._world)
            X_WB = plant.EvalBodyPoseInWorld(pc, body)
            p_W = X_WB.multiply(p_B)
            for k, (pair, depth, n_out, _, _) in enumerate(mine):
                found.append((pair, depth, n_out, p_W[:, k], -(n_out @ Jv[3 * k : 3 * k + 3])))
        return q, found

    def rows(self, q) -> np.ndarray:
        """The contact rows at ``q`` (one per pair, columns ``W_*`` of
        :mod:`vtc_drake.equations`): the gap linearised at ``q``."""
        q, found = self._query(q)
        t = self._const.copy()
        for pair, depth, _, _, Jrow in found:
            t[pair, kernels.W_J:] = Jrow
            t[pair, kernels.W_G0] = Jrow @ q - depth
            t[pair, kernels.W_B] = self._stiff[pair] * self._hc[pair] * max(depth, 0.0)
        return t

    def inert_rows(self) -> np.ndarray:
        """Every pair's row as if no object were near (never engaged)."""
        return self._const.copy()

    def contacts(self, q) -> list[Contact]:
        """The pairs within the margin at ``q``, as :class:`Contact` records."""
        _, found = self._query(q)
        return [Contact(pair, self.pairs[pair][0], self.link_names[self.pairs[pair][1]],
                        float(depth), n_out, np.asarray(p_W), Jrow)
                for pair, depth, n_out, p_W, Jrow in found]

    def pair_label(self, pair: int) -> str:
        oi, li = self.pairs[pair]
        return f"{object_label(oi, self.objects[oi])}/{self.link_names[li]}"


def num_link_geometries(arm) -> int:
    """How many collision geometries the proxy ``arm`` has: one capsule per link of a planar
    chain, a model file's own collision elements."""
    if not arm.model_file:
        return len(arm.lengths)
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(0.0)
    from pydrake.geometry import SceneGraph

    sg = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(sg)
    Parser(plant).AddModels(str(arm.resolved_model_file()))
    return sum(len(plant.GetCollisionGeometriesForBody(plant.get_body(BodyIndex(b))))
               for b in range(1, plant.num_bodies()))


def scenario_geometry(s) -> ProxyGeometry | None:
    """The :class:`ProxyGeometry` of a scenario (None without objects)."""
    if not s.objects:
        return None
    return ProxyGeometry(s.proxy.arm, s.objects, link_radius=s.proxy.link_radius,
                         margin=s.proxy.contact_margin, period=s.period)


def check_scenario_geometry(s) -> None:
    """The objects build in SceneGraph, and none overlaps the proxy at its start: errors name
    the object."""
    g = scenario_geometry(s)
    bad = [c for c in g.contacts(s.proxy.q0) if c.depth > 0.0]
    if bad:
        raise ConfigError("\n".join(
            f"objects[{c.obj}] ({object_label(c.obj, s.objects[c.obj])}) overlaps the proxy's "
            f"{c.link} at the start (proxy.q0 = {list(s.proxy.q0)}): depth {c.depth:.3g} m; "
            "move the object or the start" for c in bad))
