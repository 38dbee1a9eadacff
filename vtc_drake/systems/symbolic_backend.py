"""A compiled (C++) stand-in for the continuous half of the loop, for fast simulation.

The reference systems (:class:`HapticDevice`, :class:`ForceObserver`, the human models) are
Python LeafSystems: every derivative evaluation costs three Python callbacks. Here the same
equations are written once as Drake symbolic expressions (from the same
:class:`~vtc_drake.dynamics.ClosedFormPlanarChain`, evaluated on ``Expression`` arrays) and
evaluated by ``SymbolicVectorSystem`` (C++): the device is an ``Integrator`` holding
``[q, q̇, energies]`` fed by its stateless dynamics (:func:`device_dynamics_system`), with
Drake's ``Saturation``, ``Multiplexer``, ``MatrixGain`` (the impedance hand) and a
``TrajectorySource`` for the hand's intended trajectory (a C2 cubic spline through the
trajectory sampled at the control period). ``tests/test_symbolic_backend.py`` checks that
both backends give the same run.

Only closed-form planar chains with n ≤ 3 are supported (the symbolic M⁻¹ grows fast with n).
"""

from __future__ import annotations

import numpy as np
from pydrake.symbolic import Expression, MakeVectorVariable, cos, sin
from pydrake.systems.primitives import (
    Integrator,
    MatrixGain,
    Multiplexer,
    Saturation,
    SymbolicVectorSystem,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial

from vtc_drake._linalg import solve

__all__ = ["supports", "device_dynamics_system", "integrator", "observer_system",
           "impedance_human_system", "hand_trajectory_source"]


def supports(model) -> bool:
    from vtc_drake.dynamics import ClosedFormPlanarChain

    return isinstance(model, ClosedFormPlanarChain) and model.n <= 3


def _expr(x):
    return np.array([Expression(xi) for xi in x], dtype=object)


def _forward(model, q, v, w):
    """``(M(q)^{-1} w, C(q, v) v)`` as compact expressions (closed form for n = 2, where the
    generic formulas would build needlessly large expression trees that evaluate slowly)."""
    if model.n == 2:
        Y1, Y2, Y3, X = model.two_link_constants()
        c2, s2 = cos(q[1]), sin(q[1])
        m11, m12 = Y1 + 2.0 * X * c2, Y2 + X * c2
        h = -X * s2
        bias = np.array([h * v[1] * (2.0 * v[0] + v[1]), -h * v[0] * v[0]], dtype=object)

        def minv(r):
            det = m11 * Y3 - m12 * m12
            return np.array([(Y3 * r[0] - m12 * r[1]) / det, (m11 * r[1] - m12 * r[0]) / det],
                            dtype=object)

        return minv, bias
    M = model.mass_matrix(q)
    return (lambda r: solve(M, r)), model.bias(q, v)


def _quiet(fn):
    """numpy flags float x Expression products as 'invalid' (a spurious FP-status read while
    building object arrays); silence it while expressions are built."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with np.errstate(all="ignore"):
            return fn(*args, **kwargs)

    return wrapper


@_quiet
def device_dynamics_system(model, damping, *, track_energy=True) -> SymbolicVectorSystem:
    """Stateless: input ``[x, τ_applied (n), F_human (n)]`` with ``x`` the device state
    ``[q, v, (energies)]``; output ``ẋ`` (the equations of :class:`HapticDevice`). Feeding it
    back into an ``Integrator`` (the ``device``, whose output is its state) costs one symbolic
    evaluation per derivative instead of two: a ``SymbolicVectorSystem``'s state output is
    itself a symbolic evaluation."""
    n = model.n
    nz = 3 if track_energy else 0
    u = MakeVectorVariable(2 * n + nz + 2 * n, "u")
    x = u[: 2 * n + nz]
    q, v = _expr(x[:n]), _expr(x[n : 2 * n])
    tau, f_h = _expr(u[2 * n + nz : 3 * n + nz]), _expr(u[3 * n + nz :])
    b = np.asarray(damping, float)
    minv, bias = _forward(model, q, v, None)
    vdot = minv(tau - b * v + f_h - bias)
    f = list(v) + list(vdot)
    if track_energy:
        f += [f_h @ v, tau @ v, v @ (b * v)]
    # Drake asks every leaf for time derivatives and SymbolicVectorSystem refuses without
    # dynamics: one inert state (ẋ = 0, unused) makes it a valid continuous system
    inert = MakeVectorVariable(1, "inert")
    return SymbolicVectorSystem(state=inert, input=u, dynamics=np.array([Expression(0.0)]),
                                output=np.array(f, dtype=object))


@_quiet
def observer_system(model, gain, damping, device_state_size) -> SymbolicVectorSystem:
    """State z; input ``[device state, τ]``; output ``d̂ = z + Y q̇`` (as :class:`ForceObserver`)."""
    n = model.n
    z = MakeVectorVariable(n, "z")
    u = MakeVectorVariable(device_state_size + n, "u")
    q = _expr(u[:n])
    v = _expr(u[n : 2 * n])
    tau = _expr(u[device_state_size:]) - np.asarray(damping, float) * v
    Y = np.asarray(gain, float)
    zz = _expr(z)
    minv, bias = _forward(model, q, v, None)
    zdot = Y @ minv(bias - tau - Y @ v - zz)
    return SymbolicVectorSystem(state=z, input=u, dynamics=zdot, output=zz + Y @ v)


def impedance_human_system(stiffness, damping, n, device_state_size) -> MatrixGain:
    """Stateless and linear: input ``[q_h (n), device state]``; output ``K (q_h − q) − B q̇``
    (a ``MatrixGain``)."""
    K, B = np.diag(np.asarray(stiffness, float)), np.diag(np.asarray(damping, float))
    D = np.zeros((n, n + device_state_size))
    D[:, :n] = K
    D[:, n : 2 * n] = -K
    D[:, 2 * n : 3 * n] = -B
    return MatrixGain(D)


def hand_trajectory_source(trajectory, t_end, dt) -> TrajectorySource:
    """A TrajectorySource replaying ``trajectory`` (a :class:`HandTrajectory`) as a C2 cubic
    spline through its samples every ``dt`` on [0, t_end]."""
    t = np.arange(0.0, t_end + 2 * dt, dt)
    y = np.array([trajectory(ti) for ti in t]).T
    return TrajectorySource(PiecewisePolynomial.CubicWithContinuousSecondDerivatives(t, y))


def saturation_system(torque_limit) -> Saturation:
    lim = np.asarray(torque_limit, float)
    return Saturation(-lim, lim)


def integrator(size: int) -> Integrator:
    return Integrator(int(size))


def multiplexer(sizes) -> Multiplexer:
    return Multiplexer([int(s) for s in sizes])

