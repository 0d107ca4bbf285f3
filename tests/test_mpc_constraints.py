"""Constraint families of docs/mpc.md: rows, violations, soft masks, the classical stack."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from paper_case import DIRECTION, Q_START, paper_context

from vampc.controllers.mpc.constraints import (
    AccelerationBox,
    DepthLimits,
    ForceLimit,
    ImageBounds,
    JointLimits,
    TerminalFeature,
    TorqueLimits,
    build_constraints,
    depths_vary,
    families,
    row_violation,
    torque_row_bounds_Nm,
)
from vampc.controllers.mpc.prediction import Predictor
from vampc.controllers.mpc.problem import MPCProgramme, MPCStage
from vampc.controllers.mpc.substeps import force_substep_schedule
from vampc.errors import ConfigError, ControllerError
from vampc.model.robot import RobotModel


@pytest.fixture(scope="module")
def setup(two_link: RobotModel):
    ctx = paper_context(two_link)
    prog = MPCProgramme()
    pred = Predictor(ctx.robot, ctx.features, ctx.environment, prog)
    s0 = ctx.features.features(Q_START)
    stage = MPCStage(
        0.0,
        Q_START,
        np.array([0.5, -0.2]),
        s0,
        np.zeros(3),
        DIRECTION,
        np.tile(ctx.desired_features_at(0.0), (6, 1)),
        np.full(6, 0.5),
    )
    pred.set_stage(stage)
    return ctx, prog, pred, stage


def lin_at(pred: Predictor, u: np.ndarray):
    return pred.linearise(np.asarray(u, dtype=float), pred.allocate())


def test_row_violation_is_the_distance_outside_the_bounds() -> None:
    v = row_violation(np.array([0.0, 3.0, -4.0]), np.array([-1.0, -1.0, -np.inf]), np.full(3, 2.0))
    np.testing.assert_allclose(v, [0.0, 1.0, 0.0])


def test_acceleration_box_maps_to_variable_bounds() -> None:
    box = AccelerationBox(np.array([5.0, 3.0]), 5)
    assert box.n_rows == 0
    lower, upper = box.box()
    np.testing.assert_allclose(upper, np.tile([5.0, 3.0], 5))
    np.testing.assert_allclose(lower, -upper)
    u_ok, u_bad = np.tile([4.0, -3.0], 5), np.tile([6.0, 0.0], 5)
    assert row_violation(u_ok, lower, upper).max() == 0.0
    assert row_violation(u_bad, lower, upper).max() == pytest.approx(1.0)
    with pytest.raises(ControllerError, match="acceleration_limit_rad_s2 must be a positive"):
        AccelerationBox(np.array([5.0, 0.0]), 5)


def test_torque_rows_are_the_predicted_torques_with_hard_first_step(setup) -> None:
    _ctx, _prog, pred, stage = setup
    torque = TorqueLimits(np.full(2, 20.0), 1.0, 6, pred.n_u, soft_beyond_first=True)
    assert not torque.rows.soft[:2].any() and torque.rows.soft[2:].all()
    np.testing.assert_allclose(torque.rows.upper, 19.0)
    lin = lin_at(pred, np.zeros(pred.n_u))
    rows = torque.linearise(lin, stage)
    np.testing.assert_allclose(rows.value, lin.tau.reshape(-1))
    assert rows.violation().max() == 0.0  # gravity alone ~ 12.6 N m
    # Full acceleration on joint 1 needs more than 19 N m at step 0.
    rows = torque.linearise(lin_at(pred, np.tile([5.0, 5.0], 5)), stage)
    assert rows.violation()[0] > 0.0
    # A torque offset o (the disturbance observer's -r): the rows bound T_i + o.
    offset = np.array([1.5, -0.25])
    shifted = replace(stage, torque_offset_Nm=offset)
    rows = torque.linearise(lin, shifted)
    np.testing.assert_allclose(rows.value, (lin.tau + offset).reshape(-1))
    np.testing.assert_allclose(torque.linearise(lin, stage).value, lin.tau.reshape(-1))
    hard = TorqueLimits(np.full(2, 20.0), 0.0, 6, pred.n_u, soft_beyond_first=False)
    assert not hard.rows.soft.any()
    with pytest.raises(ConfigError, match="leaves no room") as info:
        TorqueLimits(np.full(2, 20.0), 25.0, 6, pred.n_u)
    assert info.value.key == "torque_margin_Nm"


def test_later_torque_rows_keep_the_extra_margin(setup) -> None:
    ctx, _prog, pred, _stage = setup
    # Step 0: T_max - m_T; steps >= 1: T_max - m_T - m_T' (limits 20 and 10 N m).
    bounds = torque_row_bounds_Nm(np.array([20.0, 10.0]), 0.5, 0.75, 3)
    np.testing.assert_allclose(bounds, [[19.5, 9.5], [18.75, 8.75], [18.75, 8.75]])
    torque = TorqueLimits(np.array([20.0, 10.0]), 0.5, 6, pred.n_u, True, 0.75)
    np.testing.assert_allclose(torque.rows.upper[:2], [19.5, 9.5])
    np.testing.assert_allclose(torque.rows.upper[2:], np.tile([18.75, 8.75], 5))
    np.testing.assert_allclose(torque.rows.lower, -torque.rows.upper)
    assert not torque.rows.soft[:2].any() and torque.rows.soft[2:].all()
    # The programme's default reaches the stack: 20 - 0.5 - 0.75 at steps >= 1.
    default = MPCProgramme()
    assert default.torque_margin_beyond_first_Nm == 0.75
    stack = build_constraints(ctx, default, pred.matrices)
    rows = next(c for c in stack if c.family == "torque").rows
    np.testing.assert_allclose(rows.upper, np.r_[19.5, 19.5, np.full(10, 18.75)])
    # No room left at the later steps: the key of the extra margin; one step has none.
    with pytest.raises(ConfigError, match=r"on top of torque_margin_Nm = 0\.5 N m") as info:
        torque_row_bounds_Nm(np.array([20.0, 1.0]), 0.5, 0.5, 6)
    assert info.value.key == "torque_margin_beyond_first_Nm"
    assert torque_row_bounds_Nm(np.array([20.0, 1.0]), 0.5, 0.5, 1).shape == (1, 2)
    with pytest.raises(ConfigError, match="leaves no room") as info:
        torque_row_bounds_Nm(np.array([20.0, 1.0]), 1.0, 0.0, 6)
    assert info.value.key == "torque_margin_Nm"


def test_image_bounds_rows(setup) -> None:
    ctx, _prog, pred, stage = setup
    image = ImageBounds(ctx.image_lower_px, ctx.image_upper_px, 6, pred.n_u)
    lin = lin_at(pred, np.zeros(pred.n_u))
    rows = image.linearise(lin, stage)
    assert rows.soft.all() and rows.n_rows == 12
    np.testing.assert_allclose(rows.value, lin.s[1:].reshape(-1))
    assert rows.violation().max() == 0.0
    tight = ImageBounds(np.zeros(2), np.array([1280.0, 400.0]), 6, pred.n_u)  # v0 = 433 px
    assert tight.linearise(lin, stage).violation().max() > 30.0
    with pytest.raises(ControllerError, match="lower <= upper"):
        ImageBounds(np.ones(2), np.zeros(2), 6, pred.n_u)


def test_force_limit_rows_and_their_deactivation(setup) -> None:
    _ctx, _prog, pred, stage = setup
    force = ForceLimit(6, pred.n_u)
    lin = lin_at(pred, np.zeros(pred.n_u))
    rows = force.linearise(lin, stage)
    np.testing.assert_allclose(rows.value, 1e4 * lin.phi[1:])
    np.testing.assert_allclose(rows.upper, stage.force_upper_N)
    assert rows.violation().max() == 0.0  # 0.2 m from the wall
    lin.phi[3] = 1e-3  # 10 N predicted at step 3 > 0.5 N
    assert force.linearise(lin, stage).violation()[2] == pytest.approx(9.5)
    lin.has_force_model = False
    rows = force.linearise(lin, stage)
    assert np.all(rows.upper == np.inf) and np.all(rows.jacobian == 0.0)
    with pytest.raises(ConfigError, match="finite number > 0") as info:  # the programme's check
        MPCProgramme(k_fm_N_per_m=0.0)
    assert info.value.key == "k_fm_N_per_m"


def test_force_limit_rows_use_the_stage_stiffness(setup) -> None:
    """K phi <= F* + delta_f with the K of the stage's contact estimate (3x K_fm here)."""
    ctx, _prog, _pred, stage = setup
    prog = MPCProgramme(force_first_interval_times_s=(0.02, 0.04, 0.06, 0.08))
    pred = Predictor(ctx.robot, ctx.features, ctx.environment, prog)
    force = ForceLimit(6, pred.n_u, force_substep_schedule(prog))
    pred.set_stage(replace(stage, initial_penetration_m=2e-4, contact_stiffness_N_per_m=3e4))
    lin = lin_at(pred, np.tile([0.5, -0.5], 5))
    assert lin.contact_stiffness_N_per_m == 3e4
    rows = force.linearise(lin, stage)
    np.testing.assert_allclose(rows.value[:6], 3e4 * lin.phi[1:])
    np.testing.assert_allclose(rows.jacobian[:6], 3e4 * lin.dphi_du[1:])
    np.testing.assert_allclose(rows.value[6:], 3e4 * lin.substep_phi)
    np.testing.assert_allclose(rows.jacobian[6:], 3e4 * lin.substep_dphi_du)
    # At rest with u = 0 the tool stays put: every row is 3e4 N/m x 0.2 mm = 6 N.
    at_rest = replace(stage, dq0=np.zeros(2))
    pred.set_stage(replace(at_rest, initial_penetration_m=2e-4, contact_stiffness_N_per_m=3e4))
    rows = force.linearise(lin_at(pred, np.zeros(pred.n_u)), stage)
    np.testing.assert_allclose(rows.value, 6.0, rtol=1e-12)


