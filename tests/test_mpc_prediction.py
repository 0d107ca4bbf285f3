"""Condensed prediction (Eq. 23) and its linearisation: exact q/dq, features, force, torques."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from paper_case import DIRECTION, Q_P1, Q_START, near_wall, paper_features, paper_wall
from ur5_case import ur5_eye_in_hand_features, ur5_eye_to_hand_features

from vampc.controllers.mpc.prediction import (
    PredictionMatrices,
    Predictor,
    find_contact_plane,
    predict_states,
)
from vampc.controllers.mpc.problem import MPCProgramme, MPCStage
from vampc.controllers.mpc.substeps import force_substep_schedule, force_substep_upper
from vampc.errors import ConfigError, ControllerError
from vampc.model.contact import Environment
from vampc.model.features import PointFeatures
from vampc.model.robot import RobotModel

MPC_TIMES_S = (0.02, 0.04, 0.06, 0.08)  # the controller's MPC times inside the first interval


def stage_for(features: PointFeatures, q0, dq0, force=(0.0, 0.0, 0.0), n_p=6) -> MPCStage:
    s0 = features.features(q0) + 0.25  # measured features: model + an offset to feed back
    return MPCStage(
        t_s=0.0,
        q0=np.asarray(q0, dtype=float),
        dq0=np.asarray(dq0, dtype=float),
        features_px=s0,
        force_world_N=np.asarray(force, dtype=float),
        force_direction_world=DIRECTION,
        reference_features_px=np.tile(s0, (n_p, 1)),
        force_upper_N=np.full(n_p, 0.5),
    )


@pytest.fixture(scope="module")
def predictor(two_link: RobotModel) -> Predictor:
    return Predictor(two_link, paper_features(two_link), paper_wall(), MPCProgramme())


def test_condensed_states_equal_forward_simulation(predictor: Predictor) -> None:
    rng = np.random.default_rng(0)
    dq0 = np.array([0.3, -0.4])
    predictor.set_stage(stage_for(predictor.features, Q_START, dq0))
    u = rng.uniform(-5.0, 5.0, predictor.n_u)
    lin = predictor.linearise(u, predictor.allocate())
    dt, n = 0.1, predictor.n
    steps = u.reshape(5, n)
    q, dq = Q_START.copy(), dq0.copy()
    for i in range(7):
        np.testing.assert_allclose(lin.q[i], q, atol=1e-12)
        np.testing.assert_allclose(lin.dq[i], dq, atol=1e-12)
        if i == 6:
            break
        a = steps[min(i, 4)]  # u_i = u_{N_c-1} beyond the control horizon
        np.testing.assert_allclose(lin.u_steps[i], a)
        # Fine forward simulation of the constant acceleration over the step.
        for _ in range(100):
            q = q + 0.001 * dq + 0.5 * 0.001**2 * a
            dq = dq + 0.001 * a
    # Also the closed form of the condensing matrices for one entry: q_2 from u_0 = 1.5 dt^2.
    mats = PredictionMatrices.build(1, 6, 5, dt)
    assert mats.q_from_u[2, 0, 0] == pytest.approx(1.5 * dt**2)
    # u_4 acts over steps 4 and 5 (held beyond N_c): (6 - 4 - 1/2) + (6 - 5 - 1/2) = 2 dt^2.
    assert mats.q_from_u[6, 0, 4] == pytest.approx(2.0 * dt**2)


def test_predicted_features_and_torques_match_the_models(
    predictor: Predictor, two_link: RobotModel
) -> None:
    feats = predictor.features
    q0, dq0 = near_wall(two_link, -0.002, 0.05)  # 2 mm off the wall, 5 cm/s towards it
    stage = stage_for(feats, q0, dq0)
    predictor.set_stage(stage)
    u = np.tile([0.1, -0.1], 5)
    lin = predictor.linearise(u, predictor.allocate())
    sigma0 = feats.features(q0)
    assert lin.has_force_model
    for i in range(7):
        expected = stage.features_px + feats.features(lin.q[i]) - sigma0
        np.testing.assert_allclose(lin.s[i], expected, atol=1e-9)
    np.testing.assert_allclose(lin.s[0], stage.features_px)
    assert np.any(lin.force_N > 0.0), "the case must reach contact"
    for i in range(6):
        p = two_link.ee_position(lin.q[i])
        phi = p[0] - 1.5  # out of contact at q0: the model's penetration (wall at x = 1.5 m)
        assert lin.phi[i] == pytest.approx(phi, abs=1e-12)
        f_ee = 1e4 * max(phi, 0.0) * DIRECTION
        tau = two_link.inverse_dynamics(lin.q[i], lin.dq[i], lin.u_steps[i], f_ee=f_ee)
        np.testing.assert_allclose(lin.tau[i], tau, atol=1e-9)


def test_measured_force_sets_the_initial_penetration(
    predictor: Predictor, two_link: RobotModel
) -> None:
    q0, _ = near_wall(two_link, 0.0, 0.0)
    stage = stage_for(predictor.features, q0, np.zeros(2), force=(8.0, 0.5, 0.0))
    predictor.set_stage(stage)
    lin = predictor.linearise(np.zeros(predictor.n_u), predictor.allocate())
    assert lin.phi[0] == pytest.approx(8.0 / 1e4)
    assert lin.force_N[0] == pytest.approx(8.0)
    assert predictor.initial_penetration_m == pytest.approx(8e-4)


def _fd_check(predictor: Predictor, u: np.ndarray) -> None:
    lin = predictor.linearise(u, predictor.allocate())
    plus, minus = predictor.allocate(), predictor.allocate()
    h = 1e-6
    for j in range(predictor.n_u):
        e = np.zeros(predictor.n_u)
        e[j] = h
        predictor.linearise(u + e, plus)
        predictor.linearise(u - e, minus)
        ds = (plus.s - minus.s) / (2 * h)
        dphi = (plus.phi - minus.phi) / (2 * h)
        dtau = (plus.tau - minus.tau) / (2 * h)
        dphi_sub = (plus.substep_phi - minus.substep_phi) / (2 * h)
        np.testing.assert_allclose(lin.ds_du[:, :, j], ds, rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(lin.dphi_du[:, j], dphi, rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(lin.dtau_du[:, :, j], dtau, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(lin.substep_dphi_du[:, j], dphi_sub, rtol=1e-5, atol=1e-9)


def test_linearisation_matches_finite_differences_in_and_out_of_contact(
    predictor: Predictor, two_link: RobotModel
) -> None:
    # In contact from the measured force, moving into the wall: J^T f terms and their q-terms.
    q0, dq0 = near_wall(two_link, 0.0006, 0.02)
    stage = stage_for(predictor.features, q0, dq0, force=(6.0, 0.0, 0.0))
    predictor.set_stage(stage)
    u = 0.05 * np.array([0.7, -0.4, 0.3, 0.2, -0.5, 0.6, 0.1, -0.2, 0.4, 0.3])
    lin = predictor.linearise(u, predictor.allocate())
    assert np.all(lin.phi[1:] > 1e-5), "all steps in contact (away from the max kink)"
    _fd_check(predictor, u)
    # Free space (no contact anywhere).
    predictor.set_stage(stage_for(predictor.features, Q_START, np.array([0.2, -0.1])))
    _fd_check(predictor, u)


LINEARISATION_ARRAYS = (
    "u_flat", "u_steps", "q", "dq", "s", "ds_du", "ee_position_world", "phi", "dphi_du",
    "force_N", "tau", "dtau_du", "substep_q", "substep_phi", "substep_dphi_du", "substep_force_N",
)  # fmt: skip


def with_contact(stage: MPCStage, phi0_m: float | None, stiffness_N_per_m: float | None):
    """``stage`` carrying the controller's contact estimate (phi0, K)."""
    return replace(stage, initial_penetration_m=phi0_m, contact_stiffness_N_per_m=stiffness_N_per_m)


