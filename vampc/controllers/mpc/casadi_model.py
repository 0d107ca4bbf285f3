"""CasADi expressions of the robot and the camera features, from the same URDF (Eq. 1-2, Eq. 29).

The IPOPT reference solver of the MPC (``vampc/controllers/mpc/ipopt.py``, docs/mpc.md) needs the
robot's dynamics and the feature model as symbolic CasADi expressions of ``q``, so that IPOPT gets
exact first and second derivatives. This module builds them with adam
(``adam.casadi.KinDynComputations``) from the URDF that :class:`vampc.model.robot.RobotModel`
reads, and mirrors RobotModel's conventions:

- fixed base: adam's floating-base quantities are evaluated at the identity base transform and
  zero base velocity, and the joint blocks of its ``(6 + n)`` matrices are kept;
- joint order: Pinocchio's (the URDF tree order), restricted to the active joints; joints that are
  not active are locked: the URDF is rewritten so that each locked joint becomes a fixed joint at
  its locked position (default 0, Pinocchio's neutral for revolute/prismatic joints), which is what
  ``pinocchio.buildReducedModel`` does;
- the dynamics ``M(q) ddq + C(q, dq) dq + G(q) + J^T f_ee = tau`` (Eq. 1) with the scenario's
  gravity vector (adam's ``gravity`` argument, a spatial acceleration ``[linear; angular]``);
- Jacobians are linear and world-aligned (Pinocchio ``LOCAL_WORLD_ALIGNED``); they are computed
  by CasADi's automatic differentiation of the frame positions (exact, and independent of adam's
  Jacobian routines);
- features stack pixels point by point, ``s = (u0, v0, u1, v1, ...)`` px, with the pinhole model
  of Eq. 2, ``u = fx X/Z + cx``, ``v = fy Y/Z + cy`` in the OpenCV camera frame.

Every expression is a :class:`casadi.Function` of ``q`` (and ``dq``) returning dense column
vectors / matrices; call it with numbers (returns ``casadi.DM``) or with CasADi symbols (returns
an expression for an NLP). CasADi and adam are imported lazily, inside the constructors, so that
``import vampc`` stays fast.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from vampc.errors import CameraError, ControllerError, RobotModelError

if TYPE_CHECKING:
    import casadi as cs

    from vampc.model.features import PointFeatures
    from vampc.model.robot import RobotModel

__all__ = [
    "WORLD_FRAME",
    "CasadiPointFeatures",
    "CasadiRobotModel",
    "check_same_inertias",
    "same_inertias",
]

FloatArray = npt.NDArray[np.float64]

#: Frame name read as "fixed in the world" (as in :mod:`vampc.model.camera`).
WORLD_FRAME = "world"
#: Pinocchio's name of the world frame (the root of every model).
_UNIVERSE = "universe"


def _casadi() -> Any:
    """Import CasADi lazily (it takes a noticeable time to import)."""
    import casadi

    return casadi


# --------------------------------------------------------------------------------------------
# URDF rewriting (locked joints)
# --------------------------------------------------------------------------------------------


def _rotation_about_axis(axis: FloatArray, angle_rad: float) -> FloatArray:
    """Rodrigues' rotation matrix about a unit axis."""
    x, y, z = axis
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _floats(text: str | None, default: Sequence[float]) -> FloatArray:
    if text is None:
        return np.array(default, dtype=np.float64)
    return np.array([float(v) for v in text.split()], dtype=np.float64)


