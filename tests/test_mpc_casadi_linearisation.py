"""The CasADi linearisation equals the Pinocchio/NumPy Predictor's (same model, to rounding)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from paper_case import (
    DIRECTION,
    Q_START,
    near_wall,
    paper_context,
    paper_features,
    paper_wall,
)
from test_mpc_prediction import stage_for as paper_stage
from ur5_case import ur5_eye_in_hand_features

from vampc.controllers.mpc.casadi_linearisation import CasadiPredictor
from vampc.controllers.mpc.prediction import Linearisation, Predictor
from vampc.controllers.mpc.problem import MPCProgramme, MPCStage, SQPSettings
from vampc.controllers.mpc.sqp import SQPSolver, resolve_linearisation
from vampc.errors import CameraError, ConfigError
from vampc.model.camera import CameraIntrinsics, PinholeCamera
from vampc.model.contact import Environment
from vampc.model.features import PointFeatures
from vampc.model.mismatch import scaled_link_inertias
from vampc.model.robot import RobotModel

#: Sub-steps every 20 ms over the whole horizon (as tests/test_mpc_prediction.py).
SUBSTEP_PROGRAMME = MPCProgramme(force_substeps=5, force_first_interval_times_s=(0.02, 0.04))
EXACT = ("u_flat", "u_steps", "q", "dq")  # Eq. 23 in NumPy: bit for bit
ROUNDED = (
    "s", "ds_du", "ee_position_world", "phi", "dphi_du", "force_N", "tau", "dtau_du",
    "substep_q", "substep_phi", "substep_dphi_du", "substep_force_N",
)  # fmt: skip


def assert_same_linearisation(got: Linearisation, expected: Linearisation) -> None:
    """``got`` equals ``expected``: Eq. 23 bit for bit, the rest to 1e-11 of each array's size."""
    for name in EXACT:
        np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), err_msg=name)
    for name in ROUNDED:
        a, b = getattr(got, name), getattr(expected, name)
        finite = np.isfinite(b)
        np.testing.assert_array_equal(np.isfinite(a), finite, err_msg=name)
        np.testing.assert_array_equal(a[~finite], b[~finite], err_msg=name)  # -inf: no model
        scale = max(1.0, float(np.max(np.abs(b[finite]), initial=0.0)))
        np.testing.assert_allclose(a[finite], b[finite], rtol=0.0, atol=1e-11 * scale, err_msg=name)
    assert got.has_force_model == expected.has_force_model
    assert got.contact_stiffness_N_per_m == expected.contact_stiffness_N_per_m


@pytest.fixture(scope="module")
def pair(two_link: RobotModel) -> tuple[Predictor, CasadiPredictor]:
    args = (two_link, paper_features(two_link), paper_wall(), SUBSTEP_PROGRAMME)
    return Predictor(*args), CasadiPredictor(*args)


@pytest.mark.parametrize(
    ("offset_m", "speed_m_s", "force_x_N", "contact"),
    [
        (0.0006, 0.02, 6.0, None),  # in contact from the measured force, moving in
        (-0.002, 0.05, 0.0, None),  # near the wall: phi0 from the model plane, contact ahead
        (-0.001, 0.03, 0.0, (4e-4, 2.5e4)),  # the controller's phi0 and K
        (0.0, 0.05, 0.0, (0.0, 1e4)),  # phi0 = 0 exactly: the force's kink at state 0
    ],
    ids=["measured_contact", "model_plane", "given_contact", "at_the_kink"],
)
def test_casadi_linearisation_equals_the_predictor(
    pair: tuple[Predictor, CasadiPredictor],
    two_link: RobotModel,
    offset_m: float,
    speed_m_s: float,
    force_x_N: float,
    contact: tuple[float, float] | None,
) -> None:
    reference, compiled = pair
    q0, dq0 = near_wall(two_link, offset_m, speed_m_s)
    stage = paper_stage(reference.features, q0, dq0, force=(force_x_N, 0.1, 0.0))
    if contact is not None:
        stage = replace(
            stage, initial_penetration_m=contact[0], contact_stiffness_N_per_m=contact[1]
        )
    u = 0.5 * np.array([0.7, -0.4, 0.3, 0.2, -0.5, 0.6, 0.1, -0.2, 0.4, 0.3])
    reference.set_stage(stage)
    expected = reference.linearise(u, reference.allocate())
    compiled.set_stage(stage)
    got = compiled.linearise(u, compiled.allocate())
    assert np.any(expected.force_N[1:] > 0.0), "some predicted states in contact"
    assert_same_linearisation(got, expected)
    assert compiled.initial_penetration_m == reference.initial_penetration_m
    # Into the same buffers again, at another plan: the bound buffers are rewritten.
    compiled.linearise(-u, got)
    reference.linearise(-u, expected)
    assert_same_linearisation(got, expected)


