"""Visual-admittance reference generator (Section 3, Eq. 10-19): the image offset e_s of s_r.

The generator turns the force error ``e_f = F_d - F_e`` into an image-space offset ``e_s`` so that
the MPC tracks ``s_r = s_d + e_s`` (Eq. 18). Two stages, both run at the force-sensor rate:

1. Integral force control law (IFCL, Eq. 19), a scalar PID along the force direction ``d``::

       F_v = K_d e_f_dot + K_p e_f + K_i int e_f          (virtual force, N)
       f_pumi = J_sf^T d F_v,   J_sf^T = J_s M^-1 J^T       (Eq. 12, px/s^2)

2. Simplified visual admittance (Eq. 14-16, ``e_s_ddot = 0`` when ``K_M = 0``)::

       K^_M e_s_ddot + K^_D e_s_dot + K^_S e_s = f_pumi
       K^_X = J_sf^T K_X P_z,   P_z = J J_s^+   (X = M, D, S; Eq. 15 read dimensionally)

   ``P_z`` (m/px) maps an image offset to the tool displacement that produces it, so each K^_X is
   the Cartesian impedance K_X of Eq. 10 seen from the image: K^_M dimensionless, K^_D 1/s,
   K^_S 1/s^2. With isotropic K_X = k_X I, the model is, exactly (``J_s M^-1`` cancels from the
   left whenever ``J_s`` has full column rank, Assumption 1)::

       k_M e_s_ddot + k_D e_s_dot + k_S e_s = w,   w = J_s J^+ d F_v   (N px/m)

   i.e. the Cartesian admittance ``k_M e_p_ddot + k_D e_p_dot + k_S e_p = d F_v`` mapped into the
   image by ``e_s = J_s J^+ e_p``. It is discretised exactly (zero-order hold on ``w``) when
   ``K_M = 0`` and by implicit Euler otherwise; see docs/admittance_pvfc.md.

With the paper's gains and ``k_S = 10000 N/m``, ``k_D = 0.57 Ns/m`` the filter pole is at
``k_S / k_D = 17544 1/s``: the admittance is static, ``e_p = F_v / k_S``, and a perfectly tracked
reference against a wall of the same stiffness gives ``F_e = F_v``, i.e. a force loop with time
constant ``(1 + K_p) / K_i ~ 1670 s``. ``stiffness_N_per_m = 0`` (the default: a pure damper
admittance, the classical integral admittance force control) gives a time constant of about 0.6 s
with the same gains; docs/admittance_pvfc.md discusses both readings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from pydantic import ValidationInfo, field_validator

from vampc.controllers.base import ControllerContext, FloatArray, Observation
from vampc.errors import ControllerError
from vampc.params import NonNegativeNum, PositiveNum, params_dataclass

if TYPE_CHECKING:
    from vampc.model.features import PointFeatures
    from vampc.model.robot import RobotModel

__all__ = [
    "AdmittanceMatrices",
    "AdmittanceParams",
    "VisualAdmittance",
    "admittance_drive",
    "admittance_matrices",
    "first_order_admittance_step",
    "first_order_coefficients",
    "ifcl_virtual_force_N",
    "normal_force_N",
    "second_order_admittance_step",
    "translation_image_map",
]

#: Relative singular-value cut-off of the pseudo-inverses J^+ and J_s^+.
PINV_RCOND = 1e-9


@params_dataclass
class AdmittanceParams:
    """Gains of the integral force control law (Eq. 19) and the admittance model (Eq. 10, 15).

    Checked on construction (:class:`~vampc.errors.ConfigError` naming the key).

    Attributes:
        kp: Proportional gain K_p of Eq. 19, N of virtual force per N of force error
            (dimensionless), >= 0. Paper: 5e-4.
        ki_per_s: Integral gain K_i of Eq. 19, 1/s (N per N s), >= 0. Paper: 6e-4.
        kd_s: Derivative gain K_d of Eq. 19, s (N per N/s), >= 0. Paper: 2e-5. The derivative of
            e_f is a backward difference at the update rate.
        stiffness_N_per_m: K_S of Eq. 10 used in K^_S (Eq. 15), N/m, >= 0. Default 0, the
            pure-damper reading of Eq. 15-16 (docs/theory.md); the paper's literal reading is
            10000 (the environment's stiffness), which gives a force loop with a 1670 s time
            constant.
        damping_Ns_per_m: K_D of Eq. 10 used in K^_D (Eq. 15), Ns/m, >= 0 (> 0 if
            ``stiffness_N_per_m`` is 0). Paper: 0.57.
        mass_kg: K_M of Eq. 10 used in K^_M (Eq. 15), kg, >= 0. Paper: 0 (Eq. 16 drops the
            e_s_ddot term). A positive value keeps the second-order model of Eq. 14.
        integral_limit_Ns: Anti-windup clamp on |int e_f|, N s, > 0, or None (default: off; the
            paper has no anti-windup).
    """

    kp: NonNegativeNum = 5e-4
    ki_per_s: NonNegativeNum = 6e-4
    kd_s: NonNegativeNum = 2e-5
    stiffness_N_per_m: NonNegativeNum = 0.0
    damping_Ns_per_m: NonNegativeNum = 0.57
    mass_kg: NonNegativeNum = 0.0
    integral_limit_Ns: PositiveNum | None = None

    @field_validator("damping_Ns_per_m")
    @classmethod
    def _not_both_zero(cls, value: float, info: ValidationInfo) -> float:
        if value == 0.0 and info.data.get("stiffness_N_per_m") == 0.0:
            raise ValueError(
                "the admittance needs stiffness_N_per_m > 0 or damping_Ns_per_m > 0 "
                "(both are 0: Eq. 16 is undefined)"
            )
        return value

    @property
    def time_constant_s(self) -> float:
        """Time constant k_D / k_S of the first-order filter (Eq. 16), s; inf if k_S = 0."""
        if self.stiffness_N_per_m == 0.0:
            return math.inf
        return self.damping_Ns_per_m / self.stiffness_N_per_m


@dataclass(frozen=True)
class AdmittanceMatrices:
    """The matrices of Eq. 12 and Eq. 15 at one configuration (m = 2k features).

    Attributes:
        jsf_transpose: J_sf^T = J_s M^-1 J^T, px/(s^2 N), shape (m, 3) (Eq. 12).
        pz_m_per_px: P_z = J J_s^+, m/px, shape (3, m): image offset -> tool displacement.
        k_hat_m: K^_M = J_sf^T K_M P_z, dimensionless, shape (m, m) (Eq. 15).
        k_hat_d_per_s: K^_D = J_sf^T K_D P_z, 1/s, shape (m, m) (Eq. 15).
        k_hat_s_per_s2: K^_S = J_sf^T K_S P_z, 1/s^2, shape (m, m) (Eq. 15).
        image_map_px_per_m: J_s J^+, px/m, shape (m, 3): tool displacement -> image offset.
    """

    jsf_transpose: FloatArray
    pz_m_per_px: FloatArray
    k_hat_m: FloatArray
    k_hat_d_per_s: FloatArray
    k_hat_s_per_s2: FloatArray
    image_map_px_per_m: FloatArray


def translation_image_map(feature_jacobian: FloatArray, ee_jacobian: FloatArray) -> FloatArray:
    """Image offset per tool displacement, ``J_s J^+`` (px/m).

    ``J^+ e_p`` is the least-norm joint displacement that moves the tool by ``e_p`` (exactly when
    ``e_p`` is reachable, e.g. in the plane of a planar arm), and ``J_s`` maps it to the image, so
    ``s(q + J^+ e_p) - s(q) = J_s J^+ e_p + O(|e_p|^2)``.

    Args:
        feature_jacobian: J_s, px/rad, shape (m, n).
        ee_jacobian: Linear end-effector Jacobian J (world), m/rad, shape (3, n).

    Returns:
        ``J_s J^+``, px/m, shape (m, 3).
    """
    return feature_jacobian @ np.linalg.pinv(ee_jacobian, rcond=PINV_RCOND)


def admittance_matrices(
    robot: RobotModel, features: PointFeatures, q: FloatArray, params: AdmittanceParams
) -> AdmittanceMatrices:
    """Form J_sf^T (Eq. 12), P_z and the K^ matrices of Eq. 15 at ``q``.

    Args:
        robot: The controller's robot model (M, J at the end-effector frame).
        features: The controller's feature model (J_s).
        q: Joint configuration, rad, shape (n,).
        params: Supplies K_M, K_D, K_S (isotropic: K_X = k_X I_3).

    Returns:
        The matrices.
    """
    jac_s = features.jacobian(q)
    jac = robot.ee_jacobian(q)
    mass = robot.mass_matrix(q)
    jsf_t = jac_s @ np.linalg.solve(mass, jac.T)
    pz = jac @ np.linalg.pinv(jac_s, rcond=PINV_RCOND)
    b = jsf_t @ pz  # J_sf^T P_z, 1/kg
    return AdmittanceMatrices(
        jsf_transpose=jsf_t,
        pz_m_per_px=pz,
        k_hat_m=params.mass_kg * b,
        k_hat_d_per_s=params.damping_Ns_per_m * b,
        k_hat_s_per_s2=params.stiffness_N_per_m * b,
        image_map_px_per_m=translation_image_map(jac_s, jac),
    )


def normal_force_N(obs: Observation) -> float:
    """Measured normal force F_e = f_ee . d (N): the tool's force on the environment along d."""
    return float(np.dot(obs.force_world_N, obs.force_direction_world))


def ifcl_virtual_force_N(
    error_N: float,
    previous_error_N: float,
    integral_Ns: float,
    dt_s: float,
    params: AdmittanceParams,
) -> float:
    """The integral force control law (Eq. 19): ``F_v = K_d e_f_dot + K_p e_f + K_i int e_f``.

    Args:
        error_N: Force error ``e_f = F_d - F_e`` now, N.
        previous_error_N: ``e_f`` at the previous sample, N (the derivative is the backward
            difference ``(e_f - e_f_prev) / dt``).
        integral_Ns: ``int e_f`` up to now (already clamped), N s.
        dt_s: Sample period, s (> 0).
        params: The gains K_p, K_i, K_d.

    Returns:
        The virtual force F_v along the force direction, N.
    """
    p = params
    return p.kd_s * (error_N - previous_error_N) / dt_s + p.kp * error_N + p.ki_per_s * integral_Ns


def admittance_drive(
    image_map_px_per_m: FloatArray, direction_world: FloatArray, virtual_force_N: float
) -> FloatArray:
    """The right-hand side of the image-space admittance (Eq. 12-15, isotropic ``K_X = k_X I``).

    Eq. 12-15 give ``K^_M e_s_ddot + K^_D e_s_dot + K^_S e_s = f_pumi`` with
    ``f_pumi = J_sf^T d F_v`` and ``K^_X = k_X J_sf^T P_z`` (:func:`admittance_matrices`).
    ``J_sf^T = J_s M^-1 J^T`` cancels from the left (``J_s`` of full column rank, Assumption 1),
    leaving ``k_M e_s_ddot + k_D e_s_dot + k_S e_s = w`` with the drive computed here::

        w = J_s J^+ d F_v        (N px/m; J_s J^+ from :func:`translation_image_map`)

    Args:
        image_map_px_per_m: ``J_s J^+``, px/m, shape (m, 3).
        direction_world: Unit force direction d, world, shape (3,).
        virtual_force_N: F_v of Eq. 19, N.

    Returns:
        ``w``, N px/m, shape (m,).
    """
    return image_map_px_per_m @ (direction_world * virtual_force_N)


def first_order_admittance_step(
    offset_px: FloatArray, drive: FloatArray, dt_s: float, params: AdmittanceParams
) -> FloatArray:
    """One exact zero-order-hold step of ``k_D e_s_dot + k_S e_s = w`` (Eq. 16, ``K_M = 0``).

    ``e(t + dt) = phi e(t) + gain w`` with ``phi = exp(-dt k_S / k_D)``,
    ``gain = (1 - phi) / k_S`` (limits: a static spring ``e = w / k_S`` for ``k_D = 0``, an
    integrator ``e += dt w / k_D`` for ``k_S = 0``).

    Args:
        offset_px: ``e_s`` now, px, shape (m,).
        drive: ``w`` (:func:`admittance_drive`), held over the step, N px/m, shape (m,).
        dt_s: Step, s (> 0).
        params: ``k_S`` (stiffness) and ``k_D`` (damping), not both 0.

    Returns:
        ``e_s`` after the step, px (a new array).
    """
    phi, gain = first_order_coefficients(dt_s, params)
    return _first_order_step(offset_px, drive, phi, gain)


def first_order_coefficients(dt_s: float, params: AdmittanceParams) -> tuple[float, float]:
    """``(phi, gain)`` of :func:`first_order_admittance_step` for a step ``dt_s`` (s).

    ``phi = exp(-dt k_S / k_D)`` (dimensionless), ``gain = (1 - phi) / k_S`` (m/N; ``1 / k_S``
    for ``k_D = 0``, ``dt / k_D`` for ``k_S = 0``).
    """
    k_s, k_d = params.stiffness_N_per_m, params.damping_Ns_per_m
    if k_d == 0.0:
        return 0.0, 1.0 / k_s
    if k_s == 0.0:
        return 1.0, dt_s / k_d
    rate = k_s / k_d
    return math.exp(-rate * dt_s), -math.expm1(-rate * dt_s) / k_s


def _first_order_step(
    offset_px: FloatArray, drive: FloatArray, phi: float, gain: float
) -> FloatArray:
    """``phi e + gain w`` (a new array; ``1 * e`` is ``e`` exactly, so it is not computed)."""
    return (offset_px if phi == 1.0 else phi * offset_px) + gain * drive


def second_order_admittance_step(
    offset_px: FloatArray,
    rate_px_s: FloatArray,
    drive: FloatArray,
    dt_s: float,
    params: AdmittanceParams,
) -> tuple[FloatArray, FloatArray]:
    """One implicit-Euler step of ``k_M e_s_ddot + k_D e_s_dot + k_S e_s = w`` (Eq. 14).

    Args:
        offset_px: ``e_s`` now, px, shape (m,).
        rate_px_s: ``e_s_dot`` now, px/s, shape (m,).
        drive: ``w`` (:func:`admittance_drive`), N px/m, shape (m,).
        dt_s: Step, s (> 0).
        params: ``k_M`` (> 0), ``k_D``, ``k_S``.

    Returns:
        ``(e_s, e_s_dot)`` after the step, px and px/s (new arrays).
    """
    k_s, k_d, k_m = params.stiffness_N_per_m, params.damping_Ns_per_m, params.mass_kg
    rate = (drive + (k_m / dt_s) * rate_px_s - k_s * offset_px) / (k_m / dt_s + k_d + dt_s * k_s)
    return offset_px + dt_s * rate, rate


class VisualAdmittance:
    """The visual-admittance trajectory generator: e_s such that s_r = s_d + e_s (Eq. 18).

    Call :meth:`update` once per force-sensor sample (1 kHz in the paper). While no force is
    commanded or felt (``e_f = 0`` since :meth:`reset`) the offset is exactly zero. While the
    force sensor is stale (a dropout, ``obs.force_valid`` False) the offset and the integral hold.

    Args:
        context: The controller context (its robot and feature models are used).
        params: The gains and the admittance model; defaults are the paper's values.

    Attributes:
        context: The controller context.
        params: The parameters.
    """

    def __init__(self, context: ControllerContext, params: AdmittanceParams | None = None) -> None:
        self.context = context
        self.params = params if params is not None else AdmittanceParams()
        self._dim = int(context.features.dim)
        self._zero_drive = np.zeros(self._dim)
        self._zero_drive.flags.writeable = False
        self._coefficients: tuple[float, float, float] | None = None  # (dt_s, phi, gain)
        self.reset()

    def reset(self) -> None:
        """Zero the offset, its rate, the force-error integral and the derivative memory."""
        self._offset_px = np.zeros(self._dim)
        self._offset_is_zero = True  # e_s = 0 exactly (then a zero drive keeps it so)
        self._offset_rate_px_s = np.zeros(self._dim)
        # The first-order step stores the previous offset; its rate is derived when needed.
        self._previous_offset_px: FloatArray | None = None
        self._rate_dt_s = 1.0
        self._integral_Ns = 0.0
        self._previous_error_N: float | None = None
        self._force_error_N = 0.0
        self._virtual_force_N = 0.0
        self._image_map: FloatArray | None = None

    @property
    def offset_px(self) -> FloatArray:
        """Current image offset e_s = s_r - s_d, px, shape (2k,) (a copy)."""
        return self._offset_px.copy()

    @property
    def force_error_N(self) -> float:
        """Force error e_f = F_d - F_e at the last update, N."""
        return self._force_error_N

    @property
    def integral_Ns(self) -> float:
        """Integral of the force error, N s."""
        return self._integral_Ns

    @property
    def virtual_force_N(self) -> float:
        """IFCL output F_v of Eq. 19 at the last update, N (along the force direction)."""
        return self._virtual_force_N

    def _rate(self) -> FloatArray:
        """Offset rate e_s_dot of the last step, px/s."""
        if self._previous_offset_px is not None:
            return (self._offset_px - self._previous_offset_px) / self._rate_dt_s
        return self._offset_rate_px_s

    def update(self, obs: Observation, dt_s: float) -> FloatArray:
        """Advance the IFCL (Eq. 19) and the admittance (Eq. 16) by one sample.

        Args:
            obs: The current observation (force, force command and direction, joints).
            dt_s: Time since the previous update, s (> 0; the force-sensor period).

        Returns:
            The new offset e_s, px, shape (2k,) (a copy); the held one while the force is stale.

        Raises:
            ControllerError: If ``dt_s`` is not a positive finite number.
        """
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0.0):
            raise ControllerError(f"VisualAdmittance.update: dt_s must be > 0, got {dt_s!r}")
        if not obs.force_valid:  # a force-sensor dropout: no new sample to integrate, hold
            return self._offset_px.copy()
        p = self.params
        # Eq. 19: e_f = F_d - F_e along the command direction, its integral, the virtual force.
        error = float(obs.force_command_N) - normal_force_N(obs)
        previous = error if self._previous_error_N is None else self._previous_error_N
        integral = self._integral_Ns + dt_s * error
        if p.integral_limit_Ns is not None:
            integral = min(max(integral, -p.integral_limit_Ns), p.integral_limit_Ns)
        virtual = ifcl_virtual_force_N(error, previous, integral, dt_s, p)
        self._previous_error_N = error
        self._integral_Ns = integral
        self._force_error_N = error
        self._virtual_force_N = virtual

        # Eq. 12-15: the drive w = J_s J^+ d F_v of the image-space admittance.
        if virtual == 0.0:
            drive = self._zero_drive
        else:
            # J_s J^+ varies with q only slowly: it is evaluated at each camera frame (50 Hz in
            # Section 5) and held in between, which keeps the 1 kHz update cheap.
            if self._image_map is None or obs.new_camera_frame:
                robot, features = self.context.robot, self.context.features
                self._image_map = translation_image_map(
                    features.jacobian(obs.q), robot.ee_jacobian(obs.q)
                )
            direction = np.asarray(obs.force_direction_world, dtype=float)
            drive = admittance_drive(self._image_map, direction, virtual)

        if p.mass_kg == 0.0:
            # Eq. 16: exact zero-order-hold step of the first-order admittance.
            previous_offset = self._offset_px
            if drive is self._zero_drive and self._offset_is_zero:
                pass  # phi 0 + gain 0 = 0 exactly: the offset stays the zero array
            else:
                coefficients = self._coefficients
                if coefficients is None or coefficients[0] != dt_s:
                    coefficients = (dt_s, *first_order_coefficients(dt_s, p))
                    self._coefficients = coefficients
                _, phi, gain = coefficients
                self._offset_px = _first_order_step(previous_offset, drive, phi, gain)
                self._offset_is_zero = False
            self._previous_offset_px = previous_offset
            self._rate_dt_s = dt_s
        else:
            # Eq. 14: implicit Euler of the second-order admittance.
            self._offset_px, self._offset_rate_px_s = second_order_admittance_step(
                self._offset_px, self._rate(), drive, dt_s, p
            )
            self._offset_is_zero = False
            self._previous_offset_px = None
        return self._offset_px.copy()
