"""The MPC deadline (``sqp.deadline_ms``): bounded ProxSuite iterations, fallback plan, events.

No timing is asserted: a solve is cut short deterministically with an injected clock (the
``clock`` argument of :class:`~vampc.controllers.mpc.sqp.SQPSolver`) that is frozen (then the
preset iteration times alone set ProxSuite's caps) or advances by a fixed step at every reading.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from paper_case import DIRECTION, Q_START, paper_context, paper_features

from vampc.controllers.base import STOP_REQUEST, ControllerContext, Observation, parse_params
from vampc.controllers.mpc.controller import MPCControllerParams, ProposedMPC
from vampc.controllers.mpc.prediction import predict_states
from vampc.controllers.mpc.problem import MPCProgramme, MPCStage, SQPSettings, shift_plan
from vampc.controllers.mpc.qp import (
    DEADLINE_CLOCK,
    HARD_FEASIBILITY_TOL,
    ProxQPSolver,
    QPProblem,
    SoftQP,
)
from vampc.controllers.mpc.sqp import COLD_START_BUDGET_MS, SQPSolver
from vampc.errors import ConfigError
from vampc.model.robot import RobotModel
from vampc.scenario.load import load_scenario
from vampc.sim.loop import build_controller, simulate

#: Torque rows at the limits themselves, one penalty for every family: the cases below (which
#: iterate a truncated QP reaches) were built on that programme.
PROGRAMME = MPCProgramme(
    torque_margin_Nm=0.0, torque_margin_beyond_first_Nm=0.0, torque_slack_penalty_per_Nm=1e6
)
PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "two_link_paper.yaml"


class FrozenClock:
    """A clock that reads ``t`` until the test moves it, s."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class StepClock:
    """A clock that advances by ``step_s`` at every reading, s."""

    def __init__(self, step_s: float) -> None:
        self.t = 0.0
        self.step_s = step_s
        self.readings = 0

    def __call__(self) -> float:
        self.t += self.step_s
        self.readings += 1
        return self.t


@pytest.fixture(scope="module")
def ctx(two_link: RobotModel) -> ControllerContext:
    return paper_context(two_link, paper_features(two_link))


@pytest.fixture(scope="module")
def elastic_ctx(two_link: RobotModel) -> ControllerContext:
    """An image bound of 300 px that cannot be met at step 1: the elastic stage is needed."""
    return paper_context(
        two_link, paper_features(two_link), image_upper_px=np.array([1280.0, 300.0])
    )


def make_stage(
    ctx: ControllerContext,
    q0=Q_START,
    *,
    dq0=(0.0, 0.0),
    force_upper_N: float = 0.5,
    initial_penetration_m: float | None = None,
) -> MPCStage:
    return MPCStage(
        t_s=0.0,
        q0=np.asarray(q0, dtype=float),
        dq0=np.asarray(dq0, dtype=float),
        features_px=ctx.features.features(q0),
        force_world_N=np.zeros(3),
        force_direction_world=DIRECTION,
        reference_features_px=np.tile(ctx.desired_features_at(0.0), (6, 1)),
        force_upper_N=np.full(6, force_upper_N),
        initial_penetration_m=initial_penetration_m,
    )


def preset(solver: ProxQPSolver, outer_ms: float, inner_ms: float | None = None) -> None:
    """Set a ProxSuite solver's measured iteration times, ms."""
    solver.outer_iteration_time_ms = outer_ms
    solver.iteration_time_ms = outer_ms if inner_ms is None else inner_ms


def hard_violation(solver: SQPSolver, stage: MPCStage, u: np.ndarray) -> float:
    """Exact violation of the box and the hard rows (the first step's torque rows) by ``u``."""
    return solver.evaluate(stage, u).max_hard_violation


# -- the ProxSuite solver: caps from the time left and the measured time per iteration -------


def small_qp() -> QPProblem:
    """min 1/2 |x - (3, -2)|^2 s.t. x_0 + x_1 <= 0.5, |x| <= 10."""
    p = QPProblem.zeros(2, 1)
    p.H[:] = np.eye(2)
    p.g[:] = (-3.0, 2.0)
    p.C[:] = 1.0
    p.u[:] = 0.5
    p.l_box[:], p.u_box[:] = -10.0, 10.0
    return p


