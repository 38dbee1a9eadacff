"""The Z-width as a frequency envelope: at each frequency, the range of impedance magnitudes
``|Z(jω)|`` the loop renders at the human's port while staying passive, from free space (the
coupling alone) to the stiffest passive wall (the idea of Weir, Peshkin and Colgate's haptic
profile, built here on this project's own models).

What "the impedance of a sampled-data system" means here
--------------------------------------------------------
The loop is periodic in time, not time-invariant: a sinusoidal force at ``ω`` makes the device
move at ``ω`` *and* at every alias ``ω + 2πk/T``. So ``Z(jω)`` is defined on a discrete model of
the port. The one used is the **period-averaged port model** (:func:`port_average_model`): the
human torque ``F_k`` held over ``[t_k, t_k+1)`` (the zero-order-hold model of the hand), and the
output the device's *mean* velocity over that period, ``v̄_k = (q(t_k+1) − q(t_k))/T``. This is
the lifted port model of :func:`~analysis.sampled_loop.linearize.lifted_port_model` averaged over
its sub-steps (N = 1, or the fewest sub-steps a compute delay allows), and

    ``Z(e^{jωT}) = Y(e^{jωT})⁻¹``,  ``Y(z)`` the transfer from ``F_k`` to ``v̄_k``,

an n × n matrix per frequency, for ``0 < ω ≤ π/T``.

Why the mean velocity and not the velocity sampled at the tick (the output of
:func:`~analysis.sampled_loop.loop_passivity.port_system`): for a held force the work over a
period is exactly ``T F_kᵀ v̄_k``, so ``Re Z`` is the power the hand puts in, and a lossless
element stays lossless. A device mass ``M`` alone gives ``Z = (2M/T)(z − 1)/(z + 1) =
j (2M/T) tan(ωT/2)``: purely reactive, ``jωM`` warped as Tustin's map warps it. With the
velocity sampled at the tick the same mass gives
``M(z − 1)/T = jωM e^{jωT/2} sin(ωT/2)/(ωT/2)``, whose real part ``−(M/T)(1 − cos ωT)`` is
negative: a mass would look like an energy source.

What it misses between samples: the velocity's ripple within the period about its mean (the
lifted model's sub-steps carry it; for a held force it does no net work but the hand feels
it), any force that varies within the period (a real hand's is continuous, not held), and the
aliases: ``Z(e^{jωT})`` is the same at ``ω`` and ``ω + 2π/T``, so nothing above the Nyquist
frequency ``π/T`` is resolved.

The envelope
------------
:func:`impedance_envelope` takes the loop's Z-width map
(:func:`~analysis.sampled_loop.loop_zwidth.loop_zwidth`) and, for every wall ``(K, B)`` whose
cell is passive there (Colgate's condition for the environment through the coupling, the
map's own verdict), the rendered ``|Z_jj(e^{jωT})|`` at the contact joint ``j``. Each wall is
the same hold with the wall moved so that the same force holds the same rest (as the map does),
solved anew by Newton from the hold's state (:func:`wall_equilibrium`), so the rest is checked,
not assumed. The softest rendering is free space (:func:`free_space_equilibrium`: the coupling
alone, the proxy touching nothing). The envelope is, per frequency, the min and max over free
space and the passive walls (and the scenario's own wall when it is passive), with the wall
that sets each.
"""

from __future__ import annotations

import copy
import dataclasses as dc
from typing import Sequence

import control as ct
import numpy as np

from analysis.sampled_loop.equilibrium import Equilibrium, find_equilibrium
from analysis.sampled_loop.linearize import LoopJacobians, lifted_port_model, lifted_sub_steps
from analysis.sampled_loop.loop_passivity import port_passivity_index
from analysis.sampled_loop.loop_zwidth import (
    LoopZWidth,
    WallCell,
    contact_wall,
    loop_zwidth,
    wall_cell,
)

__all__ = [
    "port_average_model",
    "RenderedImpedance",
    "rendered_impedance",
    "wall_equilibrium",
    "free_space_equilibrium",
    "ImpedanceEnvelope",
    "impedance_envelope",
    "FREE_SPACE",
]

#: the label of free space among an envelope's walls
FREE_SPACE = "free space"


def port_average_model(eq: Equilibrium, *, jacobians: LoopJacobians | None = None
                       ) -> ct.StateSpace:
    """The port with the hand cut out, averaged over the period: the human torque held over
    ``[t_k, t_k+1)`` in, the mean device velocity ``(q(t_k+1) − q(t_k))/T`` out (``dt = T``).

    It is :func:`~analysis.sampled_loop.linearize.lifted_port_model` with the fewest sub-steps
    the compute delay allows (1 without one), the same torque on every sub-step and the
    sub-steps' mean velocities averaged (every state kept)."""
    N = lifted_sub_steps(eq.scenario, 1)
    L = lifted_port_model(eq, N, jacobians=jacobians)
    n = eq.scenario.num_joints
    A, B, C, D = (np.asarray(m, float) for m in (L.A, L.B, L.C, L.D))
    S = np.kron(np.ones((N, 1)), np.eye(n))  # the same torque on each sub-step
    Bm = B @ S
    Cm = S.T @ C / N
    Dm = S.T @ D @ S / N
    return ct.ss(A, Bm, Cm, Dm, L.dt, inputs=[f"human_torque[{j}]" for j in range(n)],
                 outputs=[f"mean_device_velocity[{j}]" for j in range(n)],
                 name="port_average")


