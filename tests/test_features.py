"""Tests of vampc.model.features: J_s (Eq. 5-6) and the drift (Eq. 8) against finite differences
and the interaction matrix, single-state and batched over states."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from camera_case import PAPER_INTRINSICS, points_in_front
from camera_case import paper_camera as _paper_camera
from camera_case import transform as _transform

from vampc.errors import CameraError, RobotModelError
from vampc.model.camera import CameraIntrinsics, PinholeCamera, interaction_matrix_pixel
from vampc.model.features import FrameStates, PointFeatures
from vampc.model.robot import RobotModel


def _fd_jacobian(features: PointFeatures, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    cols = []
    for j in range(q.shape[0]):
        e = np.zeros_like(q)
        e[j] = h
        cols.append((features.features(q + e) - features.features(q - e)) / (2.0 * h))
    return np.stack(cols, axis=1)


def _fd_drift(
    features: PointFeatures, q: np.ndarray, dq: np.ndarray, h: float = 1e-4
) -> np.ndarray:
    """s_ddot at t = 0 along q(t) = q + t dq (so ddq = 0): the drift P dq of Eq. 8."""
    return (
        features.features(q + h * dq) - 2.0 * features.features(q) + features.features(q - h * dq)
    ) / h**2


def _check_derivatives(features: PointFeatures, q: np.ndarray, dq: np.ndarray) -> None:
    assert np.all(features.depths(q) > 0.0)
    s, jac = features.features_and_jacobian(q)
    np.testing.assert_allclose(s, features.features(q), rtol=0, atol=1e-9)
    assert jac.shape == (features.dim, features.n)
    jac_fd = _fd_jacobian(features, q)
    scale = max(1.0, float(np.abs(jac_fd).max()))
    np.testing.assert_allclose(jac, jac_fd, rtol=0, atol=1e-6 * scale)
    drift = features.drift(q, dq)
    drift_fd = _fd_drift(features, q, dq)
    scale = max(1.0, float(np.abs(drift_fd).max()))
    np.testing.assert_allclose(drift, drift_fd, rtol=0, atol=2e-5 * scale)
    s3, jac3, drift3 = features.features_jacobian_drift(q, dq)
    np.testing.assert_allclose(s3, s, atol=1e-12)
    np.testing.assert_allclose(jac3, jac, atol=1e-12)
    np.testing.assert_allclose(drift3, drift, atol=1e-12)


# --------------------------------------------------------------------------- point features


def test_two_link_eye_to_hand(two_link: RobotModel) -> None:
    camera = _paper_camera()
    features = PointFeatures(camera, two_link, np.zeros(3), "tool")
    assert (features.n_points, features.dim, features.n) == (1, 2, 2)
    q0 = np.array([np.pi / 3, -np.pi / 3])
    np.testing.assert_allclose(features.features(q0), [650.0, 1000 * np.sqrt(3) / 4], atol=1e-9)
    np.testing.assert_allclose(features.depths(q0), [2.0])
    # P1 = (1.5, 0.4) m at q = (0.7293, -1.0687) rad (docs/paper_notes.md) -> (750, 200) px.
    np.testing.assert_allclose(features.features([0.7293, -1.0687]), [750.0, 200.0], atol=0.1)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 2)
        dq = rng.uniform(-2.0, 2.0, 2)
        _check_derivatives(features, q, dq)


def test_desired_eye_to_hand(two_link: RobotModel) -> None:
    features = PointFeatures(_paper_camera(), two_link, np.zeros(3), "tool")
    q = np.array([0.7293, -1.0687])
    rotation, position = two_link.frame_placement(q, "tool")
    np.testing.assert_allclose(
        features.desired(_transform(rotation, position)), features.features(q), atol=1e-9
    )
    np.testing.assert_allclose(features.desired(q=q), features.features(q))
    with pytest.raises(CameraError, match="exactly one"):
        features.desired()
    with pytest.raises(CameraError, match="exactly one"):
        features.desired(np.eye(4), q=q)
    world = PointFeatures(_paper_camera(), two_link, [[0.0, 0.0, 0.0]], "world")
    np.testing.assert_allclose(world.jacobian(q), 0.0)
    with pytest.raises(CameraError, match="nothing to servo"):
        world.desired(np.eye(4))


def test_point_features_errors(two_link: RobotModel) -> None:
    camera = _paper_camera()
    with pytest.raises(CameraError, match=r"shape \(k, 3\)"):
        PointFeatures(camera, two_link, np.zeros((2, 2)), "tool")
    with pytest.raises(RobotModelError, match="unknown frame"):
        PointFeatures(camera, two_link, np.zeros(3), "no_such_frame")
    with pytest.raises(RobotModelError, match="unknown frame"):
        PointFeatures(
            PinholeCamera(PAPER_INTRINSICS, mount_frame="nope"), two_link, [0, 0, 1], "world"
        )
    features = PointFeatures(camera, two_link, np.zeros(3), "tool")
    with pytest.raises(CameraError, match=r"q must have shape \(2,\)"):
        features.features(np.zeros(3))
    with pytest.raises(CameraError, match=r"dq must have shape \(2,\)"):
        features.drift(np.zeros(2), np.zeros(1))
    # A point 3 m behind the tool along z ends up behind the camera at z = -2.
    behind = PointFeatures(camera, two_link, [0.0, 0.0, -3.0], "tool")
    assert behind.depths(np.zeros(2))[0] < 0.0
    with pytest.raises(CameraError, match="behind the camera") as info:
        behind.jacobian(np.zeros(2))
    np.testing.assert_allclose(info.value.depths_m, [-1.0])


def _ur5_fixed_camera() -> PinholeCamera:
    """A fixed camera 5 m above the UR5 base looking down: every reachable point is in front."""
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    intr = CameraIntrinsics.from_focal_length_mm(10.0, 100.0, 1280, 720)
    return PinholeCamera(
        intr, transform_camera_to_world=_transform(rotation, np.array([0, 0, 5.0]))
    )


SQUARE_ON_TOOL = np.array(
    [[-0.025, -0.025, 0.1], [0.025, -0.025, 0.1], [0.025, 0.025, 0.1], [-0.025, 0.025, 0.1]]
)


def test_ur5_eye_to_hand(ur5: RobotModel) -> None:
    camera = _ur5_fixed_camera()
    features = PointFeatures(camera, ur5, SQUARE_ON_TOOL, "tool0")
    rng = np.random.default_rng(2)
    for _ in range(4):
        q = ur5.random_configuration(rng)
        dq = rng.uniform(-1.0, 1.0, ur5.n)
        _check_derivatives(features, q, dq)
        # Features agree with projecting the robot's own point positions.
        points_world = np.array([ur5.point_position(q, "tool0", o) for o in SQUARE_ON_TOOL])
        pixels, _ = camera.project(points_world)
        np.testing.assert_allclose(features.features(q), pixels.reshape(-1), atol=1e-9)
        # Eq. 5-6, eye-to-hand: J_s = -L_s cT_e J_e.
        r_c, t_c = (
            camera.transform_camera_to_world()[:3, :3],
            camera.transform_camera_to_world()[:3, 3],
        )
        _, t_e = ur5.frame_placement(q, "tool0")
        ct_e = np.zeros((6, 6))
        ct_e[:3, :3] = ct_e[3:, 3:] = r_c.T
        ct_e[:3, 3:] = r_c.T @ pin.skew(t_e - t_c)
        s = features.features(q).reshape(-1, 2)
        L = interaction_matrix_pixel(camera.intrinsics, s[:, 0], s[:, 1], features.depths(q))
        np.testing.assert_allclose(
            features.jacobian(q), -L @ ct_e @ ur5.frame_jacobian(q, "tool0"), atol=1e-8
        )
        # desired() at the current pose of the frame gives the current features.
        rotation, position = ur5.frame_placement(q, "tool0")
        np.testing.assert_allclose(
            features.desired(_transform(rotation, position)), features.features(q), atol=1e-9
        )


CAMERA_ON_TOOL = pin.SE3(
    pin.rpy.rpyToMatrix(0.1, -0.2, 0.3), np.array([0.05, 0.0, 0.02])
).homogeneous


def test_ur5_eye_in_hand_world_points(ur5: RobotModel) -> None:
    camera = PinholeCamera(
        CameraIntrinsics.from_focal_length_mm(10.0, 100.0, 1280, 720),
        mount_frame="tool0",
        transform_camera_to_frame=CAMERA_ON_TOOL,
    )
    rng = np.random.default_rng(3)
    for _ in range(4):
        q = ur5.random_configuration(rng)
        dq = rng.uniform(-1.0, 1.0, ur5.n)
        camera_to_world = camera.transform_camera_to_world(q, ur5)
        r_m, t_m = ur5.frame_placement(q, "tool0")
        np.testing.assert_allclose(camera_to_world, _transform(r_m, t_m) @ CAMERA_ON_TOOL)
        points = points_in_front(camera_to_world, rng)
        features = PointFeatures(camera, ur5, points, "world")
        _check_derivatives(features, q, dq)
        pixels, _ = camera.project(points, q, ur5)
        np.testing.assert_allclose(features.features(q), pixels.reshape(-1), atol=1e-9)
        # Eq. 5-6, eye-in-hand: J_s = L_s diag(R^T, R^T) J_c, J_c of the camera frame.
        r_c = camera_to_world[:3, :3]
        arm = r_m @ CAMERA_ON_TOOL[:3, 3]
        to_camera_origin = np.eye(6)
        to_camera_origin[:3, 3:] = -pin.skew(arm)
        jac_c = to_camera_origin @ ur5.frame_jacobian(q, "tool0")
        rot = np.zeros((6, 6))
        rot[:3, :3] = rot[3:, 3:] = r_c.T
        s = features.features(q).reshape(-1, 2)
        L = interaction_matrix_pixel(camera.intrinsics, s[:, 0], s[:, 1], features.depths(q))
        np.testing.assert_allclose(features.jacobian(q), L @ rot @ jac_c, atol=1e-8)
        # desired(): the mount frame's pose.
        np.testing.assert_allclose(
            features.desired(_transform(r_m, t_m)), features.features(q), atol=1e-9
        )


def test_ur5_eye_in_hand_points_on_another_link(ur5: RobotModel) -> None:
    """General case: camera on tool0, points fixed on the forearm (both move)."""
    camera = PinholeCamera(
        PAPER_INTRINSICS, mount_frame="tool0", transform_camera_to_frame=CAMERA_ON_TOOL
    )
    rng = np.random.default_rng(4)
    for _ in range(3):
        q = ur5.random_configuration(rng)
        dq = rng.uniform(-1.0, 1.0, ur5.n)
        points_world = points_in_front(camera.transform_camera_to_world(q, ur5), rng)
        r_f, t_f = ur5.frame_placement(q, "forearm_link")
        features = PointFeatures(camera, ur5, (points_world - t_f) @ r_f, "forearm_link")
        _check_derivatives(features, q, dq)
        with pytest.raises(CameraError, match="pass q= instead"):
            features.desired(np.eye(4))


# --------------------------------------------------------------------------- batched model


def _frame_states(robot: RobotModel, frame: str, qs: np.ndarray, dqs: np.ndarray) -> FrameStates:
    """FrameStates of ``frame`` at the states (q, dq), from RobotModel's frame kinematics."""
    placements = [robot.frame_placement(q, frame) for q in qs]
    jacobians = np.array([robot.frame_jacobian(q, frame) for q in qs])
    return FrameStates(
        np.array([r for r, _ in placements]),
        np.array([t for _, t in placements]),
        jacobians,
        np.einsum("sij,sj->si", jacobians, dqs),
        np.array([robot.frame_drift(q, dq, frame) for q, dq in zip(qs, dqs, strict=True)]),
    )


