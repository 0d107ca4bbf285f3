"""The replay's per-frame kinematics: where the robot's visuals, the camera and the points are.

Pure numbers (no meshcat): :func:`robot_frames` places the URDF visuals at each replayed row,
:func:`point_frames` the camera, the feature points (true, and the desired and reference features
back-projected through the camera) and the desired end-effector path. :mod:`vampc.viz.scene`
draws them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from vampc.model.camera import CameraIntrinsics
    from vampc.scenario.load import Scenario
    from vampc.viz.replay_data import ReplayData
    from vampc.viz.robot_visual import RobotVisual

__all__ = ["PointFrames", "RobotFrames", "camera_depths", "point_frames", "robot_frames"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RobotFrames:
    """The robot's visuals per frame.

    Attributes:
        geometry_position_world: Visual positions, world, m, (F, G, 3).
        geometry_rotation_world: Visual orientations, world, (F, G, 3, 3).
        extent_world: Joint origins and visual bounding-box corners of all frames, world, m,
            (P, 3).
    """

    geometry_position_world: FloatArray
    geometry_rotation_world: FloatArray
    extent_world: FloatArray


def robot_frames(visual: RobotVisual, q: FloatArray) -> RobotFrames:
    """Place the visuals at each row of ``q`` (rad, (F, n))."""
    n_frames, n_geoms = q.shape[0], len(visual.visual_model.geometryObjects)
    position = np.empty((n_frames, n_geoms, 3))
    rotation = np.empty((n_frames, n_geoms, 3, 3))
    extent = []
    for i in range(n_frames):
        visual.update(q[i])
        for g in range(n_geoms):
            placement = visual.visual_data.oMg[g]
            position[i, g] = placement.translation
            rotation[i, g] = placement.rotation
        extent.append(visual.extent_points())
    return RobotFrames(position, rotation, np.vstack(extent))


@dataclass(frozen=True)
class PointFrames:
    """The camera, the feature points and the desired path per frame.

    Attributes:
        transform_camera_to_world: Camera poses, (F, 4, 4).
        features_world: True feature points, world, m, (F, k, 3).
        desired_features_world: ``s_d`` back-projected at the true depths, world, m, (F, k, 3)
            (0 where a point lies behind the camera).
        reference_features_world: ``s_r`` back-projected likewise, world, m, (F, k, 3).
        desired_position_world: Desired end-effector position, world, m, (F, 3).
    """

    transform_camera_to_world: FloatArray
    features_world: FloatArray
    desired_features_world: FloatArray
    reference_features_world: FloatArray
    desired_position_world: FloatArray


def point_frames(scenario: Scenario, sub: ReplayData) -> PointFrames:
    """The camera, the feature points (true, desired, reference) and the desired path per row."""
    robot, camera, features = scenario.robot, scenario.camera, scenario.point_features
    n_frames, k = sub.n_rows, features.n_points
    points_local = np.asarray(features.points, dtype=float)
    transforms = np.empty((n_frames, 4, 4))
    true_world = np.empty((n_frames, k, 3))
    desired_world = np.empty((n_frames, k, 3))
    reference_world = np.empty((n_frames, k, 3))
    for i in range(n_frames):
        q = sub.q[i]
        if features.in_world:
            true_world[i] = points_local
        else:
            r_f, p_f = robot.frame_placement(q, features.frame)
            true_world[i] = points_local @ np.asarray(r_f).T + np.asarray(p_f)
        transforms[i] = camera.transform_camera_to_world(q, robot)
        depths = camera_depths(true_world[i], transforms[i])
        depths = np.where(depths > 1e-6, depths, np.nan)
        desired_world[i] = _back_project(
            sub.desired_features_px[i], depths, transforms[i], camera.intrinsics
        )
        reference_world[i] = _back_project(
            sub.reference_features_px[i], depths, transforms[i], camera.intrinsics
        )
    desired_path = np.array([scenario.path_reference.position(float(ti)) for ti in sub.t_s])
    return PointFrames(
        transform_camera_to_world=transforms,
        features_world=true_world,
        desired_features_world=np.nan_to_num(desired_world, nan=0.0),
        reference_features_world=np.nan_to_num(reference_world, nan=0.0),
        desired_position_world=desired_path,
    )


def camera_depths(points_world: FloatArray, transform_camera_to_world: FloatArray) -> FloatArray:
    """Depths (camera z) of world points (k, 3), m, (k,)."""
    optical_axis_world = transform_camera_to_world[:3, :3][:, 2]
    return (points_world - transform_camera_to_world[:3, 3]) @ optical_axis_world


def _back_project(
    pixels: FloatArray,
    depths: FloatArray,
    transform_camera_to_world: FloatArray,
    intr: CameraIntrinsics,
) -> FloatArray:
    """World points seen at ``pixels`` (2k,) at camera depths ``depths`` (k,), (k, 3)."""
    uv = np.asarray(pixels, dtype=float).reshape(-1, 2)
    z = np.asarray(depths, dtype=float)
    points_camera = np.column_stack(
        [(uv[:, 0] - intr.cx_px) / intr.fx_px * z, (uv[:, 1] - intr.cy_px) / intr.fy_px * z, z]
    )
    rotation = transform_camera_to_world[:3, :3]
    return points_camera @ rotation.T + transform_camera_to_world[:3, 3]
