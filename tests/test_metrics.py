"""Tests of vampc.analysis.metrics on hand-built logs with hand-computed values."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from vampc.analysis.metrics import METRIC_DESCRIPTIONS, compute_metrics, image_error_px
from vampc.model.references import ForceCommand
from vampc.scenario.schema import ControllerModelConfig, MetricsConfig
from vampc.sim.loop import Log

DT = 0.125  # exact in binary: t = 0, 0.125, ..., 5.0
N = 41
T = np.arange(N) * DT
APPROACH = T < 1.5  # rows 0..11
ACTIVE = (T >= 2.0) & (T < 4.0)  # rows 16..31
SD = np.array([100.0, 100.0, 200.0, 100.0])  # two points
LOWER = np.zeros(4)
UPPER = np.array([1280.0, 720.0, 1280.0, 720.0])


def scenario_stub(
    segments: tuple[tuple[float, float, float], ...] = ((2.0, 4.0, 10.0),),
    tolerance_px: float = 5.0,
    ramp_s: float = 0.0,
    **metrics: float,
) -> Any:
    """What compute_metrics reads from a Scenario: the metric settings (``metrics`` sets more
    of them), the force command and the robot's joint limits (|q| <= 3 rad, |dq| <= 2 rad/s;
    joint 1 unlimited). The settle window ends at the segment's end unless ``metrics`` says."""
    metrics.setdefault("settle_window_lead_s", 0.0)
    limits = SimpleNamespace(
        position_lower_rad=np.array([-3.0, -np.inf]),
        position_upper_rad=np.array([3.0, np.inf]),
        velocity_limit_rad_s=np.array([2.0, np.inf]),
    )
    return SimpleNamespace(
        config=SimpleNamespace(
            metrics=MetricsConfig(
                convergence_tolerance_px=tolerance_px, approach_phase="approach", **metrics
            ),
            controller_model=ControllerModelConfig(),
        ),
        force_command=ForceCommand((1.0, 0.0, 0.0), segments, ramp_s),
        robot=SimpleNamespace(limits=limits),
    )


def make_log(**fields: Any) -> Log:
    """A quiet, converged, force-free log of 41 rows; ``fields`` replace any of its arrays."""
    base: dict[str, Any] = {
        "scenario": "synthetic",
        "controller": "hand",
        "t_s": T.copy(),
        "q": np.zeros((N, 2)),
        "dq": np.zeros((N, 2)),
        "tau_Nm": np.zeros((N, 2)),
        "tau_cmd_Nm": np.zeros((N, 2)),
        "force_world_N": np.zeros((N, 3)),
        "force_measured_N": np.zeros((N, 3)),
        "force_command_N": np.where(ACTIVE, 10.0, 0.0),
        "force_direction_world": np.array([1.0, 0.0, 0.0]),
        "position_world": np.zeros((N, 3)),
        "desired_position_world": np.zeros((N, 3)),
        "features_px": np.tile(SD, (N, 1)),
        "desired_features_px": np.tile(SD, (N, 1)),
        "reference_features_px": np.tile(SD, (N, 1)),
        "true_features_px": np.tile(SD, (N, 1)),
        "phase": np.where(APPROACH, "approach", "interaction"),
        "torque_limit_Nm": np.array([20.0, 10.0]),
        "image_lower_px": LOWER.copy(),
        "image_upper_px": UPPER.copy(),
        "wall_time_s": 2.0,
    }
    base.update(fields)
    return Log(**base)


def features_with_errors(errors_point0: np.ndarray, errors_point1: np.ndarray) -> np.ndarray:
    """True features s_d + per-point (du, dv) errors, rows (N, 2) each."""
    out = np.tile(SD, (N, 1))
    out[:, 0:2] += errors_point0
    out[:, 2:4] += errors_point1
    return out


# --------------------------------------------------------------------------------------------------
# Convergence time
# --------------------------------------------------------------------------------------------------


