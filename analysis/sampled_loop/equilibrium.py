"""Contact equilibria of the sampled-data haptic loop, found from the Drake systems themselves.

An *equilibrium* of the hybrid loop (docs/analysis.md) is a state ``x = (x_c, x_d)`` of the
whole diagram (device ``q, q̇``, observer ``z``, coupling, proxy and wall states) at which

* every discrete update maps the state to itself, ``x_d⁺(x_c, x_d) = x_d``, and
* every continuous derivative vanishes, ``ẋ_c(x_c, x_d⁺) = 0``, with the discrete state held
  at its post-update value, as Drake does over ``(t_k, t_k+1)``.

The human is made constant (a steady push, or an impedance hand held at a set-point), the
diagram is built with :func:`vtc_drake.loop.diagram.build_diagram` (``track_energy=False``,
``log=False``), a short simulation gives the starting point, and Newton's method
(``scipy.optimize.root`` then plain Newton polishing) solves ``r(x) = 0`` with the exact
Jacobian from AutoDiff of the same diagram (``diagram.ToAutoDiffXd()``). Nothing of the model
is re-typed here.
"""

from __future__ import annotations

import copy
import dataclasses as dc
import re
from typing import Any, Sequence

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from scipy.optimize import root

from vtc_drake.config import Scenario, make_human
from vtc_drake.errors import ConfigError
from vtc_drake.loop.diagram import build_diagram
from vtc_drake.plan import num_contact_rows

__all__ = [
    "Equilibrium",
    "LoopStateMap",
    "constant_human_scenario",
    "find_equilibrium",
    "equilibrium_residual",
    "group_offsets",
    "periodic_update",
    "smooth_loop",
]


# ---------------------------------------------------------------------------------------------
# the flat state vector of a built diagram


class LoopStateMap:
    """Layout of the flat state ``x = [x_c (diagram order), x_d group 0, group 1, ...]``.

    Attributes
    ----------
    nc, nd : int
        Sizes of the continuous and (all groups of) discrete state.
    names : list of str
        One name per entry, e.g. ``device.q0``, ``observer.z1``, ``proxy.nu0``.
    slices : dict of str to slice
        Per subsystem, its entries in ``x`` (continuous or discrete).
    groups : list of (str, slice)
        Per discrete group (diagram order), its subsystem and slice in ``x``.
    """

    def __init__(self, diagram, scenario: Scenario):
        n = scenario.num_joints
        m = num_contact_rows(scenario)
        ctx = diagram.CreateDefaultContext()
        self.nc = ctx.num_continuous_states()
        self.names: list[str] = []
        self.slices: dict[str, slice] = {}
        self.groups: list[tuple[str, slice]] = []
        systems = list(diagram.GetSystems())
        off = 0
        for sys in systems:
            sc = diagram.GetSubsystemContext(sys, ctx)
            k = sc.num_continuous_states()
            if k:
                self.slices[sys.get_name()] = slice(off, off + k)
                self.names += _names(sys, "c", k)
                off += k
        if off != self.nc:
            raise RuntimeError(f"continuous states {off} != diagram's {self.nc}")
        for sys in systems:
            sc = diagram.GetSubsystemContext(sys, ctx)
            for g in range(sc.num_discrete_state_groups()):
                k = sc.get_discrete_state(g).size()
                sl = slice(off, off + k)
                self.groups.append((sys.get_name(), sl))
                self.slices.setdefault(sys.get_name(), sl)
                self.names += _names(sys, "d", k)
                off += k
        self.size = off
        self.nd = off - self.nc
        if len(self.groups) != ctx.num_discrete_state_groups():
            raise RuntimeError("discrete groups do not match the diagram's")
        self.n, self.m = n, m

    def index(self, name: str) -> int:
        return self.names.index(name)

    # -- get / set on a (float or AutoDiff) diagram context
    def get(self, ctx) -> np.ndarray:
        parts = [ctx.get_continuous_state_vector().CopyToVector()]
        for g in range(len(self.groups)):
            parts.append(ctx.get_discrete_state(g).CopyToVector())
        return np.concatenate(parts)

    def set(self, ctx, x) -> None:
        ctx.SetContinuousState(x[: self.nc])
        self.set_discrete(ctx, x[self.nc :])

    def set_discrete(self, ctx, xd) -> None:
        for g, (_, sl) in enumerate(self.groups):
            ctx.SetDiscreteState(g, xd[sl.start - self.nc : sl.stop - self.nc])

    def discrete_of(self, values) -> np.ndarray:
        """Flatten a ``DiscreteValues`` (all groups)."""
        return np.concatenate([values.get_vector(g).CopyToVector() for g in range(len(self.groups))])


