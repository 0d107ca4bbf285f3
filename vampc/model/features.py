"""Image point features, their Jacobian and drift (paper Section 2.2, Eq. 5-8), batched over states.

:class:`PointFeatures` is the one feature model of vampc. Its core, :meth:`PointFeatures.evaluate`,
maps the kinematics of the robot frames involved (the frame carrying the points, the camera's mount
frame) at ``S`` robot states to the pixels ``s``, the feature Jacobian ``J_s = ds/dq`` (Eq. 5-6)
and the drift ``P dq`` of ``s_ddot = J_s ddq + P dq`` (Eq. 8), vectorised over the states and the
points. The callers:

* the simulator (true features of the plant, :mod:`vampc.sim.sensors`) and the controllers
  (:mod:`vampc.controllers`) call the single-state methods (:meth:`~PointFeatures.features`,
  :meth:`~PointFeatures.jacobian`, :meth:`~PointFeatures.features_jacobian_drift`, ...), which run
  one Pinocchio forward-kinematics pass on a private workspace and then :meth:`evaluate` with
  ``S = 1``;
* the MPC predictor (:mod:`vampc.controllers.mpc.prediction`) calls :meth:`evaluate` directly
  for all predicted states at once, with the frame placements and Jacobians its own Pinocchio
  pass already computed;
* the simulator's log evaluates the noise-free features of every logged state at once.

The CasADi model (:mod:`vampc.controllers.mpc.casadi_model`) is an independent symbolic
implementation of the same equations, the reference for the IPOPT solver and for the tests.

Conventions: see :mod:`vampc.model.camera` (OpenCV camera axes, stacked pixels
``s = (u0, v0, u1, v1, ...)`` in px, world-aligned twists ``[v; w]``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from vampc.errors import CameraError
from vampc.model.camera import PinholeCamera, as_points, as_transform, check_depths

if TYPE_CHECKING:
    from vampc.model.robot import RobotModel

__all__ = ["WORLD_FRAME", "FeatureValues", "FrameStates", "PointFeatures"]

#: Frame name that :class:`PointFeatures` reads as "points fixed in the world".
WORLD_FRAME = "world"

FloatArray = NDArray[np.float64]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class FrameStates(NamedTuple):
    """Kinematics of one robot frame at ``S`` robot states (``LOCAL_WORLD_ALIGNED``).

    Attributes:
        rotation: Frame-to-world rotations ``R``, shape (S, 3, 3).
        position: Frame origins in the world, m, shape (S, 3).
        jacobian: Frame Jacobians ``[J_v; J_w]``, shape (S, 6, n), or None (features only).
        twist: Frame velocities ``[v; w]`` (m/s, rad/s), shape (S, 6), or None (no drift).
        acceleration: Classical accelerations ``[a; alpha]`` at ``ddq = 0`` (m/s^2, rad/s^2),
            shape (S, 6), or None (no drift).
    """

    rotation: FloatArray
    position: FloatArray
    jacobian: FloatArray | None = None
    twist: FloatArray | None = None
    acceleration: FloatArray | None = None


class FeatureValues(NamedTuple):
    """The feature model at ``S`` robot states.

    Attributes:
        pixels_px: ``s``, px, shape (S, 2k) (Eq. 2).
        jacobian_px_per_rad: ``J_s = ds/dq``, px/rad, shape (S, 2k, n) (Eq. 5-6), or None.
        drift_px_s2: ``P dq`` of ``s_ddot = J_s ddq + P dq``, px/s^2, shape (S, 2k) (Eq. 8),
            or None.
        depths_m: The true (unclamped) depths ``Z`` of the points, m, shape (S, k); only with
            ``min_depth_m`` (:meth:`PointFeatures.evaluate`), else None.
        depth_jacobian_m_per_rad: ``dZ/dq``, m/rad, shape (S, k, n); only with ``min_depth_m``
            and ``jacobian``, else None.
        depth_clamped: True if a depth was below ``min_depth_m`` and clamped to it.
    """

    pixels_px: FloatArray
    jacobian_px_per_rad: FloatArray | None
    drift_px_s2: FloatArray | None
    depths_m: FloatArray | None = None
    depth_jacobian_m_per_rad: FloatArray | None = None
    depth_clamped: bool = False


#: Points in the camera frame and their time derivatives (the ``cT_e J`` part of Eq. 5):
#: ``p_c`` (S, k, 3), ``d p_c / dq`` (S, k, 3, n), ``p_c_dot`` (S, k, 3) and ``p_c_ddot`` at
#: ``ddq = 0`` (S, k, 3); None where not computed. A plain tuple: built on the MPC's hot path.
_CameraPoints = tuple[FloatArray, FloatArray | None, FloatArray | None, FloatArray | None]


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
        s_dot   = dpi/dp_c p_c_dot,   dpi/dp_c = f/Z [[1, 0, -x], [0, 1, -y]],  x, y = X/Z, Y/Z

    so ``J_s = dpi/dp_c R^T (J_p - J_vc + [p_w - t]x J_wc)``. The pixel interaction matrix of
    Eq. 4 is ``L_s = dpi/dp_c [-I, [p_c]x]`` (:func:`vampc.model.camera.interaction_matrix_pixel`),
    hence this is Eq. 5-6, ``J_s = L_s cT_e J``:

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

    Not thread-safe: the single-state methods share one private ``pinocchio.Data`` of
    ``robot.model`` (the robot's own workspace is never touched). :meth:`evaluate` uses no
    workspace.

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
        self._points = as_points(points, "points")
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
        self._zeros = np.zeros(self.n)
        self._points_fid: int | None = None if _is_world(frame) else self._resolve_frame(frame)
        mount_frame = camera.mount_frame
        self._mount_fid: int | None = (
            None if mount_frame is None else self._resolve_frame(mount_frame)
        )
        # One point at the frame origin (the paper's tool tip): no lever arm to rotate.
        self._single_origin_point = self._points.shape[0] == 1 and not np.any(self._points)
        intr = camera.intrinsics
        self._focal = np.array([intr.fx_px, intr.fy_px])
        self._focal_col = self._focal[:, None]
        self._centre = np.array([intr.cx_px, intr.cy_px])
        # Fixed camera: R_wc, R_wc^T, t_wc. Eye-in-hand: T_fc (camera in its mount frame).
        self._r_c: FloatArray | None = None
        self._r_c_t: FloatArray | None = None
        self._t_c: FloatArray | None = None
        self._t_fc: FloatArray | None = None
        if self._mount_fid is None:
            t_wc = camera.transform_camera_to_world()
            self._r_c = np.array(t_wc[:3, :3])
            self._r_c_t = np.ascontiguousarray(self._r_c.T)
            self._t_c = np.array(t_wc[:3, 3])
        else:
            self._t_fc = camera.transform_camera_to_frame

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

    @property
    def points_frame_id(self) -> int | None:
        """Pinocchio id of the frame carrying the points, or None (world points)."""
        return self._points_fid

    @property
    def mount_frame_id(self) -> int | None:
        """Pinocchio id of the camera's mount frame, or None (fixed camera)."""
        return self._mount_fid

    @property
    def uses_points_rotation(self) -> bool:
        """True if :meth:`evaluate` reads the rotation of the points' frame.

        False for one point at the frame's origin (only its position and linear Jacobian
        matter) and for world points: a caller may then leave ``FrameStates.rotation`` unset.
        """
        return self._points_fid is not None and not self._single_origin_point

    # -- the batched model (Eq. 2, 5-8) --------------------------------------------------------

    def evaluate(
        self,
        points_frame: FrameStates | None,
        mount_frame: FrameStates | None = None,
        *,
        jacobian: bool = True,
        drift: bool = False,
        min_depth_m: float | None = None,
    ) -> FeatureValues:
        """The features (and derivatives) at S robot states given by their frame kinematics.

        No argument checks (this is the MPC's hot path): the arrays must have the shapes of
        :class:`FrameStates`, with the Jacobians when ``jacobian`` and the twists and
        accelerations when ``drift``.

        With ``min_depth_m`` (the MPC's predicted states, docs/mpc.md "Depth rows"), a depth
        below it does not raise: Eq. 2 and its derivatives are evaluated with ``Z`` replaced by
        ``min_depth_m`` at that point (finite pixels and Jacobian, ``depth_clamped`` set), and
        the true depths and ``dZ/dq`` are returned too. Depths above ``min_depth_m`` are
        evaluated exactly as without it (bit for bit).

        Args:
            points_frame: Kinematics of the frame carrying the points (:attr:`points_frame_id`);
                None for world points.
            mount_frame: Kinematics of the camera's mount frame (:attr:`mount_frame_id`); None
                for a fixed camera.
            jacobian: Also compute ``J_s`` (Eq. 5-6).
            drift: Also compute the drift ``P dq`` (Eq. 8); implies ``jacobian``.
            min_depth_m: Clamp depths below this value (> 0), m, instead of raising; and
                return the depths and their Jacobian. None: raise for depth <= 0.

        Returns:
            The features, new arrays.

        Raises:
            CameraError: If a depth is not finite, or (without ``min_depth_m``) a point is at
                or behind the camera (depth <= 0; the error's ``depths_m`` holds all depths,
                flattened state by state, shape (S k,)).
        """
        jacobian = jacobian or drift
        cam = self._camera_points(points_frame, mount_frame, jacobian, drift)
        return self._project(cam, min_depth_m)

    # -- single-state evaluation ---------------------------------------------------------------

    def features(self, q: ArrayLike) -> FloatArray:
        """The stacked pixels ``s = (u0, v0, u1, v1, ...)`` at ``q`` (Eq. 2), px, shape (2k,).

        Raises:
            CameraError: If ``q`` has the wrong shape or a point is at/behind the camera.
        """
        frames = self._frame_states(self._joint_vector(q, "q"), None, jacobian=False)
        return self._project(self._camera_points(*frames, False, False)).pixels_px[0]

    def depths(self, q: ArrayLike) -> FloatArray:
        """Depths ``Z`` of the points in the camera frame at ``q``, m, shape (k,).

        Unlike the other methods this does not raise for non-positive depths, so that callers can
        check visibility themselves.
        """
        frames = self._frame_states(self._joint_vector(q, "q"), None, jacobian=False)
        return self._camera_points(*frames, False, False)[0][0, :, 2].copy()

    def jacobian(self, q: ArrayLike) -> FloatArray:
        """The feature Jacobian ``J_s = ds/dq`` (Eq. 5-6), px/rad, shape (2k, n)."""
        return self.features_and_jacobian(q)[1]

    def features_and_jacobian(self, q: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(s (2k,), J_s (2k, n))`` in one kinematics pass (Eq. 2, 5-6).

        Raises:
            CameraError: If ``q`` has the wrong shape or a point is at/behind the camera.
        """
        frames = self._frame_states(self._joint_vector(q, "q"), None, jacobian=True)
        values = self._project(self._camera_points(*frames, True, False))
        assert values.jacobian_px_per_rad is not None
        return values.pixels_px[0], values.jacobian_px_per_rad[0]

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
        qv, dqv = self._joint_vector(q, "q"), self._joint_vector(dq, "dq")
        frames = self._frame_states(qv, dqv, jacobian=True)
        values = self._project(self._camera_points(*frames, True, True))
        assert values.jacobian_px_per_rad is not None and values.drift_px_s2 is not None
        return values.pixels_px[0], values.jacobian_px_per_rad[0], values.drift_px_s2[0]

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
        transform = as_transform(transform_frame_to_world, "transform_frame_to_world")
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

    def _resolve_frame(self, frame: str | int) -> int:
        """Frame id via ``robot.frame_id`` (which raises RobotModelError listing the frames)."""
        return int(self.robot.frame_id(frame))

    def _joint_vector(self, value: ArrayLike, name: str) -> FloatArray:
        arr = np.asarray(value, dtype=float)
        if arr.shape != (self.n,):
            raise CameraError(f"PointFeatures: {name} must have shape ({self.n},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise CameraError(f"PointFeatures: {name} must be finite, got {arr}")
        return arr

    def _frame_states(
        self, q: FloatArray, dq: FloatArray | None, *, jacobian: bool
    ) -> tuple[FrameStates | None, FrameStates | None]:
        """Kinematics (S = 1) of the points' frame and the camera mount: one Pinocchio pass."""
        model, data = self._model, self._data
        jacobian = jacobian or dq is not None  # the drift needs the frame velocities
        if dq is None:
            pin.forwardKinematics(model, data, q)
        else:
            pin.forwardKinematics(model, data, q, dq, self._zeros)
        if jacobian:
            pin.computeJointJacobians(model, data)  # uses the kinematics just computed
        pin.updateFramePlacements(model, data)
        return (
            self._one_frame_state(self._points_fid, dq, jacobian),
            self._one_frame_state(self._mount_fid, dq, jacobian),
        )

    def _one_frame_state(
        self, fid: int | None, dq: FloatArray | None, jacobian: bool
    ) -> FrameStates | None:
        """:class:`FrameStates` (S = 1) of frame ``fid`` from the kinematics in the workspace."""
        if fid is None:
            return None
        model, data = self._model, self._data
        placement = data.oMf[fid]
        jac = twist = acc = None
        if jacobian:
            jac = pin.getFrameJacobian(model, data, fid, _LWA)
        if dq is not None and jac is not None:
            twist = (jac @ dq)[None]
            acc = pin.getFrameClassicalAcceleration(model, data, fid, _LWA).vector[None]
        return FrameStates(
            placement.rotation[None],
            placement.translation[None],
            None if jac is None else jac[None],
            twist,
            acc,
        )

    def _points_world(
        self, frame: FrameStates | None, jacobian: bool, drift: bool
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None, FloatArray | None]:
        """World points (S, k, 3) (or (k, 3) for world points), their Jacobians (S, k, 3, n),
        velocities and classical accelerations (S, k, 3); None stands for zero."""
        if frame is None:
            return self._points, None, None, None
        rotation, position, jac_f, twist, acc_f = frame
        jac_p = vel_p = acc_p = None
        if self._single_origin_point:
            p_w = position[:, None, :]
            if jacobian:
                assert jac_f is not None
                jac_p = jac_f[:, None, :3, :]
            if drift:
                assert twist is not None and acc_f is not None
                vel_p = twist[:, None, :3]
                acc_p = acc_f[:, None, :3]
            return p_w, jac_p, vel_p, acc_p
        arm = np.matmul(self._points, np.swapaxes(rotation, 1, 2))  # (S, k, 3): R o_k
        p_w = position[:, None, :] + arm
        if jacobian:
            assert jac_f is not None
            # v_p = v_F + w_F x r = v_F - r x w_F
            jac_p = jac_f[:, None, :3, :] - _cross_columns(arm, jac_f[:, None, 3:, :])
        if drift:
            assert twist is not None and acc_f is not None
            w_f = twist[:, None, 3:]
            vel_p = twist[:, None, :3] + _cross(w_f, arm)
            acc_p = (
                acc_f[:, None, :3] + _cross(acc_f[:, None, 3:], arm) + _cross(w_f, _cross(w_f, arm))
            )
        return p_w, jac_p, vel_p, acc_p

    def _camera_points(
        self,
        points_frame: FrameStates | None,
        mount_frame: FrameStates | None,
        jacobian: bool,
        drift: bool,
    ) -> _CameraPoints:
        """The points in the camera frame and their derivatives (the ``cT_e J`` of Eq. 5)."""
        p_w, jac_p, vel_p, acc_p = self._points_world(points_frame, jacobian, drift)
        if self._mount_fid is None:
            return self._fixed_camera_points(p_w, jac_p, vel_p, acc_p, points_frame)
        assert mount_frame is not None and self._t_fc is not None
        rotation_m, position_m, jac_m, twist_m, acc_m = mount_frame
        n_states = rotation_m.shape[0]
        arm_c = rotation_m @ self._t_fc[:3, 3]  # (S, 3)
        r_c = rotation_m @ self._t_fc[:3, :3]  # (S, 3, 3)
        t_c = position_m + arm_c
        rel_w = p_w - t_c[:, None, :]  # (S, k, 3): p_w - t
        p_c = np.matmul(rel_w, r_c)
        jac_c = vel_c = acc_c = None
        if jacobian:
            assert jac_m is not None
            jac_wc = jac_m[:, None, 3:, :]  # (S, 1, 3, n)
            jac_vc = jac_m[:, None, :3, :] - _cross_columns(arm_c[:, None, :], jac_wc)
            # d p_c / dq = R^T (J_p - J_vc + [p_w - t]x J_wc): the cT_e J factor of Eq. 5
            moving = -jac_vc if jac_p is None else jac_p - jac_vc
            rel = moving + _cross_columns(rel_w, jac_wc)
            jac_c = np.matmul(np.swapaxes(r_c, 1, 2)[:, None], rel)
        if drift:
            assert twist_m is not None and acc_m is not None
            w_c = twist_m[:, 3:]
            alpha_c = acc_m[:, 3:]
            v_c = twist_m[:, :3] + _cross(w_c, arm_c)
            a_c = acc_m[:, :3] + _cross(alpha_c, arm_c) + _cross(w_c, _cross(w_c, arm_c))
            w_c, alpha_c = w_c[:, None, :], alpha_c[:, None, :]
            rel_v = (np.zeros((n_states, 1, 3)) if vel_p is None else vel_p) - v_c[:, None, :]
            e = rel_v - _cross(w_c, rel_w)
            rel_a = (
                (np.zeros((n_states, 1, 3)) if acc_p is None else acc_p)
                - a_c[:, None, :]
                - _cross(alpha_c, rel_w)
                - _cross(w_c, rel_v)
                - _cross(w_c, e)
            )
            vel_c = np.matmul(e, r_c)
            acc_c = np.matmul(rel_a, r_c)
        return p_c, jac_c, vel_c, acc_c

    def _fixed_camera_points(
        self,
        p_w: FloatArray,
        jac_p: FloatArray | None,
        vel_p: FloatArray | None,
        acc_p: FloatArray | None,
        points_frame: FrameStates | None,
    ) -> _CameraPoints:
        """:meth:`_camera_points` for a fixed camera (eye-to-hand): ``p_c = R^T (p_w - t)``."""
        assert self._r_c is not None and self._r_c_t is not None and self._t_c is not None
        p_c = (p_w - self._t_c) @ self._r_c
        if points_frame is None:
            # World points and a fixed camera: constant features, zero derivatives.
            p_c = p_c[None]
            k, n = self.n_points, self.n
            zeros = np.zeros((1, k, 3))
            return p_c, np.zeros((1, k, 3, n)), zeros, zeros
        jac_c = None if jac_p is None else np.matmul(self._r_c_t, jac_p)  # (S, k, 3, n)
        vel_c = None if vel_p is None else vel_p @ self._r_c
        acc_c = None if acc_p is None else acc_p @ self._r_c
        return p_c, jac_c, vel_c, acc_c

    def _project(self, cam: _CameraPoints, min_depth_m: float | None = None) -> FeatureValues:
        """Eq. 2 and its first and second derivatives applied to the camera-frame points.

        With ``min_depth_m``: depths below it are replaced by it (see :meth:`evaluate`).
        """
        p_c, jac_c, vel, acc = cam
        n_states, k, _ = p_c.shape
        p_xy, z = p_c[..., :2], p_c[..., 2:3]  # (S, k, 2), (S, k, 1)
        depths = depth_jac = None
        clamped = False
        if min_depth_m is None:
            if not z.min() > 0.0:  # also for a NaN depth
                check_depths(z.reshape(-1))  # raises, naming the depths
        else:
            depths = z[..., 0].copy()
            if jac_c is not None:
                depth_jac = jac_c[..., 2, :].copy()  # dZ/dq (S, k, n)
            if not z.min() > min_depth_m:  # also for a NaN depth
                if not np.all(np.isfinite(z)):
                    check_depths(z.reshape(-1))  # raises, naming the depths
                z = np.maximum(z, min_depth_m)  # docs/mpc.md, "Depth rows"
                clamped = True
        # Eq. 2: normalised coordinates x = X/Z, y = Y/Z; u = fx x + cx, v = fy y + cy.
        inv_z = 1.0 / z  # (S, k, 1)
        xy = p_xy * inv_z  # (S, k, 2)
        pixels = self._focal * xy + self._centre
        jac = drift = None
        if jac_c is not None:
            # Eq. 5-6: J_s = dpi/dp_c dp_c/dq, dpi/dp_c v = f/Z (v_xy - xy v_z).
            jac = jac_c[..., :2, :] - xy[..., None] * jac_c[..., 2:3, :]
            jac *= self._focal_col * inv_z[..., None]
            jac = jac.reshape(n_states, 2 * k, self.n)
            if vel is not None and acc is not None:
                # Eq. 8 as the second derivative of Eq. 2: dpi/dp_c p_c_ddot + terms quadratic
                # in p_c_dot.
                z_dot = vel[..., 2:3]
                second = (acc[..., :2] - xy * acc[..., 2:3]) * (self._focal * inv_z)
                second += 2.0 * self._focal * (z_dot / z**3) * (p_xy * z_dot - vel[..., :2] * z)
                drift = second.reshape(n_states, 2 * k)
        return FeatureValues(
            pixels.reshape(n_states, 2 * k), jac, drift, depths, depth_jac, clamped
        )


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _is_world(frame: Any) -> bool:
    return isinstance(frame, str) and frame == WORLD_FRAME


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """``a x b`` for broadcastable (..., 3) arrays (faster than ``numpy.cross`` on tiny arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _cross_columns(a: FloatArray, b: FloatArray) -> FloatArray:
    """``a x b_j`` for each column j: a (..., 3), b (..., 3, n) -> (..., 3, n) (broadcasting).

    The batched form of ``pin.skew(a) @ b`` for many vectors ``a`` at once (``pin.skew`` takes
    one 3-vector). Row i is ``a_{i+1} b_{i+2} - a_{i+2} b_{i+1}`` (indices mod 3), the same
    products as the component formula, in two broadcast products (fewer NumPy calls).
    """
    # Components i+1 and i+2 (mod 3) as slices of the vectors extended by their first two
    # components: two small copies instead of four fancy-indexed ones.
    a_ext = np.concatenate((a, a[..., :2]), axis=-1)[..., None]
    b_ext = np.concatenate((b, b[..., :2, :]), axis=-2)
    p = a_ext[..., 1:4, :] * b_ext[..., 2:5, :]
    p -= a_ext[..., 2:5, :] * b_ext[..., 1:4, :]
    return p
