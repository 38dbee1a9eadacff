"""Human-force disturbance observer (Chen et al. 2000; paper eqs 23-27, MATH.md section 5)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from vtc_drake.systems._common import as_square, as_vector

__all__ = ["ForceObserver", "ForceObserver_", "chen_two_link_gain"]


def chen_two_link_gain(c: float) -> np.ndarray:
    """Chen's two-link choice ``p = c (q̇1, q̇1 + q̇2)``, i.e. ``Y = c [[1, 0], [1, 1]]``."""
    return c * np.array([[1.0, 0.0], [1.0, 1.0]])


@TemplateSystem.define("ForceObserver_")
def ForceObserver_(T):
    class Impl(LeafSystem_[T]):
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
            LeafSystem_[T].__init__(self, converter)
            n = model.n
            self.n = n
            self._model = model
            self._Y = as_square("observer gain", gain, n)
            self._b = as_vector("observer damping", damping, n)
            self._state_size = 2 * n if state_size is None else int(state_size)
            self._v0 = np.zeros(n) if v0 is None else as_vector("v0", v0, n)
            # z(0) = −p(q̇0) so that the estimate starts at zero
            self._xc = self.DeclareContinuousState(BasicVector_[T](-self._Y @ self._v0))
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
            tau = self.torque_input.Eval(context) - self._b * v
            Y = self._Y
            # ż = L (Ĉ q̇ − τ − p − z) with L w = Y M̂^{-1} w
            w = self._model.bias(q, v) - tau - Y @ v - z
            zdot = Y @ self._model.solve_mass(q, w)
            derivatives.get_mutable_vector().SetFromVector(zdot)

    return Impl


ForceObserver = ForceObserver_[None]