def _lock_joints(root: ET.Element, locked_q: Mapping[str, float], source: Path) -> None:
    """Turn each joint of ``locked_q`` into a fixed joint at that position (in place).

    The new origin is ``origin * motion(q)``: a rotation by ``q`` about the joint axis (revolute,
    continuous) or a translation by ``q`` along it (prismatic), both in the joint frame, exactly
    as ``pinocchio.buildReducedModel`` folds a locked joint into its child's placement.
    """
    joints = {j.get("name"): j for j in root.iter("joint") if j.get("type") is not None}
    for name, value in locked_q.items():
        joint = joints.get(name)
        if joint is None:
            raise RobotModelError(f"locked joint {name!r} is not in the URDF", source=source)
        kind = joint.get("type")
        q = float(value)
        if kind == "fixed" or q == 0.0:
            joint.set("type", "fixed")
            continue
        if kind not in ("revolute", "continuous", "prismatic"):
            raise RobotModelError(
                f"cannot lock joint {name!r} of type {kind!r} at {q}: only revolute, continuous "
                "and prismatic joints are supported",
                source=source,
            )
        origin = joint.find("origin")
        xyz = _floats(None if origin is None else origin.get("xyz"), (0.0, 0.0, 0.0))
        rpy = _floats(None if origin is None else origin.get("rpy"), (0.0, 0.0, 0.0))
        axis_el = joint.find("axis")
        axis = _floats(None if axis_el is None else axis_el.get("xyz"), (1.0, 0.0, 0.0))
        axis = axis / np.linalg.norm(axis)
        rotation = pin.rpy.rpyToMatrix(rpy)  # URDF: R = Rz(yaw) Ry(pitch) Rx(roll)
        if kind == "prismatic":
            xyz = xyz + rotation @ (q * axis)
        else:
            rotation = rotation @ _rotation_about_axis(axis, q)
        if origin is None:
            origin = ET.SubElement(joint, "origin")
        origin.set("xyz", " ".join(repr(float(v)) for v in xyz))
        origin.set("rpy", " ".join(repr(float(v)) for v in pin.rpy.matrixToRpy(rotation)))
        joint.set("type", "fixed")


# --------------------------------------------------------------------------------------------
# Robot
# --------------------------------------------------------------------------------------------


