"""The ProxSuite SQP: QP reuse and warm start, convergence to the NLP optimum, slacks, errors."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from paper_case import DIRECTION, Q_P1, Q_START, paper_context, paper_features
from scipy.optimize import minimize
from ur5_case import ur5_eye_to_hand_features

from vampc.controllers.base import ControllerContext
from vampc.controllers.mpc.problem import (
    MPCProgramme,
    MPCSolver,
    MPCStage,
    SQPSettings,
    check_stage,
    shift_plan,
)
from vampc.controllers.mpc.qp import ProxQPSolver, QPProblem, SoftQP, proxqp
from vampc.controllers.mpc.sqp import SQPSolver
from vampc.controllers.mpc.substeps import force_substep_schedule
from vampc.errors import ConfigError, ControllerError, SolverError
from vampc.model.contact import ContactPlane, Environment
from vampc.model.features import PointFeatures
from vampc.model.robot import RobotModel

#: The proposed controller's programme with the torque rows at the limits themselves
#: (m_T = m_T' = 0).
PROGRAMME = MPCProgramme(torque_margin_Nm=0.0, torque_margin_beyond_first_Nm=0.0)


def make_context(robot: RobotModel, features: PointFeatures, **overrides) -> ControllerContext:
    if "target_q" in overrides:
        target = features.features(overrides.pop("target_q"))
        overrides["desired_features_at"] = lambda t: target
    return paper_context(robot, features, **overrides)


def make_stage(ctx: ControllerContext, q0, dq0=None, n_p: int = 6, t_s: float = 0.0) -> MPCStage:
    dq0 = np.zeros(ctx.robot.n) if dq0 is None else dq0
    return MPCStage(
        t_s=t_s,
        q0=np.asarray(q0, dtype=float),
        dq0=np.asarray(dq0, dtype=float),
        features_px=ctx.features.features(q0),
        force_world_N=np.zeros(3),
        force_direction_world=DIRECTION,
        reference_features_px=np.tile(ctx.desired_features_at(t_s), (n_p, 1)),
        force_upper_N=np.full(n_p, 0.5),
    )


@pytest.fixture(scope="module")
def two_link_ctx(two_link: RobotModel) -> ControllerContext:
    return make_context(two_link, paper_features(two_link))


def exact_nlp(solver: SQPSolver, stage: MPCStage):
    """Cost and constraint functions of the programme (no slacks) for SciPy."""
    pred = solver.predictor
    buf = pred.allocate()

    def lin(u):
        pred.set_stage(stage)
        return pred.linearise(np.asarray(u, dtype=float), buf)

    def cost(u):
        return solver._cost(lin(u), stage)

    def constraints(u):
        ln = lin(u)
        out = []
        for c in solver.constraints:
            if c.n_rows == 0:
                continue
            rows = c.linearise(ln, stage)
            for v, lo, up in zip(rows.value, rows.lower, rows.upper, strict=True):
                if np.isfinite(up):
                    out.append(up - v)
                if np.isfinite(lo):
                    out.append(v - lo)
        return np.array(out)

    return cost, constraints


def assert_within_qp_tolerance(solver: SQPSolver, stage: MPCStage, u: np.ndarray) -> None:
    """Every row and the box hold at ``u`` to within the QP's tolerance, row by row.

    ProxSuite solves the rows scaled to unit norm (``G_r / ||G_r||``) to ``eps_abs``, so a row
    holds to ``eps_abs * ||G_r||`` in its own units and the box to ``eps_abs`` (rad/s^2); the
    SQP's last (full) step adds a linearisation error of the order of its squared length.
    """
    eps = solver.settings.qp_eps_abs
    pred = solver.predictor
    pred.set_stage(stage)
    lin = pred.linearise(np.asarray(u, dtype=float).reshape(-1).copy(), pred.allocate())
    box_excess = np.maximum(lin.u_flat - solver._box_upper, solver._box_lower - lin.u_flat)
    assert np.max(box_excess, initial=0.0) <= eps
    for c in solver.constraints:
        if c.n_rows == 0:
            continue
        rows = c.linearise(lin, stage)
        bound = eps * np.maximum(np.linalg.norm(rows.jacobian, axis=1), 1.0) + 1e-9
        excess = rows.violation() - bound
        assert np.max(excess, initial=-1.0) <= 0.0, (c.family, float(np.max(rows.violation())))


def test_solver_implements_the_protocol(two_link_ctx: ControllerContext) -> None:
    solver = SQPSolver(two_link_ctx, PROGRAMME, mode="sqp", deadline_ms=None)
    assert isinstance(solver, MPCSolver)
    assert solver.name == "proxsuite" and solver.mode == "sqp"
    with pytest.raises(ControllerError, match="unknown SQP option"):
        SQPSolver(two_link_ctx, PROGRAMME, mode="sqp", deadline_ms=None, tolerance=1.0)
    assert SQPSolver(two_link_ctx, PROGRAMME).mode == "rti"  # the default, as in the controller
    with pytest.raises(ConfigError, match="'sqp' or 'rti'") as info:
        SQPSettings(mode="fast")  # type: ignore[arg-type]
    assert info.value.key == "mode"
    with pytest.raises(ConfigError, match="greater than or equal to 1") as info:
        SQPSolver(two_link_ctx, PROGRAMME, max_iterations=0)
    assert info.value.key == "max_iterations"


def test_sqp_converges_to_the_nlp_optimum(two_link_ctx: ControllerContext) -> None:
    solver = SQPSolver(
        two_link_ctx,
        PROGRAMME,
        mode="sqp",
        deadline_ms=None,
        step_tolerance_rad_s2=1e-6,
        max_iterations=30,
    )
    stage = make_stage(two_link_ctx, Q_START)
    sol = solver.solve(stage)
    assert sol.converged and sol.status == "converged"
    steps = solver.step_norms
    assert steps[-1] < 1e-6
    assert steps[-1] < steps[0] and steps[-2] < steps[0]
    # The torque limit is active (the unconstrained optimum would need > 20 N m).
    assert np.max(np.abs(sol.torque_pred)) == pytest.approx(20.0, abs=1e-5)
    # Brute force on the same programme: SciPy SLSQP with numerical gradients.
    cost, constraints = exact_nlp(solver, stage)
    box = [(-5.0, 5.0)] * solver.n_u
    ref = minimize(
        lambda u: 1e-6 * cost(u),  # scaled: J ~ 1e7
        np.zeros(solver.n_u),
        method="SLSQP",
        bounds=box,
        constraints=[{"type": "ineq", "fun": constraints}],
        options={"maxiter": 300, "ftol": 1e-12},
    )
    assert ref.success, ref.message
    assert sol.cost == pytest.approx(1e6 * ref.fun, rel=1e-6)
    np.testing.assert_allclose(sol.u.reshape(-1), ref.x, atol=2e-3)
    ev = solver.evaluate(stage, sol.u)
    assert ev.cost == pytest.approx(sol.cost)
    assert_within_qp_tolerance(solver, stage, sol.u)


def test_qp_is_allocated_once_and_warm_started(two_link_ctx: ControllerContext) -> None:
    solver = SQPSolver(two_link_ctx, PROGRAMME, mode="sqp", deadline_ms=None)
    hard, elastic = solver.qp.hard_solver.qp, solver.qp.elastic_solver.qp
    # Warm start from the SQP's current guess (primal); see docs/performance.md.
    assert hard.settings.initial_guess == proxqp.InitialGuess.WARM_START
    assert solver.qp.hard_solver.warm_start == "primal"
    stage = make_stage(two_link_ctx, Q_START)
    first = solver.solve(stage)
    n_solves = solver.qp.hard_solver.n_solves
    again = solver.solve(stage, first.u)
    assert solver.qp.hard_solver.qp is hard and solver.qp.elastic_solver.qp is elastic
    assert solver.qp.hard_solver.n_solves > n_solves
    assert again.sqp_iterations <= 2 and again.qp_iterations <= first.qp_iterations
    np.testing.assert_allclose(again.u, first.u, atol=1e-3)
    # The row count is fixed at construction and does not change between solves.
    assert solver.qp.hard.C.shape == (solver.n_rows, solver.n_u)


def test_prox_qp_solver_checks_dimensions() -> None:
    qp = ProxQPSolver(2, 1)
    problem = QPProblem.zeros(2, 1)
    problem.H[:] = np.eye(2)
    problem.g[:] = (-1.0, -2.0)
    res = qp.solve(problem)
    assert res.solved and res.iterations >= 1
    np.testing.assert_allclose(res.x, [1.0, 2.0], atol=1e-6)
    with pytest.raises(SolverError, match="do not match the allocated solver") as info:
        qp.solve(QPProblem.zeros(3, 1))
    assert info.value.status == "dimension_mismatch"


def test_soft_qp_relaxes_only_soft_rows() -> None:
    # min (u - 3)^2 s.t. u <= 1 (soft), box |u| <= 10: the slack pays rho = 10 per unit.
    qp = SoftQP(1, np.array([True]), slack_penalty=10.0)
    qp.H[:] = 2.0
    qp.g[:] = -6.0
    qp.G[:] = 1.0
    qp.upper[:] = 1.0
    qp.box_lower[:], qp.box_upper[:] = -10.0, 10.0
    res = qp.solve()
    # The multiplier of u <= 1 is 4 < rho: the hard solution is the L1 solution.
    assert not res.elastic and res.u[0] == pytest.approx(1.0, abs=1e-6)
    qp = SoftQP(1, np.array([True]), slack_penalty=2.0)
    qp.H[:], qp.g[:], qp.G[:], qp.upper[:] = 2.0, -6.0, 1.0, 1.0
    res = qp.solve()
    # rho = 2 < 4: the elastic QP trades violation for cost, u = 3 - rho/2 = 2.
    assert res.elastic and res.u[0] == pytest.approx(2.0, abs=1e-4)
    assert res.row_slack[0] == pytest.approx(1.0, abs=1e-4)
    # Infeasible hard rows: SolverError with the status.
    qp = SoftQP(1, np.array([False]), slack_penalty=1.0)
    qp.H[:], qp.G[:], qp.lower[:], qp.upper[:] = 2.0, 1.0, 20.0, 30.0
    qp.box_lower[:], qp.box_upper[:] = -10.0, 10.0
    with pytest.raises(SolverError, match="infeasible") as info:
        qp.solve()
    assert info.value.status in ("primal_infeasible", "max_iter_reached")
    assert "hard rows violated" in str(info.value)
    with pytest.raises(SolverError, match="slack_penalty must be > 0"):
        SoftQP(1, np.array([True]), slack_penalty=0.0)


def test_a_hard_stage_out_of_iterations_continues_when_no_slack_is_needed() -> None:
    # A random strictly convex QP with soft rows that bind (multipliers well below rho), which
    # the hard stage solves in 5 outer iterations from cold: capped at 3 it runs out with every
    # multiplier within the penalty, so it runs once more from its iterate (3 more) instead of
    # the elastic QP, and gives the uncapped hard stage's solution.
    rng = np.random.default_rng(1)
    n, r = 10, 20
    a = rng.standard_normal((n, n))
    g = rng.standard_normal(n) * 10.0
    rows = rng.standard_normal((r, n))

    def build(hard_cap: int) -> SoftQP:
        qp = SoftQP(n, np.ones(r, dtype=bool), slack_penalty=1e6, hard_max_iterations=hard_cap)
        qp.H[:] = a @ a.T + np.eye(n)
        qp.g[:] = g
        qp.G[:] = rows
        qp.upper[:] = 1.0
        qp.box_lower[:], qp.box_upper[:] = -10.0, 10.0
        return qp

    full = build(50)
    reference = full.solve()
    assert full.hard_solver.n_solves == 1 and full.hard_solver.qp.results.info.iter_ext > 3
    capped = build(3)
    res = capped.solve()
    # Two hard-stage solves (the capped one, its continuation), no elastic one.
    assert capped.hard_solver.n_solves == 2 and capped.elastic_solver.n_solves == 0
    assert reference.status == res.status == "solved"
    assert not reference.elastic and not res.elastic
    np.testing.assert_allclose(res.u, reference.u, atol=1e-5)
    # Rows no plan can meet in the box: the elastic stage runs after at most one continuation
    # (here one: 6 outer iterations leave the multipliers under rho = 1e6).
    qp = build(3)
    qp.lower[:] = 50.0
    qp.upper[:] = 60.0
    assert qp.solve().elastic and qp.hard_solver.n_solves == 2


def test_a_feasible_hard_stage_out_of_iterations_is_returned_not_made_elastic() -> None:
    # A Hessian of condition number 1e13 (eigenvalues 1e-6 to 1e7, as the 7-joint Panda's at
    # N = 20): ProxSuite meets the rows at once but its dual residual creeps, and the stage is
    # still out of iterations after its continuations. Its iterate meets every row: it is the
    # result (status max_iter_reached), not the elastic QP's start (which here runs 9e5
    # iterations and stops unsolved as well, on a slightly relaxed row).
    rng = np.random.default_rng(0)
    n, r = 40, 10
    basis, _ = np.linalg.qr(rng.standard_normal((n, n)))
    hessian = (basis * np.logspace(-6, 7, n)) @ basis.T
    rows = rng.standard_normal((r, n))
    qp = SoftQP(n, np.ones(r, dtype=bool), slack_penalty=1e6, eps_abs=1e-6)
    qp.H[:] = 0.5 * (hessian + hessian.T)
    qp.g[:] = rng.standard_normal(n) * 10.0
    qp.G[:] = rows
    qp.upper[:] = 1e3
    qp.box_lower[:], qp.box_upper[:] = -1e9, 1e9
    res = qp.solve()
    assert res.status == "max_iter_reached" and not res.elastic
    assert qp.hard_solver.n_solves >= 2 and qp.elastic_solver.n_solves == 0
    assert qp.hard_solver.qp.results.info.dua_res > 1e-6  # not solved: short of optimality
    assert np.max(rows @ res.u) <= 1e3 + 1e-6
    np.testing.assert_array_equal(res.row_slack, 0.0)


def test_soft_qp_penalises_each_row_with_its_own_rho() -> None:
    # min (u - 3)^2 + rho_a max(0, u) + rho_b max(0, u - 1) (rows u <= 0 and u <= 1, soft).
    def solve(penalty):
        qp = SoftQP(1, np.array([True, True]), slack_penalty=penalty)
        qp.H[:], qp.g[:], qp.G[:] = 2.0, -6.0, 1.0
        qp.upper[:] = [0.0, 1.0]
        qp.box_lower[:], qp.box_upper[:] = -10.0, 10.0
        return qp.solve()

    # One rho = 1 for both rows: 2 (u - 3) + 2 = 0, u = 2, slacks 2 and 1.
    res = solve(1.0)
    assert res.u[0] == pytest.approx(2.0, abs=1e-4)
    np.testing.assert_allclose(res.row_slack, [2.0, 1.0], atol=1e-4)
    # rho_b = 100: u > 1 costs more than it gains (2 (1 - 3) + 1 + 100 > 0), u < 1 gains less
    # than it costs (2 (1 - 3) + 1 < 0): u = 1, only the cheap row is violated.
    res = solve(np.array([1.0, 100.0]))
    assert res.u[0] == pytest.approx(1.0, abs=1e-4)
    np.testing.assert_allclose(res.row_slack, [1.0, 0.0], atol=1e-4)
    with pytest.raises(SolverError, match=r"shape \(2,\)"):
        SoftQP(1, np.array([True, True]), slack_penalty=np.ones(3))
    with pytest.raises(SolverError, match="slack_penalty must be > 0"):
        SoftQP(1, np.array([True, True]), slack_penalty=np.array([1.0, 0.0]))
    # A hard row's entry is not used (it has no slack).
    SoftQP(1, np.array([False, True]), slack_penalty=np.array([0.0, 1.0]))


def test_torque_slacks_carry_their_own_penalty(two_link_ctx: ControllerContext) -> None:
    prog = MPCProgramme(slack_penalty=2.0, torque_slack_penalty_per_Nm=50.0)
    assert prog.family_slack_penalty("torque") == 50.0
    assert prog.family_slack_penalty("force") == prog.family_slack_penalty("image") == 2.0
    solver = SQPSolver(two_link_ctx, prog, mode="sqp", deadline_ms=None)
    stage = make_stage(two_link_ctx, Q_START)
    # Full acceleration: past the torque limit at the later steps, the image bound and more.
    ev = solver.evaluate(stage, np.full((5, 2), 5.0))
    assert (
        ev.l1_violation["torque"] > 1.0
        and sum(ev.l1_violation.values()) > ev.l1_violation["torque"]
    )
    others = sum(v for f, v in ev.l1_violation.items() if f != "torque")
    expected = ev.cost + 50.0 * ev.l1_violation["torque"] + 2.0 * others
    assert ev.merit == pytest.approx(expected, rel=1e-12)


def test_soft_qp_hands_proxsuite_unit_rows_and_finite_bounds() -> None:
    # Soft rows not contiguous, an all-zero row (not scaled), infinite and huge bounds.
    rng = np.random.default_rng(3)
    n, r = 4, 7
    soft = np.array([True, False, True, True, False, True, False])
    qp = SoftQP(n, soft, slack_penalty=50.0)
    a = rng.standard_normal((n, n))
    qp.H[:], qp.g[:] = a @ a.T + np.eye(n), rng.standard_normal(n)
    qp.G[:] = rng.standard_normal((r, n)) * np.array([1e-3, 1.0, 1e3, 1.0, 1.0, 10.0, 1.0])[:, None]
    qp.G[4] = 0.0
    qp.lower[:], qp.upper[:] = -1.0, 1.0
    qp.lower[1], qp.upper[4], qp.upper[0] = -np.inf, np.inf, 2e25
    qp.box_lower[:], qp.box_upper[:] = -np.inf, 3.0
    norm = np.linalg.norm(qp.G, axis=1)
    norm[4] = 1.0
    for force_elastic in (False, True):
        res = qp.solve(force_elastic=force_elastic)
        h = qp.hard
        assert h.H is qp.H and h.g is qp.g
        np.testing.assert_allclose(h.C, qp.G / norm[:, None], rtol=1e-15, atol=0.0)
        np.testing.assert_allclose(np.linalg.norm(h.C[[0, 1, 2, 3, 5, 6]], axis=1), 1.0)
        lower = np.maximum(qp.lower / norm, -1e20)
        upper = np.minimum(qp.upper / norm, 1e20)
        np.testing.assert_allclose(h.l, lower, rtol=1e-15, atol=0.0)
        np.testing.assert_allclose(h.u, upper, rtol=1e-15, atol=0.0)
        assert h.l[1] == -1e20 and h.u[4] == 1e20 and h.u[0] == 1e20
        np.testing.assert_array_equal(h.l_box, -1e20)
        np.testing.assert_array_equal(h.u_box, 3.0)
        if force_elastic:
            # Elastic rows: the hard rows, then each soft row's lower and upper side.
            e, hard_rows, soft_rows = qp.elastic, [1, 4, 6], [0, 2, 3, 5]
            np.testing.assert_array_equal(e.C[:3, :n], h.C[hard_rows])
            np.testing.assert_array_equal(e.C[3:7, :n], h.C[soft_rows])
            np.testing.assert_array_equal(e.C[7:, :n], h.C[soft_rows])
            np.testing.assert_array_equal(e.C[3:7, n:], np.diag(1.0 / norm[soft_rows]))
            np.testing.assert_array_equal(e.C[7:, n:], -np.diag(1.0 / norm[soft_rows]))
            np.testing.assert_array_equal(e.l[:7], np.concatenate([h.l[hard_rows], h.l[soft_rows]]))
            np.testing.assert_array_equal(e.u[:3], h.u[hard_rows])
            np.testing.assert_array_equal(e.u[7:], h.u[soft_rows])
            np.testing.assert_array_equal(e.l_box[:n], h.l_box)
            np.testing.assert_array_equal(e.H[:n, :n], qp.H)
        assert res.elastic == force_elastic and res.status == "solved"
        if not force_elastic:  # the solution of ProxSuite on the plainly built problem
            ref = ProxQPSolver(n, r).solve(
                QPProblem(qp.H.copy(), qp.g.copy(), qp.G / norm[:, None], lower, upper,
                          np.full(n, -1e20), np.full(n, 3.0))
            )  # fmt: skip
            np.testing.assert_allclose(res.u, ref.x, atol=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_soft_qp_hard_stage_solves_ill_conditioned_feasible_qps(seed: int) -> None:
    # A Panda's or one-point UR5's scaled Hessian: eigenvalues 1e-4 to 3e5 (features that leave
    # joints nearly free). The QP is feasible and its soft rows are inactive, so the hard stage
    # must solve it within its iteration cap (no elastic stage). With ProxSuite's default
    # proximal weight rho = 1e-6 about half of these went to the elastic stage (cap reached).
    rng = np.random.default_rng(seed)
    n, r = 30, 40
    basis, _ = np.linalg.qr(rng.standard_normal((n, n)))
    eig = np.logspace(-4, 5.5, n)
    h = (basis * eig) @ basis.T
    u_free = basis @ (5.0 * rng.standard_normal(n) / np.sqrt(1.0 + 1e-4 * eig))
    soft = np.arange(r) >= 10
    qp = SoftQP(n, soft, slack_penalty=500.0, eps_abs=1e-6)
    qp.H[:], qp.g[:] = h, -h @ u_free
    qp.G[:] = rng.standard_normal((r, n))
    qp.upper[:] = qp.G @ u_free + 1.0
    qp.upper[:3] = qp.G[:3] @ u_free - 0.5  # three hard rows cut off the free optimum
    qp.box_lower[:], qp.box_upper[:] = -10.0, 10.0
    res = qp.solve(initial_u=np.zeros(n))
    assert not res.elastic and res.status == "solved"
    # The optimum of the same QP solved to 1e-10 with no iteration cap.
    exact = ProxQPSolver(n, r, eps_abs=1e-10, max_iterations=100_000)
    norm = np.linalg.norm(qp.G, axis=1)
    ref = exact.solve(
        QPProblem(
            H=h, g=qp.g.copy(), C=qp.G / norm[:, None], l=np.full(r, -1e20),
            u=qp.upper / norm, l_box=qp.box_lower.copy(), u_box=qp.box_upper.copy(),
        )
    )  # fmt: skip
    assert ref.solved
    np.testing.assert_allclose(res.u, ref.x, atol=1e-2)


def test_infeasible_image_bound_activates_the_image_slack(two_link: RobotModel) -> None:
    feats = paper_features(two_link)
    # v0 = 433 px at the start; an upper bound of 300 px cannot be met at step 1.
    ctx = make_context(two_link, feats, image_upper_px=np.array([1280.0, 300.0]))
    solver = SQPSolver(ctx, PROGRAMME, mode="sqp", deadline_ms=None)
    sol = solver.solve(make_stage(ctx, Q_START))
    assert sol.active_slacks["image"] > 1.0
    assert sol.active_slacks["terminal"] == pytest.approx(0.0, abs=1e-6)
    assert np.all(np.abs(sol.u) <= 5.0 + 1e-9)
    assert np.max(np.abs(sol.torque_pred[0])) <= 20.0 + 1e-6  # hard rows still hold
    assert solver.qp.elastic_solver.n_solves >= 1


def test_infeasible_hard_torque_rows_raise(two_link: RobotModel) -> None:
    # Gravity needs (12.6, 3.9) N m at q(0); holding both within 0.5 N m would need |u_2| ~ 25.
    ctx = make_context(two_link, paper_features(two_link), torque_limit_Nm=np.full(2, 0.5))
    solver = SQPSolver(ctx, PROGRAMME, mode="sqp", deadline_ms=None)
    with pytest.raises(SolverError, match="hard constraints") as info:
        solver.solve(make_stage(ctx, Q_START))
    assert info.value.status is not None


def test_classical_ignores_the_torque_limit(two_link_ctx: ControllerContext) -> None:
    classical = SQPSolver(
        two_link_ctx,
        replace(PROGRAMME, torque_limits=False, force_limit=False),
        mode="sqp",
        deadline_ms=None,
    )
    assert "torque" not in classical.families and "force" not in classical.families
    sol = classical.solve(make_stage(two_link_ctx, Q_START))
    ev = SQPSolver(two_link_ctx, PROGRAMME, mode="sqp", deadline_ms=None).evaluate(
        make_stage(two_link_ctx, Q_START), sol.u
    )
    assert ev.violations["torque"] > 1.0  # what the proposed MPC prevents


def test_rti_runs_exactly_one_qp(two_link_ctx: ControllerContext) -> None:
    solver = SQPSolver(two_link_ctx, PROGRAMME, mode="rti")
    stage = make_stage(two_link_ctx, Q_START)
    before = solver.qp.hard_solver.n_solves + solver.qp.elastic_solver.n_solves
    sol = solver.solve(stage)
    after = solver.qp.hard_solver.n_solves + solver.qp.elastic_solver.n_solves
    assert sol.status == "rti" and sol.sqp_iterations == 1
    assert 1 <= after - before <= 2  # one QP (its hard stage, plus the elastic stage if needed)
    # Repeated RTI calls on the same stage converge to the SQP solution.
    u = sol.u
    for _ in range(15):
        u = solver.solve(stage, u).u
    ref = SQPSolver(
        two_link_ctx, PROGRAMME, mode="sqp", deadline_ms=None, step_tolerance_rad_s2=1e-7
    ).solve(stage)
    np.testing.assert_allclose(u, ref.u, atol=1e-4)


def test_rti_is_the_first_full_sqp_step(two_link_ctx: ControllerContext) -> None:
    """The lean RTI path gives the plan of one full SQP step from the same guess (in contact)."""
    rti = SQPSolver(two_link_ctx, PROGRAMME, mode="rti")
    one_step = SQPSolver(two_link_ctx, PROGRAMME, mode="sqp", max_iterations=1, line_search=False)
    stage = replace(
        make_stage(two_link_ctx, Q_P1, dq0=np.array([0.1, -0.05])),
        force_world_N=8.0 * DIRECTION,  # in contact: the force and J^T f terms are active
    )
    guess = np.tile([0.5, -0.5], (PROGRAMME.control_horizon_steps, 1))
    a = rti.solve(stage, guess)
    b = one_step.solve(stage, guess)
    assert a.status == "rti" and b.sqp_iterations == 1
    assert a.qp_solve_time_ms > 0.0 and a.solve_time_ms >= a.qp_solve_time_ms
    np.testing.assert_allclose(a.u, b.u, rtol=0.0, atol=1e-12)
    # q and dq are exact (Eq. 23); the rest is the linearised prediction, O(step^2) from b's.
    np.testing.assert_allclose(a.q_pred, b.q_pred, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(a.dq_pred, b.dq_pred, rtol=0.0, atol=1e-12)
    assert a.active_slacks.keys() == b.active_slacks.keys()
    # The reported cost is the Gauss-Newton model of Eq. 21 at the plan: J of the prediction.
    e = a.s_pred[1:] - stage.reference_features_px
    model = PROGRAMME.q_x * np.sum(e * e) + PROGRAMME.q_u * np.sum(a.u * a.u)
    assert a.cost == pytest.approx(model, rel=1e-9)


def test_shift_plan() -> None:
    u = np.arange(10.0).reshape(5, 2)
    np.testing.assert_allclose(shift_plan(u, 0.0, 0.1), u)
    one = shift_plan(u, 0.1, 0.1)
    np.testing.assert_allclose(one[:4], u[1:])
    np.testing.assert_allclose(one[4], u[4])  # the last input is held
    np.testing.assert_allclose(shift_plan(u, 0.02, 0.1)[0], 0.8 * u[0] + 0.2 * u[1])


def test_stage_and_plan_errors(two_link_ctx: ControllerContext) -> None:
    """Hand-built stages are checked by check_stage (the solver does not check them per call)."""
    solver = SQPSolver(two_link_ctx, PROGRAMME, mode="sqp", deadline_ms=None)
    stage = make_stage(two_link_ctx, Q_START)
    check_stage(stage, PROGRAMME, two_link_ctx)
    check_stage(stage, PROGRAMME)  # dimensions from the stage itself
    check_stage(replace(stage, force_upper_N=np.full(6, np.inf)), PROGRAMME)  # inf: no bound
    sub = force_substep_schedule(PROGRAMME).count
    check_stage(replace(stage, force_upper_substeps_N=np.full(sub, 0.5)), PROGRAMME)
    # The controller's contact estimate: any finite phi0 (< 0: a distance), a stiffness > 0.
    estimate = {"initial_penetration_m": -0.01, "contact_stiffness_N_per_m": np.float64(3e4)}
    check_stage(replace(stage, **estimate), PROGRAMME, two_link_ctx)
    check_stage(replace(stage, torque_offset_Nm=np.array([0.5, -1.0])), PROGRAMME, two_link_ctx)
    bad_stages = [
        ({"reference_features_px": np.zeros((5, 2))}, r"reference_features_px must have shape"),
        ({"reference_features_px": np.full((6, 2), np.nan)}, "reference_features_px must be fin"),
        ({"q0": np.zeros(3)}, r"q0 must have shape \(2,\), got \(3,\)"),
        ({"dq0": np.array([0.0, np.inf])}, "dq0 must be finite"),
        ({"features_px": np.zeros(4)}, r"features_px must have shape \(2,\)"),
        ({"force_world_N": np.zeros(2)}, r"force_world_N must have shape \(3,\)"),
        ({"force_direction_world": np.full(3, np.nan)}, "force_direction_world must be finite"),
        ({"force_upper_N": np.full(6, np.nan)}, "force_upper_N must not be NaN"),
        ({"force_upper_N": np.zeros(5)}, r"force_upper_N must have shape \(6,\)"),
        ({"force_upper_substeps_N": [1.0]}, r"force_upper_substeps_N must have shape \(6,\)"),
        ({"force_upper_substeps_N": np.full(sub, np.nan)}, "force_upper_substeps_N must not be"),
        ({"t_s": np.nan}, "t_s must be finite"),
        ({"initial_penetration_m": np.nan}, "initial_penetration_m must be a finite number"),
        ({"initial_penetration_m": -np.inf}, "initial_penetration_m must be a finite number"),
        ({"initial_penetration_m": "1e-3"}, "initial_penetration_m must be a finite number"),
        (
            {"contact_stiffness_N_per_m": 0.0},
            "contact_stiffness_N_per_m must be a finite number > 0",
        ),
        ({"contact_stiffness_N_per_m": -1e4}, "contact_stiffness_N_per_m must be a finite number"),
        ({"contact_stiffness_N_per_m": np.inf}, "contact_stiffness_N_per_m must be a finite numb"),
        ({"contact_stiffness_N_per_m": True}, "contact_stiffness_N_per_m must be a finite number"),
        ({"torque_offset_Nm": np.zeros(3)}, r"torque_offset_Nm must have shape \(2,\)"),
        ({"torque_offset_Nm": np.array([np.nan, 0.0])}, "torque_offset_Nm must be finite"),
    ]
    for change, match in bad_stages:
        with pytest.raises(ControllerError, match=match):
            check_stage(replace(stage, **change), PROGRAMME, two_link_ctx)
    # Without a context, the joint count comes from q0: a dq0 of another length is refused.
    with pytest.raises(ControllerError, match=r"dq0 must have shape \(2,\)"):
        check_stage(replace(stage, dq0=np.zeros(3)), PROGRAMME)
    with pytest.raises(ControllerError, match="initial_guess must have shape"):
        solver.solve(stage, np.zeros(3))
    with pytest.raises(ControllerError, match="plan must have shape"):
        solver.evaluate(stage, np.zeros(10))


def test_ur5_six_joints(ur5: RobotModel) -> None:
    feats = ur5_eye_to_hand_features(ur5)
    q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    target_q = q0 + np.array([0.15, -0.1, 0.1, 0.05, 0.0, 0.1])
    limits = ur5.limits
    ctx = make_context(
        ur5,
        feats,
        target_q=target_q,
        environment=Environment((ContactPlane((0.0, 0.0, 0.3), (0.0, 0.0, 1.0), 1e4, 0.57),)),
        torque_limit_Nm=np.array(limits.torque_limit_Nm),
        position_lower_rad=np.array(limits.position_lower_rad),
        position_upper_rad=np.array(limits.position_upper_rad),
        velocity_limit_rad_s=np.array(limits.velocity_limit_rad_s),
        image_lower_px=np.zeros(8),
        image_upper_px=np.tile([640.0, 480.0], 4),
    )
    solver = SQPSolver(ctx, PROGRAMME, mode="sqp", deadline_ms=None, max_iterations=20)
    stage = MPCStage(
        **{**make_stage(ctx, q0).__dict__, "force_direction_world": np.array([0.0, 0.0, -1.0])}
    )
    sol = solver.solve(stage)
    assert sol.u.shape == (5, 6) and sol.s_pred.shape == (7, 8) and sol.torque_pred.shape == (6, 6)
    assert sol.converged
    assert_within_qp_tolerance(solver, stage, sol.u)
    # Moves towards the target: the terminal error shrinks.
    e0 = np.linalg.norm(stage.features_px - stage.reference_features_px[-1])
    assert np.linalg.norm(sol.s_pred[-1] - stage.reference_features_px[-1]) < 0.5 * e0


def tight_sqp(ctx: ControllerContext, prog: MPCProgramme, **options: Any) -> SQPSolver:
    """The SQP iterated to 1e-7 rad/s^2, for comparisons with the IPOPT reference.

    Steps of 1e-7 rad/s^2 need QPs far tighter than the closed loop's default (1e-6 on unit rows
    leaves ~1e-4 N on the force rows, i.e. steps of ~3e-6 rad/s^2 of QP noise). ``options``:
    more SQP settings.
    """
    return SQPSolver(
        ctx,
        prog,
        mode="sqp",
        deadline_ms=None,
        step_tolerance_rad_s2=1e-7,
        max_iterations=30,
        qp_eps_abs=1e-9,
        **options,
    )


@pytest.mark.parametrize("programme", ["proposed", "classical"])
def test_sqp_matches_the_ipopt_reference(two_link_ctx: ControllerContext, programme: str) -> None:
    pytest.importorskip("casadi")
    from vampc.controllers.mpc.ipopt import IpoptSolver

    prog = MPCProgramme(torque_limits=programme == "proposed", force_limit=programme == "proposed")
    sqp = tight_sqp(two_link_ctx, prog)
    ipopt = IpoptSolver(two_link_ctx, prog)
    robot = two_link_ctx.robot
    # In contact at P1 with 8 N measured, moving into the wall, a 10 N bound (+ delta_f).
    q_wall = Q_P1
    dq_wall = np.linalg.solve(robot.ee_jacobian(q_wall)[:2], np.array([0.02, 0.01]))
    contact = MPCStage(
        **{
            **make_stage(two_link_ctx, q_wall, dq_wall).__dict__,
            "force_world_N": np.array([8.0, 0.0, 0.0]),
            "force_upper_N": np.full(6, 10.5),
        }
    )
    for stage in (make_stage(two_link_ctx, Q_START), contact):
        a, b = sqp.solve(stage), ipopt.solve(stage)
        assert a.converged and b.converged
        np.testing.assert_allclose(a.u, b.u, atol=1e-5)
        # In contact the force rows (grid points and sub-steps) are active with large
        # multipliers: IPOPT warm-started from the first stage stops ~4e-8 rad/s^2 from the
        # optimum in U, which is 2e-8 relative in this cost.
        assert a.cost == pytest.approx(b.cost, rel=1e-7, abs=1e-6)
        np.testing.assert_allclose(a.torque_pred, b.torque_pred, atol=1e-4)
        np.testing.assert_allclose(a.force_pred, b.force_pred, atol=1e-4)


def test_the_selective_elastic_qp_adds_slacks_round_by_round() -> None:
    # min (u - 3)^2 s.t. u <= 1, u <= 2, u >= -10, all soft with rho = 0.5, box |u| <= 10. The
    # hard stage stops at u = 1 with multiplier 4 > rho: round 1 gives u <= 1 a slack and keeps
    # u <= 2 hard, where u = 2 has multiplier 1.5 > rho; round 2 relaxes both: the L1 solution
    # u = 3 - 2 rho / 2 = 2.5, slacks 1.5 and 0.5, with two slack variables, not three.
    qp = SoftQP(1, np.array([True, True, True]), slack_penalty=0.5, eps_abs=1e-9)
    qp.H[:], qp.g[:] = 2.0, -6.0
    qp.G[:] = 1.0
    qp.upper[:] = [1.0, 2.0, np.inf]
    qp.lower[:] = [-np.inf, -np.inf, -10.0]
    qp.box_lower[:], qp.box_upper[:] = -10.0, 10.0
    res = qp.solve()
    assert res.elastic and res.elastic_slacks == 2
    assert res.u[0] == pytest.approx(2.5, abs=1e-6)
    np.testing.assert_allclose(res.row_slack, [1.5, 0.5, 0.0], atol=1e-6)
    assert qp.elastic_solver.n_solves == 0  # the full elastic QP never ran


@pytest.mark.parametrize("seed", range(8))
def test_the_selective_elastic_qp_has_the_full_elastic_solution(seed: int) -> None:
    # Random strictly convex QPs whose soft rows bind, a few of them cheap to relax: the
    # selective elastic QP (slacks on those few) gives the full elastic QP's solution.
    rng = np.random.default_rng(seed)
    n, r = 6, 30
    penalty = np.full(r, 1e3)
    penalty[rng.choice(r, 3, replace=False)] = 1e-2

    def make() -> SoftQP:
        qp = SoftQP(n, np.ones(r, dtype=bool), slack_penalty=penalty, eps_abs=1e-10)
        m = rng_qp.normal(size=(n, n))
        qp.H[:] = m @ m.T + np.eye(n)
        qp.g[:] = 20.0 * rng_qp.normal(size=n)
        qp.G[:] = rng_qp.normal(size=(r, n))
        qp.upper[:] = rng_qp.random(r) + 0.1
        qp.box_lower[:], qp.box_upper[:] = -5.0, 5.0
        return qp

    rng_qp = np.random.default_rng(seed + 100)
    selective = make().solve()
    rng_qp = np.random.default_rng(seed + 100)
    full = make().solve(force_elastic=True)
    assert full.elastic and full.elastic_slacks == r
    np.testing.assert_allclose(selective.u, full.u, atol=1e-5)
    np.testing.assert_allclose(selective.row_slack, full.row_slack, atol=1e-5)
    if selective.elastic:
        assert selective.elastic_slacks <= r