def _names(system, kind: str, k: int) -> list[str]:
    """``<system>.<entry>`` for each of ``k`` state entries: from the system's own ``layout``
    (:mod:`vtc_drake.servo.layouts`) when it has one of that size, else numbered."""
    lay = getattr(system, "layout", None)
    base = lay.names() if lay is not None and getattr(lay, "size", None) == k else []
    if len(base) != k:
        base = [f"{kind}{i}" for i in range(k)]
    sys = system.get_name()
    return [f"{sys}.{b}" for b in base]


# ---------------------------------------------------------------------------------------------
# the constant human


def constant_human_scenario(
    scenario: Scenario, *, push: Sequence[float] | None = None,
    hand_setpoint: Sequence[float] | None = None,
) -> Scenario:
    """A copy of ``scenario`` whose human is constant in time.

    ``push``: a force-profile human applying the constant torque ``push`` (one per joint);
    ``hand_setpoint``: an impedance human (the scenario's ``K_h``, ``B_h``) holding its hand at
    ``hand_setpoint``. Exactly one must be given. The sine is dropped.
    """
    n = scenario.num_joints
    if (push is None) == (hand_setpoint is None):
        raise ConfigError("give exactly one of push=... or hand_setpoint=...")
    s = copy.deepcopy(scenario)
    if push is not None:
        p = [float(v) for v in np.asarray(push, float).reshape(-1)]
        if len(p) != n:
            raise ConfigError(f"push={p!r} must have {n} entries")
        human = make_human("force", waypoints=[[0.0, *p]])
    else:
        qh = [float(v) for v in np.asarray(hand_setpoint, float).reshape(-1)]
        if len(qh) != n:
            raise ConfigError(f"hand_setpoint={qh!r} must have {n} entries")
        if s.human.kind != "impedance":
            raise ConfigError(f"hand_setpoint needs an impedance hand; human is "
                              f"{type(s.human).__name__}")
        human = make_human("impedance", stiffness=list(s.human.stiffness),
                           damping=list(s.human.damping), waypoints=[[0.0, *qh]])
    # the smooth loop: quantisation, noise, dropped ticks and Coulomb friction have no smooth
    # equilibrium (smooth_loop says what it leaves out)
    s, _ = smooth_loop(s)
    s = dc.replace(s, human=human, name=f"{scenario.name}[constant human]")
    return s.validate()


