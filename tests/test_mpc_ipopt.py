"""IPOPT reference solver of the MPC programme (docs/mpc.md), and the SQP against it.

The two-link reference case is the paper's Section 5 as docs/paper_notes.md reads it: camera at
(0, 0, -2) m with the identity rotation, f = 1000 px, c = (0, 0), 1280 x 720 px, one feature point
at the tool tip, a wall at x = 1.5 m (normal -x, K = 10000 N/m), torque limit 20 Nm,
acceleration limit 5 rad/s^2, force command along +x.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from paper_case import DIRECTION, paper_context, paper_features, paper_wall

from vampc.controllers.base import ControllerContext
from vampc.controllers.mpc.ipopt import IpoptSolver
from vampc.controllers.mpc.problem import (
    CONSTRAINT_FAMILIES,
    MPCProgramme,
    MPCSolution,
    MPCSolver,
    MPCStage,
)
from vampc.controllers.mpc.sqp import SQPSolver
from vampc.errors import SolverError
from vampc.model.camera import CameraIntrinsics, PinholeCamera
from vampc.model.contact import ContactPlane, Environment
from vampc.model.features import PointFeatures
from vampc.model.references import DesiredPath, PathPhase
from vampc.model.robot import RobotModel

COST_RTOL = 1e-4
DIRECTION_X = DIRECTION
#: The proposed controller's programme at 50 Hz: force rows at the grid points, at the MPC
#: times inside the first interval and at the midpoints of the later ones (S = 2).
CONTROLLER_PROGRAMME = MPCProgramme(force_first_interval_times_s=(0.02, 0.04, 0.06, 0.08))
K_FM = 10000.0  # the stiffness of paper_wall()


# --------------------------------------------------------------------------------------------
# The two-link reference case
# --------------------------------------------------------------------------------------------


def _context(
    robot: RobotModel,
    features: PointFeatures,
    environment: Environment,
    *,
    torque_limit_Nm: np.ndarray,
    acceleration_limit_rad_s2: np.ndarray,
    image_upper_px: np.ndarray,
) -> ControllerContext:
    """The paper context holding the tip at q = 0, within the robot's own joint limits."""
    limits = robot.limits
    hold = robot.ee_position(np.zeros(robot.n))
    return paper_context(
        robot,
        features,
        environment=environment,
        path=DesiredPath([PathPhase("hold", "hold", 0.0, 5.0, hold)]),
        torque_limit_Nm=torque_limit_Nm,
        acceleration_limit_rad_s2=acceleration_limit_rad_s2,
        position_lower_rad=np.array(limits.position_lower_rad),
        position_upper_rad=np.array(limits.position_upper_rad),
        velocity_limit_rad_s=np.array(limits.velocity_limit_rad_s),
        image_upper_px=image_upper_px,
        desired_features_at=lambda t_s: np.zeros(features.dim),
    )


@pytest.fixture(scope="module")
def two_link_context(two_link: RobotModel) -> ControllerContext:
    features = paper_features(two_link)
    return _context(
        two_link,
        features,
        paper_wall(),
        torque_limit_Nm=np.full(2, 20.0),
        acceleration_limit_rad_s2=np.full(2, 5.0),
        image_upper_px=np.array([1280.0, 720.0]),
    )


@pytest.fixture(scope="module")
def programme() -> MPCProgramme:
    return MPCProgramme()  # the proposed controller's constraint set (all families)


@pytest.fixture(scope="module")
def ipopt_two_link(two_link_context: ControllerContext, programme: MPCProgramme) -> IpoptSolver:
    return IpoptSolver(two_link_context, programme)


def _ik(x_m: float, y_m: float) -> np.ndarray:
    """Elbow-down inverse kinematics of the two-link arm (l1 = 1.0 m, l2 = 0.8 m, Eq. 29)."""
    l1, l2 = 1.0, 0.8
    q2 = -np.arccos((x_m**2 + y_m**2 - l1**2 - l2**2) / (2.0 * l1 * l2))
    q1 = np.arctan2(y_m, x_m) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    return np.array([q1, q2])


