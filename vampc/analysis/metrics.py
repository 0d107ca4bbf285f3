"""Metrics of a run, computed from its :class:`~vampc.sim.loop.Log` only.

All image metrics use the noise-free features of the plant (``Log.true_features_px``), so that
pixel noise does not count as tracking error; the controller itself only saw the noisy frames.
Likewise the force metrics use the true contact force along the command direction
(``Log.normal_force_N``), not the sensor's noisy, biased reading.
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
    # issue 8: the force bound at all times, the settled force, the release, the landing
    "peak_force_above_command_N": "largest F_n - F_d over the whole run, landing and after the "
    "release included (the bound F_n <= F_d + delta_f at all times), N (0 if never above); a "
    "step down of F_d is followed by the release, left to release_time_s: until F_n first falls "
    "under F_d + metrics.release_force_N",
    "settled_force_error_N": "mean of F_n - F_d over metrics.settle_window_s ending "
    "metrics.settle_window_lead_s before the end of each "
    "segment with F_d > 0 (the whole segment if shorter); the largest in magnitude, signed, N "
    "(null: no such segment ended within the run)",
    "release_time_s": "after each segment end where F_d returns to 0: time until F_n falls under "
    "metrics.release_force_N and stays under until the next segment or the run's end; the "
    "largest, s (null: the force does not stay under within the run, or no such end is followed "
    "by more than half a sample of the run)",
    "first_contact_peak_force_N": "largest F_n before the first segment with F_d > 0 starts "
    "(the landing on the environment), N (0 if no contact; the whole run without a segment)",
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
        **_force_bound_metrics(log, scenario),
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


def _force_bound_metrics(log: Log, scenario: Scenario) -> dict[str, float | None]:
    """``peak_force_above_command_N``, ``settled_force_error_N``, ``release_time_s`` and
    ``first_contact_peak_force_N`` (issue 8) from the true normal force F_n and the command F_d.

    Edge cases, as decided for issue 8's table:

    - A step down of F_d (a segment's end without ramp, to 0 or to a lower touching segment)
      cannot be followed by any contact force at once: from the step until F_n first falls
      under F_d + ``metrics.release_force_N`` (or the command changes again, or the run ends)
      the force is the release's, measured by ``release_time_s``, not by
      ``peak_force_above_command_N``. A touch again after that counts.
    - A segment counts as settled only if the log reaches its end (within half a sample): a run
      that stops inside a segment gives no settled error for it (a partial window would mix the
      transient into the mean).
    - A segment end is a release only if F_d is 0 after it (no segment with F_d > 0 starts
      there) and the log goes on more than half a sample past it (a run that ends with the
      segment measures no release); the release window runs to the next segment with F_d > 0 or
      the run's end. Exactly ``release_force_N`` is not under it.

    Args:
        log: The run's log.
        scenario: Its scenario (the force segments and ramp, ``metrics.settle_window_s`` and
            ``metrics.release_force_N``).

    Returns:
        The four metrics (see :data:`METRIC_DESCRIPTIONS`), N or s, None where not defined.
    """
    cfg = scenario.config.metrics
    t = log.t_s
    fn = log.normal_force_N
    fd = log.force_command_N
    if t.size == 0:
        return {
            "peak_force_above_command_N": 0.0,
            "settled_force_error_N": None,
            "release_time_s": None,
            "first_contact_peak_force_N": 0.0,
        }
    half_sample = 0.5 * float(np.median(np.diff(t))) if t.size > 1 else 0.0
    t_last = float(t[-1])
    command = scenario.force_command
    pressing = [(s, e, f) for s, e, f in command.segments if f > 0.0]

    def after_end(end: float) -> tuple[float, float]:
        """F_d right after a segment's end and when it changes next, s."""
        touching = [(e, f) for s, e, f in pressing if s <= end < e]
        if touching:
            return touching[0][1], touching[0][0]
        return 0.0, min((s for s, _, _ in pressing if s >= end), default=math.inf)

    # the bound at all times, but for the release after a step down of F_d
    bounded = np.ones(t.size, dtype=bool)
    for _, end, force in pressing if command.ramp_s == 0.0 else ():
        level, change = after_end(end)
        if level >= force:
            continue
        step = np.flatnonzero((t >= end) & (t < change))
        under = np.flatnonzero(fn[step] < fd[step] + cfg.release_force_N)
        bounded[step[: under[0] if under.size else step.size]] = False
    above = fn[bounded] - fd[bounded]
    peak_above = float(max(0.0, above.max())) if above.size else 0.0

    settled: float | None = None
    for start, end, _ in pressing:
        if t_last + half_sample < end:  # the run stopped inside the segment
            continue
        stop = end - cfg.settle_window_lead_s
        window = (t >= max(start, stop - cfg.settle_window_s)) & (t < stop)
        if window.any():
            error = float(np.mean(fn[window] - fd[window]))
            if settled is None or abs(error) > abs(settled):
                settled = error

    release: float | None = None
    never_released = False
    for _, end, _ in pressing:
        level, change = after_end(end)
        if level > 0.0 or t_last <= end + half_sample:
            continue  # the command does not return to 0 here, or the run ends with the segment
        window = (t >= end) & (t < change)
        tw, pressed = t[window], fn[window] >= cfg.release_force_N
        if tw.size == 0:
            continue
        last_pressed = np.flatnonzero(pressed)
        if last_pressed.size and last_pressed[-1] == tw.size - 1:
            never_released = True
            continue
        released_at = float(tw[last_pressed[-1] + 1] if last_pressed.size else tw[0])
        release = max(release or 0.0, released_at - end)

    first_start = pressing[0][0] if pressing else math.inf
    landing = fn[t < first_start]
    return {
        "peak_force_above_command_N": peak_above,
        "settled_force_error_N": settled,
        "release_time_s": None if never_released else release,
        "first_contact_peak_force_N": float(max(0.0, landing.max())) if landing.size else 0.0,
    }
