"""Meshcat scene of the haptic device and the virtual proxy as two planar serial arms.

The scene is drawn with `pydrake.geometry.Meshcat` directly (no MultibodyPlant): both arms lie
in the horizontal plane (Drake's world x-y plane, z up) with their bases at the origin. The
forward kinematics is the planar serial chain

    θ_i = Σ_{j≤i} q_j,        p_{i+1} = p_i + l_i (cos θ_i, sin θ_i),    p_0 = 0,

computed here from the link lengths (`planar_forward_kinematics`).

The virtual proxy is usually much larger than the device (the paper's device has links
(0.1356, 0.0877) m, its proxy (1.356, 0.877) m). The device is therefore drawn **scaled up** by
``device_scale`` (by default the ratio of the total link lengths, 10 for the paper), so that the
two arms overlap when the joint angles agree and the coordination error q_device - q_proxy shows
as the visible gap between them. Only the drawing is scaled: joint angles are shown as they are.

Colours: device blue and opaque, proxy orange and semi-transparent, joint-space walls grey with a
light red wedge on their "inside" (penetrated) side, contact torques as red arrows on the proxy.

Scene paths (``prefix`` defaults to ``"vtc"``)::

    /vtc                       root, lifted slightly above the grid
    /vtc/base                  the common base
    /vtc/device/link{i}        device link i frame (at joint i, x along the link), with
    /vtc/device/link{i}/body   its box and
    /vtc/device/link{i}/joint  its joint cylinder
    /vtc/proxy/link{i}...      the same for the proxy, plus
    /vtc/proxy/force{i}        arrow of the contact torque on proxy joint i (hidden when zero)
    /vtc/walls/wall{k}         wall k of the ``walls`` argument

Typical use::

    meshcat = start_meshcat()
    scene = ArmScene(meshcat, device_lengths=(0.1356, 0.0877), proxy_lengths=(1.356, 0.877),
                     walls=[(0, 0.3, +1)])
    record_html(scene, t, q_device, q_proxy, tau_contact, "out/contact.html")
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pydrake.geometry import Box, Cylinder, Meshcat, MeshcatCone, MeshcatParams, Rgba
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from vtc_drake.files import atomic_write_text
from vtc_drake.systems.common import NO_TIME_DERIVATIVES

__all__ = [
    "DEVICE_RGBA",
    "FORCE_RGBA",
    "PROXY_RGBA",
    "ArmScene",
    "animate_live",
    "planar_forward_kinematics",
    "record_html",
    "start_meshcat",
    "LiveVisualizer",
    "GeometryScene",
    "record_result_html",
]

#: Device arm colour (opaque blue).
DEVICE_RGBA = Rgba(0.10, 0.38, 0.80, 1.0)
#: Proxy arm colour (semi-transparent orange).
PROXY_RGBA = Rgba(1.00, 0.55, 0.10, 0.45)
#: Contact-torque arrow colour (red).
FORCE_RGBA = Rgba(0.85, 0.10, 0.10, 1.0)
#: the hand's intended configuration (a thin green arm)
HAND_RGBA = Rgba(0.10, 0.62, 0.35, 0.8)
_WALL_RGBA = Rgba(0.25, 0.25, 0.25, 1.0)
_WALL_INSIDE_RGBA = Rgba(0.90, 0.20, 0.20, 0.22)
_JOINT_RGBA = Rgba(0.15, 0.15, 0.15, 1.0)

_FORCE_EPS = 1e-9  # |torque| at or below this hides the arrow


def start_meshcat(port: int | None = None) -> Meshcat:
    """Start a Meshcat server that listens on localhost only.

    The server binds to ``localhost`` (not to all interfaces, which is Drake's default
    ``host="*"``), so the viewer is reachable only from this machine, and the URL it prints and
    returns from ``web_url()`` is ``http://localhost:<port>``. To view it from another machine,
    forward the port (e.g. ``ssh -L 7000:localhost:7000 host``).

    Parameters
    ----------
    port : int, optional
        TCP port. Default None lets Drake pick the first free port from 7000 upwards.

    Returns
    -------
    pydrake.geometry.Meshcat
    """
    if port is not None and (
        isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535
    ):
        raise ValueError(f"port={port!r} must be None or an integer in 1..65535")
    params = MeshcatParams(host="localhost", port=port, web_url_pattern="http://localhost:{port}")
    return Meshcat(params)


def planar_forward_kinematics(
    lengths: Sequence[float] | np.ndarray, q: Sequence[float] | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions and absolute link angles of a planar serial chain based at the origin.

    Parameters
    ----------
    lengths : array_like, shape (n,)
        Link lengths [m].
    q : array_like, shape (n,)
        Relative joint angles [rad].

    Returns
    -------
    points : numpy.ndarray, shape (n + 1, 2)
        ``points[i]`` is joint i (``points[0]`` the base at the origin), ``points[n]`` the tip.
    theta : numpy.ndarray, shape (n,)
        Absolute link angles ``theta[i] = q[0] + ... + q[i]``.
    """
    lengths = np.asarray(lengths, dtype=float)
    q = np.asarray(q, dtype=float)
    if lengths.ndim != 1 or q.shape != lengths.shape:
        raise ValueError(f"q must have shape {lengths.shape}, got {q.shape}")
    theta = np.cumsum(q)
    steps = lengths[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    points = np.vstack([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
    return points, theta


def _lengths(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D sequence, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name}={arr.tolist()} must be finite and positive")
    return arr


def _vector(value, name: str, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")
    return arr


def _pose(x: float, y: float, z: float, yaw: float) -> RigidTransform:
    return RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, z])


def _wedge(radius: float, a0: float, a1: float, segments: int = 16):
    """Vertices (3, m) and faces (3, k) of a flat circular sector from angle a0 to a1."""
    angles = np.linspace(a0, a1, segments + 1)
    verts = np.zeros((3, segments + 2))
    verts[0, 1:] = radius * np.cos(angles)
    verts[1, 1:] = radius * np.sin(angles)
    faces = np.array([[0, k, k + 1] for k in range(1, segments + 1)], dtype=np.int32).T
    return np.asfortranarray(verts), np.asfortranarray(faces)


class ArmScene:
    """Device and proxy planar arms, joint-space walls and contact-torque arrows in Meshcat.

    Parameters
    ----------
    meshcat : pydrake.geometry.Meshcat
        Viewer to draw into (e.g. from `start_meshcat`).
    device_lengths : array_like, shape (n,)
        Device link lengths [m].
    proxy_lengths : array_like, shape (n,)
        Proxy link lengths [m].
    device_scale : float, optional
        Factor applied to the device's drawing so that it overlaps the proxy. Default
        ``sum(proxy_lengths) / sum(device_lengths)``. Use 1.0 to draw the device at true size.
    walls : sequence of (int, float, int), optional
        Joint-space walls ``(joint, position [rad], side)``; ``side = +1`` means joint angles
        above ``position`` are inside the wall, ``-1`` below. A wall on joint 0 is drawn as a
        ray from the base at angle ``position`` (fixed in the world); a wall on joint j > 0 as a
        short ray at the proxy's joint j, at ``position`` relative to link j - 1 (it moves with
        the proxy). A light red wedge marks the inside.
    prefix : str, optional
        Root path of the scene in the Meshcat tree (no slashes). Default ``"vtc"``.
    force_scale : float, optional
        Arrow length per unit contact torque [m / (N m)]. Default 1.0. Arrows are clipped to the
        proxy's total length.
    set_camera : bool, optional
        Point the viewer's camera at the arms' workspace (default True).
    view : str, optional
        ``"oblique"`` (default: from the front, above) or ``"top"`` (straight down on the
        plane of a planar arm).
    hand_target : bool, optional
        Also draw the hand's intended configuration q_h(t) (the set-point its impedance pulls
        the device towards) as a thin green arm of the proxy's lengths (``set_pose(...,
        q_hand=...)``).

    Notes
    -----
    Contact torques are joint-space: the arrow for ``contact_force[i]`` sits at the middle of
    proxy link i, perpendicular to it, pointing in the direction the torque turns the link
    (counter-clockwise for positive values), with length ``force_scale * |contact_force[i]|``.
    """

    def __init__(
        self,
        meshcat: Meshcat,
        *,
        device_lengths: Sequence[float] | np.ndarray,
        proxy_lengths: Sequence[float] | np.ndarray,
        device_scale: float | None = None,
        walls: Sequence[tuple[int, float, int]] = (),
        prefix: str = "vtc",
        force_scale: float = 1.0,
        set_camera: bool = True,
        view: str = "oblique",
        hand_target: bool = False,
    ) -> None:
        if not isinstance(meshcat, Meshcat):
            raise TypeError(f"meshcat must be a pydrake.geometry.Meshcat, got {type(meshcat)}")
        self._meshcat = meshcat
        self._device_lengths = _lengths(device_lengths, "device_lengths")
        self._proxy_lengths = _lengths(proxy_lengths, "proxy_lengths")
        n = self._device_lengths.size
        if self._proxy_lengths.size != n:
            raise ValueError(
                f"proxy_lengths has {self._proxy_lengths.size} links but device_lengths has {n}"
            )
        self._n = n
        total = float(self._proxy_lengths.sum())
        if device_scale is None:
            device_scale = total / float(self._device_lengths.sum())
        device_scale = float(device_scale)
        if not (math.isfinite(device_scale) and device_scale > 0):
            raise ValueError(f"device_scale={device_scale!r} must be finite and positive")
        self._device_scale = device_scale
        force_scale = float(force_scale)
        if not (math.isfinite(force_scale) and force_scale > 0):
            raise ValueError(f"force_scale={force_scale!r} must be finite and positive")
        self._force_scale = force_scale
        if not isinstance(prefix, str) or not prefix or "/" in prefix:
            raise ValueError(f"prefix={prefix!r} must be a non-empty name without '/'")
        self._prefix = prefix
        self._walls = self._check_walls(walls)
        self._hand = bool(hand_target)
        self._total = total
        self._width = 0.04 * total  # proxy link width
        self._height = 0.025 * total  # proxy link thickness
        self._max_arrow = total
        self._draw()
        if view not in ("oblique", "top"):
            raise ValueError(f"view={view!r} must be 'oblique' or 'top'")
        if set_camera:
            eye = ([0.3 * total, -0.3 * total, 1.0 * total] if view == "oblique" else
                   [0.3 * total, 0.35 * total - 1e-3 * total, 2.2 * total])  # straight down
            self._meshcat.SetCameraPose(camera_in_world=eye,
                                        target_in_world=[0.3 * total, 0.35 * total, 0.0])

    # ---------------------------------------------------------------- properties

    @property
    def meshcat(self) -> Meshcat:
        """The Meshcat instance drawn into."""
        return self._meshcat

    @property
    def draws_hand(self) -> bool:
        """Whether the hand's intended configuration is drawn."""
        return self._hand

    @property
    def num_joints(self) -> int:
        """Number of joints n of each arm."""
        return self._n

    @property
    def device_scale(self) -> float:
        """Scale applied to the device's drawing."""
        return self._device_scale

    @property
    def walls(self) -> tuple[tuple[int, float, int], ...]:
        """The validated walls ``(joint, position, side)``."""
        return self._walls

    def path(self, *parts: str) -> str:
        """Meshcat path below the scene root, e.g. ``scene.path("device", "link0")``."""
        return "/".join([f"/{self._prefix}", *parts])

    # ---------------------------------------------------------------- construction

    def _check_walls(self, walls) -> tuple[tuple[int, float, int], ...]:
        out = []
        for k, wall in enumerate(walls):
            try:
                joint, position, side = wall
            except (TypeError, ValueError):
                raise ValueError(
                    f"walls[{k}]={wall!r} must be a (joint, position, side) triple"
                ) from None
            if isinstance(joint, bool) or int(joint) != joint or not 0 <= int(joint) < self._n:
                raise ValueError(
                    f"walls[{k}] joint={joint!r} must be an integer in 0..{self._n - 1}"
                )
            position = float(position)
            if not math.isfinite(position):
                raise ValueError(f"walls[{k}] position={position!r} must be finite")
            if side not in (1, -1):
                raise ValueError(f"walls[{k}] side={side!r} must be +1 or -1")
            out.append((int(joint), position, int(side)))
        return tuple(out)

    def _draw(self) -> None:
        mc = self._meshcat
        w, h = self._width, self._height
        mc.Delete(self.path())
        # Lift the whole scene so the links sit on top of the ground grid.
        mc.SetTransform(self.path(), RigidTransform([0.0, 0.0, 0.75 * h]))
        mc.SetObject(self.path("base"), Cylinder(0.9 * w, 0.6 * h), _JOINT_RGBA)
        mc.SetTransform(self.path("base"), RigidTransform([0.0, 0.0, -0.6 * h]))
        arms = (
            ("device", self._device_lengths * self._device_scale, DEVICE_RGBA, 0.45, 0.7),
            ("proxy", self._proxy_lengths, PROXY_RGBA, 1.0, 1.0),
        ) + ((("hand", self._proxy_lengths, HAND_RGBA, 0.25, 0.4),) if self._hand else ())
        for name, lengths, rgba, wf, hf in arms:
            for i, length in enumerate(lengths):
                link = self.path(name, f"link{i}")
                mc.SetObject(f"{link}/body", Box(float(length), wf * w, hf * h), rgba)
                mc.SetTransform(f"{link}/body", RigidTransform([0.5 * float(length), 0.0, 0.0]))
                joint_rgba = _JOINT_RGBA if name == "device" else rgba
                mc.SetObject(f"{link}/joint", Cylinder(0.6 * wf * w, 1.3 * hf * h), joint_rgba)
        # Contact-torque arrows: force{i} is placed and oriented per frame (local +z along the
        # arrow); force{i}/shaft is scaled along z (its child is a unit-length cylinder from 0 to
        # 1) and force{i}/head is moved to the shaft's end.
        head = 0.5 * w
        for i in range(self._n):
            arrow = self.path("proxy", f"force{i}")
            mc.SetObject(f"{arrow}/shaft/cylinder", Cylinder(0.12 * w, 1.0), FORCE_RGBA)
            mc.SetTransform(f"{arrow}/shaft/cylinder", RigidTransform([0.0, 0.0, 0.5]))
            mc.SetObject(f"{arrow}/head/cone", MeshcatCone(head, 0.3 * w, 0.3 * w), FORCE_RGBA)
            # MeshcatCone has its tip at the origin and its base at z = height: flip it so the
            # tip points along +z and sits at z = height (head frame at the shaft's end).
            mc.SetTransform(
                f"{arrow}/head/cone",
                RigidTransform(RotationMatrix.MakeXRotation(math.pi), [0.0, 0.0, head]),
            )
            mc.SetProperty(arrow, "visible", False)
        # Walls.
        ray_world = 1.15 * self._total
        for k, (joint, position, side) in enumerate(self._walls):
            wall = self.path("walls", f"wall{k}")
            ray = ray_world if joint == 0 else 0.45 * float(self._proxy_lengths[joint])
            mc.SetObject(f"{wall}/plane", Box(ray, 0.15 * w, 1.6 * h), _WALL_RGBA)
            mc.SetTransform(
                f"{wall}/plane",
                _pose(
                    0.5 * ray * math.cos(position), 0.5 * ray * math.sin(position), 0.0, position
                ),
            )
            verts, faces = _wedge(ray, position, position + side * 0.35)
            mc.SetTriangleMesh(f"{wall}/inside", verts, faces, _WALL_INSIDE_RGBA)
            mc.SetTransform(f"{wall}/inside", RigidTransform([0.0, 0.0, -0.5 * h]))

    # ---------------------------------------------------------------- per frame

    def set_pose(
        self,
        q_device: Sequence[float] | np.ndarray,
        q_proxy: Sequence[float] | np.ndarray,
        contact_force: Sequence[float] | np.ndarray | None = None,
        *,
        q_hand: Sequence[float] | np.ndarray | None = None,
        time_in_recording: float | None = None,
    ) -> None:
        """Move both arms (and moving walls and arrows) to the given joint angles.

        Parameters
        ----------
        q_device, q_proxy : array_like, shape (n,)
            Joint angles [rad] of the device and of the proxy.
        contact_force : array_like, shape (n,), optional
            Contact (wall) torque on each proxy joint [N m]; None or zeros hide the arrows.
        q_hand : array_like, shape (n,), optional
            The hand's intended configuration (drawn with ``hand_target``).
        time_in_recording : float, optional
            Passed to ``Meshcat.SetTransform`` / ``SetProperty``: when Meshcat is recording,
            the frame is stored at this time [s].
        """
        n = self._n
        qd = _vector(q_device, "q_device", n)
        qp = _vector(q_proxy, "q_proxy", n)
        f = np.zeros(n) if contact_force is None else _vector(contact_force, "contact_force", n)
        if time_in_recording is not None:
            time_in_recording = float(time_in_recording)
            if not (math.isfinite(time_in_recording) and time_in_recording >= 0):
                raise ValueError(
                    f"time_in_recording={time_in_recording!r} must be finite and non-negative"
                )
        mc = self._meshcat
        tr = time_in_recording
        arms = [("device", self._device_lengths * self._device_scale, qd),
                ("proxy", self._proxy_lengths, qp)]
        if self._hand and q_hand is not None:
            arms.append(("hand", self._proxy_lengths, _vector(q_hand, "q_hand", n)))
        for name, lengths, q in arms:
            points, theta = planar_forward_kinematics(lengths, q)
            for i in range(n):
                X = _pose(points[i, 0], points[i, 1], 0.0, theta[i])
                mc.SetTransform(self.path(name, f"link{i}"), X, tr)
            if name == "proxy":
                proxy_points, proxy_theta = points, theta
        for i in range(n):
            arrow = self.path("proxy", f"force{i}")
            visible = bool(abs(f[i]) > _FORCE_EPS)
            mc.SetProperty(arrow, "visible", visible, tr)
            if not visible:
                continue
            length = min(self._force_scale * abs(f[i]), self._max_arrow)
            mid = 0.5 * (proxy_points[i] + proxy_points[i + 1])
            # Counter-clockwise normal of the link for a positive torque.
            direction = proxy_theta[i] + (0.5 * math.pi if f[i] > 0 else -0.5 * math.pi)
            # Frame with local +z along `direction` in the horizontal plane.
            R = RotationMatrix.MakeZRotation(direction) @ RotationMatrix.MakeYRotation(
                0.5 * math.pi
            )
            mc.SetTransform(arrow, RigidTransform(R, [mid[0], mid[1], 0.6 * self._height]), tr)
            mc.SetProperty(f"{arrow}/shaft", "scale", [1.0, 1.0, float(length)], tr)
            mc.SetTransform(f"{arrow}/head", RigidTransform([0.0, 0.0, float(length)]), tr)
        for k, (joint, _position, _side) in enumerate(self._walls):
            if joint == 0:
                continue
            p = proxy_points[joint]
            X = _pose(p[0], p[1], 0.0, proxy_theta[joint - 1])
            mc.SetTransform(self.path("walls", f"wall{k}"), X, tr)


# -------------------------------------------------------------------- logs


def _check_log(scene: ArmScene, t, q_device, q_proxy, contact_force):
    if not isinstance(scene, ArmScene):
        raise TypeError(f"scene must be an ArmScene, got {type(scene)}")
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"t must be a non-empty 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("t must be finite (found NaN or inf)")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("t must be strictly increasing")
    shape = (t.size, scene.num_joints)
    arrays = []
    for name, value in (
        ("q_device", q_device),
        ("q_proxy", q_proxy),
        ("contact_force", contact_force),
    ):
        if value is None and name == "contact_force":
            arrays.append(None)
            continue
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 1 and scene.num_joints == 1:
            arr = arr[:, None]
        if arr.shape != shape:
            raise ValueError(f"{name} must have shape (len(t), n) = {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite (found NaN or inf)")
        arrays.append(arr)
    return t, *arrays


def _check_fps(fps) -> float:
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps={fps!r} must be finite and positive")
    return fps


def _frame_indices(t: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Frame times (relative to t[0]) at `fps` and the index of the latest sample at each."""
    duration = float(t[-1] - t[0])
    n_frames = math.floor(duration * fps + 1e-9) + 1
    frame_t = np.arange(n_frames) / fps
    idx = np.searchsorted(t - t[0], frame_t + 1e-12, side="right") - 1
    return frame_t, np.clip(idx, 0, t.size - 1)


def record_html(
    scene: ArmScene,
    t: np.ndarray,
    q_device: np.ndarray,
    q_proxy: np.ndarray,
    contact_force: np.ndarray | None,
    path: str | os.PathLike,
    *,
    fps: float = 30,
    geometry: "GeometryScene | None" = None,
    contact_rows: np.ndarray | None = None,
    title: str | None = None,
    q_hand: np.ndarray | None = None,
) -> Path:
    """Record a logged motion as a Meshcat animation and save it as a self-contained HTML file.

    The log (e.g. 1 kHz) is sampled at the recording's frame rate (sample-and-hold: each frame
    shows the latest sample at or before its time). The recording starts at ``t[0]``, which is
    time 0 of the animation. The saved page (``Meshcat.StaticHtml()``, about 2 MB, mostly the
    viewer's JavaScript) replays offline in a browser, with play/pause under
    "Animations" in the controls.

    Parameters
    ----------
    scene : ArmScene
        The scene to animate; its Meshcat's previous recording is discarded.
    t : numpy.ndarray, shape (N,)
        Sample times [s], strictly increasing.
    q_device, q_proxy : numpy.ndarray, shape (N, n)
        Joint angles [rad].
    contact_force : numpy.ndarray, shape (N, n), or None
        Contact torques on the proxy joints [N m].
    path : str or os.PathLike
        Output HTML file; written atomically, parent directories created.
    fps : float, optional
        Frames per second of the recording. Default 30.
    geometry : GeometryScene, optional
        Also draw the proxy's geometry and the objects (same meshcat), with the contact
        rows' normal forces ``contact_rows`` (N, rows) as arrows.
    q_hand : numpy.ndarray, shape (N, n), optional
        The hand's intended configuration at each sample (drawn when the scene has
        ``hand_target``).
    title : str, optional
        The page's title (the browser tab) and heading of its legend (default "vtc-drake
        replay"). The page carries a legend of what is drawn: device, proxy, wall (inside),
        contact force, and with ``geometry`` the objects.

    Returns
    -------
    pathlib.Path
        `path`.
    """
    t, qd, qp, f = _check_log(scene, t, q_device, q_proxy, contact_force)
    if geometry is not None and contact_rows is not None and len(contact_rows) != len(t):
        raise ValueError(f"contact_rows has {len(contact_rows)} rows, t has {len(t)}")
    fps = _check_fps(fps)
    path = Path(path)
    if not path.name:
        raise ValueError(f"path={str(path)!r} must name a file")
    mc = scene.meshcat
    frame_t, idx = _frame_indices(t, fps)

    def force(k: int):
        return None if f is None else f[k]

    # The live (and hence static) scene shows the first sample when the animation is not playing.
    def rows(k: int):
        return None if contact_rows is None else contact_rows[k]

    if q_hand is not None and np.shape(q_hand) != qd.shape:
        raise ValueError(f"q_hand has shape {np.shape(q_hand)}, expected {qd.shape}")

    def hand(k: int):
        return None if q_hand is None else q_hand[k]

    scene.set_pose(qd[0], qp[0], force(0), q_hand=hand(0))
    if geometry is not None:
        geometry.set_pose(qp[0], rows(0))
    mc.DeleteRecording()
    mc.StartRecording(frames_per_second=fps, set_visualizations_while_recording=False)
    try:
        for time_k, k in zip(frame_t, idx):
            scene.set_pose(qd[k], qp[k], force(k), q_hand=hand(k),
                           time_in_recording=float(time_k))
            if geometry is not None:
                geometry.set_pose(qp[k], rows(k), time_in_recording=float(time_k))
    finally:
        mc.StopRecording()
    mc.PublishRecording()
    html = with_legend(mc.StaticHtml(), title or "vtc-drake replay",
                       legend_entries(scene, geometry is not None))

    atomic_write_text(path, html)
    return path


def _css(rgba: Rgba) -> str:
    return (f"rgba({int(255 * rgba.r())}, {int(255 * rgba.g())}, {int(255 * rgba.b())}, "
            f"{max(rgba.a(), 0.6):.2f})")


def legend_entries(scene: "ArmScene", objects: bool = False) -> list[tuple[str, str]]:
    """``(label, css colour)`` of what a scene draws, for a page's legend."""
    out = [("device (scaled onto the proxy)", _css(DEVICE_RGBA)),
           ("proxy", _css(PROXY_RGBA))]
    if scene.draws_hand:
        out.append(("the hand's target q_h(t)", _css(HAND_RGBA)))
    if scene.walls:
        out += [("wall", _css(_WALL_RGBA)), ("inside the wall", _css(_WALL_INSIDE_RGBA))]
    out.append(("contact force (arrow)", _css(FORCE_RGBA)))
    if objects:
        from vtc_drake.models.geometry import LINK_RGBA, OBJECT_RGBA

        out += [("objects", _css(OBJECT_RGBA)),
                ("the proxy's collision geometry", _css(LINK_RGBA))]
    return out


def _render(name: str, **ctx) -> str:
    from vtc_drake.output.pages import render

    return render(Path(__file__).parent / "templates", name, **ctx)


def live_page(url: str, title: str, entries: Sequence[tuple[str, str]]) -> str:
    """A page showing the live meshcat scene at ``url`` (an iframe) under ``title``, with the
    legend of :func:`with_legend`: Drake's live page has no room for either.

    The title and the legend are a bar along the top; the scene fills the rest of the window
    (a column flex layout over the whole viewport, so the iframe never falls back to a
    browser's default 300 × 150 px)."""
    return _render("live.html.j2", url=url, title=title, entries=list(entries))


def write_live_page(meshcat: Meshcat, title: str, entries: Sequence[tuple[str, str]],
                    copy_to: str | os.PathLike | None = None) -> Path:
    """Write :func:`live_page` of ``meshcat`` where a browser can open it while the run goes
    on, and return that path: ``<tempdir>/vtc-drake-<user>/live-<port>.html`` (the page only
    wraps meshcat's address, so it is the same wherever it is; a run's own folder is not there
    until the run ends). ``copy_to``: also write it there (the copy kept with the run)."""
    import getpass
    import tempfile
    from urllib.parse import urlparse

    page = live_page(meshcat.web_url(), title, entries)
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = str(os.getuid()) if hasattr(os, "getuid") else "user"
    folder = Path(tempfile.gettempdir()) / f"vtc-drake-{user}"
    folder.mkdir(mode=0o700, exist_ok=True)
    port = urlparse(meshcat.web_url()).port or meshcat.port()
    path = atomic_write_text(folder / f"live-{port}.html", page)
    if copy_to is not None:
        atomic_write_text(Path(copy_to), page)
    return Path(path)


def wait_for_browser(meshcat: Meshcat, *, timeout: float = 600.0, poll: float = 0.05) -> None:
    """Return when a browser has connected to ``meshcat``; :class:`TimeoutError` after
    ``timeout`` seconds without one."""
    start = time.monotonic()
    while meshcat.GetNumActiveConnections() == 0:
        if time.monotonic() - start > timeout:
            raise TimeoutError(f"no browser connected to {meshcat.web_url()} within "
                               f"{timeout:g} s")
        time.sleep(poll)


def with_legend(page: str, title: str, entries: Sequence[tuple[str, str]]) -> str:
    """A meshcat page with ``title`` as its <title> and a legend box (top left) listing
    ``entries``."""
    box = _render("legend.html.j2", title=title, entries=list(entries))
    head = _render("title.html.j2", title=title)
    if "<title>" in page:
        start, stop = page.index("<title>"), page.index("</title>") + len("</title>")
        page = page[:start] + head + page[stop:]
    else:
        page = page.replace("<head>", "<head>" + head, 1)
    i = page.rfind("</body>")
    return page[:i] + box + page[i:] if i >= 0 else page + box


def animate_live(
    scene: ArmScene,
    t: np.ndarray,
    q_device: np.ndarray,
    q_proxy: np.ndarray,
    contact_force: np.ndarray | None,
    *,
    realtime_rate: float = 1.0,
    fps: float = 30,
) -> None:
    """Play a logged motion in the live viewer, sleeping between frames.

    Parameters
    ----------
    scene : ArmScene
        The scene to animate.
    t, q_device, q_proxy, contact_force
        As for `record_html`.
    realtime_rate : float, optional
        Playback speed relative to real time (0.5 = half speed). Default 1.0.
    fps : float, optional
        Frames sent per second of log time. Default 30.
    """
    t, qd, qp, f = _check_log(scene, t, q_device, q_proxy, contact_force)
    fps = _check_fps(fps)
    realtime_rate = float(realtime_rate)
    if not (math.isfinite(realtime_rate) and realtime_rate > 0):
        raise ValueError(f"realtime_rate={realtime_rate!r} must be finite and positive")
    frame_t, idx = _frame_indices(t, fps)
    start = time.perf_counter()
    for time_k, k in zip(frame_t, idx):
        delay = start + time_k / realtime_rate - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        scene.set_pose(qd[k], qp[k], None if f is None else f[k])
        scene.meshcat.SetSimulationTime(float(t[k]))


class GeometryScene:
    """The proxy's collision geometry and the scenario's objects as SceneGraph holds them,
    drawn by Drake's ``MeshcatVisualizer`` (proximity role: what is touched is what is drawn),
    with each (object, link) pair's contact force ``λ n`` as a red arrow at its contact point.

    Scene paths: ``/{prefix}/...`` MeshcatVisualizer's tree (the proxy's links, the objects,
    under their SceneGraph names ``object{i}:{label}``), ``/{prefix}_contacts/pair{p}`` the
    arrow of pair ``p`` (:attr:`~vtc_drake.models.geometry.ProxyGeometry.pairs`), hidden when the
    pair does not push. Arrow length: ``force_scale`` metres per newton (default: a quarter of
    the proxy's reach for the force of a 1 cm penetration of the stiffest object), at most half
    the reach. The camera looks at the proxy and the objects. For an arm from a model file
    (URDF/SDFormat) the planar :class:`ArmScene` is hidden: the proxy is drawn from its
    geometry here, and the device is not drawn.
    """

    def __init__(self, meshcat: Meshcat, scenario, *, prefix: str = "vtc/geometry",
                 force_scale: float | None = None):
        from vtc_drake.models.geometry import ProxyGeometry

        s = scenario
        self._meshcat = meshcat
        self.prefix = prefix
        self.geometry = ProxyGeometry(s.proxy.arm, s.objects, link_radius=s.proxy.link_radius,
                                      margin=s.proxy.contact_margin, period=s.period,
                                      meshcat=meshcat, meshcat_prefix=prefix)
        self._walls = len(s.walls)
        reach = self.geometry.reach()
        self._max = 0.5 * reach
        k = max(o.point_contact_stiffness for o in s.objects)
        self._scale = float(force_scale) if force_scale is not None else \
            0.25 * reach / max(k * 0.01, 1e-9)
        # look at the proxy and the objects: a planar arm from above, a 3-D one from aside
        centres = [np.asarray(o.pose.translation, float) for o in s.objects]
        target = 0.5 * np.mean(centres, axis=0)
        planar = not (s.proxy.arm.model_file or s.device.arm.model_file)
        eye = [0.0, -0.25, 1.4] if planar else [1.1, -1.5, 0.6]
        meshcat.SetCameraPose(target + reach * np.array(eye), target)
        if s.proxy.arm.model_file or s.device.arm.model_file:
            # a planar drawing of a model file's arm means nothing: the proxy is drawn from
            # its geometry here; the device is not drawn
            for part in ("device", "proxy", "base"):
                meshcat.SetProperty(f"/vtc/{part}", "visible", False)
        self._draw_half_spaces(s.objects, reach, planar)
        w = 0.01 * reach
        for p in range(self.geometry.num_rows):
            arrow = self._arrow(p)
            meshcat.SetObject(f"{arrow}/shaft/cylinder", Cylinder(w, 1.0), FORCE_RGBA)
            meshcat.SetTransform(f"{arrow}/shaft/cylinder", RigidTransform([0.0, 0.0, 0.5]))
            meshcat.SetObject(f"{arrow}/head/cone", MeshcatCone(3 * w, 2 * w, 2 * w),
                              FORCE_RGBA)
            meshcat.SetTransform(f"{arrow}/head/cone", RigidTransform(
                RotationMatrix.MakeXRotation(math.pi), [0.0, 0.0, 3 * w]))
            meshcat.SetProperty(arrow, "visible", False)

    def _arrow(self, pair: int) -> str:
        return f"/{self.prefix}_contacts/pair{pair}"

    def _draw_half_spaces(self, objects, reach: float, planar: bool) -> None:
        """Meshcat draws no ``HalfSpace`` (Drake's visualizer skips it with a warning): each
        is drawn here as a thin box (``0.02 reach`` thick) in the plane, its top face on the
        plane and the box on the solid side (``z ≤ 0`` of the pose), centred on the foot of
        the perpendicular from the arm's base (the world origin) and ``2 reach`` wide, so it
        covers every point of the plane the arm reaches. For a planar arm (in the world's x-y
        plane) a wall across that plane is drawn ``0.3 reach`` high (the arm moves at z = 0);
        else the box is square. Paths: ``/{prefix}_half_spaces/object{i}``."""
        from vtc_drake.config import HalfSpace
        from vtc_drake.models.geometry import OBJECT_RGBA

        planes = [(i, o) for i, o in enumerate(objects) if isinstance(o, HalfSpace)]
        if not planes:
            return
        _quiet_half_space_warning()
        thick = 0.02 * reach
        rgba = Rgba(OBJECT_RGBA.r(), OBJECT_RGBA.g(), OBJECT_RGBA.b(), 0.6)
        for i, o in planes:
            X = o.rigid_pose
            u = X.rotation().matrix()[:, 2]
            # in-plane axes: a horizontal (along the wall), b the steepest in the plane
            a = np.cross([0.0, 0.0, 1.0], u)
            a = a / np.linalg.norm(a) if np.linalg.norm(a) > 1e-9 else X.rotation().matrix()[:, 0]
            b = np.cross(u, a)
            height = 0.3 * reach if planar and abs(u[2]) < 0.7 else 2 * reach
            foot = float(u @ X.translation()) * u  # the plane's point nearest the origin
            path = f"/{self.prefix}_half_spaces/object{i}"
            self._meshcat.SetObject(path, Box(2 * reach, height, thick), rgba)
            self._meshcat.SetTransform(path, RigidTransform(
                RotationMatrix(np.column_stack([a, b, u])), foot - 0.5 * thick * u))

    def set_pose(self, q_proxy, contact_force=None, *, time_in_recording=None) -> None:
        """Draw the proxy at ``q_proxy`` and each pair's arrow from ``contact_force``, the
        normal force of every contact row (walls first, as in the proxy's state; None: no
        arrows)."""
        mc, tr = self._meshcat, time_in_recording
        self.geometry.publish(q_proxy, 0.0 if tr is None else float(tr))
        lam = np.zeros(self._walls + self.geometry.num_rows) if contact_force is None \
            else np.asarray(contact_force, dtype=float)
        shown = set()
        for c in self.geometry.contacts(q_proxy):
            f = float(lam[self._walls + c.pair])
            if not f > _FORCE_EPS:
                continue
            shown.add(c.pair)
            arrow = self._arrow(c.pair)
            length = min(self._scale * f, self._max)
            z = c.normal / np.linalg.norm(c.normal)
            x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
            x = x / np.linalg.norm(x)
            R = RotationMatrix(np.column_stack([x, np.cross(z, x), z]))
            mc.SetTransform(arrow, RigidTransform(R, c.point), tr)
            mc.SetProperty(f"{arrow}/shaft", "scale", [1.0, 1.0, float(length)], tr)
            mc.SetTransform(f"{arrow}/head", RigidTransform([0.0, 0.0, float(length)]), tr)
        for p in range(self.geometry.num_rows):
            mc.SetProperty(self._arrow(p), "visible", p in shown, tr)


class _HalfSpaceWarning:
    """Drops Drake's "Meshcat does not display HalfSpace geometry" warning, and only it:
    :class:`GeometryScene` draws the half-spaces itself."""

    @staticmethod
    def filter(record) -> bool:
        return not record.getMessage().startswith("Meshcat does not display HalfSpace")


def _quiet_half_space_warning() -> None:
    import logging

    log = logging.getLogger("drake")
    if not any(isinstance(f, _HalfSpaceWarning) for f in log.filters):
        log.addFilter(_HalfSpaceWarning())


class LiveVisualizer(LeafSystem):
    """Draws the device and proxy in a live :class:`ArmScene` while a diagram simulates.

    A publish-only system (no state): every ``period`` seconds it reads the device state and
    the proxy state and calls :meth:`ArmScene.set_pose` with the proxy's last wall force.

    .. pydrake_system::

        name: LiveVisualizer
        input_ports:
        - device_state
        - proxy_state
    """

    if NO_TIME_DERIVATIVES is not None:  # no continuous state (systems._common)
        DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

    @property
    def scene(self) -> "ArmScene":
        """The :class:`ArmScene` it draws on."""
        return self._scene

    def __init__(self, scene: ArmScene, n: int, device_state_size: int, proxy_layout,
                 *, period: float = 1.0 / 30.0, geometry_scene: "GeometryScene | None" = None,
                 hand=None):
        super().__init__()
        if not period > 0:
            raise ValueError(f"period={period!r} must be > 0")
        self._scene = scene
        self._geometry_scene = geometry_scene
        self._n = int(n)
        self._lay = proxy_layout
        #: the hand's target: ``"port"`` (the ``hand_target`` input), a callable of the time,
        #: or None (not drawn)
        self._hand = hand
        self.device_state_input = self.DeclareVectorInputPort("device_state", device_state_size)
        self.proxy_state_input = self.DeclareVectorInputPort("proxy_state",
                                                             proxy_layout.vector_size)
        if hand == "port":
            self.hand_target_input = self.DeclareVectorInputPort("hand_target", n)
        self.DeclarePeriodicPublishEvent(period_sec=period, offset_sec=0.0, publish=self._draw)
        self.DeclareForcedPublishEvent(self._draw)

    def _draw(self, context):
        xd = self.device_state_input.Eval(context)
        xp = self.proxy_state_input.Eval(context)
        f = xp[self._lay.f_wall]
        q_hand = None
        if self._scene.draws_hand:
            if self._hand == "port":
                q_hand = self.hand_target_input.Eval(context)
            elif self._hand is not None:
                q_hand = self._hand(context.get_time())
        self._scene.set_pose(xd[: self._n], xp[self._lay.q], f if np.any(f) else None,
                             q_hand=q_hand)
        if self._geometry_scene is not None:
            self._geometry_scene.set_pose(xp[self._lay.q], xp[self._lay.lam])


def record_result_html(result, path, *, meshcat: Meshcat | None = None,
                       scene: ArmScene | None = None, fps: float = 30) -> Path:
    """Save a :class:`~vtc_drake.loop.simulate.SimulationResult` as a self-contained meshcat page."""
    s = result.scenario
    if scene is None:
        meshcat = meshcat if meshcat is not None else start_meshcat()
        scene = ArmScene(
            meshcat,
            device_lengths=s.device.arm.draw_lengths(),
            proxy_lengths=s.proxy.arm.draw_lengths(),
            walls=[(w.joint, w.position, w.side) for w in s.walls],
            hand_target=hand_targets(s, result.t) is not None,
        )
    geometry = GeometryScene(scene.meshcat, s) if s.objects else None
    return record_html(scene, result.t, result.q_device, result.q_proxy, result.wall_force,
                       path, fps=fps, geometry=geometry, contact_rows=result.contact_force,
                       title=replay_title(s),
                       q_hand=hand_targets(s, result.t) if scene.draws_hand else None)


def hand_targets(s, t) -> np.ndarray | None:
    """The hand's intended joint configuration q_h at the times ``t`` (an impedance hand in
    joint space), else None."""
    if getattr(s.human, "kind", "") != "impedance":
        return None
    from vtc_drake.systems.human import HandTrajectory

    traj = HandTrajectory(s.human.waypoints, getattr(s.human, "sine", None))
    return np.array([traj(float(tk)) for tk in np.asarray(t, float)])


def replay_title(s) -> str:
    """A replay page's title: the scenario, its coupling and its duration."""
    extra = ""
    if s.coupling.kind == "transparent":
        extra = f", η = {s.coupling.eta:g}"
        if s.coupling.passivity.kind != "none":
            extra += f", {s.coupling.passivity.kind}"
    return f"{s.name}: {s.coupling.kind} coupling{extra}, {s.duration:g} s"
