"""The stiffness budget: how far the coupling's gains can be scaled on this device, by the
exact sampled-data analysis and by the nonlinear simulation (docs/analysis.md, The stiffness
budget).

With the proxy between them, a wall of any stiffness reaches the device through the coupling,
so what the device's physics limits is the coupling: the stiffest spring ``s K_vc`` (``B_vc``
fixed; or ``s B_vc`` with ``K_vc`` fixed) the loop stays stable, or passive, with. Each scale
``s`` is a new loop: its equilibrium at the hold (the hand's set-point kept) is found again,
from the nominal one, and linearised exactly.
"""

from __future__ import annotations

import copy
import dataclasses as dc
import math
import time
from typing import Sequence

import numpy as np

from analysis.lti.stability import spectral_radius
from analysis.sampled_loop.equilibrium import find_equilibrium, smooth_loop
from analysis.sampled_loop.hand_stability import intervals_1d
from analysis.sampled_loop.linearize import LoopJacobians, lifted_sub_steps
from analysis.sampled_loop.loop_passivity import closed_loop, port_passivity_index
from vtc_drake.config import Scenario
from vtc_drake.measure.growth import envelope_growth

__all__ = ["GAINS", "CRITERIA", "GainScale", "ScaleIntervals", "scaled", "scale_intervals",
           "measured_growth", "start_states"]

#: the coupling gains a budget scales
GAINS = ("K_vc", "B_vc")
#: what a scale must keep: a stable loop (with the scenario's hand), a passive human port
CRITERIA = ("stable", "passive")

#: the subsystems the fast and the analysed (python) diagrams share by name and state: the
#: device and the device as built between the servo and the motor
SHARED_STATES = ("device", "torque_delay", "compute_delay", "amplifier", "velocity_estimator")


def start_states(eq, servo: str = "fused") -> dict:
    """The loop's states at the equilibrium ``eq`` by subsystem (from its state map), for
    :func:`measured_growth`'s ``start_state``: :data:`SHARED_STATES`, and the fused servo's
    state (its layout is the modular systems' states side by side, by the same names) or
    the modular systems' (``servo="modular"``)."""
    from vtc_drake.plan import num_contact_rows
    from vtc_drake.servo.layouts import servo_layout

    names, x = list(eq.names), np.asarray(eq.x, float)

    def entries(prefix):
        return [float(x[i]) for i, nm in enumerate(names) if nm.startswith(prefix + ".")]

    out: dict = {name: entries(name) for name in SHARED_STATES if entries(name)}
    s = eq.scenario
    if servo == "modular":
        out.update({name: entries(name) for name in ("coupling", "proxy", "walls", "observer")
                    if entries(name)})
        return out
    n = s.num_joints
    mode = getattr(s.coupling, "passivity", None)
    lay = servo_layout(n, num_contact_rows(s), mode.mode if mode is not None else 0)
    index = {nm: i for i, nm in enumerate(names)}
    groups = {0: [float(x[index[nm]]) if nm in index else 0.0 for nm in lay.names()]}
    # the command held before the first tick (the observer reads it, a delay line samples
    # it): the coupling's at the equilibrium, a + K_vc q̄2 (no onset pulse at rest)
    _, K, _ = s.coupling.matrices(n)
    a = np.array(entries("coupling")[2 * n : 3 * n])
    q_bar = 0.5 * (np.array(entries("proxy")[:n]) + np.array(entries("proxy")[2 * n : 3 * n]))
    groups[1] = (a + K @ q_bar).tolist()
    out["servo"] = groups
    return out


def scaled(scenario: Scenario, gain: str, scale: float) -> Scenario:
    """A copy of ``scenario`` with the coupling's ``gain`` (``K_vc`` or ``B_vc``, a matrix or
    the per-joint diagonal) multiplied by ``scale``."""
    from vtc_drake.config import GainMatrix

    if gain not in GAINS:
        raise ValueError(f"gain={gain!r} must be one of {GAINS}")
    s = copy.deepcopy(scenario)
    B, K, _ = s.coupling.matrices(s.num_joints)
    M = (K if gain == "K_vc" else B) * float(scale)
    diagonal = not np.count_nonzero(M - np.diag(np.diag(M)))
    setattr(s.coupling, gain, [float(x) for x in np.diag(M)] if diagonal
            else GainMatrix(rows=M.tolist()))
    return s