@dc.dataclass
class RenderedImpedance:
    """``Z[k]``: the n × n impedance ``F_h/v̄`` at ``omega[k]`` (N m s/rad for revolute
    joints); ``Y[k]`` its inverse, the port's admittance; ``magnitude[k, j] = |Z[k, j, j]|``,
    joint ``j``'s torque per velocity with the other joints held still."""

    omega: np.ndarray
    Z: np.ndarray
    Y: np.ndarray
    period: float

    @property
    def magnitude(self) -> np.ndarray:
        return np.abs(np.diagonal(self.Z, axis1=1, axis2=2))


def check_omega(omega, T: float) -> np.ndarray:
    """``omega`` as a 1-d array in ``(0, π/T]`` (rad/s), else a ``ValueError``."""
    w = np.atleast_1d(np.asarray(omega, float))
    if w.ndim != 1 or not w.size:
        raise ValueError(f"omega={omega!r} must be a non-empty 1-d array of rad/s")
    if not (np.all(np.isfinite(w)) and w.min() > 0.0 and w.max() <= np.pi / T * (1 + 1e-12)):
        raise ValueError(f"omega must lie in (0, π/T] = (0, {np.pi / T:.6g}] rad/s, the "
                         f"sampled port resolves nothing above Nyquist; got [{w.min():g}, "
                         f"{w.max():g}]")
    return w


def rendered_impedance(eq: Equilibrium, omega: Sequence[float], *,
                       jacobians: LoopJacobians | None = None) -> RenderedImpedance:
    """The impedance the human feels at the device port, ``Z(e^{jωT}) = Y(e^{jωT})⁻¹``, with
    ``Y`` the period-averaged port model's frequency response (:func:`port_average_model`;
    the module's docstring says why that model and what it misses between samples).

    ``Y(z) = C (zI − A)⁻¹ B + D`` is evaluated by a linear solve at each ``z = e^{jωT}``
    (every state kept, no reduction), ``0 < ω ≤ π/T``."""
    P = port_average_model(eq, jacobians=jacobians)
    T = float(P.dt)
    w = check_omega(omega, T)
    A, B, C, D = (np.asarray(m, float) for m in (P.A, P.B, P.C, P.D))
    n = B.shape[1]
    Y = np.empty((w.size, n, n), complex)
    Z = np.empty_like(Y)
    I = np.eye(A.shape[0])
    for k, om in enumerate(w):
        z = np.exp(1j * om * T)
        Y[k] = C @ np.linalg.solve(z * I - A, B) + D
        Z[k] = np.linalg.inv(Y[k])
    return RenderedImpedance(omega=w, Z=Z, Y=Y, period=T)


def wall_equilibrium(eq: Equilibrium, i: int, K: float, B: float, *,
                     rest_tol: float = 1e-9) -> Equilibrium:
    """The hold ``eq`` with joint wall ``i`` of stiffness ``K`` and damping ``B``, moved so
    that the same force holds the proxy at the same rest (penetration ``λ/K``, the Z-width
    map's construction), solved anew by Newton from ``eq``'s state. Raises ``ValueError`` when
    the wall carries no force, the solve does not converge, or the rest moved by more than
    ``rest_tol`` (relative to the state's size)."""
    s = copy.deepcopy(eq.scenario)
    w = s.walls[i]
    lam = float(eq.x[eq.names.index(f"proxy.lam{i}")])
    depth0 = w.side * (eq.q_proxy[w.joint] - w.position)
    if not (lam > 0.0 and depth0 > 0.0 and K > 0.0):
        raise ValueError(f"walls[{i}] carries no force at this hold (force {lam:g}, "
                         f"penetration {depth0:g}) or K={K!r} is not positive")
    w.stiffness, w.damping = float(K), float(B)
    w.position = float(eq.q_proxy[w.joint] - w.side * lam / float(K))
    hand = ({"hand_setpoint": eq.hand_setpoint} if eq.hand_setpoint is not None
            else {"push": eq.push})
    e = find_equilibrium(s, guess=eq.x, **hand)
    moved = float(np.max(np.abs(e.x - eq.x)))
    if not e.converged or moved > rest_tol * max(1.0, float(np.max(np.abs(eq.x)))):
        raise ValueError(f"walls[{i}] as (K, B) = ({K:g}, {B:g}): the hold did not stay at "
                         f"rest (converged {e.converged}, state moved by {moved:.3g})")
    return e