def test_the_iteration_estimate_sets_max_iter() -> None:
    clock = FrozenClock()
    solver = ProxQPSolver(2, 1, max_iterations=1000, clock=clock)
    # Nothing measured: the configured caps (and the time check: none when the time is up).
    assert solver.iteration_caps(1.0) == (1000, solver.max_inner_iterations)
    assert solver.iteration_caps(0.0) == (0, 0)
    preset(solver, outer_ms=0.5, inner_ms=0.125)
    # 10 ms: 0.8 * 10 / 0.125 = 64 iterations, less 3 of fixed work: 61 counted iterations;
    # 16 outer ones fit in 8 ms, of floor(61 / 16) - 1 = 2 inner ones each (an outer iteration
    # cut at max_iter_in counts max_iter_in + 1: 16 * 3 = 48 <= 61).
    assert solver.iteration_caps(10.0) == (16, 2)
    assert solver.iteration_caps(1.0) == (1, 2)  # 6.4 -> 6 - 3 = 3: one outer of 2 (+1)
    assert solver.iteration_caps(0.875) == (1, 1)  # 5.6 -> 5 - 3 = 2
    assert solver.iteration_caps(0.75) == (0, 0)  # 4.8 -> 4 - 3 = 1: not one inner iteration
    assert solver.iteration_caps(1e6) == (1000, solver.max_inner_iterations)  # never above
    for time_left_ms in (0.9, 1.3, 2.9, 7.7, 31.0, 250.0):
        outer, inner = solver.iteration_caps(time_left_ms)
        assert outer * (inner + 1) <= math.floor(0.8 * time_left_ms / 0.125) - 3  # the bound
    res = solver.solve(small_qp(), deadline_s=10e-3)  # 10 ms left on the frozen clock
    assert (solver.qp.settings.max_iter, solver.qp.settings.max_iter_in) == (16, 2)
    assert res.solved and not res.deadline_hit
    # Without a deadline: the configured caps again.
    solver.solve(small_qp())
    assert (solver.qp.settings.max_iter, solver.qp.settings.max_iter_in) == (
        1000,
        solver.max_inner_iterations,
    )


def test_not_one_iteration_left_does_not_run_proxsuite() -> None:
    solver = ProxQPSolver(2, 1, clock=FrozenClock())
    preset(solver, outer_ms=1.0)
    x0 = np.array([0.25, -0.5])
    res = solver.solve(small_qp(), x0, deadline_s=0.5e-3)  # 0.5 ms left, 1 ms per iteration
    assert res.status == "deadline" and res.deadline_hit and res.iterations == 0
    np.testing.assert_array_equal(res.x, x0)
    assert solver.n_solves == 0


def test_a_slow_outer_iteration_estimate_does_not_lock_the_solver_out() -> None:
    # One slow solve measured 4 ms per outer iteration (tens of inner ones of 0.125 ms each): with
    # 3 ms left the solver still runs one outer iteration of at most 24 inner ones, and the
    # solve it runs updates the estimates (before the fix: max_iter 0, "not run" for ever).
    clock = StepClock(1e-4)  # each reading 0.1 ms later: the solve measures 0.1 ms
    solver = ProxQPSolver(2, 1, clock=clock)
    preset(solver, outer_ms=4.0, inner_ms=0.125)
    assert solver.iteration_caps(3.0) == (1, 15)  # 0.8 * 3 / 0.125 - 3 = 16 counted, 15 (+1)
    res = solver.solve(small_qp(), deadline_s=clock.t + 3.15e-3)  # 3.05 ms at the solve
    assert res.status != "deadline" and res.iterations > 0 and solver.n_solves == 1
    assert (solver.qp.settings.max_iter, solver.qp.settings.max_iter_in) == (1, 15)
    assert solver.outer_iteration_time_ms is not None and solver.outer_iteration_time_ms < 4.0


