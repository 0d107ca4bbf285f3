"""The `proposed` / `classical` MPC controllers and the torque generator."""

from __future__ import annotations

import math
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest
from paper_case import DIRECTION, Q_START, paper_context

import vampc.controllers.mpc.controller as mpc_controller
from vampc.controllers.admittance import AdmittanceParams
from vampc.controllers.base import (
    CONTROLLERS,
    ControllerContext,
    Observation,
    make_controller,
    parse_params,
)
from vampc.controllers.disturbance_observer import DisturbanceObserver, DisturbanceObserverParams
from vampc.controllers.mpc.controller import (
    ClassicalMPC,
    MPCControllerParams,
    MPCStep,
    ProposedMPC,
)
from vampc.controllers.mpc.problem import MPCProgramme, MPCProgrammeParams, SQPSettings
from vampc.controllers.torque_generator import TorqueGenerator
from vampc.errors import ConfigError, ControllerError
from vampc.model.robot import RobotModel
from vampc.scenario.load import load_scenario
from vampc.sim.loop import controller_context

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
    ctrl = make_controller("proposed", context, {"horizon_steps": 6, "sqp": {"mode": "sqp"}})
    assert isinstance(ctrl, ProposedMPC) and ctrl.solver.mode == "sqp"
    assert ctrl.rate_Hz == context.plant_rate_Hz and ctrl.mpc_period_s == pytest.approx(0.02)
    classical = make_controller("classical", context)
    assert classical.solver.mode == "rti"  # the default
    assert "torque" not in classical.solver.families
    assert "force" not in classical.solver.families
    assert {"torque", "force"} <= set(ctrl.solver.families)
    assert mpc_controller.SOLVERS == ("proxsuite", "ipopt")


def test_parameters_nest_and_build_the_programme(context: ControllerContext) -> None:
    """Programme keys at the top level, the admittance and the SQP nested (mapping or object)."""
    values = {
        "horizon_steps": 5,
        "control_horizon_steps": 4,
        "force_tolerance_N": 0.25,
        "rate_Hz": 25,
        "admittance": {"kp": 1e-3, "stiffness_N_per_m": 100.0},
        "force_reference": None,  # the paper's generator, which reads the admittance gains
        "sqp": {"mode": "sqp", "max_iterations": 4, "step_tolerance_rad_s2": 1e-4},
    }
    params = parse_params(MPCControllerParams, values, where="controller.params.proposed")
    assert params.admittance == AdmittanceParams(kp=1e-3, stiffness_N_per_m=100.0)
    assert params.sqp == SQPSettings(mode="sqp", max_iterations=4, step_tolerance_rad_s2=1e-4)
    ctrl = ProposedMPC(context, params)
    assert ctrl.admittance is not None and ctrl.admittance.params is params.admittance
    assert ctrl.solver.settings == params.sqp
    prog = ctrl.programme
    assert (prog.horizon_steps, prog.control_horizon_steps) == (5, 4)
    assert prog.force_tolerance_N == 0.25
    # The structure is the controller's: every family, the MPC times (40 ms) in the first interval.
    assert prog.torque_limits and prog.force_limit
    assert prog.force_first_interval_times_s == pytest.approx((0.04, 0.08))
    classical = ClassicalMPC(context, params).programme
    assert not classical.torque_limits and not classical.force_limit
    off = parse_params(MPCControllerParams, {"admittance": None}, where="controller.params")
    assert ProposedMPC(context, off).admittance is None
    observer = parse_params(
        MPCControllerParams, {"disturbance_observer": {"bandwidth_per_s": 50}}, where="c"
    )
    assert observer.disturbance_observer == DisturbanceObserverParams(bandwidth_per_s=50.0)
    ctrl = ProposedMPC(context, observer)
    assert ctrl.disturbance_observer is not None
    assert ctrl.disturbance_observer.params is observer.disturbance_observer
    off = parse_params(MPCControllerParams, {"disturbance_observer": None}, where="c")
    assert ProposedMPC(context, off).disturbance_observer is None