def test_force_limit_rows_at_the_substeps(setup) -> None:
    ctx, _prog, _pred, stage = setup
    prog = MPCProgramme(force_first_interval_times_s=(0.02, 0.04, 0.06, 0.08))
    pred = Predictor(ctx.robot, ctx.features, ctx.environment, prog)
    sub = force_substep_schedule(prog)
    assert sub.count == 4 + 5  # the MPC times, then the midpoints of intervals 1 .. 5
    force = ForceLimit(6, pred.n_u, sub)
    assert force.n_rows == 6 + 9 and force.rows.soft.all()
    pred.set_stage(stage)
    lin = lin_at(pred, np.tile([0.5, -0.5], 5))
    rows = force.linearise(lin, stage)
    np.testing.assert_allclose(rows.value[:6], 1e4 * lin.phi[1:])
    np.testing.assert_allclose(rows.value[6:], 1e4 * lin.substep_phi)
    np.testing.assert_allclose(rows.jacobian[6:], 1e4 * lin.substep_dphi_du)
    # Without sub-step bounds in the stage: the bound of the grid point ending the interval.
    np.testing.assert_allclose(rows.upper[6:], stage.force_upper_N[sub.interval])
    bounds = np.linspace(0.5, 10.5, 9)
    given = MPCStage(**{**stage.__dict__, "force_upper_substeps_N": bounds})
    np.testing.assert_allclose(force.linearise(lin, given).upper[6:], bounds)
    # The stack of a programme carries the same rows.
    stack = build_constraints(ctx, prog, pred.matrices)
    assert next(c for c in stack if c.family == "force").n_rows == 15
    lin.has_force_model = False
    assert np.all(force.linearise(lin, stage).upper == np.inf)