def smooth_loop(scenario: Scenario) -> tuple[Scenario, list[str]]:
    """The loop as the linear analysis takes it: the scenario with its non-smooth parts set
    aside, and what was set aside, in words. Kept: the velocity estimator, the integer torque
    delay, the compute delay, the amplifier's lag, gravity and its compensation, the viscous
    damping. Set aside: encoder and DAC quantisation, velocity noise, dropped ticks, period
    jitter (Lee's condition covers it), Coulomb friction (a nonlinearity with no
    derivative at rest; it only dissipates)."""
    from vtc_drake.config import DeviceFaults

    s = copy.deepcopy(scenario)
    f, dev = s.faults, s.device
    out = []
    if f.encoder_counts:
        out.append(f"encoder quantisation (faults.encoder_counts = {f.encoder_counts})")
    if getattr(dev.sensing, "counts", 0):
        out.append(f"encoder quantisation (device.sensing.counts = {dev.sensing.counts})")
        dev.sensing.counts = 0
    if f.velocity_noise:
        out.append(f"velocity noise ({f.velocity_noise:g} rad/s)")
    if f.dropped_ticks:
        out.append(f"dropped ticks (probability {f.dropped_ticks:g})")
    if f.period_jitter:
        out.append(f"period jitter (±{f.period_jitter:g} T; see Lee's condition)")
    if dev.actuator.dac_bits:
        out.append(f"DAC quantisation ({dev.actuator.dac_bits} bits)")
        dev.actuator.dac_bits = 0
    if dev.friction.any:
        out.append("Coulomb friction (coulomb = "
                   f"{list(dev.friction.coulomb)} N m; it only dissipates)")
        dev.friction.coulomb, dev.friction.stribeck = [], []
    s.faults = DeviceFaults(torque_delay=f.torque_delay)
    return s, out


# ---------------------------------------------------------------------------------------------
# residual


def group_offsets(diagram, smap: LoopStateMap, period: float) -> np.ndarray:
    """Per discrete group of ``smap``, when in the period it updates, as a fraction of it:
    0 at the tick ``t_k``; a compute delay's hold updates at ``t_k + δT``."""
    out = np.zeros(len(smap.groups))
    systems = {sys.get_name(): sys for sys in diagram.GetSystems()}
    for g, (name, _) in enumerate(smap.groups):
        attr = systems[name].GetUniquePeriodicDiscreteUpdateAttribute()
        if attr is not None:
            out[g] = attr.offset_sec() / period
            if abs(attr.period_sec() - period) > 1e-12 * period:
                raise ValueError(f"{name} updates every {attr.period_sec()!r} s, not every "
                                 f"period T={period!r}: not one sampled-data loop")
    return out


def periodic_update(diagram, ctx, smap: LoopStateMap, groups=None) -> np.ndarray:
    """The discrete state after the periodic updates of ``groups`` (indices into
    ``smap.groups``; None: all), every update reading ``ctx`` (Drake's timing at one instant);
    the other groups kept. Float or AutoDiff diagrams (each leaf's own unique periodic update,
    so leaves at different offsets may be mixed)."""
    values = [ctx.get_discrete_state(g).CopyToVector() for g in range(len(smap.groups))]
    want = set(range(len(smap.groups))) if groups is None else set(groups)
    by_leaf: dict[str, list[int]] = {}
    for g, (name, _) in enumerate(smap.groups):
        by_leaf.setdefault(name, []).append(g)
    for sys in diagram.GetSystems():
        gs = by_leaf.get(sys.get_name(), [])
        if not any(g in want for g in gs):
            continue
        up = sys.EvalUniquePeriodicDiscreteUpdate(sys.GetMyContextFromRoot(ctx))
        for j, g in enumerate(gs):
            if g in want:
                values[g] = up.get_vector(j).CopyToVector()
    return np.concatenate(values) if values else np.zeros(0)