def test_image_error_is_the_largest_point_distance() -> None:
    e0 = np.zeros((N, 2))
    e1 = np.zeros((N, 2))
    e0[3] = (3.0, 4.0)  # 5 px
    e1[3] = (0.0, -2.0)  # 2 px
    e1[4] = (-6.0, 8.0)  # 10 px
    err = image_error_px(make_log(true_features_px=features_with_errors(e0, e1)))
    assert err.shape == (N,)
    assert err[3] == pytest.approx(5.0)
    assert err[4] == pytest.approx(10.0)
    assert err[0] == 0.0


def test_convergence_time_after_the_last_excursion() -> None:
    e0 = np.zeros((N, 2))
    e1 = np.zeros((N, 2))
    e0[0:4] = (30.0, 0.0)  # rows 0-3 far away
    e0[4] = (1.0, 0.0)  # row 4 inside the tolerance ...
    e0[5] = (0.0, 6.0)  # ... row 5 out again
    e1[6] = (3.0, 4.0)  # row 6: exactly 5 px on point 1 counts as not converged
    e1[7] = (3.0, 3.9)  # row 7: 4.95 px, converged from here on
    e0[20] = (50.0, 0.0)  # after the approach phase: irrelevant
    m = compute_metrics(make_log(true_features_px=features_with_errors(e0, e1)), scenario_stub())
    assert m["convergence_time_s"] == pytest.approx(7 * DT)  # 0.875 s
    assert m["convergence_tolerance_px"] == 5.0


def test_convergence_time_uses_the_true_features_not_the_noisy_ones() -> None:
    noisy = np.tile(SD, (N, 1)) + 40.0
    m = compute_metrics(make_log(features_px=noisy), scenario_stub())
    assert m["convergence_time_s"] == 0.0


def test_converged_from_the_start() -> None:
    m = compute_metrics(make_log(), scenario_stub())
    assert m["convergence_time_s"] == 0.0


def test_converged_only_at_the_last_approach_row() -> None:
    e0 = np.zeros((N, 2))
    e0[:11] = (10.0, 0.0)  # rows 0-10 out, row 11 (t = 1.375 s, last approach row) in
    m = compute_metrics(
        make_log(true_features_px=features_with_errors(e0, np.zeros((N, 2)))), scenario_stub()
    )
    assert m["convergence_time_s"] == pytest.approx(11 * DT)


@pytest.mark.parametrize("last_bad_row", [11, 40])
def test_never_converging_gives_none(last_bad_row: int) -> None:
    e0 = np.zeros((N, 2))
    e0[: last_bad_row + 1] = (0.0, 10.0)
    m = compute_metrics(
        make_log(true_features_px=features_with_errors(e0, np.zeros((N, 2)))), scenario_stub()
    )
    assert m["convergence_time_s"] is None


def test_tolerance_from_the_scenario() -> None:
    e0 = np.full((N, 2), 0.0)
    e0[:, 0] = 3.0  # 3 px everywhere
    log = make_log(true_features_px=features_with_errors(e0, np.zeros((N, 2))))
    assert compute_metrics(log, scenario_stub(tolerance_px=5.0))["convergence_time_s"] == 0.0
    assert compute_metrics(log, scenario_stub(tolerance_px=2.0))["convergence_time_s"] is None


def test_no_approach_phase_rows_gives_none() -> None:
    log = make_log(phase=np.full(N, "interaction"))
    m = compute_metrics(log, scenario_stub())
    assert m["convergence_time_s"] is None
    assert m["approach_path_length_m"] is None


# --------------------------------------------------------------------------------------------------
# Force metrics
# --------------------------------------------------------------------------------------------------


def force_log(fn_active: list[float], **fields: Any) -> Log:
    fn = np.zeros(N)
    fn[16 : 16 + len(fn_active)] = fn_active
    fn[16 + len(fn_active) : 32] = 10.0
    force = np.zeros((N, 3))
    force[:, 0] = fn
    force[:, 1] = 3.0  # tangential: not part of the normal force
    return make_log(force_world_N=force, **fields)


def test_force_overshoot_and_rms() -> None:
    log = force_log([0.0, 5.0, 12.5, 11.0])  # then 10 N on the remaining 12 active rows
    log.force_world_N[36, 0] = 50.0  # a spike at t = 4.5 s, no command active: not overshoot
    m = compute_metrics(log, scenario_stub())
    assert m["force_overshoot_N"] == pytest.approx(2.5)
    # errors 10, 5, -2.5, -1 and twelve zeros over 16 active rows
    assert m["force_rms_error_N"] == pytest.approx(math.sqrt((100 + 25 + 6.25 + 1) / 16))  # 2.875
    assert m["peak_normal_force_N"] == pytest.approx(50.0)


