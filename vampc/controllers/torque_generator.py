"""Torque generator of Section 5.2: the MPC's planned acceleration to a joint torque at 1 kHz.

Eq. 24 solved for the torque, with the measured state and force (Eq. 1)::

    tau = M(q) u + C(q, dq) dq + G(q) + J(q)^T F_meas

``u`` is the acceleration the MPC planned for the current step (held between MPC updates),
``q, dq`` the joint sensors and ``F_meas`` the force sensor (the force the tool exerts on the
environment, world frame). The torque is returned *raw*: the simulator logs it as the commanded
torque and applies the actuator saturation itself, so that a controller that ignores the torque
limits (the ``classical`` MPC) shows its violations. :class:`TorqueCommand` says whether the
command would saturate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vampc._validation import fit_and_finite
from vampc.errors import ControllerError

if TYPE_CHECKING:
    from vampc.model.robot import RobotModel

__all__ = ["TorqueCommand", "TorqueGenerator"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TorqueCommand:
    """One output of the torque generator.

    Attributes:
        torque_Nm: tau = M u + C dq + G + J^T F_meas, N m, shape (n,) (not clipped).
        saturates: True if some |tau_j| exceeds its limit (the actuator would clip it).
        max_excess_Nm: Largest ``|tau_j| - limit_j`` (<= 0 when within the limits), N m.
        contact_torque_Nm: The ``J(q)^T F_meas`` term of ``torque_Nm``, N m, shape (n,), or
            None when the force is None or zero (no Jacobian computed). The disturbance
            observer takes it as its contact torque (one frame Jacobian per call, not two).
    """

    torque_Nm: FloatArray
    saturates: bool
    max_excess_Nm: float
    contact_torque_Nm: FloatArray | None = None


def _excess(tau_Nm: float, limit_Nm: float) -> float:
    """``|tau| - limit`` of one joint, N m."""
    return abs(tau_Nm) - limit_Nm


class TorqueGenerator:
    """Computed torque of the planned acceleration (Section 5.2, Eq. 24 for T).

    Evaluates ``RobotModel.inverse_dynamics`` (Eq. 1) on the robot's workspace; not thread-safe.

    Args:
        robot: The controller's robot model.
        torque_limit_Nm: Symmetric actuator limits per joint, N m, shape (n,) (only used to
            report saturation).

    Raises:
        ControllerError: If the limits do not have shape (n,).
    """

    def __init__(self, robot: RobotModel, torque_limit_Nm: ArrayLike) -> None:
        self.robot = robot
        self.n = int(robot.n)
        limit = np.asarray(torque_limit_Nm, dtype=np.float64)
        if limit.shape != (self.n,):
            raise ControllerError(f"torque_limit_Nm must have shape ({self.n},), got {limit.shape}")
        self.torque_limit_Nm = limit
        self._limits = limit.tolist()  # Python floats for the 1 kHz saturation report

    def torque(
        self,
        q: ArrayLike,
        dq: ArrayLike,
        acceleration_rad_s2: ArrayLike,
        force_world_N: ArrayLike | None = None,
    ) -> TorqueCommand:
        """tau = M(q) u + C(q, dq) dq + G(q) + J(q)^T F_meas (Eq. 24 solved for T, Eq. 1).

        Args:
            q: Measured joint positions, rad, shape (n,).
            dq: Measured joint velocities, rad/s, shape (n,).
            acceleration_rad_s2: Planned joint acceleration u, rad/s^2, shape (n,).
            force_world_N: Measured force on the environment, world, N, shape (3,), or None.

        Returns:
            The raw torque and whether it would saturate.

        Raises:
            ControllerError: On a wrong shape or a non-finite input.
        """
        # dtype=float (float64) is several times cheaper to resolve than dtype=np.float64.
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        u = np.asarray(acceleration_rad_s2, dtype=float)
        shape = (self.n,)
        # This runs at 1 kHz: one shape test and one scalar NaN/inf test; details on failure.
        if not fit_and_finite(shape, q, dq, u):
            for name, value in (("q", q), ("dq", dq), ("acceleration_rad_s2", u)):
                self._vector(value, name)
        f: FloatArray | None = None
        if force_world_N is not None:
            f = np.asarray(force_world_N, dtype=float)
            if f.shape != (3,):
                raise ControllerError(f"force_world_N must be a finite 3-vector, got {f}")
            fx, fy, fz = f.tolist()
            if not math.isfinite(fx + fy + fz):
                raise ControllerError(f"force_world_N must be a finite 3-vector, got {f}")
            if fx == 0.0 and fy == 0.0 and fz == 0.0:
                f = None  # J^T 0 = 0: skip the Jacobian
        tau, contact = self.torque_unchecked(q, dq, u, f)
        excess = self.max_excess_Nm(tau)
        return TorqueCommand(
            torque_Nm=tau,
            saturates=excess > 0.0,
            max_excess_Nm=excess,
            contact_torque_Nm=contact,
        )

    def torque_unchecked(
        self,
        q: FloatArray,
        dq: FloatArray,
        acceleration_rad_s2: FloatArray,
        force_world_N: FloatArray | None,
    ) -> tuple[FloatArray, FloatArray | None]:
        """:meth:`torque` without the checks and the saturation report (the controller's 1 kHz
        path, whose observation is checked once where it enters).

        Args:
            q: Measured joint positions, rad, finite float64 array of shape (n,).
            dq: Measured joint velocities, rad/s, finite float64 array of shape (n,).
            acceleration_rad_s2: Planned joint acceleration u, rad/s^2, finite float64 (n,).
            force_world_N: Force on the environment, world, N, finite float64 (3,), or None
                for a zero force (no frame Jacobian).

        Returns:
            ``(tau, J^T F)``: the raw torque ``M u + C dq + G + J^T F``, N m, shape (n,) (a new
            array), and its contact term (None when ``force_world_N`` is None).
        """
        # Eq. 24 solved for T: tau = M u + C dq + G + J^T F_meas (Eq. 1).
        tau = self.robot.inverse_dynamics_unchecked(q, dq, acceleration_rad_s2)
        if force_world_N is None:
            return tau, None
        contact = self.robot.ee_force_torque_unchecked(q, force_world_N)
        tau += contact
        return tau, contact

    def max_excess_Nm(self, torque_Nm: FloatArray) -> float:
        """Largest ``|tau_j| - limit_j`` of a torque, N m (> 0: the actuators would clip it).

        Args:
            torque_Nm: Joint torques, N m, float64 array of shape (n,).
        """
        return max(map(_excess, torque_Nm.tolist(), self._limits))

    def _vector(self, value: ArrayLike, name: str) -> FloatArray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (self.n,):
            raise ControllerError(f"{name} must have shape ({self.n},), got {arr.shape}")
        if not math.isfinite(float(arr @ arr)):  # NaN or inf anywhere (cheaper than isfinite)
            raise ControllerError(f"{name} must be finite, got {arr}")
        return arr
