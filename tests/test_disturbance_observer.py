"""The generalized-momentum disturbance observer (vampc.controllers.disturbance_observer).

The true plant is Pinocchio's forward dynamics of the *true* robot (PinocchioPlant, or the closed
forms of Eq. 29); the observer runs on a robot model with scaled link masses. Expectations are
closed forms: ``tau_dist = (M_model - M_true) ddq + (h_model - h_true)``, at rest
``G_model - G_true``, and the first-order response ``d (1 - exp(-K_O t))``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import PAPER_SCENARIO, scenario_dict
from scenario_overrides import apply_overrides

from vampc.analysis.metrics import compute_metrics
from vampc.controllers.disturbance_observer import DisturbanceObserver, DisturbanceObserverParams
from vampc.errors import ConfigError, ControllerError
from vampc.model.contact import ContactPlane, Environment
from vampc.model.mismatch import scaled_link_inertias
from vampc.model.robot import RobotModel
from vampc.scenario.load import scenario_from_mapping
from vampc.sim.loop import simulate
from vampc.sim.plant import PinocchioPlant

DT_S = 1e-3  # the plant rate of the paper (1 kHz)
Q_REST = np.array([1.0, -1.0])
Q_WALL = np.array([0.74, -1.08])  # tip 7 mm in front of the wall x = 1.5 m
WALL = Environment(
    (ContactPlane(np.array([1.5, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0]), 1e4, 0.57),)
)
# Eq. 29 / Table 1: m1, m2 (kg), l1, lc1, lc2 (m); point masses; gravity along -y.
M1, M2, L1, LC1, LC2, G_Y = 1.5, 1.0, 1.0, 0.5, 0.4, 9.81


def two_link_gravity(q: np.ndarray, mass_scale: float = 1.0) -> np.ndarray:
    """Eq. 29's G(q) of the point-mass two-link arm with both masses scaled, N m."""
    m1, m2 = M1 * mass_scale, M2 * mass_scale
    c1, c12 = math.cos(q[0]), math.cos(q[0] + q[1])
    return G_Y * np.array([(m1 * LC1 + m2 * L1) * c1 + m2 * LC2 * c12, m2 * LC2 * c12])


def scaled(robot: RobotModel, scale: float) -> RobotModel:
    """The robot with every link mass and inertia scaled (M, C and G scale by ``scale``)."""
    return scaled_link_inertias(robot, scale, scale)


def observer(robot: RobotModel, bandwidth_per_s: float = 20.0, **kwargs) -> DisturbanceObserver:
    return DisturbanceObserver(robot, DisturbanceObserverParams(bandwidth_per_s), **kwargs)


def test_params_default_and_checks() -> None:
    assert DisturbanceObserverParams().bandwidth_per_s == 50.0
    for bad in (0.0, -5.0, math.inf, math.nan):
        with pytest.raises(ConfigError, match="finite number > 0") as info:
            DisturbanceObserverParams(bandwidth_per_s=bad)
        assert info.value.key == "bandwidth_per_s"
    with pytest.raises(ConfigError, match="unknown parameter 'gain'"):
        DisturbanceObserverParams(gain=3.0)  # type: ignore[call-arg]


@pytest.mark.parametrize(("scale", "bandwidth_per_s"), [(0.9, 20.0), (1.1, 10.0), (0.5, 50.0)])
def test_static_hold_is_a_first_order_step_to_the_gravity_error(
    two_link: RobotModel, scale: float, bandwidth_per_s: float
) -> None:
    """Held at rest by tau = G_true: r(t) = (G_model - G_true)(1 - exp(-K_O t)) (Eq. 29's G)."""
    model = scaled(two_link, scale)
    obs = observer(model, bandwidth_per_s)
    d = two_link_gravity(Q_REST, scale) - two_link_gravity(Q_REST)  # closed form, exact
    tau = two_link_gravity(Q_REST)  # holds the true arm at rest
    zero = np.zeros(2)
    np.testing.assert_array_equal(obs.update(Q_REST, zero, tau, zero, DT_S), zero)  # p(0)
    steps = round(6.0 / bandwidth_per_s / DT_S)
    for k in range(1, steps + 1):
        r = obs.update(Q_REST, zero, tau, zero, DT_S)
        expected = d * -math.expm1(-bandwidth_per_s * k * DT_S)
        np.testing.assert_allclose(r, expected, rtol=1e-9, atol=1e-12)
        if k * DT_S >= 5.0 / bandwidth_per_s:
            assert np.all(np.abs(r - d) <= 0.02 * np.abs(d))
    np.testing.assert_array_equal(obs.estimate_Nm, r)