@pytest.mark.parametrize("case", ["eye_to_hand", "eye_in_hand_world", "eye_in_hand_forearm"])
def test_batched_evaluate_equals_single_state(ur5: RobotModel, case: str) -> None:
    """evaluate() over S states (the MPC's and the log's call) = the single-state methods."""
    rng = np.random.default_rng(5)
    qs = np.array([ur5.random_configuration(rng) for _ in range(4)])
    dqs = rng.uniform(-1.0, 1.0, qs.shape)
    if case == "eye_to_hand":
        # A camera 5 m above the base: every reachable point is in front of it.
        features = PointFeatures(_ur5_fixed_camera(), ur5, SQUARE_ON_TOOL, "tool0")
        points_frame, mount_frame = _frame_states(ur5, "tool0", qs, dqs), None
    else:
        camera = PinholeCamera(
            PAPER_INTRINSICS, mount_frame="tool0", transform_camera_to_frame=CAMERA_ON_TOOL
        )
        # States near the first one, so that the points stay in front of the camera.
        qs[1:] = qs[0] + 0.05 * (qs[1:] - qs[0])
        points_world = points_in_front(camera.transform_camera_to_world(qs[0], ur5), rng)
        mount_frame = _frame_states(ur5, "tool0", qs, dqs)
        if case == "eye_in_hand_world":
            features = PointFeatures(camera, ur5, points_world, "world")
            points_frame = None
        else:
            r_f, t_f = ur5.frame_placement(qs[0], "forearm_link")
            features = PointFeatures(camera, ur5, (points_world - t_f) @ r_f, "forearm_link")
            points_frame = _frame_states(ur5, "forearm_link", qs, dqs)
    values = features.evaluate(points_frame, mount_frame, drift=True)
    assert values.jacobian_px_per_rad is not None and values.drift_px_s2 is not None
    for i, (q, dq) in enumerate(zip(qs, dqs, strict=True)):
        s, jac, drift = features.features_jacobian_drift(q, dq)
        np.testing.assert_allclose(values.pixels_px[i], s, rtol=0, atol=1e-9)
        np.testing.assert_allclose(values.jacobian_px_per_rad[i], jac, rtol=1e-10, atol=1e-8)
        np.testing.assert_allclose(values.drift_px_s2[i], drift, rtol=1e-10, atol=1e-7)
    only = features.evaluate(points_frame, mount_frame, jacobian=False)
    assert only.jacobian_px_per_rad is None and only.drift_px_s2 is None
    np.testing.assert_array_equal(only.pixels_px, values.pixels_px)


def test_batched_evaluate_refuses_points_behind_the_camera(two_link: RobotModel) -> None:
    features = PointFeatures(_paper_camera(), two_link, [0.0, 0.0, -3.0], "tool")
    qs = np.zeros((2, 2))
    frames = _frame_states(two_link, "tool", qs, qs)
    with pytest.raises(CameraError, match="behind the camera") as info:
        features.evaluate(frames)
    np.testing.assert_allclose(info.value.depths_m, [-1.0, -1.0])