class _Residual:
    """``r(x) = [ẋ_c(x_c, x_d⁺), x_d⁺ − x_d]`` of a built diagram, float and AutoDiff (every
    periodic update read from the same state: at a fixed point, the updates of a later offset
    in the period read the same values)."""

    def __init__(self, diagram, smap: LoopStateMap):
        self.diagram = diagram
        self.smap = smap
        self.ctx = diagram.CreateDefaultContext()
        self.ad = diagram.ToAutoDiffXd()
        self.actx = self.ad.CreateDefaultContext()

    def value(self, x) -> np.ndarray:
        d, ctx, sm = self.diagram, self.ctx, self.smap
        sm.set(ctx, x)
        xd_new = periodic_update(d, ctx, sm)
        sm.set_discrete(ctx, xd_new)
        xc_dot = d.EvalTimeDerivatives(ctx).CopyToVector()
        return np.concatenate([xc_dot, xd_new - x[sm.nc :]])

    def value_and_jacobian(self, x) -> tuple[np.ndarray, np.ndarray]:
        ad, ctx, sm = self.ad, self.actx, self.smap
        xa = InitializeAutoDiff(np.asarray(x, float)).reshape(-1)
        sm.set(ctx, xa)
        xd_new = periodic_update(ad, ctx, sm)
        sm.set_discrete(ctx, xd_new)
        xc_dot = ad.EvalTimeDerivatives(ctx).CopyToVector()
        r = np.concatenate([xc_dot, xd_new - xa[sm.nc :]])
        val = ExtractValue(r).reshape(-1)
        J = ExtractGradient(r)
        if J.shape != (len(r), len(x)):  # entries with no derivative (constants)
            J = np.vstack([_grad(ri, len(x)) for ri in r])
        return val, J


def _grad(a, nx: int) -> np.ndarray:
    g = np.asarray(a.derivatives(), float).reshape(-1)
    return g if g.size == nx else np.zeros(nx)


def equilibrium_residual(diagram, smap: LoopStateMap, x) -> tuple[float, float]:
    """``(max |ẋ_c|, max |x_d⁺ − x_d|)`` of a diagram state ``x``."""
    r = _Residual(diagram, smap).value(np.asarray(x, float))
    return float(np.max(np.abs(r[: smap.nc]))), float(np.max(np.abs(r[smap.nc :])))


# ---------------------------------------------------------------------------------------------
# the equilibrium


@dc.dataclass
class Equilibrium:
    """A fixed point of the haptic loop's one-period map.

    Attributes
    ----------
    scenario : Scenario
        The constant-human scenario the equilibrium belongs to (build diagrams from this one,
        with ``track_energy=False``).
    x : ndarray
        Flat diagram state (see :class:`LoopStateMap`).
    names : list of str
        Entry names of ``x``.
    residual_continuous, residual_discrete : float
        ``max |ẋ_c|`` and ``max |x_d⁺ − x_d|`` at ``x``.
    iterations : int
        Newton iterations (root + polishing).
    converged : bool
        Both residuals below ``tol``.
    push, hand_setpoint : ndarray or None
        The constant human.
    """

    scenario: Scenario
    x: np.ndarray
    names: list[str]
    residual_continuous: float
    residual_discrete: float
    iterations: int
    converged: bool
    push: np.ndarray | None = None
    hand_setpoint: np.ndarray | None = None
    info: dict[str, Any] = dc.field(default_factory=dict)

    def _get(self, prefix: str) -> np.ndarray:
        n = self.scenario.num_joints
        return np.array([self.x[self.names.index(f"{prefix}{i}")] for i in range(n)])

    @property
    def q_device(self) -> np.ndarray:
        return self._get("device.q")

    @property
    def v_device(self) -> np.ndarray:
        return self._get("device.v")

    @property
    def q_proxy(self) -> np.ndarray:
        return self._get("proxy.q")

    @property
    def error(self) -> np.ndarray:
        """Coordination error ``q_device − q_proxy``."""
        return self.q_device - self.q_proxy

    @property
    def proxy_coupling_torque(self) -> np.ndarray:
        return self._get("proxy.tau")

    @property
    def wall_force(self) -> np.ndarray:
        return self._get("proxy.f_wall")

    @property
    def observer_z(self) -> np.ndarray:
        """The continuous observer's state z (empty for the sampled observer)."""
        return self._get("observer.z")

    def device_torque(self) -> np.ndarray:
        """The commanded device torque held at the equilibrium (from the built diagram)."""
        d = build_diagram(self.scenario, track_energy=False, log=False)
        sm = LoopStateMap(d, self.scenario)
        ctx = d.CreateDefaultContext()
        sm.set(ctx, self.x)
        return d.GetOutputPort("device_torque").Eval(ctx)

    def human_torque(self) -> np.ndarray:
        d = build_diagram(self.scenario, track_energy=False, log=False)
        sm = LoopStateMap(d, self.scenario)
        ctx = d.CreateDefaultContext()
        sm.set(ctx, self.x)
        return d.GetOutputPort("human_torque").Eval(ctx)

    def as_dict(self) -> dict:
        return {
            "q_device": self.q_device.tolist(),
            "q_proxy": self.q_proxy.tolist(),
            "error": self.error.tolist(),
            "wall_force": self.wall_force.tolist(),
            "push": None if self.push is None else self.push.tolist(),
            "hand_setpoint": None if self.hand_setpoint is None else self.hand_setpoint.tolist(),
            "residual_continuous": self.residual_continuous,
            "residual_discrete": self.residual_discrete,
            "iterations": self.iterations,
            "converged": self.converged,
        }


