"""The CasADi (adam) expressions match RobotModel (Pinocchio) and PointFeatures to ~1e-9."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from vampc.controllers.mpc.casadi_model import CasadiPointFeatures, CasadiRobotModel
from vampc.errors import CameraError, RobotModelError
from vampc.model.camera import CameraIntrinsics, PinholeCamera
from vampc.model.features import PointFeatures
from vampc.model.robot import RobotModel

TOL = 1e-9
N_STATES = 5


def _close(actual: object, desired: np.ndarray, atol: float = TOL) -> None:
    """Compare a casadi.DM with a numpy array of the same number of elements."""
    desired = np.asarray(desired, dtype=np.float64)
    actual_np = np.array(actual, dtype=np.float64).reshape(desired.shape)
    np.testing.assert_allclose(actual_np, desired, rtol=0.0, atol=atol)


def _states(robot: RobotModel, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [(robot.random_configuration(rng), rng.normal(size=robot.n)) for _ in range(N_STATES)]


def _paper_camera() -> PinholeCamera:
    """The camera of docs/paper_notes.md: at (0, 0, -2) m looking along +z, f = 1000 px, c = 0.

    1280 x 720 px.
    """
    transform_camera_to_world = np.eye(4)
    transform_camera_to_world[:3, 3] = (0.0, 0.0, -2.0)
    intrinsics = CameraIntrinsics(1000.0, 1000.0, 0.0, 0.0, 1280, 720)
    return PinholeCamera(intrinsics, transform_camera_to_world=transform_camera_to_world)


@pytest.fixture(scope="module")
def two_link_casadi(two_link: RobotModel) -> CasadiRobotModel:
    return CasadiRobotModel.from_robot_model(two_link)


@pytest.fixture(scope="module")
def ur5_casadi(ur5: RobotModel) -> CasadiRobotModel:
    return CasadiRobotModel.from_robot_model(ur5)


def _check_robot(robot: RobotModel, model: CasadiRobotModel) -> None:
    assert model.n == robot.n
    assert model.joint_names == robot.joint_names
    np.testing.assert_allclose(model.gravity_world, robot.gravity_world)
    offset = np.array([0.03, -0.02, 0.05])
    frame = robot.ee_frame
    for q, dq in _states(robot):
        _close(model.mass_matrix(q), robot.mass_matrix(q), atol=TOL)
        _close(model.nonlinear_effects(q, dq), robot.nonlinear_effects(q, dq), atol=TOL)
        _close(model.gravity_torque(q), robot.gravity_torque(q), atol=TOL)
        _close(model.ee_position(q), robot.ee_position(q), atol=TOL)
        _close(model.ee_jacobian(q), robot.ee_jacobian(q), atol=TOL)
        rotation, position = robot.frame_placement(q, frame)
        _close(model.frame_rotation(frame)(q), rotation, atol=TOL)
        _close(model.frame_position(frame)(q), position, atol=TOL)
        _close(model.frame_jacobian(frame)(q), robot.frame_jacobian(q, frame), atol=TOL)
        _close(
            model.point_position(frame, offset)(q),
            robot.point_position(q, frame, offset),
            atol=TOL,
        )
        _close(
            model.point_jacobian(frame, offset)(q),
            robot.point_jacobian(q, frame, offset),
            atol=TOL,
        )


def test_two_link_matches_pinocchio(two_link: RobotModel, two_link_casadi: CasadiRobotModel):
    _check_robot(two_link, two_link_casadi)


def test_two_link_gravity_along_minus_y(two_link_casadi: CasadiRobotModel):
    # Eq. 29: at q = 0 both links lie along +x; G = g (m1 lc1 + m2 l1 + m2 lc2, m2 lc2).
    g = 9.81
    expected = g * np.array([1.5 * 0.5 + 1.0 * 1.0 + 1.0 * 0.4, 1.0 * 0.4])
    _close(two_link_casadi.gravity_torque(np.zeros(2)), expected)


def test_ur5_matches_pinocchio(ur5: RobotModel, ur5_casadi: CasadiRobotModel):
    _check_robot(ur5, ur5_casadi)


def test_ur5_joint_frame_is_child_link(ur5: RobotModel, ur5_casadi: CasadiRobotModel):
    # A Pinocchio joint frame sits at its child link's origin.
    for q, _ in _states(ur5, seed=3):
        rotation, position = ur5.frame_placement(q, "wrist_2_joint")
        transform = np.array(ur5_casadi.frame_transform("wrist_2_joint")(q))
        np.testing.assert_allclose(transform[:3, :3], rotation, atol=TOL)
        np.testing.assert_allclose(transform[:3, 3], position, atol=TOL)


def test_panda_locked_fingers_match_reduced_model():
    locked_q = {"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.035}
    robot = RobotModel.from_example_robot_data(
        "panda", gravity_world=(0.0, 0.0, -9.81), locked_q=locked_q
    )
    model = CasadiRobotModel.from_robot_model(robot, locked_q=locked_q)
    assert model.n == 7
    _check_robot(robot, model)
    # The finger positions change the hand's inertia: a model locked at 0 differs.
    closed = CasadiRobotModel.from_robot_model(robot, locked_q={})
    q = robot.random_configuration(np.random.default_rng(0))
    assert np.abs(np.array(closed.mass_matrix(q)) - robot.mass_matrix(q)).max() > 1e-6


def test_eye_to_hand_features_two_link(two_link: RobotModel, two_link_casadi: CasadiRobotModel):
    features = PointFeatures(
        _paper_camera(), two_link, [[0.0, 0.0, 0.0], [0.05, 0.02, 0.0]], "tool"
    )
    model = CasadiPointFeatures.from_point_features(features, two_link_casadi)
    assert model.dim == features.dim == 4
    for q, _ in _states(two_link):
        _close(model.features(q), features.features(q), atol=TOL)
        _close(model.depths(q), features.depths(q), atol=TOL)
        _close(model.jacobian(q), features.jacobian(q), atol=TOL)
    # docs/paper_notes.md: the start q(0) = (pi/3, -pi/3) projects to (650, 433) px.
    s0 = np.array(model.features(np.array([np.pi / 3, -np.pi / 3]))).ravel()
    np.testing.assert_allclose(s0[:2], [650.0, 433.0127], atol=1e-3)


def _ur5_eye_to_hand_camera() -> PinholeCamera:
    # Camera 2.5 m above the base looking down (camera z along world -z).
    transform_camera_to_world = np.eye(4)
    transform_camera_to_world[:3, :3] = np.diag([1.0, -1.0, -1.0])
    transform_camera_to_world[:3, 3] = (0.1, 0.2, 2.5)
    intrinsics = CameraIntrinsics(900.0, 910.0, 640.0, 360.0, 1280, 720)
    return PinholeCamera(intrinsics, transform_camera_to_world=transform_camera_to_world)


def test_eye_to_hand_features_ur5(ur5: RobotModel, ur5_casadi: CasadiRobotModel):
    points = [[0.0, 0.0, 0.0], [0.04, 0.0, 0.0], [0.0, 0.04, 0.02]]
    features = PointFeatures(_ur5_eye_to_hand_camera(), ur5, points, "tool0")
    model = CasadiPointFeatures.from_point_features(features, ur5_casadi)
    q_base = np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0])
    rng = np.random.default_rng(1)
    for _ in range(N_STATES):
        q = q_base + rng.uniform(-0.3, 0.3, 6)
        _close(model.features(q), features.features(q), atol=TOL)
        _close(model.jacobian(q), features.jacobian(q), atol=TOL)


def test_eye_in_hand_features_ur5(ur5: RobotModel, ur5_casadi: CasadiRobotModel):
    transform_camera_to_frame = np.eye(4)
    transform_camera_to_frame[:3, 3] = (0.0, 0.05, 0.02)
    intrinsics = CameraIntrinsics(800.0, 800.0, 320.0, 240.0, 640, 480)
    camera = PinholeCamera(
        intrinsics, mount_frame="tool0", transform_camera_to_frame=transform_camera_to_frame
    )
    q_base = np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0])
    # World points 0.4 m ahead of the camera at q_base.
    transform = camera.transform_camera_to_world(q_base, ur5)
    points_camera = np.array([[0.05, 0.05, 0.4], [-0.05, 0.03, 0.45], [0.0, -0.06, 0.5]])
    points_world = points_camera @ transform[:3, :3].T + transform[:3, 3]
    features = PointFeatures(camera, ur5, points_world, "world")
    model = CasadiPointFeatures.from_point_features(features, ur5_casadi)
    rng = np.random.default_rng(2)
    for _ in range(N_STATES):
        q = q_base + rng.uniform(-0.05, 0.05, 6)
        _close(model.features(q), features.features(q), atol=TOL)
        _close(model.depths(q), features.depths(q), atol=TOL)
        _close(model.jacobian(q), features.jacobian(q), atol=TOL)


def test_symbolic_use(two_link_casadi: CasadiRobotModel):
    import casadi as cs

    q = cs.SX.sym("q", 2)
    dq = cs.SX.sym("dq", 2)
    tau = two_link_casadi.mass_matrix(q) @ dq + two_link_casadi.nonlinear_effects(q, dq)
    assert isinstance(tau, cs.SX)
    assert tau.shape == (2, 1)


def test_errors(two_link: RobotModel, two_link_casadi: CasadiRobotModel, tmp_path):
    with pytest.raises(RobotModelError, match="unknown frame"):
        two_link_casadi.frame_transform("no_such_frame")
    with pytest.raises(RobotModelError, match="not found"):
        CasadiRobotModel(tmp_path / "missing.urdf", "tool")
    with pytest.raises(RobotModelError, match="unknown joint"):
        CasadiRobotModel(two_link.urdf_path, "tool", active_joints=["joint9"])
    with pytest.raises(RobotModelError, match="locked_q"):
        CasadiRobotModel(two_link.urdf_path, "tool", locked_q={"joint1": 0.3})
    with pytest.raises(RobotModelError, match="gravity_world"):
        CasadiRobotModel(two_link.urdf_path, "tool", gravity_world=(0.0, 1.0))
    with pytest.raises(CameraError, match="exactly one"):
        CasadiPointFeatures(
            two_link_casadi, fx_px=1.0, fy_px=1.0, cx_px=0.0, cy_px=0.0, points=[0, 0, 0],
            frame="tool",
        )  # fmt: skip


def test_locked_joint_of_two_link(two_link: RobotModel):
    # Lock joint2 at 0.4 rad: a 1-DoF arm whose Pinocchio reduced model must match.
    robot = RobotModel.from_urdf(
        two_link.urdf_path,
        "tool",
        gravity_world=(0.0, -9.81, 0.0),
        active_joints=["joint1"],
        locked_q={"joint2": 0.4},
    )
    model = CasadiRobotModel.from_robot_model(robot, locked_q={"joint2": 0.4})
    _check_robot(robot, model)


def test_import_vampc_does_not_import_casadi():
    code = (
        "import sys, vampc, vampc.controllers.mpc.casadi_model; "
        "assert 'casadi' not in sys.modules and 'adam' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