def test_the_iteration_times_are_measured_on_the_clock() -> None:
    clock = StepClock(1e-3)  # every reading 1 ms later: the init and the solve take 1 ms each
    solver = ProxQPSolver(2, 1, clock=clock)
    assert solver.iteration_time_ms is None
    res = solver.solve(small_qp(), deadline_s=1.0)
    info = solver.qp.results.info
    assert res.iterations == info.iter > 0
    # The init's 1 ms was the prior of this first solve; its own measurement replaces it: the
    # solve time over its iterations plus the 3 of fixed work.
    assert solver.iteration_time_ms == pytest.approx(1.0 / (info.iter + 3))
    if info.iter_ext > 0:
        assert solver.outer_iteration_time_ms == pytest.approx(1.0 / info.iter_ext)
    first = solver.iteration_time_ms
    solver.solve(small_qp(), np.array([5.0, 5.0]), deadline_s=clock.t + 1.0)
    measured = 1.0 / (solver.qp.results.info.iter + 3)
    if measured < first:  # a faster solve moves the estimate by a quarter of the difference
        assert solver.iteration_time_ms == pytest.approx(first + 0.25 * (measured - first))
    else:  # a slower one sets it
        assert solver.iteration_time_ms == pytest.approx(measured)
    solver.iteration_time_ms = 1e-6  # faster than any solve: the next one's is taken whole
    solver.solve(small_qp(), np.array([-5.0, 5.0]), deadline_s=clock.t + 1.0)
    assert solver.iteration_time_ms == pytest.approx(1.0 / (solver.qp.results.info.iter + 3))


def test_the_first_solve_under_a_deadline_is_bounded_by_its_init() -> None:
    # No measurement yet: the init's time (1 ms on this clock) is the time per iteration, so a
    # first solve with 2 ms left does not run (0.8 * 2 / 1 - 3 < 2), and the refused prior is
    # dropped, so that it does not lock the solver out.
    clock = StepClock(1e-3)
    solver = ProxQPSolver(2, 1, clock=clock)
    res = solver.solve(small_qp(), deadline_s=clock.t + 3e-3)  # 2 ms left after the init
    assert res.status == "deadline" and res.iterations == 0 and solver.n_solves == 0
    assert solver.iteration_time_ms is None


def test_a_refused_solve_lowers_the_estimate() -> None:
    # An estimate that refuses every solve would never be measured again: each refusal moves it
    # down by a quarter, until a solve fits and runs.
    solver = ProxQPSolver(2, 1, clock=FrozenClock())
    preset(solver, outer_ms=1.0)
    runs = []
    for _ in range(8):
        res = solver.solve(small_qp(), deadline_s=3e-3)  # 3 ms: 0.8 * 3 / 1 - 3 < 2 at first
        runs.append(res.iterations > 0)
    assert not runs[0] and any(runs)
    assert solver.iteration_time_ms is not None and solver.iteration_time_ms < 1.0


def test_the_default_clock_is_the_threads_cpu_time() -> None:
    import time

    assert DEADLINE_CLOCK is time.thread_time
    assert ProxQPSolver(2, 1).clock is DEADLINE_CLOCK


# -- SoftQP: the elastic stage under a deadline ----------------------------------------------


def conflicting_soft_qp(clock) -> SoftQP:
    """min (u - 3)^2 s.t. u <= 1 (soft, rho = 2 < 4: the elastic stage is needed), |u| <= 10."""
    qp = SoftQP(1, np.array([True]), slack_penalty=2.0, clock=clock)
    qp.H[:], qp.g[:], qp.G[:], qp.upper[:] = 2.0, -6.0, 1.0, 1.0
    qp.box_lower[:], qp.box_upper[:] = -10.0, 10.0
    return qp


def test_the_elastic_stage_does_not_start_after_the_deadline() -> None:
    clock = FrozenClock()
    qp = conflicting_soft_qp(clock)
    assert qp.solve(deadline_s=1.0).elastic  # time left: the elastic solution
    n_elastic = qp.elastic_solver.n_solves

    class Late(FrozenClock):
        # the deadline passes during the hard stage (at its third reading)
        def __call__(self) -> float:
            self.t += 0.5
            return self.t

    late = Late()
    qp = conflicting_soft_qp(late)
    res = qp.solve(deadline_s=1.2)
    assert res.deadline_hit and res.status == "deadline" and not res.elastic
    assert qp.elastic_solver.n_solves == 0 and n_elastic == 1


def two_row_relaxed_qp(clock) -> SoftQP:
    """min (u - 3)^2 s.t. u <= 1, u <= 2, u >= -10 (soft, rho = 0.5), |u| <= 10: the selective
    elastic QP needs two rounds (tests/test_mpc_sqp.py)."""
    qp = SoftQP(1, np.array([True, True, True]), slack_penalty=0.5, clock=clock)
    qp.H[:], qp.g[:], qp.G[:] = 2.0, -6.0, 1.0
    qp.upper[:] = [1.0, 2.0, np.inf]
    qp.lower[:] = [-np.inf, -np.inf, -10.0]
    qp.box_lower[:], qp.box_upper[:] = -10.0, 10.0
    return qp


