"""The posture term of the MPC cost (docs/mpc.md "Posture", vampc/controllers/mpc/posture.py)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from test_mpc_sqp import make_context, make_stage, tight_sqp
from ur5_case import ur5_eye_to_hand_features

from vampc.controllers.base import ControllerContext
from vampc.controllers.mpc.posture import (
    NULL_SPACE_DAMPING,
    add_posture_to_qp,
    posture_cost,
    posture_weight_sqrt,
)
from vampc.controllers.mpc.problem import MPCProgramme, check_stage
from vampc.controllers.mpc.sqp import SQPSolver
from vampc.errors import ConfigError, ControllerError
from vampc.model.contact import ContactPlane, Environment
from vampc.model.features import PointFeatures
from vampc.model.robot import RobotModel

Q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])


@pytest.fixture(scope="module")
def one_point_ctx(ur5: RobotModel) -> ControllerContext:
    """The UR5 seen through one point on its tool: 2 features, 6 joints (a 4-D null space)."""
    four = ur5_eye_to_hand_features(ur5)
    feats = PointFeatures(four.camera, ur5, [[0.0, 0.0, 0.0]], "tool0")
    limits = ur5.limits
    return make_context(
        ur5,
        feats,
        target_q=Q0 + np.array([0.1, -0.05, 0.05, 0.0, 0.0, 0.0]),
        environment=Environment((ContactPlane((0.0, 0.0, -1.0), (0.0, 0.0, 1.0), 1e4, 0.57),)),
        torque_limit_Nm=np.array(limits.torque_limit_Nm),
        position_lower_rad=np.array(limits.position_lower_rad),
        position_upper_rad=np.array(limits.position_upper_rad),
        velocity_limit_rad_s=np.array(limits.velocity_limit_rad_s),
        image_lower_px=np.zeros(2),
        image_upper_px=np.array([640.0, 480.0]),
    )


def test_weight_is_the_damped_null_space_projector() -> None:
    rng = np.random.default_rng(0)
    basis, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    # J sees the first two directions of `basis` (singular values 300 and 3 px/rad), not the
    # last two.
    jac = rng.normal(size=(2, 2)) @ np.diag([300.0, 3.0]) @ basis[:, :2].T
    r = posture_weight_sqrt(jac)
    w = r.T @ r
    np.testing.assert_allclose(w, w.T, atol=1e-15)
    null = basis[:, 2:]
    np.testing.assert_allclose(null.T @ w @ null, np.eye(2), atol=1e-12)  # weight 1
    sigma = np.linalg.svd(jac, compute_uv=False)
    lam = NULL_SPACE_DAMPING * sigma[0]
    _, _, vt = np.linalg.svd(jac)
    for s, v in zip(sigma, vt[:2], strict=True):  # lambda^2 / (sigma^2 + lambda^2) along v
        assert v @ w @ v == pytest.approx(lam**2 / (s**2 + lam**2), rel=1e-9)
    np.testing.assert_array_equal(posture_weight_sqrt(np.zeros((2, 3))), np.eye(3))


def test_qp_term_is_the_exact_cost(one_point_ctx: ControllerContext) -> None:
    """H, g of add_posture_to_qp reproduce posture_cost (a quadratic) at any plan."""
    solver = SQPSolver(one_point_ctx, MPCProgramme(q_posture=1000.0), mode="rti")
    mats = solver.predictor.matrices
    rng = np.random.default_rng(1)
    q0, dq0 = Q0, rng.normal(scale=0.1, size=6)
    r = posture_weight_sqrt(one_point_ctx.features.jacobian(q0))
    q_p = q0 + rng.normal(scale=0.2, size=6)

    def states(u: np.ndarray) -> np.ndarray:
        steps = mats.step_time_s[1:, None]
        return q0 + steps * dq0 + mats.q_from_u[1:] @ u

    def cost(u: np.ndarray) -> float:
        return posture_cost(states(u), q_p, r, 1000.0)

    u_lin = rng.normal(size=solver.n_u)
    h, g = np.zeros((solver.n_u, solver.n_u)), np.zeros(solver.n_u)
    add_posture_to_qp(h, g, states(u_lin), mats.q_from_u[1:], u_lin, q_p, r, 1000.0)
    for _ in range(3):
        u1, u2 = rng.normal(size=solver.n_u), rng.normal(size=solver.n_u)
        model = 0.5 * (u1 @ h @ u1 - u2 @ h @ u2) + g @ (u1 - u2)
        assert model == pytest.approx(cost(u1) - cost(u2), rel=1e-10)
    # The gradient at u_lin against central differences.
    eps = 1e-6
    fd = np.array(
        [(cost(u_lin + eps * e) - cost(u_lin - eps * e)) / (2 * eps) for e in np.eye(solver.n_u)]
    )
    np.testing.assert_allclose(h @ u_lin + g, fd, rtol=1e-6, atol=1e-6)


def test_zero_weight_changes_nothing(one_point_ctx: ControllerContext) -> None:
    stage = make_stage(one_point_ctx, Q0)
    plans = []
    for prog in (MPCProgramme(), MPCProgramme(q_posture=0.0)):
        solver = SQPSolver(one_point_ctx, prog, mode="sqp", deadline_ms=None)
        plans.append(solver.solve(replace(stage, posture_q_rad=Q0 + 0.3)).u)
    np.testing.assert_array_equal(plans[0], plans[1])


def test_posture_holds_what_the_features_leave_free(one_point_ctx: ControllerContext) -> None:
    """One point on a 6-joint arm, a posture off in the null space: with the term the plan
    moves toward it (the posture cost of its predicted states drops), tracks the features
    alike, and the SQP converges in fewer iterations (the Hessian's free directions lifted)."""
    stage = make_stage(one_point_ctx, Q0)
    r = posture_weight_sqrt(one_point_ctx.features.jacobian(Q0))
    q_p = Q0 + r.T @ r @ np.array([0.2, 0.0, 0.0, 0.2, 0.2, 0.2])  # off in the null space
    results = {}
    for weight in (0.0, 1000.0):
        solver = SQPSolver(
            one_point_ctx,
            MPCProgramme(q_posture=weight),
            mode="sqp",
            deadline_ms=None,
            max_iterations=30,
        )
        sol = solver.solve(replace(stage, posture_q_rad=q_p))
        assert sol.converged
        posture = posture_cost(sol.q_pred[1:], q_p, r, 1.0)
        feature_error = np.linalg.norm(sol.s_pred[-1] - stage.reference_features_px[-1])
        results[weight] = (posture, feature_error, sol.sqp_iterations)
    assert results[1000.0][0] < 0.5 * results[0.0][0]
    assert results[1000.0][1] == pytest.approx(results[0.0][1], abs=0.1)  # px, of 30 at q0
    assert results[1000.0][2] < results[0.0][2]


def test_sqp_matches_ipopt_with_the_posture_term(one_point_ctx: ControllerContext) -> None:
    pytest.importorskip("casadi")
    from vampc.controllers.mpc.ipopt import IpoptSolver

    prog = MPCProgramme(q_posture=1000.0)
    stage = replace(
        make_stage(one_point_ctx, Q0), posture_q_rad=Q0 + np.array([0.2, 0, 0, 0.2, 0.2, 0.2])
    )
    check_stage(stage, prog, one_point_ctx)
    sqp = tight_sqp(one_point_ctx, prog)
    ipopt = IpoptSolver(one_point_ctx, prog)
    b = ipopt.solve(stage)
    assert b.converged
    # The same cost at any plan (the SQP's from its own start too) ...
    a = sqp.solve(stage)
    for plan in (a.u, b.u):
        assert sqp.evaluate(stage, plan).cost == pytest.approx(
            ipopt.evaluate(stage, plan).cost, rel=1e-12
        )
    # ... and IPOPT's optimum is a fixed point of the SQP (a KKT point of the same programme;
    # from zero the SQP stops at another local optimum of this nonconvex case, 0.1 % higher).
    a = sqp.solve(stage, b.u)
    assert a.converged and a.sqp_iterations <= 3
    np.testing.assert_allclose(a.u, b.u, atol=1e-4)
    assert a.cost == pytest.approx(b.cost, rel=1e-8)


def test_stage_posture_is_checked(one_point_ctx: ControllerContext) -> None:
    stage = make_stage(one_point_ctx, Q0)
    with pytest.raises(ControllerError, match=r"posture_q_rad must have shape \(6,\)"):
        check_stage(replace(stage, posture_q_rad=np.zeros(5)), MPCProgramme(), one_point_ctx)
    with pytest.raises(ControllerError, match="posture_q_rad must be finite"):
        check_stage(replace(stage, posture_q_rad=np.full(6, np.nan)), MPCProgramme())


def test_controller_posture_defaults_to_the_first_solve(paper_scenario) -> None:
    from vampc.sim.loop import build_controller, simulate

    controller = build_controller(paper_scenario, params={"q_posture": 10.0})
    postures = []
    controller.on_step = lambda step: postures.append(step.stage.posture_q_rad)
    simulate(paper_scenario, controller, duration_s=0.1)
    assert len(postures) == 6 and all(p is postures[0] for p in postures)
    np.testing.assert_array_equal(postures[0], paper_scenario.initial_q)
    fixed = build_controller(
        paper_scenario, params={"q_posture": 10.0, "posture_q_rad": [1.0, -1.0]}
    )
    fixed.on_step = lambda step: postures.append(step.stage.posture_q_rad)
    simulate(paper_scenario, fixed, duration_s=0.02)
    np.testing.assert_array_equal(postures[-1], [1.0, -1.0])
    off = build_controller(paper_scenario)
    off.on_step = lambda step: postures.append(step.stage.posture_q_rad)
    simulate(paper_scenario, off, duration_s=0.02)
    assert postures[-1] is None


def test_posture_of_the_wrong_length_is_refused(paper_scenario) -> None:
    from vampc.sim.loop import build_controller

    with pytest.raises(ConfigError, match=r"posture_q_rad.*one value per active joint \(2\)"):
        build_controller(paper_scenario, params={"q_posture": 1.0, "posture_q_rad": [0.0] * 3})
