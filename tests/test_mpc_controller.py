"""The `proposed` / `classical` MPC controllers and the torque generator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from paper_case import DIRECTION, Q_START, paper_context

import vampc.controllers.mpc.controller as mpc_controller
from vampc.controllers.base import CONTROLLERS, ControllerContext, Observation, make_controller
from vampc.controllers.mpc.controller import ClassicalMPC, MPCControllerParams, ProposedMPC
from vampc.controllers.torque_generator import TorqueGenerator
from vampc.errors import ConfigError, ControllerError
from vampc.model.robot import RobotModel

Q_P1_NEAR = np.array([0.74, -1.08])  # tip about 1 cm in front of the wall, near P1
SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "two_link_paper.yaml"


@pytest.fixture(scope="module")
def context(two_link: RobotModel) -> ControllerContext:
    return paper_context(two_link)


def observe(ctx: ControllerContext, t: float, q, dq, force=(0.0, 0.0, 0.0), new_frame=True):
    return Observation(
        t_s=t,
        q=np.asarray(q, dtype=float),
        dq=np.asarray(dq, dtype=float),
        features_px=ctx.features.features(q),
        camera_time_s=t,
        new_camera_frame=new_frame,
        force_world_N=np.asarray(force, dtype=float),
        desired_features_px=ctx.desired_features_at(t),
        desired_position_world=np.array([1.5, 0.4, 0.0]),
        force_command_N=ctx.force_command.magnitude_N(t),
        force_direction_world=DIRECTION,
        phase="approach",
    )


def test_registered_and_built_by_name(context: ControllerContext) -> None:
    assert CONTROLLERS["proposed"] is ProposedMPC and CONTROLLERS["classical"] is ClassicalMPC
    ctrl = make_controller("proposed", context, {"horizon_steps": 6, "mode": "rti"})
    assert isinstance(ctrl, ProposedMPC) and ctrl.solver.mode == "rti"
    assert ctrl.rate_Hz == context.plant_rate_Hz and ctrl.mpc_period_s == pytest.approx(0.02)
    classical = make_controller("classical", context)
    assert "torque" not in classical.solver.families
    assert "force" not in classical.solver.families
    assert {"torque", "force"} <= set(ctrl.solver.families)
    assert mpc_controller.SOLVERS == ("proxsuite", "ipopt")


@pytest.mark.parametrize(
    ("values", "key", "match"),
    [
        ({"horizon_steps": 0}, "horizon_steps", "integer >= 1"),
        ({"control_horizon_steps": 7}, "control_horizon_steps", "must not exceed"),
        ({"rate_Hz": -1.0}, "rate_Hz", "finite and > 0"),
        ({"q_u": float("nan")}, "q_u", "finite and >= 0"),
        ({"solver": "osqp"}, "solver", "unknown solver"),
        ({"mode": "fast"}, "mode", "'sqp' or 'rti'"),
        ({"solver": "ipopt", "mode": "rti"}, "mode", "ProxSuite SQP mode"),
        ({"admittance_kp": -1.0}, "admittance_kp", ">= 0"),
        ({"force_substeps": 0}, "force_substeps", "integer >= 1"),
        ({"force_substeps": 2.0}, "force_substeps", "integer >= 1"),
    ],
)
def test_params_are_validated(values, key, match) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        MPCControllerParams(**values)
    assert info.value.key == key


def test_unknown_param_is_refused(context: ControllerContext) -> None:
    with pytest.raises(ConfigError, match="unknown parameter"):
        make_controller("proposed", context, {"horizon": 6})


def test_step_solves_at_the_mpc_rate_and_runs_the_torque_generator(
    context: ControllerContext,
) -> None:
    ctrl = ProposedMPC(context, MPCControllerParams(mode="sqp"))
    gen = TorqueGenerator(context.robot, context.torque_limit_Nm)
    out0 = ctrl.step(observe(context, 0.0, Q_START, np.zeros(2)))
    assert out0.solve_ms is not None and out0.info["mpc_solved"]
    plan = ctrl.solution
    assert plan is not None and plan.status == "converged"
    np.testing.assert_allclose(
        out0.torque_Nm, gen.torque(Q_START, np.zeros(2), plan.u[0]).torque_Nm
    )
    # No force: the admittance offset is zero, s_r = s_d.
    np.testing.assert_allclose(out0.reference_features_px, context.desired_features_at(0.0))
    # 1 ms later: no new solve, the same planned acceleration with the new measured state.
    q1, dq1 = Q_START + 1e-4, np.array([0.01, -0.02])
    out1 = ctrl.step(observe(context, 0.001, q1, dq1, new_frame=False))
    assert out1.solve_ms is None and not out1.info["mpc_solved"]
    assert ctrl.solution is plan
    np.testing.assert_allclose(out1.torque_Nm, gen.torque(q1, dq1, plan.u[0]).torque_Nm)
    # Next MPC time (20 ms): a new solve, warm-started.
    out2 = ctrl.step(observe(context, 0.02, q1, dq1))
    assert out2.solve_ms is not None and ctrl.solution is not plan
    assert abs(out2.torque_Nm[0]) <= 20.0 + 1e-6
    ctrl.reset()
    assert ctrl.solution is None


def test_force_bounds_at_the_substeps_follow_the_command(context: ControllerContext) -> None:
    """Sub-steps at the MPC times (20 ms) in the first interval, midpoints later (S = 2)."""
    ctrl = ProposedMPC(context)
    assert ctrl.programme.force_first_interval_times_s == pytest.approx((0.02, 0.04, 0.06, 0.08))
    np.testing.assert_allclose(
        ctrl.solver.predictor.substeps.time_s,
        [0.02, 0.04, 0.06, 0.08, 0.15, 0.25, 0.35, 0.45, 0.55],
    )
    stages = []
    solve = ctrl.solver.solve

    def recording_solve(stage, guess=None):
        stages.append(stage)
        return solve(stage, guess)

    ctrl.solver.solve = recording_solve
    q, dq = Q_P1_NEAR, np.zeros(2)
    ctrl.step(observe(context, 1.95, q, dq))  # the 10 N command starts at 2.0 s
    stage = stages[-1]
    np.testing.assert_allclose(stage.force_upper_N, 10.5)  # t + 0.1 .. t + 0.6 s
    # F*(t + tau_k) + delta_f: 1.97 s and 1.99 s still before the command.
    np.testing.assert_allclose(stage.force_upper_substeps_N, [0.5, 0.5] + [10.5] * 7)
    assert ctrl.solution.force_substep_pred.shape == (9,)
    classical = ClassicalMPC(context)
    assert classical.solver.predictor.n_substeps == 0  # no family F, no sub-steps


def test_torque_generator_is_eq_24_solved_for_t(two_link: RobotModel) -> None:
    gen = TorqueGenerator(two_link, np.full(2, 20.0))
    q, dq, u = np.array([0.7, -1.0]), np.array([0.3, -0.2]), np.array([1.0, -2.0])
    f = np.array([10.0, 1.0, 0.0])
    cmd = gen.torque(q, dq, u, f)
    np.testing.assert_allclose(cmd.torque_Nm, two_link.inverse_dynamics(q, dq, u, f_ee=f))
    assert not cmd.saturates and cmd.max_excess_Nm < 0.0
    big = gen.torque(q, dq, np.array([20.0, 0.0]))
    assert big.saturates and np.max(np.abs(big.torque_Nm)) > 20.0  # raw, not clipped
    with pytest.raises(ControllerError, match="acceleration_rad_s2 must have shape"):
        gen.torque(q, dq, np.zeros(3))
    with pytest.raises(ControllerError, match="force_world_N must be a finite 3-vector"):
        gen.torque(q, dq, u, np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ControllerError, match="torque_limit_Nm must have shape"):
        TorqueGenerator(two_link, np.full(3, 20.0))


@pytest.mark.skipif(not SCENARIO.is_file(), reason="scenario not available")
def test_short_closed_loop_on_the_paper_scenario() -> None:
    from vampc.scenario.load import load_scenario
    from vampc.sim.loop import build_controller, simulate

    scenario = load_scenario(SCENARIO)
    for name in ("proposed", "classical"):
        log = simulate(scenario, build_controller(scenario, name), duration_s=0.3)
        assert len(log.solve_ms) == 16  # 50 Hz over 0.3 s, t = 0 included
        err = np.linalg.norm(log.true_features_px - log.desired_features_px, axis=1)
        assert err[-1] < 0.7 * err[0]  # converging
        if name == "proposed":
            assert np.max(np.abs(log.tau_cmd_Nm)) <= 20.0 + 0.5  # between MPC updates: drift
