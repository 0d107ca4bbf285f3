"""The UR5 cases shared by the MPC tests: eye-to-hand (a tilted 640 x 480 camera, 4 points on
the tool) and eye-in-hand (a camera on ``tool0``, 3 world points)."""

from __future__ import annotations

import numpy as np

from vampc.model.camera import CameraIntrinsics, PinholeCamera
from vampc.model.features import PointFeatures
from vampc.model.robot import RobotModel


def ur5_eye_to_hand_features(robot: RobotModel) -> PointFeatures:
    """Four points 5 cm around ``tool0``, seen by a fixed camera at (0.45, -0.6, 0.9) m."""
    pose = np.eye(4)
    pose[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, -0.6, 0.8], [0.0, -0.8, -0.6]])
    pose[:3, 3] = (0.45, -0.6, 0.9)
    camera = PinholeCamera(
        CameraIntrinsics(600.0, 600.0, 320.0, 240.0, 640, 480), transform_camera_to_world=pose
    )
    points = [[0.05, 0.05, 0.0], [-0.05, 0.05, 0.0], [-0.05, -0.05, 0.0], [0.05, -0.05, 0.0]]
    return PointFeatures(camera, robot, points, "tool0")


def ur5_eye_in_hand_features(robot: RobotModel) -> PointFeatures:
    """Three world points 20 cm below the base, seen by a camera 3 cm / 2 cm off ``tool0``."""
    mount = np.eye(4)
    mount[:3, 3] = (0.0, 0.03, 0.02)
    camera = PinholeCamera(
        CameraIntrinsics(600.0, 600.0, 320.0, 240.0, 640, 480),
        mount_frame="tool0",
        transform_camera_to_frame=mount,
    )
    points = [[0.5, 0.1, -0.2], [0.45, 0.15, -0.2], [0.55, 0.05, -0.2]]
    return PointFeatures(camera, robot, points, "world")
