"""Metrics of a run, computed from its :class:`~vampc.sim.loop.Log` only.

All image metrics use the noise-free features of the plant (``Log.true_features_px``), so that
pixel noise does not count as tracking error; the controller itself only saw the noisy frames.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from vampc.scenario.load import Scenario
    from vampc.sim.log import Log

__all__ = ["METRIC_DESCRIPTIONS", "compute_metrics", "image_error_px", "joint_limit_violations"]

METRIC_DESCRIPTIONS: dict[str, str] = {
    "convergence_time_s": "first time in the approach phase after which the image error stays "
    "under the tolerance to the end of the phase, s (null if never)",
    "force_overshoot_N": "peak normal force above the command while a command is active, N",
    "force_rms_error_N": "RMS of F_d - F_n while a command is active, N",
    "peak_normal_force_N": "largest normal contact force of the run, N",
    "max_commanded_torque_Nm": "largest |tau_cmd| over joints and time, N m",
    "torque_limit_violation_Nm": "largest commanded excess over the torque limit, N m",
    "image_bound_violation_px": "largest distance of a feature outside the image bounds, px",
    "image_rms_error_px": "RMS of s - s_d per coordinate after the approach phase, px",
    "position_rms_error_mm": "RMS end-effector position error to the desired path after the "
    "approach phase, mm",
    "approach_path_length_m": "length of the end-effector path during the approach phase, m",
    "realtime_factor": "simulated time / wall time of the closed loop",
    "mpc_solve_ms": "median, p95 and max of the controller's solve times, ms (null without a "
    "solver)",
    "joint_position_limit_violation_rad": "largest excess of a joint position over its limits, "
    "rad (0 if none)",
    "joint_velocity_limit_violation_rad_s": "largest excess of a joint speed over its velocity "
    "limit, rad/s (0 if none)",
    "controlled_stop": "the controlled stop: {time_s, reason} (null: the run completed without "
    "one)",
    "fault_events": "number of injected-fault events per kind (camera_frame_dropped, "
    "feature_lost, feature_regained, force_sensor_dropout, force_sensor_recovered)",
    "model_mismatch": "the scenario's controller_model keys that differ from their defaults, by "
    "section ({} : the controller had the true models; docs/scenarios.md, 'Model mismatch')",
}


def image_error_px(log: Log) -> np.ndarray:
    """Largest per-point pixel distance between the true features and s_d, px, (N,)."""
    err = log.true_features_px - log.desired_features_px
    per_point = np.hypot(err[:, 0::2], err[:, 1::2])
    return per_point.max(axis=1)


def _none_if_nan(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def compute_metrics(log: Log, scenario: Scenario) -> dict[str, Any]:
    """The metrics of ``metrics.json`` (see :data:`METRIC_DESCRIPTIONS`).

    Args:
        log: The run's log.
        scenario: The scenario it ran (tolerances, phase names, force command).
    """
    cfg = scenario.config.metrics
    t = log.t_s
    approach = log.phase == cfg.approach_phase
    after = ~approach & (t > (t[approach].max() if approach.any() else -np.inf))

    # convergence time (approach phase)
    conv: float | None = None
    if approach.any():
        err = image_error_px(log)[approach]
        ta = t[approach]
        above = np.flatnonzero(err >= cfg.convergence_tolerance_px)
        if above.size == 0:
            conv = float(ta[0])
        elif above[-1] + 1 < ta.size:
            conv = float(ta[above[-1] + 1])

    fn = log.normal_force_N
    fd = log.force_command_N
    active = np.zeros_like(t, dtype=bool)
    for start, end, _ in scenario.force_command.segments:
        active |= (t >= start) & (t < end)
    if active.any():
        overshoot = float(max(0.0, np.max(fn[active] - fd[active])))
        rms_force = float(np.sqrt(np.mean((fd[active] - fn[active]) ** 2)))
    else:
        overshoot, rms_force = 0.0, math.nan

    position_violation, velocity_violation = joint_limit_violations(log, scenario)
    stop = next((e for e in log.events if e.get("kind") == "controlled_stop"), None)
    fault_events: dict[str, int] = {}
    for event in log.events:
        if event.get("kind") == "fault":
            fault_events[event["fault"]] = fault_events.get(event["fault"], 0) + 1

    tau_cmd = np.abs(log.tau_cmd_Nm)
    lim = log.torque_limit_Nm
    excess = np.where(np.isfinite(lim)[None, :], tau_cmd - lim[None, :], -np.inf)
    violation = float(max(0.0, np.max(excess)))

    s = log.true_features_px
    below = log.image_lower_px[None, :] - s
    beyond = s - log.image_upper_px[None, :]
    bound_violation = float(max(0.0, np.max(below), np.max(beyond)))

    if after.any():
        image_rms = float(np.sqrt(np.mean((s[after] - log.desired_features_px[after]) ** 2)))
        pos_err = log.position_world[after] - log.desired_position_world[after]
        pos_rms_mm = float(1e3 * np.sqrt(np.mean(np.sum(pos_err**2, axis=1))))
    else:
        image_rms, pos_rms_mm = math.nan, math.nan
    if approach.any():
        p = log.position_world[approach]
        path_length = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    else:
        path_length = math.nan

    duration = float(t[-1] - t[0]) if t.size > 1 else 0.0
    rtf = duration / log.wall_time_s if log.wall_time_s > 0 else math.nan
    solve: dict[str, float] | None = None
    if log.solve_ms:
        arr = np.asarray(log.solve_ms)
        solve = {
            "median": float(np.median(arr)),
            "p95": float(np.percentile(arr, 95)),
            "max": float(arr.max()),
            "count": int(arr.size),
        }
    return {
        "scenario": log.scenario,
        "controller": log.controller,
        "convergence_time_s": conv,
        "convergence_tolerance_px": cfg.convergence_tolerance_px,
        "force_overshoot_N": overshoot,
        "force_rms_error_N": _none_if_nan(rms_force),
        "peak_normal_force_N": float(fn.max()) if fn.size else 0.0,
        "max_commanded_torque_Nm": float(tau_cmd.max()),
        "torque_limit_violation_Nm": violation,
        "image_bound_violation_px": bound_violation,
        "image_rms_error_px": _none_if_nan(image_rms),
        "position_rms_error_mm": _none_if_nan(pos_rms_mm),
        "approach_path_length_m": _none_if_nan(path_length),
        "realtime_factor": _none_if_nan(rtf),
        "mpc_solve_ms": solve,
        "slack_events": sum(1 for e in log.events if e.get("kind") == "mpc"),
        "joint_position_limit_violation_rad": position_violation,
        "joint_velocity_limit_violation_rad_s": velocity_violation,
        "controlled_stop": (
            None if stop is None else {"time_s": float(stop["t_s"]), "reason": str(stop["reason"])}
        ),
        "fault_events": fault_events,
        "model_mismatch": scenario.config.controller_model.summary(),
    }


def joint_limit_violations(log: Log, scenario: Scenario) -> tuple[float, float]:
    """Largest excess of the logged joint positions and speeds over the robot's limits.

    Args:
        log: The run's log.
        scenario: The scenario (its robot's limits).

    Returns:
        ``(position_rad, velocity_rad_s)``: ``max(q - upper, lower - q)`` and
        ``max(|dq| - v_max)`` over joints and time, each 0 when within the limits.
    """
    limits = scenario.robot.limits
    lower = np.asarray(limits.position_lower_rad, dtype=float)
    upper = np.asarray(limits.position_upper_rad, dtype=float)
    vmax = np.asarray(limits.velocity_limit_rad_s, dtype=float)
    with np.errstate(invalid="ignore"):  # inf - inf for unlimited joints
        position = np.maximum(log.q - upper[None, :], lower[None, :] - log.q)
        velocity = np.abs(log.dq) - vmax[None, :]
    position = np.where(np.isfinite(position), position, -np.inf)
    velocity = np.where(np.isfinite(velocity), velocity, -np.inf)
    return float(max(0.0, position.max())), float(max(0.0, velocity.max()))