def test_the_selective_elastic_qp_keeps_the_deadline() -> None:
    # Time left: the two rounds run, the L1 solution.
    res = two_row_relaxed_qp(FrozenClock()).solve(deadline_s=1.0)
    assert res.elastic and res.elastic_slacks == 2 and not res.deadline_hit
    assert res.u[0] == pytest.approx(2.5, abs=1e-5)

    class Late(FrozenClock):
        # the deadline passes during the hard stage: no selective round starts
        def __call__(self) -> float:
            self.t += 0.5
            return self.t

    qp = two_row_relaxed_qp(Late())
    res = qp.solve(deadline_s=1.2)
    assert res.deadline_hit and res.status == "deadline" and not res.elastic
    assert res.elastic_slacks == 0 and qp.elastic_solver.n_solves == 0


def test_a_truncated_elastic_stage_reports_the_deadline() -> None:
    qp = conflicting_soft_qp(FrozenClock())
    preset(qp.elastic_solver, outer_ms=1.0)
    res = qp.solve(force_elastic=True, deadline_s=6.5e-3)  # 0.8 * 6.5 - 3 = 2: one of 1 (+1)
    assert qp.elastic_solver.qp.settings.max_iter == 1
    assert res.deadline_hit and res.elastic and res.status == "deadline"
    assert np.all(res.row_slack >= 0.0)


def test_the_elastic_prior_comes_from_the_hard_stage() -> None:
    qp = conflicting_soft_qp(StepClock(1e-3))
    assert qp.elastic_solver.iteration_time_ms is None
    qp.solve(deadline_s=1.0)
    assert qp.hard_solver.iteration_time_ms is not None
    assert qp.elastic_solver.iteration_time_ms is not None  # measured after the prior


# -- the SQP: truncation, the fallback plan, a generous budget -------------------------------


def test_a_truncated_qp_returns_its_iterate_when_it_meets_the_hard_rows(
    ctx: ControllerContext,
) -> None:
    # The wall 2 cm ahead: the iterate presses less than delta_f past the force bound (the
    # next test).
    stage = make_stage(ctx, initial_penetration_m=-0.02)
    for mode in ("rti", "sqp"):
        solver = SQPSolver(ctx, PROGRAMME, mode=mode, deadline_ms=5.0, clock=FrozenClock())
        solver.cold_start = False  # a budgeted solve (the cold start has COLD_START_BUDGET_MS)
        # 5 ms on a frozen clock at 0.8 ms per outer and 0.1 ms per inner iteration: 5 outer
        # (0.8 * 5 / 0.8) of floor((0.8 * 5 / 0.1 - 3) / 5) - 1 = 6 inner iterations.
        preset(solver.qp.hard_solver, outer_ms=0.8, inner_ms=0.1)
        sol = solver.solve(stage)
        assert solver.qp.hard_solver.qp.settings.max_iter == 5
        assert sol.status == "deadline" and sol.deadline_hit and not sol.converged
        assert sol.deadline_plan == "qp_iterate"
        assert np.all(np.abs(sol.u) <= 5.0)  # the acceleration box
        assert hard_violation(solver, stage, sol.u) <= HARD_FEASIBILITY_TOL  # torque rows
        assert np.any(sol.u != 0.0)  # not the warm start


def test_the_fallback_keeps_the_force_bound_before_the_merit(ctx: ControllerContext) -> None:
    # The wall 2 cm ahead, 0.5 N allowed. Of two plans that meet the hard rows, one that heads
    # for the target through the wall (a truncated QP's iterate, 5 % more) and one at rest
    # (the warm start), the first has the better merit but presses past the bound (in the model
    # the fallback judges by: the force rows linearised at the guess): the second is the plan.
    stage = make_stage(ctx, initial_penetration_m=-0.02)
    solver = SQPSolver(ctx, PROGRAMME, deadline_ms=5.0, clock=FrozenClock())
    solver.cold_start = False
    preset(solver.qp.hard_solver, outer_ms=0.8, inner_ms=0.1)
    first = solver.solve(stage)  # cut short; its iterate presses a little (< delta_f = 0.5 N)
    assert first.status == "deadline" and first.deadline_plan == "qp_iterate"
    lin = solver._lin  # the linearisation at the guess (zeros), its rows in the buffers
    pushing = np.clip(1.05 * first.u.reshape(-1), -5.0, 5.0)
    rest = np.zeros(10)
    assert solver._hard_violation(lin, pushing) <= HARD_FEASIBILITY_TOL
    assert solver._force_violation(lin, pushing) > PROGRAMME.force_tolerance_N
    assert solver._force_violation(lin, rest) == 0.0
    assert solver._model_merit(lin, stage, pushing) < solver._model_merit(lin, stage, rest)
    sol = solver._deadline_solution(lin, stage, 0.0, (None, pushing, None), rest)
    assert sol.deadline_plan == "warm_start"
    np.testing.assert_array_equal(sol.u.reshape(-1), rest)
    assert sol.deadline_peak_force_N == 0.0  # its first interval stays off the wall
    # Without the rest plan the pushing one is all there is but braking (at rest: u = 0).
    sol = solver._deadline_solution(lin, stage, 0.0, (None, None, None), pushing)
    assert sol.deadline_plan == "braking"


