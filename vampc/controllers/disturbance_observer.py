"""Generalized-momentum disturbance observer: the joint torque the controller's model gets wrong.

The paper's torque generator (Section 5.2, Eq. 24 solved for the torque) computes
``tau = M u + C dq + G + J^T F_meas`` with the controller's robot model. When that model is
wrong (link masses, a payload), the arm does not realise the planned acceleration ``u``; the MPC
has no integral action, so a gravity error leaves a steady image and force error (docs/mpc.md,
"Disturbance observer"). This module estimates the error as a joint torque ``tau_dist`` in::

    M(q) ddq + C(q, dq) dq + G(q) = tau + tau_ext + tau_dist            (Eq. 1, model's M, C, G)

with ``tau`` the torque the actuators applied and ``tau_ext = -J(q)^T F_meas`` the contact
torque the torque generator already accounts for (``F_meas`` is the force the tool exerts on the
environment), so that the observer sees only the model error. For a plant with other dynamics
``M_t ddq + h_t = tau + tau_ext``, ``tau_dist = (M - M_t) ddq + (h - h_t)``; held at rest,
``tau_dist = G(q) - G_t(q)``. Subtracting the estimate from the command, ``tau = tau_cmd - r``,
makes the plant follow the model: ``M ddq + h = tau_cmd + tau_ext``.

The estimate is De Luca's generalized-momentum observer (De Luca and Mattone, ICRA 2003; Haddadin,
De Luca and Albu-Schaeffer, IEEE T-RO 2017, Eq. 19), with the momentum ``p = M(q) dq``::

    r(t) = K_O (p(t) - p(0) - int_0^t (tau + tau_ext + C(q, dq)^T dq - G(q) + r) ds)

which needs no joint acceleration and, since ``dp/dt = tau + tau_ext + C^T dq - G + tau_dist``
(``dM/dt = C + C^T``), gives ``dr/dt = K_O (tau_dist - r)``: a first-order low pass of the true
disturbance with bandwidth ``K_O`` (a constant disturbance at rest: ``r = d (1 - exp(-K_O t))``).

Discretisation, one :meth:`DisturbanceObserver.update` per plant period ``dt`` (1 kHz), from the
state ``k - 1`` to ``k``: the torques are held over the interval (as the plant holds them) and
the momentum balance is taken at the interval's start, as the semi-implicit Euler plant takes its
forces. The momentum change splits exactly into ``p_k - p_{k-1} = M_{k-1} (dq_k - dq_{k-1}) +
(M_k - M_{k-1}) dq_k``, whose second term is the interval's ``int dM/dt dq = int (C + C^T) dq``;
with it for ``dt`` times ``dM/dt dq`` in the integrand's ``C^T dq - G = dM/dt dq - (C dq + G)``,
the interval's mean disturbance is the model's Eq. 1 residual at the interval's start, one RNEA::

    y_k = M_{k-1} (dq_k - dq_{k-1}) / dt + C_{k-1} dq_{k-1} + G_{k-1} - tau_{k-1} - tau_ext,{k-1}
    r_k = r_{k-1} + (1 - exp(-K_O dt)) (y_k - r_{k-1})

and the low pass is discretised exactly (zero-order hold of ``y``). For ``K_O dt << 1`` this is
the forward-Euler step of the integral above; a constant disturbance at rest gives ``r_k = d (1 -
exp(-K_O k dt))`` exactly, the observer is stable for every ``K_O dt``, and on a semi-implicit
Euler plant of the model itself ``y_k = 0`` to rounding (no discretisation error: with the true
model the closed loop is that of the paper's torque generator). Cost: one Pinocchio call per
update (the RNEA), plus the frame Jacobian for the contact torque in contact
(:meth:`DisturbanceObserver.compensated_torque`; none when the caller passes the torque
generator's ``J^T F``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from vampc._validation import fit_and_finite
from vampc.controllers.base import FloatArray
from vampc.controllers.torque_generator import TorqueCommand
from vampc.errors import ControllerError
from vampc.params import PositiveNum, params_dataclass

if TYPE_CHECKING:
    from vampc.model.robot import RobotModel

__all__ = ["DisturbanceObserver", "DisturbanceObserverParams"]


def _excess(tau_Nm: float, limit_Nm: float) -> float:
    """``|tau| - limit`` of one joint, N m."""
    return abs(tau_Nm) - limit_Nm


@params_dataclass
class DisturbanceObserverParams:
    """Parameters of the generalized-momentum disturbance observer.

    Checked on construction (:class:`~vampc.errors.ConfigError` naming the key).

    Attributes:
        bandwidth_per_s: The observer gain K_O, 1/s (> 0): the estimate follows a step of the
            disturbance as ``1 - exp(-K_O t)`` (time constant ``1 / K_O`` s). Higher is faster
            and passes more sensor noise (``r`` is ``K_O`` times a momentum error: about
            ``K_O M sigma_dq`` for a velocity noise ``sigma_dq``). Default 50 (20 ms), chosen on
            the paper and UR5 cases with link masses scaled by 0.9 and 1.1 (docs/mpc.md,
            "Disturbance observer"): 10 and 20 converge later, 100 gains little.
    """

    bandwidth_per_s: PositiveNum = 50.0


class DisturbanceObserver:
    """Generalized-momentum observer of the model's joint-torque error (see module docstring).

    Uses the robot model's Pinocchio workspace (``robot.data``); not thread-safe, and the robot
    model must not be used elsewhere during a call (the controller's calls are sequential).

    Args:
        robot: The controller's robot model (its ``M``, ``C``, ``G``: the model whose error is
            estimated).
        params: The parameters (default :class:`DisturbanceObserverParams`).
        torque_limit_Nm: Symmetric actuator limits per joint, N m, shape (n,) (the controller's
            ``context.torque_limit_Nm``), used by :meth:`compensated_torque` to know the torque
            the actuators applied; None: ``robot.limits.torque_limit_Nm``.

    Attributes:
        params: The parameters.
        n: Number of joints.
        estimate_Nm: The last estimate r, N m, shape (n,) (zeros after :meth:`reset`; a copy).

    Raises:
        ControllerError: If ``torque_limit_Nm`` does not have shape (n,) or is not positive.
    """

    def __init__(
        self,
        robot: RobotModel,
        params: DisturbanceObserverParams | None = None,
        *,
        torque_limit_Nm: ArrayLike | None = None,
    ) -> None:
        self.robot = robot
        self.params = params if params is not None else DisturbanceObserverParams()
        self.n = int(robot.n)
        limit = np.asarray(
            robot.limits.torque_limit_Nm if torque_limit_Nm is None else torque_limit_Nm,
            dtype=np.float64,
        )
        if limit.shape != (self.n,) or not bool(np.all(limit > 0.0)):
            raise ControllerError(
                f"torque_limit_Nm must have shape ({self.n},) and be > 0, got {limit}"
            )
        self._limit_Nm = limit
        self._neg_limit_Nm = -limit
        self._limits = limit.tolist()  # Python floats for the 1 kHz saturation report
        self._gain_per_s = float(self.params.bandwidth_per_s)
        self._alpha_dt_s = math.nan  # the dt of _alpha_value
        self._alpha_value = 0.0  # 1 - exp(-K_O dt)
        self.reset()

    def reset(self) -> None:
        """Forget the state: the next :meth:`update` starts the observer (and returns zeros)."""
        self._r = np.zeros(self.n)
        self._q_prev: FloatArray | None = None  # the state of the last update
        self._dq_prev = np.zeros(self.n)
        # compensated_torque's memory: the torques over the interval that ends at its next call
        # (the contact torque None when it is zero).
        self._applied_Nm = np.zeros(self.n)
        self._external_Nm: FloatArray | None = None
        self._t_prev_s = -math.inf

    @property
    def estimate_Nm(self) -> FloatArray:
        """The last estimate r of ``tau_dist``, N m, shape (n,) (a copy)."""
        return self._r.copy()

    def update(
        self,
        q: ArrayLike,
        dq: ArrayLike,
        tau_applied_Nm: ArrayLike,
        external_torque_Nm: ArrayLike,
        dt_s: float,
    ) -> FloatArray:
        """Advance the observer to the state ``(q, dq)`` at the end of an interval of ``dt_s``.

        The first call after construction or :meth:`reset` only records the state (``p(0)``) and
        returns zeros; its torques and ``dt_s`` are not used.

        Args:
            q: Measured joint positions at the end of the interval, rad, shape (n,).
            dq: Measured joint velocities at the end of the interval, rad/s, shape (n,).
            tau_applied_Nm: Torque the actuators applied over the interval (held), N m, shape
                (n,): the command clipped to the actuator limits.
            external_torque_Nm: Joint torque of the contact force over the interval, as the
                caller's force model gives it, N m, shape (n,): ``-J(q)^T F`` with ``F`` the
                force the tool exerts on the environment (zeros in free space). The observer
                estimates what this and the model miss.
            dt_s: Length of the interval, s (> 0).

        Returns:
            The estimate r of ``tau_dist``, N m, shape (n,) (a new array).

        Raises:
            ControllerError: On a wrong shape, a non-finite value or ``dt_s <= 0``.
        """
        return self._update(q, dq, tau_applied_Nm, external_torque_Nm, dt_s).copy()

    def _update(
        self,
        q: ArrayLike,
        dq: ArrayLike,
        tau_applied_Nm: ArrayLike,
        external_torque_Nm: ArrayLike,
        dt_s: float,
    ) -> FloatArray:
        """:meth:`update`, returning the observer's own estimate array (not a copy)."""
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        tau = np.asarray(tau_applied_Nm, dtype=float)
        ext = np.asarray(external_torque_Nm, dtype=float)
        shape = (self.n,)
        # 1 kHz path: one shape test and one scalar NaN/inf test; the detailed checks on failure.
        if not fit_and_finite(shape, q, dq, tau, ext):
            for name, value in (
                ("q", q),
                ("dq", dq),
                ("tau_applied_Nm", tau),
                ("external_torque_Nm", ext),
            ):
                self._check_vector(value, name)
        dt = float(dt_s)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ControllerError(f"dt_s must be a finite number > 0, got {dt_s}")
        return self._advance(q, dq, tau, ext, dt)

    def _advance(
        self, q: FloatArray, dq: FloatArray, tau: FloatArray, ext: FloatArray | None, dt: float
    ) -> FloatArray:
        """:meth:`_update` without the checks: float64 arrays of shape (n,) (``ext`` None for
        zeros), ``dt > 0``."""
        q_prev, dq_prev = self._q_prev, self._dq_prev
        if q_prev is not None:
            # y = M_{k-1} (dq_k - dq_{k-1}) / dt + C_{k-1} dq_{k-1} + G_{k-1} - tau - tau_ext: the
            # interval's mean disturbance (module docstring), one RNEA (a new array).
            y = pin.rnea(self.robot.model, self.robot.data, q_prev, dq_prev, (dq - dq_prev) / dt)
            y -= tau
            if ext is not None:  # (y - 0.0 is y, bit for bit)
                y -= ext
            y -= self._r
            if dt != self._alpha_dt_s:
                self._alpha_dt_s, self._alpha_value = dt, -math.expm1(-self._gain_per_s * dt)
            y *= self._alpha_value  # exact low pass of bandwidth K_O (zero-order hold of y)
            self._r += y
        self._q_prev = q.copy()  # copies: the caller may modify its arrays
        self._dq_prev = dq.copy()
        return self._r

    def external_torque_Nm(self, q: FloatArray, force_world_N: FloatArray) -> FloatArray:
        """Joint torque of a contact force on the robot, ``-J(q)^T F`` (Eq. 1), N m, shape (n,).

        Args:
            q: Joint positions, rad, float64 array of shape (n,).
            force_world_N: Force the tool exerts on the environment, world, N, float64 array of
                shape (3,) (the environment pushes back with ``-F``).

        Returns:
            ``-J^T F`` (zeros, without a Jacobian, when ``F = 0``), a new array.
        """
        force = np.asarray(force_world_N, dtype=float)
        fx, fy, fz = force.tolist()
        if fx == 0.0 and fy == 0.0 and fz == 0.0:
            return np.zeros(self.n)
        return -self.robot.ee_force_torque_unchecked(q, force)  # the torque generator's J^T F

    def compensated_torque(
        self,
        t_s: float,
        q: ArrayLike,
        dq: ArrayLike,
        force_world_N: ArrayLike,
        command_Nm: ArrayLike,
        contact_torque_Nm: FloatArray | None = None,
    ) -> TorqueCommand:
        """One controller call: update the observer and return ``tau = tau_cmd - r``.

        Keeps what :meth:`update` needs between calls: the torque applied since the last call is
        this object's previous output clipped to ``torque_limit_Nm`` (the actuators' saturation;
        the controller knows its limits, not the plant's), and the contact torque over that
        interval is ``-J^T F_meas`` of the previous call's state and force (the force the torque
        generator compensated; this call's is kept for the next). A call at the time of the last
        one or earlier restarts the observer (as after :meth:`reset`).

        Args:
            t_s: Time of the call, s.
            q: Measured joint positions, rad, shape (n,).
            dq: Measured joint velocities, rad/s, shape (n,).
            force_world_N: Measured force on the environment, world, N, shape (3,).
            command_Nm: The torque generator's command ``M u + C dq + G + J^T F_meas``, N m,
                shape (n,).
            contact_torque_Nm: ``J(q)^T F`` of this call's ``q`` and ``force_world_N``, N m,
                float64 array of shape (n,), when the caller has it (the torque generator's
                :attr:`~vampc.controllers.torque_generator.TorqueCommand.contact_torque_Nm`):
                it spares the frame Jacobian of :meth:`external_torque_Nm`. None: computed here.

        Returns:
            ``tau_cmd - r`` (a new array, not clipped) and whether it passes ``torque_limit_Nm``.

        Raises:
            ControllerError: On a wrong shape or a non-finite value.
        """
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        command = np.asarray(command_Nm, dtype=float)
        force = np.asarray(force_world_N, dtype=float)
        if command.shape != (self.n,) or not math.isfinite(sum(command.tolist())):
            self._check_vector(command, "command_Nm")
        if force.shape != (3,) or not math.isfinite(sum(force.tolist())):
            raise ControllerError(f"force_world_N must be a finite 3-vector, got {force}")
        if not fit_and_finite((self.n,), q, dq):
            self._check_vector(q, "q")
            self._check_vector(dq, "dq")
        contact = contact_torque_Nm
        if contact is None:
            fx, fy, fz = force.tolist()
            if not (fx == 0.0 and fy == 0.0 and fz == 0.0):  # J^T 0 = 0: no Jacobian
                contact = self.robot.ee_force_torque_unchecked(q, force)
        elif contact.shape != (self.n,):
            raise ControllerError(
                f"contact_torque_Nm must have shape ({self.n},), got {contact.shape}"
            )
        tau, excess = self.compensate_unchecked(t_s, q, dq, command, contact)
        return TorqueCommand(torque_Nm=tau, saturates=excess > 0.0, max_excess_Nm=excess)

    def compensate_unchecked(
        self,
        t_s: float,
        q: FloatArray,
        dq: FloatArray,
        command_Nm: FloatArray,
        contact_torque_Nm: FloatArray | None,
    ) -> tuple[FloatArray, float]:
        """:meth:`compensated_torque` without the checks (the controller's 1 kHz path, whose
        observation is checked once where it enters).

        Args:
            t_s: Time of the call, s.
            q: Measured joint positions, rad, finite float64 array of shape (n,).
            dq: Measured joint velocities, rad/s, finite float64 array of shape (n,).
            command_Nm: The torque generator's command, N m, float64 array of shape (n,).
            contact_torque_Nm: ``J(q)^T F`` of this call's ``q`` and force, N m, float64 array
                of shape (n,), or None for a zero force.

        Returns:
            ``(tau_cmd - r, max_j |tau_j| - limit_j)``: the torque, N m (a new array, not
            clipped), and its largest excess over ``torque_limit_Nm``, N m (> 0: it saturates).
        """
        dt = t_s - self._t_prev_s
        if not (math.isfinite(dt) and dt > 0.0):  # the first call, or time went back: restart
            self.reset()
            dt = 1.0  # not used by the first update
        # The held torques are this object's own (checked when they came in): no checks.
        tau = command_Nm - self._advance(q, dq, self._applied_Nm, self._external_Nm, dt)
        # The saturation report on Python floats (as the torque generator's), the clip only when
        # it is needed (np.minimum/np.maximum: cheaper than np.clip).
        excess = max(map(_excess, tau.tolist(), self._limits))
        if excess > 0.0:
            self._applied_Nm = np.minimum(np.maximum(tau, self._neg_limit_Nm), self._limit_Nm)
        else:
            self._applied_Nm = tau.copy()  # the caller may modify what it gets
        # -J^T F (Eq. 1), a new array; None: zero.
        self._external_Nm = None if contact_torque_Nm is None else -contact_torque_Nm
        self._t_prev_s = t_s
        return tau, excess

    def _check_vector(self, value: FloatArray, name: str) -> None:
        if value.shape != (self.n,):
            raise ControllerError(f"{name} must have shape ({self.n},), got {value.shape}")
        if not bool(np.all(np.isfinite(value))):
            raise ControllerError(f"{name} must be finite, got {value}")