class GainScale:
    """The loop at one hold as a function of a coupling gain's scale: its spectral radius with
    the scenario's hand and its human port's passivity index, each at a new equilibrium.

    ``scenario`` is taken as the linear analysis takes it (:func:`smooth_loop`); ``hold`` the
    hand's set-point (rad). ``N`` the lifted port model's sub-steps (rounded up so that a
    compute delay falls on a sub-step's end)."""

    def __init__(self, scenario: Scenario, hold: Sequence[float], gain: str, *, N: int = 8):
        self.scenario, self.left_out = smooth_loop(scenario)
        self.hold = np.asarray(hold, float)
        self.gain = gain
        self.N = lifted_sub_steps(self.scenario, N)
        self.nominal = find_equilibrium(self.scenario, hand_setpoint=self.hold)
        self.evaluations = 0
        self._cache: dict[float, tuple] = {}
        #: per criterion, the scales where it could not be told (counted as not holding)
        self.unverified: dict[str, list[float]] = {}

    def loop(self, scale: float):
        """``(equilibrium, jacobians)`` of the loop at ``scale``."""
        key = float(scale)
        if key not in self._cache:
            s = scaled(self.scenario, self.gain, key)
            eq = find_equilibrium(s, hand_setpoint=self.hold, guess=self.nominal.x)
            if not eq.converged:  # far from the nominal one: settle again
                eq = find_equilibrium(s, hand_setpoint=self.hold)
            self._cache[key] = (eq, LoopJacobians(eq) if eq.converged else None)
            self.evaluations += 1
        return self._cache[key]

    def rho(self, scale: float) -> float:
        eq, J = self.loop(scale)
        return spectral_radius(closed_loop(eq, J)) if J is not None else math.nan

    def passivity_index(self, scale: float) -> float:
        """The human port's index ν* (the extra damping it needs, N m s/rad; ≤ 0: passive) by
        the frequency sweep of the lifted model; NaN when the port's system is unstable (then
        passivity certifies nothing)."""
        eq, J = self.loop(scale)
        if J is None:
            return math.nan
        return port_passivity_index(eq, self.N, jacobians=J, method="sweep").index

    def criterion(self, name: str):
        """``f(scale)``, negative where ``name`` holds: ``ρ − 1`` or ``ν*``. A scale where it
        cannot be told (no equilibrium; for passivity an unstable port system, which is not
        passive) counts as not holding (+1) and is listed in ``unverified[name]``."""
        if name not in CRITERIA:
            raise ValueError(f"criterion={name!r} must be one of {CRITERIA}")
        raw = (lambda s: self.rho(s) - 1.0) if name == "stable" else self.passivity_index
        bad = self.unverified.setdefault(name, [])

        def f(s):
            v = raw(s)
            if not math.isfinite(v):
                if float(s) not in bad:
                    bad.append(float(s))
                return 1.0
            return v

        return f


@dc.dataclass
class ScaleIntervals:
    """Where a criterion holds over a gain's scale, with its evidence.

    ``intervals`` every interval of the searched ``[lo, hi]`` where it holds; ``crossings``
    every boundary, refined by Brent's method; ``largest`` the upper end of the interval
    holding the scenario's own scale 1, or None when that end is the search's (not a limit:
    ``beyond`` then says so); ``per_joint`` the gain's diagonal at ``largest``."""

    gain: str
    criterion: str
    lo: float
    hi: float
    intervals: list[tuple[float, float]]
    crossings: list[dict]
    grid: list[float]
    values: list[float]
    nominal_holds: bool
    largest: float | None
    per_joint: list[float] | None
    beyond: str
    evaluations: int
    seconds: float
    note: str = ""

    def as_dict(self) -> dict:
        return dc.asdict(self)


def scale_intervals(gs: GainScale, criterion: str, *, lo: float = 0.01, hi: float = 100.0,
                    n: int = 17, rtol: float = 1e-4) -> ScaleIntervals:
    """Every interval of ``gs.gain``'s scale in ``[lo, hi]`` where ``criterion`` holds (a
    log grid of ``n`` points, each sign change refined to ``rtol`` relative, each local
    extremum searched for a hidden pair of crossings)."""
    t0 = time.perf_counter()
    f = gs.criterion(criterion)
    xs = np.unique(np.concatenate([np.geomspace(lo, hi, n), [1.0]]))
    vals, cross, stable, _ = intervals_1d(f, xs, lo, hi, rtol * lo)
    for c in cross:
        c["scale"] = c.pop("x")
    holds_at_1 = any(a <= 1.0 <= b for a, b in stable)
    largest, beyond = None, ""
    for a, b in stable:
        if a <= 1.0 <= b:
            if b >= hi:
                beyond = (f"{criterion} up to the search's end, scale {hi:g}: the limit is "
                          "beyond it (not found)")
            else:
                largest = float(b)
    n_j = gs.scenario.num_joints
    B, K, _ = gs.scenario.coupling.matrices(n_j)
    diag = np.diag(K if gs.gain == "K_vc" else B)
    bad = sorted(gs.unverified.get(criterion, []))
    note = "" if not bad else (
        f"not told at {len(bad)} scale(s) from x{bad[0]:.4g} (no equilibrium, or an unstable "
        "port system, which is not passive): counted as not holding")
    return ScaleIntervals(
        gain=gs.gain, criterion=criterion, lo=lo, hi=hi,
        intervals=[(float(a), float(b)) for a, b in stable], crossings=cross,
        grid=xs.tolist(), values=[float(v) for v in vals], nominal_holds=holds_at_1,
        largest=largest, per_joint=None if largest is None else (largest * diag).tolist(),
        beyond=beyond, evaluations=gs.evaluations, seconds=time.perf_counter() - t0,
        note=note)


