"""Parallel visual/force control (`pvfc`), Controller 3 of Section 5 (Zhu et al. 2022b).

The paper only prints the gains (K_v = 7.5, K_p = 20, K_i = 0.01, K_f = 0.01) and says the scheme
has input constraints. vampc implements the standard parallel force/position scheme of Chiaverini
and Sciavicco (1993) in image space, on top of the computed-torque IBVS of
:mod:`vampc.controllers.ibvs`: a PI on the force error displaces the image reference along the
image of the force direction, and the image-space PD servoes that displaced reference::

    e_f   = F_d - F_e                        (N; F_e = f_ee . d, measured)
    x_f   = K_f e_f + K_i int e_f            (m: tool displacement along d)
    s_r   = s_d + J_s J^+ d x_f              (px; J_s J^+ in px/m)
    s_ddot* = K_p (s_r - s) - K_v s_dot      (px/s^2; then Eq. 8 and Eq. 1 as in ibvs)

K_f is in m/N, K_i in m/(N s), K_p in 1/s^2, K_v in 1/s. The integral action makes the force loop
dominate the position loop along d (zero steady-state force error against a stiff surface, at the
cost of a position error along d), which is the defining property of parallel control. The
torque is kept within the limits by scaling the joint acceleration (:func:`limit_scaling`), and
clipped when the bias torque alone already exceeds a limit.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vampc.controllers.admittance import normal_force_N, translation_image_map
from vampc.controllers.base import (
    ControllerContext,
    ControlOutput,
    FloatArray,
    Observation,
    register_controller,
)
from vampc.controllers.ibvs import IBVSController, IBVSParams
from vampc.params import NonNegativeNum, PositiveNum, params_dataclass

__all__ = ["PVFCController", "PVFCParams"]


@params_dataclass
class PVFCParams(IBVSParams):
    """Gains of the parallel visual/force controller (Section 5, Controller 3).

    Checked on construction (gains finite and >= 0).

    Attributes:
        kp_per_s2: Image-space stiffness K_p, 1/s^2. Paper: 20.
        kv_per_s: Image-space damping K_v, 1/s. Paper: 7.5.
        null_space_damping_per_s: Joint damping K_n in the null space of J_s, 1/s (as ibvs).
        damping_px: Damped-least-squares regularisation of J_s^+, px/rad (as ibvs).
        respect_limits: Scale the acceleration so torque and acceleration limits hold (the
            paper's "input constraints"; on by default).
        kf_m_per_N: Proportional force gain K_f, m of reference displacement per N. Paper: 0.01.
        ki_m_per_Ns: Integral force gain K_i, m per N s. Paper: 0.01.
        integral_limit_Ns: Anti-windup clamp on |int e_f|, N s, > 0, or None (default: off).
    """

    kp_per_s2: NonNegativeNum = 20.0
    kv_per_s: NonNegativeNum = 7.5
    kf_m_per_N: NonNegativeNum = 0.01
    ki_m_per_Ns: NonNegativeNum = 0.01
    integral_limit_Ns: PositiveNum | None = None


@register_controller
class PVFCController(IBVSController):
    """Image-space parallel force/position control with input constraints (Controller 3)."""

    name = "pvfc"
    Params = PVFCParams
    params: PVFCParams

    def __init__(self, context: ControllerContext, params: PVFCParams | None = None) -> None:
        super().__init__(context, params)
        self._integral_Ns = 0.0
        self._last_t_s: float | None = None
        self._force_error_N = 0.0
        self._shift_m = 0.0

    def reset(self) -> None:
        super().reset()
        self._integral_Ns = 0.0
        self._last_t_s = None
        self._force_error_N = 0.0
        self._shift_m = 0.0

    @property
    def integral_Ns(self) -> float:
        """Integral of the force error, N s."""
        return self._integral_Ns

    def reference_features(self, obs: Observation) -> FloatArray:
        """s_r = s_d + J_s J^+ d (K_f e_f + K_i int e_f); advances the force integral.

        Called once per :meth:`step`; the integration step is the time since the previous call
        (1 / rate_Hz at the first call). While the force sensor is stale (``obs.force_valid``
        False) the integral holds.
        """
        p = self.params
        dt_s = 1.0 / self.rate_Hz if self._last_t_s is None else obs.t_s - self._last_t_s
        self._last_t_s = obs.t_s
        error = float(obs.force_command_N) - normal_force_N(obs)
        # A stale force (sensor dropout) is not integrated: the integral holds.
        integral = self._integral_Ns + (max(dt_s, 0.0) * error if obs.force_valid else 0.0)
        if p.integral_limit_Ns is not None:
            integral = min(max(integral, -p.integral_limit_Ns), p.integral_limit_Ns)
        self._integral_Ns = integral
        self._force_error_N = error
        shift_m = p.kf_m_per_N * error + p.ki_m_per_Ns * integral
        self._shift_m = shift_m
        if shift_m == 0.0:
            return obs.desired_features_px
        robot, features = self.context.robot, self.context.features
        image_map = translation_image_map(features.jacobian(obs.q), robot.ee_jacobian(obs.q))
        direction = np.asarray(obs.force_direction_world, dtype=float)
        return obs.desired_features_px + image_map @ (direction * shift_m)

    def step(self, obs: Observation) -> ControlOutput:
        out = super().step(obs)
        torque = out.torque_Nm
        clipped = False
        if self.params.respect_limits:
            # limit_scaling cannot help when the bias torque (C dq + G + J^T F) alone exceeds a
            # limit (it returns alpha = 0); the input constraint then clips the command.
            limit = self.context.torque_limit_Nm
            clipped = bool(np.any(np.abs(torque) > limit))
            if clipped:
                torque = np.clip(torque, -limit, limit)
        info = {
            **out.info,
            "force_error_N": self._force_error_N,
            "force_integral_Ns": self._integral_Ns,
            "force_shift_m": self._shift_m,
            "torque_clipped": clipped,
        }
        return dataclasses.replace(out, torque_Nm=torque, info=info)
