"""Human-force disturbance observer (Chen et al. 2000; paper eqs 23-27, docs/model.md, Human-force observer)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector_, LeafSystem_, ValueProducer
from pydrake.systems.scalar_conversion import TemplateSystem

from vtc_drake.errors import ConfigError
from vtc_drake.plan import as_square, as_vector
from vtc_drake.servo import kernels
from vtc_drake.servo.layouts import Layout, observer_layout
from vtc_drake.systems.common import NO_TIME_DERIVATIVES, model_terms

__all__ = [
    "DiscreteForceObserver",
    "DiscreteForceObserver_",
    "ForceObserver",
    "ForceObserver_",
    "chen_two_link_gain",
    "observer_derivative",
    "sampled_observer_estimate",
]


def observer_derivative(model, Y, damping, q, v, tau, z):
    """``ż = L (Ĉ q̇ − τ_model − p − z)`` with ``L w = Y M̂⁻¹ w``, ``p = Y q̇`` and
    ``τ_model = τ − b̂_d q̇``: the continuous observer's state rate (any scalar type; the
    compiled continuous half builds its expression from it)."""
    w = model.bias(q, v) - (tau - damping * v) - Y @ v - z
    return Y @ model.solve_mass(q, w)


def chen_two_link_gain(c: float) -> np.ndarray:
    """Chen's two-link choice ``p = c (q̇1, q̇1 + q̇2)``, i.e. ``Y = c [[1, 0], [1, 1]]``."""
    return c * np.array([[1.0, 0.0], [1.0, 1.0]])


@TemplateSystem.define("ForceObserver_")
def ForceObserver_(ScalarT):
    class Impl(LeafSystem_[ScalarT]):
        """Nonlinear disturbance observer estimating the human torque on the device.

        With the device model ``M̂, Ĉ, b̂_d`` (an *estimate*), ``p(q̇) = Y q̇`` and
        ``L(q) = Y M̂(q)^{-1}`` (so ``L M̂ q̈ = ṗ``)::

            ż = −L z + L (Ĉ q̇ − τ_model − p),   d̂ = z + p,   τ_model = τ − b̂_d q̇

        and the estimation error obeys ``ė = −L e`` for a constant human torque. ``Y`` is
        ``c [[1,0],[1,1]]`` for Chen's two-link design or any matrix making ``−Y M̂^{-1}``
        stable over the workspace (e.g. the LMI design of Mohammadi et al. 2013).
        ``torque`` is the applied (saturated) motor torque for the anti-wind-up, or the
        commanded one to reproduce wind-up.

        .. pydrake_system::

            name: ForceObserver
            input_ports:
            - device_state
            - torque
            output_ports:
            - human_torque_estimate

        ``device_state`` is ``[q, q̇, ...]`` (extra entries ignored), size ``state_size``.
        """

        def _construct(self, model, gain, damping, *, state_size=None, v0=None, converter=None):
            LeafSystem_[ScalarT].__init__(self, converter)
            n = model.n
            self.n = n
            self._model = model
            self._Y = as_square("observer gain", gain, n)
            self._b = as_vector("observer damping", damping, n)
            self._state_size = 2 * n if state_size is None else int(state_size)
            self._v0 = np.zeros(n) if v0 is None else as_vector("v0", v0, n)
            # z(0) = −p(q̇0) so that the estimate starts at zero
            self._xc = self.DeclareContinuousState(BasicVector_[ScalarT](-self._Y @ self._v0))
            self.layout = Layout("ObserverState", [("z", n, True)])
            self.device_state_input = self.DeclareVectorInputPort("device_state", self._state_size)
            self.torque_input = self.DeclareVectorInputPort("torque", n)
            self.estimate_output = self.DeclareVectorOutputPort(
                "human_torque_estimate",
                n,
                self._calc_estimate,
                prerequisites_of_calc={self.xc_ticket(), self.device_state_input.ticket()},
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self,
                other._model,
                other._Y,
                other._b,
                state_size=other._state_size,
                v0=other._v0,
                converter=converter,
            )

        @property
        def gain(self) -> np.ndarray:
            return self._Y.copy()

        def _calc_estimate(self, context, output):
            n = self.n
            z = context.get_continuous_state_vector().CopyToVector()
            v = self.device_state_input.Eval(context)[n : 2 * n]
            output.SetFromVector(z + self._Y @ v)

        def DoCalcTimeDerivatives(self, context, derivatives):
            n = self.n
            z = context.get_continuous_state_vector().CopyToVector()
            x = self.device_state_input.Eval(context)
            q, v = x[:n], x[n : 2 * n]
            zdot = observer_derivative(self._model, self._Y, self._b, q, v,
                                       self.torque_input.Eval(context), z)
            derivatives.get_mutable_vector().SetFromVector(zdot)

    return Impl


