"""Tests of vampc.controllers.ibvs: the closed loop, the limit scaling and Eq. 8 solved for ddq."""

from __future__ import annotations

import numpy as np
import pytest

from vampc.analysis.metrics import compute_metrics, image_error_px
from vampc.controllers.base import Observation, controller_names
from vampc.controllers.ibvs import (
    IBVSController,
    IBVSParams,
    image_space_acceleration,
    limit_scaling,
)
from vampc.errors import ConfigError
from vampc.model.features import PointFeatures
from vampc.scenario.load import Scenario
from vampc.sim.loop import Log, build_controller, simulate

P1_WORLD = np.array([1.5, 0.4, 0.0])


@pytest.fixture(scope="module")
def paper_log(paper_scenario: Scenario) -> Log:
    return simulate(paper_scenario, "ibvs", duration_s=1.5)


@pytest.fixture(scope="module")
def ur5_log(ur5_scenario: Scenario) -> Log:
    return simulate(ur5_scenario, "ibvs", duration_s=1.2)


def observation(scenario: Scenario, q: np.ndarray, dq: np.ndarray, **kw) -> Observation:
    values = {
        "t_s": 0.0,
        "q": q,
        "dq": dq,
        "features_px": scenario.features(q),
        "camera_time_s": 0.0,
        "new_camera_frame": True,
        "force_world_N": np.zeros(3),
        "desired_features_px": scenario.desired_features(0.0),
        "desired_position_world": scenario.path_reference.position(0.0),
        "force_command_N": 0.0,
        "force_direction_world": np.array([1.0, 0.0, 0.0]),
        "phase": "approach",
    }
    values.update(kw)
    return Observation(**values)


# --------------------------------------------------------------------------------------------------
# Closed loop
# --------------------------------------------------------------------------------------------------


def test_ibvs_is_registered() -> None:
    assert "ibvs" in controller_names()


def test_two_link_converges_to_p1_within_the_limits(
    paper_log: Log, paper_scenario: Scenario
) -> None:
    m = compute_metrics(paper_log, paper_scenario)
    assert m["convergence_time_s"] is not None
    assert m["convergence_time_s"] < 1.5
    np.testing.assert_allclose(paper_log.true_features_px[-1], [750.0, 200.0], atol=5.0)
    assert np.linalg.norm(paper_log.position_world[-1] - P1_WORLD) < 5e-3
    # Eq. 30: |tau| <= 20 N m -- on the command itself, not only after saturation
    assert np.abs(paper_log.tau_cmd_Nm).max() <= 20.0 + 1e-9
    assert m["torque_limit_violation_Nm"] == 0.0
    assert m["image_bound_violation_px"] == 0.0
    # the plant is the controller's model: the realised acceleration respects |ddq| <= 5 rad/s^2
    ddq = np.diff(paper_log.dq, axis=0) * 1000.0
    assert np.abs(ddq).max() <= 5.0 * (1 + 1e-9)
    # the approach stops at the wall without touching it
    assert np.max(paper_log.normal_force_N) == 0.0


def test_two_link_image_error_decreases(paper_log: Log) -> None:
    err = image_error_px(paper_log)
    assert err[0] > 200.0
    samples = err[::100]
    assert np.all(np.diff(samples) < 0)
    assert err[-1] < 2.0


def test_ur5_converges(ur5_log: Log, ur5_scenario: Scenario) -> None:
    m = compute_metrics(ur5_log, ur5_scenario)
    assert m["convergence_time_s"] is not None
    assert m["convergence_time_s"] < 1.2
    assert image_error_px(ur5_log)[-1] < 2.0
    np.testing.assert_allclose(ur5_log.position_world[-1], [0.45, 0.15, 0.30], atol=5e-3)
    assert m["torque_limit_violation_Nm"] == 0.0
    assert m["image_bound_violation_px"] == 0.0
    ddq = np.diff(ur5_log.dq, axis=0) * 1000.0
    assert np.abs(ddq).max() <= 5.0 * (1 + 1e-9)


