"""The continuous-time haptic device (docs/model.md, Device, Friction and Gravity)."""

from __future__ import annotations

import copy
import dataclasses as dc

import numpy as np
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from vtc_drake.config import FrictionConfig
from vtc_drake.errors import ConfigError
from vtc_drake.models import gravity_vector
from vtc_drake.plan import as_vector
from vtc_drake.servo.layouts import device_layout
from vtc_drake.systems.common import clip

__all__ = ["HapticDevice", "HapticDevice_", "ENERGY_STATES", "FRICTION_STATE", "JointFriction",
           "device_derivatives", "device_friction", "device_gravity", "device_powers",
           "energy_states", "friction_torque"]

#: the device's energy integrals (the ``energy`` system's state, logged as ``device_<name>``):
#: the hand's work, the motors' work and the damping b_d's dissipation
ENERGY_STATES = ("human_work", "motor_work", "dissipated")
#: the friction's dissipation ``∫ −τ_fᵀ v dt`` (≥ 0): a fourth energy integral, after
#: :data:`ENERGY_STATES`, only when the device has friction (:func:`energy_states`)
FRICTION_STATE = "friction"


@dc.dataclass(frozen=True)
class JointFriction:
    """A device's friction as the equation reads it (:func:`device_friction` makes it from a
    :class:`~vtc_drake.config.FrictionConfig`): per joint the Coulomb torque ``F_c`` and the
    breakaway torque ``F_s`` (``= F_c`` without a Stribeck term), the Stribeck velocity
    ``v_s`` and the regularisation ``v_r``; ``joints`` those with any friction."""

    coulomb: np.ndarray
    breakaway: np.ndarray
    stribeck_velocity: float
    regularization: float

    @property
    def joints(self) -> list[int]:
        return [i for i in range(len(self.coulomb))
                if self.coulomb[i] > 0.0 or self.breakaway[i] > 0.0]


def device_friction(friction, n: int) -> JointFriction | None:
    """The friction of an n-joint device from a :class:`~vtc_drake.config.FrictionConfig`
    (validated on a copy: a bad field is a ``ConfigError`` naming ``friction.<field>``), a
    :class:`JointFriction` (as is) or None; None when there is none (no torque above zero),
    so a device without friction runs today's equation bit for bit."""
    if friction is None or isinstance(friction, JointFriction):
        return friction
    if not isinstance(friction, FrictionConfig):
        raise ConfigError(f"friction={friction!r} must be a FrictionConfig or None")
    f = copy.deepcopy(friction)
    f.validate("friction", n)
    if not f.any:
        return None
    coulomb = np.asarray(f.coulomb or [0.0] * n, float)
    breakaway = f.breakaway(n)
    coulomb.setflags(write=False)
    breakaway.setflags(write=False)
    return JointFriction(coulomb, breakaway, f.stribeck_velocity, f.regularization)


def device_gravity(gravity) -> np.ndarray | None:
    """The gravity vector (m/s², the device's base frame) as a float 3-vector, or None for
    none (None, an empty list or zeros: the device's equation as without gravity, bit for
    bit). A bad vector is a ``ConfigError``."""
    if gravity is None or len(gravity) == 0:
        return None
    try:
        g = gravity_vector(gravity)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    return g if g.any() else None


def energy_states(friction=None) -> tuple[str, ...]:
    """The device's energy integrals: :data:`ENERGY_STATES`, and :data:`FRICTION_STATE` when
    ``friction`` (a config, a :class:`JointFriction` or None) has any."""
    on = isinstance(friction, JointFriction) or (
        isinstance(friction, FrictionConfig) and friction.any)
    return ENERGY_STATES + ((FRICTION_STATE,) if on else ())


def friction_torque(v, friction: JointFriction) -> np.ndarray:
    """``τ_f = −(F_c + (F_s − F_c) exp(−(v/v_s)²)) tanh(v/v_r)`` per joint (zero on a joint
    without friction). Float, AutoDiffXd or symbolic ``Expression`` (``np.tanh``/``np.exp``
    on a one-entry array dispatch to the entry's own ``tanh``/``exp``; numpy's spurious
    floating-point flags on object arrays are silenced)."""
    v = np.asarray(v)
    if v.dtype == object:
        with np.errstate(all="ignore"):
            return _friction_torque(v, friction, v * 0.0)
    return _friction_torque(v, friction, np.zeros(v.shape))


def _friction_torque(v, f: JointFriction, tau):
    for i in f.joints:
        fc, fs = float(f.coulomb[i]), float(f.breakaway[i])
        x = v[i : i + 1]
        level = fc if fs == fc else fc + (fs - fc) * np.exp(-(x / f.stribeck_velocity) ** 2)
        tau[i] = (-level * np.tanh(x / f.regularization))[0]
    return tau


def device_powers(v, tau, f_h, damping, friction: JointFriction | None = None):
    """The powers the device's energy integrals integrate (:func:`energy_states`): the human's
    ``F_hᵀ v``, the motor's ``τᵀ v``, the damping's ``vᵀ b_d v`` and, with ``friction``, the
    friction's dissipation ``−τ_fᵀ v`` (≥ 0). Any scalar type."""
    powers = [f_h @ v, tau @ v, v @ (damping * v)]
    if friction is not None:
        powers.append(-(friction_torque(v, friction) @ v))
    return powers