def test_the_braking_plan_stops_every_joint_within_the_box(ctx: ControllerContext) -> None:
    solver = SQPSolver(ctx, PROGRAMME)
    dq0 = np.array([0.9, -0.3])
    solver.predictor.set_stage(make_stage(ctx, dq0=dq0))
    u = solver.braking_plan().reshape(5, 2)
    # dt = 0.1 s, box 5 rad/s^2: 0.5 rad/s per step, so joint 0 needs two steps (-5, -4), joint 1
    # one (3); then both rest.
    np.testing.assert_allclose(u, [[-5.0, 3.0], [-4.0, 0.0], [0, 0], [0, 0], [0, 0]], atol=1e-12)
    _, dq = predict_states(
        solver.predictor.q0, dq0, u.reshape(-1), solver.predictor.matrices
    )  # Eq. 23
    np.testing.assert_allclose(dq[3:], 0.0, atol=1e-12)


def test_else_the_braking_plan_else_the_warm_start_clipped_to_the_box(
    ctx: ControllerContext,
) -> None:
    solver = SQPSolver(ctx, PROGRAMME, deadline_ms=5.0, clock=FrozenClock())
    solver.cold_start = False
    guess = np.full((5, 2), 7.0)  # outside the +-5 rad/s^2 box; clipped, it misses the torque rows
    # At rest the braking plan (u = 0, gravity held) meets the torque rows: it is the plan.
    stage = make_stage(ctx)
    assert hard_violation(solver, stage, np.full((5, 2), 5.0)) > HARD_FEASIBILITY_TOL
    preset(solver.qp.hard_solver, outer_ms=1.0)  # 5 iterations: the iterate misses the rows
    sol = solver.solve(stage, guess)
    assert sol.status == "deadline" and sol.deadline_plan == "braking"
    np.testing.assert_array_equal(sol.u, np.zeros((5, 2)))
    # At 30 rad/s braking takes more torque than the motors have: the warm start, clipped.
    stage = make_stage(ctx, dq0=(30.0, -30.0))
    solver.predictor.set_stage(stage)
    assert hard_violation(solver, stage, solver.braking_plan().reshape(5, 2)) > HARD_FEASIBILITY_TOL
    preset(solver.qp.hard_solver, outer_ms=1.0)
    sol = solver.solve(stage, guess)
    assert sol.status == "deadline" and sol.deadline_plan == "warm_start"
    np.testing.assert_array_equal(sol.u, np.full((5, 2), 5.0))


def test_sqp_mode_returns_its_current_guess(ctx: ControllerContext) -> None:
    stage = make_stage(ctx)
    for deadline_ms, qps in ((3.5, 1), (4.5, 2)):
        # 1 ms per reading: the deadline passes before the second QP (3.5 ms) or inside it
        # (4.5 ms: not one iteration left, ProxSuite not run).
        solver = SQPSolver(
            ctx, PROGRAMME, mode="sqp", deadline_ms=deadline_ms, clock=StepClock(1e-3)
        )
        solver.cold_start = False
        preset(solver.qp.hard_solver, outer_ms=1e-3)  # measured fast: the first QP runs whole
        sol = solver.solve(stage)
        assert sol.status == "deadline" and sol.deadline_plan == "sqp_guess"
        assert sol.sqp_iterations == qps and len(solver.step_norms) == 1
        assert hard_violation(solver, stage, sol.u) <= HARD_FEASIBILITY_TOL


