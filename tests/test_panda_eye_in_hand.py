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


# -- all 7 joints: the posture term (scenarios/panda_7dof_eye_in_hand.yaml) -------------------

SCENARIO_7 = SCENARIO.with_name("panda_7dof_eye_in_hand.yaml")


def _excursion_rad(log: Log) -> float:
    """The largest distance of any joint from its start, rad."""
    return float(np.abs(log.q - log.q[0]).max())


def test_seven_joints_with_the_posture_term_press_and_keep_the_bounds() -> None:
    """The camera pose pins 6 of the 7 joints; the posture term holds the seventh: the pass
    converges, presses within delta_f, settles at F_d and releases, every joint within 0.8 rad
    of its start (without the term the self-motion drifts and the pass misses: the slow test
    below)."""
    scenario = load_scenario(SCENARIO_7)
    assert scenario.robot.n == 7
    log = simulate(scenario)
    metrics = compute_metrics(log, scenario)
    assert log.status == "completed"
    assert not [e for e in log.events if e["kind"] == "controlled_stop"]
    assert metrics["convergence_time_s"] is not None and metrics["convergence_time_s"] < 1.5
    assert metrics["torque_limit_violation_Nm"] == 0.0
    assert metrics["image_bound_violation_px"] == 0.0
    assert metrics["force_overshoot_N"] <= DELTA_F_N + OVERSHOOT_TOL_N
    assert abs(metrics["settled_force_error_N"]) < 0.2
    assert metrics["release_time_s"] is not None and metrics["release_time_s"] < 0.3
    assert _excursion_rad(log) < 0.8


@pytest.mark.slow
def test_seven_joints_without_the_posture_term_drift_and_miss_the_force() -> None:
    """The motivation of the posture term: with q_posture 0 the self-motion drifts further than
    with the term over the same time and the pass misses its force targets. How it misses them
    follows the drift's details, which the QP's rounding moves: until the selective elastic QP
    joint 1 reached its limit and the safety supervisor stopped the run at 2.99 s; with it the
    run completed with 1.85 rad of travel, 1.22 N of overshoot and +0.34 N settled; with the row
    screening (on for its 214 rows) the drift leaves hard rows that cannot be met, and an
    elastic QP runs for minutes to a non-finite solution at 2.00 s: the run fails, its log kept,
    0.96 rad against the term's 0.60 rad by then (docs/reproduction.md). About 3 minutes."""
    from vampc.sim.log import SimulationFailed
    from vampc.sim.loop import build_controller

    scenario = load_scenario(SCENARIO_7)
    try:
        log = simulate(scenario, build_controller(scenario, params={"q_posture": 0.0}))
    except SimulationFailed as e:
        log = e.log
    held = simulate(scenario, build_controller(scenario))  # q_posture 1000, 5 s
    same_time = held.t_s <= log.t_s[-1] + 1e-9
    held_travel = float(np.abs(held.q[same_time] - held.q[0]).max())
    assert _excursion_rad(log) > 1.1 * held_travel
    if log.status == "failed":
        assert log.t_s[-1] < 4.0  # before the pass is done: its force targets missed
        return
    metrics = compute_metrics(log, scenario)
    stopped = any(e["kind"] == "controlled_stop" for e in log.events)
    missed = (
        metrics["force_overshoot_N"] > DELTA_F_N + OVERSHOOT_TOL_N
        or abs(metrics["settled_force_error_N"]) > 0.2
    )
    assert stopped or missed


def _hard_stage_runs_at_n20(qp_variables: str) -> tuple[Any, Any, list[int]]:
    """1.5 s of the 7-joint Panda at N = 20 (N_c = 19) with ``sqp.qp_variables``: the log, the
    SQP solver and the hard-stage ProxSuite runs of each MPC step."""
    from vampc.controllers.mpc.sqp import SQPSolver
    from vampc.sim.loop import build_controller

    scenario = load_scenario(SCENARIO_7)
    sqp = {**scenario.controller_params("proposed").get("sqp", {}), "qp_variables": qp_variables}
    controller = build_controller(
        scenario, params={"horizon_steps": 20, "control_horizon_steps": 19, "sqp": sqp}
    )
    solver = controller.solver
    assert isinstance(solver, SQPSolver)
    runs: list[int] = []

    def count(step: Any) -> None:
        runs.append(solver.qp.hard_stage.n_solves - sum(runs))

    controller.on_step = count
    log = simulate(scenario, controller, duration_s=1.5)
    return log, solver, runs


def test_seven_joints_at_n20_continue_the_hard_stage_instead_of_the_elastic_qp() -> None:
    """At N = 20 the 7-joint Panda's hard QPs at the end of the approach have no active row
    (every multiplier 0) and converge slowly on the dual side: up to 7 runs of 50 iterations.
    They run on while each run reduces the residuals, never the elastic QP (830 variables, 8 s
    a step before: 1 s of closed loop took 59 s). From 1.2 s on some are still out of
    iterations after 10 runs, or stall, with every row met: they are returned as they are, not
    handed to the elastic QP (6-15 s each, the first at 1.36 s). These are the QPs in U
    (``qp_variables: acceleration``; at N_c = 19 the default solves in the velocity changes,
    whose QPs need no continuation: the next test)."""
    log, solver, runs = _hard_stage_runs_at_n20("acceleration")
    assert log.status == "completed"
    assert solver.qp.variables is None and solver.qp.elastic_solver.n_solves == 0
    assert max(runs) >= 3  # the capped run and at least two continuations


def test_seven_joints_at_n20_solve_in_the_velocity_changes_without_continuations() -> None:
    """The default at N_c = 19 (``qp_variables: auto``) solves the QPs in the velocity changes
    (docs/mpc.md, "QP variables"): the same 1.5 s needs neither the elastic QP nor a hard stage
    run again (each of the QPs in U above ran up to 10 times)."""
    log, solver, runs = _hard_stage_runs_at_n20("auto")
    assert log.status == "completed"
    assert solver.qp.variables is not None and solver.qp.elastic_solver.n_solves == 0
    assert solver.qp.hard_stage is solver.qp.screening  # 837 rows: screened
    assert min(runs) >= 1 and max(runs) <= 2