def _tip_velocity_to_dq(robot: RobotModel, q: np.ndarray, v_xy: tuple[float, float]) -> np.ndarray:
    return np.linalg.solve(robot.ee_jacobian(q)[:2], np.asarray(v_xy))


@dataclasses.dataclass(frozen=True)
class _State:
    """A test state of the two-link case: measured (q, dq, F) and a held reference."""

    name: str
    x_m: float
    y_m: float
    v_xy: tuple[float, float]
    force_x_N: float
    target_xy: tuple[float, float]
    force_upper_N: float
    t_s: float = 0.0
    soft_rows_violated: bool = False


# Along the approach (free space, targets on the wall) and in contact. "approach_braking" has
# the hard step-0 torque row active; "braking_at_limit" brakes with later torque rows at their
# tightened bound (with one penalty of 1e6 for every family it took 5.7 N m of torque slack
# although a plan within the limits exists: docs/mpc.md, "Braking under saturation");
# "torque_slack" (falling at 2 m/s) cannot brake within the torque limit, so that later torque
# rows need slack (the exact penalty); "contact_push" and "contact_release"
# have the force rows active (F* + delta_f = 10.5 N and 0.5 N), the reference beyond the wall.
TWO_LINK_STATES = (
    _State("start", 1.3, 0.8660254037844386, (0.0, 0.0), 0.0, (1.5, 0.4), 0.5),
    _State("approach_moving", 1.42, 0.6, (0.4, -0.9), 0.0, (1.5, 0.4), 0.5, 0.5),
    _State("approach_braking", 1.4, 0.3, (0.2, -0.5), 0.0, (1.5, 0.4), 0.5, 0.8),
    _State("braking_at_limit", 1.45, 0.3, (0.0, -0.8), 0.0, (1.5, 0.4), 0.5, 0.8),
    _State("torque_slack", 1.2, 0.3, (0.3, -2.0), 0.0, (1.5, 0.4), 0.5, 0.8, True),
    _State("contact_push", 1.5005, 0.4, (0.0, 0.0), 5.0, (1.503, 0.4), 10.5, 2.5),
    _State("contact_slide", 1.501, 0.41, (0.0, 0.01), 10.0, (1.5012, 0.42), 10.5, 3.0),
    _State("contact_release", 1.501, 0.41, (0.0, 0.0), 10.0, (1.5012, 0.41), 0.5, 4.1),
    # 5 mm off the wall at 15 cm/s: grid-only plans overshoot the wall between grid points, so
    # the force rows at the sub-steps are active (docs/mpc.md, family F).
    _State("approach_wall", 1.495, 0.4, (0.15, 0.0), 0.0, (1.5, 0.4), 0.5, 0.6),
)
STATES = {state.name: state for state in TWO_LINK_STATES}


def _stage(context: ControllerContext, state: _State, horizon_steps: int = 6) -> MPCStage:
    robot, features = context.robot, context.features
    q0 = _ik(state.x_m, state.y_m)
    dq0 = _tip_velocity_to_dq(robot, q0, state.v_xy)
    target = features.camera.project(np.array([[*state.target_xy, 0.0]]))[0].ravel()
    return MPCStage(
        t_s=state.t_s,
        q0=q0,
        dq0=dq0,
        features_px=features.features(q0),
        force_world_N=np.array([state.force_x_N, 0.0, 0.0]),
        force_direction_world=DIRECTION_X,
        reference_features_px=np.tile(target, (horizon_steps, 1)),
        force_upper_N=np.full(horizon_steps, state.force_upper_N),
    )


