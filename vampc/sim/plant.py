"""The plant: what the simulation loop integrates (the robot in its contact environment).

:class:`Plant` says what a plant must do for :func:`vampc.sim.loop.simulate`: start from an
initial state, advance under a joint torque held for one step, and report at its current state the
tool pose and the contact force the tool exerts on the environment (world frame). The loop reads
nothing else, so another physics engine (e.g. MuJoCo with its own contact solver) can stand in.

:class:`PinocchioPlant` is the plant of the paper's Section 5.2: the controller's own rigid-body
model (:class:`~vampc.model.robot.RobotModel`, Pinocchio's ABA) with the scenario's unilateral
spring-damper planes (:class:`~vampc.model.contact.Environment`, Eq. 10), integrated by
semi-implicit Euler::

    ddq = FD(q, dq, tau, F_e)      M ddq + C dq + G + J^T F_e = tau      (Eq. 1)
    dq <- dq + dt ddq
    q  <- q + dt dq

with the contact force ``F_e`` of the state at the start of the step.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vampc.errors import SimulationError

if TYPE_CHECKING:
    from vampc.model.contact import Environment
    from vampc.model.robot import RobotModel

__all__ = ["PinocchioPlant", "Plant", "PlantState"]

FloatArray = NDArray[np.float64]


class PlantState(NamedTuple):
    """The plant's true state and what the sensors read from it, at one time.

    Attributes:
        q: Joint positions, rad (m for prismatic joints), shape (n,).
        dq: Joint velocities, rad/s, shape (n,).
        tool_position_world_m: Position of the tool (end-effector frame origin), world, m, (3,).
        tool_rotation_world: Tool frame -> world rotation, shape (3, 3).
        contact_force_world_N: Force the tool exerts on the environment, world frame, N, (3,)
            (zeros out of contact).
    """

    q: FloatArray
    dq: FloatArray
    tool_position_world_m: FloatArray
    tool_rotation_world: FloatArray
    contact_force_world_N: FloatArray


class Plant(ABC):
    """A simulated robot in its environment, advanced by :meth:`step` under joint torques.

    The loop calls :meth:`reset` once, then :meth:`step` once per plant period with the
    saturated torque, and reads the returned :class:`PlantState`. A plant does not clip the
    torque (the loop applies the actuator saturation) and does not add sensor noise
    (:mod:`vampc.sim.sensors`). The returned arrays must not be modified by the caller.

    Attributes:
        n: Number of joints.
    """

    n: int

    @abstractmethod
    def reset(self, q0: ArrayLike, dq0: ArrayLike) -> PlantState:
        """Place the plant at an initial state.

        Args:
            q0: Joint positions, rad, shape (n,).
            dq0: Joint velocities, rad/s, shape (n,).

        Returns:
            The state at the initial time.

        Raises:
            SimulationError: If the state has the wrong shape or is not finite.
        """

    @abstractmethod
    def step(self, tau_Nm: FloatArray, dt_s: float) -> PlantState:
        """Advance by ``dt_s`` under the joint torque ``tau_Nm`` held over the step.

        Args:
            tau_Nm: Applied joint torques (already saturated), N m, float64 shape (n,).
            dt_s: Step, s (> 0).

        Returns:
            The state at the end of the step.
        """

    @property
    @abstractmethod
    def state(self) -> PlantState:
        """The current state (the last one :meth:`reset` or :meth:`step` returned)."""


class PinocchioPlant(Plant):
    """The controller's rigid-body model with spring-damper contact planes (Section 5.2).

    Args:
        robot: The plant's own robot model (not the controller's: its workspace is used here).
        environment: The contact planes.

    Attributes:
        robot: The robot model.
        environment: The contact environment.
        n: Number of joints.
    """

    def __init__(self, robot: RobotModel, environment: Environment) -> None:
        self.robot = robot
        self.environment = environment
        self.n = int(robot.n)
        self._free_space = environment.is_empty
        self._zero3 = np.zeros(3)
        self._zero3.flags.writeable = False
        self._state: PlantState | None = None
        self._contact_force: FloatArray | None = None  # the state's force, None when zero

    @property
    def state(self) -> PlantState:
        if self._state is None:
            raise SimulationError("PinocchioPlant: call reset() before reading the state")
        return self._state

    def reset(self, q0: ArrayLike, dq0: ArrayLike) -> PlantState:
        q = self._initial(q0, "q0")
        dq = self._initial(dq0, "dq0")
        self._state = self._observe(q, dq)
        return self._state

    def step(self, tau_Nm: FloatArray, dt_s: float) -> PlantState:
        state = self._state
        if state is None:
            raise SimulationError("PinocchioPlant: call reset() before step()")
        q, dq = state.q, state.dq
        # Eq. 1 with the contact force of the current state (no Jacobian term without a force:
        # J^T 0 = 0).
        ddq = self.robot.forward_dynamics_unchecked(q, dq, tau_Nm, self._contact_force)
        # Semi-implicit (symplectic) Euler, dq <- dq + dt ddq, q <- q + dt dq, in place on the
        # fresh arrays of this step (the previous state's arrays are never modified).
        ddq *= dt_s
        ddq += dq
        dq = ddq
        step = dt_s * dq
        step += q
        q = step
        self._state = self._observe(q, dq)
        return self._state

    def _observe(self, q: FloatArray, dq: FloatArray) -> PlantState:
        """Tool pose and contact force at ``(q, dq)`` (one kinematics pass)."""
        rotation, position, velocity = self.robot.ee_pose_velocity_unchecked(q, dq)
        if self._free_space:
            force, self._contact_force = self._zero3, None
        else:
            force = self.environment.force_on_environment(position, velocity)
            fx, fy, fz = force.tolist()  # cheaper than force.any() on three values
            self._contact_force = force if fx != 0.0 or fy != 0.0 or fz != 0.0 else None
        return PlantState(q, dq, position, rotation, force)

    def _initial(self, value: ArrayLike, name: str) -> FloatArray:
        arr = np.array(value, dtype=np.float64)
        if arr.shape != (self.n,) or not np.all(np.isfinite(arr)):
            raise SimulationError(
                f"PinocchioPlant: {name} must be {self.n} finite values, got {np.asarray(value)!r}"
            )
        return arr