ForceObserver = ForceObserver_[None]


def sampled_observer_estimate(model, Y, damping, period, x, q, v, tau):
    """One sample of the discrete-time observer (:func:`vtc_drake.servo.equations.observer_sample`,
    in the scalar type of the inputs): ``(d̂_k, p_k, c_k)`` from the state ``x``
    (:func:`~vtc_drake.servo.layouts.observer_layout`), the sample ``q, v`` at t_k and the applied
    torque ``tau`` held over ``[t_{k−1}, t_k)``, with the estimated model ``model``."""
    lay = observer_layout(len(q))
    M, dM = model_terms(model, q)
    eq = kernels.impl(x, q, v, tau, M)
    return eq.observer_sample(Y, damping, float(period), x[lay.d_hat], x[lay.q], x[lay.p],
                              x[lay.c], x[lay.index("primed")], q, v, tau, M, dM)


@TemplateSystem.define("DiscreteForceObserver_")
def DiscreteForceObserver_(ScalarT):
    class Impl(LeafSystem_[ScalarT]):
        """The human-force observer sampled at the servo period, as a haptic servo runs it.

        Same design as :class:`ForceObserver` (``L = Y M̂^{-1}``, the estimated model, the
        applied or commanded torque), discretised by :func:`sampled_observer_estimate`: it
        reads the device at the ticks only. ``human_torque_estimate`` at t_k is d̂_k, computed
        from the state and the sample at t_k (the coupling uses it at the same tick).

        .. pydrake_system::

            name: DiscreteForceObserver
            input_ports:
            - device_state
            - torque
            output_ports:
            - human_torque_estimate

        Discrete state: :func:`~vtc_drake.servo.layouts.observer_layout`.
        """

        if NO_TIME_DERIVATIVES is not None:  # no continuous state (systems._common)
            DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

        def _construct(self, model, gain, damping, period, *, state_size=None, converter=None):
            LeafSystem_[ScalarT].__init__(self, converter)
            if not period > 0:
                raise ConfigError(f"period={period!r} must be > 0")
            n = model.n
            self.n = n
            self.period = float(period)
            self._model = model
            self._Y = as_square("observer gain", gain, n)
            self._b = as_vector("observer damping", damping, n)
            self._state_size = 2 * n if state_size is None else int(state_size)
            self.layout = observer_layout(n)
            self._xd = self.DeclareDiscreteState(self.layout.size)
            self.device_state_input = self.DeclareVectorInputPort("device_state", self._state_size)
            self.torque_input = self.DeclareVectorInputPort("torque", n)
            self._sample = self.DeclareCacheEntry(
                description="observer sample at t_k",
                value_producer=ValueProducer(
                    allocate=lambda: AbstractValue.Make(np.zeros(3 * n)),
                    calc=self._calc_sample,
                ),
                prerequisites_of_calc={
                    self.xd_ticket(),
                    self.device_state_input.ticket(),
                    self.torque_input.ticket(),
                },
            )
            self.estimate_output = self.DeclareVectorOutputPort(
                "human_torque_estimate",
                n,
                self._calc_estimate,
                prerequisites_of_calc={self._sample.ticket()},
            )
            self.DeclarePeriodicDiscreteUpdateEvent(
                period_sec=self.period, offset_sec=0.0, update=self._update
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._model, other._Y, other._b, other.period,
                            state_size=other._state_size, converter=converter)

        @property
        def gain(self) -> np.ndarray:
            return self._Y.copy()

        def _calc_sample(self, context, value):
            n = self.n
            x = context.get_discrete_state(self._xd).CopyToVector()
            xs = self.device_state_input.Eval(context)
            d_hat, p, c = sampled_observer_estimate(
                self._model, self._Y, self._b, self.period, x, xs[:n], xs[n : 2 * n],
                self.torque_input.Eval(context))
            value.set_value(np.concatenate([d_hat, p, c]))

        def _calc_estimate(self, context, output):
            output.SetFromVector(self._sample.Eval(context)[: self.n])

        def _update(self, context, discrete_state):
            n = self.n
            s = self._sample.Eval(context)
            q = self.device_state_input.Eval(context)[:n]
            discrete_state.get_mutable_vector(self._xd).SetFromVector(
                np.concatenate([s[:n], q, s[n:], [s[0] * 0.0 + 1.0]]))

    return Impl


DiscreteForceObserver = DiscreteForceObserver_[None]