def test_the_step_response_does_not_depend_on_the_sampling(two_link: RobotModel) -> None:
    """The exact discretisation: the same r(t) at 1 kHz and 100 Hz, stable at K_O dt = 5."""
    model = scaled(two_link, 1.1)
    d = two_link_gravity(Q_REST, 1.1) - two_link_gravity(Q_REST)
    tau, zero = two_link_gravity(Q_REST), np.zeros(2)
    for dt, bandwidth_per_s in ((1e-3, 20.0), (1e-2, 20.0), (1e-2, 500.0)):
        obs = observer(model, bandwidth_per_s)
        obs.update(Q_REST, zero, tau, zero, dt)
        for _ in range(10):
            r = obs.update(Q_REST, zero, tau, zero, dt)
        np.testing.assert_allclose(r, d * -math.expm1(-bandwidth_per_s * 10 * dt), rtol=1e-9)


def test_moving_arm_is_the_low_pass_of_the_true_disturbance(two_link: RobotModel) -> None:
    """A moving true arm: r is the first-order low pass of (M_m - M_t) ddq + (h_m - h_t)."""
    model = scaled(two_link, 1.1)
    plant = PinocchioPlant(two_link, Environment())
    state = plant.reset(Q_REST, np.zeros(2))
    k_o = 20.0
    obs = observer(model, k_o)
    obs.update(state.q, state.dq, np.zeros(2), np.zeros(2), DT_S)
    alpha = -math.expm1(-k_o * DT_S)
    low_pass, previous = np.zeros(2), None
    errors, lag_errors, rates, sizes = [], [], [], []
    for k in range(3000):
        t = k * DT_S
        q_ref = Q_REST + 0.3 * np.array([math.sin(1.5 * t), math.sin(2.0 * t)])
        tau = two_link.gravity_torque(state.q) + 100.0 * (q_ref - state.q) - 20.0 * state.dq
        ddq = two_link.forward_dynamics(state.q, state.dq, tau)  # the true arm's acceleration
        # tau_dist = M_m ddq + h_m - tau (the model's Eq. 1 residual), independently of p.
        d = model.inverse_dynamics(state.q, state.dq, ddq) - tau
        low_pass += alpha * (d - low_pass)
        state = plant.step(tau, DT_S)
        r = obs.update(state.q, state.dq, tau, np.zeros(2), DT_S)
        if previous is not None:
            rates.append(np.abs(d - previous) / DT_S)
        previous = d
        if t >= 5.0 / k_o:
            errors.append(np.abs(r - low_pass))
            lag_errors.append(np.abs(r - d))
            sizes.append(np.abs(d))
    size = np.max(sizes)
    assert size > 1.0  # the disturbance is not negligible
    assert np.max(errors) <= 1e-9 * size  # the observer is the low pass (to rounding)
    # A first-order filter lags a signal by at most max|d'| / K_O (plus the 0.1 %).
    assert np.max(lag_errors) <= np.max(rates) / k_o


def test_with_the_true_model_the_estimate_stays_zero(two_link: RobotModel) -> None:
    """On a semi-implicit Euler plant of the observer's own model, r is rounding only."""
    plant = PinocchioPlant(two_link, Environment())
    state = plant.reset(Q_REST, np.zeros(2))
    obs = observer(two_link, 50.0)
    obs.update(state.q, state.dq, np.zeros(2), np.zeros(2), DT_S)
    largest, speed = 0.0, 0.0
    for k in range(1000):
        tau = 12.0 * np.array([math.sin(7.0 * k * DT_S), math.cos(5.0 * k * DT_S)])
        state = plant.step(tau, DT_S)
        r = obs.update(state.q, state.dq, tau, np.zeros(2), DT_S)
        largest = max(largest, float(np.abs(r).max()))
        speed = max(speed, float(np.abs(state.dq).max()))
    assert speed > 10.0  # rad/s: the arm falls and spins
    assert largest < 1e-9  # N m, against torques of 12 N m and G ~ 15 N m