def test_force_below_the_command_has_no_overshoot() -> None:
    m = compute_metrics(force_log([0.0, 2.0, 4.0, 9.0] + [9.5] * 12), scenario_stub())
    assert m["force_overshoot_N"] == 0.0
    expected = math.sqrt((100 + 64 + 36 + 1 + 12 * 0.25) / 16)
    assert m["force_rms_error_N"] == pytest.approx(expected)


def test_normal_force_is_the_projection_on_the_command_direction() -> None:
    force = np.zeros((N, 3))
    force[:, 2] = -10.0
    force[:, 0] = 4.0
    log = make_log(force_world_N=force, force_direction_world=np.array([0.0, 0.0, -1.0]))
    np.testing.assert_allclose(log.normal_force_N, 10.0)
    m = compute_metrics(log, scenario_stub())
    assert m["force_overshoot_N"] == pytest.approx(0.0)
    assert m["force_rms_error_N"] == pytest.approx(0.0)


def test_no_force_command() -> None:
    m = compute_metrics(make_log(force_command_N=np.zeros(N)), scenario_stub(segments=()))
    assert m["force_overshoot_N"] == 0.0
    assert m["force_rms_error_N"] is None
    assert m["peak_normal_force_N"] == 0.0


# --------------------------------------------------------------------------------------------------
# Force bound, settled force, release and landing (issue 8), on 1 ms traces
# --------------------------------------------------------------------------------------------------

FINE_DT = 1e-3
SEGMENT = ((2.0, 4.0, 10.0),)


def trace_log(
    fn: Any,
    end_s: float = 5.0,
    segments: tuple[tuple[float, float, float], ...] = SEGMENT,
    ramp_s: float = 0.0,
) -> Log:
    """A 1 ms log from 0 to ``end_s`` whose true normal force (along -y, the command direction,
    with a tangential x part that must not count) is ``fn(t)`` and whose command F_d follows
    ``segments`` and ``ramp_s``, as the simulator fills it in."""
    t = np.arange(round(end_s / FINE_DT) + 1) * FINE_DT
    n = t.size
    command = ForceCommand((0.0, -1.0, 0.0), segments, ramp_s)
    force = np.zeros((n, 3))
    force[:, 1] = -np.asarray(fn(t), dtype=float)
    force[:, 0] = 2.0
    features = np.tile(SD, (n, 1))
    return Log(
        scenario="synthetic",
        controller="hand",
        t_s=t,
        q=np.zeros((n, 2)),
        dq=np.zeros((n, 2)),
        tau_Nm=np.zeros((n, 2)),
        tau_cmd_Nm=np.zeros((n, 2)),
        force_world_N=force,
        force_measured_N=force + 5.0,  # the sensor's reading: not what the metrics use
        force_command_N=np.array([command.magnitude_N(x) for x in t]),
        force_direction_world=np.array([0.0, -1.0, 0.0]),
        position_world=np.zeros((n, 3)),
        desired_position_world=np.zeros((n, 3)),
        features_px=features,
        desired_features_px=features.copy(),
        reference_features_px=features.copy(),
        true_features_px=features.copy(),
        phase=np.where(t < 1.5, "approach", "interaction"),
        torque_limit_Nm=np.array([20.0, 10.0]),
        image_lower_px=LOWER.copy(),
        image_upper_px=UPPER.copy(),
        wall_time_s=1.0,
    )


def pressing(t: np.ndarray, tau_s: float = 0.05, high_N: float = 10.3) -> np.ndarray:
    """0 before 2 s, 10 N on [2, 3) s, ``high_N`` on [3, 4) s, then high_N exp(-(t - 4) / tau)."""
    return np.select(
        [t < 2.0, t < 3.0, t < 4.0], [0.0, 10.0, high_N], high_N * np.exp(-(t - 4.0) / tau_s)
    )