def measured_growth(scenario: Scenario, hold: Sequence[float], gain: str, scale: float, *,
                    duration: float = 5.0, settle: float = 1.0, start=None,
                    start_state=None, kick: float = 1e-3, backend: str = "fast",
                    accuracy: float = 1e-9) -> dict:
    """The ground truth at one scale: the nonlinear loop of ``scenario`` (as given: every
    fault, friction and quantisation on) with ``gain`` scaled by ``scale``, the hand holding
    its set-point ``hold`` from t = 0, the device and the proxy starting at rest at
    ``start = (q_device, q_proxy)`` (an equilibrium's positions: the rest of the state is not
    at equilibrium, which excites every mode a little; default the scenario's own start, from
    which the hand pulls them there) and the subsystems of ``start_state`` in theirs
    (:func:`start_states`), the device velocity kicked by ``kick`` rad/s (alternating in sign
    over the joints), simulated for
    ``duration`` s by the fast backend. After ``settle`` s the device velocity's envelope
    gives the exponential ``rate`` (1/s; :func:`~vtc_drake.measure.growth.envelope_growth`);
    ``diverged`` when the run stopped (the guard); the steady oscillation's ``amplitude``
    (rad/s, the last 0.1 s's peak) and ``frequency`` (Hz, from the zero crossings of joint
    0's velocity about its mean). The integrator runs at ``accuracy`` (error-controlled),
    tighter than the scenario's: the rate near a boundary is a fraction of the integration
    error at the usual tolerance."""
    from vtc_drake.config import make_human
    from vtc_drake.loop.guard import SimulationDiverged
    from vtc_drake.loop.simulate import simulate

    s = scaled(scenario, gain, scale)
    h = s.human
    s.human = make_human("impedance", stiffness=list(h.stiffness), damping=list(h.damping),
                         waypoints=[[0.0, *map(float, hold)]])
    s.duration = float(duration)
    s.name = f"{scenario.name}[{gain} x {scale:.6g}, hold]"
    if start is not None:  # at the hold: no wall's onset (the analysed loop has none running)
        s.device.q0 = [float(x) for x in start[0]]
        s.proxy.q0 = [float(x) for x in start[1]]
        for w in s.walls:
            w.onset.enabled = False
    n = s.num_joints
    s.device.v0 = [kick * (-1.0) ** i for i in range(n)]
    if start_state and "device" in start_state:  # the kick on the equilibrium's [q, v]
        start_state = dict(start_state)
        dev = np.array(start_state["device"], float)
        dev[n : 2 * n] += s.device.v0
        start_state["device"] = dev
    # near a boundary a mode gains or loses ~1e-3 of its amplitude a period: the scenario's
    # integration error (accuracy 1e-4) would decide its sign, so the ground truth integrates
    # to ``accuracy``
    s.simulator.accuracy = float(accuracy)
    try:
        r = simulate(s.validate(), backend=backend, start_state=start_state)
    except SimulationDiverged as e:  # the guard stopped it: growth
        r = e.result
    T = s.period
    v = r.qd_device
    sel = r.t >= settle
    env = np.abs(v).max(axis=1) if len(v) else np.zeros(0)
    if r.status != "complete" or sel.sum() < 10:
        return {"scale": float(scale), "rate": math.inf, "diverged": True, "settled": False,
                "amplitude": math.nan, "frequency": math.nan, "status": r.status}
    rate, settled, _, _ = envelope_growth(r.t[sel], env[sel], T)
    x = v[sel, 0] - v[sel, 0].mean()
    zc = np.flatnonzero(np.diff(np.signbit(x)))
    ts = r.t[sel]
    freq = (len(zc) - 1) / (2 * (ts[zc[-1]] - ts[zc[0]])) if len(zc) > 2 else 0.0
    last = env[sel][-max(int(0.1 / T), 2):]
    return {"scale": float(scale), "rate": float(rate), "diverged": False,
            "settled": bool(settled), "amplitude": float(last.max()), "frequency": float(freq),
            "status": r.status}