def test_casadi_linearisation_without_a_force_model(two_link: RobotModel) -> None:
    args = (two_link, paper_features(two_link), Environment(()), SUBSTEP_PROGRAMME)
    reference, compiled = Predictor(*args), CasadiPredictor(*args)
    stage = paper_stage(reference.features, Q_START, np.array([0.2, -0.1]), force=(5, 0, 0))
    u = np.linspace(-1.0, 1.0, reference.n_u)
    for p in (reference, compiled):
        p.set_stage(stage)
    got = compiled.linearise(u, compiled.allocate())
    assert not got.has_force_model and np.all(got.force_N == 0.0)
    assert_same_linearisation(got, reference.linearise(u, reference.allocate()))


def test_casadi_linearisation_of_an_eye_in_hand_ur5(ur5: RobotModel) -> None:
    """World points seen by a camera on ``tool0`` (the mount's kinematics), a table below."""
    features = ur5_eye_in_hand_features(ur5)
    from vampc.model.contact import ContactPlane

    table = Environment((ContactPlane((0.0, 0.0, 0.2), (0.0, 0.0, 1.0), 5e3, 0.1),))
    programme = MPCProgramme(horizon_steps=3, control_horizon_steps=2)
    reference = Predictor(ur5, features, table, programme)
    compiled = CasadiPredictor(ur5, features, table, programme)
    q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    s0 = features.features(q0)
    stage = MPCStage(
        0.0, q0, np.full(6, 0.1), s0, np.zeros(3), np.array([0.0, 0.0, -1.0]),
        np.tile(s0, (3, 1)), np.ones(3), initial_penetration_m=0.3,
    )  # fmt: skip
    u = np.random.default_rng(3).uniform(-0.5, 0.5, reference.n_u)
    for p in (reference, compiled):
        p.set_stage(stage)
    got = compiled.linearise(u, compiled.allocate())
    assert got.has_force_model and np.all(got.force_N > 0.0)
    assert_same_linearisation(got, reference.linearise(u, reference.allocate()))


def test_casadi_linearisation_refuses_a_point_behind_the_camera(two_link: RobotModel) -> None:
    """A fixed camera 2 m in front of the arm's plane, looking away from it: depth -2 m."""
    pose = np.eye(4)
    pose[2, 3] = 2.0
    camera = PinholeCamera(
        CameraIntrinsics(1000.0, 1000.0, 0.0, 0.0, 1280, 720), transform_camera_to_world=pose
    )
    features = PointFeatures(camera, two_link, np.zeros((1, 3)), "tool")
    args = (two_link, features, paper_wall(), MPCProgramme())
    s0 = np.zeros(2)
    stage = MPCStage(
        0.0, Q_START, np.zeros(2), s0, np.zeros(3), DIRECTION, np.tile(s0, (6, 1)), np.ones(6)
    )
    for p in (Predictor(*args), CasadiPredictor(*args)):
        p.set_stage(stage)
        with pytest.raises(CameraError, match="behind the camera") as info:
            p.linearise(np.zeros(p.n_u), p.allocate())
        np.testing.assert_allclose(info.value.depths_m, -2.0)


def test_solver_with_the_casadi_linearisation(two_link: RobotModel) -> None:
    ctx = paper_context(two_link)
    default = SQPSolver(ctx, MPCProgramme(), linearisation="pinocchio")
    compiled = SQPSolver(ctx, MPCProgramme(), linearisation="casadi")
    assert isinstance(compiled.predictor, CasadiPredictor)
    assert type(default.predictor) is Predictor
    # auto: the CasADi linearisation on a two-joint robot with its URDF's inertias
    assert SQPSolver(ctx, MPCProgramme()).linearisation == "casadi"
    q0, dq0 = near_wall(two_link, -0.003, 0.05)
    stage = paper_stage(default.predictor.features, q0, dq0)
    guess = np.full((5, 2), 0.3)
    a, b = default.solve(stage, guess), compiled.solve(stage, guess)
    assert a.status == b.status == "rti"
    np.testing.assert_allclose(b.u, a.u, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(b.torque_pred, a.torque_pred, rtol=0.0, atol=1e-9)
    with pytest.raises(ConfigError, match="'auto', 'pinocchio' or 'casadi'") as info:
        SQPSettings(linearisation="compiled")  # type: ignore[arg-type]
    assert info.value.key == "linearisation"


def test_auto_picks_casadi_only_where_it_is_faster_and_exact(
    two_link: RobotModel, ur5: RobotModel
) -> None:
    # Two joints from a URDF with its own inertias: CasADi; six joints: Pinocchio; scaled links
    # (the URDF's inertias are not the model's): Pinocchio, where "casadi" itself refuses.
    assert resolve_linearisation("auto", two_link) == "casadi"
    assert resolve_linearisation("auto", ur5) == "pinocchio"
    scaled = scaled_link_inertias(two_link, 1.1, 1.1)
    assert resolve_linearisation("auto", scaled) == "pinocchio"
    assert resolve_linearisation("pinocchio", two_link) == "pinocchio"
    assert resolve_linearisation("casadi", ur5) == "casadi"