def test_settled_error_is_the_mean_over_the_last_second_of_the_segment() -> None:
    m = compute_metrics(trace_log(pressing), scenario_stub(SEGMENT))
    assert m["settled_force_error_N"] == pytest.approx(0.3)
    assert m["peak_force_above_command_N"] == pytest.approx(0.3)


@pytest.mark.parametrize(("window_s", "expected_N"), [(0.5, 0.3), (1.5, 0.2), (5.0, 0.15)])
def test_settle_window_from_the_scenario(window_s: float, expected_N: float) -> None:
    # [4 - w, 4) s: 0.3 N over its last second, 0 N before; a window longer than the segment
    # is the whole segment (half at 0 N, half at 0.3 N)
    m = compute_metrics(trace_log(pressing), scenario_stub(SEGMENT, settle_window_s=window_s))
    assert m["settled_force_error_N"] == pytest.approx(expected_N, abs=1e-9)


def test_settle_window_ends_its_lead_before_the_segment_end() -> None:
    """The unloading before a step down of F_d is the release, not the settled force."""

    def unloading(t: np.ndarray) -> np.ndarray:  # 10.1 N, then 0 N from 3.85 s (before 4 s)
        return np.select([t < 2.0, t < 3.85], [0.0, 10.1], 0.0)

    lead = compute_metrics(trace_log(unloading), scenario_stub(SEGMENT, settle_window_lead_s=0.2))
    assert lead["settled_force_error_N"] == pytest.approx(0.1)
    none = compute_metrics(trace_log(unloading), scenario_stub(SEGMENT))
    assert none["settled_force_error_N"] == pytest.approx(0.85 * 0.1 - 0.15 * 10.0)


def test_settled_error_is_the_largest_in_magnitude_with_its_sign() -> None:
    segments = ((1.0, 2.0, 4.0), (2.0, 3.0, 0.0), (3.0, 4.0, 10.0))  # a 0 N segment is skipped

    def fn(t: np.ndarray) -> np.ndarray:
        return np.select([t < 1.0, t < 2.0, t < 3.0, t < 4.0], [0.0, 4.2, 0.0, 9.5], 0.0)

    m = compute_metrics(trace_log(fn, segments=segments), scenario_stub(segments))
    assert m["settled_force_error_N"] == pytest.approx(-0.5)
    assert m["peak_force_above_command_N"] == pytest.approx(0.2)


def test_release_time_of_an_exponential_decay() -> None:
    # F = F0 exp(-(t - 4) / tau) falls under 0.1 N at tau ln(F0 / 0.1): the first 1 ms sample after
    for tau_s in (0.02, 0.05, 0.2):
        m = compute_metrics(trace_log(lambda t, s=tau_s: pressing(t, s)), scenario_stub(SEGMENT))
        expected = tau_s * math.log(10.3 / 0.1)
        assert expected <= m["release_time_s"] < expected + FINE_DT
    m = compute_metrics(trace_log(pressing), scenario_stub(SEGMENT, release_force_N=1.0))
    assert m["release_time_s"] == pytest.approx(0.05 * math.log(10.3), abs=FINE_DT)


def test_release_counts_from_the_last_excursion_above_the_threshold() -> None:
    def fn(t: np.ndarray) -> np.ndarray:
        out = pressing(t)
        out[(t >= 4.6) & (t < 4.7)] = 0.5  # a touch again after letting go
        return out

    m = compute_metrics(trace_log(fn), scenario_stub(SEGMENT))
    assert m["release_time_s"] == pytest.approx(0.7)
    # the decay from 10.3 N is the release; the touch after letting go is above F_d = 0
    assert m["peak_force_above_command_N"] == pytest.approx(0.5)


@pytest.mark.parametrize("residual_N", [0.5, 0.1])  # exactly the threshold is not under it
def test_never_releasing_is_none(residual_N: float) -> None:
    m = compute_metrics(
        trace_log(lambda t: np.where(t < 2.0, 0.0, np.where(t < 4.0, 10.0, residual_N))),
        scenario_stub(SEGMENT),
    )
    assert m["release_time_s"] is None
    # after the step down of F_d the force is the release's: it shows here, not in the bound
    assert m["peak_force_above_command_N"] == 0.0


