"""Tests of vampc.model.camera: projection (Eq. 2), L_s (Eq. 4), J_s (Eq. 5-6), Eq. 8."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from paper_case import Q_P1

from vampc.errors import CameraError, RobotModelError
from vampc.model.camera import (
    CameraIntrinsics,
    PinholeCamera,
    PointFeatures,
    interaction_matrix_normalized,
    interaction_matrix_pixel,
)
from vampc.model.robot import RobotModel

# The paper's camera (Section 5, docs/paper_notes.md): 10 mm x 100 px/mm, 1280 x 720, principal
# point (0, 0).
PAPER_INTRINSICS = CameraIntrinsics.from_focal_length_mm(10.0, 100.0, 1280, 720, 0.0, 0.0)


def _transform(rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = position
    return out


def _paper_camera(**kwargs) -> PinholeCamera:
    """Camera at (0, 0, -2) m looking along +z: identity rotation maps world x -> u, y -> v."""
    return PinholeCamera(
        PAPER_INTRINSICS,
        transform_camera_to_world=_transform(np.eye(3), np.array([0.0, 0.0, -2.0])),
        **kwargs,
    )


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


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


def _points_in_front(
    camera_to_world: np.ndarray, rng: np.random.Generator, k: int = 4
) -> np.ndarray:
    """k world points 0.4-1.0 m in front of a camera pose, within its field of view."""
    points_camera = np.column_stack(
        [rng.uniform(-0.15, 0.15, k), rng.uniform(-0.15, 0.15, k), rng.uniform(0.4, 1.0, k)]
    )
    return points_camera @ camera_to_world[:3, :3].T + camera_to_world[:3, 3]


# ------------------------------------------------------------------------------- intrinsics


def test_intrinsics_from_focal_length_defaults_to_centre() -> None:
    intr = CameraIntrinsics.from_focal_length_mm(10.0, 100.0, 1280, 720)
    assert (intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px) == (1000.0, 1000.0, 640.0, 360.0)
    assert (intr.width_px, intr.height_px) == (1280, 720)
    assert (PAPER_INTRINSICS.cx_px, PAPER_INTRINSICS.cy_px) == (0.0, 0.0)
    np.testing.assert_allclose(intr.matrix, [[1000, 0, 640], [0, 1000, 360], [0, 0, 1]])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"fx_px": 0.0}, "fx_px must be > 0"),
        ({"fy_px": -1.0}, "fy_px must be > 0"),
        ({"width_px": 0}, "width_px must be a positive integer"),
        ({"height_px": 10.5}, "height_px must be a positive integer"),
        ({"cx_px": float("nan")}, "cx_px must be finite"),
        ({"fx_px": "abc"}, "fx_px must be a number"),
    ],
)
def test_bad_intrinsics(kwargs: dict, match: str) -> None:
    base = {"fx_px": 800.0, "fy_px": 800.0, "cx_px": 320.0, "cy_px": 240.0}
    base |= {"width_px": 640, "height_px": 480}
    with pytest.raises(CameraError, match=match):
        CameraIntrinsics(**(base | kwargs))


def test_bad_focal_length() -> None:
    with pytest.raises(CameraError, match="focal_length_mm must be > 0"):
        CameraIntrinsics.from_focal_length_mm(0.0, 100.0, 1280, 720)
    with pytest.raises(CameraError, match="pixels_per_mm must be > 0"):
        CameraIntrinsics.from_focal_length_mm(10.0, -1.0, 1280, 720)


# ------------------------------------------------------------------------------- projection


def test_paper_projection() -> None:
    camera = _paper_camera()
    pixels, depths = camera.project([[1.3, 0.866, 0.0], [1.5, 0.4, 0.0]])
    np.testing.assert_allclose(pixels, [[650.0, 433.0], [750.0, 200.0]], atol=1e-9)
    np.testing.assert_allclose(depths, [2.0, 2.0])
    assert camera.in_image(pixels).tolist() == [True, True]
    assert camera.in_image(pixels.reshape(-1)).tolist() == [True, True]
    # With the principal point at the image centre, P1 falls outside the image
    # (docs/paper_notes.md).
    centred = PinholeCamera(
        CameraIntrinsics.from_focal_length_mm(10.0, 100.0, 1280, 720),
        transform_camera_to_world=_transform(np.eye(3), np.array([0.0, 0.0, -2.0])),
    )
    pixels_c, _ = centred.project([1.5, 0.4, 0.0])
    np.testing.assert_allclose(pixels_c, [[1390.0, 560.0]], atol=1e-9)
    assert not centred.in_image(pixels_c)[0]


def test_project_camera_known_point() -> None:
    intr = CameraIntrinsics(800.0, 600.0, 320.0, 240.0, 640, 480)
    camera = PinholeCamera(intr, transform_camera_to_world=np.eye(4))
    pixels, depths = camera.project_camera([[0.1, -0.2, 2.0], [0.0, 0.0, 1.0]])
    expected = np.array([[800 * 0.05 + 320, 600 * -0.1 + 240], [320, 240]], dtype=float)
    np.testing.assert_allclose(pixels, expected)
    np.testing.assert_allclose(depths, [2.0, 1.0])


def test_project_rotated_camera() -> None:
    """A camera at (0, 0, 3) looking down (-z): world +x -> +u, world +y -> -v."""
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    camera = PinholeCamera(
        PAPER_INTRINSICS, transform_camera_to_world=_transform(rotation, np.array([0, 0, 3.0]))
    )
    pixels, depths = camera.project([[0.3, 0.6, 0.0]])
    np.testing.assert_allclose(pixels, [[100.0, -200.0]])
    np.testing.assert_allclose(depths, [3.0])
    np.testing.assert_allclose(camera.transform_camera_to_world()[:3, :3], rotation)


def test_point_behind_camera_raises_with_depths() -> None:
    camera = _paper_camera()
    with pytest.raises(CameraError, match="behind the camera") as info:
        camera.project([[0.0, 0.0, 0.0], [0.0, 0.0, -3.0]])
    np.testing.assert_allclose(info.value.depths_m, [2.0, -1.0])
    with pytest.raises(CameraError, match="depth <= 0"):
        camera.project_camera([[0.1, 0.1, 0.0]])


def test_pose_options() -> None:
    with pytest.raises(CameraError, match=r"exactly one .* got neither"):
        PinholeCamera(PAPER_INTRINSICS)
    with pytest.raises(CameraError, match=r"exactly one .* got both"):
        PinholeCamera(PAPER_INTRINSICS, transform_camera_to_world=np.eye(4), mount_frame="tool0")
    with pytest.raises(CameraError, match="only valid with mount_frame"):
        PinholeCamera(
            PAPER_INTRINSICS,
            transform_camera_to_world=np.eye(4),
            transform_camera_to_frame=np.eye(4),
        )
    with pytest.raises(CameraError, match="4x4"):
        PinholeCamera(PAPER_INTRINSICS, transform_camera_to_world=np.eye(3))
    with pytest.raises(CameraError, match="rotation matrix"):
        PinholeCamera(PAPER_INTRINSICS, transform_camera_to_world=np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(CameraError, match="last row"):
        bad = np.eye(4)
        bad[3, 0] = 1.0
        PinholeCamera(PAPER_INTRINSICS, mount_frame="tool0", transform_camera_to_frame=bad)
    with pytest.raises(CameraError, match="frame_rate_Hz must be > 0"):
        _paper_camera(frame_rate_Hz=0.0)
    with pytest.raises(CameraError, match="pixel_noise_std_px must be >= 0"):
        _paper_camera(pixel_noise_std_px=-1.0)
    with pytest.raises(CameraError, match="CameraIntrinsics"):
        PinholeCamera((1000, 1000, 0, 0, 1280, 720), transform_camera_to_world=np.eye(4))  # type: ignore[arg-type]
    in_hand = PinholeCamera(PAPER_INTRINSICS, mount_frame="tool0")
    assert in_hand.is_eye_in_hand and not _paper_camera().is_eye_in_hand
    mount = in_hand.transform_camera_to_frame
    assert mount is not None
    np.testing.assert_allclose(mount, np.eye(4))
    with pytest.raises(CameraError, match="needs both the joint configuration q and the robot"):
        in_hand.transform_camera_to_world()


def test_wrong_shapes() -> None:
    camera = _paper_camera()
    with pytest.raises(CameraError, match=r"shape \(k, 3\)"):
        camera.project_camera(np.ones((2, 2)))
    with pytest.raises(CameraError, match=r"shape \(k, 3\)"):
        camera.project(np.ones((0, 3)))
    with pytest.raises(CameraError, match=r"shape \(k, 2\) or \(2k,\)"):
        camera.in_image(np.ones(3))
    with pytest.raises(CameraError, match="must be finite"):
        camera.project([[np.nan, 0.0, 0.0]])
    with pytest.raises(CameraError, match="shapes do not match"):
        interaction_matrix_normalized(np.zeros(2), np.zeros(3), 1.0)
    with pytest.raises(CameraError, match="1-D"):
        interaction_matrix_normalized(np.zeros((2, 2)), 0.0, 1.0)
    with pytest.raises(CameraError, match="behind the camera"):
        interaction_matrix_pixel(PAPER_INTRINSICS, 0.0, 0.0, [1.0, 0.0])


def test_noise_is_seeded_and_reproducible() -> None:
    pixels = np.full((200, 2), 100.0)
    a = _paper_camera(pixel_noise_std_px=0.5, seed=3)
    b = _paper_camera(pixel_noise_std_px=0.5, seed=3)
    c = _paper_camera(pixel_noise_std_px=0.5, seed=4)
    na, nb, nc = a.noisy(pixels), b.noisy(pixels), c.noisy(pixels)
    np.testing.assert_array_equal(na, nb)
    assert not np.array_equal(na, nc)
    assert na.shape == pixels.shape
    assert 0.4 < float(np.std(na - pixels)) < 0.6
    assert not np.array_equal(a.noisy(pixels), na)  # the generator advances
    clean = _paper_camera()
    out = clean.noisy(pixels)
    np.testing.assert_array_equal(out, pixels)
    assert out is not pixels


# ------------------------------------------------------------------------- interaction matrix


def test_interaction_matrix_matches_moving_camera() -> None:
    """Eq. 4: for a fixed point, s_dot = L_s (v, w) with the camera twist in the camera frame."""
    rng = np.random.default_rng(1)
    intr = CameraIntrinsics(900.0, 700.0, 300.0, 200.0, 640, 480)
    for _ in range(5):
        camera_to_world = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3)).homogeneous
        points_world = _points_in_front(camera_to_world, rng, k=3)
        twist = rng.normal(size=6)

        def pixels_at(eps: float, twist=twist, pose=camera_to_world, points=points_world):
            moved = pose @ pin.exp6(pin.Motion(eps * twist)).homogeneous
            camera = PinholeCamera(intr, transform_camera_to_world=moved)
            return camera.project(points)

        h = 1e-6
        (p_plus, _), (p_minus, _) = pixels_at(h), pixels_at(-h)
        s_dot_fd = ((p_plus - p_minus) / (2 * h)).reshape(-1)
        pixels, depths = pixels_at(0.0)
        L_pix = interaction_matrix_pixel(intr, pixels[:, 0], pixels[:, 1], depths)
        assert L_pix.shape == (6, 6)
        np.testing.assert_allclose(L_pix @ twist, s_dot_fd, rtol=1e-6, atol=1e-5)

        x = (pixels[:, 0] - intr.cx_px) / intr.fx_px
        y = (pixels[:, 1] - intr.cy_px) / intr.fy_px
        L = interaction_matrix_normalized(x, y, depths)
        np.testing.assert_allclose(L[0::2] * intr.fx_px, L_pix[0::2])
        np.testing.assert_allclose(L[1::2] * intr.fy_px, L_pix[1::2])


def test_interaction_matrix_single_point_is_eq4() -> None:
    x, y, z = 0.2, -0.1, 2.0
    expected = [
        [-1 / z, 0, x / z, x * y, -(1 + x * x), y],
        [0, -1 / z, y / z, 1 + y * y, -x * y, -x],
    ]
    np.testing.assert_allclose(interaction_matrix_normalized(x, y, z), expected)


# --------------------------------------------------------------------------- point features


def test_two_link_eye_to_hand(two_link: RobotModel) -> None:
    camera = _paper_camera()
    features = PointFeatures(camera, two_link, np.zeros(3), "tool")
    assert (features.n_points, features.dim, features.n) == (1, 2, 2)
    q0 = np.array([np.pi / 3, -np.pi / 3])
    np.testing.assert_allclose(features.features(q0), [650.0, 1000 * np.sqrt(3) / 4], atol=1e-9)
    np.testing.assert_allclose(features.depths(q0), [2.0])
    # P1 = (1.5, 0.4) m at Q_P1 (docs/paper_notes.md) -> (750, 200) px.
    np.testing.assert_allclose(features.features(Q_P1), [750.0, 200.0], atol=0.1)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 2)
        dq = rng.uniform(-2.0, 2.0, 2)
        _check_derivatives(features, q, dq)


def test_desired_eye_to_hand(two_link: RobotModel) -> None:
    features = PointFeatures(_paper_camera(), two_link, np.zeros(3), "tool")
    q = Q_P1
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
        ct_e[:3, 3:] = r_c.T @ _skew(t_e - t_c)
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
        points = _points_in_front(camera_to_world, rng)
        features = PointFeatures(camera, ur5, points, "world")
        _check_derivatives(features, q, dq)
        pixels, _ = camera.project(points, q, ur5)
        np.testing.assert_allclose(features.features(q), pixels.reshape(-1), atol=1e-9)
        # Eq. 5-6, eye-in-hand: J_s = L_s diag(R^T, R^T) J_c, J_c of the camera frame.
        r_c = camera_to_world[:3, :3]
        arm = r_m @ CAMERA_ON_TOOL[:3, 3]
        to_camera_origin = np.eye(6)
        to_camera_origin[:3, 3:] = -_skew(arm)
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
        points_world = _points_in_front(camera.transform_camera_to_world(q, ur5), rng)
        r_f, t_f = ur5.frame_placement(q, "forearm_link")
        features = PointFeatures(camera, ur5, (points_world - t_f) @ r_f, "forearm_link")
        _check_derivatives(features, q, dq)
        with pytest.raises(CameraError, match="pass q= instead"):
            features.desired(np.eye(4))
