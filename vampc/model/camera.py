"""Pinhole camera and point interaction matrices (paper Section 2.2, Eq. 2-4).

Conventions
-----------
* Camera frame: OpenCV convention, z along the optical axis (depth), x to the right and y down in
  the image. A point ``p_c = (X, Y, Z)`` in the camera frame projects (Eq. 2) to the normalised
  coordinates ``x = X / Z``, ``y = Y / Z`` and to the pixel coordinates
  ``u = fx x + cx``, ``v = fy y + cy``.
* ``transform_camera_to_world`` is the 4x4 homogeneous transform ``T_wc`` whose rotation
  ``R_wc`` has the camera axes as columns (world coordinates) and whose translation ``t_wc`` is
  the optical centre in the world: ``p_w = R_wc p_c + t_wc``.
* Feature vectors stack the pixels point by point: ``s = (u0, v0, u1, v1, ...)``, in px.
* Robot velocities are world-aligned (Pinocchio ``LOCAL_WORLD_ALIGNED``) twists ``[v; w]``.

Two mountings are supported: eye-to-hand (a fixed camera, the paper's set-up) and eye-in-hand
(a camera rigidly attached to a robot frame). The features of points seen by the camera, their
Jacobian (Eq. 5-6) and drift (Eq. 8) are in :mod:`vampc.model.features`; the image sampling and
pixel noise of a simulated camera are in :mod:`vampc.sim.sensors`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vampc._validation import finite_float
from vampc.errors import CameraError

if TYPE_CHECKING:
    from vampc.model.robot import RobotModel

__all__ = [
    "CameraIntrinsics",
    "PinholeCamera",
    "interaction_matrix_normalized",
    "interaction_matrix_pixel",
]

FloatArray = NDArray[np.float64]

_TRANSFORM_TOL = 1e-6


# --------------------------------------------------------------------------------------------
# Intrinsics
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of Eq. 2 (the paper's ``p_x, p_y, c_x, c_y``), in pixels.

    Attributes:
        fx_px: Focal length along the image x axis (focal length / pixel width), px; > 0.
        fy_px: Focal length along the image y axis, px; > 0.
        cx_px: Principal point, image x coordinate, px (any finite value; the paper's Section 5
            reads as ``cx = cy = 0``, see docs/paper_notes.md).
        cy_px: Principal point, image y coordinate, px.
        width_px: Image width, px; a positive integer.
        height_px: Image height, px; a positive integer.

    Raises:
        CameraError: If a focal length or the image size is not positive, or a value is not a
            finite number.
    """

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    width_px: int
    height_px: int

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px", "cx_px", "cy_px"):
            value = _finite_float(getattr(self, name), name)
            object.__setattr__(self, name, value)
        for name in ("fx_px", "fy_px"):
            if getattr(self, name) <= 0.0:
                raise CameraError(
                    f"camera intrinsics: {name} must be > 0 px, got {getattr(self, name)!r}"
                )
        for name in ("width_px", "height_px"):
            raw = getattr(self, name)
            value = _finite_float(raw, name)
            if value <= 0.0 or value != int(value):
                raise CameraError(
                    f"camera intrinsics: {name} must be a positive integer, got {raw!r}"
                )
            object.__setattr__(self, name, int(value))

    @classmethod
    def from_focal_length_mm(
        cls,
        focal_length_mm: float,
        pixels_per_mm: float,
        width_px: int,
        height_px: int,
        cx_px: float | None = None,
        cy_px: float | None = None,
    ) -> CameraIntrinsics:
        """Build square-pixel intrinsics from a focal length and a pixel density.

        ``fx = fy = focal_length_mm * pixels_per_mm`` (the paper: 10 mm x 100 px/mm = 1000 px).

        Args:
            focal_length_mm: Focal length, mm; > 0.
            pixels_per_mm: Pixel density on the sensor, px/mm; > 0.
            width_px: Image width, px.
            height_px: Image height, px.
            cx_px: Principal point x, px; defaults to the image centre ``width_px / 2``.
            cy_px: Principal point y, px; defaults to the image centre ``height_px / 2``.

        Returns:
            The intrinsics.

        Raises:
            CameraError: If a value is not positive / finite.
        """
        focal = _finite_float(focal_length_mm, "focal_length_mm")
        density = _finite_float(pixels_per_mm, "pixels_per_mm")
        if focal <= 0.0:
            raise CameraError(f"camera intrinsics: focal_length_mm must be > 0, got {focal!r}")
        if density <= 0.0:
            raise CameraError(f"camera intrinsics: pixels_per_mm must be > 0, got {density!r}")
        f_px = focal * density
        width = _finite_float(width_px, "width_px")
        height = _finite_float(height_px, "height_px")
        return cls(
            fx_px=f_px,
            fy_px=f_px,
            cx_px=width / 2.0 if cx_px is None else cx_px,
            cy_px=height / 2.0 if cy_px is None else cy_px,
            width_px=width_px,
            height_px=height_px,
        )

    @property
    def matrix(self) -> FloatArray:
        """The 3x3 camera matrix ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        return np.array(
            [[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]]
        )


# --------------------------------------------------------------------------------------------
# Camera
# --------------------------------------------------------------------------------------------


class PinholeCamera:
    """A pinhole camera, either fixed in the world (eye-to-hand) or carried by the robot.

    Give exactly one of ``transform_camera_to_world`` (eye-to-hand, the paper's set-up) or
    ``mount_frame`` (eye-in-hand; ``transform_camera_to_frame`` then places the camera in that
    robot frame and defaults to the identity).

    Args:
        intrinsics: The pinhole intrinsics.
        frame_rate_Hz: Image rate, Hz; > 0 (the paper: 50 Hz). The camera only stores it; the
            simulator's camera sensor (:class:`vampc.sim.sensors.CameraSensor`) samples and
            holds the images and adds the pixel noise.
        transform_camera_to_world: 4x4 homogeneous transform ``T_wc`` of a fixed camera.
        mount_frame: Name (or id) of the robot frame carrying an eye-in-hand camera.
        transform_camera_to_frame: 4x4 homogeneous transform of the camera in ``mount_frame``.

    Raises:
        CameraError: If both or neither pose options are given, a transform is not a proper
            rigid transform, or the rate is out of range.
    """

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        *,
        frame_rate_Hz: float = 50.0,
        transform_camera_to_world: ArrayLike | None = None,
        mount_frame: str | int | None = None,
        transform_camera_to_frame: ArrayLike | None = None,
    ) -> None:
        if not isinstance(intrinsics, CameraIntrinsics):
            raise CameraError(
                f"PinholeCamera: intrinsics must be a CameraIntrinsics, got {type(intrinsics)!r}"
            )
        rate = _finite_float(frame_rate_Hz, "frame_rate_Hz")
        if rate <= 0.0:
            raise CameraError(f"PinholeCamera: frame_rate_Hz must be > 0, got {rate!r}")

        fixed = transform_camera_to_world is not None
        in_hand = mount_frame is not None
        if fixed == in_hand:
            raise CameraError(
                "PinholeCamera: give exactly one of transform_camera_to_world (eye-to-hand) "
                "or mount_frame (eye-in-hand), got " + ("both" if fixed else "neither")
            )
        if fixed and transform_camera_to_frame is not None:
            raise CameraError(
                "PinholeCamera: transform_camera_to_frame is only valid with mount_frame "
                "(eye-in-hand); a fixed camera takes transform_camera_to_world only"
            )

        self.intrinsics = intrinsics
        self.frame_rate_Hz = rate
        self.mount_frame: str | int | None = mount_frame
        self._T_wc: FloatArray | None = None
        self._T_fc: FloatArray | None = None
        if transform_camera_to_world is not None:
            self._T_wc = as_transform(transform_camera_to_world, "transform_camera_to_world")
        else:
            if transform_camera_to_frame is None:
                self._T_fc = np.eye(4)
            else:
                self._T_fc = as_transform(transform_camera_to_frame, "transform_camera_to_frame")
            self._T_fc.setflags(write=False)
        if self._T_wc is not None:
            self._T_wc.setflags(write=False)

    # -- pose --------------------------------------------------------------------------------

    @property
    def is_eye_in_hand(self) -> bool:
        """True when the camera is carried by the robot (``mount_frame`` given)."""
        return self.mount_frame is not None

    @property
    def period_s(self) -> float:
        """Time between two images, s."""
        return 1.0 / self.frame_rate_Hz

    @property
    def transform_camera_to_frame(self) -> FloatArray | None:
        """4x4 pose of an eye-in-hand camera in its mount frame (None when eye-to-hand)."""
        return None if self._T_fc is None else self._T_fc.copy()

    def transform_camera_to_world(
        self, q: ArrayLike | None = None, robot: RobotModel | None = None
    ) -> FloatArray:
        """The camera pose ``T_wc`` in the world.

        Args:
            q: Joint configuration (n,), rad or m; needed (with ``robot``) when eye-in-hand,
                ignored when eye-to-hand.
            robot: The robot carrying the camera; needed when eye-in-hand.

        Returns:
            The 4x4 homogeneous transform camera -> world.

        Raises:
            CameraError: If the camera is eye-in-hand and ``q`` or ``robot`` is missing.
        """
        rotation, position = self._pose(q, robot)
        transform = np.eye(4)
        transform[:3, :3] = rotation
        transform[:3, 3] = position
        return transform

    def _pose(self, q: ArrayLike | None, robot: RobotModel | None) -> tuple[FloatArray, FloatArray]:
        """``(R_wc, t_wc)`` of the camera (copies)."""
        if self._T_wc is not None:
            return self._T_wc[:3, :3].copy(), self._T_wc[:3, 3].copy()
        if q is None or robot is None:
            raise CameraError(
                f"eye-in-hand camera (mounted on {self.mount_frame!r}): its pose needs both the "
                "joint configuration q and the robot"
            )
        assert self._T_fc is not None and self.mount_frame is not None
        rotation_f, position_f = robot.frame_placement(q, self.mount_frame)
        rotation_f = np.asarray(rotation_f, dtype=float)
        position_f = np.asarray(position_f, dtype=float)
        return (
            rotation_f @ self._T_fc[:3, :3],
            position_f + rotation_f @ self._T_fc[:3, 3],
        )

    # -- projection (Eq. 2) ------------------------------------------------------------------

    def project_camera(self, points_camera: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Project points given in the camera frame (Eq. 2).

        Args:
            points_camera: Points (k, 3) (or one point (3,)) in the camera frame, m.

        Returns:
            ``(pixels (k, 2) px, depths (k,) m)`` with ``u = fx X/Z + cx``, ``v = fy Y/Z + cy``.

        Raises:
            CameraError: If the shape is wrong, a value is not finite, or a point lies at or
                behind the camera (depth <= 0; the error's ``depths_m`` holds all depths).
        """
        points = as_points(points_camera, "points_camera")
        depths = points[:, 2].copy()
        check_depths(depths)
        pixels = np.empty((points.shape[0], 2))
        pixels[:, 0] = self.intrinsics.fx_px * points[:, 0] / depths + self.intrinsics.cx_px
        pixels[:, 1] = self.intrinsics.fy_px * points[:, 1] / depths + self.intrinsics.cy_px
        return pixels, depths

    def project(
        self,
        points_world: ArrayLike,
        q: ArrayLike | None = None,
        robot: RobotModel | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """Project points given in the world frame (Eq. 2 after ``p_c = R_wc^T (p_w - t_wc)``).

        Args:
            points_world: Points (k, 3) (or one point (3,)) in the world, m.
            q: Joint configuration, for an eye-in-hand camera.
            robot: The robot, for an eye-in-hand camera.

        Returns:
            ``(pixels (k, 2) px, depths (k,) m)``.

        Raises:
            CameraError: See :meth:`project_camera` and :meth:`transform_camera_to_world`.
        """
        points = as_points(points_world, "points_world")
        rotation, position = self._pose(q, robot)
        return self.project_camera((points - position) @ rotation)

    def in_image(self, pixels: ArrayLike) -> NDArray[np.bool_]:
        """Which pixels fall inside the image ``[0, width] x [0, height]`` (bounds included).

        Args:
            pixels: Pixels (k, 2), or a stacked feature vector (2k,), px.

        Returns:
            Boolean mask (k,).
        """
        px = _as_pixels(pixels, "pixels")
        return (
            (px[:, 0] >= 0.0)
            & (px[:, 0] <= self.intrinsics.width_px)
            & (px[:, 1] >= 0.0)
            & (px[:, 1] <= self.intrinsics.height_px)
        )

    def __repr__(self) -> str:
        mount = (
            f"mount_frame={self.mount_frame!r}" if self.is_eye_in_hand else "eye-to-hand (fixed)"
        )
        return f"PinholeCamera({self.intrinsics!r}, {self.frame_rate_Hz} Hz, {mount})"


# --------------------------------------------------------------------------------------------
# Interaction matrices (Eq. 4)
# --------------------------------------------------------------------------------------------


def interaction_matrix_normalized(x: ArrayLike, y: ArrayLike, depth_m: ArrayLike) -> FloatArray:
    """Point interaction matrix in normalised coordinates (Eq. 4), stacked for k points.

    For a point fixed in the world and a camera moving with the twist ``(v, w)`` expressed in the
    camera frame, ``(x_dot, y_dot) = L (v, w)`` with (Eq. 4)::

        L = [[-1/Z,    0, x/Z,     x y, -(1 + x^2),  y],
             [   0, -1/Z, y/Z, 1 + y^2,       -x y, -x]]

    Args:
        x: Normalised image x coordinates ``X/Z`` (scalar or (k,)).
        y: Normalised image y coordinates ``Y/Z`` (scalar or (k,)).
        depth_m: Depths ``Z`` (scalar or (k,)), m; > 0. The three are broadcast together.

    Returns:
        ``(2k, 6)``, rows ordered ``x0, y0, x1, y1, ...``.

    Raises:
        CameraError: If the shapes do not broadcast to one dimension, a value is not finite or a
            depth is <= 0.
    """
    xs, ys, zs = _broadcast_1d(x, y, depth_m, names=("x", "y", "depth_m"))
    check_depths(zs)
    k = xs.shape[0]
    inv_z = 1.0 / zs
    L = np.zeros((k, 2, 6))
    L[:, 0, 0] = -inv_z
    L[:, 0, 2] = xs * inv_z
    L[:, 0, 3] = xs * ys
    L[:, 0, 4] = -(1.0 + xs * xs)
    L[:, 0, 5] = ys
    L[:, 1, 1] = -inv_z
    L[:, 1, 2] = ys * inv_z
    L[:, 1, 3] = 1.0 + ys * ys
    L[:, 1, 4] = -xs * ys
    L[:, 1, 5] = -xs
    return L.reshape(2 * k, 6)


def interaction_matrix_pixel(
    camera_intrinsics: CameraIntrinsics, u: ArrayLike, v: ArrayLike, depth_m: ArrayLike
) -> FloatArray:
    """Point interaction matrix in pixel coordinates: ``diag(fx, fy) L(x, y, Z)`` per point.

    ``x = (u - cx) / fx`` and ``y = (v - cy) / fy`` (Eq. 2); ``L`` is Eq. 4
    (:func:`interaction_matrix_normalized`). Then ``(u_dot, v_dot) = L_pix (v, w)`` for a camera
    twist expressed in the camera frame and a point fixed in the world.

    Args:
        camera_intrinsics: The intrinsics.
        u: Pixel x coordinates (scalar or (k,)), px.
        v: Pixel y coordinates (scalar or (k,)), px.
        depth_m: Depths (scalar or (k,)), m; > 0.

    Returns:
        ``(2k, 6)``, rows ordered ``u0, v0, u1, v1, ...``, in px per (m/s or rad/s).

    Raises:
        CameraError: As :func:`interaction_matrix_normalized`, or if the intrinsics are not a
            :class:`CameraIntrinsics`.
    """
    if not isinstance(camera_intrinsics, CameraIntrinsics):
        raise CameraError(
            "interaction_matrix_pixel: camera_intrinsics must be a CameraIntrinsics, got "
            f"{type(camera_intrinsics)!r}"
        )
    us, vs, zs = _broadcast_1d(u, v, depth_m, names=("u", "v", "depth_m"))
    c = camera_intrinsics
    L = interaction_matrix_normalized((us - c.cx_px) / c.fx_px, (vs - c.cy_px) / c.fy_px, zs)
    L[0::2] *= c.fx_px
    L[1::2] *= c.fy_px
    return L


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _finite_float(value: Any, name: str) -> float:
    return finite_float(value, name, CameraError, reject_bool=True)


def as_points(points: ArrayLike, name: str) -> FloatArray:
    """Points as a new finite float array (k, 3), k >= 1, m (one point (3,) becomes (1, 3)).

    Raises:
        CameraError: On a wrong shape or a non-finite value.
    """
    try:
        arr = np.array(points, dtype=float)
    except (TypeError, ValueError) as e:
        raise CameraError(f"{name} must be a numeric array of shape (k, 3)") from e
    if arr.ndim == 1 and arr.shape == (3,):
        arr = arr.reshape(1, 3)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise CameraError(f"{name} must have shape (k, 3) with k >= 1, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CameraError(f"{name} must be finite")
    return arr


def _as_pixels(pixels: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(pixels, dtype=float)
    if arr.ndim == 1 and arr.shape[0] % 2 == 0 and arr.shape[0] > 0:
        arr = arr.reshape(-1, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise CameraError(f"{name} must have shape (k, 2) or (2k,), got {np.shape(pixels)}")
    return arr


def as_transform(value: ArrayLike, name: str) -> FloatArray:
    """A 4x4 rigid homogeneous transform as a new float array (last row made exact).

    Raises:
        CameraError: If it is not 4x4, not finite, or its 3x3 block is not a rotation.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise CameraError(f"{name} must be a 4x4 numeric array") from e
    if arr.shape != (4, 4):
        raise CameraError(f"{name} must be a 4x4 homogeneous transform, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CameraError(f"{name} must be finite")
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=_TRANSFORM_TOL):
        raise CameraError(f"{name}: the last row must be [0, 0, 0, 1], got {arr[3]}")
    rotation = arr[:3, :3]
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=_TRANSFORM_TOL) or (
        np.linalg.det(rotation) <= 0.0
    ):
        raise CameraError(f"{name}: the upper-left 3x3 block must be a rotation matrix")
    arr[3] = (0.0, 0.0, 0.0, 1.0)
    return arr


def check_depths(depths: FloatArray) -> None:
    """Refuse points at or behind the camera.

    Args:
        depths: Camera-frame depths ``Z`` (k,), m.

    Raises:
        CameraError: If a depth is not finite or <= 0 (``depths_m`` holds all depths).
    """
    if not np.all(np.isfinite(depths)):
        raise CameraError(f"depths must be finite, got {depths}", depths_m=depths.copy())
    behind = depths <= 0.0
    if np.any(behind):
        raise CameraError(
            f"{int(behind.sum())} of {depths.shape[0]} point(s) at or behind the camera "
            f"(depth <= 0): depths_m = {np.array2string(depths, precision=4)}",
            depths_m=depths.copy(),
        )


def _broadcast_1d(*values: ArrayLike, names: tuple[str, ...]) -> list[FloatArray]:
    arrays = [np.asarray(v, dtype=float) for v in values]
    for arr, name in zip(arrays, names, strict=True):
        if arr.ndim > 1:
            raise CameraError(f"{name} must be a scalar or a 1-D array, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise CameraError(f"{name} must be finite")
    try:
        out = np.broadcast_arrays(*[np.atleast_1d(a) for a in arrays])
    except ValueError as e:
        shapes = ", ".join(f"{n}: {a.shape}" for n, a in zip(names, arrays, strict=True))
        raise CameraError(f"shapes do not match ({shapes})") from e
    return [np.array(a, dtype=float) for a in out]