def test_released_at_once_is_zero_and_the_release_ends_at_the_next_segment() -> None:
    segments = ((1.0, 2.0, 5.0), (3.0, 4.0, 5.0))
    log = trace_log(
        lambda t: np.select([t < 1, t < 2, t < 3, t < 4, t < 4.25], [0, 5, 0, 5, 1], 0.0),
        segments=segments,
    )
    m = compute_metrics(log, scenario_stub(segments))
    assert m["release_time_s"] == pytest.approx(0.25)  # end 2 s: 0 s; end 4 s: 0.25 s
    assert m["peak_force_above_command_N"] == 0.0
    # pressing again 50 ms before the next segment: the release after 2 s does not hold
    log = trace_log(
        lambda t: np.select([t < 1, t < 2, t < 2.95, t < 4, t < 4.25], [0, 5, 0, 5, 1], 0.0),
        segments=segments,
    )
    m = compute_metrics(log, scenario_stub(segments))
    assert m["release_time_s"] is None
    assert m["peak_force_above_command_N"] == pytest.approx(5.0)  # after letting go: counted


def test_touching_segments_release_only_where_the_command_returns_to_zero() -> None:
    segments = ((2.0, 3.0, 10.0), (3.0, 4.0, 5.0))

    def fn(t: np.ndarray) -> np.ndarray:
        return np.select(
            [t < 2.0, t < 3.05, t < 3.5, t < 4.0, t < 4.125], [0.0, 10.0, 5.0, 5.3, 3.0], 0.0
        )

    m = compute_metrics(trace_log(fn, segments=segments), scenario_stub(segments))
    assert m["release_time_s"] == pytest.approx(0.125)  # 3 s is a step to 5 N, not a release
    # segment 2 s: 0; segment 3 s: (5 N x 0.05 s + 0.3 N x 0.5 s) / 1 s
    assert m["settled_force_error_N"] == pytest.approx(0.4)
    # the steps down at 3 s (10 -> 5 N, 50 ms to follow) and 4 s are left out of the bound
    assert m["peak_force_above_command_N"] == pytest.approx(0.3)


def test_a_ramped_command_has_no_release_transient() -> None:
    # F_d rises over [2, 2.5] s and falls linearly to 0 over [3.5, 4] s; a force of 10 N on
    # [2.5, 4) s is above the falling ramp, most at its last sample, 3.999 s
    m = compute_metrics(
        trace_log(lambda t: np.where((t >= 2.5) & (t < 4.0), 10.0, 0.0), ramp_s=0.5),
        scenario_stub(SEGMENT, ramp_s=0.5),
    )
    assert m["peak_force_above_command_N"] == pytest.approx(10.0 - 10.0 * FINE_DT / 0.5)
    assert m["release_time_s"] == pytest.approx(0.0)


def test_a_bump_at_first_contact() -> None:
    def fn(t: np.ndarray) -> np.ndarray:
        bump = np.maximum(0.0, 0.8 - 8.0 * np.abs(t - 0.7))  # 0.8 N at 0.7 s, 0.2 s wide
        return bump + pressing(t, high_N=10.0)

    m = compute_metrics(trace_log(fn), scenario_stub(SEGMENT))
    assert m["first_contact_peak_force_N"] == pytest.approx(0.8)
    assert m["peak_force_above_command_N"] == pytest.approx(0.8)  # F_d = 0 at the landing
    assert m["force_overshoot_N"] == pytest.approx(0.0)  # inside the segment only: none
    assert m["settled_force_error_N"] == pytest.approx(0.0)
    quiet = compute_metrics(trace_log(pressing), scenario_stub(SEGMENT))
    assert quiet["first_contact_peak_force_N"] == 0.0


def test_a_run_that_stops_inside_the_segment_has_no_settled_error_nor_release() -> None:
    m = compute_metrics(trace_log(pressing, end_s=3.5), scenario_stub(SEGMENT))
    assert m["settled_force_error_N"] is None  # the segment did not end: not settled
    assert m["release_time_s"] is None
    assert m["peak_force_above_command_N"] == pytest.approx(0.3)
    # a run that ends with the segment settles it, and measures no release
    m = compute_metrics(trace_log(pressing, end_s=4.0), scenario_stub(SEGMENT))
    assert m["settled_force_error_N"] == pytest.approx(0.3)
    assert m["release_time_s"] is None
    # one sample past the end is a release window of one sample
    m = compute_metrics(
        trace_log(lambda t: np.where(t < 4.0, 10.0, 0.0), end_s=4.001), scenario_stub(SEGMENT)
    )
    assert m["release_time_s"] == pytest.approx(0.0)