def _initial_guess(s: Scenario, push, hand_setpoint) -> np.ndarray:
    """A rough joint-space position to start the settling simulation from."""
    n = s.num_joints
    if hand_setpoint is not None:
        q = np.asarray(hand_setpoint, float).copy()
    else:
        q = np.asarray(s.device.q0, float).copy()
    for w in s.walls:
        j = w.joint
        if w.side * (q[j] - w.position) > 0:  # the target lies inside the wall: start at it
            q[j] = w.position + w.side * 1e-3
    if s.objects:  # past an object: start where the way from the start first meets one
        from vtc_drake.models.geometry import first_contact, scenario_geometry

        start = np.asarray(s.proxy.q0, float)
        lam = first_contact(scenario_geometry(s), start, q)
        if lam is not None:
            q = start + lam * (q - start)
    return q[:n]


#: the walls' onset-pulse states (its torque per joint, its ticks left): 0 at any rest state
_PULSE = re.compile(r"(^|\.)pulse(_left|\d+)$")


def _settled_state(s: Scenario, q0, settle: float, deadline):
    """Where the loop of ``s`` is after ``settle`` seconds from rest at ``q0`` (device and
    proxy both): ``(state, None)``, or ``(initial state, why)`` when the settling run ran away
    or out of time."""
    from pydrake.systems.analysis import Simulator

    from vtc_drake.loop.guard import (
        SimulationDiverged,
        SimulationTimedOut,
        advance,
        configure_integrator,
    )

    s0 = copy.deepcopy(s)
    s0.device.q0 = q0.tolist()
    s0.proxy.q0 = q0.tolist()
    s0.device.v0 = [0.0] * s.num_joints
    s0.proxy.v0 = [0.0] * s.num_joints
    d0 = build_diagram(s0, track_energy=False, log=False)
    sm = LoopStateMap(d0, s0)
    sim = Simulator(d0)
    configure_integrator(sim, s0)
    x_init = sm.get(sim.get_context())
    sim.Initialize()
    try:
        advance(sim, d0, s0, settle, deadline=deadline)
        return sm.get(sim.get_context()), None
    except (SimulationDiverged, SimulationTimedOut) as e:
        return x_init, str(e)