class CasadiRobotModel:
    """CasADi functions of a fixed-base robot's kinematics and dynamics (Eq. 1, Eq. 29), via adam.

    Build it from the same URDF, joints and gravity as the :class:`~vampc.model.robot.RobotModel` it
    mirrors (:meth:`from_robot_model` does that). All functions take ``q`` (rad, or m for
    prismatic joints) and ``dq`` (rad/s) as ``(n, 1)`` CasADi arguments.

    Attributes:
        urdf_path: The URDF file.
        n: Number of active joints.
        joint_names: Active joint names, in joint-array order (Pinocchio's tree order).
        ee_frame: End-effector frame name.
        gravity_world: Gravity acceleration, world frame, m/s^2, shape (3,).
        locked_q: Positions of the locked joints, rad or m.
        mass_matrix: ``M(q)`` (n, n), kg m^2.
        nonlinear_effects: ``C(q, dq) dq + G(q)`` (n, 1), Nm.
        gravity_torque: ``G(q)`` (n, 1), Nm.
        ee_position: End-effector origin in the world, ``q -> (3, 1)`` m.
        ee_jacobian: Linear world-aligned end-effector Jacobian, ``q -> (3, n)``.

    Args:
        urdf_path: Path of the URDF file.
        ee_frame: Name of the end-effector frame (a link, or a joint name meaning its child link).
        gravity_world: Gravity acceleration in the world frame, m/s^2.
        active_joints: Joints to keep; the others are locked. ``None``: every movable joint.
        locked_q: Positions of locked joints, name -> value (rad or m); unlisted locked joints
            sit at 0 (Pinocchio's neutral configuration for 1-DoF joints).

    Raises:
        RobotModelError: If the URDF is missing or unparsable, a joint or frame is unknown, a
            remaining joint is not 1-DoF, or the gravity vector is malformed.
    """

    def __init__(
        self,
        urdf_path: str | Path,
        ee_frame: str,
        *,
        gravity_world: npt.ArrayLike = (0.0, 0.0, -9.81),
        active_joints: Sequence[str] | None = None,
        locked_q: Mapping[str, float] | None = None,
    ) -> None:
        cs_ = _casadi()
        path = Path(urdf_path)
        if not path.is_file():
            raise RobotModelError("URDF file not found", source=path)
        gravity = np.asarray(gravity_world, dtype=np.float64)
        if gravity.shape != (3,) or not np.all(np.isfinite(gravity)):
            raise RobotModelError(
                f"gravity_world must be 3 finite numbers, got {gravity_world!r}", source=path
            )
        try:
            full = pin.buildModelFromUrdf(str(path))
            tree = ET.parse(path)
        except Exception as e:  # Pinocchio raises ValueError / RuntimeError, ET ParseError
            raise RobotModelError(f"cannot parse URDF: {e}", source=path) from e

        all_joints = [str(name) for name in full.names[1:]]
        if active_joints is None:
            active = list(all_joints)
        else:
            wanted = [active_joints] if isinstance(active_joints, str) else list(active_joints)
            unknown = [name for name in wanted if name not in all_joints]
            if unknown:
                raise RobotModelError(
                    f"unknown joint(s) {unknown} in active_joints; joints: {', '.join(all_joints)}",
                    source=path,
                )
            active = [name for name in all_joints if name in set(wanted)]
        bad = [
            name
            for name in active
            if full.joints[full.getJointId(name)].nq != 1
            or full.joints[full.getJointId(name)].nv != 1
        ]
        if bad:
            raise RobotModelError(
                f"only 1-DoF revolute/prismatic joints are supported; unsupported: {bad}",
                source=path,
            )
        locked = {name: 0.0 for name in all_joints if name not in set(active)}
        for name, value in (locked_q or {}).items():
            if name not in locked:
                raise RobotModelError(
                    f"locked_q names {name!r}, which is not a locked joint; locked joints: "
                    f"{', '.join(locked) or '(none)'}",
                    source=path,
                )
            array = np.atleast_1d(np.asarray(value, dtype=np.float64))
            if array.shape != (1,):
                raise RobotModelError(
                    f"locked_q[{name!r}] must be one number, got {value!r}", source=path
                )
            locked[name] = float(array[0])
        root = tree.getroot()
        _lock_joints(root, locked, path)

        import urdf_parser_py.xml_reflection.core as urdf_reflection
        from adam.casadi import KinDynComputations

        # urdf_parser_py writes a line to stderr for every URDF attribute it does not know
        # (Panda's <dynamics K=...>, ...); Pinocchio has parsed the file already, so mute them.
        on_error = urdf_reflection.on_error
        urdf_reflection.on_error = lambda message: None
        try:
            kindyn = KinDynComputations(
                ET.tostring(root, encoding="unicode"),
                active,
                gravity=np.concatenate([gravity, np.zeros(3)]),  # spatial [linear; angular]
            )
        except Exception as e:  # adam / urdf_parser_py raise ValueError, KeyError, ...
            raise RobotModelError(f"adam cannot build the model: {e}", source=path) from e
        finally:
            urdf_reflection.on_error = on_error

        self.urdf_path = path
        self.n: int = len(active)
        self.joint_names: tuple[str, ...] = tuple(active)
        self.gravity_world: FloatArray = gravity.copy()
        self.locked_q: dict[str, float] = locked
        self._kindyn = kindyn
        self._urdf_root = root
        self._adam_names = set(kindyn.rbdalgos.model.links) | set(kindyn.rbdalgos.model.frames)
        self._joint_child: dict[str, str] = {}
        for joint in root.iter("joint"):
            child_element = joint.find("child")
            joint_name = joint.get("name")
            child_link = None if child_element is None else child_element.get("link")
            if joint.get("type") is not None and joint_name is not None and child_link is not None:
                self._joint_child[joint_name] = child_link
        self._transforms: dict[str, cs.Function] = {}

        n = self.n
        q = cs_.SX.sym("q", n)
        dq = cs_.SX.sym("dq", n)
        base = cs_.SX.eye(4)
        base_velocity = cs_.SX.zeros(6)
        try:
            mass = kindyn.mass_matrix_fun()(base, q)[6:, 6:]
            bias = kindyn.bias_force_fun()(base, q, base_velocity, dq)[6:]
            grav = kindyn.gravity_term_fun()(base, q)[6:]
        except Exception as e:
            raise RobotModelError(f"adam cannot build the dynamics: {e}", source=path) from e
        self.mass_matrix: cs.Function = cs_.Function("M", [q], [mass], ["q"], ["M"])
        self.nonlinear_effects: cs.Function = cs_.Function("h", [q, dq], [bias], ["q", "dq"], ["h"])
        self.gravity_torque: cs.Function = cs_.Function("G", [q], [grav], ["q"], ["G"])

        self.ee_frame: str = ee_frame
        self.ee_position: cs.Function = self.frame_position(ee_frame)
        self.ee_jacobian: cs.Function = self.frame_jacobian_linear(ee_frame)

    # ---------------------------------------------------------------- construction

    @classmethod
    def from_robot_model(
        cls, robot: RobotModel, *, locked_q: Mapping[str, float] | None = None
    ) -> CasadiRobotModel:
        """Mirror a :class:`~vampc.model.robot.RobotModel`: same URDF, joints, gravity and ee frame.

        Args:
            robot: The Pinocchio robot model (built from a URDF file).
            locked_q: Positions of its locked joints (rad or m), if they are not at 0. Defaults
                to ``robot.locked_q`` when RobotModel provides it.

        Returns:
            The CasADi model.

        Raises:
            RobotModelError: If ``robot`` was not built from a URDF file, or as the constructor.
        """
        if robot.urdf_path is None:
            raise RobotModelError(
                "CasadiRobotModel needs the URDF file of the RobotModel (urdf_path is None)"
            )
        if locked_q is None:
            locked_q = getattr(robot, "locked_q", None)
        return cls(
            robot.urdf_path,
            robot.ee_frame,
            gravity_world=robot.gravity_world,
            active_joints=list(robot.joint_names),
            locked_q=locked_q,
        )

    def __repr__(self) -> str:
        return (
            f"CasadiRobotModel(n={self.n}, ee_frame={self.ee_frame!r}, "
            f"urdf={str(self.urdf_path)!r})"
        )

    # ---------------------------------------------------------------- frames

    def _adam_frame(self, frame: str) -> str | None:
        """adam's name of a Pinocchio frame name; None for the world (universe) frame."""
        if frame == _UNIVERSE:
            return None
        if frame in self._adam_names:
            return frame
        child = self._joint_child.get(frame)  # a joint frame is its child link's frame
        if child is not None and child in self._adam_names:
            return child
        known = sorted(self._adam_names | set(self._joint_child))
        raise RobotModelError(
            f"unknown frame {frame!r}; available frames: {', '.join(known)}", source=self.urdf_path
        )

    def frame_transform(self, frame: str) -> cs.Function:
        """Homogeneous transform frame -> world, ``q -> (4, 4)`` (rotation and position, m).

        Args:
            frame: A link name, a joint name (its child link) or ``"universe"``.

        Returns:
            The function (cached per frame).

        Raises:
            RobotModelError: If the frame is unknown (the message lists the frames).
        """
        cached = self._transforms.get(frame)
        if cached is not None:
            return cached
        cs_ = _casadi()
        name = self._adam_frame(frame)
        q = cs_.SX.sym("q", self.n)
        if name is None:
            transform = cs_.SX.eye(4)
        else:
            try:
                transform = self._kindyn.forward_kinematics_fun(name)(cs_.SX.eye(4), q)
            except Exception as e:
                raise RobotModelError(
                    f"adam cannot build the kinematics of frame {frame!r}: {e}",
                    source=self.urdf_path,
                ) from e
        function = cs_.Function(f"T_{frame}", [q], [transform], ["q"], ["T"])
        self._transforms[frame] = function
        return function

    def frame_position(self, frame: str) -> cs.Function:
        """Frame origin in the world, ``q -> (3, 1)`` m."""
        cs_ = _casadi()
        q = cs_.SX.sym("q", self.n)
        transform = self.frame_transform(frame)(q)
        return cs_.Function(f"p_{frame}", [q], [transform[:3, 3]], ["q"], ["p"])

    def frame_rotation(self, frame: str) -> cs.Function:
        """Rotation frame -> world (columns: the frame's axes in the world), ``q -> (3, 3)``."""
        cs_ = _casadi()
        q = cs_.SX.sym("q", self.n)
        transform = self.frame_transform(frame)(q)
        return cs_.Function(f"R_{frame}", [q], [transform[:3, :3]], ["q"], ["R"])

    def frame_jacobian_linear(self, frame: str) -> cs.Function:
        """Linear world-aligned Jacobian of a frame origin, ``q -> (3, n)`` (m/s per rad/s)."""
        return self.point_jacobian(frame, (0.0, 0.0, 0.0))

    def frame_jacobian(self, frame: str) -> cs.Function:
        """Frame Jacobian ``[J_v; J_w]``, ``LOCAL_WORLD_ALIGNED``, ``q -> (6, n)``.

        ``J_w`` column ``j`` is ``vee(dR/dq_j R^T)``, the angular velocity in world axes.
        """
        cs_ = _casadi()
        q = cs_.SX.sym("q", self.n)
        transform = self.frame_transform(frame)(q)
        position, rotation = transform[:3, 3], transform[:3, :3]
        columns = []
        for j in range(self.n):
            omega_hat = cs_.jacobian(rotation, q[j]).reshape((3, 3)) @ rotation.T
            columns.append(cs_.vertcat(omega_hat[2, 1], omega_hat[0, 2], omega_hat[1, 0]))
        angular = cs_.horzcat(*columns)
        linear = cs_.jacobian(position, q)
        return cs_.Function(f"J_{frame}", [q], [cs_.vertcat(linear, angular)], ["q"], ["J"])

    def point_position(self, frame: str, offset_frame: npt.ArrayLike) -> cs.Function:
        """World position ``p + R o`` of a point fixed in a frame, ``q -> (3, 1)`` m.

        Args:
            frame: Frame name.
            offset_frame: The point in frame coordinates, m, shape (3,).
        """
        cs_ = _casadi()
        offset = _offset(offset_frame)
        q = cs_.SX.sym("q", self.n)
        transform = self.frame_transform(frame)(q)
        point = transform[:3, 3] + transform[:3, :3] @ cs_.DM(offset)
        return cs_.Function(f"point_{frame}", [q], [point], ["q"], ["p"])

    def point_jacobian(self, frame: str, offset_frame: npt.ArrayLike) -> cs.Function:
        """Linear world-aligned Jacobian of a point fixed in a frame, ``q -> (3, n)``."""
        cs_ = _casadi()
        q = cs_.SX.sym("q", self.n)
        point = self.point_position(frame, offset_frame)(q)
        return cs_.Function(f"point_jacobian_{frame}", [q], [cs_.jacobian(point, q)], ["q"], ["J"])


