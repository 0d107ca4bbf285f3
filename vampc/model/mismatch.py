"""Model mismatch: the controller's own robot, camera and environment models, made from the truth's.

The plant, the sensors and the metrics use the true models; a scenario's ``controller_model:``
section (docs/scenarios.md, "Model mismatch") gives the controller models that differ from them.
Each function here returns a new model and never modifies its argument:

- :func:`scaled_link_inertias`: every link's mass and rotational inertia (about its centre of
  mass) scaled, the centres of mass kept: M(q) (Eq. 1) scales by the common factor when the two
  are equal, and G(q) scales by the mass factor.
- :func:`offset_camera`: focal lengths scaled and the principal point moved (Eq. 2), the camera
  pose moved and turned (about the camera's own axes).
- :func:`offset_environment`: every plane (Eq. 10) shifted along its normal, its normal turned,
  its stiffness scaled.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from vampc.model.camera import CameraIntrinsics, PinholeCamera
from vampc.model.contact import ContactPlane, Environment
from vampc.model.robot import JointLimits, RobotModel

__all__ = ["offset_camera", "offset_environment", "scaled_link_inertias"]

FloatArray = NDArray[np.float64]


def scaled_link_inertias(
    robot: RobotModel,
    mass_scale: float,
    inertia_scale: float,
    *,
    limits: JointLimits | None = None,
) -> RobotModel:
    """A copy of ``robot`` whose every body has its mass and rotational inertia scaled.

    Pinocchio's body inertia ``(m, c, I_c)`` (mass, centre of mass, rotational inertia about the
    centre of mass) becomes ``(mass_scale m, c, inertia_scale I_c)`` for every joint's body (the
    links locked onto it included, as they are merged into it). Rotor inertias (``armature``)
    are kept. With ``mass_scale == inertia_scale == s`` every spatial inertia, hence M(q) and
    the Coriolis terms, scale by ``s``; G(q) scales by ``mass_scale``.

    Args:
        robot: The model to copy (not modified).
        mass_scale: Factor on every mass (> 0; checked by the scenario schema).
        inertia_scale: Factor on every rotational inertia about the centre of mass (> 0).
        limits: The copy's joint limits; default ``robot.limits``.

    Returns:
        The new model (its own Pinocchio model and workspace; same URDF path, end effector,
        locked joints).
    """
    model = pin.Model(robot.model)
    for i in range(1, model.njoints):
        body = model.inertias[i]
        model.inertias[i] = pin.Inertia(
            float(body.mass) * mass_scale,
            np.array(body.lever),
            np.array(body.inertia) * inertia_scale,
        )
    return RobotModel(
        model,
        robot.ee_frame,
        limits=robot.limits if limits is None else limits,
        urdf_path=robot.urdf_path,
        package_dirs=robot.package_dirs,
        locked_q=robot.locked_q,
    )


def offset_camera(
    camera: PinholeCamera,
    *,
    focal_length_scale: float = 1.0,
    principal_point_offset_px: Sequence[float] = (0.0, 0.0),
    position_offset_m: Sequence[float] = (0.0, 0.0, 0.0),
    rpy_offset_rad: Sequence[float] = (0.0, 0.0, 0.0),
) -> PinholeCamera:
    """A camera like ``camera`` with intrinsics and pose errors (Eq. 2).

    ``fx, fy`` are multiplied by ``focal_length_scale``, ``(du, dv)`` is added to ``(cx, cy)``.
    The pose ``(R, t)`` (of the camera in the world for a fixed camera, in its mount frame for
    an eye-in-hand one) becomes ``(R Rz(yaw) Ry(pitch) Rx(roll), t + position_offset_m)``: the
    rotation offset turns the camera about its own axes (x right, y down, z optical).

    Args:
        camera: The true camera (not modified).
        focal_length_scale: Factor on fx and fy (> 0).
        principal_point_offset_px: (du, dv), px.
        position_offset_m: Offset of the optical centre, m (world, or mount frame).
        rpy_offset_rad: Roll, pitch, yaw of the rotation offset, rad.

    Returns:
        The new camera (same resolution, frame rate and mount frame).

    Raises:
        CameraError: If a resulting intrinsic is invalid.
    """
    intr = camera.intrinsics
    du, dv = (float(x) for x in principal_point_offset_px)
    intrinsics = CameraIntrinsics(
        intr.fx_px * focal_length_scale,
        intr.fy_px * focal_length_scale,
        intr.cx_px + du,
        intr.cy_px + dv,
        intr.width_px,
        intr.height_px,
    )
    rotation_offset = pin.rpy.rpyToMatrix(*(float(x) for x in rpy_offset_rad))
    shift = np.asarray(position_offset_m, dtype=np.float64)

    def moved(transform: FloatArray) -> FloatArray:
        out = np.array(transform, dtype=np.float64)
        out[:3, :3] = out[:3, :3] @ rotation_offset
        out[:3, 3] += shift
        return out

    if camera.mount_frame is None:
        return PinholeCamera(
            intrinsics,
            frame_rate_Hz=camera.frame_rate_Hz,
            transform_camera_to_world=moved(camera.transform_camera_to_world()),
        )
    mount = camera.transform_camera_to_frame
    return PinholeCamera(
        intrinsics,
        frame_rate_Hz=camera.frame_rate_Hz,
        mount_frame=camera.mount_frame,
        transform_camera_to_frame=moved(np.eye(4) if mount is None else mount),
    )


def offset_environment(
    environment: Environment,
    *,
    plane_offset_m: float = 0.0,
    plane_normal_tilt_rad: Sequence[float] = (0.0, 0.0, 0.0),
    stiffness_scale: float = 1.0,
) -> Environment:
    """An environment like ``environment`` with every plane moved, turned and stiffened (Eq. 10).

    Each plane's point ``p`` becomes ``p + plane_offset_m n`` (``n`` its unit normal, pointing
    into free space: a positive offset moves the modelled surface toward the tool), its normal
    becomes ``exp(plane_normal_tilt_rad) n`` (a rotation vector in the world frame, about the
    moved point), its stiffness ``stiffness_scale K_S``; its damping is kept.

    Args:
        environment: The true environment (not modified).
        plane_offset_m: Shift along each plane's normal, m.
        plane_normal_tilt_rad: Rotation vector applied to every normal, world frame, rad.
        stiffness_scale: Factor on every stiffness (> 0).

    Returns:
        The new environment (the same number of planes, in the same order).
    """
    rotation = pin.exp3(np.asarray(plane_normal_tilt_rad, dtype=np.float64))
    planes = []
    for plane in environment.planes:
        normal = plane.normal_world
        planes.append(
            ContactPlane(
                plane.point_world + plane_offset_m * normal,
                rotation @ normal,
                plane.stiffness_N_per_m * stiffness_scale,
                plane.damping_Ns_per_m,
            )
        )
    return Environment(tuple(planes))
