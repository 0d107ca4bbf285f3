"""Force tracking with the force bound as a safety limit: the reference offset along the force.

Beyond the paper (docs/theory.md, "Beyond the paper"). The paper's generator
(:class:`~vampc.controllers.admittance.VisualAdmittance`, Eq. 16-19) integrates the force error
into an image offset without limit; with the MPC's force bound ``F <= F_d + delta_f`` (Eq. 28)
in the loop it keeps pushing the reference into the wall while the bound holds the force, so
the force settles on the bound, not at ``F_d``, and the tool stays pressed after the command
returns to 0. :class:`ForceReference` places the reference by its penetration ``pen`` into the
*estimated* wall (:mod:`vampc.controllers.force_estimation`: stiffness ``k_est``, plane):

``F_d > 0`` (force mode)
    ``pen_target = F_d / k_est + e_a`` (:func:`force_mode_penetration_m`): the feed-forward
    penetration at which the estimated wall gives ``F_d``, plus a correction ``e_a`` that
    integrates the force error with a stiffness-normalised gain,
    ``e_a_dot = (F_d - F) / (k_est T)`` (:func:`correction_step_m`), only in contact. Anti-windup:
    ``e_a`` does not grow while the reference is still ramping or the tool still moves into the
    wall faster than ``correction_gate_speed_m_s`` or lags it by more than ``correction_gate_N``
    (in force at ``k_est``), and ``abs(k_est e_a) <= correction_limit_N``.
``F_d = 0`` (free mode)
    ``pen_target = min(pen_desired, -standoff)`` (:func:`free_mode_penetration_m`): a user who
    commands 0 N wants no contact force, so the reference keeps ``release_standoff_m`` out of
    the estimated wall, and ``e_a`` is reset (the next contact starts unwound).

The reference penetration follows the target; its increase is rate-limited
(:func:`rate_limited_penetration_m`): within ``landing_band_m`` of the estimated wall at
``approach_speed_m_s``, at most ``F_d / (k_est T_r)`` (force mode, :func:`approach_speed_m_s`),
or ``landing_speed_m_s`` (free mode: a soft landing on a wall that is closer than modelled),
farther away closing in with ``landing_time_constant_s``; in contact it restarts from the tool at
contact onset and arrives at a deeper target with ``arrival_time_constant_s``
(:func:`arrival_penetration_m`). Decreases (letting go) are immediate. The reference is a point
in the world: when the estimated wall moves (the estimator's ratchet while the tool seeks a
farther wall, or its least squares) its penetration is re-expressed in the moved wall.

The offset along ``d`` is ``e_p = pen_ref - pen_desired`` (m) and the
image offset of Eq. 18 ``e_s = J_s J^+ d e_p`` (:func:`~vampc.controllers.admittance.
translation_image_map`), so ``s_r = s_d + e_s``; ``pen_desired`` is the estimated penetration of
the desired point ``p_d(t)``. Far from any wall with no force commanded ``e_s = 0`` exactly.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from vampc.controllers.admittance import translation_image_map
from vampc.controllers.base import ControllerContext, FloatArray, Observation
from vampc.params import Bool, NonNegativeNum, PositiveNum, params_dataclass

__all__ = [
    "ContactEstimate",
    "ForceReference",
    "ForceReferenceParams",
    "approach_speed_m_s",
    "arrival_penetration_m",
    "correction_step_m",
    "force_mode_penetration_m",
    "free_mode_penetration_m",
    "rate_limited_penetration_m",
]


@params_dataclass
class ForceReferenceParams:
    """How the reference is placed along the force direction (see the module docstring).

    Attributes:
        feedforward: In force mode, start from the penetration ``F_d / k_est`` that the
            estimated stiffness predicts for ``F_d`` (else from the desired point's own
            penetration, as the paper's generator does).
        release_standoff_m: With no force commanded, the reference keeps at least this distance
            out of the estimated wall, m (>= 0).
        approach_speed_m_s: Largest rate at which the reference penetration grows while a
            force is commanded, m/s (> 0): within ``landing_band_m`` of the estimated wall,
            beyond it while seeking a farther wall, and in contact from the tool to the target;
            also at most ``F_d / (k_est approach_force_rise_time_s)``
            (:func:`approach_speed_m_s`).
        landing_speed_m_s: The same with no force commanded, m/s (> 0): an unexpected wall
            inside the band is met at most at this speed (a tool of effective mass m meeting a
            wall of stiffness k at speed v peaks at about ``v sqrt(k m)``).
        landing_band_m: Distance from the estimated wall within which the reference moves at
            the approach or landing speed, m (>= 0): how far the real wall may be in front of
            the modelled one.
        landing_time_constant_s: Outside the band the reference closes its distance to the
            band with this time constant, s (> 0): ``pen_ref_dot <= v + (dist - band) / T``.
        seek_lead_m: In force mode out of contact (the wall is farther than estimated: the
            estimator moves its wall with the tool), the reference runs on at the approach speed
            up to this far ahead of the tool, m (>= 0), and the MPC's force model puts the wall
            at the reference (the tool, which follows it, meets the real wall at the approach
            speed, not faster).
        approach_force_rise_time_s: T_r, s (> 0): in force mode the reference moves at most at
            ``F_d / (k_est T_r)``, the speed at which the force it asks for would rise from 0 to
            ``F_d`` in ``T_r`` at the estimated stiffness: a tool meeting a wall it has not found
            yet must stop within about ``F_d / k`` of it, so a small force is approached slowly.
        arrival_time_constant_s: In contact the reference approaches a deeper target with this
            time constant, s (> 0) (:func:`arrival_penetration_m`): a ramp that stops dead leaves
            the tool moving into a stiff wall; contact onset restarts the reference from the
            tool.
        correction_time_constant_s: Time constant of the correction's integral law, s (> 0):
            ``e_a_dot = e_f / (k_est T)``, so a constant force error decays with ``T`` whatever
            the stiffness (the estimate normalises the gain).
        correction_gate_speed_m_s: The correction does not grow while the tool still moves
            into the wall faster than this, m/s (> 0): it is still on its way to the reference,
            so the force error is not yet the model's (anti-windup).
        correction_gate_N: Nor while the tool is more than this far behind the reference, in
            force at the estimated stiffness, N (> 0): ``k_est (pen_ref - pen_tool) > gate``.
        correction_limit_N: The correction never asks for more than this force beyond the
            feed-forward, either way, N (> 0): ``abs(k_est e_a) <= limit`` (anti-windup).
    """

    feedforward: Bool = True
    release_standoff_m: NonNegativeNum = 0.001
    approach_speed_m_s: PositiveNum = 0.015
    landing_speed_m_s: PositiveNum = 0.003
    landing_band_m: NonNegativeNum = 0.005
    landing_time_constant_s: PositiveNum = 0.175
    seek_lead_m: NonNegativeNum = 0.003
    approach_force_rise_time_s: PositiveNum = 0.05
    arrival_time_constant_s: PositiveNum = 0.05
    correction_time_constant_s: PositiveNum = 0.3
    correction_gate_speed_m_s: PositiveNum = 0.002
    correction_gate_N: PositiveNum = 1.0
    correction_limit_N: PositiveNum = 5.0


class ContactEstimate(Protocol):
    """What :class:`ForceReference` reads of the force estimator at each update."""

    @property
    def normal_force_N(self) -> float:
        """Filtered, tared force along ``d``, N."""
        ...

    @property
    def in_contact(self) -> bool:
        """Whether the tool is in contact (decided with hysteresis)."""
        ...

    @property
    def penetration_m(self) -> float:
        """Estimated penetration of the tool into the wall now, m (> 0 inside)."""
        ...

    @property
    def stiffness_N_per_m(self) -> float:
        """Estimated contact stiffness, N/m (> 0)."""
        ...

    @property
    def plane_offset_m(self) -> float:
        """Shift of the estimated wall from the model's along its normal, m (> 0: nearer)."""
        ...


def force_mode_penetration_m(
    force_command_N: float,
    stiffness_N_per_m: float,
    correction_m: float,
    desired_penetration_m: float,
    *,
    feedforward: bool,
) -> float:
    """Target penetration in force mode: ``F_d / k_est + e_a`` (or ``pen_desired + e_a``), m."""
    base = force_command_N / stiffness_N_per_m if feedforward else desired_penetration_m
    return base + correction_m


def free_mode_penetration_m(desired_penetration_m: float, standoff_m: float) -> float:
    """Target penetration with no force commanded: ``min(pen_desired, -standoff)``, m."""
    return min(desired_penetration_m, -standoff_m)


def correction_step_m(
    correction_m: float,
    error_N: float,
    stiffness_N_per_m: float,
    dt_s: float,
    time_constant_s: float,
    limit_N: float,
    *,
    hold_increase: bool,
) -> float:
    """One step of the correction's integral law, ``e_a += dt e_f / (k_est T)``, limited.

    Args:
        correction_m: ``e_a`` now, m.
        error_N: ``e_f = F_d - F``, N.
        stiffness_N_per_m: ``k_est``, N/m.
        dt_s: Step, s.
        time_constant_s: ``T``, s.
        limit_N: ``|k_est e_a| <= limit_N`` after the step.
        hold_increase: Do not let ``e_a`` grow (anti-windup while the reference is still on
            its way to the target, or the tool has not reached it).

    Returns:
        ``e_a`` after the step, m.
    """
    step = dt_s * error_N / (stiffness_N_per_m * time_constant_s)
    if hold_increase and step > 0.0:
        step = 0.0
    bound = limit_N / stiffness_N_per_m
    return min(max(correction_m + step, -bound), bound)


def rate_limited_penetration_m(
    previous_m: float,
    target_m: float,
    speed_m_s: float,
    dt_s: float,
    band_m: float = 0.0,
    time_constant_s: float = math.inf,
) -> float:
    """Follow ``target_m``, growing by at most ``(v + max(0, dist - band) / T) dt``, at once down.

    ``dist = -previous_m`` is the reference's distance to the estimated wall (m): far from it the
    reference closes in with time constant ``T``, within ``band_m`` at the speed ``v``.
    """
    speed = speed_m_s + max(0.0, -previous_m - band_m) / time_constant_s
    return min(target_m, previous_m + speed * dt_s)


def approach_speed_m_s(
    speed_limit_m_s: float, force_command_N: float, stiffness_N_per_m: float, rise_time_s: float
) -> float:
    """Speed of the reference in force mode, ``min(v, F_d / (k_est T_r))``, m/s.

    At the estimated stiffness the force asked for would rise from 0 to ``F_d`` in no less than
    ``T_r``: a small force is approached slowly (the tool meets a wall it has not found yet, and
    must stop within ``F_d / k`` of it), a large one at ``v``.
    """
    return min(speed_limit_m_s, force_command_N / (stiffness_N_per_m * rise_time_s))


def arrival_penetration_m(
    previous_m: float, target_m: float, dt_s: float, time_constant_s: float
) -> float:
    """First-order approach to a deeper target, ``target - (target - prev) exp(-dt / T)``, m.

    A shallower target is returned as it is (letting go is immediate).
    """
    if target_m <= previous_m:
        return target_m
    return target_m - (target_m - previous_m) * math.exp(-dt_s / time_constant_s)


class ForceReference:
    """The reference offset e_s of the robust force path (see the module docstring).

    Args:
        context: The controller context (its robot and feature models give ``J_s J^+``).
        params: Placement of the reference and the correction law.
        unload_time_s: If given, the force asked for is the command with each decrease spread
            over this time before it (:meth:`~vampc.model.references.ForceCommand.
            unloading_bound_N`, the MPC's ``force_unload_time_s``), s (> 0).
        unload_lead_s: ... evaluated this far ahead, s (>= 0): the tool lags the reference.
    """

    def __init__(
        self,
        context: ControllerContext,
        params: ForceReferenceParams,
        *,
        unload_time_s: float | None = None,
        unload_lead_s: float = 0.0,
    ) -> None:
        self.context = context
        self.params = params
        self.unload_time_s = unload_time_s
        self.unload_lead_s = unload_lead_s
        self._dim = int(context.features.dim)
        self._zero = np.zeros(self._dim)
        self._zero.flags.writeable = False
        self.reset()

    def reset(self) -> None:
        """Forget the correction, the integral and the reference."""
        self._correction_m = 0.0
        self._reference_penetration_m: float | None = None
        self._ramping = False
        self._tool_penetration_m: float | None = None
        self._offset_m = 0.0
        self._image_map_d: FloatArray | None = None
        self._last_in_contact = False
        self._plane_offset_m = 0.0

    @property
    def offset_m(self) -> float:
        """Reference offset along ``d`` from the desired point, ``e_p``, m."""
        return self._offset_m

    @property
    def correction_m(self) -> float:
        """The admittance's correction ``e_a`` of the target penetration, m."""
        return self._correction_m

    @property
    def ramping(self) -> bool:
        """Whether the last reference was held back by the approach/landing speed."""
        return self._ramping

    @property
    def image_direction(self) -> FloatArray | None:
        """``J_s J^+ d``, the image of a unit displacement along d, px/m (None before any)."""
        return self._image_map_d

    @property
    def reference_penetration_m(self) -> float:
        """Penetration of the reference into the estimated wall, m (nan before the first call)."""
        value = self._reference_penetration_m
        return math.nan if value is None else value

    def update(
        self,
        obs: Observation,
        dt_s: float,
        contact: ContactEstimate,
        position_world: FloatArray,
    ) -> FloatArray:
        """Advance one force sample and return the image offset ``e_s``, px, shape (2k,).

        Args:
            obs: The observation (force command and direction, desired position, joints).
            dt_s: Time since the previous update, s (> 0).
            contact: The force estimator's estimate at this sample.
            position_world: The tool position of the controller's model at ``obs.q``, m, (3,).

        Returns:
            ``e_s``, px (a new array; a shared zero array while the offset is exactly 0).
        """
        p = self.params
        direction = obs.force_direction_world
        force_command = float(obs.force_command_N)
        if self.unload_time_s is not None and force_command > 0.0:
            # Unload ahead of a decrease of the command, as the MPC's force rows do.
            unloading = self.context.force_command.unloading_bound_N(
                (obs.t_s + self.unload_lead_s,), self.unload_time_s
            )
            force_command = min(force_command, float(unloading[0]))
        stiffness = float(contact.stiffness_N_per_m)
        tool = float(contact.penetration_m)
        to_desired = np.asarray(obs.desired_position_world, dtype=float) - position_world
        desired_penetration = tool + float(direction @ to_desired)
        previous = self._reference_penetration_m
        wall_shift = float(contact.plane_offset_m) - self._plane_offset_m
        self._plane_offset_m = float(contact.plane_offset_m)
        if previous is not None and wall_shift != 0.0:
            # The reference is a point in the world: re-expressed in the moved wall.
            previous += wall_shift
        last_tool = self._tool_penetration_m
        if last_tool is not None:
            last_tool += wall_shift
        self._tool_penetration_m = tool
        arriving = (
            last_tool is not None and (tool - last_tool) > p.correction_gate_speed_m_s * dt_s
        ) or (previous is not None and stiffness * (previous - tool) > p.correction_gate_N)
        if force_command > 0.0:
            if contact.in_contact and obs.force_valid:
                # The reference still ramping (rate-limited last step) means the tool is not
                # there yet: the error is not the model's, so the correction must not grow.
                self._correction_m = correction_step_m(
                    self._correction_m,
                    force_command - float(contact.normal_force_N),
                    stiffness,
                    dt_s,
                    p.correction_time_constant_s,
                    p.correction_limit_N,
                    hold_increase=self._ramping or arriving,
                )
            target = force_mode_penetration_m(
                force_command,
                stiffness,
                self._correction_m,
                desired_penetration,
                feedforward=p.feedforward,
            )
            if not contact.in_contact:
                target = max(target, tool + p.seek_lead_m)
        else:
            self._correction_m = 0.0  # letting go: the next contact starts unwound
            target = free_mode_penetration_m(desired_penetration, p.release_standoff_m)
        if previous is None:  # the first call: the reference starts at the tool
            previous = min(target, tool)
        elif contact.in_contact and not self._last_in_contact:
            # Contact begins: the reference restarts from the tool (a reference already deep
            # in the wall would have the MPC drive the tool into it at speed).
            previous = min(previous, tool)
        self._last_in_contact = contact.in_contact
        speed = (
            approach_speed_m_s(
                p.approach_speed_m_s, force_command, stiffness, p.approach_force_rise_time_s
            )
            if force_command > 0.0
            else p.landing_speed_m_s
        )
        reference = rate_limited_penetration_m(
            previous, target, speed, dt_s, p.landing_band_m, p.landing_time_constant_s
        )
        # Held back by the approach (or landing) speed: the tool is not there yet.
        self._ramping = reference < target
        if force_command > 0.0 and contact.in_contact:
            # In contact the reference arrives at its target with the time constant T_a (a
            # ramp that stops dead leaves the tool moving into a stiff wall).
            reference = min(
                reference,
                arrival_penetration_m(previous, target, dt_s, p.arrival_time_constant_s),
            )
        self._reference_penetration_m = reference
        offset = reference - desired_penetration
        self._offset_m = offset
        if offset == 0.0:
            return self._zero
        if self._image_map_d is None or obs.new_camera_frame:
            # J_s J^+ d varies with q only slowly: evaluated at each camera frame, held between.
            features, robot = self.context.features, self.context.robot
            image_map = translation_image_map(features.jacobian(obs.q), robot.ee_jacobian(obs.q))
            self._image_map_d = image_map @ np.asarray(direction, dtype=float)
        return offset * self._image_map_d
