"""The hard stage's row screening (ScreenedQPSolver, SQPSettings.row_screening)."""

from __future__ import annotations

import numpy as np
import pytest
from paper_case import paper_context, paper_features
from test_mpc_variables import random_soft_qp, sqp_plans

from vampc.controllers.mpc.problem import (
    AUTO_SCREENING_MIN_ROWS,
    MPCProgramme,
    SQPSettings,
    resolve_row_screening,
)
from vampc.controllers.mpc.qp import INFINITY, ProxQPSolver, QPProblem, ScreenedQPSolver, SoftQP
from vampc.controllers.mpc.screening import SCREENING_MARGIN, working_set_capacities
from vampc.controllers.mpc.sqp import SQPSolver
from vampc.errors import ConfigError
from vampc.model.robot import RobotModel

EPS = 1e-9


def many_row_qp(seed: int, n: int = 12, r: int = 300, binding: int = 6) -> QPProblem:
    """A strictly convex QP of ``r`` unit-norm rows, most far from their bounds at 0, whose
    unconstrained minimiser violates ``binding`` of them (and leaves the rest inside)."""
    rng = np.random.default_rng(seed)
    qp = QPProblem.zeros(n, r)
    m = rng.normal(size=(n, n))
    qp.H[:] = m @ m.T + np.eye(n)
    x_free = rng.normal(size=n)
    x_free *= 2.0 / np.linalg.norm(x_free)
    qp.g[:] = -qp.H @ x_free
    rows = rng.normal(size=(r, n))
    rows /= np.linalg.norm(rows, axis=1)[:, None]
    qp.C[:] = rows
    value = rows @ x_free
    qp.u[:] = np.abs(value) + 1.0 + rng.random(r)  # far at 0 and at x_free
    qp.l[:] = -qp.u
    cut = np.argsort(-value)[:binding]  # the rows x_free goes furthest along: bounds below it
    qp.u[cut] = 0.5 * value[cut]
    qp.l[rng.random(r) < 0.3] = -INFINITY
    qp.l_box[:], qp.u_box[:] = -10.0, 10.0
    return qp


def full_solver(n: int, r: int) -> ProxQPSolver:
    return ProxQPSolver(n, r, eps_abs=EPS, max_iterations=1000)


def seeded(full: ProxQPSolver) -> ScreenedQPSolver:
    """A screened solver past its first solve (which takes every row), on a QP of the same
    size where no row binds: no row active to start the next solve from."""
    screened = ScreenedQPSolver(full)
    easy = many_row_qp(99, n=full.n_variables, r=full.n_in, binding=0)
    first = screened.solve(easy, np.zeros(full.n_variables))
    assert first.solved and screened.rows_last == full.n_in and full.n_solves == 1
    assert not np.any(np.abs(first.z) > 0.0)
    return screened


def test_the_first_solve_takes_every_row_and_a_reset_again() -> None:
    qp = many_row_qp(0)
    full = full_solver(12, 300)
    screened = ScreenedQPSolver(full)
    res = screened.solve(qp, np.zeros(12))
    assert res.solved and screened.rows_last == 300 and full.n_solves == 1
    screened.solve(qp, np.zeros(12))
    assert screened.rows_last < 40 and full.n_solves == 1
    screened.reset()
    screened.solve(qp, np.zeros(12))
    assert screened.rows_last == 300 and full.n_solves == 2


def objective(qp: QPProblem, x: np.ndarray) -> float:
    return float(0.5 * x @ qp.H @ x + qp.g @ x)


def violation(qp: QPProblem, x: np.ndarray) -> float:
    v = qp.C @ x
    return float(max(0.0, np.max(v - qp.u), np.max(qp.l - v)))