#: Stages carrying the controller's estimate of the contact (MPCStage.initial_penetration_m,
#: contact_stiffness_N_per_m) instead of the measured force and K_fm: (state, phi0 m, K N/m).
ESTIMATE_CASES = (
    ("contact_push", 2e-4, 3e4),  # a 3x stiffer wall, 6 N estimated against 5 N measured
    ("contact_release", 5e-4, 3e3),  # a softer one (x 0.3), 1.5 N estimated
    ("contact_slide", None, 3e4),  # the stiffness alone: phi0 = 10 N / K
    ("approach_wall", 0.001, None),  # believed 1 mm inside where the model is 5 mm off
    ("approach_braking", -0.05, 2e4),  # free space, the estimate nearer than the model
)


def _estimate_stage(context: ControllerContext, case: tuple) -> MPCStage:
    name, phi0, stiffness = case
    return dataclasses.replace(
        _stage(context, STATES[name]),
        initial_penetration_m=phi0,
        contact_stiffness_N_per_m=stiffness,
    )


def _rest_stage(features: PointFeatures, q0: np.ndarray, reference_px: np.ndarray) -> MPCStage:
    """A stage at t = 0 at rest out of contact, holding ``reference_px`` over 6 steps."""
    return MPCStage(
        t_s=0.0,
        q0=q0,
        dq0=np.zeros(q0.shape[0]),
        features_px=features.features(q0),
        force_world_N=np.zeros(3),
        force_direction_world=DIRECTION_X,
        reference_features_px=np.tile(reference_px, (6, 1)),
        force_upper_N=np.full(6, 0.5),
    )


# --------------------------------------------------------------------------------------------
# IPOPT on its own
# --------------------------------------------------------------------------------------------


def _check_consistent(context: ControllerContext, stage: MPCStage, sol: MPCSolution) -> None:
    """The NLP's CasADi prediction agrees with RobotModel / PointFeatures (docs/mpc.md)."""
    robot, features = context.robot, context.features
    n_p, n_c = sol.q_pred.shape[0] - 1, sol.u.shape[0]
    dt = 0.1
    plane = context.environment.planes[0]
    f0 = float(stage.force_world_N @ DIRECTION_X)
    k = K_FM if stage.contact_stiffness_N_per_m is None else stage.contact_stiffness_N_per_m
    if stage.initial_penetration_m is not None:  # the controller's estimate of the contact
        phi0 = stage.initial_penetration_m
    else:
        phi0 = f0 / k if f0 > 0.0 else plane.penetration_m(robot.ee_position(stage.q0))
    p0 = robot.ee_position(stage.q0)
    q, dq = stage.q0.copy(), stage.dq0.copy()
    sigma0 = features.features(stage.q0)
    for i in range(n_p + 1):
        np.testing.assert_allclose(sol.q_pred[i], q, atol=1e-9)
        np.testing.assert_allclose(sol.dq_pred[i], dq, atol=1e-9)
        s = stage.features_px + features.features(q) - sigma0
        np.testing.assert_allclose(sol.s_pred[i], s, atol=1e-7)
        phi = phi0 + DIRECTION_X @ (robot.ee_position(q) - p0)
        force = k * max(0.0, phi)
        np.testing.assert_allclose(sol.force_pred[i], force, atol=1e-6)
        if i == n_p:
            break
        u = sol.u[min(i, n_c - 1)]
        tau = robot.inverse_dynamics(q, dq, u, force * DIRECTION_X)  # Eq. 1 with +J^T f_ee
        np.testing.assert_allclose(sol.torque_pred[i], tau, atol=1e-8)
        q, dq = q + dt * dq + 0.5 * dt**2 * u, dq + dt * u


