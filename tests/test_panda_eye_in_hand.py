"""Closed loop of the shipped eye-in-hand Panda scenario (scenarios/panda_eye_in_hand.yaml):
a wrist camera servoing on four table points, then a 10 N polishing pass on the MuJoCo plant
with friction (mu = 0.3), under ``proposed``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vampc.analysis.metrics import compute_metrics
from vampc.scenario.load import Scenario, load_scenario
from vampc.sim.log import Log
from vampc.sim.loop import simulate

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "panda_eye_in_hand.yaml"
FORCE_N = 10.0  # the scenario's commanded normal force
DELTA_F_N = 0.5  # its force_tolerance_N
OVERSHOOT_TOL_N = 0.01  # the grid-point force rows let the peak exceed delta_f by a few mN


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(SCENARIO)


@pytest.fixture(scope="module")
def full_run(scenario: Scenario) -> tuple[Log, dict[str, Any]]:
    log = simulate(scenario)
    return log, compute_metrics(log, scenario)


def test_scenario_geometry(scenario: Scenario) -> None:
    """Eye-in-hand on the MuJoCo plant with friction; the tool starts 15 cm above the table."""
    assert scenario.camera.is_eye_in_hand and scenario.point_features.in_world
    assert scenario.config.simulation.engine == "mujoco"
    assert scenario.config.environment.planes[0].friction == pytest.approx(0.3)
    assert scenario.robot.n == 6  # panda_joint3 and the fingers locked
    q0 = np.asarray(scenario.config.initial_state.q_rad)
    assert scenario.robot.ee_position(q0)[2] == pytest.approx(0.25, abs=1e-3)


def test_first_second_converges_without_violations(scenario: Scenario) -> None:
    log = simulate(scenario, duration_s=1.0)
    assert log.status == "completed"
    error_px = np.abs(log.true_features_px - log.desired_features_px).max(axis=1)
    assert error_px[0] > 30.0  # the start is off the target
    assert error_px[-1] < 0.2 * error_px[0]
    metrics = compute_metrics(log, scenario)
    assert metrics["torque_limit_violation_Nm"] == 0.0
    assert metrics["image_bound_violation_px"] == 0.0


def test_full_run_converges_presses_and_keeps_the_bounds(
    full_run: tuple[Log, dict[str, Any]],
) -> None:
    log, metrics = full_run
    assert log.status == "completed"
    assert metrics["convergence_time_s"] is not None
    assert metrics["convergence_time_s"] < 1.5  # within the approach phase
    assert metrics["torque_limit_violation_Nm"] == 0.0
    assert metrics["image_bound_violation_px"] == 0.0
    assert metrics["force_overshoot_N"] <= DELTA_F_N + OVERSHOOT_TOL_N
    assert metrics["peak_normal_force_N"] == pytest.approx(FORCE_N, abs=DELTA_F_N + 0.01)
    # after the force rise (the reference enters the table at 5 mm/s: 10 N ~0.7 s after the
    # command) and before the release ramp
    pressing = (log.t_s > 2.8) & (log.t_s < 3.7)
    assert np.abs(log.normal_force_N[pressing] - FORCE_N).max() < 1.0
    # it slid along the line while pressing (the polishing pass)
    y_m = log.position_world[:, 1]
    assert y_m[pressing][-1] - y_m[pressing][0] > 0.01