def test_a_truncated_elastic_stage_returns_a_hard_feasible_plan(
    elastic_ctx: ControllerContext,
) -> None:
    stage = make_stage(elastic_ctx)
    full = SQPSolver(elastic_ctx, PROGRAMME, deadline_ms=None).solve(stage)
    assert full.active_slacks["image"] > 1.0  # the elastic stage's solution
    guess = np.full((5, 2), 5.0)  # in the box, but the first step's torque rows miss by ~4 N m
    probe = SQPSolver(elastic_ctx, PROGRAMME, deadline_ms=None)
    assert hard_violation(probe, stage, guess) > 1.0
    # 1 or 2 outer iterations do not solve this elastic QP (4 do, with the primal proximal
    # weight of qp.py): the stage is cut short.
    for outer_iterations in (1, 2):
        solver = SQPSolver(elastic_ctx, PROGRAMME, deadline_ms=5.0, clock=FrozenClock())
        solver.cold_start = False
        per = 5.0 / outer_iterations
        preset(solver.qp.elastic_solver, outer_ms=0.8 * per, inner_ms=0.1)
        sol = solver.solve(stage, guess)
        assert solver.qp.elastic_solver.n_solves == 1
        assert solver.qp.elastic_solver.qp.settings.max_iter == outer_iterations
        assert sol.status == "deadline" and sol.deadline_plan == "qp_iterate"
        assert np.all(np.abs(sol.u) <= 5.0)
        assert hard_violation(solver, stage, sol.u) <= HARD_FEASIBILITY_TOL


def test_a_generous_budget_gives_the_plans_of_no_budget(
    ctx: ControllerContext, elastic_ctx: ControllerContext
) -> None:
    for context in (ctx, elastic_ctx):
        for mode in ("rti", "sqp"):
            free = SQPSolver(context, PROGRAMME, mode=mode, deadline_ms=None)
            budget = SQPSolver(context, PROGRAMME, mode=mode, deadline_ms=1e6)
            guess = None
            for q0 in (Q_START, Q_START + 0.01, Q_START + 0.02):
                stage = make_stage(context, q0)
                a, b = free.solve(stage, guess), budget.solve(stage, guess)
                assert not b.deadline_hit and b.status == a.status
                np.testing.assert_array_equal(b.u, a.u)
                np.testing.assert_array_equal(b.torque_pred, a.torque_pred)
                assert b.qp_iterations == a.qp_iterations
                guess = a.u


def test_a_generous_budget_gives_the_closed_loop_of_no_budget() -> None:
    scenario = load_scenario(PAPER)
    logs = []
    for deadline_ms in (None, 1e6):
        ctrl = build_controller(
            scenario, params={"sqp": {"mode": "rti", "deadline_ms": deadline_ms}}
        )
        logs.append(simulate(scenario, ctrl, duration_s=0.8))  # into contact at ~0.69 s
    np.testing.assert_array_equal(logs[0].q, logs[1].q)
    np.testing.assert_array_equal(logs[0].tau_cmd_Nm, logs[1].tau_cmd_Nm)


# -- the controller's event and the parameter ------------------------------------------------


def observe(ctx: ControllerContext, t: float) -> Observation:
    return Observation(
        t_s=t,
        q=Q_START.copy(),
        dq=np.zeros(2),
        features_px=ctx.features.features(Q_START),
        camera_time_s=t,
        new_camera_frame=True,
        force_world_N=np.zeros(3),
        desired_features_px=ctx.desired_features_at(t),
        desired_position_world=np.array([1.5, 0.4, 0.0]),
        force_command_N=ctx.force_command.magnitude_N(t),
        force_direction_world=DIRECTION,
        phase="approach",
    )


def test_the_controller_reports_a_deadline_event(ctx: ControllerContext) -> None:
    # 1e-9 ms: over before the first QP (the linearisation alone takes longer), but for the
    # cold start (the first call's solve, COLD_START_BUDGET_MS).
    ctrl = ProposedMPC(ctx, MPCControllerParams(sqp=SQPSettings(deadline_ms=1e-9)))
    out = ctrl.step(observe(ctx, 0.0))
    assert ctrl.solution is not None and not ctrl.solution.deadline_hit
    assert "deadline_plan" not in out.info.get("events", {})
    out = ctrl.step(observe(ctx, 0.02))  # the next MPC call
    event = out.info["events"]
    assert event["kind"] == "mpc" and event["status"] == "deadline"
    assert event["deadline_plan"] == "warm_start" and event["solve_ms"] > 0.0
    assert ctrl.solution is not None and ctrl.solution.deadline_hit
    # The default budget on an easy step: no event.
    ctrl = ProposedMPC(ctx, MPCControllerParams(sqp=SQPSettings(deadline_ms=1e6)))
    out = ctrl.step(observe(ctx, 0.0))
    assert ctrl.solution is not None and not ctrl.solution.deadline_hit
    assert "deadline_plan" not in out.info.get("events", {})