@pytest.mark.parametrize(
    ("offset_m", "speed_m_s", "force_x_N"),
    [(0.0006, 0.02, 6.0), (-0.002, 0.05, 0.0), (-0.004, 0.1, -0.3), (0.0, 0.0, 0.05)],
    ids=["measured_contact", "near_wall", "negative_noise", "noise_only"],
)
def test_contact_estimate_defaults_are_bit_identical(
    substep_predictor: Predictor,
    two_link: RobotModel,
    offset_m: float,
    speed_m_s: float,
    force_x_N: float,
) -> None:
    """Fields None = the stage's own phi0 and K_fm; set to those values = the same, bit for bit."""
    p = substep_predictor
    q0, dq0 = near_wall(two_link, offset_m, speed_m_s)
    stage = stage_for(p.features, q0, dq0, force=(force_x_N, 0.1, 0.0))
    # What the stage alone decides: measured F0 . d / K_fm in contact, else the model plane.
    if force_x_N > 0.0:
        phi0 = force_x_N / 1e4
    else:
        phi0 = paper_wall().planes[0].penetration_m(two_link.ee_position(q0))
    u = 0.05 * np.array([0.7, -0.4, 0.3, 0.2, -0.5, 0.6, 0.1, -0.2, 0.4, 0.3])
    p.set_stage(stage)
    default = p.linearise(u, p.allocate())
    assert p.initial_penetration_m == phi0 and p.contact_stiffness_N_per_m == 1e4
    p.set_stage(with_contact(stage, phi0, 1e4))
    given = p.linearise(u, p.allocate())
    for name in LINEARISATION_ARRAYS:
        np.testing.assert_array_equal(getattr(given, name), getattr(default, name), err_msg=name)
    assert default.contact_stiffness_N_per_m == given.contact_stiffness_N_per_m == 1e4
    assert default.has_force_model and given.has_force_model


