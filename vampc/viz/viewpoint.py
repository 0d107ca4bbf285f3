"""Where the replay sits in the viewer and where Meshcat's camera looks from.

The scenario's world is turned so that ``-gravity`` points up (Meshcat's z); :func:`fit_scene`
measures the scene (its size sets the size of the markers) and places the viewer camera so that
the robot, the paths and the feature points fit Meshcat's default camera. No meshcat here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

if TYPE_CHECKING:
    from vampc.scenario.load import Scenario
    from vampc.viz.frames import PointFrames, RobotFrames
    from vampc.viz.replay_data import ReplayData

__all__ = ["EZ", "Viewpoint", "fit_scene", "rotation_between"]

FloatArray = NDArray[np.float64]

#: The viewer's up direction (z).
EZ = np.array([0.0, 0.0, 1.0])

# The default viewer camera of Meshcat: vertical field of view 75 deg.
_VIEW_HALF_FOV_Y = math.radians(37.5)
_VIEW_ASPECT = 4.0 / 3.0
_VIEW_MARGIN = 1.25


@dataclass(frozen=True)
class Viewpoint:
    """The scene's size and placement in the viewer.

    Attributes:
        rotation_world_to_viewer: Rotation from the scenario's world to Meshcat's z-up frame.
        centre_world: Centre of the scene's bounding box, world, m, (3,).
        size_m: Diagonal of the scene's bounding box (at least 0.2 m), m; sets the size of the
            markers, arrows and planes.
        target_viewer: Point the viewer camera orbits around, viewer frame, m, (3,).
        eye_viewer: Viewer camera position, viewer frame, m, (3,).
    """

    rotation_world_to_viewer: FloatArray
    centre_world: FloatArray
    size_m: float
    target_viewer: FloatArray
    eye_viewer: FloatArray


def fit_scene(
    scenario: Scenario, sub: ReplayData, robot: RobotFrames, points: PointFrames
) -> Viewpoint:
    """Turn ``-gravity`` up and fit the robot, the paths and the feature points into the view."""
    gravity = scenario.robot.gravity_world
    up_world = -gravity / np.linalg.norm(gravity) if np.linalg.norm(gravity) > 0 else None
    rotation = np.eye(3) if up_world is None else rotation_between(up_world, EZ)
    key_points = np.vstack(
        [
            robot.extent_world,
            sub.position_world,
            points.desired_position_world,
            points.features_world.reshape(-1, 3),
        ]
    )
    lo, hi = key_points.min(axis=0), key_points.max(axis=0)
    target, eye = _fit_view(key_points @ rotation.T, _view_direction(scenario, sub.q[0], rotation))
    return Viewpoint(
        rotation_world_to_viewer=rotation,
        centre_world=0.5 * (lo + hi),
        size_m=max(float(np.linalg.norm(hi - lo)), 0.2),
        target_viewer=target,
        eye_viewer=eye,
    )


def _fit_view(points: FloatArray, direction: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Target and eye position (viewer frame) so that all ``points`` fit the default camera."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    target = 0.5 * (lo + hi)
    d = direction / np.linalg.norm(direction)
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(-d, up)
    if np.linalg.norm(right) < 1e-6:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, -d)
    rel = points - target
    x, y, z = rel @ right, rel @ up, rel @ d
    tan_y = math.tan(_VIEW_HALF_FOV_Y)
    tan_x = tan_y * _VIEW_ASPECT
    extent = float(np.max(np.linalg.norm(rel, axis=1)))
    # the key points are link origins: leave room for the link geometry around them
    dist = float(np.max(np.maximum(np.abs(x) / tan_x, np.abs(y) / tan_y) * _VIEW_MARGIN + z))
    dist = max(dist + 0.1 * extent, 0.3)
    return target, target + dist * d


def _view_direction(scenario: Scenario, q0: FloatArray, rotation: FloatArray) -> FloatArray:
    """Viewer direction (from target to eye, viewer frame).

    For a planar arm (all joint axes parallel) the view is along the common axis, from the side it
    points to (so that x runs to the right for the paper's arm), slightly raised; otherwise a
    three-quarter view from the front.
    """
    robot = scenario.robot
    data = robot.model.createData()
    jacobian = pin.computeJointJacobians(robot.model, data, np.asarray(q0, dtype=float))
    angular = np.asarray(jacobian[3:, :], dtype=float).T  # revolute axes in the world, (n, 3)
    axes = [a / np.linalg.norm(a) for a in angular if np.linalg.norm(a) > 0.5]
    planar = len(axes) >= 1 and all(abs(abs(a @ axes[0]) - 1.0) < 1e-6 for a in axes)
    if planar:
        # from the side the joint axes point to: positive joint motion turns counter-clockwise
        n_view = rotation @ axes[0]
        if abs(n_view[2]) > 0.9:  # the arm lies flat: look from above, slightly tilted
            return np.array([0.15, -0.35, 1.0])
        side = np.cross(np.array([0.0, 0.0, 1.0]), n_view)
        return n_view + 0.25 * np.array([0.0, 0.0, 1.0]) + 0.15 * side
    return np.array([1.0, -1.1, 0.8])


def rotation_between(a: FloatArray, b: FloatArray) -> FloatArray:
    """The smallest rotation taking direction a onto direction b."""
    quat = pin.Quaternion.FromTwoVectors(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    return np.asarray(quat.toRotationMatrix(), dtype=float)