@pytest.mark.parametrize("state", TWO_LINK_STATES, ids=lambda s: s.name)
def test_ipopt_two_link_states(
    state: _State, two_link_context: ControllerContext, ipopt_two_link: IpoptSolver
):
    stage = _stage(two_link_context, state)
    ipopt_two_link.reset()
    sol = ipopt_two_link.solve(stage)
    assert sol.converged, sol.status
    assert sol.u.shape == (5, 2)
    assert sol.qp_iterations == 0 and sol.sqp_iterations > 0 and sol.solve_time_ms > 0.0
    assert set(sol.active_slacks) == set(CONSTRAINT_FAMILIES)
    _check_consistent(two_link_context, stage, sol)
    evaluation = ipopt_two_link.evaluate(stage, sol.u)
    assert evaluation.cost == pytest.approx(sol.cost, rel=1e-12)
    assert evaluation.max_hard_violation <= 1e-8
    assert np.all(np.abs(sol.u) <= 5.0 + 1e-9)  # A, hard
    assert np.all(np.abs(sol.torque_pred[0]) <= 20.0 + 1e-7)  # T at step 0, hard
    if state.soft_rows_violated:
        assert sol.active_slacks["torque"] > 1e-3
        assert evaluation.merit > evaluation.cost
    else:
        assert all(v < 1e-6 for v in sol.active_slacks.values())


@pytest.mark.parametrize("case", ESTIMATE_CASES, ids=lambda c: c[0])
def test_ipopt_uses_the_stage_contact_estimate(
    case: tuple, two_link_context: ControllerContext, ipopt_two_link: IpoptSolver
):
    """phi0 and K are NLP parameters: the same NLP (built once) solves stages of any estimate."""
    stage = _estimate_stage(two_link_context, case)
    ipopt_two_link.reset()
    sol = ipopt_two_link.solve(stage)
    assert sol.converged, sol.status
    _check_consistent(two_link_context, stage, sol)  # F_i = K max(0, phi0 + d . (p_i - p_0))
    name, phi0, stiffness = case
    if phi0 is not None and phi0 > 0.0:
        assert sol.force_pred[0] == pytest.approx((stiffness or K_FM) * phi0, rel=1e-12)
    if name in ("contact_push", "contact_release"):  # the force rows active at the new K
        upper = STATES[name].force_upper_N
        assert sol.force_pred[1:].max() == pytest.approx(upper, abs=1e-6)
    if name.startswith("approach"):  # the plan stops where the estimate puts the wall
        robot, state = two_link_context.robot, STATES[name]
        shift_m = phi0 - (state.x_m - 1.5)  # the estimate's phi0 - the model's (wall x = 1.5 m)
        stop_x_m = 1.5 + state.force_upper_N / (stiffness or K_FM) - shift_m
        tip_x_m = max(robot.ee_position(q)[0] for q in sol.q_pred[1:])
        assert tip_x_m == pytest.approx(stop_x_m, abs=1e-6)


def test_ipopt_active_constraints(
    two_link_context: ControllerContext, ipopt_two_link: IpoptSolver, programme: MPCProgramme
):
    ipopt_two_link.reset()
    braking = ipopt_two_link.solve(_stage(two_link_context, STATES["approach_braking"]))
    bound = 20.0 - programme.torque_margin_Nm  # the margin m_T of the torque rows
    assert np.abs(braking.torque_pred[0]).max() == pytest.approx(bound, abs=1e-6)
    # Later steps keep m_T' more: 20 - 0.5 - 0.75 = 18.75 N m, reached while braking.
    ipopt_two_link.reset()
    at_limit = ipopt_two_link.solve(_stage(two_link_context, STATES["braking_at_limit"]))
    later = np.abs(at_limit.torque_pred[1:]).max(axis=1)
    assert later.max() == pytest.approx(18.75, abs=1e-6)
    assert np.count_nonzero(later > 18.75 - 1e-6) >= 3
    for name, upper in (("contact_push", 10.5), ("contact_release", 0.5)):
        ipopt_two_link.reset()
        sol = ipopt_two_link.solve(_stage(two_link_context, STATES[name]))
        assert sol.force_pred[1:].max() == pytest.approx(upper, abs=1e-6)


