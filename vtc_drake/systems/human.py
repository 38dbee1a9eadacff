"""Human operator models (docs/model.md, Human): an impedance tracking an intended hand trajectory,
and a pure force profile."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from vtc_drake.errors import ConfigError
from vtc_drake.models.hand import HandTrajectory
from vtc_drake.plan import as_vector
from vtc_drake.systems.common import NO_TIME_DERIVATIVES

__all__ = [
    "HandTrajectory",
    "ImpedanceHuman",
    "ImpedanceHuman_",
    "ForceProfileHuman",
    "hand_impedance_gain",
    "ForceProfileHuman_",
    "TaskSpaceHuman",
]





def _time_value(context) -> float:
    t = context.get_time()
    v = getattr(t, "value", None)
    return float(v()) if callable(v) else float(t)


def hand_impedance_gain(stiffness, damping, n: int, device_state_size: int) -> np.ndarray:
    """``D`` with ``F_h = D [q_h; x] = K_h (q_h − q) − B_h q̇`` for the device state
    ``x = [q, q̇, ...]``: the impedance hand's law, one matrix for :class:`ImpedanceHuman` and
    for the compiled hand (a ``MatrixGain``,
    :func:`~vtc_drake.systems.symbolic_backend.impedance_human_system`)."""
    K = np.diag(np.asarray(stiffness, float))
    B = np.diag(np.asarray(damping, float))
    D = np.zeros((n, n + device_state_size))
    D[:, :n] = K
    D[:, n : 2 * n] = -K
    D[:, 2 * n : 3 * n] = -B
    return D


@TemplateSystem.define("ImpedanceHuman_")
def ImpedanceHuman_(ScalarT):
    class Impl(LeafSystem_[ScalarT]):
        """A human hand as an impedance: ``F = K_h (q_h(t) − q) − B_h q̇`` on the device.

        .. pydrake_system::

            name: ImpedanceHuman
            input_ports:
            - device_state
            output_ports:
            - human_torque
        """

        if NO_TIME_DERIVATIVES is not None:  # no continuous state (systems._common)
            DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

        def _construct(self, stiffness, damping, trajectory, *, state_size=None, converter=None):
            LeafSystem_[ScalarT].__init__(self, converter)
            n = trajectory.n
            self.n = n
            self._K = as_vector("human.stiffness", stiffness, n)
            self._B = as_vector("human.damping", damping, n)
            if (self._K < 0).any() or (self._B < 0).any():
                raise ConfigError(
                    f"human stiffness {self._K.tolist()} and damping {self._B.tolist()} "
                    "must be >= 0"
                )
            self.trajectory = trajectory
            self._state_size = 2 * n if state_size is None else int(state_size)
            self._D = hand_impedance_gain(self._K, self._B, n, self._state_size)
            self.device_state_input = self.DeclareVectorInputPort("device_state", self._state_size)
            self.human_torque_output = self.DeclareVectorOutputPort(
                "human_torque",
                n,
                self._calc,
                prerequisites_of_calc={self.time_ticket(), self.device_state_input.ticket()},
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self,
                other._K,
                other._B,
                other.trajectory,
                state_size=other._state_size,
                converter=converter,
            )

        @property
        def stiffness(self) -> np.ndarray:
            return self._K.copy()

        @property
        def damping(self) -> np.ndarray:
            return self._B.copy()

        def _calc(self, context, output):
            x = self.device_state_input.Eval(context)
            qh = self.trajectory(_time_value(context))
            output.SetFromVector(self._D @ np.concatenate([qh, x]))

    return Impl


@TemplateSystem.define("ForceProfileHuman_")
def ForceProfileHuman_(ScalarT):
    class Impl(LeafSystem_[ScalarT]):
        """A human that applies a prescribed torque profile ``F(t)`` whatever the motion.

        .. pydrake_system::

            name: ForceProfileHuman
            input_ports:
            - device_state
            output_ports:
            - human_torque

        (``device_state`` is accepted, and ignored, so both human models wire the same way.)
        """

        if NO_TIME_DERIVATIVES is not None:  # no continuous state (systems._common)
            DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

        def _construct(self, profile, *, state_size=None, converter=None):
            LeafSystem_[ScalarT].__init__(self, converter)
            self.n = profile.n
            self.trajectory = profile
            self._state_size = 2 * profile.n if state_size is None else int(state_size)
            self.device_state_input = self.DeclareVectorInputPort("device_state", self._state_size)
            self.human_torque_output = self.DeclareVectorOutputPort(
                "human_torque", self.n, self._calc, prerequisites_of_calc={self.time_ticket()}
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self, other.trajectory, state_size=other._state_size, converter=converter
            )

        def _calc(self, context, output):
            output.SetFromVector(self.trajectory(_time_value(context)))

    return Impl


ImpedanceHuman = ImpedanceHuman_[None]
ForceProfileHuman = ForceProfileHuman_[None]


class TaskSpaceHuman(LeafSystem):
    """A hand holding a point of the device's last link with a Cartesian impedance
    (docs/model.md, Human, in the workspace): ``F_h = Jᵀ (K_h (x_h(t) − x) − B_h J q̇)``.

    The device's kinematics is a ``MultibodyPlant`` of its arm (a planar chain's URDF, or the
    model file): ``x`` the world position of ``point`` in the last body's frame, ``J`` its
    translational Jacobian. Double only (the analysis does not linearise this hand).

    .. pydrake_system::

        name: TaskSpaceHuman
        input_ports:
        - device_state
        output_ports:
        - human_torque
        - hand_position
    """

    if NO_TIME_DERIVATIVES is not None:  # no continuous state (systems._common)
        DoCalcTimeDerivatives = NO_TIME_DERIVATIVES

    def __init__(self, arm, stiffness, damping, trajectory, point=(), *, state_size=None):
        super().__init__()
        from pydrake.multibody.plant import MultibodyPlant

        from vtc_drake.models.multibody import add_arm

        plant = MultibodyPlant(0.0)
        models = add_arm(plant, arm)
        plant.Finalize()
        self.n = n = plant.num_velocities()
        self._plant, self._ctx = plant, plant.CreateDefaultContext()
        last = max((plant.get_joint(j) for j in plant.GetJointIndices(models[0])
                    if plant.get_joint(j).num_velocities() > 0),
                   key=lambda j: j.velocity_start())
        self._frame = last.child_body().body_frame()
        if len(point):
            self._point = as_vector("human.point", point, 3)
        elif arm.model_file:
            self._point = np.zeros(3)
        else:
            self._point = np.array([float(arm.lengths[-1]), 0.0, 0.0])
        self._K = np.diag(as_vector("human.stiffness", stiffness, 3))
        self._B = np.diag(as_vector("human.damping", damping, 3))
        if trajectory.n != 3:
            raise ConfigError(f"human.waypoints have {trajectory.n} coordinates, a task-space "
                              "hand's have 3 (x, y, z)")
        self._traj = trajectory
        size = 2 * n if state_size is None else int(state_size)
        self.device_state_input = self.DeclareVectorInputPort("device_state", size)
        self.human_torque_output = self.DeclareVectorOutputPort(
            "human_torque", n, self._calc,
            prerequisites_of_calc={self.time_ticket(), self.device_state_input.ticket()})
        self.hand_position_output = self.DeclareVectorOutputPort(
            "hand_position", 3, lambda c, out: out.SetFromVector(self._traj(c.get_time())),
            prerequisites_of_calc={self.time_ticket()})

    def kinematics(self, q):
        """``(x, J)``: the handle's world position and translational Jacobian at ``q``."""
        from pydrake.multibody.tree import JacobianWrtVariable

        p, ctx = self._plant, self._ctx
        p.SetPositions(ctx, np.asarray(q, float))
        x = p.CalcPointsPositions(ctx, self._frame, self._point, p.world_frame())[:, 0]
        J = p.CalcJacobianTranslationalVelocity(ctx, JacobianWrtVariable.kV, self._frame,
                                                self._point, p.world_frame(), p.world_frame())
        return x, J

    def torque(self, t, q, v):
        x, J = self.kinematics(q)
        f = self._K @ (self._traj(t) - x) - self._B @ (J @ v)
        return J.T @ f

    def _calc(self, context, output):
        xd = self.device_state_input.Eval(context)
        n = self.n
        output.SetFromVector(self.torque(context.get_time(), xd[:n], xd[n : 2 * n]))