def test_terminal_row_is_the_linearised_norm(setup) -> None:
    _ctx, _prog, pred, stage = setup
    term = TerminalFeature(100.0, pred.n_u)
    u = np.zeros(pred.n_u)
    lin = lin_at(pred, u)
    rows = term.linearise(lin, stage)
    e = lin.s[-1] - stage.reference_features_px[-1]
    assert rows.value[0] == pytest.approx(np.linalg.norm(e))
    assert rows.violation()[0] == pytest.approx(np.linalg.norm(e) - 100.0)  # ~254 px away
    # Gradient = finite difference of the norm.
    h = 1e-6
    for j in range(pred.n_u):
        du = np.zeros(pred.n_u)
        du[j] = h
        plus = np.linalg.norm(lin_at(pred, u + du).s[-1] - stage.reference_features_px[-1])
        minus = np.linalg.norm(lin_at(pred, u - du).s[-1] - stage.reference_features_px[-1])
        assert rows.jacobian[0, j] == pytest.approx((plus - minus) / (2 * h), rel=1e-5, abs=1e-6)
    # Skipped at a zero error.
    at_ref = MPCStage(**{**stage.__dict__, "reference_features_px": lin.s[1:].copy()})
    rows = term.linearise(lin, at_ref)
    assert rows.value[0] == 0.0 and not rows.jacobian.any()
    with pytest.raises(ConfigError, match="finite number > 0") as info:  # the programme's check
        MPCProgramme(terminal_tolerance_px=0.0)
    assert info.value.key == "terminal_tolerance_px"