def test_a_torque_offset_moves_the_torque_rows_of_both_solvers(
    two_link_context: ControllerContext, programme: MPCProgramme, ipopt_two_link: IpoptSolver
):
    """With the stage's torque_offset_Nm o the rows bound T_i + o (the applied torque)."""
    bound = 20.0 - programme.torque_margin_Nm
    plain = _stage(two_link_context, STATES["approach_braking"])
    ipopt_two_link.reset()
    active = ipopt_two_link.solve(plain).torque_pred[0]
    joint = int(np.argmax(np.abs(active)))  # the joint at the bound
    offset = np.zeros(2)
    offset[joint] = 2.0 * np.sign(active[joint])  # 2 N m more on that joint: less room
    stage = dataclasses.replace(plain, torque_offset_Nm=offset)
    ipopt_two_link.reset()
    sol = ipopt_two_link.solve(stage)
    assert sol.converged, sol.status
    applied = sol.torque_pred[0] + offset
    assert np.abs(applied).max() == pytest.approx(bound, abs=1e-6)
    assert abs(sol.torque_pred[0][joint]) == pytest.approx(bound - 2.0, abs=1e-6)
    assert ipopt_two_link.evaluate(stage, sol.u).max_hard_violation <= 1e-8
    assert ipopt_two_link.evaluate(plain, sol.u).max_hard_violation == 0.0
    assert ipopt_two_link.evaluate(stage, ipopt_two_link.solve(plain).u).max_hard_violation > 1.0
    _compare(_sqp(two_link_context, programme), ipopt_two_link, stage)


def test_ipopt_warm_start(two_link_context: ControllerContext, ipopt_two_link: IpoptSolver):
    stage = _stage(two_link_context, STATES["approach_moving"])
    ipopt_two_link.reset()
    cold = ipopt_two_link.solve(stage)
    warm = ipopt_two_link.solve(stage, initial_guess=cold.u)
    assert warm.sqp_iterations < cold.sqp_iterations
    assert warm.cost == pytest.approx(cold.cost, rel=1e-9)


def test_ipopt_without_wall_along_d(two_link_context: ControllerContext, programme: MPCProgramme):
    # A force direction no plane faces: F_i = 0 and the force rows are dropped.
    solver = IpoptSolver(two_link_context, programme)
    stage = dataclasses.replace(
        _stage(two_link_context, STATES["contact_push"]),
        force_direction_world=np.array([0.0, 1.0, 0.0]),
    )
    sol = solver.solve(stage)
    assert sol.converged
    np.testing.assert_array_equal(sol.force_pred, 0.0)


def test_ipopt_classical_programme(two_link_context: ControllerContext):
    classical = MPCProgramme(torque_limits=False, force_limit=False)
    solver = IpoptSolver(two_link_context, classical)
    sol = solver.solve(_stage(two_link_context, STATES["start"]))
    assert sol.converged
    assert np.abs(sol.torque_pred).max() > 20.0  # nothing limits the torque any more


def test_ipopt_infeasible_hard_rows_raise(two_link: RobotModel):
    # Gravity alone needs ~24 Nm at q = 0; with |u| <= 0.1 rad/s^2 a 5 Nm limit is infeasible.
    features = paper_features(two_link)
    context = _context(
        two_link,
        features,
        paper_wall(),
        torque_limit_Nm=np.full(2, 5.0),
        acceleration_limit_rad_s2=np.full(2, 0.1),
        image_upper_px=np.array([1280.0, 720.0]),
    )
    solver = IpoptSolver(context, MPCProgramme())
    q0 = _ik(1.2, 0.3)
    stage = _rest_stage(features, q0, features.features(q0))
    with pytest.raises(SolverError) as info:
        solver.solve(stage)
    assert info.value.status is not None


def test_ipopt_implements_protocol(ipopt_two_link: IpoptSolver):
    assert isinstance(ipopt_two_link, MPCSolver)
    assert ipopt_two_link.mode == "nlp" and ipopt_two_link.name == "ipopt"


#: Most IPOPT iterations of a cold solve of a TWO_LINK_STATES state (15 to 28 measured; a
#: regression bound, not a target).
COLD_ITERATIONS_MAX = 40


