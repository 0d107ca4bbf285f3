"""Tests of vampc.model.camera: intrinsics, projection (Eq. 2), interaction matrices (Eq. 4)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from camera_case import PAPER_INTRINSICS, points_in_front
from camera_case import paper_camera as _paper_camera
from camera_case import transform as _transform

from vampc.errors import CameraError
from vampc.model.camera import (
    CameraIntrinsics,
    PinholeCamera,
    interaction_matrix_normalized,
    interaction_matrix_pixel,
)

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


# ------------------------------------------------------------------------- interaction matrix


def test_interaction_matrix_matches_moving_camera() -> None:
    """Eq. 4: for a fixed point, s_dot = L_s (v, w) with the camera twist in the camera frame."""
    rng = np.random.default_rng(1)
    intr = CameraIntrinsics(900.0, 700.0, 300.0, 200.0, 640, 480)
    for _ in range(5):
        camera_to_world = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3)).homogeneous
        points_world = points_in_front(camera_to_world, rng, k=3)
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