def test_predicted_force_scales_with_the_stage_stiffness(
    substep_predictor: Predictor, two_link: RobotModel
) -> None:
    p = substep_predictor
    q0, dq0 = near_wall(two_link, 0.0005, 0.02)
    stage = stage_for(p.features, q0, dq0, force=(5.0, 0.0, 0.0))
    u = 0.05 * np.array([0.7, -0.4, 0.3, 0.2, -0.5, 0.6, 0.1, -0.2, 0.4, 0.3])
    lins = {}
    for k in (1e4, 3e4):
        p.set_stage(with_contact(stage, 4e-4, k))  # the same phi0 for both
        lins[k] = p.linearise(u, p.allocate())
    soft, stiff = lins[1e4], lins[3e4]
    assert stiff.contact_stiffness_N_per_m == 3e4
    np.testing.assert_array_equal(stiff.phi, soft.phi)  # the kinematics do not depend on K
    np.testing.assert_allclose(stiff.phi[0], 4e-4)
    assert np.all(soft.phi > 0.0), "in contact over the whole horizon"
    np.testing.assert_allclose(stiff.force_N, 3.0 * soft.force_N, rtol=1e-12)
    np.testing.assert_allclose(stiff.force_N, 3e4 * stiff.phi, rtol=1e-12)
    np.testing.assert_allclose(stiff.substep_force_N, 3.0 * soft.substep_force_N, rtol=1e-12)
    for i in range(6):  # Eq. 24 with f_i = 3e4 phi_i d, from the robot model
        f_ee = 3e4 * stiff.phi[i] * DIRECTION
        tau = two_link.inverse_dynamics(stiff.q[i], stiff.dq[i], stiff.u_steps[i], f_ee=f_ee)
        np.testing.assert_allclose(stiff.tau[i], tau, atol=1e-9)
    # Without a given phi0 the stage's stiffness also reads the measured force: F_0 = F0 . d.
    p.set_stage(with_contact(stage, None, 3e4))
    measured = p.linearise(u, p.allocate())
    assert measured.phi[0] == pytest.approx(5.0 / 3e4, rel=1e-15)
    assert measured.force_N[0] == pytest.approx(5.0, rel=1e-12)


def test_given_initial_penetration_moves_the_force_onset(
    predictor: Predictor, two_link: RobotModel
) -> None:
    q0, dq0 = near_wall(two_link, -0.002, 0.05)  # the model: 2 mm off the wall, 5 cm/s to it
    u = np.zeros(predictor.n_u)
    predictor.set_stage(stage_for(predictor.features, q0, dq0))
    model = predictor.linearise(u, predictor.allocate())
    predictor.set_stage(with_contact(stage_for(predictor.features, q0, dq0), 0.001, None))
    estimate = predictor.linearise(u, predictor.allocate())  # the estimate: 1 mm inside
    np.testing.assert_allclose(estimate.phi, model.phi + 0.003, atol=1e-15)
    np.testing.assert_allclose(estimate.substep_phi, model.substep_phi + 0.003, atol=1e-15)
    onset_model = int(np.argmax(model.force_N > 0.0))
    assert model.force_N[0] == 0.0 and onset_model >= 1
    assert estimate.force_N[0] == pytest.approx(10.0)  # 1e4 N/m x 1 mm, from the first step
    # A measured force the estimate rejects (noise) does not mean contact: phi0 wins.
    q_rest = near_wall(two_link, 0.0, 0.0)[0]
    noisy = stage_for(predictor.features, q_rest, np.zeros(2), force=(0.05, 0.0, 0.0))
    predictor.set_stage(noisy)
    assert predictor.linearise(u, predictor.allocate()).force_N[0] == pytest.approx(0.05)
    predictor.set_stage(with_contact(noisy, -0.01, None))
    rejected = predictor.linearise(u, predictor.allocate())
    np.testing.assert_allclose(rejected.phi, -0.01, atol=1e-12)  # at rest, u = 0
    assert np.all(rejected.force_N == 0.0)
    for i in range(6):  # no J^T f on the torques either
        tau = two_link.inverse_dynamics(rejected.q[i], rejected.dq[i], rejected.u_steps[i])
        np.testing.assert_allclose(rejected.tau[i], tau, atol=1e-9)