def test_each_parameter_has_one_default() -> None:
    """The nested defaults are those of the nested classes; the programme's are the controller's."""
    params = MPCControllerParams()
    assert params.admittance == AdmittanceParams() and params.sqp == SQPSettings()
    assert params.disturbance_observer == DisturbanceObserverParams()
    assert params.admittance.stiffness_N_per_m == 0.0 and params.sqp.mode == "rti"
    programme = params.programme(torque_and_force=True)
    defaults = MPCProgrammeParams()
    for f in fields(MPCProgrammeParams):
        assert getattr(programme, f.name) == getattr(defaults, f.name) == getattr(params, f.name)
    assert MPCProgramme().torque_margin_Nm == params.torque_margin_Nm == 0.5
    # No field of a nested class is repeated at the top level, and none of the structure.
    top = {f.name for f in fields(MPCControllerParams)}
    for nested in (AdmittanceParams, SQPSettings, DisturbanceObserverParams):
        assert not top & {f.name for f in fields(nested)}
    assert not top & {"torque_limits", "force_limit", "force_first_interval_times_s"}


def test_docs_list_every_parameter() -> None:
    """docs/mpc.md, "Parameters", names every key of the four classes."""
    docs = (Path(__file__).resolve().parents[1] / "docs" / "mpc.md").read_text(encoding="utf-8")
    section = docs.split("## Parameters", 1)[1].split("\n## ", 1)[0]
    classes = (
        MPCProgrammeParams,
        MPCControllerParams,
        AdmittanceParams,
        SQPSettings,
        DisturbanceObserverParams,
    )
    for cls in classes:
        assert f"`{cls.__name__}`" in section
        for f in fields(cls):
            assert f"`{f.name}`" in section, (cls.__name__, f.name)


@pytest.mark.parametrize(
    ("values", "key", "match"),
    [
        ({"horizon_steps": 0}, "horizon_steps", "greater than or equal to 1"),
        ({"control_horizon_steps": 7}, "control_horizon_steps", "must not exceed"),
        ({"rate_Hz": -1.0}, "rate_Hz", "finite number > 0"),
        ({"q_u": float("nan")}, "q_u", "must be >= 0 \\(and finite\\)"),
        ({"q_x": 0.0, "q_u": 0.0}, "q_u", "must not both be 0"),
        ({"solver": "osqp"}, "solver", "'proxsuite' or 'ipopt'"),
        ({"sqp": {"mode": "fast"}}, "sqp.mode", "'sqp' or 'rti'"),
        ({"sqp": {"max_iterations": 0}}, "sqp.max_iterations", "greater than or equal to 1"),
        ({"sqp": {"tolerance": 1.0}}, "sqp.tolerance", "expected one of: mode, max_iterations"),
        ({"admittance": {"kp": -1.0}}, "admittance.kp", ">= 0"),
        ({"admittance": {"damping_Ns_per_m": 0.0}}, "admittance.damping_Ns_per_m", "needs"),
        ({"admittance": True}, "admittance", "'admittance: true' was replaced"),
        ({"force_substeps": 0}, "force_substeps", "greater than or equal to 1"),
        ({"force_substeps": 2.0}, "force_substeps", "valid integer"),
        ({"soft_torque_beyond_first": "yes"}, "soft_torque_beyond_first", "valid boolean"),
        (
            {"disturbance_observer": {"bandwidth_per_s": 0.0}},
            "disturbance_observer.bandwidth_per_s",
            "finite number > 0",
        ),
    ],
)
def test_params_are_validated(values, key, match) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        MPCControllerParams(**values)
    assert info.value.key == key
    # The same check, with the dotted key, through the mapping of a scenario.
    with pytest.raises(ConfigError, match=match) as info:
        parse_params(MPCControllerParams, values, where="controller.params.proposed")
    assert info.value.key == f"controller.params.proposed.{key}"


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("mode", "sqp.mode"),
        ("sqp_max_iterations", "sqp.max_iterations"),
        ("sqp_tolerance_rad_s2", "sqp.step_tolerance_rad_s2"),
        ("admittance_kp", "admittance.kp"),
        ("admittance_stiffness_N_per_m", "admittance.stiffness_N_per_m"),
        ("admittance_integral_limit_Ns", "admittance.integral_limit_Ns"),
    ],
)
def test_an_old_flat_key_names_its_new_place(old: str, new: str) -> None:
    where = "controller.params.proposed"
    with pytest.raises(ConfigError) as info:
        parse_params(MPCControllerParams, {old: 1.0}, where=where)
    assert info.value.key == f"{where}.{old}"
    assert str(info.value) == f"key '{where}.{old}': was moved: use {where}.{new}"
    # Every moved key's new place exists.
    head, _, leaf = new.partition(".")
    nested = {"sqp": SQPSettings, "admittance": AdmittanceParams}[head]
    assert leaf in {f.name for f in fields(nested)}