def test_ipopt_warm_start_saves_iterations_two_link(
    two_link_context: ControllerContext, ipopt_two_link: IpoptSolver
):
    """Warm-started from its own solution (primal and duals), IPOPT finds the same optimum in
    fewer iterations than from zeros. Iteration counts, not wall time: `vampc bench` times the
    solves (docs/performance.md)."""
    for state in TWO_LINK_STATES:
        stage = _stage(two_link_context, state)
        ipopt_two_link.reset()
        cold = ipopt_two_link.solve(stage)
        warm = ipopt_two_link.solve(stage, initial_guess=cold.u)
        assert cold.converged and warm.converged, state.name
        assert 0 < cold.sqp_iterations <= COLD_ITERATIONS_MAX, (state.name, cold.sqp_iterations)
        assert warm.sqp_iterations < cold.sqp_iterations, (state.name, warm.sqp_iterations)
        assert warm.cost == pytest.approx(cold.cost, rel=COST_RTOL), state.name


# --------------------------------------------------------------------------------------------
# SQP (ProxSuite) against IPOPT
# --------------------------------------------------------------------------------------------


# The SQP run to convergence: many iterations allowed, a small step tolerance, tight QPs.
# (qp_eps_abs = 1e-10 agrees no better, but ProxSuite then needs up to ~1e5 iterations on
# "contact_slide"; with these settings costs and plans agree to ~3e-7.)
SQP_TIGHT_OPTIONS: dict[str, object] = {
    "mode": "sqp",
    "max_iterations": 200,
    "step_tolerance_rad_s2": 1e-7,
    "qp_eps_abs": 1e-8,
    "deadline_ms": None,
}


def _sqp(context: ControllerContext, programme: MPCProgramme) -> MPCSolver:
    """The ProxSuite SQP of vampc/controllers/mpc/sqp.py with :data:`SQP_TIGHT_OPTIONS`."""
    return SQPSolver(context, programme, **SQP_TIGHT_OPTIONS)


def _qp_tolerance_merit(solver: MPCSolver, stage: MPCStage, u: np.ndarray) -> float:
    """rho_f * the part of each soft row's violation at ``u`` within the QP tolerance of that row.

    ProxSuite solves the rows scaled to unit norm to ``qp_eps_abs``, so a row of the SQP's plan
    may be violated by up to ``qp_eps_abs * ||G_r||`` in its own units.
    """
    assert isinstance(solver, SQPSolver)
    eps = solver.settings.qp_eps_abs
    pred = solver.predictor
    pred.set_stage(stage)
    lin = pred.linearise(np.asarray(u, dtype=float).reshape(-1).copy(), pred.allocate())
    total = 0.0
    for c in solver.constraints:
        if c.n_rows == 0:
            continue
        rows = c.linearise(lin, stage)
        tol = eps * np.linalg.norm(rows.jacobian, axis=1)
        within = float(np.minimum(rows.violation(), tol)[rows.soft].sum())
        total += solver.programme.family_slack_penalty(c.family) * within
    return total


def _compare(sqp_solver: MPCSolver, ipopt_solver: IpoptSolver, stage: MPCStage) -> None:
    sqp_solver.reset()
    ipopt_solver.reset()
    sqp_sol = sqp_solver.solve(stage)
    ipopt_sol = ipopt_solver.solve(stage)
    assert sqp_sol.converged, sqp_sol.status
    assert ipopt_sol.converged, ipopt_sol.status
    # Same optimum: the merit (cost + rho * slacks) and the cost of Eq. 21, both solvers'
    # plans evaluated by the same exact nonlinear evaluation.
    sqp_eval = ipopt_solver.evaluate(stage, sqp_sol.u)
    ipopt_eval = ipopt_solver.evaluate(stage, ipopt_sol.u)
    # The SQP's QPs hold each row to eps_abs * ||row|| (unit-norm rows in ProxSuite): that part
    # of a row's violation is QP tolerance, which rho (1e6, 1e7 for torque) would turn into merit.
    allowance = _qp_tolerance_merit(sqp_solver, stage, sqp_sol.u)
    assert sqp_eval.merit == pytest.approx(ipopt_eval.merit, rel=COST_RTOL, abs=allowance)
    assert sqp_sol.cost == pytest.approx(ipopt_sol.cost, rel=COST_RTOL)
    assert sqp_eval.cost == pytest.approx(sqp_sol.cost, rel=1e-9)
    # q_u > 0 makes these optima isolated: the plans agree too (rad/s^2).
    np.testing.assert_allclose(sqp_sol.u, ipopt_sol.u, atol=1e-5)