def _offset(offset_frame: npt.ArrayLike) -> FloatArray:
    offset = np.asarray(offset_frame, dtype=np.float64)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise RobotModelError(f"offset_frame must be 3 finite numbers, got {offset_frame!r}")
    return offset


# --------------------------------------------------------------------------------------------
# Camera features
# --------------------------------------------------------------------------------------------


def _transform(value: npt.ArrayLike, name: str) -> FloatArray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (4, 4) or not np.all(np.isfinite(array)):
        raise CameraError(f"{name} must be a finite 4x4 homogeneous transform")
    return array


class CasadiPointFeatures:
    """CasADi pixel features of k points seen by a pinhole camera (Eq. 2), ``q -> s``.

    Mirrors :class:`vampc.model.features.PointFeatures`: the points are fixed in a robot frame (the
    paper's case, seen by a fixed camera) or in the world (``frame="world"``, for an eye-in-hand
    camera); the camera is fixed (``transform_camera_to_world``) or carried by a robot frame
    (``mount_frame`` + ``transform_camera_to_frame``). With the camera pose ``(R, t)`` in the
    world, a point ``p_w`` has the camera coordinates ``p_c = R^T (p_w - t) = (X, Y, Z)`` and the
    pixels ``(fx X/Z + cx, fy Y/Z + cy)``.

    Attributes:
        robot: The CasADi robot model.
        n_points: Number of points k.
        dim: Feature dimension 2k.
        features: ``q -> s`` (2k, 1), px.
        depths: ``q -> Z`` (k, 1), m.
        jacobian: ``q -> J_s = ds/dq`` (2k, n), px/rad (Eq. 5-6, by automatic differentiation).

    Args:
        robot: The CasADi robot model.
        fx_px: Focal length along the image x axis, px.
        fy_px: Focal length along the image y axis, px.
        cx_px: Principal point, image x, px.
        cy_px: Principal point, image y, px.
        points: Point coordinates (k, 3) (or one point (3,)) in ``frame``, m.
        frame: Robot frame name, or ``"world"``.
        transform_camera_to_world: 4x4 pose of a fixed camera (eye-to-hand).
        mount_frame: Robot frame carrying an eye-in-hand camera.
        transform_camera_to_frame: 4x4 pose of the eye-in-hand camera in ``mount_frame``
            (default identity).
        min_depth_m: If given, the pixels use ``max(Z, min_depth_m)`` for the depth (the MPC's
            clamped evaluation of predicted states, docs/mpc.md "Depth rows"); ``depths``
            stays the true ``Z``.

    Raises:
        CameraError: On bad shapes, non-positive focal lengths, or both/neither camera poses.
        RobotModelError: If a frame is unknown.
    """

    def __init__(
        self,
        robot: CasadiRobotModel,
        *,
        fx_px: float,
        fy_px: float,
        cx_px: float,
        cy_px: float,
        points: npt.ArrayLike,
        frame: str,
        transform_camera_to_world: npt.ArrayLike | None = None,
        mount_frame: str | None = None,
        transform_camera_to_frame: npt.ArrayLike | None = None,
        min_depth_m: float | None = None,
    ) -> None:
        cs_ = _casadi()
        if (transform_camera_to_world is None) == (mount_frame is None):
            raise CameraError(
                "CasadiPointFeatures: give exactly one of transform_camera_to_world "
                "(eye-to-hand) or mount_frame (eye-in-hand)"
            )
        if not (fx_px > 0.0 and fy_px > 0.0):
            raise CameraError(f"focal lengths must be > 0 px, got fx={fx_px}, fy={fy_px}")
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0 or not np.all(np.isfinite(pts)):
            raise CameraError(f"points must be a finite (k, 3) array, got shape {pts.shape}")
        self.robot = robot
        self.n_points: int = int(pts.shape[0])
        self.dim: int = 2 * self.n_points
        self.frame = frame

        q = cs_.SX.sym("q", robot.n)
        if frame == WORLD_FRAME:
            points_world = [cs_.DM(p) for p in pts]
        else:
            transform = robot.frame_transform(frame)(q)
            points_world = [transform[:3, 3] + transform[:3, :3] @ cs_.DM(p) for p in pts]
        if transform_camera_to_world is not None:
            pose = _transform(transform_camera_to_world, "transform_camera_to_world")
            rotation, position = cs_.DM(pose[:3, :3]), cs_.DM(pose[:3, 3])
        else:
            pose_fc = (
                np.eye(4)
                if transform_camera_to_frame is None
                else _transform(transform_camera_to_frame, "transform_camera_to_frame")
            )
            mount = robot.frame_transform(str(mount_frame))(q)
            rotation = mount[:3, :3] @ cs_.DM(pose_fc[:3, :3])
            position = mount[:3, 3] + mount[:3, :3] @ cs_.DM(pose_fc[:3, 3])
        pixels, depths = [], []
        for point_world in points_world:
            x, y, z = cs_.vertsplit(rotation.T @ (point_world - position))  # p_c = R^T (p_w - t)
            depths.append(z)
            if min_depth_m is not None:
                z = cs_.fmax(z, float(min_depth_m))
            pixels += [fx_px * x / z + cx_px, fy_px * y / z + cy_px]  # Eq. 2
        s = cs_.vertcat(*pixels)
        self.features: cs.Function = cs_.Function("s", [q], [s], ["q"], ["s"])
        self.depths: cs.Function = cs_.Function("Z", [q], [cs_.vertcat(*depths)], ["q"], ["Z"])
        self.jacobian: cs.Function = cs_.Function("J_s", [q], [cs_.jacobian(s, q)], ["q"], ["J_s"])

    @classmethod
    def from_point_features(
        cls, features: PointFeatures, robot: CasadiRobotModel, min_depth_m: float | None = None
    ) -> CasadiPointFeatures:
        """Mirror a :class:`vampc.model.features.PointFeatures` (same camera, points and frame).

        Args:
            features: The Pinocchio-based feature model.
            robot: The CasADi model of ``features.robot``.
            min_depth_m: The clamped depth of the pixels, m, or None (see the class).

        Returns:
            The CasADi feature model.
        """
        camera = features.camera
        model = features.robot.model

        def name(frame: str | int) -> str:
            if isinstance(frame, str):
                return frame
            return str(model.frames[int(frame)].name)

        intrinsics = camera.intrinsics
        eye_in_hand = camera.is_eye_in_hand
        return cls(
            robot,
            fx_px=intrinsics.fx_px,
            fy_px=intrinsics.fy_px,
            cx_px=intrinsics.cx_px,
            cy_px=intrinsics.cy_px,
            points=features.points,
            frame=WORLD_FRAME if features.in_world else name(features.frame),
            transform_camera_to_world=None if eye_in_hand else camera.transform_camera_to_world(),
            mount_frame=name(camera.mount_frame) if eye_in_hand else None,  # type: ignore[arg-type]
            transform_camera_to_frame=camera.transform_camera_to_frame if eye_in_hand else None,
            min_depth_m=min_depth_m,
        )