def test_no_force_segment() -> None:
    def fn(t: np.ndarray) -> np.ndarray:
        return np.where((t > 1.0) & (t < 1.5), 2.0, 0.0)

    m = compute_metrics(trace_log(fn, segments=()), scenario_stub(()))
    assert m["settled_force_error_N"] is None
    assert m["release_time_s"] is None
    assert m["first_contact_peak_force_N"] == pytest.approx(2.0)  # the whole run is a landing
    assert m["peak_force_above_command_N"] == pytest.approx(2.0)


# --------------------------------------------------------------------------------------------------
# Torque, image bounds, errors after the approach, timing
# --------------------------------------------------------------------------------------------------


def test_torque_limit_violation() -> None:
    tau_cmd = np.zeros((N, 2))
    tau_cmd[5] = (-25.0, 3.0)  # joint 0: 5 N m over its 20 N m limit
    tau_cmd[9] = (1.0, 13.0)  # joint 1: 3 N m over its 10 N m limit
    m = compute_metrics(make_log(tau_cmd_Nm=tau_cmd), scenario_stub())
    assert m["torque_limit_violation_Nm"] == pytest.approx(5.0)
    assert m["max_commanded_torque_Nm"] == pytest.approx(25.0)


def test_torque_within_limits_is_no_violation() -> None:
    tau_cmd = np.zeros((N, 2))
    tau_cmd[5] = (-20.0, 9.0)
    m = compute_metrics(make_log(tau_cmd_Nm=tau_cmd), scenario_stub())
    assert m["torque_limit_violation_Nm"] == 0.0
    assert m["max_commanded_torque_Nm"] == pytest.approx(20.0)


def test_no_torque_limits_no_violation() -> None:
    tau_cmd = np.full((N, 2), 1e4)
    log = make_log(tau_cmd_Nm=tau_cmd, torque_limit_Nm=np.array([math.inf, math.inf]))
    assert compute_metrics(log, scenario_stub())["torque_limit_violation_Nm"] == 0.0


def test_one_unlimited_joint_keeps_the_others_checked() -> None:
    tau_cmd = np.zeros((N, 2))
    tau_cmd[5] = (100.0, 15.0)
    log = make_log(tau_cmd_Nm=tau_cmd, torque_limit_Nm=np.array([math.inf, 10.0]))
    assert compute_metrics(log, scenario_stub())["torque_limit_violation_Nm"] == pytest.approx(5.0)


def test_image_bound_violation() -> None:
    true = np.tile(SD, (N, 1))
    true[3, 0] = -7.0  # 7 px left of u = 0
    true[8, 3] = 723.0  # 3 px below v = 720
    noisy = true.copy()
    noisy[10, 1] = -100.0  # noise only: not a violation of the plant's features
    m = compute_metrics(make_log(true_features_px=true, features_px=noisy), scenario_stub())
    assert m["image_bound_violation_px"] == pytest.approx(7.0)


def test_image_inside_bounds_is_no_violation() -> None:
    true = np.tile(SD, (N, 1))
    true[3] = (0.0, 0.0, 1280.0, 720.0)  # on the bounds
    m = compute_metrics(make_log(true_features_px=true), scenario_stub())
    assert m["image_bound_violation_px"] == 0.0


def test_errors_after_the_approach_phase() -> None:
    true = np.tile(SD, (N, 1))
    true[~APPROACH] += (1.0, -1.0, 2.0, 0.0)
    true[APPROACH] += 100.0  # not counted
    pos = np.zeros((N, 3))
    pos[~APPROACH] = (0.003, 0.004, 0.0)  # 5 mm
    pos[APPROACH, 0] = np.arange(APPROACH.sum()) * 0.01  # 11 steps of 1 cm
    m = compute_metrics(make_log(true_features_px=true, position_world=pos), scenario_stub())
    assert m["image_rms_error_px"] == pytest.approx(math.sqrt(1.5))
    assert m["position_rms_error_mm"] == pytest.approx(5.0)
    assert m["approach_path_length_m"] == pytest.approx(0.11)