def _one_error_line(capsys: pytest.CaptureFixture[str], args: list[str]) -> str:
    from vampc.cli.main import main

    assert main(args) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert out == "" and len(lines) == 1, err
    return lines[0]


def test_values_that_reach_the_mpc_name_their_key(
    write_scenario, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Not ``controller.name``: the key whose value does not fit (issue 7)."""
    cases = [
        (
            {"controller.params": {"proposed": {"torque_margin_Nm": 25.0}}},
            "key 'controller.params.proposed.torque_margin_Nm': 25.0 N m leaves no room",
        ),
        (
            {"robot.acceleration_limit_rad_s2": float("nan")},
            "key 'robot.acceleration_limit_rad_s2': must be a number, got NaN",
        ),
    ]
    for overrides, expected in cases:
        path = write_scenario(overrides, name="bad.yaml")
        args = ["run", str(path), "--out", str(tmp_path / "out"), "--no-plots", "--quiet"]
        line = _one_error_line(capsys, [*args, "--duration", "0.05"])
        assert line.startswith(f"vampc: error: {path}: ") and expected in line, line


def test_old_keys_in_a_scenario_exit_2_with_one_line(
    write_scenario, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cases = {
        "admittance_kp": (
            1e-3,
            "key 'controller.params.proposed.admittance_kp': was moved: use "
            "controller.params.proposed.admittance.kp",
        ),
        "admittance": (False, "'admittance: false' was replaced"),
        "sqp_max_iterations": (5, "use controller.params.proposed.sqp.max_iterations"),
    }
    for key, (value, expected) in cases.items():
        path = write_scenario({"controller.params": {"proposed": {key: value}}}, name="old.yaml")
        args = ["run", str(path), "--out", str(tmp_path / "out"), "--no-plots", "--quiet"]
        line = _one_error_line(capsys, [*args, "--duration", "0.05"])
        assert line.startswith(f"vampc: error: {path}: ") and expected in line, line


def test_a_torque_margin_beyond_the_limits_names_its_key(context: ControllerContext) -> None:
    with pytest.raises(ConfigError, match="leaves no room within the torque limits") as info:
        make_controller("proposed", context, {"torque_margin_Nm": 25.0})
    assert info.value.key == "controller.params.torque_margin_Nm"
    make_controller("classical", context, {"torque_margin_Nm": 25.0})  # no torque rows


def test_info_of_a_solve_is_shared_read_only_until_the_next_solve(
    context: ControllerContext,
) -> None:
    ctrl = ProposedMPC(context, MPCControllerParams(sqp=SQPSettings(deadline_ms=None)))
    out0 = ctrl.step(observe(context, 0.0, Q_START, np.zeros(2)))
    out1 = ctrl.step(observe(context, 0.001, Q_START, np.zeros(2), new_frame=False))
    plan = ctrl.solution
    assert plan is not None and out0.info["mpc_solved"] and not out1.info["mpc_solved"]
    for out in (out0, out1):
        info = out.info
        assert (info["status"], info["sqp_iterations"], info["qp_iterations"]) == (
            plan.status, plan.sqp_iterations, plan.qp_iterations,
        )  # fmt: skip
        assert dict(info["active_slacks"]) == dict(plan.active_slacks)
        np.testing.assert_array_equal(info["planned_acceleration_rad_s2"], plan.u[0])
        with pytest.raises(ValueError, match="read-only"):
            info["planned_acceleration_rad_s2"][0] = 1.0
        with pytest.raises(TypeError):
            info["active_slacks"]["force"] = 1.0  # type: ignore[index]
    # The entries that change at every call are the call's own.
    assert out0.info is not out1.info
    assert out0.info["active_slacks"] is not plan.active_slacks
    ctrl.step(observe(context, 0.02, Q_START, np.zeros(2)))
    assert ctrl.solution is not plan
    np.testing.assert_array_equal(out1.info["planned_acceleration_rad_s2"], plan.u[0])


def test_batched_desired_features_give_the_per_time_references_bit_for_bit() -> None:
    scenario = load_scenario("two_link_paper")
    batched_ctx = controller_context(scenario)
    assert batched_ctx.desired_features_at_times is not None
    per_time_ctx = replace(batched_ctx, desired_features_at_times=None)
    references = []
    for ctx in (batched_ctx, per_time_ctx):
        steps: list[MPCStep] = []
        ctrl = ProposedMPC(ctx, MPCControllerParams(sqp=SQPSettings(deadline_ms=None)))
        ctrl.on_step = steps.append
        for k in range(3):
            ctrl.step(observe(ctx, 1.45 + 0.02 * k, Q_START, np.zeros(2)))
        references.append([step.stage.reference_features_px.tobytes() for step in steps])
    assert len(references[0]) == 3 and references[0] == references[1]


def test_unknown_param_is_refused(context: ControllerContext) -> None:
    with pytest.raises(ConfigError, match="unknown parameter") as info:
        make_controller("proposed", context, {"horizon": 6})
    assert info.value.key == "controller.params.horizon"


def test_step_solves_at_the_mpc_rate_and_runs_the_torque_generator(
    context: ControllerContext,
) -> None:
    ctrl = ProposedMPC(
        context,  # the paper's generator: s_r = s_d without force (force_reference: null)
        MPCControllerParams(
            force_reference=None,
            sqp=SQPSettings(mode="sqp", deadline_ms=None),
            disturbance_observer=None,
        ),
    )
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


def test_the_observer_estimate_is_subtracted_and_bounds_the_torque_rows(
    context: ControllerContext,
) -> None:
    """tau = tau_cmd - r, with r of an observer fed the clipped torques; the MPC's torque rows
    get the offset -r (the applied torque)."""
    stages = []
    ctrl = ProposedMPC(
        context,
        MPCControllerParams(  # the paper's force path: the raw force is what is compensated
            disturbance_observer={"bandwidth_per_s": 30.0},
            force_estimation=None,
            force_reference=None,
        ),
        on_step=lambda step: stages.append(step.stage),
    )
    gen = TorqueGenerator(context.robot, context.torque_limit_Nm)
    twin = DisturbanceObserver(
        context.robot, DisturbanceObserverParams(30.0), torque_limit_Nm=context.torque_limit_Nm
    )
    # A state that the plan does not explain (as a heavier arm would give), 1 ms apart.
    rng = np.random.default_rng(3)
    q, dq = Q_START.copy(), np.zeros(2)
    force = np.array([2.0, 0.0, 0.0])
    r_before = np.zeros(2)
    for k in range(25):
        t = k * 1e-3
        out = ctrl.step(observe(context, t, q, dq, force=force, new_frame=k % 20 == 0))
        assert ctrl.solution is not None
        command = gen.torque(q, dq, ctrl.solution.u[0], force).torque_Nm
        expected = twin.compensated_torque(t, q, dq, force, command)
        np.testing.assert_allclose(out.torque_Nm, expected.torque_Nm, rtol=1e-12, atol=1e-12)
        assert out.info["torque_saturates"] == expected.saturates
        if k == 20:  # the second solve: the offset is the estimate of the call before
            np.testing.assert_allclose(stages[-1].torque_offset_Nm, -r_before, rtol=1e-12)
        r_before = twin.estimate_Nm
        dq = dq + 1e-3 * rng.normal(0.0, 2.0, 2)
        q = q + 1e-3 * dq
    assert len(stages) == 2 and np.abs(r_before).max() > 0.1
    np.testing.assert_array_equal(stages[0].torque_offset_Nm, 0.0)  # nothing estimated yet
    ctrl.reset()
    out = ctrl.step(observe(context, 0.0, q, dq, force=force))
    assert ctrl.solution is not None
    np.testing.assert_allclose(
        out.torque_Nm, gen.torque(q, dq, ctrl.solution.u[0], force).torque_Nm, rtol=1e-12
    )


def test_force_bounds_at_the_substeps_follow_the_command(context: ControllerContext) -> None:
    """Sub-steps at the MPC times (20 ms) in the first interval, midpoints later (S = 2)."""
    ctrl = ProposedMPC(context)
    assert ctrl.programme.force_first_interval_times_s == pytest.approx((0.02, 0.04, 0.06, 0.08))
    np.testing.assert_allclose(
        ctrl.solver.predictor.substeps.time_s,
        [0.02, 0.04, 0.06, 0.08, 0.15, 0.25, 0.35, 0.45, 0.55],
    )
    steps: list[MPCStep] = []
    ctrl.on_step = steps.append
    q, dq = Q_P1_NEAR, np.zeros(2)
    ctrl.step(observe(context, 1.95, q, dq))  # the 10 N command starts at 2.0 s
    stage = steps[-1].stage
    assert steps[-1].solution is ctrl.solution and steps[-1].wall_time_ms > 0.0
    # F* + delta_f - force_margin_N: 10 + 0.5 - 0.2 at t + 0.1 .. t + 0.6 s
    np.testing.assert_allclose(stage.force_upper_N, 10.3)
    # F*(t + tau_k) + delta_f: 1.97 s and 1.99 s still before the command.
    np.testing.assert_allclose(stage.force_upper_substeps_N, [0.3, 0.3] + [10.3] * 7)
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


def test_torque_generator_reports_its_contact_torque(two_link: RobotModel) -> None:
    """``contact_torque_Nm`` is J^T F (J by central differences of the tool position)."""
    gen = TorqueGenerator(two_link, np.full(2, 20.0))
    q, dq, u = np.array([0.7, -1.0]), np.array([0.3, -0.2]), np.array([1.0, -2.0])
    f = np.array([10.0, 1.0, 0.0])
    h = 1e-6
    jac = np.column_stack(
        [
            (two_link.ee_position(q + h * e) - two_link.ee_position(q - h * e)) / (2 * h)
            for e in np.eye(2)
        ]
    )
    cmd = gen.torque(q, dq, u, f)
    assert cmd.contact_torque_Nm is not None
    np.testing.assert_allclose(cmd.contact_torque_Nm, jac.T @ f, rtol=1e-8)
    free = gen.torque(q, dq, u)
    np.testing.assert_allclose(cmd.torque_Nm - free.torque_Nm, jac.T @ f, rtol=1e-8)
    assert free.contact_torque_Nm is None
    assert gen.torque(q, dq, u, np.zeros(3)).contact_torque_Nm is None


def test_torque_generator_reports_and_checks_as_numpy_would(two_link: RobotModel) -> None:
    limit = np.array([20.0, 3.0])
    gen = TorqueGenerator(two_link, limit)
    q, dq, u = np.array([0.7, -1.0]), np.array([0.3, -0.2]), np.array([1.0, -2.0])
    for f in (None, np.zeros(3), np.array([0.0, -4.0, 0.0])):
        cmd = gen.torque(q, dq, u, f)
        tau = two_link.inverse_dynamics(q, dq, u, f_ee=f)
        np.testing.assert_array_equal(cmd.torque_Nm, tau)
        assert cmd.max_excess_Nm == float((np.abs(tau) - limit).max())
        assert cmd.saturates == bool(np.any(np.abs(tau) > limit))
    for bad in (np.array([np.inf, -np.inf]), np.array([np.nan, 0.0])):
        with pytest.raises(ControllerError, match="dq must be finite"):
            gen.torque(q, bad, u)
    with pytest.raises(ControllerError, match="force_world_N must be a finite 3-vector"):
        gen.torque(q, dq, u, np.array([np.inf, -np.inf, 0.0]))


@pytest.mark.skipif(not SCENARIO.is_file(), reason="scenario not available")
def test_torque_generator_unchecked_is_the_checked_path_bit_for_bit(two_link: RobotModel) -> None:
    """torque_unchecked + max_excess_Nm (the controller's path) are torque() bit for bit; a
    None force is the zero force (no contact term)."""
    limit = np.array([20.0, 3.0])
    gen = TorqueGenerator(two_link, limit)
    rng = np.random.default_rng(5)
    for k in range(50):
        q, dq, u = rng.standard_normal(2), rng.standard_normal(2), 5.0 * rng.standard_normal(2)
        f = 10.0 * rng.standard_normal(3) if k % 2 else np.zeros(3)
        cmd = gen.torque(q, dq, u, f)
        tau, contact = gen.torque_unchecked(q, dq, u, f if k % 2 else None)
        assert tau.tobytes() == cmd.torque_Nm.tobytes()
        assert (contact is None) == (cmd.contact_torque_Nm is None) == (k % 2 == 0)
        if contact is not None and cmd.contact_torque_Nm is not None:
            assert contact.tobytes() == cmd.contact_torque_Nm.tobytes()
        assert gen.max_excess_Nm(tau) == cmd.max_excess_Nm == float((np.abs(tau) - limit).max())


def test_step_checks_the_joints_once_and_names_them(context: ControllerContext) -> None:
    ctrl = ProposedMPC(context)
    good = observe(context, 0.0, Q_START, np.zeros(2))
    for name, bad in (("q", np.array([np.nan, 0.0])), ("dq", np.zeros(3))):
        ctrl.reset()
        with pytest.raises(ControllerError, match=rf"obs\.{name} must be 2 finite values"):
            ctrl.step(replace(good, **{name: bad}))
    classical = ClassicalMPC(context)  # the paper's path: the raw force is compensated
    classical.step(good)
    between = replace(good, t_s=1e-3, new_camera_frame=False)  # no MPC solve due
    # (the paper's admittance integrates the inf first: an invalid multiply)
    with np.errstate(invalid="ignore"), pytest.raises(ControllerError, match="finite 3-vector"):
        classical.step(replace(between, force_world_N=np.array([np.inf, 0.0, 0.0])))


def test_the_mpc_starts_from_the_model_plus_the_filtered_camera_offset(
    context: ControllerContext,
) -> None:
    """s0 = s(q0) + o with o the low-passed frame offset (feature_offset_step_px), on two frames
    at other joints (the frame's own model evaluation is the MPC's s(q0) of the same call)."""
    stages: list = []
    ctrl = ProposedMPC(context, on_step=lambda step: stages.append(step.stage))
    features = context.features
    q1, q2 = np.asarray(Q_START, dtype=float), np.asarray(Q_START, dtype=float) + 0.02
    bias1, bias2 = np.full(features.dim, 3.0), np.full(features.dim, -1.0)
    first = observe(context, 0.0, q1, np.zeros(2))
    ctrl.step(replace(first, features_px=features.features(q1) + bias1))
    second = observe(context, 0.02, q2, np.zeros(2))
    ctrl.step(replace(second, features_px=features.features(q2) + bias2))
    assert len(stages) == 2
    np.testing.assert_allclose(stages[0].features_px, features.features(q1) + bias1, atol=1e-9)
    keep = math.exp(-0.02 / ctrl.params.feature_offset_time_constant_s)
    offset = bias2 + keep * (bias1 - bias2)
    np.testing.assert_allclose(stages[1].features_px, features.features(q2) + offset, atol=1e-9)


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


def _approach(write_scenario, overrides: dict) -> tuple[float, float, dict]:
    """The approach phase (1.5 s) of the paper case with ``overrides``: (pass, penetration, m).

    pass: the largest distance of the tip past P1 = (1.5, 0.4) m along the approach direction
    (from the start to P1), m; penetration: the largest x - 1.5 m (the wall at x = 1.5 m).
    """
    from vampc.analysis.metrics import compute_metrics
    from vampc.sim.loop import simulate

    scenario = load_scenario(write_scenario(overrides))
    log = simulate(scenario, duration_s=1.5)
    tip = log.position_world[:, :2]
    p1 = np.array([1.5, 0.4])
    direction = (p1 - tip[0]) / np.linalg.norm(p1 - tip[0])
    return (
        float(np.max((tip - p1) @ direction)),
        float(np.max(tip[:, 0] - 1.5)),
        (compute_metrics(log, scenario)),
    )


@pytest.mark.parametrize(
    ("start_offset_rad", "limit_Nm"),
    [((0.0, 0.0), 18.0), ((0.2, -0.2), 20.0)],
    ids=["limit_18_Nm", "start_offset"],
)
def test_the_mpc_stops_at_p1_when_joint_1_saturates_while_braking(
    write_scenario, start_offset_rad: tuple[float, float], limit_Nm: float
) -> None:
    """docs/mpc.md, "Braking under saturation": joint 1 brakes at its torque bound.

    With the paper's force path and torque generator, whose reference drives straight at P1 so
    that the limit binds (the robust path's landing band approaches more gently: the robustness
    table's "torque limit 18 N m" row covers it).
    """
    q0 = [np.pi / 3 + start_offset_rad[0], -np.pi / 3 + start_offset_rad[1]]
    key = "controller.params.proposed"
    overrides = {
        "initial_state.q_rad": q0,
        "robot.torque_limit_Nm": limit_Nm,
        f"{key}.force_estimation": None,
        f"{key}.force_reference": None,
        f"{key}.disturbance_observer": None,
    }
    passed_m, penetration_m, m = _approach(write_scenario, overrides)
    assert passed_m <= 5e-3
    # Into the wall (at P1's x): 0.05 and 0.33 mm measured (0.5 and 3.3 N at first contact).
    assert penetration_m <= 5e-3
    assert m["convergence_time_s"] is not None and m["convergence_time_s"] <= 1.0
    assert m["torque_limit_violation_Nm"] == 0.0
    assert m["max_commanded_torque_Nm"] >= limit_Nm - 0.6  # the limit does bind
    # Without the reserve and the torque rows' own penalty (the programme before) it slides
    # along the wall: 34 mm past P1 at
    # 18 N m, 21 mm and 0.33 N m over the limit from the offset start.
    before = {"torque_margin_beyond_first_Nm": 0.0, "torque_slack_penalty_per_Nm": 1e6}
    passed_before_m, _, _ = _approach(
        write_scenario, {**overrides, **{f"{key}.{k}": v for k, v in before.items()}}
    )
    assert passed_before_m > 15e-3


@pytest.mark.parametrize("variables", ["acceleration", "velocity"])
@pytest.mark.parametrize("name", ["proposed", "classical"])
@pytest.mark.parametrize("fixture", ["paper_scenario", "ur5_scenario"])
def test_the_qp_size_estimate_is_the_size_of_the_qps(
    request: pytest.FixtureRequest, fixture: str, name: str, variables: str
) -> None:
    """dense_qp_size (the memory budget's count, issue 9) is what SoftQP hands ProxSuite."""
    from vampc.controllers.mpc.constraints import depths_vary
    from vampc.controllers.mpc.problem import dense_qp_size
    from vampc.sim.loop import build_controller

    scenario = request.getfixturevalue(fixture)
    sqp = {**scenario.controller_params(name).get("sqp", {}), "qp_variables": variables}
    controller = build_controller(scenario, name, {"sqp": sqp})
    params = controller.params
    size = dense_qp_size(
        params,
        scenario.robot.n,
        scenario.point_features.dim,
        torque_and_force=controller.torque_and_force,
        first_interval_times=len(params.mpc_times_in_first_interval_s()),
        depth_rows=depths_vary(scenario.point_features),
        velocity_variables=variables == "velocity",
    )
    qp = controller.solver.qp
    assert (qp.variables is not None) == (variables == "velocity")
    box_rows = qp.n_u if variables == "velocity" else 0
    assert size.hard_variables == qp.n_u == qp.hard.n_variables
    assert size.hard_rows == qp.n_rows + box_rows == qp.hard.n_in
    assert size.variables == qp.n_u + qp.n_slacks == qp.elastic.n_variables
    assert size.rows == qp.n_rows + box_rows + qp.n_slacks == qp.elastic.n_in


def test_a_qp_over_the_memory_budget_names_the_parameter(paper_scenario) -> None:
    from vampc.controllers.mpc.problem import QP_MEMORY_BUDGET_BYTES, check_qp_memory

    fits = check_qp_memory(MPCControllerParams(), 2, 2, torque_and_force=True, rate_Hz=50.0)
    assert fits.bytes < QP_MEMORY_BUDGET_BYTES
    for params, rate, key in [
        (MPCControllerParams(horizon_steps=100000), 50.0, "horizon_steps"),
        (MPCControllerParams(), 1e6, "rate_Hz"),
        (MPCControllerParams(force_substeps=100000), 50.0, "force_substeps"),
    ]:
        with pytest.raises(ConfigError, match=r"over the budget of 2 GiB") as info:
            check_qp_memory(params, 2, 2, torque_and_force=True, rate_Hz=rate)
        assert info.value.key == key


def test_an_mpc_rate_above_the_plant_rate_is_refused_before_building(two_link: RobotModel) -> None:
    context = paper_context(two_link)
    with pytest.raises(ConfigError, match=r"2000 Hz is faster than the plant .*1000 Hz") as info:
        make_controller("proposed", context, {"rate_Hz": 2000.0})
    assert info.value.key == "controller.params.rate_Hz"
    assert make_controller("proposed", context, {"rate_Hz": 1000.0}).params.rate_Hz == 1000.0


def test_the_robust_force_path_refuses_unused_or_unsupported_settings() -> None:
    with pytest.raises(ConfigError, match=r"proposed\.admittance.*paper's generator only"):
        parse_params(
            MPCControllerParams, {"admittance": {"kp": 1e-3}}, where="controller.params.proposed"
        )
    with pytest.raises(ConfigError, match=r"proposed\.force_reference.*needs force_estimation"):
        parse_params(
            MPCControllerParams, {"force_estimation": None}, where="controller.params.proposed"
        )
    paper = parse_params(
        MPCControllerParams,
        {"force_estimation": None, "force_reference": None, "admittance": {"kp": 1e-3}},
        where="controller.params.proposed",
    )
    assert paper.admittance is not None and paper.admittance.kp == 1e-3


def test_feature_offset_filter_is_a_first_order_low_pass_over_frames() -> None:
    from vampc.controllers.mpc.controller import feature_offset_step_px

    first = feature_offset_step_px(None, np.array([2.0, -1.0]), math.inf, 0.3)
    np.testing.assert_array_equal(first, [2.0, -1.0])
    # a step of the measured offset: o_k = m (1 - a^k), a = exp(-dt / T)
    offset = np.zeros(2)
    a = math.exp(-0.02 / 0.3)
    for k in range(1, 11):
        offset = feature_offset_step_px(offset, np.array([1.0, 0.0]), 0.02, 0.3)
        np.testing.assert_allclose(offset, [1.0 - a**k, 0.0], rtol=1e-12)


def test_along_force_from_joints_replaces_only_the_image_of_d() -> None:
    from vampc.controllers.mpc.controller import along_force_from_joints_px

    s0 = np.array([751.3, 207.0])  # the camera: 1.3 px along u (noise, calibration)
    s_d = np.array([750.0, 208.0])
    image_d = np.array([500.0, 0.0])  # 500 px/m along u
    out = along_force_from_joints_px(s0, s_d, image_d, 0.001)  # the joints: 1 mm past p_d
    np.testing.assert_allclose(out, [750.5, 207.0])  # u from the joints, v from the camera
    oblique = np.array([300.0, 400.0])
    out2 = along_force_from_joints_px(s0, s_d, oblique, -0.002)
    u = oblique / 500.0
    assert float(u @ out2) == pytest.approx(float(u @ s_d) - 0.002 * 500.0)
    w = np.array([-u[1], u[0]])  # the other direction is the camera's
    assert float(w @ out2) == pytest.approx(float(w @ s0))


def test_contact_feedforward_is_the_wall_model_within_the_measured_force() -> None:
    from vampc.controllers.force_estimation import ForceEstimate
    from vampc.controllers.mpc.controller import contact_feedforward_N

    def estimate(measured_N: float, penetration_m: float) -> ForceEstimate:
        zero = np.zeros(3)
        return ForceEstimate(zero, measured_N, True, zero, 1e4, 0.0, penetration_m, True)

    d = np.array([1.0, 0.0, 0.0])
    # the model 10 N, the filtered measurement 9.8 N (lag): the model, within the margin
    np.testing.assert_allclose(contact_feedforward_N(estimate(9.8, 1e-3), d, 0.5), [10.0, 0, 0])
    # an over-estimated wall (model 30 N, measured 10 N): capped at measured + margin
    np.testing.assert_allclose(contact_feedforward_N(estimate(10.0, 3e-3), d, 0.5), [10.5, 0, 0])
    # a light touch the estimator has put outside its wall: the measured force
    np.testing.assert_allclose(contact_feedforward_N(estimate(0.2, -1e-4), d, 0.5), [0.2, 0, 0])


def test_force_margin_must_stay_below_the_tolerance() -> None:
    with pytest.raises(ConfigError, match=r"force_margin_N.*below force_tolerance_N"):
        parse_params(
            MPCControllerParams,
            {"force_tolerance_N": 0.2, "force_margin_N": 0.3},
            where="controller.params.proposed",
        )


def test_classical_keeps_the_papers_force_path() -> None:
    from vampc.controllers.mpc.controller import ClassicalMPCParams

    paper = ClassicalMPCParams()
    assert paper.force_estimation is None and paper.force_reference is None
    robust = parse_params(
        ClassicalMPCParams,
        {"force_estimation": {}, "force_reference": {}},
        where="controller.params.classical",
    )
    assert robust.force_reference is not None


@pytest.mark.parametrize("unload_time_s", [None, 0.2])
def test_the_step_down_of_the_command_is_unloaded_ahead(paper_scenario, unload_time_s) -> None:
    # The paper case's 10 N ends with a step at 4 s. With the command as it is, the force rows
    # ask the plan to drop the force between two sub-steps: the hard stage cannot, and the step
    # falls back to the elastic QP (a force slack); spread over 0.2 s it never does, the force
    # is under F_d + delta_f at and after the step, and the settled force is kept.
    from vampc.analysis.metrics import compute_metrics
    from vampc.sim.loop import build_controller, simulate

    ctrl = build_controller(paper_scenario, "proposed", {"force_unload_time_s": unload_time_s})
    slacks: list[float] = []
    ctrl.on_step = lambda step: slacks.append(step.solution.active_slacks.get("force", 0.0))
    log = simulate(paper_scenario, ctrl)
    metrics = compute_metrics(log, paper_scenario)
    if unload_time_s is None:
        assert max(slacks) > 1e-3
    else:
        assert max(slacks) < 1e-6
        t, f = log.t_s, log.normal_force_N
        assert np.all(f[t >= 4.0] <= 0.5)
        assert abs(metrics["settled_force_error_N"]) < 0.05
        assert metrics["release_time_s"] < 0.01
