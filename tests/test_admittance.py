"""Tests of vampc.controllers.admittance: the visual-admittance generator (Eq. 10-19)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import paper_case
import pytest
from paper_case import Q_P1, paper_camera

from vampc.controllers.admittance import (
    AdmittanceParams,
    VisualAdmittance,
    admittance_drive,
    admittance_matrices,
    first_order_admittance_step,
    first_order_coefficients,
    ifcl_virtual_force_N,
    normal_force_N,
    second_order_admittance_step,
    translation_image_map,
)
from vampc.controllers.base import ControllerContext, Observation
from vampc.errors import ConfigError, ControllerError
from vampc.model.features import PointFeatures
from vampc.model.references import DesiredPath, PathPhase
from vampc.model.robot import RobotModel

TWO_LINK_URDF = Path(__file__).resolve().parents[1] / "robots" / "two_link" / "two_link.urdf"
DIRECTION_X = paper_case.DIRECTION
DT_S = 1e-3  # force-sensor period of Section 5
#: The paper's literal reading of Eq. 15: K_S = the environment's 10000 N/m (docs/theory.md).
LITERAL = AdmittanceParams(stiffness_N_per_m=10000.0)


def paper_context(points_tool_m: np.ndarray | None = None) -> ControllerContext:
    """Section 5 set-up: two-link arm, camera at (0, 0, -2) m, f = 1000 px, c = (0, 0), wall."""
    robot = RobotModel.from_urdf(TWO_LINK_URDF, "tool", gravity_world=(0.0, -9.81, 0.0))
    points = np.zeros((1, 3)) if points_tool_m is None else points_tool_m
    features = PointFeatures(paper_camera(), robot, points, "tool")
    path = DesiredPath((PathPhase("approach", "hold", 0.0, 5.0, np.array([1.5, 0.4, 0.0])),))
    return paper_case.paper_context(
        robot, features, path=path, desired_features_at=lambda t: features.desired(path.pose(t))
    )


def make_obs(
    ctx: ControllerContext,
    q: np.ndarray,
    force_world_N: np.ndarray | tuple[float, float, float],
    force_command_N: float,
    t_s: float = 0.0,
    dq: np.ndarray | None = None,
    desired_features_px: np.ndarray | None = None,
) -> Observation:
    """An observation at ``q`` (features measured exactly), force along +x commanded."""
    s = ctx.features.features(q)
    return Observation(
        t_s=t_s,
        q=q,
        dq=np.zeros_like(q) if dq is None else dq,
        features_px=s,
        camera_time_s=t_s,
        new_camera_frame=True,
        force_world_N=np.asarray(force_world_N, dtype=float),
        desired_features_px=s if desired_features_px is None else desired_features_px,
        desired_position_world=ctx.robot.ee_position(q),
        force_command_N=force_command_N,
        force_direction_world=DIRECTION_X,
        phase="interaction",
    )


@pytest.fixture(scope="module")
def ctx() -> ControllerContext:
    return paper_context()


def ideal_loop(
    ctx: ControllerContext, params: AdmittanceParams, duration_s: float, force_N: float = 10.0
) -> tuple[np.ndarray, np.ndarray]:
    """The ideal 1-D loop: the MPC tracks s_r perfectly, so the tool sits at p_d + e_p and the
    wall (K_S = 10000 N/m, K_D = 0.57 Ns/m, at p_d) feels F = K_S e_p + K_D e_p_dot."""
    adm = VisualAdmittance(ctx, params)
    pz = admittance_matrices(ctx.robot, ctx.features, Q_P1, params).pz_m_per_px
    force, previous, out = 0.0, 0.0, []
    for k in range(round(duration_s / DT_S)):
        offset = adm.update(make_obs(ctx, Q_P1, (force, 0.0, 0.0), force_N, t_s=k * DT_S), DT_S)
        penetration = float(pz[0] @ offset)
        force = max(0.0, 10000.0 * penetration + 0.57 * (penetration - previous) / DT_S)
        previous = penetration
        out.append(force)
    return np.arange(1, len(out) + 1) * DT_S, np.array(out)


def test_paper_geometry(ctx: ControllerContext) -> None:
    np.testing.assert_allclose(ctx.robot.ee_position(Q_P1)[:2], [1.5, 0.4], atol=1e-4)
    np.testing.assert_allclose(ctx.features.features(Q_P1), [750.0, 200.0], atol=0.1)


def test_offset_zero_without_force(ctx: ControllerContext) -> None:
    adm = VisualAdmittance(ctx)
    for k in range(200):
        q = Q_P1 + 0.01 * np.sin(0.1 * k)
        offset = adm.update(make_obs(ctx, q, (0.0, 0.0, 0.0), 0.0, t_s=k * DT_S), DT_S)
        assert np.array_equal(offset, np.zeros(2))
    assert np.array_equal(adm.offset_px, np.zeros(2))
    assert adm.integral_Ns == 0.0


def test_normal_force_is_projection(ctx: ControllerContext) -> None:
    assert normal_force_N(make_obs(ctx, Q_P1, (3.0, 4.0, 0.0), 0.0)) == 3.0


@pytest.mark.parametrize("stiffness", [10000.0, 0.0])
def test_sign_and_monotonic_growth(ctx: ControllerContext, stiffness: float) -> None:
    """Constant e_f > 0 (no contact, 10 N commanded): e_s grows along +u (into the wall)."""
    adm = VisualAdmittance(ctx, AdmittanceParams(stiffness_N_per_m=stiffness))
    offsets = np.array(
        [adm.update(make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), 10.0), DT_S) for _ in range(500)]
    )
    u = offsets[:, 0]
    assert u[0] > 0.0
    assert np.all(np.diff(u) > 0.0)
    # The camera looks along +z with identity rotation: world x maps to +u only.
    np.testing.assert_allclose(offsets[:, 1], 0.0, atol=1e-9 * abs(u[-1]))
    # The offset is the Cartesian displacement e_p = F_v / k_S along +x, seen at f / Z = 500 px/m.
    if stiffness > 0.0:
        np.testing.assert_allclose(u[-1], 500.0 * adm.virtual_force_N / stiffness, rtol=1e-3)


def test_negative_error_moves_away(ctx: ControllerContext) -> None:
    """Contact force with nothing commanded: the offset leaves the wall (-u)."""
    adm = VisualAdmittance(ctx, AdmittanceParams(stiffness_N_per_m=0.0))
    for _ in range(10):
        offset = adm.update(make_obs(ctx, Q_P1, (5.0, 0.0, 0.0), 0.0), DT_S)
    assert offset[0] < 0.0


@pytest.mark.parametrize(
    "params",
    [
        replace(LITERAL, ki_per_s=0.0, kd_s=0.0),  # paper's K_S, K_D: tau = 57 us
        replace(LITERAL, ki_per_s=0.0, kd_s=0.0, damping_Ns_per_m=500.0),  # tau = 50 ms
        replace(LITERAL, ki_per_s=0.0, kd_s=0.0, damping_Ns_per_m=0.0),  # static spring
        replace(LITERAL, ki_per_s=0.0, kd_s=0.0, damping_Ns_per_m=200.0, mass_kg=2.0),
    ],
)
def test_discrete_steady_state_matches_continuous(
    ctx: ControllerContext, params: AdmittanceParams
) -> None:
    """Constant f_pumi: the filter settles at K^_S^-1 f_pumi (Eq. 16 at e_s_dot = 0)."""
    adm = VisualAdmittance(ctx, params)
    obs = make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), 10.0)
    for _ in range(3000):
        offset = adm.update(obs, DT_S)
    mats = admittance_matrices(ctx.robot, ctx.features, Q_P1, params)
    f_pumi = mats.jsf_transpose @ (DIRECTION_X * adm.virtual_force_N)
    expected = np.linalg.solve(mats.k_hat_s_per_s2, f_pumi)
    np.testing.assert_allclose(offset, expected, rtol=1e-9, atol=1e-12)


def test_discrete_step_is_exact_first_order(ctx: ControllerContext) -> None:
    """K_M = 0: the step response is the exact sampled exponential of Eq. 17."""
    params = replace(LITERAL, ki_per_s=0.0, kd_s=0.0, damping_Ns_per_m=500.0)
    adm = VisualAdmittance(ctx, params)
    obs = make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), 10.0)
    u = np.array([adm.update(obs, DT_S)[0] for _ in range(100)])
    final = 500.0 * params.kp * 10.0 / params.stiffness_N_per_m
    t = np.arange(1, 101) * DT_S
    np.testing.assert_allclose(u, final * (1.0 - np.exp(-t / params.time_constant_s)), rtol=1e-3)


def test_image_space_model_equals_cartesian_admittance() -> None:
    """K^_S^+ f_pumi (Eq. 15-16) = J_s J^+ F / k_S, also with 2 points (m = 4 > n = 2)."""
    params = LITERAL
    for points in (np.zeros((1, 3)), np.array([[0.0, 0.0, 0.0], [0.05, 0.02, 0.0]])):
        c = paper_context(points)
        mats = admittance_matrices(c.robot, c.features, Q_P1, params)
        force = np.array([2.0, -1.0, 0.0])
        f_pumi = mats.jsf_transpose @ force
        image_space = np.linalg.lstsq(mats.k_hat_s_per_s2, f_pumi, rcond=1e-9)[0]
        cartesian = mats.image_map_px_per_m @ force / params.stiffness_N_per_m
        np.testing.assert_allclose(image_space, cartesian, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(mats.k_hat_s_per_s2 @ image_space, f_pumi, rtol=1e-8)
        # K^_D / K^_S = k_D / k_S: one time constant for the whole image (isotropic model).
        np.testing.assert_allclose(
            mats.k_hat_d_per_s * params.stiffness_N_per_m,
            mats.k_hat_s_per_s2 * params.damping_Ns_per_m,
        )


def test_translation_image_map_against_finite_differences(ctx: ControllerContext) -> None:
    """J_s J^+ e_p is the image motion of the tool moved by e_p (Newton IK), to O(|e_p|^2)."""
    robot, features = ctx.robot, ctx.features
    image_map = translation_image_map(features.jacobian(Q_P1), robot.ee_jacobian(Q_P1))
    p0 = robot.ee_position(Q_P1)
    for e_p in (np.array([1e-4, 0.0, 0.0]), np.array([0.0, 1e-4, 0.0])):
        q = Q_P1.copy()
        for _ in range(20):  # move the tool to p0 + e_p
            q = q + np.linalg.pinv(robot.ee_jacobian(q)) @ (p0 + e_p - robot.ee_position(q))
        np.testing.assert_allclose(robot.ee_position(q), p0 + e_p, atol=1e-12)
        moved = features.features(q) - features.features(Q_P1)
        np.testing.assert_allclose(image_map @ e_p, moved, rtol=1e-3, atol=1e-6)
    # 10 N at K_S = 10000 N/m is 1 mm of penetration, 0.5 px (Section 5).
    np.testing.assert_allclose(image_map @ np.array([1e-3, 0.0, 0.0]), [0.5, 0.0], atol=1e-9)
    mats = admittance_matrices(robot, features, Q_P1, AdmittanceParams())
    np.testing.assert_allclose(mats.pz_m_per_px @ image_map, np.diag([1.0, 1.0, 0.0]), atol=1e-9)


@pytest.mark.parametrize("mass_kg", [0.0, 2.0])
def test_update_is_the_equation_functions(ctx: ControllerContext, mass_kg: float) -> None:
    """update() = Eq. 19, then Eq. 12-15 (the drive), then Eq. 16 (or 14), step by step."""
    params = AdmittanceParams(stiffness_N_per_m=0.0, mass_kg=mass_kg)
    adm = VisualAdmittance(ctx, params)
    image_map = translation_image_map(ctx.features.jacobian(Q_P1), ctx.robot.ee_jacobian(Q_P1))
    offset, rate, integral, previous = np.zeros(2), np.zeros(2), 0.0, None
    for k, force in enumerate((0.0, 1.0, 3.0, 6.0, 8.0)):
        error = 10.0 - force
        integral += DT_S * error
        last = error if previous is None else previous
        virtual = ifcl_virtual_force_N(error, last, integral, DT_S, params)
        previous = error
        drive = admittance_drive(image_map, DIRECTION_X, virtual)
        if mass_kg == 0.0:
            offset = first_order_admittance_step(offset, drive, DT_S, params)
        else:
            offset, rate = second_order_admittance_step(offset, rate, drive, DT_S, params)
        got = adm.update(make_obs(ctx, Q_P1, (force, 0.0, 0.0), 10.0, t_s=k * DT_S), DT_S)
        np.testing.assert_array_equal(got, offset)
        assert adm.virtual_force_N == virtual
    # Eq. 19 by hand: F_v = K_d e_dot + K_p e + K_i int e.
    assert ifcl_virtual_force_N(2.0, 3.0, 0.5, 0.1, params) == pytest.approx(
        params.kd_s * (2.0 - 3.0) / 0.1 + params.kp * 2.0 + params.ki_per_s * 0.5
    )


@pytest.mark.parametrize("stiffness", [0.0, 10000.0])
def test_update_keeps_the_plain_step_after_a_force_free_start_and_a_new_period(
    ctx: ControllerContext, stiffness: float
) -> None:
    """The 1 kHz shortcuts of update() (a zero offset kept without arithmetic, the step
    coefficients kept per period) give the plain equation functions bit for bit."""
    params = AdmittanceParams(stiffness_N_per_m=stiffness)
    adm = VisualAdmittance(ctx, params)
    image_map = translation_image_map(ctx.features.jacobian(Q_P1), ctx.robot.ee_jacobian(Q_P1))
    offset, integral, previous = np.zeros(2), 0.0, None
    forces = (0.0, 0.0, 10.0, 10.0, 4.0, 12.0, 9.0, 10.0)  # no force error at first
    commands = (0.0, 0.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0)
    periods = (DT_S, DT_S, DT_S, DT_S, 2 * DT_S, 2 * DT_S, DT_S, DT_S)
    for k, (force, command, dt) in enumerate(zip(forces, commands, periods, strict=True)):
        error = command - force
        integral += dt * error
        virtual = ifcl_virtual_force_N(
            error, error if previous is None else previous, integral, dt, params
        )
        previous = error
        drive = admittance_drive(image_map, DIRECTION_X, virtual)
        offset = first_order_admittance_step(offset, drive, dt, params)
        obs = make_obs(ctx, Q_P1, (force, 0.0, 0.0), command, t_s=k * DT_S)
        np.testing.assert_array_equal(adm.update(obs, dt), offset)
        np.testing.assert_array_equal(adm.offset_px, offset)
    assert np.any(offset != 0.0)
    phi, gain = first_order_coefficients(DT_S, params)
    np.testing.assert_array_equal(
        first_order_admittance_step(offset, drive, DT_S, params), phi * offset + gain * drive
    )


def test_literal_reading_is_hopelessly_slow(ctx: ControllerContext) -> None:
    """Paper gains, k_S = 10000 N/m in K^_S: F_e = F_v, tau = (1 + K_p)/K_i ~ 1670 s."""
    _, force = ideal_loop(ctx, LITERAL, 2.0)
    assert force[-1] < 0.02  # of the 10 N commanded, after the 2 s the command lasts
    p = LITERAL
    expected = 10.0 - 10.0 / (1 + p.kp) * np.exp(-2.0 * p.ki_per_s / (1 + p.kp))
    assert force[-1] == pytest.approx(expected, rel=0.05)


def test_damper_reading_reaches_command(ctx: ControllerContext) -> None:
    """Paper gains, k_S = 0 (pure damper admittance): 10 N reached well within 2 s."""
    t, force = ideal_loop(ctx, AdmittanceParams(stiffness_N_per_m=0.0), 2.0)
    t90 = t[np.argmax(force >= 9.0)]
    assert t90 < 0.5
    assert abs(force[-1] - 10.0) < 0.5
    assert force.max() < 12.0  # the admittance alone overshoots by about 11 %


def test_integral_limit_clamps(ctx: ControllerContext) -> None:
    adm = VisualAdmittance(ctx, AdmittanceParams(integral_limit_Ns=0.05))
    for _ in range(100):
        adm.update(make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), 10.0), DT_S)
    assert adm.integral_Ns == 0.05


def test_reset_clears_state(ctx: ControllerContext) -> None:
    adm = VisualAdmittance(ctx, AdmittanceParams(stiffness_N_per_m=0.0))
    adm.update(make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), 10.0), DT_S)
    assert adm.offset_px[0] > 0.0
    adm.reset()
    assert np.array_equal(adm.offset_px, np.zeros(2))
    assert adm.integral_Ns == 0.0 and adm.virtual_force_N == 0.0


@pytest.mark.parametrize("dt", [0.0, -1e-3, float("nan")])
def test_bad_dt(ctx: ControllerContext, dt: float) -> None:
    adm = VisualAdmittance(ctx)
    with pytest.raises(ControllerError, match="dt_s must be > 0"):
        adm.update(make_obs(ctx, Q_P1, (0.0, 0.0, 0.0), 0.0), dt)


@pytest.mark.parametrize(
    ("change", "key", "match"),
    [
        ({"kp": -1.0}, "kp", "must be >= 0"),
        ({"ki_per_s": float("nan")}, "ki_per_s", "must be >= 0 \\(and finite\\)"),
        ({"kd_s": "a"}, "kd_s", "valid number"),
        ({"kp": True}, "kp", "valid number"),
        ({"stiffness_N_per_m": -5.0}, "stiffness_N_per_m", "must be >= 0"),
        ({"mass_kg": -1.0}, "mass_kg", "must be >= 0"),
        ({"integral_limit_Ns": 0.0}, "integral_limit_Ns", "must be a finite number > 0"),
        ({"damping_Ns_per_m": 0.0}, "damping_Ns_per_m", "needs stiffness_N_per_m > 0"),
        ({"gain": 1.0}, "gain", "unknown parameter 'gain'; expected one of: kp, ki_per_s"),
    ],
)
def test_params_validation(change: dict, key: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        replace(AdmittanceParams(), **change)
    assert info.value.key == key


def test_defaults() -> None:
    """The paper's gains; K_S = 0 by default, the pure-damper reading (docs/theory.md)."""
    p = AdmittanceParams()
    assert (p.kp, p.ki_per_s, p.kd_s) == (5e-4, 6e-4, 2e-5)
    assert (p.stiffness_N_per_m, p.damping_Ns_per_m, p.mass_kg) == (0.0, 0.57, 0.0)
    assert p.integral_limit_Ns is None
    assert p.time_constant_s == math.inf
    assert LITERAL.time_constant_s == pytest.approx(57e-6)
