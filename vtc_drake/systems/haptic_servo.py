"""The whole discrete half of the haptic loop as one system: the servo tick a device runs."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from vtc_drake.errors import ConfigError, ServoFault
from vtc_drake.models import ClosedFormPlanarChain
from vtc_drake.models.contact import contact_table, wall_table
from vtc_drake.plan import as_square
from vtc_drake.servo import kernels
from vtc_drake.servo.layouts import ServoLayout, servo_options
from vtc_drake.systems.common import NO_TIME_DERIVATIVES, check_n, float_terms

__all__ = ["FAULTS", "HapticServo", "ServoFault", "chain_tables"]

#: what each fault code of :meth:`HapticServo.tick_checked` means (0: none)
FAULTS = {kernels.FAULT_INPUT: "a non-finite sample or state",
          kernels.FAULT_OUTPUT: "a non-finite result",
          kernels.FAULT_SHAPE: "a sample of the wrong length"}


def passivity_options(passivity) -> dict:
    """The servo options (:data:`~vtc_drake.servo.layouts.SERVO_OPTIONS`) of a passivity config."""
    return dict(passivity=passivity.mode, p_harvest=passivity.harvest,
                p_capacity=passivity.capacity, p_reserve=passivity.reserve,
                p_ramp=passivity.ramp, p_max_damping=passivity.max_damping,
                p_max_device_damping=passivity.max_device_damping)




def chain_tables(model) -> np.ndarray | None:
    """The packed constant tables of a :class:`ClosedFormPlanarChain` for the compiled
    kernels, or None for other models."""
    return model.kernel_tables() if isinstance(model, ClosedFormPlanarChain) else None


def _as_samples(a):
    """A sample as a 1-D float64 array (lists, ints, float32), or ``None`` when it cannot be
    one (the tick then reports :data:`~vtc_drake.servo.kernels.FAULT_SHAPE`)."""
    try:
        a = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return a if a.ndim == 1 else None


class HapticServo(LeafSystem):
    """Coupling, virtual proxy (NPMI), virtual walls and (optionally) the sampled human-force
    observer fused into one discrete update at the servo period: one Python callback per tick
    instead of a dozen, and the arithmetic in compiled kernels (:mod:`vtc_drake.servo.kernels`).

    It is the fast stand-in for the modular :class:`~vtc_drake.systems.coupling.Coupling`,
    :class:`~vtc_drake.systems.virtual_proxy.VirtualProxy`,
    :class:`~vtc_drake.systems.virtual_wall.VirtualWalls` and
    :class:`~vtc_drake.systems.force_observer.DiscreteForceObserver` (same equations, same
    timing, their state vectors side by side), and equals them to rounding
    (``tests/equivalence/test_matrix.py``). It is also what a hardware servo loop calls: :meth:`tick`
    is the pure function of one period. Double only (not scalar-convertible): the analysis
    package linearises the modular systems.

    .. pydrake_system::

        name: HapticServo
        input_ports:
        - device_state
        - applied_torque
        - human_force
        output_ports:
        - device_torque
        - state
        - fault

    ``fault`` latches the first fault code of a tick (:data:`FAULTS`; 0: none): a non-finite
    sample or state, or a non-finite result, gives zero torque and holds the state
    (:meth:`tick_checked`), so a non-finite torque never reaches the motors.

    ``passivity`` passivates the transparent coupling's feedforward (an energy tank or a PO/PC,
    :func:`vtc_drake.servo.equations.passivity_step`); its state is the layout's
    ``coupling.passivity`` field.

    ``observer = (Y, b̂_d)`` gives the servo its own sampled observer (estimated device model).
    ``applied_torque`` feeds it (anti-wind-up; otherwise it reads the commanded torque, its own
    last output). ``human_force`` is the force the coupling uses with ``use_input_force``
    (default: when there is no own observer): the true human torque or a continuous
    observer's estimate. ``state`` is the servo state (:class:`~vtc_drake.servo.layouts.ServoLayout`): the
    modular systems' states side by side.
    """

    def __init__(self, params, device_model, proxy_model, *, device_state_size=None,
                 geometry=None):
        super().__init__()
        #: the checked :class:`~vtc_drake.plan.ServoParams` this servo runs with
        self.params = params
        c = params.coupling
        kind = c.kind
        #: the feedforward's passivation (:class:`~vtc_drake.config.EnergyTank`,
        #: :class:`~vtc_drake.config.PoPc`; :class:`~vtc_drake.config.NoPassivity`: none)
        self.passivity = c.passivity
        #: the objects' contacts (:class:`~vtc_drake.models.geometry.ProxyGeometry`), or None: their
        #: rows follow the walls', queried at the proxy's q_k every tick
        self.geometry = geometry
        #: the tick times t_k of a variable rate (None: every ``period``); the update is then a
        #: forced event, which :func:`vtc_drake.loop.guard.advance` fires at each t_k
        self.tick_times = params.tick_times
        #: ticks that are missed (a bool per tick k; None: none): the update does nothing
        self.dropped = params.dropped
        n = params.n
        check_n("device model", device_model, n)
        check_n("proxy model", proxy_model, n)
        self.n, self.kind, self.period = n, kind, c.period
        T = self.period
        walls = params.walls
        if geometry is not None and geometry.n != n:
            raise ConfigError(f"the geometry's proxy has {geometry.n} joints, not {n}")
        m = len(walls) + (0 if geometry is None else geometry.num_rows)
        self.walls = walls
        self._device_state_size = 2 * n if device_state_size is None else int(device_state_size)
        obs = params.observer
        self._antiwindup = True if obs is None else obs.antiwindup
        self._own_observer = obs is not None
        self._use_input_force = params.use_input_force
        if obs is not None:
            Y, b_obs = obs.Y, obs.damping
        else:
            Y, b_obs = np.zeros((n, n)), np.zeros(n)
        self._opts = servo_options(transparent=kind == "transparent",
                                   coupling_terms=c.coupling_terms, period=T,
                                   eta=c.eta, own_observer=self._own_observer,
                                   input_force=self._use_input_force,
                                   velocity_input=c.velocity_input,
                                   **passivity_options(self.passivity))
        self._mats = np.ascontiguousarray(np.stack([c.B_vc, c.K_vc, c.b_v, Y]))
        # a writable copy: a read-only array is another numba type (another compiled kernel)
        self._b_obs = np.array(b_obs, dtype=float, order="C")
        self._walls = wall_table(walls, n)
        self._zero = np.zeros(n)
        self._chain1 = chain_tables(device_model)
        self._chain2 = chain_tables(proxy_model)
        self._terms1 = float_terms(device_model)
        self._terms2 = float_terms(proxy_model)
        q1_0, pq0, pv0 = c.q1_0, params.proxy_q0, params.proxy_v0
        lay = self.layout = ServoLayout(n, m, self.passivity.mode)
        self._at = lay.at
        self.proxy_layout = lay.proxy
        x0 = np.zeros(lay.size)
        x0[lay.coupling.q1] = q1_0
        x0[lay.coupling.q1_prev] = q1_0
        x0[lay.coupling.a] = -c.K_vc @ q1_0  # the spring at the start (Coupling._a0)
        px = lay.proxy
        x0[px.q] = pq0
        x0[px.q_prev] = pq0
        x0[px.nu] = kernels.proxy_momentum(self._terms2(pq0)[0], pv0)
        x0[px.v_rep] = pv0
        x0[lay.walls.since] = self._rows(None)[:, kernels.W_REFRACTORY]
        if self.passivity.mode:
            x0[lay.coupling.start("passivity") + kernels.P_LEVEL] = self.passivity.initial
            x0[lay.coupling.start("passivity") + kernels.P_SCALE] = 1.0
        # the torque before the first tick: what the modular coupling outputs
        # (a = −K_vc q1,0, q̄ = q2,0): the spring at the start
        tau0 = c.K_vc @ (pq0 - q1_0)
        self._xs = self.DeclareDiscreteState(BasicVector(x0))
        self._xt = self.DeclareDiscreteState(BasicVector(tau0))
        self.device_state_input = self.DeclareVectorInputPort("device_state", self._device_state_size)
        self.applied_torque_input = self.DeclareVectorInputPort("applied_torque", n)
        self.human_force_input = self.DeclareVectorInputPort("human_force", n)
        self._xf = self.DeclareDiscreteState(BasicVector(np.zeros(1)))
        self.device_torque_output = self.DeclareStateOutputPort("device_torque", self._xt)
        self.state_output = self.DeclareStateOutputPort("state", self._xs)
        self.fault_output = self.DeclareStateOutputPort("fault", self._xf)
        if self.tick_times is None:
            self.DeclarePeriodicDiscreteUpdateEvent(period_sec=T, offset_sec=0.0,
                                                    update=self._update)
        else:
            self.DeclareForcedDiscreteUpdateEvent(self._update)

    if NO_TIME_DERIVATIVES is not None:  # see systems._common
        DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

    @classmethod
    def from_scenario(cls, scenario, device_model=None, proxy_model=None, *,
                      device_state_size: int | None = None,
                      tick_times=None, geometry=None) -> "HapticServo":
        """The servo of ``scenario``: :meth:`from_plan` of its plan
        (:func:`~vtc_drake.plan.resolve` with the fused servo and ``tick_times``), with the
        given estimated device model and proxy model (default: the plan's) and ``geometry``
        (default: the plan's)."""
        from vtc_drake.plan import resolve

        plan = resolve(scenario, backend="fast", servo="fused", tick_times=tick_times)
        return cls(plan.servo_params,
                   plan.models.estimate if device_model is None else device_model,
                   plan.models.proxy if proxy_model is None else proxy_model,
                   device_state_size=device_state_size,
                   geometry=plan.geometry if geometry is None else geometry)

    @classmethod
    def from_plan(cls, plan, *, device_state_size: int | None = None) -> "HapticServo":
        """The servo of a :class:`~vtc_drake.plan.LoopPlan`: its ``servo_params`` (coupling,
        walls, proxy start, the observer when sampled, the dropped ticks and the tick times),
        geometry, estimated device model and proxy model (nothing decoded again)."""
        if plan.servo_params is None:
            raise ConfigError("the fused servo runs the built-in couplings; a CustomCoupling "
                              "needs servo='modular'")
        return cls(plan.servo_params, plan.models.estimate, plan.models.proxy,
                   device_state_size=device_state_size, geometry=plan.geometry)

    def gains(self) -> dict:
        """The coupling's running gains: ``B_vc``, ``K_vc``, ``b_v`` (n x n copies), ``eta`` and
        ``transparent``."""
        return {"B_vc": self._mats[0].copy(), "K_vc": self._mats[1].copy(),
                "b_v": self._mats[2].copy(), "eta": float(self._opts[0]["eta"]),
                "transparent": bool(self._opts[0]["transparent"])}

    def retune(self, *, B_vc=None, K_vc=None, eta=None, transparent=None) -> None:
        """Change the coupling's gains while it runs (``vtc play``'s sliders): the arrays the
        compiled tick reads at every tick are written in place, so the next tick uses them.
        ``B_vc``/``K_vc`` as n x n matrices (a vector is the diagonal)."""
        n = self.n
        if B_vc is not None:
            self._mats[0][:] = as_square("B_vc", B_vc, n)
        if K_vc is not None:
            self._mats[1][:] = as_square("K_vc", K_vc, n)
        if eta is not None:
            self._opts[0]["eta"] = float(eta)
        if transparent is not None:
            self._opts[0]["transparent"] = bool(transparent)

    def tick_checked(self, x, tau_prev, q1, v1, human_force, applied_torque, *, periods=None):
        """One servo period as a pure function that fails safe: ``(x_new, torque, fault)``
        from the pre-tick state ``x`` (:class:`~vtc_drake.servo.layouts.ServoLayout`), the torque
        held over the last period and the samples at t_k. ``fault`` is 0, or one of
        :data:`FAULTS` (then the state is held and the torque is zero): a non-finite sample or
        state, a non-finite result, or a sample of the wrong length. ``periods`` ``(T_k,
        T_{k−1})`` for a variable rate (default: ``period`` both)."""
        args = tuple(a if isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 1
                     else _as_samples(a)
                     for a in (x, tau_prev, q1, v1, human_force, applied_torque))
        if any(a is None for a in args):
            return (np.asarray(args[0] if args[0] is not None else [], float),
                    np.zeros(self.n), kernels.FAULT_SHAPE)
        return self._tick(*args, periods=periods)

    def _rows(self, q):
        """The contact rows of this tick (:func:`~vtc_drake.models.contact.contact_table`)."""
        return contact_table(self._walls, self.geometry, q)

    def _tick(self, x, tau_prev, q1, v1, human_force, applied_torque, *, periods=None):
        """:meth:`tick_checked` on float64 vectors (what the diagram's update passes: no
        conversion on the per-tick path)."""
        tau_obs = applied_torque if self._antiwindup else tau_prev
        walls = self._walls
        if self.geometry is not None:
            lay = self.layout
            walls = self._rows(x[lay.proxy.q] if x.shape == (lay.size,) else None)
        opts = self._opts
        if periods is not None:
            opts = opts.copy()
            opts[0]["period"], opts[0]["period_prev"] = periods
        if self._chain1 is not None and self._chain2 is not None:
            return kernels.servo_tick_chains_checked(
                opts, self._mats, self._b_obs, walls, self._at, self._chain1,
                self._chain2, x, q1, v1, human_force, tau_obs)
        n = self.n
        f = kernels.servo_check_inputs(n, self.layout.size, x, q1, v1, human_force, tau_obs)
        if f == kernels.FAULT_NONE:
            M1, dM1 = self._terms1(q1)
            M2, dM2 = self._terms2(x[self.layout.proxy.q])
            x_new, tau = kernels.servo_tick(opts, self._mats, self._b_obs, walls,
                                            self._at, x, q1, v1, human_force, tau_obs, M1, dM1,
                                            M2, dM2)
            f = kernels.servo_check_outputs(x_new, tau)
            if f == kernels.FAULT_NONE:
                return x_new, tau, f
        return np.array(x, float, copy=True), np.zeros(n), f

    def tick(self, x, tau_prev, q1, v1, human_force, applied_torque, *, strict=False):
        """:meth:`tick_checked` without the fault code: ``(x_new, torque)``, the torque zero
        and the state held on a fault; with ``strict``, a fault raises :class:`ServoFault`. A
        sample of the wrong length always raises (a :class:`~vtc_drake.config.ConfigError`
        naming it)."""
        names = ("x", "tau_prev", "q1", "v1", "human_force", "applied_torque")
        sizes = (self.layout.size,) + (self.n,) * 5
        raw = (x, tau_prev, q1, v1, human_force, applied_torque)
        args = []
        for nm, a in zip(names, raw):
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64):
                # lists, float32, ints: as float64 (a new numba type would compile for ~30 s)
                try:
                    a = np.asarray(a, dtype=np.float64)
                except (TypeError, ValueError):
                    raise ConfigError(f"HapticServo.tick: {nm}={a!r} must be numbers") from None
            args.append(a)
        bad = [f"{nm} has shape {a.shape}, expected ({k},)"
               for nm, a, k in zip(names, args, sizes) if a.shape != (k,)]
        if bad:
            raise ConfigError("HapticServo.tick: " + "; ".join(bad))
        x_new, tau, f = self._tick(*args)
        if f and strict:
            raise ServoFault(f"HapticServo.tick: {FAULTS[f]}: zero torque, state held")
        return x_new, tau

    def tick_index(self, t: float) -> int:
        """The tick k whose time is ``t``."""
        if self.tick_times is None:
            return int(round(t / self.period))
        tt = self.tick_times  # increasing: the nearest of the two around t
        i = int(np.searchsorted(tt, t))
        return i if i == 0 or (i < len(tt) and tt[i] - t < t - tt[i - 1]) else i - 1

    def periods(self, k: int) -> tuple[float, float]:
        """``(T_k, T_{k−1})`` of tick k (``period`` both, at a constant rate; T_{−1} = T_0)."""
        if self.tick_times is None:
            return self.period, self.period
        tt = self.tick_times
        Tk = tt[k + 1] - tt[k] if k + 1 < len(tt) else self.period
        Tp = tt[k] - tt[k - 1] if k >= 1 else Tk
        return float(Tk), float(Tp)

    def _update(self, context, discrete_state):
        k = self.tick_index(context.get_time()) if (
            self.dropped is not None or self.tick_times is not None) else 0
        if self.dropped is not None:  # a missed tick: nothing runs, the torque is held
            if k < len(self.dropped) and self.dropped[k]:
                return
        periods = self.periods(k) if self.tick_times is not None else None
        n = self.n
        xd = context.get_discrete_state()
        x = self.device_state_input.Eval(context)
        F = self.human_force_input.Eval(context) if self._use_input_force else self._zero
        if self._own_observer and self._antiwindup:
            applied = self.applied_torque_input.Eval(context)
        else:
            applied = self._zero
        xs, tau, f = self._tick(xd.value(0), xd.value(1), x[:n], x[n : 2 * n], F,
                                       applied, periods=periods)
        discrete_state.set_value(0, xs)
        discrete_state.set_value(1, tau)
        if f:  # latched: the first fault stays readable on the `fault` port
            if not xd.value(2)[0]:
                discrete_state.set_value(2, np.array([float(f)]))