def device_derivatives(model, q, v, tau, f_h, damping, friction=None, gravity=None):
    """``ẋ`` of the device's state ``[q, v]``:
    ``M(q) v̇ + C(q, v) v = τ − b_d v + τ_f(v) + τ_g(q) + F_h`` with ``τ`` the applied
    (saturated) torque, ``τ_f`` the joints' friction (:func:`friction_torque`; ``friction``
    a :class:`JointFriction`, a config or None) and ``τ_g`` gravity's generalized force
    (``model.gravity_torque``; ``gravity`` a float 3-vector, :func:`device_gravity`'s, or
    None). Without either, the
    equation is evaluated exactly as without the arguments. Float, AutoDiffXd (the
    analysis) or symbolic ``Expression`` (the compiled continuous half,
    :func:`~vtc_drake.systems.symbolic_backend.device_dynamics_system`)."""
    force = tau - damping * v + f_h
    friction = device_friction(friction, model.n)
    if friction is not None:
        force = force + friction_torque(v, friction)
    if gravity is not None:
        force = force + model.gravity_torque(q, gravity)
    vdot = model.forward_dynamics(q, v, force)
    return list(v) + list(vdot)


@TemplateSystem.define("HapticDevice_")
def HapticDevice_(ScalarT):
    class Impl(LeafSystem_[ScalarT]):
        """An n-DOF nonlinear haptic device:
        ``M(q) q̈ + C(q, q̇) q̇ = sat(τ_cmd) − b_d q̇ + τ_f(q̇) + τ_g(q) + F_human``.

        .. pydrake_system::

            name: HapticDevice
            input_ports:
            - torque
            - human_torque
            output_ports:
            - state
            - applied_torque

        ``torque`` is the commanded motor torque (held by the coupling between ticks);
        ``applied_torque`` is ``sat(torque)`` (per-joint limit ``torque_limit``), without the
        physical damping ``b_d``, which is physics, never commanded. ``state`` is the
        continuous state ``[q, q̇]``. ``friction`` (a :class:`~vtc_drake.config.FrictionConfig`
        or None) adds the joints' friction ``τ_f`` (:func:`friction_torque`), ``gravity`` (a
        3-vector in the base frame, or None) the model's ``τ_g`` (``gravity_torque``); both off
        by default. The energy integrals are their own system (the diagram's ``energy``,
        :func:`~vtc_drake.systems.symbolic_backend.device_energy_system`).
        """

        def _construct(
            self,
            model,
            damping,
            torque_limit=None,
            q0=None,
            v0=None,
            *,
            friction=None,
            gravity=None,
            converter=None,
        ):
            LeafSystem_[ScalarT].__init__(self, converter)
            n = model.n
            self.n = n
            self._model = model
            self._b = as_vector("damping", damping, n)
            if (self._b < 0).any():
                raise ConfigError(f"damping={self._b.tolist()!r} must be >= 0")
            lim = np.full(n, np.inf) if torque_limit is None else np.asarray(torque_limit, float)
            self._lim = as_vector("torque_limit", lim, n)
            if (self._lim <= 0).any():
                raise ConfigError(f"torque_limit={self._lim.tolist()!r} must be > 0")
            self._q0 = np.zeros(n) if q0 is None else as_vector("q0", q0, n)
            self._v0 = np.zeros(n) if v0 is None else as_vector("v0", v0, n)
            self._friction = device_friction(friction, n)
            self._gravity = device_gravity(gravity)
            x0 = np.concatenate([self._q0, self._v0])
            self._x0 = x0
            self.layout = device_layout(n)
            self._xc = self.DeclareContinuousState(BasicVector_[ScalarT](x0), n, n, 0)
            self.torque_input = self.DeclareVectorInputPort("torque", n)
            self.human_input = self.DeclareVectorInputPort("human_torque", n)
            self.state_output = self.DeclareStateOutputPort("state", self._xc)
            self.applied_torque_output = self.DeclareVectorOutputPort(
                "applied_torque",
                n,
                self._calc_applied_torque,
                prerequisites_of_calc={self.torque_input.ticket()},
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self,
                other._model,
                other._b,
                other._lim,
                other._q0,
                other._v0,
                friction=other._friction,
                gravity=other._gravity,
                converter=converter,
            )

        @property
        def model(self):
            return self._model

        @property
        def damping(self) -> np.ndarray:
            return self._b.copy()

        @property
        def torque_limit(self) -> np.ndarray:
            return self._lim.copy()

        @property
        def friction(self) -> JointFriction | None:
            return self._friction

        @property
        def gravity(self) -> np.ndarray | None:
            return None if self._gravity is None else self._gravity.copy()

        def _calc_applied_torque(self, context, output):
            tau = self.torque_input.Eval(context)
            output.SetFromVector(clip(tau, self._lim))

        def DoCalcTimeDerivatives(self, context, derivatives):
            n = self.n
            x = context.get_continuous_state_vector().CopyToVector()
            q, v = x[:n], x[n : 2 * n]
            tau = self.applied_torque_output.Eval(context)
            f_h = self.human_input.Eval(context)
            xdot = device_derivatives(self._model, q, v, tau, f_h, self._b, self._friction,
                                      self._gravity)
            derivatives.get_mutable_vector().SetFromVector(np.array(xdot, dtype=x.dtype))

    return Impl


HapticDevice = HapticDevice_[None]
