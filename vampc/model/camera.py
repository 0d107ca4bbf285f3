"""Pinhole camera and image point features (paper Section 2.2, Eq. 2-8).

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
(a camera rigidly attached to a robot frame). :class:`PointFeatures` computes ``s``, the feature
Jacobian ``J_s = ds/dq`` (Eq. 5-6) and the drift ``P dq`` of ``s_ddot = J_s ddq + P dq`` (Eq. 8)
for points fixed either in a robot frame or in the world.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from vampc._validation import finite_float
from vampc.errors import CameraError

if TYPE_CHECKING:
    from vampc.model.robot import RobotModel

__all__ = [
    "WORLD_FRAME",
    "CameraIntrinsics",
    "PinholeCamera",
    "PointFeatures",
    "interaction_matrix_normalized",
    "interaction_matrix_pixel",
]

#: Frame name that :class:`PointFeatures` reads as "points fixed in the world".
WORLD_FRAME = "world"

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
            simulator samples and holds the images.
        transform_camera_to_world: 4x4 homogeneous transform ``T_wc`` of a fixed camera.
        mount_frame: Name (or id) of the robot frame carrying an eye-in-hand camera.
        transform_camera_to_frame: 4x4 homogeneous transform of the camera in ``mount_frame``.
        pixel_noise_std_px: Standard deviation of the additive Gaussian pixel noise of
            :meth:`noisy`, px; >= 0.
        seed: Seed of the camera's own ``numpy.random.default_rng`` (reproducible noise).

    Raises:
        CameraError: If both or neither pose options are given, a transform is not a proper
            rigid transform, or a rate / noise value is out of range.
    """

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        *,
        frame_rate_Hz: float = 50.0,
        transform_camera_to_world: ArrayLike | None = None,
        mount_frame: str | int | None = None,
        transform_camera_to_frame: ArrayLike | None = None,
        pixel_noise_std_px: float = 0.0,
        seed: int = 0,
    ) -> None:
        if not isinstance(intrinsics, CameraIntrinsics):
            raise CameraError(
                f"PinholeCamera: intrinsics must be a CameraIntrinsics, got {type(intrinsics)!r}"
            )
        rate = _finite_float(frame_rate_Hz, "frame_rate_Hz")
        if rate <= 0.0:
            raise CameraError(f"PinholeCamera: frame_rate_Hz must be > 0, got {rate!r}")
        sigma = _finite_float(pixel_noise_std_px, "pixel_noise_std_px")
        if sigma < 0.0:
            raise CameraError(f"PinholeCamera: pixel_noise_std_px must be >= 0, got {sigma!r}")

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
        self.pixel_noise_std_px = sigma
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self.mount_frame: str | int | None = mount_frame
        self._T_wc: FloatArray | None = None
        self._T_fc: FloatArray | None = None
        if transform_camera_to_world is not None:
            self._T_wc = _as_transform(transform_camera_to_world, "transform_camera_to_world")
        else:
            if transform_camera_to_frame is None:
                self._T_fc = np.eye(4)
            else:
                self._T_fc = _as_transform(transform_camera_to_frame, "transform_camera_to_frame")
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
        points = _as_points(points_camera, "points_camera")
        depths = points[:, 2].copy()
        _check_depths(depths)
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
        points = _as_points(points_world, "points_world")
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

    def noisy(self, pixels: ArrayLike) -> FloatArray:
        """Add seeded Gaussian pixel noise ``N(0, pixel_noise_std_px^2)``, independently per value.

        Args:
            pixels: Any array of pixel values (e.g. (k, 2) or a stacked (2k,) vector), px.

        Returns:
            A new array of the same shape. Without noise (sigma = 0) a plain copy, and the random
            generator is not advanced.
        """
        values = np.array(pixels, dtype=float)
        if self.pixel_noise_std_px == 0.0:
            return values
        return values + self._rng.normal(0.0, self.pixel_noise_std_px, size=values.shape)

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
    _check_depths(zs)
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
# Point features (Eq. 5-8)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Kinematics:
    """Intermediate results of one evaluation (camera-frame points, their derivatives)."""

    points_camera: FloatArray  # (k, 3)
    jacobian_camera: FloatArray | None  # (k, 3, n): d p_c / dq
    velocity_camera: FloatArray | None  # (k, 3): p_c_dot
    acceleration_camera: FloatArray | None  # (k, 3): p_c_ddot at ddq = 0


