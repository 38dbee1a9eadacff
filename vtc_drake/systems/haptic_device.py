"""The continuous-time haptic device (docs/model.md, Device)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from vtc_drake.errors import ConfigError
from vtc_drake.plan import as_vector
from vtc_drake.servo.layouts import device_layout
from vtc_drake.systems.common import clip

__all__ = ["HapticDevice", "HapticDevice_", "ENERGY_STATES", "device_derivatives",
           "device_powers"]

#: names of the optional energy-accounting states appended to (q, v)
ENERGY_STATES = ("human_work", "motor_work", "dissipated")


def device_powers(v, tau, f_h, damping):
    """The powers the device's energy integrals integrate (:data:`ENERGY_STATES`): the human's
    ``F_hᵀ v``, the motor's ``τᵀ v`` and the damping's ``vᵀ b_d v``. Any scalar type."""
    return [f_h @ v, tau @ v, v @ (damping * v)]


def device_derivatives(model, q, v, tau, f_h, damping):
    """``ẋ`` of the device's state ``[q, v]``: ``M(q) v̇ + C(q, v) v = τ − b_d v + F_h`` with
    ``τ`` the applied (saturated) torque. Float, AutoDiffXd (the analysis) or symbolic
    ``Expression`` (the compiled continuous half,
    :func:`~vtc_drake.systems.symbolic_backend.device_dynamics_system`)."""
    vdot = model.forward_dynamics(q, v, tau - damping * v + f_h)
    return list(v) + list(vdot)


@TemplateSystem.define("HapticDevice_")
def HapticDevice_(ScalarT):
    class Impl(LeafSystem_[ScalarT]):
        """An n-DOF nonlinear haptic device:
        ``M(q) q̈ + C(q, q̇) q̇ = sat(τ_cmd) − b_d q̇ + F_human``.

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
        continuous state ``[q, q̇]``. The energy integrals are their own system (the diagram's
        ``energy``, :func:`~vtc_drake.systems.symbolic_backend.device_energy_system`).
        """

        def _construct(
            self,
            model,
            damping,
            torque_limit=None,
            q0=None,
            v0=None,
            *,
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

        def _calc_applied_torque(self, context, output):
            tau = self.torque_input.Eval(context)
            output.SetFromVector(clip(tau, self._lim))

        def DoCalcTimeDerivatives(self, context, derivatives):
            n = self.n
            x = context.get_continuous_state_vector().CopyToVector()
            q, v = x[:n], x[n : 2 * n]
            tau = self.applied_torque_output.Eval(context)
            f_h = self.human_input.Eval(context)
            xdot = device_derivatives(self._model, q, v, tau, f_h, self._b)
            derivatives.get_mutable_vector().SetFromVector(np.array(xdot, dtype=x.dtype))

    return Impl


HapticDevice = HapticDevice_[None]