def test_step_reports_alpha_and_computed_torque(paper_scenario: Scenario) -> None:
    ctrl = build_controller(paper_scenario, "ibvs")
    ctrl.reset()
    q, dq = paper_scenario.initial_q, np.array([0.3, -0.2])
    out = ctrl.step(observation(paper_scenario, q, dq))
    alpha = out.info["alpha"]
    assert 0.0 < alpha < 1.0  # 233 px of error: the unscaled command breaks a limit
    np.testing.assert_array_equal(out.reference_features_px, paper_scenario.desired_features(0.0))
    assert out.torque_Nm.shape == (2,)
    # the scaled command sits on a limit: a torque or an acceleration bound is active
    robot = paper_scenario.robot
    ddq = np.linalg.solve(robot.mass_matrix(q), out.torque_Nm - robot.nonlinear_effects(q, dq))
    on_torque = np.isclose(np.abs(out.torque_Nm), 20.0, rtol=1e-9).any()
    on_accel = np.isclose(np.abs(ddq), 5.0, rtol=1e-9).any()
    assert on_torque or on_accel
    assert np.all(np.abs(out.torque_Nm) <= 20.0 + 1e-9)
    assert np.all(np.abs(ddq) <= 5.0 + 1e-9)


def test_without_limits_alpha_is_one(paper_scenario: Scenario) -> None:
    q, dq = paper_scenario.initial_q, np.zeros(2)
    free = build_controller(paper_scenario, "ibvs", {"respect_limits": False})
    out = free.step(observation(paper_scenario, q, dq))
    assert out.info["alpha"] == 1.0
    robot = paper_scenario.robot
    ddq = np.linalg.solve(robot.mass_matrix(q), out.torque_Nm - robot.nonlinear_effects(q, dq))
    assert np.abs(ddq).max() > 5.0  # the 5 rad/s^2 limit is ignored
    limited = build_controller(paper_scenario, "ibvs").step(observation(paper_scenario, q, dq))
    alpha = limited.info["alpha"]
    assert 0.0 < alpha < 1.0
    # the same direction, scaled: tau - b = alpha (tau_free - b)
    bias = robot.nonlinear_effects(q, dq)
    np.testing.assert_allclose(limited.torque_Nm - bias, alpha * (out.torque_Nm - bias), rtol=1e-12)


def test_held_frame_is_corrected_with_the_jacobian(paper_scenario: Scenario) -> None:
    """Between frames, s = s_frame + J_s (q - q_frame): same torque as a fresh corrected frame."""
    q0 = paper_scenario.initial_q
    q1 = q0 + np.array([0.002, -0.001])
    dq = np.array([0.2, -0.1])
    s_frame = paper_scenario.features(q0)
    held = build_controller(paper_scenario, "ibvs")
    held.reset()
    held.step(observation(paper_scenario, q0, dq))
    out_held = held.step(
        observation(paper_scenario, q1, dq, features_px=s_frame, new_camera_frame=False)
    )
    corrected = s_frame + paper_scenario.feature_jacobian(q1) @ (q1 - q0)
    fresh = build_controller(paper_scenario, "ibvs")
    out_fresh = fresh.step(observation(paper_scenario, q1, dq, features_px=corrected))
    np.testing.assert_allclose(out_held.torque_Nm, out_fresh.torque_Nm, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "name", ["kp_per_s2", "kv_per_s", "null_space_damping_per_s", "damping_px"]
)
def test_negative_or_nan_gains_are_refused(name: str) -> None:
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match=r"must be >= 0 \(and finite\)") as info:
            IBVSParams(**{name: bad})
        assert info.value.key == name


def test_controller_class() -> None:
    assert IBVSController.name == "ibvs"
    assert IBVSController.Params is IBVSParams


# --------------------------------------------------------------------------------------------------
# limit_scaling against brute force
# --------------------------------------------------------------------------------------------------


def brute_force_alpha(mass, ddq, bias, tau_max, a_max, samples: int = 20001) -> float:
    alphas = np.linspace(0.0, 1.0, samples)
    torque = alphas[:, None] * (mass @ ddq)[None, :] + bias[None, :]
    ok = np.all(np.abs(torque) <= tau_max, axis=1) & np.all(
        np.abs(alphas[:, None] * ddq[None, :]) <= a_max, axis=1
    )
    assert ok[0]  # alpha = 0 is feasible when |bias| < tau_max
    # the feasible set is an interval [0, alpha*]
    first_bad = np.flatnonzero(~ok)
    assert first_bad.size == 0 or np.all(~ok[first_bad[0] :])
    return float(alphas[ok].max())