def find_equilibrium(
    scenario: Scenario,
    *,
    push: Sequence[float] | None = None,
    hand_setpoint: Sequence[float] | None = None,
    settle: float = 0.3,
    tol: float = 1e-10,
    start: Sequence[float] | None = None,
    deadline: float | None = None,
    guess: np.ndarray | None = None,
) -> Equilibrium:
    """The contact (or free) equilibrium of ``scenario`` under a constant human.

    Parameters
    ----------
    scenario : Scenario
        Couplings, observer, walls, device estimate error are taken from it.
    push : sequence of float, optional
        A constant human torque (force-profile human).
    hand_setpoint : sequence of float, optional
        An impedance human (the scenario's ``K_h``, ``B_h``) holding its hand there.
    settle : float
        Seconds of nonlinear simulation to get the starting point (from rest at ``start``, by
        default at the hand set-point or at the wall it lies behind).
    tol : float
        Convergence: both residuals ``max |ẋ_c|`` and ``max |x_d⁺ − x_d|`` below ``tol``.
    deadline : float, optional
        A ``time.perf_counter()`` value the settling simulation may not run past.
    guess : array, optional
        A full loop state of the same structure (a nearby equilibrium's ``x``) to start the
        Newton iteration from, instead of a settling simulation.

    The settling simulation is guarded (:mod:`vtc_drake.loop.guard`): when the loop runs away (an
    unstable equilibrium), Newton starts from the initial state instead, and ``info`` says
    why (``settle_stopped``); an unstable equilibrium is still an equilibrium, and the linear
    analysis then reports its growing modes.

    Returns
    -------
    Equilibrium
        ``converged`` says whether ``tol`` was met (it is not raised on).
    """
    s = constant_human_scenario(scenario, push=push, hand_setpoint=hand_setpoint)
    q0 = np.asarray(start, float) if start is not None else _initial_guess(s, push, hand_setpoint)
    if guess is not None:
        x_start, stopped = np.asarray(guess, float), False
    else:
        x_start, stopped = _settled_state(s, q0, settle, deadline)
    # the equilibrium belongs to s (same structure; q0 only sets the initial state)
    d = build_diagram(s, track_energy=False, log=False)
    sm = LoopStateMap(d, s)
    res = _Residual(d, sm)
    # an onset pulse is a transient: a rest state has none running. Its states (the pulse
    # torque and ticks left) are held at 0 and left out of the unknowns (and their rows, which
    # are 0 there): with them free, Newton can balance the loop with a pulse that never ends
    # (the counter pushed to 1e7, where minus one tick rounds to itself); the full residual is
    # checked below
    x_start = np.array(x_start, float)
    pulse = np.array([bool(_PULSE.search(nm)) for nm in sm.names])
    free = np.flatnonzero(~pulse)
    x_start[pulse] = 0.0

    def full(xf):
        x = np.zeros(len(x_start))
        x[free] = xf
        return x

    def fun(xf):
        r, J = res.value_and_jacobian(full(xf))
        return r[free], J[np.ix_(free, free)]

    # scale the unknowns: Newton is scale-invariant, hybr's trust region is not
    sol = root(fun, x_start[free], jac=True, method="hybr", options={"xtol": 1e-14})
    xf = np.asarray(sol.x, float)
    it = int(sol.get("nfev", 0))
    for _ in range(8):  # Newton polishing with the exact Jacobian
        r, J = fun(xf)
        if np.max(np.abs(r)) < 1e-3 * tol:
            break
        xf = xf + np.linalg.lstsq(J, -r, rcond=None)[0]
        it += 1
    x = full(xf)
    rc, rd = equilibrium_residual(d, sm, x)
    # the residual cannot go below the rounding of x through the Jacobian: a stiff loop (large
    # gains over small inertias) gets that floor as its tolerance (reported in info). Only the
    # states some residual depends on count: a counter nothing reads cannot raise the floor
    _, J = res.value_and_jacobian(x)
    read = np.any(J != 0.0, axis=0)
    floor = np.finfo(float).eps * float(np.max(np.sum(np.abs(J), axis=1))) * max(
        1.0, float(np.max(np.abs(x[read]))) if read.any() else 0.0)
    tol_used = max(tol, floor)
    return Equilibrium(
        scenario=s,
        x=x,
        names=list(sm.names),
        residual_continuous=rc,
        residual_discrete=rd,
        iterations=it,
        converged=bool(rc < tol_used and rd < tol_used),
        push=None if push is None else np.asarray(push, float),
        hand_setpoint=None if hand_setpoint is None else np.asarray(hand_setpoint, float),
        info={"root_message": str(sol.message), "settle_s": settle, "settle_stopped": stopped,
              "tolerance": tol_used, "rounding_floor": floor,
              "start_residual": float(np.max(np.abs(res.value(x_start))))},
    )