def same_inertias(robot: RobotModel, robot_cs: CasadiRobotModel) -> bool:
    """Whether the CasADi model (rebuilt from the URDF) has the robot's M(q) and G(q).

    A robot whose link inertias were scaled in Pinocchio (the scenario's
    ``controller_model.robot.link_mass_scale`` / ``link_inertia_scale``) differs from its URDF;
    a CasADi model of it would use the URDF's inertias, not the controller's model. Checked at
    one joint configuration inside the limits (37 % of the way from the lower ones).
    """
    limits = robot.limits
    lower = np.where(np.isfinite(limits.position_lower_rad), limits.position_lower_rad, -1.0)
    upper = np.where(np.isfinite(limits.position_upper_rad), limits.position_upper_rad, 1.0)
    q = lower + 0.37 * (upper - lower)
    mass = robot.mass_matrix(q)
    gravity = robot.gravity_torque(q)
    mass_cs = np.asarray(robot_cs.mass_matrix(q), dtype=np.float64)
    gravity_cs = np.asarray(robot_cs.gravity_torque(q), dtype=np.float64).reshape(-1)
    scale = 1.0 + float(np.abs(mass).max()) + float(np.abs(gravity).max())
    return bool(
        np.allclose(mass_cs, mass, rtol=1e-6, atol=1e-9 * scale)
        and np.allclose(gravity_cs, gravity, rtol=1e-6, atol=1e-9 * scale)
    )


def check_same_inertias(robot: RobotModel, robot_cs: CasadiRobotModel, user: str) -> None:
    """Refuse a CasADi model whose inertias are not the robot's (:func:`same_inertias`).

    Args:
        robot: The controller's robot model.
        robot_cs: Its CasADi model, rebuilt from the URDF.
        user: Who rebuilds it, for the message (e.g. ``"solver 'ipopt'"``).

    Raises:
        ControllerError: If M(q) or G(q) differ.
    """
    if not same_inertias(robot, robot_cs):
        raise ControllerError(
            f"{user} rebuilds the robot from its URDF, whose inertias differ from the "
            "controller's model (scaled link masses or inertias, controller_model.robot): use "
            "the default (proxsuite, pinocchio linearisation), or give the scaled robot as "
            "controller_model.robot.urdf"
        )