def random_case(rng: np.random.Generator, n: int):
    a = rng.normal(size=(n, n))
    mass = a @ a.T + 0.1 * np.eye(n)
    ddq = rng.normal(scale=rng.choice([0.5, 5.0, 50.0]), size=n)
    tau_max = rng.uniform(5.0, 30.0, size=n)
    bias = rng.uniform(-0.9, 0.9, size=n) * tau_max
    a_max = rng.uniform(1.0, 10.0, size=n)
    if rng.random() < 0.3:
        a_max = np.full(n, np.inf)
    return mass, ddq, bias, tau_max, a_max


def test_limit_scaling_matches_brute_force() -> None:
    rng = np.random.default_rng(20240611)
    saturated = 0
    for trial in range(300):
        n = int(rng.integers(1, 7))
        mass, ddq, bias, tau_max, a_max = random_case(rng, n)
        alpha = limit_scaling(mass, ddq, bias, tau_max, a_max)
        expected = brute_force_alpha(mass, ddq, bias, tau_max, a_max)
        assert expected - 1e-12 <= alpha <= expected + 1.0 / 20000 + 1e-12, trial
        assert 0.0 <= alpha <= 1.0
        # feasible at alpha, and alpha < 1 only when a constraint is active there
        torque = alpha * (mass @ ddq) + bias
        assert np.all(np.abs(torque) <= tau_max * (1 + 1e-12) + 1e-12), trial
        assert np.all(np.abs(alpha * ddq) <= a_max * (1 + 1e-12)), trial
        if alpha < 1.0:
            saturated += 1
            active = np.isclose(np.abs(torque), tau_max, rtol=1e-9) | np.isclose(
                np.abs(alpha * ddq), a_max, rtol=1e-9
            )
            assert active.any(), trial
    assert 50 < saturated < 290  # both cases are exercised


def test_limit_scaling_edge_cases() -> None:
    mass = np.diag([2.0, 1.0])
    tau_max = np.array([10.0, 10.0])
    a_max = np.array([5.0, 5.0])
    # no acceleration: nothing to scale
    assert limit_scaling(mass, np.zeros(2), np.array([1.0, -1.0]), tau_max, a_max) == 1.0
    # within all limits: alpha = 1
    assert limit_scaling(mass, np.array([1.0, 1.0]), np.zeros(2), tau_max, a_max) == 1.0
    # the acceleration limit binds: ddq = 10 -> alpha = 0.5
    assert limit_scaling(mass, np.array([0.0, 10.0]), np.zeros(2), tau_max, a_max) == 0.5
    # the torque limit binds: M ddq = (8, 0), bias 6 -> (10 - 6) / 8
    assert (
        limit_scaling(mass, np.array([4.0, 0.0]), np.array([6.0, 0.0]), tau_max, np.full(2, 9.0))
        == 0.5
    )
    # negative direction: M ddq = (-8, 0), bias 6 -> (-10 - 6) / -8 = 2 -> clipped to 1
    assert (
        limit_scaling(mass, np.array([-4.0, 0.0]), np.array([6.0, 0.0]), tau_max, a_max * 9) == 1.0
    )
    # the bias torque alone breaks a limit: alpha = 0
    assert limit_scaling(mass, np.array([1.0, 0.0]), np.array([0.0, -12.0]), tau_max, a_max) == 0.0


# --------------------------------------------------------------------------------------------------
# image_space_acceleration: J_s ddq + P dq = s_ddot (Eq. 8)
# --------------------------------------------------------------------------------------------------