def test_joint_limit_rows_are_exactly_linear(setup) -> None:
    _ctx, _prog, pred, stage = setup
    pos = JointLimits("position", np.array([-np.pi, -1.1]), np.array([np.pi, np.pi]), pred.matrices)
    vel = JointLimits("velocity", -np.full(2, 1.0), np.full(2, 1.0), pred.matrices)
    assert (pos.family, vel.family) == ("joint_position", "joint_velocity")
    u = np.tile([0.0, -2.0], 5)  # joint 2 speeds up from -0.2 rad/s to -1.4 rad/s
    lin = lin_at(pred, u)
    rows = pos.linearise(lin, stage)
    np.testing.assert_allclose(rows.value, lin.q[1:].reshape(-1))
    free = Q_START + 0.1 * np.arange(1, 7)[:, None] * stage.dq0  # q0 + i dt dq0
    np.testing.assert_allclose(rows.jacobian @ u + free.reshape(-1), rows.value, atol=1e-12)
    assert rows.violation().max() > 0.0  # q2 goes below -1.1 rad
    rows = vel.linearise(lin, stage)
    np.testing.assert_allclose(rows.value, lin.dq[1:].reshape(-1))
    assert rows.violation().max() == pytest.approx(0.4)  # dq2 = -1.4 rad/s at step 6
    assert vel.linearise(lin_at(pred, np.zeros(pred.n_u)), stage).violation().max() == 0.0
    with pytest.raises(ControllerError, match="'position' or 'velocity'"):
        JointLimits("torque", np.zeros(2), np.zeros(2), pred.matrices)
    with pytest.raises(ControllerError, match="exceed upper"):
        JointLimits("position", np.ones(2), np.zeros(2), pred.matrices)


def test_depth_rows_are_the_predicted_depths_where_active(setup) -> None:
    ctx, _prog, pred, stage = setup
    k = ctx.features.n_points
    u = np.tile([1.0, -0.5], 5)
    lin = lin_at(pred, u)
    depth = lin.depth_m[1:].reshape(-1)
    # Activation above every predicted depth: all rows active, lower bound Z_min.
    rows = DepthLimits(0.5 * depth.min(), 2.0 * depth.max(), k, 6, pred.n_u).linearise(lin, stage)
    assert rows.soft.all() and rows.n_rows == 6 * k
    np.testing.assert_array_equal(rows.value, depth)
    np.testing.assert_allclose(rows.lower, 0.5 * depth.min())
    assert rows.violation().max() == 0.0
    # Independent check: Z is the third camera coordinate of the tool point at q_6.
    camera = ctx.features.camera
    t_wc = camera.transform_camera_to_world()
    p_w = ctx.robot.ee_position(lin.q[-1])
    z_expected = t_wc[:3, 2] @ (p_w - t_wc[:3, 3])
    assert lin.depth_m[-1, 0] == pytest.approx(z_expected, rel=1e-12)
    # A Z_min above the depth: the rows are violated by Z_min - Z.
    high = DepthLimits(depth.max() + 0.1, depth.max() + 0.2, k, 6, pred.n_u)
    np.testing.assert_allclose(high.linearise(lin, stage).violation(), depth.max() + 0.1 - depth)


