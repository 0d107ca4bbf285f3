"""Computed-torque image-based visual servoing (`ibvs`), the loop's reference controller.

An image-space PD law through the feature Jacobian, then computed torque (Eq. 6, 8, 9):

    s_ddot* = K_p (s_ref - s) - K_v s_dot                       (image-space PD)
    ddq     = J_s^+ (s_ddot* - P dq) + (I - J_s^+ J_s)(-K_n dq)  (Eq. 8 solved for ddq)
    tau     = M(q) ddq + C(q, dq) dq + G(q) + J^T F_meas          (Eq. 1)

``s`` is the last camera frame corrected to the current joint state with the feature Jacobian,
``s + J_s (q - q_frame)`` (``q_frame``: the joints at the frame's capture), so that the 50 Hz
camera does not add a 20 ms delay to the 1 kHz loop, and a dropped or late frame holds this
prediction;
``s_dot = J_s dq`` from the joint sensors. The acceleration is scaled down by one factor
``alpha`` in [0, 1] (same direction) so that the commanded torque and acceleration stay within
the limits whenever the gravity/Coriolis part alone allows it; ``alpha`` is reported in ``info``.
"""

from __future__ import annotations

import numpy as np

from vampc.controllers.base import (
    Controller,
    ControllerContext,
    ControlOutput,
    FloatArray,
    Observation,
    register_controller,
)
from vampc.params import Bool, NonNegativeNum, params_dataclass

__all__ = ["IBVSController", "IBVSParams", "image_space_acceleration", "limit_scaling"]


@params_dataclass
class IBVSParams:
    """Gains of the computed-torque IBVS (each finite and >= 0; checked on construction).

    Attributes:
        kp_per_s2: Image-space stiffness K_p, 1/s^2.
        kv_per_s: Image-space damping K_v, 1/s.
        null_space_damping_per_s: Joint damping K_n in the null space of J_s, 1/s.
        damping_px: Damped-least-squares regularisation of J_s^+, px/rad.
        respect_limits: Scale the acceleration so torque and acceleration limits hold.
    """

    kp_per_s2: NonNegativeNum = 25.0
    kv_per_s: NonNegativeNum = 10.0
    null_space_damping_per_s: NonNegativeNum = 5.0
    damping_px: NonNegativeNum = 1e-3
    respect_limits: Bool = True


def image_space_acceleration(
    jacobian: FloatArray,
    drift: FloatArray,
    feature_acceleration: FloatArray,
    dq: FloatArray,
    null_space_damping_per_s: float,
    damping_px: float,
) -> FloatArray:
    """Joint acceleration realising a feature acceleration (Eq. 8 solved for ddq).

    Args:
        jacobian: Feature Jacobian J_s, px/rad, shape (m, n).
        drift: Drift P dq, px/s^2, shape (m,).
        feature_acceleration: Desired s_ddot, px/s^2, shape (m,).
        dq: Joint velocities, rad/s, shape (n,).
        null_space_damping_per_s: Damping of the null-space motion, 1/s.
        damping_px: Damped-least-squares regularisation, px/rad.

    Returns:
        ddq, rad/s^2, shape (n,): damped least squares, plus null-space damping.
    """
    m, n = jacobian.shape
    if damping_px == 0.0:
        pinv = np.linalg.pinv(jacobian)
    elif m >= n:  # (J^T J + l^2 I)^-1 J^T
        pinv = np.linalg.solve(jacobian.T @ jacobian + (damping_px**2) * np.eye(n), jacobian.T)
    else:  # J^T (J J^T + l^2 I)^-1, well conditioned when J has fewer rows than columns
        pinv = np.linalg.solve(jacobian @ jacobian.T + (damping_px**2) * np.eye(m), jacobian).T
    ddq = pinv @ (feature_acceleration - drift)
    if null_space_damping_per_s > 0.0:
        ddq += (np.eye(n) - pinv @ jacobian) @ (-null_space_damping_per_s * dq)
    return ddq


def limit_scaling(
    mass_matrix: FloatArray,
    ddq: FloatArray,
    bias_torque_Nm: FloatArray,
    torque_limit_Nm: FloatArray,
    acceleration_limit_rad_s2: FloatArray,
) -> float:
    """Largest alpha in [0, 1] with |M alpha ddq + b| <= tau_max and |alpha ddq| <= a_max.

    Args:
        mass_matrix: M(q), kg m^2, shape (n, n).
        ddq: Unscaled joint acceleration, rad/s^2, shape (n,).
        bias_torque_Nm: Torque at zero acceleration (C dq + G + J^T F), N m, shape (n,).
        torque_limit_Nm: Symmetric torque limits, N m, shape (n,).
        acceleration_limit_rad_s2: Symmetric acceleration limits, rad/s^2, shape (n,).

    Returns:
        alpha; 0 when the bias torque alone exceeds a limit.
    """
    alpha = 1.0
    inertial = mass_matrix @ ddq
    for a, b, lim in zip(inertial, bias_torque_Nm, torque_limit_Nm, strict=True):
        if abs(b) >= lim:
            return 0.0
        if a > 0.0:
            alpha = min(alpha, (lim - b) / a)
        elif a < 0.0:
            alpha = min(alpha, (-lim - b) / a)
    for a, lim in zip(ddq, acceleration_limit_rad_s2, strict=True):
        if abs(a) > lim:
            alpha = min(alpha, lim / abs(a))
    return max(alpha, 0.0)


@register_controller
class IBVSController(Controller):
    """Computed-torque IBVS on s_d (no force control): the plant's reference loop."""

    name = "ibvs"
    Params = IBVSParams
    params: IBVSParams

    def __init__(self, context: ControllerContext, params: IBVSParams | None = None) -> None:
        super().__init__(context, params)
        self._q_frame: FloatArray | None = None

    def reset(self) -> None:
        self._q_frame = None

    def reference_features(self, obs: Observation) -> FloatArray:
        """The features this controller tracks; s_d for plain IBVS."""
        return obs.desired_features_px

    def step(self, obs: Observation) -> ControlOutput:
        ctx, p = self.context, self.params
        robot = ctx.robot
        q, dq = obs.q, obs.dq
        if obs.new_camera_frame or self._q_frame is None:
            # The joints of the frame's capture (they differ from q under camera latency).
            self._q_frame = (q if obs.camera_q is None else obs.camera_q).copy()
        _, jacobian, drift = ctx.features.features_jacobian_drift(q, dq)
        s = obs.features_px + jacobian @ (q - self._q_frame)
        s_ref = self.reference_features(obs)
        s_ddot = p.kp_per_s2 * (s_ref - s) - p.kv_per_s * (jacobian @ dq)
        ddq = image_space_acceleration(
            jacobian, drift, s_ddot, dq, p.null_space_damping_per_s, p.damping_px
        )
        mass = robot.mass_matrix(q)
        bias = robot.nonlinear_effects(q, dq) + robot.ee_jacobian(q).T @ obs.force_world_N
        alpha = 1.0
        if p.respect_limits:
            alpha = limit_scaling(
                mass, ddq, bias, ctx.torque_limit_Nm, ctx.acceleration_limit_rad_s2
            )
        torque = mass @ (alpha * ddq) + bias
        return ControlOutput(
            torque_Nm=torque,
            reference_features_px=s_ref,
            info={"alpha": alpha},
        )