def test_square_jacobian_realises_the_feature_acceleration(paper_scenario: Scenario) -> None:
    features = paper_scenario.point_features
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = paper_scenario.initial_q + rng.uniform(-0.3, 0.3, size=2)
        dq = rng.uniform(-1.0, 1.0, size=2)
        s_ddot = rng.uniform(-500.0, 500.0, size=2)
        _, jac, drift = features.features_jacobian_drift(q, dq)
        assert jac.shape == (2, 2)
        exact = image_space_acceleration(jac, drift, s_ddot, dq, 5.0, 0.0)
        np.testing.assert_allclose(jac @ exact + drift, s_ddot, rtol=1e-10, atol=1e-8)
        np.testing.assert_allclose(exact, np.linalg.solve(jac, s_ddot - drift), rtol=1e-10)
        # square and full rank: no null space, so the null-space damping does nothing
        np.testing.assert_allclose(
            image_space_acceleration(jac, drift, s_ddot, dq, 0.0, 0.0), exact, rtol=1e-10
        )
        # the default damping (1e-3 px/rad against ~1000 px/rad) changes it negligibly
        damped = image_space_acceleration(jac, drift, s_ddot, dq, 5.0, 1e-3)
        np.testing.assert_allclose(jac @ damped + drift, s_ddot, rtol=1e-6, atol=1e-6)


def test_feature_acceleration_is_realised_along_the_motion(paper_scenario: Scenario) -> None:
    """Integrating q(t) = q + dq t + ddq t^2 / 2, the features accelerate by s_ddot at t = 0."""
    features = paper_scenario.point_features
    q = paper_scenario.initial_q + np.array([0.1, -0.2])
    dq = np.array([0.4, -0.7])
    s_ddot = np.array([120.0, -80.0])
    _, jac, drift = features.features_jacobian_drift(q, dq)
    ddq = image_space_acceleration(jac, drift, s_ddot, dq, 5.0, 0.0)
    h = 1e-4

    def s(t: float) -> np.ndarray:
        return features.features(q + dq * t + 0.5 * ddq * t**2)

    second_difference = (s(h) - 2.0 * s(0.0) + s(-h)) / h**2
    np.testing.assert_allclose(second_difference, s_ddot, rtol=1e-4, atol=1e-2)


def one_point_ur5_task(ur5_scenario: Scenario):
    """One point on the UR5 (J_s is 2 x 6, a 4-dimensional null space) at a moving state."""
    features = PointFeatures(
        ur5_scenario.camera, ur5_scenario.robot, ur5_scenario.point_features.points[:1], "tool0"
    )
    dq = np.array([0.1, -0.2, 0.3, 0.1, -0.1, 0.2])
    _, jac, drift = features.features_jacobian_drift(ur5_scenario.initial_q, dq)
    assert jac.shape == (2, 6)
    return jac, drift, dq, np.array([50.0, -30.0])


def reference_dls(jac, drift, s_ddot, dq, k_n, damping):
    """J^+ = J^T (J J^T + lambda^2 I)^-1 (well conditioned for a wide J), plus null-space term."""
    pinv = jac.T @ np.linalg.inv(jac @ jac.T + damping**2 * np.eye(jac.shape[0]))
    return pinv @ (s_ddot - drift) - (np.eye(jac.shape[1]) - pinv @ jac) @ (k_n * dq)


def test_redundant_robot_adds_null_space_damping(ur5_scenario: Scenario) -> None:
    jac, drift, dq, s_ddot = one_point_ur5_task(ur5_scenario)
    damping = IBVSParams().damping_px
    plain = image_space_acceleration(jac, drift, s_ddot, dq, 0.0, damping)
    damped = image_space_acceleration(jac, drift, s_ddot, dq, 5.0, damping)
    np.testing.assert_allclose(jac @ plain + drift, s_ddot, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(jac @ damped + drift, s_ddot, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(
        plain, reference_dls(jac, drift, s_ddot, dq, 0.0, damping), rtol=1e-4, atol=1e-5
    )
    np.testing.assert_allclose(
        damped, reference_dls(jac, drift, s_ddot, dq, 5.0, damping), rtol=1e-4, atol=1e-5
    )
    # the null-space term does not disturb the task
    np.testing.assert_allclose(jac @ (damped - plain), 0.0, atol=1e-5)


def test_redundant_robot_without_damping(ur5_scenario: Scenario) -> None:
    jac, drift, dq, s_ddot = one_point_ur5_task(ur5_scenario)
    got = image_space_acceleration(jac, drift, s_ddot, dq, 5.0, 0.0)
    np.testing.assert_allclose(got, reference_dls(jac, drift, s_ddot, dq, 5.0, 0.0), atol=1e-6)