def free_space_equilibrium(eq: Equilibrium, wall: int | None = None, *,
                           margin: float = 0.25) -> Equilibrium:
    """The same hand at rest in free space: its set-point is the hold's device position with
    the contact joint moved ``margin`` rad out of wall ``wall`` (default: the one the hold
    penetrates), so the device and the proxy rest there and the human feels the coupling
    alone. Needs an impedance hand (a constant push has no rest in free space)."""
    i = contact_wall(eq) if wall is None else wall
    if i is None or eq.hand_setpoint is None:
        raise ValueError("free space is found from a contact hold held by an impedance hand; "
                         "pass free_space= an equilibrium instead")
    w = eq.scenario.walls[i]
    qh = np.array(eq.q_device, float)
    qh[w.joint] = w.position - w.side * margin
    e = find_equilibrium(eq.scenario, hand_setpoint=qh)
    if not e.converged or contact_wall(e) is not None:
        raise ValueError(f"no free-space rest at the hand set-point {qh.tolist()} "
                         f"(converged {e.converged}, touching walls[{contact_wall(e)}])")
    return e


@dc.dataclass
class ImpedanceEnvelope:
    """The rendered ``|Z_jj(e^{jωT})|`` at the contact joint ``joint`` of wall ``wall``.

    ``walls[m]`` labels ``curves[m]``: :data:`FREE_SPACE`, a passive cell's ``(K, B)``, or
    ``("own", K, B)`` for the scenario's own wall (included when passive). ``z_min``/``z_max``
    are the min and max over them per frequency, ``arg_min``/``arg_max`` the index into
    ``walls`` that sets each. ``own`` is the scenario's own wall's curve (whatever its
    verdict: ``own_cell`` gives it), ``free`` the free-space curve, ``zwidth`` the map."""

    omega: np.ndarray
    joint: int
    wall: int
    z_min: np.ndarray
    z_max: np.ndarray
    arg_min: np.ndarray
    arg_max: np.ndarray
    walls: list
    curves: np.ndarray
    own: np.ndarray
    own_cell: WallCell
    free: np.ndarray
    free_space_index: float
    zwidth: LoopZWidth
    note: str

    @property
    def width_db(self) -> np.ndarray:
        """The envelope's width, ``20 log10(z_max/z_min)`` (dB)."""
        return 20.0 * np.log10(self.z_max / self.z_min)

    def max_wall(self, k: int):
        """The label of the wall that sets ``z_max`` at ``omega[k]``."""
        return self.walls[int(self.arg_max[k])]


def impedance_envelope(eq: Equilibrium, K_values: Sequence[float], B_values: Sequence[float],
                       omega: Sequence[float], *, wall: int | None = None,
                       free_space: Equilibrium | None = None) -> ImpedanceEnvelope:
    """The Z-width as a frequency envelope at the hold ``eq`` (a contact with joint wall
    ``wall``, default the one it penetrates): the min and max of ``|Z_jj(e^{jωT})|`` at the
    contact joint over free space and every wall of the ``(K_values, B_values)`` map whose
    cell is passive, the scenario's own wall included when its cell is passive.

    ``free_space``: a free-space equilibrium to use as the softest rendering (default
    :func:`free_space_equilibrium` of ``eq``). Each wall's curve is computed at its own hold
    (:func:`wall_equilibrium`); its verdict is the map's
    (:func:`~analysis.sampled_loop.loop_zwidth.wall_cell`)."""
    i = contact_wall(eq) if wall is None else wall
    if i is None:
        raise ValueError("the hold touches no joint wall: the envelope is drawn at a contact")
    s = eq.scenario
    j, own_w = int(s.walls[i].joint), s.walls[i]
    w = check_omega(omega, s.period)
    zw = loop_zwidth(eq, K_values, B_values, wall=i)
    own_cell = wall_cell(eq, i, own_w.stiffness, own_w.damping)
    e_free = free_space if free_space is not None else free_space_equilibrium(eq, i)
    free = rendered_impedance(e_free, w).magnitude[:, j]
    own = rendered_impedance(eq, w).magnitude[:, j]
    labels, curves = [FREE_SPACE], [free]
    for row in zw.cells:
        for c in row:
            if c.passive:
                e = wall_equilibrium(eq, i, c.K, c.B)
                labels.append((c.K, c.B))
                curves.append(rendered_impedance(e, w).magnitude[:, j])
    if own_cell.passive:
        labels.append(("own", float(own_w.stiffness), float(own_w.damping)))
        curves.append(own)
    M = np.vstack(curves)
    nu_free = float(port_passivity_index(e_free).index)
    note = (f"|Z_{j}{j}(e^(jωT))| of the period-averaged port (held torque in, mean velocity "
            f"out, hand cut out; the other joints held still) at walls[{i}] (joint {j}); "
            f"{len(labels) - 1} passive walls (Colgate's verdict of the Z-width map"
            + (", the scenario's own included" if own_cell.passive else
               "; the scenario's own wall is not passive and is left out")
            + f") and free space (its port passivity index {nu_free:.3g}, N = 16)")
    return ImpedanceEnvelope(
        omega=w, joint=j, wall=int(i), z_min=M.min(axis=0), z_max=M.max(axis=0),
        arg_min=M.argmin(axis=0), arg_max=M.argmax(axis=0), walls=labels, curves=M, own=own,
        own_cell=own_cell, free=free, free_space_index=nu_free, zwidth=zw, note=note)
