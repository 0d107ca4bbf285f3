"""Depth rows and the clamped evaluation of predicted depths (docs/mpc.md, "Depth rows"), on the
shipped eye-in-hand Panda (scenarios/panda_eye_in_hand.yaml), where the depths vary with q."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vampc.controllers.mpc.constraints import DepthLimits, depths_vary
from vampc.controllers.mpc.prediction import Predictor
from vampc.controllers.mpc.problem import MPCProgramme, MPCStage
from vampc.errors import CameraError, ConfigError
from vampc.scenario.load import Scenario, load_scenario
from vampc.sim.loop import simulate
from vampc.sweep.spec import set_key

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "panda_eye_in_hand.yaml"
N_P, N_C = 6, 5


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(SCENARIO)


def predictor(scenario: Scenario, q0: np.ndarray, **programme: float) -> tuple[Predictor, MPCStage]:
    prog = MPCProgramme(horizon_steps=N_P, control_horizon_steps=N_C, **programme)
    pred = Predictor(scenario.robot, scenario.point_features, scenario.environment, prog)
    n = scenario.robot.n
    stage = MPCStage(
        0.0,
        q0,
        np.zeros(n),
        np.zeros(scenario.point_features.dim),  # s0: not read by the rows tested here
        np.zeros(3),
        np.array([0.0, 0.0, -1.0]),
        np.zeros((N_P, scenario.point_features.dim)),
        np.full(N_P, 0.5),
    )
    pred.set_stage(stage)
    return pred, stage


def depths_at(pred: Predictor, u: np.ndarray) -> np.ndarray:
    return pred.linearise(u, pred.allocate()).depth_m


def test_depth_jacobian_matches_finite_differences(scenario: Scenario) -> None:
    assert depths_vary(scenario.point_features)  # the stack has the depth rows
    pred, stage = predictor(scenario, scenario.initial_q)
    k = scenario.point_features.n_points
    u = np.random.default_rng(3).uniform(-2.0, 2.0, pred.n_u)
    lin = pred.linearise(u, pred.allocate())
    # The true depths: Z of each world point in the camera frame at each predicted state.
    for i in (0, 3, N_P):
        np.testing.assert_allclose(
            lin.depth_m[i], scenario.point_features.depths(lin.q[i]), rtol=1e-12
        )
    rows = DepthLimits(0.01, 10.0, k, N_P, pred.n_u).linearise(lin, stage)  # all active
    np.testing.assert_array_equal(rows.value, lin.depth_m[1:].reshape(-1))
    h = 1e-6
    fd = np.empty_like(rows.jacobian)
    for j in range(pred.n_u):
        e = np.zeros(pred.n_u)
        e[j] = h
        fd[:, j] = (depths_at(pred, u + e)[1:] - depths_at(pred, u - e)[1:]).reshape(-1) / (2 * h)
    assert np.abs(fd).max() > 1e-4  # the depths do depend on U here
    np.testing.assert_allclose(rows.jacobian, fd, rtol=1e-5, atol=1e-10)


def test_predicted_states_behind_the_camera_are_clamped_not_refused(scenario: Scenario) -> None:
    pred, stage = predictor(scenario, scenario.initial_q)
    # Joint 2 (shoulder) raising the wrist hard: the later predicted states see the points from
    # behind (measured below), which the features without min_depth_m refuse.
    u = np.zeros(pred.n_u)
    u[1::6] = 40.0
    lin = pred.linearise(u, pred.allocate())
    assert lin.depth_m[-1].min() < 0.0 < lin.depth_m[0].min()
    assert lin.depth_clamped
    assert np.all(np.isfinite(lin.s)) and np.all(np.isfinite(lin.ds_du))
    with pytest.raises(CameraError, match="behind the camera"):
        scenario.point_features.features(lin.q[-1])
    # The clamped pixels are Eq. 2 at Z = Z_min for the points below it.
    z_min = pred.min_depth_m
    pts = scenario.point_features
    values = pts.evaluate(None, pred._m_states, min_depth_m=z_min)  # the last linearisation's
    assert values.depth_clamped
    camera = pts.camera
    t_wc = camera.transform_camera_to_world(lin.q[-1], scenario.robot)
    p_c = (pts.points - t_wc[:3, 3]) @ t_wc[:3, :3]
    z = np.maximum(p_c[:, 2], z_min)
    u_px = camera.intrinsics.fx_px * p_c[:, 0] / z + camera.intrinsics.cx_px
    np.testing.assert_allclose(values.pixels_px[-1][0::2], u_px, rtol=1e-12)
    # The depth rows see the true (negative) depth and ask for Z_min.
    rows = DepthLimits(z_min, 0.05, pts.n_points, N_P, pred.n_u).linearise(lin, stage)
    last = rows.violation()[-pts.n_points :]
    np.testing.assert_allclose(last, np.maximum(z_min - lin.depth_m[-1], 0.0))


def test_measured_state_behind_the_camera_is_still_an_error(scenario: Scenario) -> None:
    q = np.array(scenario.initial_q)
    q[1] += 2.2  # the camera turned away from the table
    assert scenario.point_features.depths(q).min() <= 0.0
    pred, _stage = predictor(scenario, q)
    with pytest.raises(CameraError, match="behind the camera"):
        pred.linearise(np.zeros(pred.n_u), pred.allocate())


def test_depth_parameters_are_checked() -> None:
    with pytest.raises(ConfigError, match="must exceed min_depth_m") as info:
        MPCProgramme(min_depth_m=0.05, depth_activation_m=0.05)
    assert info.value.key == "depth_activation_m"


def test_panda_at_n20_with_a_step_budget_runs_two_seconds() -> None:
    """Issue 10: N = 20 with a 5 ms budget raised CameraError at t = 1.48 s (a predicted state)."""
    import yaml

    from vampc.scenario.load import scenario_from_config
    from vampc.scenario.schema import parse_scenario_dict

    data = yaml.safe_load(SCENARIO.read_text())
    set_key(data, "controller.params.proposed.horizon_steps", 20)
    set_key(data, "controller.params.proposed.control_horizon_steps", 19)
    set_key(data, "controller.params.proposed.sqp", {"mode": "rti", "deadline_ms": 5})
    cfg = parse_scenario_dict(data, file=SCENARIO)
    log = simulate(scenario_from_config(cfg, SCENARIO), duration_s=2.0)
    assert log.status == "completed"
    assert log.t_s[-1] == pytest.approx(2.0)


@pytest.mark.slow
def test_a_warm_start_behind_the_camera_is_linearised_and_improved(scenario: Scenario) -> None:
    """The issue 10 failure, deterministic: a guess within the acceleration box whose later
    predicted states see the points from behind (N = 10, joint 2 at a_max). Before the depth
    rows, linearising it raised CameraError; now each RTI step returns a finite plan, with the
    depth rows active, whose predicted depths (true model) are larger than the guess's."""
    from vampc.controllers.mpc.sqp import SQPSolver
    from vampc.sim.loop import controller_context

    n_p, n_c = 10, 9
    ctx = controller_context(scenario)
    prog = MPCProgramme(horizon_steps=n_p, control_horizon_steps=n_c)
    solver = SQPSolver(ctx, prog, mode="rti")
    assert "depth" in solver.families
    q0 = scenario.initial_q
    stage = MPCStage(
        0.0,
        q0,
        np.zeros(scenario.robot.n),
        scenario.point_features.features(q0),
        np.zeros(3),
        np.array([0.0, 0.0, -1.0]),
        np.tile(ctx.desired_features_at(0.0), (n_p, 1)),
        np.full(n_p, 0.5),
    )
    guess = np.zeros((n_c, scenario.robot.n))
    guess[:, 1] = ctx.acceleration_limit_rad_s2[1]
    pts = scenario.point_features
    solver.predictor.set_stage(stage)
    before = solver.predictor.linearise(guess.reshape(-1), solver.predictor.allocate()).depth_m
    assert before.min() < -0.5
    smallest = []
    for _ in range(4):
        solution = solver.solve(stage, guess)
        assert np.all(np.isfinite(solution.u))
        assert solution.active_slacks["depth"] > 0.0
        smallest.append(min(pts.depths(q).min() for q in solution.q_pred))
        guess = solution.u
    assert np.all(np.diff(smallest[1:]) > 0.01)
