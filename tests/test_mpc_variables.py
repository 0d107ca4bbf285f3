"""The QP in the velocity changes (SQPSettings.qp_variables: velocity): the change of variables,
SoftQP's solution in it against the QP in U, and the SQP with it against the SQP without."""

from __future__ import annotations

import numpy as np
import pytest
from paper_case import Q_START, paper_context, paper_features
from test_mpc_sqp import PROGRAMME, make_stage, tight_sqp

from vampc.controllers.mpc.prediction import PredictionMatrices
from vampc.controllers.mpc.problem import (
    AUTO_VELOCITY_MIN_CONTROL_STEPS,
    MPCProgramme,
    SQPSettings,
    resolve_qp_variables,
)
from vampc.controllers.mpc.qp import SoftQP
from vampc.controllers.mpc.sqp import SQPSolver
from vampc.controllers.mpc.variables import VelocityVariables
from vampc.errors import ConfigError, SolverError
from vampc.model.robot import RobotModel


def closed_form_t(n: int, n_c: int, dt: float) -> np.ndarray:
    """T = (S_dq restricted to v_1..v_{N_c})^-1, by a dense inverse."""
    lower = np.tril(np.full((n_c, n_c), dt))
    return np.kron(np.linalg.inv(lower), np.eye(n))


@pytest.mark.parametrize(("n", "n_c", "dt"), [(2, 5, 0.1), (7, 19, 0.02), (1, 1, 0.05)])
def test_velocities_are_the_predicted_velocity_changes(n: int, n_c: int, dt: float) -> None:
    rng = np.random.default_rng(n_c)
    var = VelocityVariables(n, n_c, dt)
    u = rng.normal(size=n * n_c)
    y = var.velocities(u)
    # Eq. 23: dq_i - dq0 = S_dq,i U, the predictor's own matrices (N_p = N_c + 1).
    mats = PredictionMatrices.build(n, n_c + 1, n_c, dt)
    expected = np.concatenate([mats.dq_from_u[i] @ u for i in range(1, n_c + 1)])
    np.testing.assert_allclose(y, expected, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(var.accelerations(y), u, rtol=1e-11, atol=1e-11)
    t = closed_form_t(n, n_c, dt)
    np.testing.assert_allclose(var.matrix, t, rtol=1e-12, atol=1e-9)
    a = rng.normal(size=(4, n * n_c))
    np.testing.assert_allclose(var.right_multiply(a), a @ t, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(var.right_multiply(a[0]), a[0] @ t, rtol=1e-12, atol=1e-9)
    m = rng.normal(size=(n * n_c, n * n_c))
    h = m @ m.T
    out, work = np.empty_like(h), np.empty_like(h)
    var.hessian(h, out, work)
    np.testing.assert_allclose(out, t.T @ h @ t, rtol=1e-10, atol=1e-6 * np.abs(out).max())
    assert np.array_equal(out, out.T)


def random_soft_qp(
    seed: int,
    n: int,
    n_c: int,
    dt: float,
    penalty: float,
    variables: bool,
    screening: bool = False,
    rows: int | None = None,
) -> SoftQP:
    """A strictly convex QP in U with dense soft and hard rows (n n_c of them, or ``rows``) and a
    binding box."""
    rng = np.random.default_rng(seed)
    n_u = n * n_c
    r = n_u if rows is None else rows
    soft = rng.random(r) < 0.6
    qp = SoftQP(
        n_u,
        soft,
        slack_penalty=penalty,
        eps_abs=1e-10,
        variables=VelocityVariables(n, n_c, dt) if variables else None,
        screening=screening,
    )
    m = rng.normal(size=(n_u, n_u))
    qp.H[:] = m @ m.T + 0.1 * np.eye(n_u)
    qp.g[:] = 100.0 * rng.normal(size=n_u)
    qp.G[:] = rng.normal(size=(r, n_u))
    # Rows met by U = 0, some with one side only.
    qp.lower[:] = -rng.random(r) - 0.1
    qp.upper[:] = rng.random(r) + 0.1
    qp.lower[rng.random(r) < 0.3] = -np.inf
    qp.box_lower[:], qp.box_upper[:] = -0.5, 0.5
    return qp


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("penalty", [1e3, 1e-2])
def test_soft_qp_in_velocities_has_the_solution_in_accelerations(seed: int, penalty: float) -> None:
    # rho 1e3: the hard stage's solution is the L1 one; 1e-2: the elastic stage relaxes rows.
    a = random_soft_qp(seed, 2, 4, 0.1, penalty, variables=False).solve()
    qp = random_soft_qp(seed, 2, 4, 0.1, penalty, variables=True)
    v = qp.solve(initial_u=np.zeros(8))
    assert v.elastic == a.elastic == (penalty < 1.0)
    np.testing.assert_allclose(v.u, a.u, atol=1e-6)
    np.testing.assert_allclose(v.row_slack, a.row_slack, atol=1e-6)
    assert np.abs(a.u).max() == pytest.approx(0.5, abs=1e-7)  # the box binds
    assert np.abs(v.u).max() <= 0.5 + 1e-8
    # ProxSuite saw the QP in y: the rows G T and the box's rows T after them, no box.
    assert qp.hard.C.shape == (qp.n_rows + 8, 8)
    assert not qp.hard_solver.box and qp.elastic_solver.box  # the slacks keep theirs


def test_soft_qp_in_velocities_returns_accelerations_when_cut_short() -> None:
    qp = random_soft_qp(0, 2, 4, 0.1, 1e3, variables=True)
    start = np.linspace(-0.3, 0.3, 8)
    res = qp.solve(initial_u=start, deadline_s=qp.clock() - 1.0)  # no time for one iteration
    assert res.deadline_hit and res.status == "deadline"
    np.testing.assert_allclose(res.u, start, atol=1e-14)  # U, not the velocity changes


def test_soft_qp_refuses_variables_of_another_size() -> None:
    with pytest.raises(SolverError, match="variables has 6 variables, the QP 8"):
        SoftQP(8, np.zeros(3, dtype=bool), 1.0, variables=VelocityVariables(2, 3, 0.1))


def test_qp_variables_setting_is_checked() -> None:
    with pytest.raises(ConfigError, match="qp_variables"):
        SQPSettings(qp_variables="jerk")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("horizon", "control"), [(6, 5), (10, 9), (10, 10), (20, 5), (20, 19), (40, 39)]
)
def test_auto_solves_in_velocities_from_ten_control_steps_on(horizon: int, control: int) -> None:
    prog = MPCProgramme(horizon_steps=horizon, control_horizon_steps=control)
    assert AUTO_VELOCITY_MIN_CONTROL_STEPS == 10
    long = control >= 10
    assert resolve_qp_variables("auto", prog) == ("velocity" if long else "acceleration")
    assert SQPSettings().qp_variables == "auto"
    for setting in ("acceleration", "velocity"):
        assert resolve_qp_variables(setting, prog) == setting


def sqp_plans(
    two_link: RobotModel, horizon: int, option: str, values: tuple[str, ...]
) -> list[tuple[SQPSolver, np.ndarray]]:
    """The converged plans of the two-link arm's stage at ``horizon`` (N_c = horizon - 1), one
    per value of the SQP setting ``option``, with their solvers."""
    ctx = paper_context(two_link, paper_features(two_link))
    prog = MPCProgramme(
        horizon_steps=horizon,
        control_horizon_steps=horizon - 1,
        torque_margin_Nm=PROGRAMME.torque_margin_Nm,
        torque_margin_beyond_first_Nm=PROGRAMME.torque_margin_beyond_first_Nm,
    )
    stage = make_stage(ctx, Q_START, dq0=np.array([0.2, -0.1]), n_p=horizon)
    out = []
    for value in values:
        solver = tight_sqp(ctx, prog, **{option: value})
        sol = solver.solve(stage)
        assert sol.converged
        out.append((solver, sol.u))
    return out


@pytest.mark.parametrize("horizon", [6, 20])
def test_sqp_in_velocities_solves_the_same_programme(two_link: RobotModel, horizon: int) -> None:
    (u_solver, u_plan), (y_solver, y_plan) = sqp_plans(
        two_link, horizon, "qp_variables", ("acceleration", "velocity")
    )
    assert u_solver.qp.variables is None and y_solver.qp.variables is not None
    np.testing.assert_allclose(y_plan, u_plan, atol=1e-5)