def test_timing_and_solver_statistics() -> None:
    events = [
        {"t_s": 1.0, "kind": "mpc"},
        {"t_s": 2.0, "kind": "mpc"},
        {"t_s": 2.5, "kind": "fault", "fault": "camera_frame_dropped"},  # not a slack event
    ]
    log = make_log(solve_ms=[1.0, 2.0, 3.0, 4.0, 100.0], events=events)
    m = compute_metrics(log, scenario_stub())
    assert m["realtime_factor"] == pytest.approx(5.0 / 2.0)
    assert m["mpc_solve_ms"] == {
        "median": 3.0,
        "p95": pytest.approx(float(np.percentile([1, 2, 3, 4, 100], 95))),
        "max": 100.0,
        "count": 5,
    }
    assert m["slack_events"] == 2
    assert compute_metrics(make_log(), scenario_stub())["mpc_solve_ms"] is None
    assert compute_metrics(make_log(wall_time_s=0.0), scenario_stub())["realtime_factor"] is None


def test_metrics_are_json_and_documented() -> None:
    m = compute_metrics(force_log([12.0]), scenario_stub())
    text = json.dumps(m, allow_nan=False)  # no NaN/Infinity in metrics.json
    assert json.loads(text) == m
    assert (m["scenario"], m["controller"]) == ("synthetic", "hand")
    documented = set(METRIC_DESCRIPTIONS)
    assert documented <= set(m)
    assert set(m) - documented <= {
        "scenario",
        "controller",
        "convergence_tolerance_px",
        "slack_events",
    }


# --------------------------------------------------------------------------------------------------
# Joint limits, the controlled stop and the fault events
# --------------------------------------------------------------------------------------------------


def test_joint_limit_violations_are_the_largest_excess() -> None:
    q = np.zeros((N, 2))
    q[5, 0] = 3.25  # 0.25 rad above the upper limit
    q[9, 0] = -3.5  # 0.5 rad below the lower limit: the largest
    q[12, 1] = 1.0e3  # joint 1 has no limit
    dq = np.zeros((N, 2))
    dq[7, 0] = -2.75  # 0.75 rad/s beyond the limit
    dq[8, 1] = 50.0  # unlimited
    m = compute_metrics(make_log(q=q, dq=dq), scenario_stub())
    assert m["joint_position_limit_violation_rad"] == pytest.approx(0.5)
    assert m["joint_velocity_limit_violation_rad_s"] == pytest.approx(0.75)


def test_no_joint_limit_violation_is_zero() -> None:
    q = np.full((N, 2), 2.999)
    dq = np.full((N, 2), -1.999)
    m = compute_metrics(make_log(q=q, dq=dq), scenario_stub())
    assert m["joint_position_limit_violation_rad"] == 0.0
    assert m["joint_velocity_limit_violation_rad_s"] == 0.0


def test_controlled_stop_and_fault_events() -> None:
    quiet = compute_metrics(make_log(), scenario_stub())
    assert quiet["controlled_stop"] is None
    assert quiet["fault_events"] == {}
    events = [
        {"t_s": 0.5, "kind": "fault", "fault": "camera_frame_dropped"},
        {"t_s": 0.75, "kind": "fault", "fault": "camera_frame_dropped"},
        {"t_s": 1.0, "kind": "fault", "fault": "feature_lost", "point": 0},
        {"t_s": 1.0, "kind": "controlled_stop", "reason": "feature point(s) [0] lost"},
        {"t_s": 1.25, "kind": "fault", "fault": "feature_regained", "point": 0},
    ]
    m = compute_metrics(make_log(events=events), scenario_stub())
    assert m["controlled_stop"] == {"time_s": 1.0, "reason": "feature point(s) [0] lost"}
    assert m["fault_events"] == {
        "camera_frame_dropped": 2,
        "feature_lost": 1,
        "feature_regained": 1,
    }
    assert m["slack_events"] == 0
    assert json.loads(json.dumps(m, allow_nan=False)) == m