def test_evaluations_agree(
    two_link_context: ControllerContext, programme: MPCProgramme, ipopt_two_link: IpoptSolver
):
    """Both solvers' exact evaluations of the programme agree at arbitrary plans."""
    sqp_solver = _sqp(two_link_context, programme)
    rng = np.random.default_rng(0)
    for state in TWO_LINK_STATES:
        stage = _stage(two_link_context, state)
        u = rng.uniform(-6.0, 6.0, (5, 2))  # partly outside the acceleration box
        mine, theirs = ipopt_two_link.evaluate(stage, u), sqp_solver.evaluate(stage, u)
        assert mine.cost == pytest.approx(theirs.cost, rel=1e-12)
        assert mine.merit == pytest.approx(theirs.merit, rel=1e-9)
        assert mine.max_hard_violation == pytest.approx(theirs.max_hard_violation, abs=1e-9)
        for family in CONSTRAINT_FAMILIES:
            assert mine.violations[family] == pytest.approx(
                theirs.violations.get(family, 0.0), abs=1e-7
            ), family


@pytest.mark.parametrize("case", ESTIMATE_CASES, ids=lambda c: c[0])
def test_sqp_matches_ipopt_with_a_contact_estimate(
    case: tuple,
    two_link_context: ControllerContext,
    programme: MPCProgramme,
    ipopt_two_link: IpoptSolver,
):
    """Both solvers take the stage's phi0 and K: same optimum, same exact evaluations."""
    stage = _estimate_stage(two_link_context, case)
    sqp_solver = _sqp(two_link_context, programme)
    _compare(sqp_solver, ipopt_two_link, stage)
    u = np.random.default_rng(1).uniform(-6.0, 6.0, (5, 2))
    mine, theirs = ipopt_two_link.evaluate(stage, u), sqp_solver.evaluate(stage, u)
    assert mine.merit == pytest.approx(theirs.merit, rel=1e-9)
    assert mine.violations["force"] == pytest.approx(theirs.violations["force"], abs=1e-7)


@pytest.mark.parametrize("state", TWO_LINK_STATES, ids=lambda s: s.name)
def test_sqp_matches_ipopt_two_link(
    state: _State,
    two_link_context: ControllerContext,
    programme: MPCProgramme,
    ipopt_two_link: IpoptSolver,
):
    sqp_solver = _sqp(two_link_context, programme)
    _compare(sqp_solver, ipopt_two_link, _stage(two_link_context, state))


def _exact_force(
    context: ControllerContext, stage: MPCStage, u: np.ndarray, step_s: float = 1e-3
) -> tuple[np.ndarray, np.ndarray]:
    """(t, F): the plan's exact normal force every ``step_s`` over the horizon (out of contact)."""
    robot, dt = context.robot, 0.1
    plane = context.environment.planes[0]
    times, forces = [], []
    q, dq = stage.q0.copy(), stage.dq0.copy()
    for i in range(6):
        a = u[min(i, u.shape[0] - 1)]
        for theta in np.arange(0.0, dt, step_s):
            p = robot.ee_position(q + theta * dq + 0.5 * theta**2 * a)
            times.append(i * dt + theta)
            forces.append(K_FM * max(0.0, plane.penetration_m(p)))
        q, dq = q + dt * dq + 0.5 * dt**2 * a, dq + dt * a
    return np.array(times), np.array(forces)