def test_the_contact_torque_passed_in_is_not_estimated(two_link: RobotModel) -> None:
    """Pressing 10 N on a wall: with -J^T F passed, r ~ 0; without, r -> -J^T F (the contact)."""
    plant = PinocchioPlant(two_link, WALL)
    state = plant.reset(Q_WALL, np.zeros(2))
    with_force, without = observer(two_link), observer(two_link)
    zero = np.zeros(2)
    with_force.update(state.q, state.dq, zero, zero, DT_S)
    without.update(state.q, state.dq, zero, zero, DT_S)
    for _ in range(2000):
        jac = two_link.ee_jacobian(state.q)[:3]
        tau = two_link.gravity_torque(state.q) + jac.T @ np.array([10.0, 0.0, 0.0]) - 5 * state.dq
        external = with_force.external_torque_Nm(state.q, state.contact_force_world_N)
        np.testing.assert_allclose(external, -jac.T @ state.contact_force_world_N, atol=1e-12)
        state = plant.step(tau, DT_S)
        r_with = with_force.update(state.q, state.dq, tau, external, DT_S)
        r_without = without.update(state.q, state.dq, tau, zero, DT_S)
    force = state.contact_force_world_N
    assert force[0] == pytest.approx(10.0, rel=1e-3)  # at rest against the wall
    contact = -two_link.ee_jacobian(state.q)[:3].T @ force
    assert np.abs(r_with).max() < 1e-9
    np.testing.assert_allclose(r_without, contact, rtol=1e-4)
    np.testing.assert_array_equal(with_force.external_torque_Nm(Q_WALL, np.zeros(3)), zero)


def test_a_contact_torque_passed_to_compensated_torque_is_its_own(two_link: RobotModel) -> None:
    """Given J^T F of the call, the observer gives bit for bit what its own Jacobian gives."""
    given, own = observer(two_link), observer(two_link)
    rng = np.random.default_rng(3)
    for k in range(200):
        q = Q_WALL + 0.01 * rng.standard_normal(2)
        dq = 0.1 * rng.standard_normal(2)
        force = np.array([10.0 + rng.standard_normal(), 0.5, 0.0]) if k % 3 else np.zeros(3)
        command = two_link.gravity_torque(q) + rng.standard_normal(2)
        jtf = two_link.ee_jacobian(q).T @ force if force.any() else None
        a = given.compensated_torque(k * DT_S, q, dq, force, command, jtf)
        b = own.compensated_torque(k * DT_S, q, dq, force, command)
        assert a.torque_Nm.tobytes() == b.torque_Nm.tobytes()
    assert given.estimate_Nm.tobytes() == own.estimate_Nm.tobytes()
    assert np.abs(own.estimate_Nm).max() > 0.1  # the commands' error was estimated
    with pytest.raises(ControllerError, match=r"contact_torque_Nm must have shape \(2,\)"):
        given.compensated_torque(1.0, Q_WALL, np.zeros(2), force, command, np.zeros(3))


def test_the_unchecked_compensation_is_the_checked_one_bit_for_bit(two_link: RobotModel) -> None:
    """compensate_unchecked (the controller's path: J^T F given, None for a zero force) gives
    the torques, excesses and estimates of compensated_torque bit for bit, across saturation,
    zero and non-zero forces and a restart in time."""
    checked = observer(two_link, torque_limit_Nm=np.array([30.0, 4.0]))
    unchecked = observer(two_link, torque_limit_Nm=np.array([30.0, 4.0]))
    rng = np.random.default_rng(7)
    times = [k * DT_S for k in range(150)] + [0.05 + k * DT_S for k in range(50)]  # restart
    saturated = 0
    for k, t in enumerate(times):
        q = Q_WALL + 0.01 * rng.standard_normal(2)
        dq = 0.1 * rng.standard_normal(2)
        force = np.array([10.0 + rng.standard_normal(), 0.5, 0.0]) if k % 3 else np.zeros(3)
        command = two_link.gravity_torque(q) + 3.0 * rng.standard_normal(2)
        jtf = two_link.ee_jacobian(q).T @ force if force.any() else None
        a = checked.compensated_torque(t, q, dq, force, command)
        tau, excess = unchecked.compensate_unchecked(t, q, dq, command, jtf)
        assert tau.tobytes() == a.torque_Nm.tobytes()
        assert excess == a.max_excess_Nm and (excess > 0.0) == a.saturates
        saturated += a.saturates
    assert unchecked.estimate_Nm.tobytes() == checked.estimate_Nm.tobytes()
    assert 0 < saturated < len(times)  # both branches of the clip were taken


