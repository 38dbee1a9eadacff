"""The divergence guard: a simulation stops, within a bounded time, when the loop runs away.

:func:`advance` replaces ``Simulator.AdvanceTo``. It advances in chunks of
:data:`CHUNK_TICKS` servo periods and, after each chunk, reads the loop's named quantities
(:class:`Watch`): the device's and the proxy's position and velocity, the coupling force, and
the fused servo's fault flag. It stops the run with :class:`SimulationDiverged` when

* a state or a watched quantity is not finite,
* a velocity exceeds one turn per servo period (``2π/T`` rad/s: beyond it the sampled loop
  no longer sees the motion it controls),
* the servo latched a fault (a non-finite sample or result; its torque is then zero), or
* the error-controlled integrator would need a step below ``T·`` :data:`MIN_STEP_FRACTION`
  (an unstable or runaway continuous half; legitimate runs of the built-in scenarios never
  adapt below ``T/10``).

The step bound makes every chunk finite in work, so a diverging run ends in about the time
of one chunk at the smallest step; the state bounds make it end soon after the growth
starts. A Ctrl-C (SIGINT) during :func:`advance` is noted and ends the run at the next chunk
boundary with :class:`SimulationInterrupted` (a second Ctrl-C interrupts at once).
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading

import numpy as np

from vtc_drake.errors import (
    SimulationDiverged,
    SimulationInterrupted,
    SimulationStopped,
    SimulationTimedOut,
)
from vtc_drake.plan import num_contact_rows

__all__ = [
    "CHUNK_TICKS",
    "MIN_STEP_FRACTION",
    "SimulationDiverged",
    "SimulationInterrupted",
    "SimulationStopped",
    "SimulationTimedOut",
    "Watch",
    "advance",
    "advance_scheduled",
    "configure_integrator",
    "coupling_summary",
    "interrupts_noted",
]

#: servo periods between two checks of the watched quantities
CHUNK_TICKS = 50
#: the smallest integrator step allowed, as a fraction of the servo period
MIN_STEP_FRACTION = 1e-3










def coupling_summary(scenario) -> str:
    """``coupling vc, K_vc = [0.14, 0.12], B_vc = [...]`` (what a diverged run is told)."""
    c = scenario.coupling

    def fmt(x):
        a = np.asarray(x, float)
        if not a.ndim:
            return f"{float(a):.4g}"
        if a.ndim == 2:
            return "[" + ", ".join(fmt(r) for r in a) + "]"
        return "[" + ", ".join(f"{v:.4g}" for v in a) + "]"

    parts = [f"coupling {c.kind}"]
    B, K, _ = c.matrices(scenario.num_joints)
    for k, m in (("K_vc", K), ("B_vc", B)):
        diagonal = not np.any(m - np.diag(np.diag(m)))
        parts.append(f"{k} = {fmt(np.diag(m) if diagonal else m.tolist())}")
    if c.kind == "transparent":
        parts.append(f"eta = {c.eta:g}")
    parts.append(f"T = {scenario.period:g} s")
    return ", ".join(parts)


class Watch:
    """The loop's named quantities in a context of a diagram built by
    :func:`~vtc_drake.loop.diagram.build_diagram`: ``read(context)`` gives
    ``[(system, quantity, unit, values, bound), ...]`` (``bound`` the largest magnitude that is
    not divergence, ``inf`` for none)."""

    def __init__(self, diagram, scenario):
        from vtc_drake.servo.layouts import proxy_layout

        self.diagram, self.scenario = diagram, scenario
        n = self.n = scenario.num_joints
        self.v_max = 2.0 * math.pi / scenario.period
        # the loop's exported ports (diagram.LOOP_PORTS), the same for every way it is built
        device = diagram.GetOutputPort("device_state")
        proxy = diagram.GetOutputPort("proxy_state")
        fault = diagram.GetOutputPort("fault")
        est = diagram.GetOutputPort("human_torque_estimate")
        self._device = device.Eval
        self._proxy = proxy.Eval
        self._estimate = est.Eval
        self._fault = lambda ctx: int(fault.Eval(ctx)[0])
        self._lay = proxy_layout(n, num_contact_rows(scenario))

    def read(self, context):
        n, inf, lay = self.n, math.inf, self._lay
        x1 = np.asarray(self._device(context), float)
        x2 = np.asarray(self._proxy(context), float)
        # the observer first: a runaway estimate is the cause of what follows it
        est = [("observer", "human-force estimate", "N m",
                np.asarray(self._estimate(context), float), inf)]
        return est + [("device", "device position", "rad", x1[:n], inf),
                ("device", "device velocity", "rad/s", x1[n : 2 * n], self.v_max),
                ("proxy", "proxy position", "rad", x2[lay.q], inf),
                ("proxy", "proxy velocity", "rad/s", x2[lay.v_rep], self.v_max),
                ("coupling", "coupling force", "N m", x2[lay.tau], inf)]

    def fault(self, context) -> int:
        return self._fault(context)

    def worst(self, context):
        """The watched quantity nearest to (or past) its bound, as ``(ratio, entry, joint)``;
        a non-finite one ranks first."""
        best = (-1.0, None, None)
        for entry in self.read(context):
            vals = entry[3]
            for j, v in enumerate(vals):
                r = math.inf if not math.isfinite(v) else (
                    abs(v) / entry[4] if math.isfinite(entry[4]) else 0.0)
                if r > best[0]:
                    best = (r, entry, j)
        return best

    def check(self, context) -> "SimulationDiverged | None":
        """``None``, or the divergence seen in ``context``."""
        state_ok = _state_finite(context)
        ratio, entry, j = self.worst(context)
        fault = self.fault(context)
        if state_ok and ratio <= 1.0 and fault == 0:
            return None
        t = context.get_time()
        if fault:
            from vtc_drake.systems.haptic_servo import FAULTS

            what = f"the servo faulted ({FAULTS.get(fault, fault)}; its torque is zero)"
            if entry is not None and ratio > 0.01:  # what had grown by then
                what += f", {entry[1]} (joint {j}) {entry[3][j]:.3g} {entry[2]},"
            return self._diverged(f"{what} by t = {t:.6g} s", t, "servo", "fault", fault, None)
        if entry is None or ratio <= 1.0:  # a state outside the watched quantities
            return self._diverged(f"a non-finite state of {_nonfinite_system(self.diagram, context)} "
                                  f"at t = {t:.6g} s", t, "", "state", math.nan, None)
        system, quantity, unit, vals, bound = entry
        v = vals[j]
        if not math.isfinite(v):
            what = f"{quantity} (joint {j}) is {v}"
        else:
            what = (f"{quantity} (joint {j}) {v:.3g} {unit} exceeds {bound:.3g} {unit} "
                    "(a turn per servo period)")
        return self._diverged(f"{what} at t = {t:.6g} s", t, system, quantity, float(v), j)

    def _diverged(self, what, t, system, quantity, value, joint):
        return SimulationDiverged(f"unstable: {what} ({coupling_summary(self.scenario)})", t,
                                  system=system, quantity=quantity, value=value, joint=joint)

    def describe_collapse(self, context, error: Exception) -> SimulationDiverged:
        """The divergence behind an integrator's step collapse (or another failure of the
        arithmetic): what had run away by then."""
        t = context.get_time()
        ratio, entry, j = self.worst(context)
        h = self.scenario.period * MIN_STEP_FRACTION
        if entry is not None and ratio > 0:
            system, quantity, unit, vals, _ = entry
            state = f"; {quantity} (joint {j}) was {vals[j]:.3g} {unit}"
        else:
            system, quantity, state = "device", "integrator step", ""
        return self._diverged(f"the integrator's step collapsed below {h:.3g} s at t = {t:.6g} s"
                              f"{state}", t, system, quantity,
                              float(vals[j]) if entry is not None else math.nan, j)


def _state_finite(context) -> bool:
    if not np.isfinite(context.get_continuous_state_vector().CopyToVector()).all():
        return False
    for i in range(context.num_discrete_state_groups()):
        if not np.isfinite(context.get_discrete_state(i).get_value()).all():
            return False
    return True


def _nonfinite_system(diagram, context) -> str:
    for sys in diagram.GetSystems():
        ctx = sys.GetMyContextFromRoot(context)
        if not _state_finite(ctx):
            return sys.get_name()
    return "the diagram"


def configure_integrator(sim, scenario) -> None:
    """An error-controlled integrator may not adapt its step below ``T·MIN_STEP_FRACTION``; it
    throws instead (which :func:`advance` reports as divergence)."""
    integ = sim.get_mutable_integrator()
    if not integ.get_fixed_step_mode():
        integ.set_requested_minimum_step_size(scenario.period * MIN_STEP_FRACTION)
        integ.set_throw_on_minimum_step_size_violation(True)


class SigintFlag:
    """While active in the main thread: the first SIGINT sets ``raised``, a second one raises
    ``KeyboardInterrupt`` at once. Nested blocks share the outermost flag (the CLI holds one
    over a whole command, so a Ctrl-C while the diagram is built stops the run at its first
    check)."""

    active: "SigintFlag | None" = None

    def __init__(self):
        self.raised = False
        self._old = None
        self._outer = None

    def _handler(self, signum, frame):
        if self.raised:
            raise KeyboardInterrupt
        self.raised = True

    def __enter__(self):
        if SigintFlag.active is not None:
            self._outer = SigintFlag.active
            return self._outer
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            self._old = signal.signal(signal.SIGINT, self._handler)
            SigintFlag.active = self
        return self

    def __exit__(self, *exc):
        if self._outer is None and self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            SigintFlag.active = None
        return False


def interrupts_noted():
    """A block (the CLI's whole command) in which a first Ctrl-C is noted, not raised: the
    run under way stops at its next check (:class:`SimulationInterrupted`)."""
    return SigintFlag()


@contextlib.contextmanager
def _stops(watch: Watch, ctx):
    """What the simulator raises, as the stop it means: a Ctrl-C that got through (a second
    one), or a failure of the arithmetic or the integrator behind which the loop ran away."""
    try:
        yield
    except KeyboardInterrupt:
        raise SimulationInterrupted(
            f"interrupted at t = {ctx.get_time():.6g} s", ctx.get_time()) from None
    except (RuntimeError, ValueError, ArithmeticError, np.linalg.LinAlgError) as e:
        bad = watch.check(ctx)
        if bad is not None:
            raise bad from None
        if "minimum allowed" in str(e) or "step smaller" in str(e):
            raise watch.describe_collapse(ctx, e) from None
        raise


def check_between_chunks(watch: Watch, ctx, flag) -> None:
    """Between chunks: the watched quantities, then a noted Ctrl-C."""
    bad = watch.check(ctx)
    if bad is not None:
        raise bad
    if flag.raised:
        raise SimulationInterrupted(f"interrupted at t = {ctx.get_time():.6g} s",
                                    ctx.get_time())


def advance(sim, diagram, scenario, t_end: float, *, watch: Watch | None = None,
            chunk_ticks: int = CHUNK_TICKS, deadline: float | None = None) -> None:
    """``sim.AdvanceTo(t_end)`` under the guard (module docstring). Raises
    :class:`SimulationDiverged` or :class:`SimulationInterrupted`; the simulator is left at
    the time it stopped. ``deadline`` (a ``time.perf_counter()`` value) stops the run with
    :class:`SimulationTimedOut` when the wall clock passes it (an analysis bounding its work).
    """
    import time as _time

    watch = watch or Watch(diagram, scenario)
    ctx = sim.get_context()
    h = chunk_ticks * scenario.period
    with SigintFlag() as flag:
        t = ctx.get_time()
        while t < t_end:
            t = min(t + h, t_end)
            with _stops(watch, ctx):
                sim.AdvanceTo(t)
            check_between_chunks(watch, ctx, flag)
            if deadline is not None and _time.perf_counter() > deadline:
                raise SimulationTimedOut(
                    f"did not finish: the wall-clock budget ran out at t = {ctx.get_time():.6g} s"
                    f" ({coupling_summary(scenario)})", ctx.get_time())


def advance_scheduled(sim, diagram, scenario, servo, *, watch: Watch | None = None,
                      chunk_ticks: int = CHUNK_TICKS) -> None:
    """Run a variable-rate loop through the tick times of its fused ``servo`` (the
    :class:`~vtc_drake.loop.diagram.BuiltLoop`'s; ``servo.tick_times`` set): at each
    t_k, integrate to it, log (the loggers' forced publish: the pre-tick row) and tick (the
    servo's forced discrete update); at the time past the last tick, log once more. The same
    order as the periodic events of a constant rate, and the same guard as :func:`advance`.
    """
    times = servo.tick_times
    watch = watch or Watch(diagram, scenario)
    ctx = sim.get_mutable_context()
    from pydrake.systems.primitives import VectorLogSink

    loggers = [s for s in diagram.GetSystems() if isinstance(s, VectorLogSink)]
    sctx = servo.GetMyMutableContextFromRoot(ctx)
    values = servo.AllocateDiscreteVariables()

    def log():
        for lg in loggers:
            lg.ForcedPublish(lg.GetMyContextFromRoot(ctx))

    with SigintFlag() as flag:
        for k, t in enumerate(times):
            with _stops(watch, ctx):
                sim.AdvanceTo(t)
                log()
                if k + 1 == len(times):
                    break
                servo.CalcForcedDiscreteVariableUpdate(sctx, values)
                sctx.SetDiscreteState(values)
            if k % chunk_ticks == 0:
                check_between_chunks(watch, ctx, flag)