class PointFeatures:
    """Pixel features of k points seen by a camera, with their Jacobian and drift (Eq. 2-8).

    The points are fixed either in a robot frame (``frame`` = a frame name or id, e.g. points on
    the end effector seen by a fixed camera, the paper's case) or in the world
    (``frame="world"``, e.g. a target seen by an eye-in-hand camera). Any combination works.

    Derivation. With the camera pose ``(R, t) = (R_wc, t_wc)``, a point ``p_w`` has the camera
    coordinates ``p_c = R^T (p_w - t)`` and its pixels ``s = pi(p_c)`` (Eq. 2). With the world
    velocity ``v_p`` of the point and the world-aligned twist ``(v_c, w_c)`` of the camera
    (zero for eye-to-hand)::

        p_c_dot = R^T (v_p - v_c - w_c x (p_w - t))
        s_dot   = dpi/dp_c p_c_dot,   dpi/dp_c = [[fx/Z, 0, -fx X/Z^2], [0, fy/Z, -fy Y/Z^2]]

    so ``J_s = dpi/dp_c R^T (J_p - J_vc + [p_w - t]x J_wc)``. The pixel interaction matrix of
    Eq. 4 is ``L_s = dpi/dp_c [-I, [p_c]x]`` (:func:`interaction_matrix_pixel`), hence this is
    Eq. 5-6, ``J_s = L_s cT_e J``:

    * eye-in-hand, world points: ``J_s = L_s diag(R^T, R^T) J_c`` with ``J_c`` the
      world-aligned Jacobian of the camera frame (the classical IBVS form);
    * eye-to-hand, points on frame ``e``: ``J_s = -L_s cT_e J_e`` with
      ``cT_e = [[R^T, R^T [t_e - t]x], [0, R^T]]`` mapping the world-aligned twist of ``e`` to
      the same rigid motion referred to the camera origin, in camera axes. The minus sign (a fixed
      camera sees a point moving with ``v`` as if the camera moved with ``-v``) is ViSP's
      ``EYETOHAND_L_cVf_fJe`` convention; Eq. 5 of the paper leaves it implicit.

    The drift ``P dq`` of Eq. 8 (``s_ddot = J_s ddq + P dq``) is computed as the exact second
    time derivative of ``s`` at ``ddq = 0`` by the chain rule, which equals Eq. 8's
    ``(L_s_dot cT_e J + L_s cT_e_dot J + L_s cT_e J_dot) dq``::

        p_c_ddot = R^T (a_p - a_c - alpha_c x (p_w - t) - w_c x (v_p - v_c) - w_c x e),
                   e = v_p - v_c - w_c x (p_w - t)
        u_ddot   = fx (X_dd/Z - X Z_dd/Z^2) + 2 fx Z_d (X Z_d - X_d Z) / Z^3   (same for v, fy, Y)

    with ``a_p``, ``a_c`` the classical accelerations (at ``ddq = 0``) of the point and the camera
    origin and ``alpha_c`` the camera's angular acceleration.

    Implementation: each evaluation runs one Pinocchio forward-kinematics pass on a private
    ``pinocchio.Data`` of ``robot.model`` (so the robot's own data is never disturbed) and
    vectorised numpy over the points.

    Args:
        camera: The camera.
        robot: The robot (a :class:`vampc.model.robot.RobotModel`).
        points: Point coordinates (k, 3) (or one point (3,)) in ``frame``, m.
        frame: Robot frame name or id, or ``"world"``.

    Raises:
        CameraError: If the points have the wrong shape, or the eye-in-hand mount frame is
            invalid.
        RobotModelError: If ``frame`` or the camera's mount frame is not a frame of the robot.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        robot: RobotModel,
        points: ArrayLike,
        frame: str | int,
    ) -> None:
        if not isinstance(camera, PinholeCamera):
            raise CameraError(
                f"PointFeatures: camera must be a PinholeCamera, got {type(camera)!r}"
            )
        self.camera = camera
        self.robot = robot
        self._points = _as_points(points, "points")
        self._points.setflags(write=False)
        self.frame = frame
        self.n = int(robot.n)
        self._model = robot.model
        if self._model.nq != self.n or self._model.nv != self.n:
            raise CameraError(
                f"PointFeatures: robot.model has nq = {self._model.nq}, nv = {self._model.nv} "
                f"but robot.n = {self.n}; only 1-DoF joints are supported"
            )
        self._data = self._model.createData()
        self._points_fid: int | None = (
            None if _is_world(frame) else self._resolve_frame(frame, "frame")
        )
        self._mount_fid: int | None = (
            self._resolve_frame(camera.mount_frame, "camera mount_frame")
            if camera.is_eye_in_hand
            else None
        )

    # -- properties --------------------------------------------------------------------------

    @property
    def points(self) -> FloatArray:
        """The point coordinates (k, 3) in ``frame``, m (read-only view)."""
        return self._points

    @property
    def n_points(self) -> int:
        """Number of points k."""
        return int(self._points.shape[0])

    @property
    def dim(self) -> int:
        """Feature dimension 2k."""
        return 2 * self.n_points

    @property
    def in_world(self) -> bool:
        """True when the points are fixed in the world."""
        return self._points_fid is None

    # -- public evaluation -------------------------------------------------------------------

    def features(self, q: ArrayLike) -> FloatArray:
        """The stacked pixels ``s = (u0, v0, u1, v1, ...)`` at ``q`` (Eq. 2), px, shape (2k,).

        Raises:
            CameraError: If ``q`` has the wrong shape or a point is at/behind the camera.
        """
        kin = self._evaluate(q, None, jacobian=False)
        pixels, _ = self.camera.project_camera(kin.points_camera)
        return pixels.reshape(-1)

    def depths(self, q: ArrayLike) -> FloatArray:
        """Depths ``Z`` of the points in the camera frame at ``q``, m, shape (k,).

        Unlike the other methods this does not raise for non-positive depths, so that callers can
        check visibility themselves.
        """
        kin = self._evaluate(q, None, jacobian=False)
        return kin.points_camera[:, 2].copy()

    def jacobian(self, q: ArrayLike) -> FloatArray:
        """The feature Jacobian ``J_s = ds/dq`` (Eq. 5-6), px/rad, shape (2k, n)."""
        return self.features_and_jacobian(q)[1]

    def features_and_jacobian(self, q: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(s (2k,), J_s (2k, n))`` in one kinematics pass (the MPC's hot path).

        Raises:
            CameraError: If ``q`` has the wrong shape or a point is at/behind the camera.
        """
        kin = self._evaluate(q, None, jacobian=True)
        pixels, dpi = self._projection(kin.points_camera)
        assert kin.jacobian_camera is not None
        # Eq. 5-6: J_s = dpi/dp_c · dp_c/dq (= L_s cT_e J, see the class docstring).
        jac = np.einsum("kab,kbn->kan", dpi, kin.jacobian_camera).reshape(self.dim, self.n)
        return pixels.reshape(-1), jac

    def drift(self, q: ArrayLike, dq: ArrayLike) -> FloatArray:
        """The drift ``P dq`` of ``s_ddot = J_s ddq + P dq`` (Eq. 8), px/s^2, shape (2k,)."""
        return self.features_jacobian_drift(q, dq)[2]

    def features_jacobian_drift(
        self, q: ArrayLike, dq: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(s (2k,), J_s (2k, n), P dq (2k,))`` in one kinematics pass (Eq. 2, 6, 8).

        Args:
            q: Joint configuration (n,).
            dq: Joint velocity (n,).

        Raises:
            CameraError: If ``q``/``dq`` have the wrong shape or a point is at/behind the camera.
        """
        kin = self._evaluate(q, dq, jacobian=True)
        assert kin.jacobian_camera is not None
        assert kin.velocity_camera is not None and kin.acceleration_camera is not None
        pixels, dpi = self._projection(kin.points_camera)
        jac = np.einsum("kab,kbn->kan", dpi, kin.jacobian_camera).reshape(self.dim, self.n)

        # Eq. 8 as the second derivative of Eq. 2: d2pi = dpi p_c_ddot + terms quadratic in p_c_dot.
        pc, vel = kin.points_camera, kin.velocity_camera
        z, z_dot = pc[:, 2], vel[:, 2]
        second = np.einsum("kab,kb->ka", dpi, kin.acceleration_camera)
        focal = np.array([self.camera.intrinsics.fx_px, self.camera.intrinsics.fy_px])
        second += (
            2.0
            * focal[None, :]
            * (z_dot / z**3)[:, None]
            * (pc[:, :2] * z_dot[:, None] - vel[:, :2] * z[:, None])
        )
        return pixels.reshape(-1), jac, second.reshape(-1)

    def desired(
        self, transform_frame_to_world: ArrayLike | None = None, *, q: ArrayLike | None = None
    ) -> FloatArray:
        """Pixels ``s*`` (2k,) of the points at a desired pose, px.

        Exactly one of the arguments:

        * ``transform_frame_to_world`` (4x4):
            - eye-to-hand camera, points on a robot frame: the desired pose of that frame; the
              points are projected by the fixed camera (the paper's case);
            - eye-in-hand camera, points in the world: the desired pose of the camera's
              **mount frame** (the camera follows it through ``transform_camera_to_frame``);
            - the other two combinations are rejected (a fixed camera looking at world points
              sees constant features; a camera and points both on the robot need a
              configuration): pass ``q`` instead.
        * ``q``: a desired joint configuration; returns ``features(q)`` (works in every case).

        Raises:
            CameraError: If both or neither arguments are given, the combination is not
                supported, the transform is not rigid, or a point is at/behind the camera.
        """
        if (transform_frame_to_world is None) == (q is None):
            raise CameraError(
                "PointFeatures.desired: give exactly one of transform_frame_to_world or q"
            )
        if q is not None:
            return self.features(q)
        assert transform_frame_to_world is not None
        transform = _as_transform(transform_frame_to_world, "transform_frame_to_world")
        rotation, position = transform[:3, :3], transform[:3, 3]
        if not self.camera.is_eye_in_hand:
            if self.in_world:
                raise CameraError(
                    "PointFeatures.desired: the points are fixed in the world and the camera is "
                    "fixed, so the features do not depend on any pose; nothing to servo"
                )
            points_world = self._points @ rotation.T + position
            pixels, _ = self.camera.project(points_world)
            return pixels.reshape(-1)
        if not self.in_world:
            raise CameraError(
                "PointFeatures.desired: eye-in-hand camera and points on the robot frame "
                f"{self.frame!r}: one frame pose does not fix both; pass q= instead"
            )
        t_fc = self.camera.transform_camera_to_frame
        assert t_fc is not None
        camera_to_world = transform @ t_fc
        r_wc, t_wc = camera_to_world[:3, :3], camera_to_world[:3, 3]
        pixels, _ = self.camera.project_camera((self._points - t_wc) @ r_wc)
        return pixels.reshape(-1)

    def __repr__(self) -> str:
        return (
            f"PointFeatures({self.n_points} points in {self.frame!r}, "
            f"{'eye-in-hand' if self.camera.is_eye_in_hand else 'eye-to-hand'})"
        )

    # -- internals ---------------------------------------------------------------------------

    def _resolve_frame(self, frame: str | int | None, what: str) -> int:
        """Frame id via ``robot.frame_id`` (which raises RobotModelError listing the frames)."""
        if frame is None:
            raise CameraError(f"PointFeatures: {what} is missing")
        return int(self.robot.frame_id(frame))

    def _joint_vector(self, value: ArrayLike, name: str) -> FloatArray:
        arr = np.asarray(value, dtype=float)
        if arr.shape != (self.n,):
            raise CameraError(f"PointFeatures: {name} must have shape ({self.n},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise CameraError(f"PointFeatures: {name} must be finite, got {arr}")
        return arr

    def _projection(self, points_camera: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Pixels (k, 2) and ``dpi/dp_c`` (k, 2, 3) (Eq. 2 and its derivative)."""
        pixels, z = self.camera.project_camera(points_camera)
        fx, fy = self.camera.intrinsics.fx_px, self.camera.intrinsics.fy_px
        dpi = np.zeros((points_camera.shape[0], 2, 3))
        dpi[:, 0, 0] = fx / z
        dpi[:, 0, 2] = -fx * points_camera[:, 0] / z**2
        dpi[:, 1, 1] = fy / z
        dpi[:, 1, 2] = -fy * points_camera[:, 1] / z**2
        return pixels, dpi

    def _frame_state(
        self, fid: int, dq: FloatArray | None, jacobian: bool
    ) -> tuple[FloatArray, FloatArray, FloatArray | None, FloatArray | None]:
        """``(R, t, J (6, n) | None, classical acceleration [a; alpha] (6,) | None)``."""
        oMf = self._data.oMf[fid]
        jac = None
        acc = None
        if jacobian:
            jac = pin.getFrameJacobian(self._model, self._data, fid, pin.LOCAL_WORLD_ALIGNED)
        if dq is not None:
            acc = pin.getFrameClassicalAcceleration(
                self._model, self._data, fid, pin.LOCAL_WORLD_ALIGNED
            ).vector.copy()
        return oMf.rotation.copy(), oMf.translation.copy(), jac, acc

    def _evaluate(self, q: ArrayLike, dq: ArrayLike | None, *, jacobian: bool) -> _Kinematics:
        """Camera-frame points and (optionally) their first/second derivatives, one FK pass."""
        qv = self._joint_vector(q, "q")
        dqv = None if dq is None else self._joint_vector(dq, "dq")
        jacobian = jacobian or dqv is not None  # the drift needs the frame velocities
        model, data = self._model, self._data
        if dqv is None:
            pin.forwardKinematics(model, data, qv)
        else:
            pin.forwardKinematics(model, data, qv, dqv, np.zeros(self.n))
        if jacobian:
            pin.computeJointJacobians(model, data)  # uses the kinematics just computed
        pin.updateFramePlacements(model, data)

        k, n = self.n_points, self.n
        # Points in the world: position, Jacobian (k, 3, n), velocity and classical acceleration.
        jac_p = vel_p = acc_p = None
        if self._points_fid is None:
            p_w = self._points.copy()
            if jacobian:
                jac_p = np.zeros((k, 3, n))
            if dqv is not None:
                vel_p = np.zeros((k, 3))
                acc_p = np.zeros((k, 3))
        else:
            r_f, t_f, jac_f, acc_f = self._frame_state(self._points_fid, dqv, jacobian)
            arm = self._points @ r_f.T  # (k, 3): points relative to the frame origin, world axes
            p_w = t_f + arm
            if jac_f is not None:
                # v_p = v_f + w_f x r = v_f - [r]x w_f
                jac_p = jac_f[None, :3, :] - _skew(arm) @ jac_f[3:, :]
            if dqv is not None and jac_f is not None and acc_f is not None:
                twist = jac_f @ dqv
                w_f = twist[3:]
                vel_p = twist[:3] + _cross(w_f, arm)
                acc_p = acc_f[:3] + _cross(acc_f[3:], arm) + _cross(w_f, _cross(w_f, arm))

        # Camera pose and world-aligned twist (zero for a fixed camera).
        if self._mount_fid is None:
            assert self.camera._T_wc is not None
            r_c = self.camera._T_wc[:3, :3]
            t_c = self.camera._T_wc[:3, 3]
            d = p_w - t_c
            p_c = d @ r_c
            jac_c = None if jac_p is None else np.einsum("ji,kjn->kin", r_c, jac_p)
            vel_c = acc_c = None
            if vel_p is not None and acc_p is not None:
                vel_c = vel_p @ r_c
                acc_c = acc_p @ r_c
            return _Kinematics(p_c, jac_c, vel_c, acc_c)

        assert self.camera._T_fc is not None
        r_m, t_m, jac_m, acc_m = self._frame_state(self._mount_fid, dqv, jacobian)
        arm_c = r_m @ self.camera._T_fc[:3, 3]
        r_c = r_m @ self.camera._T_fc[:3, :3]
        t_c = t_m + arm_c
        d = p_w - t_c
        p_c = d @ r_c
        jac_c = None
        if jac_p is not None and jac_m is not None:
            jac_wc = jac_m[3:, :]
            jac_vc = jac_m[:3, :] - _skew(arm_c[None, :])[0] @ jac_wc
            # d p_c / dq = R^T (J_p - J_vc + [d]x J_wc): the cT_e J factor of Eq. 5
            rel = jac_p - jac_vc[None] + _skew(d) @ jac_wc
            jac_c = np.einsum("ji,kjn->kin", r_c, rel)
        vel_c = acc_c = None
        if dqv is not None and vel_p is not None and acc_p is not None:
            assert jac_m is not None and acc_m is not None
            twist_m = jac_m @ dqv
            w_c = twist_m[3:]
            alpha_c = acc_m[3:]
            v_c = twist_m[:3] + _cross(w_c, arm_c)
            a_c = acc_m[:3] + _cross(alpha_c, arm_c) + _cross(w_c, _cross(w_c, arm_c))
            rel_v = vel_p - v_c
            e = rel_v - _cross(w_c, d)
            rel_a = acc_p - a_c - _cross(alpha_c, d) - _cross(w_c, rel_v) - _cross(w_c, e)
            vel_c = e @ r_c
            acc_c = rel_a @ r_c
        return _Kinematics(p_c, jac_c, vel_c, acc_c)


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _is_world(frame: Any) -> bool:
    return isinstance(frame, str) and frame == WORLD_FRAME


def _finite_float(value: Any, name: str) -> float:
    return finite_float(value, name, CameraError, reject_bool=True)


def _as_points(points: ArrayLike, name: str) -> FloatArray:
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


def _as_transform(value: ArrayLike, name: str) -> FloatArray:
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


def _check_depths(depths: FloatArray) -> None:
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


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """``a x b`` for broadcastable (..., 3) arrays (faster than ``numpy.cross`` on tiny arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _skew(vectors: FloatArray) -> FloatArray:
    """Skew-symmetric matrices ``[v]x`` (k, 3, 3) of vectors (k, 3): ``[v]x w = v x w``."""
    out = np.zeros((vectors.shape[0], 3, 3))
    out[:, 0, 1] = -vectors[:, 2]
    out[:, 0, 2] = vectors[:, 1]
    out[:, 1, 0] = vectors[:, 2]
    out[:, 1, 2] = -vectors[:, 0]
    out[:, 2, 0] = -vectors[:, 1]
    out[:, 2, 1] = vectors[:, 0]
    return out