def test_a_run_with_a_tiny_budget_completes_and_logs_deadline_events() -> None:
    scenario = load_scenario(PAPER)
    ctrl = build_controller(scenario, params={"sqp": {"deadline_ms": 1e-9}})
    log = simulate(scenario, ctrl, duration_s=0.2)
    deadline = [e for e in log.events if e.get("kind") == "mpc" and e["status"] == "deadline"]
    assert len(deadline) == 10  # every MPC call, 0 .. 0.2 s at 50 Hz, but the cold start at 0
    assert min(e["t_s"] for e in deadline) == pytest.approx(0.02)
    assert np.all(np.isfinite(log.q))


def test_the_parameter_is_parsed_and_checked() -> None:
    assert SQPSettings().deadline_ms is None  # off by default (docs/mpc.md, "Deadline")
    where = "controller.params.proposed"
    parsed = parse_params(MPCControllerParams, {"sqp": {"deadline_ms": 2}}, where=where)
    assert parsed.sqp.deadline_ms == 2.0
    off = parse_params(MPCControllerParams, {"sqp": {"deadline_ms": None}}, where=where)
    assert off.sqp.deadline_ms is None
    for bad in (-1.0, 0.0, "5 ms", True, float("inf")):
        with pytest.raises(ConfigError, match=r"sqp\.deadline_ms") as info:
            parse_params(MPCControllerParams, {"sqp": {"deadline_ms": bad}}, where=where)
        assert info.value.key == f"{where}.sqp.deadline_ms"
    assert replace(SQPSettings(), deadline_ms=None).deadline_ms is None


def test_a_bad_value_in_a_scenario_names_the_key(write_scenario) -> None:
    path = write_scenario({"controller.params.proposed.sqp.deadline_ms": -5})
    scenario = load_scenario(path)
    with pytest.raises(ConfigError, match=r"controller\.params\.proposed\.sqp\.deadline_ms"):
        build_controller(scenario)
    tiny = load_scenario(write_scenario({"controller.params.proposed.sqp.deadline_ms": 0.05}))
    ctrl = build_controller(tiny)
    assert isinstance(ctrl, ProposedMPC) and ctrl.params.sqp.deadline_ms == 0.05


def test_the_work_after_the_qp_is_reserved_from_its_budget(ctx: ControllerContext) -> None:
    stage = make_stage(ctx)
    # 0.1 ms per clock reading: the step reads the clock once after its QP's end and once at its
    # return, so the measured work after the QP is 0.1 ms: the first measurement, taken whole
    # (it replaces the prior, the work before the QP).
    solver = SQPSolver(ctx, PROGRAMME, deadline_ms=1e3, clock=StepClock(1e-4))
    assert solver.after_qp_ms == 0.0
    solver.solve(stage)
    assert solver.after_qp_ms == pytest.approx(0.1)
    solver.after_qp_ms = 0.5  # slower than the next step's: moved down by a quarter
    solver.solve(stage)
    assert solver.after_qp_ms == pytest.approx(0.5 + 0.25 * (0.1 - 0.5))
    solver.after_qp_ms = 0.01  # faster: the next step's is taken whole
    solver.solve(stage)
    assert solver.after_qp_ms == pytest.approx(0.1)
    assert solver._qp_deadline(1.0) == pytest.approx(1.0 - 1e-3 * solver.after_qp_ms)
    assert solver._qp_deadline(None) is None
    free = SQPSolver(ctx, PROGRAMME, deadline_ms=None, clock=StepClock(1e-4))
    free.solve(stage)
    assert free.after_qp_ms == 0.0  # nothing measured without a deadline