def test_substeps_stop_the_penetration_between_grid_points(
    two_link_context: ControllerContext,
) -> None:
    """Grid-only rows let the plan overshoot the wall inside an interval; the sub-steps do not.

    Both solvers solve both programmes to the same optimum.
    """
    stage = _stage(two_link_context, STATES["approach_wall"])
    solutions = {}
    for name, programme in (
        ("grid", MPCProgramme(force_substeps=1)),
        ("controller", CONTROLLER_PROGRAMME),
    ):
        ipopt_solver = IpoptSolver(two_link_context, programme)
        _compare(_sqp(two_link_context, programme), ipopt_solver, stage)
        solutions[name] = ipopt_solver.solve(stage)
    grid, controller = solutions["grid"], solutions["controller"]
    # Grid-only: within the bound at t + i dt, but 6 N inside the first interval.
    assert grid.force_pred[1:].max() <= 0.5 + 1e-6
    t, force = _exact_force(two_link_context, stage, grid.u)
    assert force[t < 0.1].max() > 5.0
    # With the sub-steps: within the bound at every row (the MPC times 0.02 .. 0.08 s included),
    # and about 1.3 N at most between them (vs 6.4 N).
    assert controller.force_pred[1:].max() <= 0.5 + 1e-6
    assert controller.force_substep_pred.shape == (9,)
    assert controller.force_substep_pred.max() <= 0.5 + 1e-6
    assert controller.force_substep_pred.max() == pytest.approx(0.5, abs=1e-6)  # active
    t, force = _exact_force(two_link_context, stage, controller.u)
    for tk in (0.02, 0.04, 0.06, 0.08):
        assert force[np.argmin(np.abs(t - tk))] <= 0.5 + 1e-6
    assert force[t < 0.1].max() < 1.5


def _ur5_case(ur5: RobotModel) -> tuple[ControllerContext, MPCStage]:
    """UR5: camera 1.7 m above the tool looking down, 3 points on tool0, a wall 5 cm ahead in x."""
    q0 = np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0])
    rotation, position = ur5.frame_placement(q0, "tool0")
    transform_camera_to_world = np.eye(4)
    transform_camera_to_world[:3, :3] = np.diag([1.0, -1.0, -1.0])
    transform_camera_to_world[:3, 3] = (position[0], position[1], 2.0)
    camera = PinholeCamera(
        CameraIntrinsics(1000.0, 1000.0, 640.0, 360.0, 1280, 720),
        transform_camera_to_world=transform_camera_to_world,
    )
    features = PointFeatures(camera, ur5, [[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0]], "tool0")
    wall = Environment(
        (ContactPlane((position[0] + 0.05, 0.0, 0.0), (-1.0, 0.0, 0.0), K_FM, 0.57),)
    )
    context = _context(
        ur5,
        features,
        wall,
        torque_limit_Nm=np.array(ur5.limits.torque_limit_Nm),
        acceleration_limit_rad_s2=np.full(6, 5.0),
        image_upper_px=np.tile([1280.0, 720.0], 3),
    )
    desired = np.eye(4)
    desired[:3, :3] = rotation
    desired[:3, 3] = position + np.array([0.06, 0.08, 0.0])  # 1 cm beyond the wall in x
    stage = _rest_stage(features, q0, features.desired(desired))
    return context, stage


@pytest.fixture(scope="module")
def ur5_case(ur5: RobotModel, programme: MPCProgramme) -> tuple[IpoptSolver, MPCStage]:
    context, stage = _ur5_case(ur5)
    return IpoptSolver(context, programme), stage


def test_ipopt_ur5(ur5_case: tuple[IpoptSolver, MPCStage]):
    solver, stage = ur5_case
    solver.reset()
    sol = solver.solve(stage)
    assert sol.converged
    assert sol.u.shape == (5, 6)
    assert sol.force_pred.max() == pytest.approx(0.5, abs=1e-6)  # force rows active
    assert solver.evaluate(stage, sol.u).max_hard_violation <= 1e-8


def test_sqp_matches_ipopt_ur5(ur5_case: tuple[IpoptSolver, MPCStage], programme: MPCProgramme):
    solver, stage = ur5_case
    _compare(_sqp(solver.context, programme), solver, stage)