def reference(qp: QPProblem, z: np.ndarray) -> np.ndarray:
    """The QP's minimiser from its active rows (``|z| > 1e-6``, at the nearer bound): KKT."""
    active = np.flatnonzero(np.abs(z) > 1e-6)
    a = qp.C[active]
    near_upper = z[active] > 0.0
    b = np.where(near_upper, qp.u[active], qp.l[active])
    k = active.shape[0]
    kkt = np.block([[qp.H, a.T], [a, np.zeros((k, k))]])
    return np.linalg.solve(kkt, np.concatenate([-qp.g, b]))[: qp.H.shape[0]]


@pytest.mark.parametrize("seed", range(4))
def test_screened_solve_is_the_full_solve_on_far_fewer_rows(seed: int) -> None:
    qp = many_row_qp(seed)
    full = full_solver(12, 300).solve(qp, np.zeros(12))
    screened = seeded(full_solver(12, 300))
    res = screened.solve(qp, np.zeros(12))
    assert full.solved and res.solved
    # ProxSuite meets complementarity to about mu_in |z| only (its test is on the primal and
    # dual residuals): both solutions are within 1e-3 of the exact one, whose active rows
    # both find.
    exact = reference(qp, full.z)
    np.testing.assert_array_equal(np.abs(res.z) > 1e-6, np.abs(full.z) > 1e-6)
    np.testing.assert_allclose(full.x, exact, atol=1e-3)
    np.testing.assert_allclose(res.x, exact, atol=1e-3)
    assert violation(qp, res.x) <= 1e-9 and violation(qp, exact) <= 1e-9
    assert objective(qp, res.x) <= objective(qp, exact) + 1e-3 * abs(objective(qp, exact))
    assert 0 < screened.rows_last <= 40  # of 300
    # The x_free start of the first round leaves the binding rows out: found and solved again.
    assert screened.rounds_last >= 2
    assert res.primal_residual <= 1e-8
    assert res.z.shape == (300,) and np.count_nonzero(np.abs(res.z) > 1e-6) >= 1


def test_a_second_solve_starts_from_the_previous_active_rows() -> None:
    qp = many_row_qp(1)
    screened = seeded(full_solver(12, 300))
    first = screened.solve(qp, np.zeros(12))
    assert screened.rounds_last >= 2
    again = screened.solve(qp, np.zeros(12))  # same start, but W now holds the active rows
    assert screened.rounds_last == 1 and again.solved
    np.testing.assert_allclose(again.x, first.x, atol=1e-3)
    assert violation(qp, again.x) <= 1e-9


def test_rows_within_the_margin_of_the_start_are_screened_in() -> None:
    qp = many_row_qp(2, binding=0)  # nothing binds: the minimiser is inside every row
    start = np.zeros(12)
    near = np.array([3, 77, 150])
    qp.u[near] = qp.C[near] @ start + 0.5 * SCREENING_MARGIN
    qp.l[near] = -INFINITY
    screened = seeded(full_solver(12, 300))
    screened.solve(qp, start)
    assert screened.rows_last == near.shape[0] and screened.rounds_last == 1


def test_a_working_set_of_more_than_half_the_rows_is_solved_by_the_full_solver() -> None:
    qp = many_row_qp(3, r=40, binding=0)
    qp.u[:] = qp.C @ np.zeros(12) + 0.5 * SCREENING_MARGIN  # every row near at the start
    full = full_solver(12, 40)
    screened = seeded(full)
    res = screened.solve(qp, np.zeros(12))
    assert screened.rows_last == 40 and full.n_solves == 2 and res.solved
    assert screened.capacities == (20, 10) == working_set_capacities(40)
    assert working_set_capacities(758) == (379, 190, 95, 48, 24, 12)
    assert working_set_capacities(15) == (8,) and working_set_capacities(14) == ()


def test_a_past_deadline_returns_the_start_unsolved() -> None:
    qp = many_row_qp(0)
    screened = seeded(full_solver(12, 300))
    start = np.full(12, 0.01)
    res = screened.solve(qp, start, deadline_s=screened.clock() - 1.0)
    assert res.deadline_hit and res.status == "deadline"
    np.testing.assert_array_equal(res.x, start)


