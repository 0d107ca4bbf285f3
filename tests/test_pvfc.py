"""Tests of vampc.controllers.pvfc: image-space parallel force/position control (Controller 3)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from paper_case import Q_P1
from test_admittance import DIRECTION_X, make_obs, paper_context

from vampc.controllers.base import CONTROLLERS, ControllerContext, ControlOutput, make_controller
from vampc.controllers.ibvs import IBVSController
from vampc.controllers.pvfc import PVFCController, PVFCParams
from vampc.errors import ConfigError


def reference(out: ControlOutput) -> np.ndarray:
    """The reference s_r a PVFC step reports (never None for pvfc)."""
    assert out.reference_features_px is not None
    return out.reference_features_px


@pytest.fixture(scope="module")
def ctx() -> ControllerContext:
    return paper_context()


def test_registered_with_paper_gains(ctx: ControllerContext) -> None:
    assert CONTROLLERS["pvfc"] is PVFCController
    ctrl = make_controller("pvfc", ctx)
    assert isinstance(ctrl, PVFCController)
    p = ctrl.params
    assert (p.kv_per_s, p.kp_per_s2, p.ki_m_per_Ns, p.kf_m_per_N) == (7.5, 20.0, 0.01, 0.01)
    assert p.respect_limits and p.integral_limit_Ns is None


def test_zero_shift_without_force(ctx: ControllerContext) -> None:
    """No force commanded or felt: s_r = s_d exactly, and the torque is the IBVS one."""
    pvfc = PVFCController(ctx)
    ibvs = IBVSController(ctx, pvfc.params)  # same PD gains, no force loop
    s_d = ctx.features.features(Q_P1) + np.array([3.0, -2.0])
    q, dq = Q_P1 + 0.01, np.array([0.1, -0.2])
    for k in range(20):
        obs = make_obs(ctx, q, (0.0, 0.0, 0.0), 0.0, t_s=k * 1e-3, dq=dq, desired_features_px=s_d)
        out = pvfc.step(obs)
        assert np.array_equal(reference(out), s_d)
        np.testing.assert_array_equal(out.torque_Nm, ibvs.step(obs).torque_Nm)
    assert pvfc.integral_Ns == 0.0


def test_reference_shift_sign_and_size(ctx: ControllerContext) -> None:
    """e_f > 0: s_r moves along +u (world +x, into the wall) by J_s J^+ d (K_f e_f + K_i int)."""
    pvfc = PVFCController(ctx)
    s_d = ctx.features.features(Q_P1)
    shifts = []
    for k in range(5):
        obs = make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), 10.0, t_s=k * 1e-3)
        shifts.append(reference(pvfc.step(obs)) - s_d)
    shifts_px = np.array(shifts)
    assert np.all(shifts_px[:, 0] > 0.0)
    assert np.all(np.diff(shifts_px[:, 0]) > 0.0)  # the integral keeps pushing
    np.testing.assert_allclose(shifts_px[:, 1], 0.0, atol=1e-9)
    # 500 px/m at depth 2 m; x_f = 0.01 * 10 + 0.01 * (5 * 1e-3 * 10) m after 5 samples.
    np.testing.assert_allclose(shifts_px[-1, 0], 500.0 * (0.1 + 0.01 * 0.05), rtol=1e-6)
    # Contact force above the command: the reference leaves the wall.
    pvfc.reset()
    out = pvfc.step(make_obs(ctx, Q_P1, (20.0, 0.0, 0.0), 10.0))
    assert reference(out)[0] < s_d[0]
    assert out.info["force_error_N"] == -10.0


def test_torque_within_limits(ctx: ControllerContext) -> None:
    """A large force error and a large image error: |tau| <= 20 N m and |ddq| <= 5 rad/s^2."""
    pvfc = PVFCController(ctx)
    s_d = ctx.features.features(Q_P1) + np.array([300.0, 200.0])
    rng = np.random.default_rng(0)
    for k in range(50):
        q = Q_P1 + rng.normal(0.0, 0.05, 2)
        dq = rng.normal(0.0, 0.5, 2)
        force = (rng.uniform(0.0, 30.0), 0.0, 0.0)
        obs = make_obs(ctx, q, force, 10.0, t_s=k * 1e-3, dq=dq, desired_features_px=s_d)
        out = pvfc.step(obs)
        assert np.all(np.abs(out.torque_Nm) <= ctx.torque_limit_Nm + 1e-9)
        assert 0.0 <= out.info["alpha"] <= 1.0
        mass = ctx.robot.mass_matrix(q)
        bias = ctx.robot.nonlinear_effects(q, dq) + ctx.robot.ee_jacobian(q).T @ obs.force_world_N
        ddq = np.linalg.solve(mass, out.torque_Nm - bias)
        assert np.all(np.abs(ddq) <= ctx.acceleration_limit_rad_s2 + 1e-9)


def test_torque_clipped_when_bias_exceeds_limits(ctx: ControllerContext) -> None:
    """200 N of contact force: J^T F alone exceeds 20 N m; the command is clipped."""
    pvfc = PVFCController(ctx)
    out = pvfc.step(make_obs(ctx, Q_P1, (200.0, 0.0, 0.0), 10.0))
    assert out.info["alpha"] == 0.0 and out.info["torque_clipped"]
    assert np.all(np.abs(out.torque_Nm) <= ctx.torque_limit_Nm)
    assert np.max(np.abs(out.torque_Nm)) == pytest.approx(20.0)


def test_integral_limit_and_reset(ctx: ControllerContext) -> None:
    pvfc = PVFCController(ctx, PVFCParams(integral_limit_Ns=0.02))
    for k in range(10):
        pvfc.step(make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), 10.0, t_s=k * 1e-3))
    assert pvfc.integral_Ns == 0.02
    pvfc.reset()
    assert pvfc.integral_Ns == 0.0


def test_force_direction_is_used(ctx: ControllerContext) -> None:
    """The shift follows obs.force_direction_world (here -x gives -u)."""
    pvfc = PVFCController(ctx)
    obs = replace(make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), 10.0), force_direction_world=-DIRECTION_X)
    out = pvfc.step(obs)
    assert reference(out)[0] < obs.desired_features_px[0]


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ({"kf_m_per_N": -0.1}, "params.kf_m_per_N': must be >= 0 \\(and finite\\)"),
        ({"ki_m_per_Ns": float("inf")}, "params.ki_m_per_Ns': must be >= 0 \\(and finite\\)"),
        ({"integral_limit_Ns": -1.0}, "params.integral_limit_Ns': must be a finite number > 0"),
        ({"kp_per_s2": -20.0}, "params.kp_per_s2': must be >= 0"),
        ({"respect_limits": 1}, "params.respect_limits': Input should be a valid boolean"),
        ({"kf": 0.01}, "unknown parameter"),
    ],
)
def test_params_validation(ctx: ControllerContext, values: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        make_controller("pvfc", ctx, values)


def test_closed_loop_two_link_paper() -> None:
    """Section 5 with Controller 3: converges, reaches 10 N, stays within +-20 N m (~2 s)."""
    scenario_mod = pytest.importorskip("vampc.scenario.load")
    simulator = pytest.importorskip("vampc.sim.loop")
    metrics = pytest.importorskip("vampc.analysis.metrics")
    path = Path(__file__).resolve().parents[1] / "scenarios" / "two_link_paper.yaml"
    scenario = scenario_mod.load_scenario(path)
    log = simulator.simulate(scenario, simulator.build_controller(scenario, "pvfc"))
    result = metrics.compute_metrics(log, scenario)
    assert result["convergence_time_s"] is not None and result["convergence_time_s"] < 1.5
    assert result["torque_limit_violation_Nm"] == 0.0
    force = log.normal_force_N
    late = (log.t_s >= 3.0) & (log.t_s < 4.0)
    assert abs(float(np.mean(force[late])) - 10.0) < 0.5
    assert result["peak_normal_force_N"] > 15.0  # the parallel scheme overshoots (Section 5.2)