def test_depth_rows_are_empty_above_the_activation_depth(setup) -> None:
    ctx, _prog, pred, stage = setup
    k = ctx.features.n_points
    lin = lin_at(pred, np.zeros(pred.n_u))
    depth = lin.depth_m[1:].reshape(-1)
    family = DepthLimits(0.01, 0.5 * depth.min(), k, 6, pred.n_u)
    rows = family.linearise(lin, stage)
    assert not rows.jacobian.any() and not rows.value.any()
    assert np.all(rows.lower == -np.inf) and np.all(rows.upper == np.inf)
    # Rows active at one guess are emptied again at the next one above the activation depth.
    wide = DepthLimits(0.01, 2.0 * depth.max(), k, 6, pred.n_u)
    assert np.isfinite(wide.linearise(lin, stage).lower).all()
    wide.activation_m = 0.5 * depth.min()
    rows = wide.linearise(lin, stage)
    assert not rows.jacobian.any() and np.all(rows.lower == -np.inf)


def test_stacks_proposed_and_classical(setup) -> None:
    ctx, prog, pred, _stage = setup
    proposed = families(build_constraints(ctx, prog, pred.matrices))
    assert proposed == [
        "acceleration",
        "torque",
        "image",
        "force",
        "terminal",
        "joint_position",
        "joint_velocity",
    ]  # no depth rows: the planar arm moves parallel to the image plane (depth 2 m)
    assert not depths_vary(ctx.features)
    classical = MPCProgramme(torque_limits=False, force_limit=False)
    names = families(build_constraints(ctx, classical, pred.matrices))
    assert "torque" not in names and "force" not in names
    bad = paper_context(ctx.robot, torque_limit_Nm=np.full(3, 20.0))
    with pytest.raises(ControllerError, match="torque_limit_Nm must have shape"):
        build_constraints(bad, prog, pred.matrices)


def test_bind_moves_the_rows_into_stacked_buffers(setup) -> None:
    ctx, prog, pred, stage = setup
    stack = [c for c in build_constraints(ctx, prog, pred.matrices) if c.n_rows]
    reference = [c for c in build_constraints(ctx, prog, pred.matrices) if c.n_rows]
    n_rows = sum(c.n_rows for c in stack)
    jac, value = np.full((n_rows, pred.n_u), np.nan), np.full(n_rows, np.nan)
    lower, upper = np.full(n_rows, np.nan), np.full(n_rows, np.nan)
    start = 0
    for c in stack:
        sl = slice(start, start + c.n_rows)
        c.bind(jac[sl], value[sl], lower[sl], upper[sl])
        start = sl.stop
    # The constant parts are copied in at once (bounds, the joint limits' Jacobians) ...
    start = 0
    for c, ref in zip(stack, reference, strict=True):
        sl = slice(start, start + c.n_rows)
        np.testing.assert_array_equal(lower[sl], ref.rows.lower)
        np.testing.assert_array_equal(upper[sl], ref.rows.upper)
        if isinstance(c, JointLimits):
            np.testing.assert_array_equal(jac[sl], ref.rows.jacobian)
            assert not c.rows.jacobian.flags.writeable  # a constant Jacobian stays read-only
        start = sl.stop
    # ... and each linearisation writes its rows there, equal to an unbound family's.
    lin = lin_at(pred, np.tile([1.0, -2.0], 5))
    start = 0
    for c, ref in zip(stack, reference, strict=True):
        sl = slice(start, start + c.n_rows)
        rows = c.linearise(lin, stage)
        assert np.shares_memory(rows.value, value) and np.shares_memory(rows.jacobian, jac)
        expected = ref.linearise(lin, stage)
        for got, want in (
            (jac[sl], expected.jacobian),
            (value[sl], expected.value),
            (lower[sl], expected.lower),
            (upper[sl], expected.upper),
        ):
            np.testing.assert_array_equal(got, want)
        start = sl.stop
    with pytest.raises(ControllerError, match="buffer of shape"):
        stack[0].bind(jac[:1], value[:1], lower[:1], upper[:1])