def test_a_solve_cut_short_hands_its_progress_to_the_next_call(ctx: ControllerContext) -> None:
    stage = make_stage(ctx)
    guess = np.full((5, 2), 7.0)  # outside the box: clipped, it misses the torque rows
    solver = SQPSolver(ctx, PROGRAMME, deadline_ms=5.0, clock=FrozenClock())
    solver.cold_start = False
    preset(solver.qp.hard_solver, outer_ms=1.0, inner_ms=0.2)  # 4 outer of 3 inner: cut short
    sol = solver.solve(stage, guess)
    assert sol.status == "deadline" and sol.deadline_plan == "braking"  # at rest: u = 0
    # The truncated QP's iterate (clipped to the box), not the returned plan, is where the
    # next call starts: repeated calls from it converge, from the warm start they would not.
    iterate = np.clip(solver.qp.hard_solver.qp.results.x, -5.0, 5.0).reshape(5, 2)
    assert sol.continuation_u is not None
    np.testing.assert_array_equal(sol.continuation_u, iterate)
    assert not np.array_equal(sol.continuation_u, sol.u)
    free = SQPSolver(ctx, PROGRAMME, deadline_ms=None).solve(stage)
    assert free.continuation_u is None
    # The controller shifts the continuation, not the plan, into the next call's guess.
    guesses: list[np.ndarray | None] = []
    ctrl = ProposedMPC(ctx, on_step=lambda step: guesses.append(step.initial_guess))
    ctrl.step(observe(ctx, 0.0))
    ctrl.solution = replace(ctrl.solution, continuation_u=sol.continuation_u)
    ctrl.step(observe(ctx, 0.02))  # the next MPC call (50 Hz)
    dt = ctrl.params.prediction_dt_s
    np.testing.assert_array_equal(guesses[-1], shift_plan(sol.continuation_u, 0.02, dt))


def test_the_cold_start_is_not_cut_short(ctx: ControllerContext) -> None:
    # The first solve after construction and after reset() has COLD_START_BUDGET_MS, whatever
    # deadline_ms; the next one has deadline_ms (here 5 ms at 1 ms per outer iteration of 3
    # inner ones on a frozen clock: 4 outer iterations, not enough from a guess outside the box).
    stage = make_stage(ctx)
    guess = np.full((5, 2), 7.0)
    solver = SQPSolver(ctx, PROGRAMME, deadline_ms=5.0, clock=FrozenClock())
    for _ in range(2):
        assert solver.cold_start
        preset(solver.qp.hard_solver, outer_ms=1.0, inner_ms=0.2)
        cold = solver.solve(stage, guess)
        assert not cold.deadline_hit and cold.status == "rti"
        assert solver.qp.hard_solver.qp.settings.max_iter == solver.qp.hard_solver.max_iterations
        assert not solver.cold_start
        preset(solver.qp.hard_solver, outer_ms=1.0, inner_ms=0.2)
        warm = solver.solve(stage, guess)
        assert warm.deadline_hit and warm.status == "deadline"
        solver.reset()
    assert COLD_START_BUDGET_MS >= 1e3


def test_the_controller_asks_for_the_stop_after_solves_that_press_past_the_bound(
    ctx: ControllerContext,
) -> None:
    # The solver's solutions marked as cut short with a plan whose first interval peaks at
    # 1.0 or 0.1 N, at rest out of contact before the force command (force rows' bound
    # 0.5 - 0.2 = 0.3 N, delta_f = 0.5 N: 1.0 N is a fault, 0.1 N is not): the request comes
    # at the second unsafe solve in a row (deadline_stop_solves = 2), not before; never with
    # null.
    requests = {}
    for limit, expected in ((2, [False, False, False, True, True]), (None, [False] * 5)):
        ctrl = ProposedMPC(ctx, MPCControllerParams(deadline_stop_solves=limit))
        real = ctrl.solver.solve
        excess = iter([1.0, 0.1, 1.0, 1.0, 1.0])

        def cut(stage, guess=None, real=real, excess=excess):
            sol = real(stage, guess)
            return replace(
                sol, status="deadline", deadline_hit=True, deadline_peak_force_N=next(excess)
            )

        ctrl.solver.solve = cut  # type: ignore[method-assign]
        outs = [ctrl.step(observe(ctx, 0.02 * k)) for k in range(5)]
        assert [STOP_REQUEST in out.info for out in outs] == expected
        requests[limit] = [out.info.get(STOP_REQUEST) for out in outs]
    assert requests[2][3].startswith("2 MPC solves in a row cut short by sqp.deadline_ms")
    assert requests[2][4].startswith("3 MPC solves in a row")


def test_the_stop_parameter_is_checked() -> None:
    where = "controller.params.proposed"
    assert MPCControllerParams().deadline_stop_solves == 3
    off = parse_params(MPCControllerParams, {"deadline_stop_solves": None}, where=where)
    assert off.deadline_stop_solves is None
    with pytest.raises(ConfigError, match="deadline_stop_solves"):
        parse_params(MPCControllerParams, {"deadline_stop_solves": 0}, where=where)