def wide_soft_qp(seed: int, penalty: float, variables: bool, screening: bool) -> SoftQP:
    """``random_soft_qp`` with 200 rows, 90 % of them 100 times wider (far from binding)."""
    qp = random_soft_qp(seed, 2, 4, 0.1, penalty, variables, screening=screening, rows=200)
    wide = np.random.default_rng(seed + 100).random(200) < 0.9
    qp.lower[wide] *= 100.0
    qp.upper[wide] *= 100.0
    return qp


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("penalty", [1e3, 1e-2])
@pytest.mark.parametrize("variables", [False, True])
def test_soft_qp_screened_has_the_unscreened_solution(
    seed: int, penalty: float, variables: bool
) -> None:
    # rho 1e-2: the hard stage's multipliers exceed it and the elastic stages relax rows.
    a = wide_soft_qp(seed, penalty, variables, screening=False).solve(initial_u=np.zeros(8))
    qp = wide_soft_qp(seed, penalty, variables, screening=True)
    assert qp.screening is not None and qp.screening.full is qp.hard_solver
    qp.solve(initial_u=np.zeros(8))  # the first solve takes every row
    assert qp.screening.rows_last == qp.hard.n_in
    b = qp.solve(initial_u=np.zeros(8))  # from the first one's active rows
    assert qp.screening.rows_last < qp.hard.n_in / 2  # screened
    assert b.elastic == a.elastic
    np.testing.assert_allclose(b.u, a.u, atol=1e-6)
    np.testing.assert_allclose(b.row_slack, a.row_slack, atol=1e-6)


def test_row_screening_setting_is_checked() -> None:
    with pytest.raises(ConfigError, match="row_screening"):
        SQPSettings(row_screening="sometimes")  # type: ignore[arg-type]


@pytest.mark.parametrize("rows", [0, 64, 127, 128, 196, 837])
def test_auto_screens_from_128_rows_on(rows: int) -> None:
    assert AUTO_SCREENING_MIN_ROWS == 128
    assert resolve_row_screening("auto", rows) == (rows >= 128)
    assert resolve_row_screening("on", rows) and not resolve_row_screening("off", rows)
    assert SQPSettings().row_screening == "auto"


@pytest.mark.parametrize("horizon", [6, 20])
def test_sqp_screened_solves_the_same_programme(two_link: RobotModel, horizon: int) -> None:
    (off, plan), (on, screened) = sqp_plans(two_link, horizon, "row_screening", ("off", "on"))
    assert off.qp.screening is None and on.qp.screening is not None
    np.testing.assert_allclose(screened, plan, atol=1e-5)


@pytest.mark.parametrize(("horizon", "screened"), [(6, False), (20, True)])
def test_auto_screens_the_long_horizon_only_on_the_two_link_arm(
    two_link: RobotModel, horizon: int, screened: bool
) -> None:
    ctx = paper_context(two_link, paper_features(two_link))
    prog = MPCProgramme(horizon_steps=horizon, control_horizon_steps=horizon - 1)
    solver = SQPSolver(ctx, prog)
    rows = solver.qp.hard.n_in
    assert (rows >= AUTO_SCREENING_MIN_ROWS) == screened
    assert (solver.qp.screening is not None) == screened


def test_a_round_out_of_iterations_is_solved_on_every_row() -> None:
    # The working-set QP capped at one outer iteration runs out of them: the same start on
    # every row (as unscreened), whose result covers every row.
    qp = many_row_qp(0)
    screened = seeded(ProxQPSolver(12, 300, eps_abs=EPS, max_iterations=1000))
    full = screened.full
    full.max_iterations = 1  # the working-set solvers are made with it: none made yet
    res = screened.solve(qp, np.zeros(12))
    assert screened.rows_last == 300 and full.n_solves == 2 and screened.rounds_last == 1
    assert res.z.shape == (300,)
    assert res.iterations > full.qp.results.info.iter  # the working set's round, then every row
    full.max_iterations = 1000
    again = screened.solve(qp, np.zeros(12))
    assert again.solved and violation(qp, again.x) <= 1e-9