@pytest.mark.parametrize("name", ["predictor", "substep_predictor"])
def test_linearisation_matches_finite_differences_with_a_stage_stiffness(
    name: str, request: pytest.FixtureRequest, two_link: RobotModel
) -> None:
    p: Predictor = request.getfixturevalue(name)
    q0, dq0 = near_wall(two_link, 0.0006, 0.02)
    # 3x the programme's K_fm and a phi0 of its own: the K J^T d d^T J term of dtau/dq.
    p.set_stage(with_contact(stage_for(p.features, q0, dq0, force=(6.0, 0, 0)), 4e-4, 3e4))
    u = 0.05 * np.array([0.7, -0.4, 0.3, 0.2, -0.5, 0.6, 0.1, -0.2, 0.4, 0.3])
    lin = p.linearise(u, p.allocate())
    assert np.all(lin.phi[1:] > 1e-5), "all steps in contact (away from the max kink)"
    _fd_check(p, u)
    # Against the programme's stiffness the torque derivative differs by the 2 K_fm term.
    p.set_stage(with_contact(stage_for(p.features, q0, dq0, force=(6.0, 0, 0)), 4e-4, 1e4))
    default = p.linearise(u, p.allocate())
    assert np.abs(lin.dtau_du - default.dtau_du).max() > 1e-3


