"""The safe set and the controlled stop, shared by every controller (docs/reliability.md "Faults").

The simulator runs every controller through a :class:`SafetySupervisor`. At each controller call
the supervisor checks the observation against the safe set (:func:`safe_set_violation`):

- every feature point seen by the last camera frame (not occluded, inside the image);
- joint positions within ``[position_lower_rad, position_upper_rad]``;
- joint velocities within ``+-velocity_limit_rad_s``;
- the measured contact force magnitude ``|F_meas| <= force_limit_N``;
- the force sensor not stale for longer than ``force_stale_limit_s`` (a dropout).

While the observation is in the safe set the controller's output passes through unchanged,
unless the controller asks for the stop itself (the entry ``STOP_REQUEST`` of its
``ControlOutput.info``, with the reason: the MPC when a solve cut short by its deadline has no
plan within the force bound). On the first call outside the safe set, or at such a request, the
supervisor latches the *controlled stop* (until :meth:`reset`) and the controller is not called
again. The stop is one law, Eq. 1 with zero contact force::

    ddq* = -k dq                                 (brake: dq -> 0 at rate k = brake_rate_per_s)
    tau  = clip(M(q) ddq* + C(q, dq) dq + G(q), -tau_max, tau_max)

so it brakes within the torque limits (as hard as they allow: the joint acceleration limit is a
bound of the MPC's plan, not of the actuators) and, once at rest, holds the arm with gravity
compensation ``tau = G(q)``. It has no force feed-forward (no ``J^T F`` term, no force command):
the arm never pushes, and in contact the environment's force ``-J^T F_e`` moves it back out
until the force vanishes. The stop is reported once as an event
``{"kind": "controlled_stop", "reason": ...}`` in ``ControlOutput.info["events"]`` (the
simulator puts it in ``Log.events``; the metrics report ``controlled_stop``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from vampc.controllers.base import STOP_REQUEST, ControlOutput, FloatArray, Observation
from vampc.errors import ConfigError

if TYPE_CHECKING:
    from vampc.controllers.base import Controller, ControllerContext
    from vampc.model.references import ForceCommand

__all__ = [
    "DEFAULT_FORCE_LIMIT_FACTOR",
    "DEFAULT_FORCE_LIMIT_FLOOR_N",
    "SafetyLimits",
    "SafetySupervisor",
    "default_force_limit_N",
    "safe_set_violation",
    "stop_torque",
]

#: Default safety force limit: this multiple of the largest commanded force F_d ...
DEFAULT_FORCE_LIMIT_FACTOR = 20.0
#: ... and at least this, N (a sensor-protection bound above the baselines' impact peaks).
DEFAULT_FORCE_LIMIT_FLOOR_N = 200.0


def default_force_limit_N(force_command: ForceCommand) -> float:
    """``max(200 N, 20 max F_d)``: the default ``safety.force_limit_N``, N.

    Wide on purpose: the shipped baselines (the classical MPC, PVFC) overshoot on impact (up to
    110 N for a 10 N command in the paper scenario) and the comparison of Section 5 needs them
    to; a scenario that wants a tight bound sets ``safety.force_limit_N``.
    """
    peak = max((abs(force) for _, _, force in force_command.segments), default=0.0)
    return max(DEFAULT_FORCE_LIMIT_FLOOR_N, DEFAULT_FORCE_LIMIT_FACTOR * peak)


@dataclass(frozen=True, eq=False)
class SafetyLimits:
    """The safe set and the stop's gains.

    Attributes:
        position_lower_rad: Joint position lower limits, rad, shape (n,).
        position_upper_rad: Joint position upper limits, rad, shape (n,).
        velocity_limit_rad_s: Symmetric joint velocity limits, rad/s, shape (n,).
        force_limit_N: Largest measured contact force magnitude, N (> 0).
        force_stale_limit_s: Longest tolerated force-sensor dropout, s (>= 0).
        brake_rate_per_s: Braking gain k of the stop, 1/s (> 0).
        torque_limit_Nm: Symmetric torque limits of the brake, N m, shape (n,).
    """

    position_lower_rad: FloatArray
    position_upper_rad: FloatArray
    velocity_limit_rad_s: FloatArray
    force_limit_N: float
    force_stale_limit_s: float
    brake_rate_per_s: float
    torque_limit_Nm: FloatArray

    def __post_init__(self) -> None:
        if not self.force_limit_N > 0.0:
            raise ConfigError(f"must be > 0, got {self.force_limit_N}", key="safety.force_limit_N")
        if not self.force_stale_limit_s >= 0.0:
            raise ConfigError(
                f"must be >= 0, got {self.force_stale_limit_s}", key="safety.force_stale_limit_s"
            )
        if not (math.isfinite(self.brake_rate_per_s) and self.brake_rate_per_s > 0.0):
            raise ConfigError(
                f"must be > 0, got {self.brake_rate_per_s}", key="safety.brake_rate_per_s"
            )

    @functools.cached_property
    def joint_bounds(self) -> tuple[tuple[float, float, float], ...]:
        """``(lower_rad, upper_rad, velocity_limit_rad_s)`` per joint, as Python floats."""
        return tuple(
            zip(
                self.position_lower_rad.tolist(),
                self.position_upper_rad.tolist(),
                self.velocity_limit_rad_s.tolist(),
                strict=True,
            )
        )

    @classmethod
    def from_context(
        cls,
        context: ControllerContext,
        *,
        force_limit_N: float | None = None,
        force_stale_limit_s: float = 0.1,
        brake_rate_per_s: float = 10.0,
    ) -> SafetyLimits:
        """The limits of a controller context (its joint and torque limits).

        Args:
            context: The controller context.
            force_limit_N: Force limit, N; None for :func:`default_force_limit_N`.
            force_stale_limit_s: Longest tolerated force-sensor dropout, s.
            brake_rate_per_s: Braking gain, 1/s.
        """
        limit = (
            default_force_limit_N(context.force_command) if force_limit_N is None else force_limit_N
        )
        return cls(
            position_lower_rad=np.asarray(context.position_lower_rad, dtype=float),
            position_upper_rad=np.asarray(context.position_upper_rad, dtype=float),
            velocity_limit_rad_s=np.asarray(context.velocity_limit_rad_s, dtype=float),
            force_limit_N=float(limit),
            force_stale_limit_s=float(force_stale_limit_s),
            brake_rate_per_s=float(brake_rate_per_s),
            torque_limit_Nm=np.asarray(context.torque_limit_Nm, dtype=float),
        )


def safe_set_violation(obs: Observation, limits: SafetyLimits) -> str | None:
    """Why ``obs`` is outside the safe set (the first reason found), or None if it is inside.

    Runs at every controller call: the test inside the safe set is a few float comparisons
    (Python floats, several times faster than numpy for the few joints of an arm); the reason
    is only worked out outside it.

    Args:
        obs: The observation.
        limits: The safe set.
    """
    inside = obs.features_valid is None or bool(obs.features_valid.all())
    if inside:
        joints = zip(obs.q.tolist(), obs.dq.tolist(), limits.joint_bounds, strict=True)
        for x, v, (lo, hi, vmax) in joints:
            if not (lo <= x <= hi and -vmax <= v <= vmax):
                inside = False
                break
    if inside:
        fx, fy, fz = obs.force_world_N.tolist()
        inside = fx * fx + fy * fy + fz * fz <= limits.force_limit_N**2
    if inside and not obs.force_valid and obs.force_time_s is not None:
        inside = obs.t_s - obs.force_time_s <= limits.force_stale_limit_s
    return None if inside else _violation_reason(obs, limits)


def _violation_reason(obs: Observation, limits: SafetyLimits) -> str:
    """The message of the first safe-set test that ``obs`` fails."""
    valid = obs.features_valid
    if valid is not None and not valid.all():
        lost = [int(j) for j in np.flatnonzero(~valid)]
        return f"feature point(s) {lost} lost (occluded or outside the image)"
    joints = zip(obs.q.tolist(), obs.dq.tolist(), limits.joint_bounds, strict=True)
    for j, (x, v, (lo, hi, vmax)) in enumerate(joints):
        if not lo <= x <= hi:
            return f"joint {j} position {x:.4g} rad outside its limits [{lo:.4g}, {hi:.4g}] rad"
        if not -vmax <= v <= vmax:
            return f"joint {j} velocity {v:.4g} rad/s beyond its limit {vmax:.4g} rad/s"
    magnitude = float(np.linalg.norm(obs.force_world_N))
    if magnitude > limits.force_limit_N:
        return (
            f"measured force {magnitude:.4g} N above the safety limit {limits.force_limit_N:.4g} N"
        )
    age_s = obs.t_s - (obs.force_time_s if obs.force_time_s is not None else obs.t_s)
    return f"force sensor stale for {age_s:.4g} s (limit {limits.force_stale_limit_s:.4g} s)"


def stop_torque(
    context: ControllerContext, limits: SafetyLimits, q: FloatArray, dq: FloatArray
) -> FloatArray:
    """The controlled stop's torque: brake to rest, then hold with gravity compensation.

    ``tau = clip(M ddq* + C dq + G, -tau_max, tau_max)`` with ``ddq* = -k dq`` (Eq. 1 with
    zero contact force: no force feed-forward, so the arm never pushes); at rest
    ``tau = G(q)``.

    Args:
        context: The controller context (its robot model).
        limits: The stop's gains and limits.
        q: Measured joint positions, rad, shape (n,).
        dq: Measured joint velocities, rad/s, shape (n,).

    Returns:
        The torque, N m, shape (n,), within the torque limits.
    """
    q = np.asarray(q, dtype=np.float64)
    dq = np.asarray(dq, dtype=np.float64)
    ddq = -limits.brake_rate_per_s * dq
    tau = context.robot.inverse_dynamics_unchecked(q, dq, ddq)  # Eq. 1, F = 0
    tau_max = limits.torque_limit_Nm
    return np.asarray(np.clip(tau, -tau_max, tau_max), dtype=np.float64)


class SafetySupervisor:
    """Runs a controller inside the safe set and takes over with the controlled stop outside.

    Args:
        controller: The controller supervised.
        limits: The safe set and the stop's gains (default: :meth:`SafetyLimits.from_context`
            of the controller's context).

    Attributes:
        controller: The controller supervised.
        limits: The safe set.
        stop_time_s: Time of the controlled stop, s, or None while running.
        stop_reason: Why it stopped, or None.
    """

    def __init__(self, controller: Controller, limits: SafetyLimits | None = None) -> None:
        self.controller = controller
        self.limits = (
            limits if limits is not None else SafetyLimits.from_context(controller.context)
        )
        self.stop_time_s: float | None = None
        self.stop_reason: str | None = None

    @property
    def name(self) -> str:
        """The supervised controller's name."""
        return self.controller.name

    @property
    def rate_Hz(self) -> float:
        """The supervised controller's rate, Hz (the supervisor checks at every call)."""
        return self.controller.rate_Hz

    @property
    def stopped(self) -> bool:
        """True once the controlled stop has been triggered."""
        return self.stop_time_s is not None

    def reset(self) -> None:
        """Leave the stop and reset the controller."""
        self.stop_time_s = None
        self.stop_reason = None
        self.controller.reset()

    def step(self, obs: Observation) -> ControlOutput:
        """The controller's output inside the safe set, else (and from a call whose output
        asks for it, ``STOP_REQUEST``) the controlled stop's torque."""
        info: dict[str, Any] = {}
        if self.stop_time_s is None:
            reason = safe_set_violation(obs, self.limits)
            if reason is None:
                out = self.controller.step(obs)
                request = out.info.get(STOP_REQUEST) if out.info else None
                if request is None:
                    return out
                reason = str(request)
            self.stop_time_s, self.stop_reason = obs.t_s, reason
            info["events"] = {"kind": "controlled_stop", "reason": reason}
        torque = stop_torque(self.controller.context, self.limits, obs.q, obs.dq)
        info["controlled_stop"] = True
        return ControlOutput(torque_Nm=torque, info=info)
