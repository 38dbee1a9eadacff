"""The device as it is built, between the servo and the physics: the servo's velocity
estimator (encoder-only sensing) and the actuator's torque DAC
(:class:`~vtc_drake.config.EncoderSensing`, :class:`~vtc_drake.config.ActuatorConfig`;
wired by :mod:`vtc_drake.loop.diagram`; the compute delay and the amplifier are Drake's own
``ZeroOrderHold`` with an offset and ``FirstOrderLowPassFilter``)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, BasicVector_, LeafSystem, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from analysis.lti.estimators import estimator_state_space, steady_state
from vtc_drake.servo.layouts import Layout
from vtc_drake.systems.common import NO_TIME_DERIVATIVES

__all__ = ["VelocityEstimator", "VelocityEstimator_", "TorqueDac", "estimator_layout",
           "GravityCompensation", "GravityCompensation_"]


def estimator_layout(n: int, order: int) -> Layout:
    """The estimator's state: its realisation's ``order`` states of each joint i (``x<i>``)
    and the velocity it gave at the last tick (``velocity``, what the servo read)."""
    return Layout("EstimatorState", [(f"x{i}", order, True) for i in range(n)]
                  + [("velocity", n, True)])


@TemplateSystem.define("VelocityEstimator_")
def VelocityEstimator_(ScalarT):
    class Impl(LeafSystem_[ScalarT]):
        """Each joint's velocity from its sampled positions, the discrete transfer function
        ``(b, a)`` (powers of ``z⁻¹``, :mod:`analysis.lti.estimators`) run at the servo
        period ``T``.

        .. pydrake_system::

            name: VelocityEstimator
            input_ports:
            - position
            output_ports:
            - velocity
            - last_velocity

        ``velocity`` at t_k is ``v̂_k = C x_k + D q_k``: the estimate from the samples up to
        ``q_k`` (direct feedthrough, what the servo's tick at t_k reads, as a real servo
        computes it in the tick). The update at t_k stores ``x_{k+1} = A x_k + B q_k`` and
        ``v̂_k`` (``last_velocity``, the logged value). It starts at rest at ``q0``.
        """

        def _construct(self, n, period, b, a, q0=None, converter=None):
            LeafSystem_[ScalarT].__init__(self, converter)
            self.n, self.period = int(n), float(period)
            self.b, self.a = np.asarray(b, float), np.asarray(a, float)
            A, B, C, D = estimator_state_space(self.b, self.a)
            self._A, self._B, self._C, self._D = A, B, C, D
            self.order = r = A.shape[0]
            self._q0 = np.zeros(n) if q0 is None else np.asarray(q0, float)
            x0 = np.concatenate([np.concatenate([steady_state(A, B, q) for q in self._q0])
                                 if r else np.zeros(0), np.zeros(n)])
            self.layout = estimator_layout(n, r)
            self._xd = self.DeclareDiscreteState(BasicVector_[ScalarT](x0))
            self.position_input = self.DeclareVectorInputPort("position", n)
            self.velocity_output = self.DeclareVectorOutputPort(
                "velocity", n, self._calc_velocity,
                prerequisites_of_calc={self.position_input.ticket(),
                                       self.discrete_state_ticket(self._xd)})
            self.last_velocity_output = self.DeclareVectorOutputPort(
                "last_velocity", n, self._calc_last,
                prerequisites_of_calc={self.discrete_state_ticket(self._xd)})
            self.DeclarePeriodicDiscreteUpdateEvent(period_sec=self.period, offset_sec=0.0,
                                                    update=self._update)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.n, other.period, other.b, other.a, other._q0,
                            converter=converter)

        if NO_TIME_DERIVATIVES is not None:  # see systems.common
            DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

        def _split(self, xd):
            r, n = self.order, self.n
            return xd[: r * n].reshape(n, r), xd[r * n :]

        def _estimate(self, x, q):
            C, D = self._C[0], self._D[0, 0]
            return np.array([C @ x[i] + D * q[i] if self.order else D * q[i]
                             for i in range(self.n)])

        def _calc_velocity(self, context, output):
            x, _ = self._split(context.get_discrete_state(self._xd).CopyToVector())
            output.SetFromVector(self._estimate(x, self.position_input.Eval(context)))

        def _calc_last(self, context, output):
            _, v = self._split(context.get_discrete_state(self._xd).CopyToVector())
            output.SetFromVector(v)

        def _update(self, context, discrete_state):
            x, _ = self._split(context.get_discrete_state(self._xd).CopyToVector())
            q = self.position_input.Eval(context)
            v = self._estimate(x, q)
            if self.order:
                A, B = self._A, self._B[:, 0]
                x_new = np.concatenate([A @ x[i] + B * q[i] for i in range(self.n)])
            else:
                x_new = np.zeros(0, dtype=v.dtype)
            discrete_state.get_mutable_vector(self._xd).SetFromVector(
                np.concatenate([x_new, v]))

    return Impl


VelocityEstimator = VelocityEstimator_[None]


@TemplateSystem.define("GravityCompensation_")
def GravityCompensation_(ScalarT):
    class Impl(LeafSystem_[ScalarT]):
        """The servo's gravity compensation from its *estimated* model: at each tick t_k it
        computes ``−τ̂_g(q̃_k)`` from the sampled position and adds it to the coupling's
        command, held over the period like it (``torque = command + compensation``).

        .. pydrake_system::

            name: GravityCompensation
            input_ports:
            - position
            - command
            - applied_torque
            output_ports:
            - torque
            - compensation
            - observer_torque

        ``observer_torque`` is the applied torque without the compensation (what the
        human-force observer, which knows no gravity, reads: its estimate then carries only
        the compensation's error ``τ_g − τ̂_g``). ``model.gravity_torque(q, g)``
        (:class:`~vtc_drake.models.base.ManipulatorModel`) gives τ̂_g.
        """

        def _construct(self, model, gravity, period, q0, converter=None):
            LeafSystem_[ScalarT].__init__(self, converter)
            self._model, self.period = model, float(period)
            self.gravity = np.asarray(gravity, float)
            self._q0 = np.asarray(q0, float)
            n = self.n = model.n
            self.layout = Layout("GravityCompensationState", [("tau", n, True)])
            x0 = -np.asarray(model.gravity_torque(self._q0, self.gravity), float)
            self._xd = self.DeclareDiscreteState(BasicVector_[ScalarT](x0))
            self.position_input = self.DeclareVectorInputPort("position", n)
            self.command_input = self.DeclareVectorInputPort("command", n)
            self.applied_input = self.DeclareVectorInputPort("applied_torque", n)
            state = {self.discrete_state_ticket(self._xd)}
            self.DeclareVectorOutputPort(
                "torque", n, lambda c, o: o.SetFromVector(
                    self.command_input.Eval(c) + c.get_discrete_state(self._xd).CopyToVector()),
                prerequisites_of_calc=state | {self.command_input.ticket()})
            self.DeclareStateOutputPort("compensation", self._xd)
            self.DeclareVectorOutputPort(
                "observer_torque", n, lambda c, o: o.SetFromVector(
                    self.applied_input.Eval(c) - c.get_discrete_state(self._xd).CopyToVector()),
                prerequisites_of_calc=state | {self.applied_input.ticket()})
            self.DeclarePeriodicDiscreteUpdateEvent(period_sec=self.period, offset_sec=0.0,
                                                    update=self._update)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._model, other.gravity, other.period, other._q0,
                            converter=converter)

        if NO_TIME_DERIVATIVES is not None:  # see systems.common
            DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

        def _update(self, context, discrete_state):
            q = self.position_input.Eval(context)
            tau = -np.asarray(self._model.gravity_torque(q, self.gravity))
            discrete_state.get_mutable_vector(self._xd).SetFromVector(tau)

    return Impl


GravityCompensation = GravityCompensation_[None]


class TorqueDac(LeafSystem):
    """The torque DAC: each joint's command rounded to its step ``Δ_i``
    (``Δ·round(τ/Δ)``; :meth:`~vtc_drake.config.ActuatorConfig.dac_step`). Stateless, direct
    feedthrough; double only (quantisation is not in the linear analysis: it is the
    ground truth's, see docs/analysis.md)."""

    def __init__(self, step):
        super().__init__()
        self.step = np.asarray(step, float)
        n = self.step.size
        self.command_input = self.DeclareVectorInputPort("command", n)
        self.torque_output = self.DeclareVectorOutputPort(
            "torque", BasicVector(n), self._calc,
            prerequisites_of_calc={self.command_input.ticket()})

    if NO_TIME_DERIVATIVES is not None:
        DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

    def quantise(self, tau: np.ndarray) -> np.ndarray:
        s = self.step
        return np.where(s > 0, s * np.round(tau / np.where(s > 0, s, 1.0)), tau)

    def _calc(self, context, output):
        output.SetFromVector(self.quantise(self.command_input.Eval(context)))