@pytest.mark.parametrize(("n_p", "n_c"), [(6, 5), (6, 6), (4, 1), (1, 1)])
def test_predict_states_is_eq_23_integrated_step_by_step(n_p: int, n_c: int) -> None:
    """Eq. 23 condensed equals the exact constant-acceleration steps, u_i = u_{min(i, N_c-1)}."""
    rng = np.random.default_rng(n_p + 10 * n_c)
    n, dt = 3, 0.1
    q0, dq0 = rng.normal(size=n), rng.normal(size=n)
    u = rng.uniform(-5.0, 5.0, n_c * n)
    mats = PredictionMatrices.build(n, n_p, n_c, dt)
    q_pred, dq_pred = predict_states(q0, dq0, u, mats)
    assert q_pred.shape == dq_pred.shape == (n_p + 1, n)
    q, dq = q0.copy(), dq0.copy()
    for i in range(n_p + 1):
        np.testing.assert_allclose(q_pred[i], q, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(dq_pred[i], dq, rtol=0.0, atol=1e-12)
        a = u.reshape(n_c, n)[min(i, n_c - 1)]
        q, dq = q + dt * dq + 0.5 * dt**2 * a, dq + dt * a  # Eq. 23, rows 1-2
    # Into given buffers (the predictor's, no allocation), with the same values.
    q_buf, dq_buf = np.full((n_p + 1, n), np.nan), np.full((n_p + 1, n), np.nan)
    q_out, dq_out = predict_states(q0, dq0, u, mats, q_out=q_buf, dq_out=dq_buf)
    assert q_out is q_buf and dq_out is dq_buf
    np.testing.assert_array_equal(q_buf, q_pred)
    np.testing.assert_array_equal(dq_buf, dq_pred)


def test_force_substep_schedule() -> None:
    # Default: S = 2, the midpoint of every interval.
    sub = force_substep_schedule(MPCProgramme())
    np.testing.assert_allclose(sub.time_s, 0.05 + 0.1 * np.arange(6))
    np.testing.assert_array_equal(sub.interval, np.arange(6))
    np.testing.assert_allclose(sub.offset_s, 0.05)
    # The MPC times replace the S - 1 points of the first interval only.
    sub = force_substep_schedule(
        MPCProgramme(force_substeps=5, force_first_interval_times_s=(0.06, 0.02, 0.04, 0.08))
    )
    assert sub.count == 4 + 5 * 4
    np.testing.assert_allclose(sub.time_s[:6], [0.02, 0.04, 0.06, 0.08, 0.12, 0.14])
    assert np.all(np.diff(sub.time_s) > 0.0)
    assert np.all((sub.offset_s > 0.0) & (sub.offset_s < 0.1))
    # Grid points only, and nothing without family F (the classical programme).
    assert force_substep_schedule(MPCProgramme(force_substeps=1)).count == 0
    assert force_substep_schedule(MPCProgramme(force_limit=False, torque_limits=False)).count == 0
    for bad in (0, 1.5, True):
        with pytest.raises(ConfigError) as info:  # refused by the programme itself
            MPCProgramme(force_substeps=bad)
        assert info.value.key == "force_substeps"
    for bad in ((0.0,), (0.1,), (0.15,)):
        with pytest.raises(ConfigError, match="inside \\(0, dt") as info:
            MPCProgramme(force_first_interval_times_s=bad)
        assert info.value.key == "force_first_interval_times_s"


def test_substep_bounds_default_to_the_interval_end(predictor: Predictor) -> None:
    sub = force_substep_schedule(MPCProgramme())
    stage = stage_for(predictor.features, Q_START, np.zeros(2))
    stage = MPCStage(**{**stage.__dict__, "force_upper_N": np.arange(1.0, 7.0)})
    np.testing.assert_allclose(force_substep_upper(stage, sub), np.arange(1.0, 7.0))
    given = MPCStage(**{**stage.__dict__, "force_upper_substeps_N": np.full(6, 2.5)})
    np.testing.assert_allclose(force_substep_upper(given, sub), 2.5)


@pytest.fixture(scope="module")
def substep_predictor(two_link: RobotModel) -> Predictor:
    """Sub-steps every 20 ms over the whole horizon (S = 5, the MPC times in interval 0)."""
    prog = MPCProgramme(force_substeps=5, force_first_interval_times_s=MPC_TIMES_S)
    return Predictor(two_link, paper_features(two_link), paper_wall(), prog)


def test_substep_states_and_penetration_are_exact(
    substep_predictor: Predictor, two_link: RobotModel
) -> None:
    p = substep_predictor
    q0, dq0 = near_wall(two_link, -0.004, 0.1)  # 4 mm off the wall, 10 cm/s towards it
    p.set_stage(stage_for(p.features, q0, dq0))
    u = np.array([0.4, -0.3, 2.0, -1.0, -1.5, 1.0, 0.3, 0.2, -0.1, 0.4])
    lin = p.linearise(u, p.allocate())
    assert p.n_substeps == 24 and lin.substep_q.shape == (24, 2)
    steps = u.reshape(5, 2)
    # Fine forward simulation (0.1 ms) of the piecewise-constant accelerations.
    q, dq, t = q0.copy(), dq0.copy(), 0.0
    for k, tau in enumerate(p.substeps.time_s):
        while t < tau - 1e-12:
            a = steps[min(int((t + 1e-12) // 0.1), 4)]
            h = min(1e-4, tau - t)
            q, dq, t = q + h * dq + 0.5 * h**2 * a, dq + h * a, t + h
        np.testing.assert_allclose(lin.substep_q[k], q, atol=1e-10)
        phi = two_link.ee_position(q)[0] - 1.5  # out of contact at q0: minus the distance
        assert lin.substep_phi[k] == pytest.approx(phi, abs=1e-12)
        assert lin.substep_force_N[k] == pytest.approx(1e4 * max(phi, 0.0), abs=1e-8)
    assert np.any(lin.substep_force_N > 0.0), "the case must reach contact between grid points"


def test_substep_rows_match_finite_differences(
    substep_predictor: Predictor, two_link: RobotModel
) -> None:
    q0, dq0 = near_wall(two_link, 0.0006, 0.02)  # in contact (6 N measured)
    p = substep_predictor
    p.set_stage(stage_for(p.features, q0, dq0, force=(6.0, 0.0, 0.0)))
    u = 0.05 * np.array([0.7, -0.4, 0.3, 0.2, -0.5, 0.6, 0.1, -0.2, 0.4, 0.3])
    _fd_check(p, u)
    p.set_stage(stage_for(p.features, Q_START, np.array([0.2, -0.1])))  # free space
    _fd_check(p, u)


def test_no_plane_along_the_force_direction_means_no_force_model(two_link: RobotModel) -> None:
    p = Predictor(two_link, paper_features(two_link), Environment(()), MPCProgramme())
    p.set_stage(stage_for(p.features, Q_P1, np.zeros(2), force=(5, 0, 0)))
    lin = p.linearise(np.zeros(p.n_u), p.allocate())
    assert not lin.has_force_model
    assert np.all(lin.force_N == 0.0)
    assert np.all(lin.substep_force_N == 0.0) and np.all(lin.substep_phi == -np.inf)
    assert find_contact_plane(paper_wall(), np.array([0.0, 1.0, 0.0])) is None
    assert find_contact_plane(paper_wall(), DIRECTION) is not None


def test_plane_follows_the_stage_direction_from_call_to_call(two_link: RobotModel) -> None:
    """set_stage searches the plane once per direction: a changed d (a plane, none, -0.0 for
    0.0, back) gives what a fresh predictor gives, bit for bit."""
    q0, dq0 = near_wall(two_link, -0.002, 0.05)
    u = np.linspace(-1.0, 1.0, 10)
    reused = Predictor(two_link, paper_features(two_link), paper_wall(), MPCProgramme())
    lin = reused.allocate()
    sideways = np.array([0.0, 1.0, 0.0])
    signed_zero = np.array([1.0, -0.0, 0.0])
    for direction in (DIRECTION, sideways, DIRECTION, signed_zero, 2.0 * DIRECTION, DIRECTION):
        stage = replace(stage_for(reused.features, q0, dq0), force_direction_world=direction)
        fresh = Predictor(two_link, paper_features(two_link), paper_wall(), MPCProgramme())
        fresh.set_stage(stage)
        expected = fresh.linearise(u, fresh.allocate())
        reused.set_stage(stage)
        reused.linearise(u, lin)
        assert lin.has_force_model == expected.has_force_model
        assert lin.has_force_model == (direction is not sideways)
        for name in ("phi", "dphi_du", "force_N", "tau", "dtau_du", "substep_phi"):
            assert np.array_equal(getattr(lin, name), getattr(expected, name)), name
        assert np.array_equal(np.signbit(lin.dphi_du), np.signbit(expected.dphi_du))


@pytest.mark.parametrize("case", ["ur5_eye_to_hand", "ur5_eye_in_hand"])
def test_predicted_features_equal_point_features(ur5: RobotModel, case: str) -> None:
    """The predictor's batched call of the feature model = PointFeatures state by state."""
    rng = np.random.default_rng(3)
    if case == "ur5_eye_to_hand":
        feats = ur5_eye_to_hand_features(ur5)
    else:
        feats = ur5_eye_in_hand_features(ur5)
    q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    prog = MPCProgramme(horizon_steps=3, control_horizon_steps=2)
    p = Predictor(ur5, feats, Environment(()), prog)
    s0 = feats.features(q0)
    p.set_stage(
        MPCStage(0.0, q0, np.zeros(6), s0, np.zeros(3), DIRECTION, np.tile(s0, (3, 1)), np.ones(3))
    )
    u = rng.uniform(-0.5, 0.5, p.n_u)
    lin = p.linearise(u, p.allocate())
    for i in range(4):
        s, js = feats.features_and_jacobian(lin.q[i])
        np.testing.assert_allclose(lin.s[i], s, atol=1e-8)
        np.testing.assert_allclose(lin.ds_du[i], js @ p.matrices.q_from_u[i], atol=1e-7)


def test_prediction_errors(two_link: RobotModel) -> None:
    feats = paper_features(two_link)
    # The programme refuses bad horizons and steps itself (the predictor does not check again).
    with pytest.raises(ConfigError, match="must not exceed horizon_steps = 3"):
        MPCProgramme(horizon_steps=3, control_horizon_steps=4)
    with pytest.raises(ConfigError, match="finite number > 0") as info:
        MPCProgramme(prediction_dt_s=0.0)
    assert info.value.key == "prediction_dt_s"
    p = Predictor(two_link, feats, paper_wall(), MPCProgramme())
    with pytest.raises(ControllerError, match="before set_stage"):
        p.linearise(np.zeros(p.n_u), p.allocate())