@pytest.mark.parametrize("scale", [0.9, 1.1])
def test_compensation_removes_the_steady_error_of_a_gravity_error(
    two_link: RobotModel, scale: float
) -> None:
    """A PD hold on the model's gravity: error 0.1 G / K_p without, none with tau_cmd - r."""
    model = scaled(two_link, scale)
    kp, kd = 200.0, 30.0

    def hold(compensate: bool) -> np.ndarray:
        plant = PinocchioPlant(two_link, Environment())
        state = plant.reset(Q_REST, np.zeros(2))
        obs = observer(model, 20.0, torque_limit_Nm=np.full(2, 50.0))
        for k in range(4000):
            command = model.gravity_torque(state.q) + kp * (Q_REST - state.q) - kd * state.dq
            if compensate:
                command = obs.compensated_torque(
                    k * DT_S, state.q, state.dq, state.contact_force_world_N, command
                ).torque_Nm
            state = plant.step(command, DT_S)
        return state.q - Q_REST

    # Without: K_p e = G_model(q) - G_true(q) at the steady state q (Eq. 29's G, solved).
    error = hold(False)
    q = Q_REST + error
    residual = kp * error - (two_link_gravity(q, scale) - two_link_gravity(q))
    np.testing.assert_allclose(residual, 0.0, atol=1e-6)
    assert np.abs(error).max() > 5e-3
    np.testing.assert_allclose(hold(True), 0.0, atol=1e-7)


def test_compensation_knows_the_clipped_torque(two_link: RobotModel) -> None:
    """The actuators clip the command: the observer integrates the clipped torque."""
    limit = np.array([14.0, 4.5])  # just above gravity at Q_REST (13.2, 3.9 N m)
    plant = PinocchioPlant(two_link, Environment())
    state = plant.reset(Q_REST, np.zeros(2))
    obs = observer(two_link, 20.0, torque_limit_Nm=limit)
    unaware = observer(two_link, 20.0)
    unaware.update(state.q, state.dq, np.zeros(2), np.zeros(2), DT_S)
    for k in range(300):
        command = two_link_gravity(state.q) + np.array([20.0, 10.0])  # beyond both limits
        out = obs.compensated_torque(k * DT_S, state.q, state.dq, np.zeros(3), command)
        tau = out.torque_Nm
        applied = np.clip(tau, -limit, limit)  # the simulator's actuator saturation
        assert out.saturates
        assert out.max_excess_Nm == pytest.approx(np.max(np.abs(tau) - limit), abs=1e-12)
        state = plant.step(applied, DT_S)
        r_unaware = unaware.update(state.q, state.dq, tau, np.zeros(2), DT_S)
    assert np.all(np.abs(tau) > limit)  # saturated to the end
    # The arm's own model: nothing to estimate, whatever the saturation.
    assert np.abs(obs.estimate_Nm).max() < 1e-9
    # Integrating the command instead would "see" the clipped part as a disturbance.
    np.testing.assert_allclose(r_unaware, applied - tau, rtol=0.01)


def test_reset_and_a_restart_in_time(two_link: RobotModel) -> None:
    model = scaled(two_link, 0.9)
    obs = observer(model)
    tau, zero = two_link_gravity(Q_REST), np.zeros(2)
    obs.update(Q_REST, zero, tau, zero, DT_S)
    assert np.abs(obs.update(Q_REST, zero, tau, zero, DT_S)).max() > 0.0
    obs.reset()
    np.testing.assert_array_equal(obs.estimate_Nm, zero)
    np.testing.assert_array_equal(obs.update(Q_REST, zero, tau, zero, DT_S), zero)
    # compensated_torque: a call at an earlier (or the same) time starts again from zero.
    for k in range(10):
        out = obs.compensated_torque(k * DT_S, Q_REST, zero, np.zeros(3), tau)
    assert np.abs(out.torque_Nm - tau).max() > 0.0
    assert not out.saturates and out.max_excess_Nm < 0.0  # 20 N m limits of the URDF
    restarted = obs.compensated_torque(0.0, Q_REST, zero, np.zeros(3), tau)
    np.testing.assert_array_equal(restarted.torque_Nm, tau)


def test_bad_inputs_name_the_argument(two_link: RobotModel) -> None:
    obs = observer(two_link)
    zero = np.zeros(2)
    with pytest.raises(ControllerError, match=r"q must have shape \(2,\)"):
        obs.update(np.zeros(3), zero, zero, zero, DT_S)
    with pytest.raises(ControllerError, match="dq must be finite"):
        obs.update(zero, np.array([0.0, math.nan]), zero, zero, DT_S)
    with pytest.raises(ControllerError, match="tau_applied_Nm must be finite"):
        obs.update(zero, zero, np.array([math.inf, 0.0]), zero, DT_S)
    with pytest.raises(ControllerError, match=r"external_torque_Nm must have shape \(2,\)"):
        obs.update(zero, zero, zero, np.zeros(1), DT_S)
    for dt in (0.0, -1e-3, math.nan):
        with pytest.raises(ControllerError, match="dt_s must be a finite number > 0"):
            obs.update(zero, zero, zero, zero, dt)
    with pytest.raises(ControllerError, match="command_Nm must be finite"):
        obs.compensated_torque(0.0, zero, zero, np.zeros(3), np.array([math.nan, 0.0]))
    with pytest.raises(ControllerError, match="force_world_N must be a finite 3-vector"):
        obs.compensated_torque(0.0, zero, zero, np.zeros(2), zero)
    with pytest.raises(ControllerError, match=r"q must have shape \(2,\)"):
        obs.compensated_torque(0.0, np.zeros(3), zero, np.zeros(3), zero)
    with pytest.raises(ControllerError, match="dq must be finite"):
        obs.compensated_torque(0.0, zero, np.array([math.inf, 0.0]), np.zeros(3), zero)
    with pytest.raises(ControllerError, match=r"torque_limit_Nm must have shape \(2,\) and be > 0"):
        observer(two_link, torque_limit_Nm=np.array([1.0, 0.0]))


def _paper_run(scale: float, observer_on: bool, overrides: dict) -> tuple[float, float, object]:
    """Mean true force over 3.0-3.8 s (N), final image error (px) and convergence time."""
    data = scenario_dict("two_link_paper")
    apply_overrides(data, overrides)
    data["controller_model"] = {"robot": {"link_mass_scale": scale}}
    if not observer_on:
        data["controller"]["params"]["proposed"]["disturbance_observer"] = None
    scenario = scenario_from_mapping(data, PAPER_SCENARIO)
    log = simulate(scenario, "proposed")
    metrics = compute_metrics(log, scenario)
    window = (log.t_s >= 3.0) & (log.t_s <= 3.8)
    error = np.linalg.norm(log.true_features_px[-1] - log.desired_features_px[-1])
    return float(log.normal_force_N[window].mean()), float(error), metrics["convergence_time_s"]


@pytest.mark.parametrize(
    ("scale", "overrides"),
    [
        (1.1, {}),
        # Made up: a 0.3x wall at 15 N, a 250 Hz force sensor, another start.
        (
            0.9,
            {
                "environment.planes.0.stiffness_N_per_m": 3000.0,
                "force_command.segments.0.force_N": 15.0,
                "force_sensor.rate_Hz": 250.0,
                "initial_state.q_rad": [1.0, -0.9],
            },
        ),
    ],
)
def test_a_wrong_mass_model_behaves_like_the_true_one_with_the_observer(
    scale: float, overrides: dict
) -> None:
    """The closed loop on a 10 % wrong model: with the observer, the true model's run with it
    (mean force to 0.1 N: the force path's correction settles it within 0.06 N; final image
    error to 0.1 px); without, a steady error."""
    force_true, error_true, converged_true = _paper_run(1.0, True, overrides)
    force_on, error_on, converged_on = _paper_run(scale, True, overrides)
    force_off, error_off, _ = _paper_run(scale, False, overrides)
    assert converged_true is not None and converged_on is not None
    assert abs(force_on - force_true) < 0.1 and abs(error_on - error_true) < 0.1
    assert abs(force_off - force_true) > 0.5 or error_off > 5.0
