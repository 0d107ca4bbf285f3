"""The paper's two-link case (docs/paper_notes.md), shared by the controller tests.

Camera at (0, 0, -2) m with identity rotation, f = 1000 px, c = (0, 0), 1280 x 720; one
feature point at the ``tool`` frame; the wall x = 1.5 m (k = 1e4 N/m, mu = 0.57); and the
Section 5 controller context (20 N m, 5 rad/s^2, +-pi rad, 10 rad/s, 1000 Hz / 50 Hz).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vampc.controllers.base import ControllerContext
from vampc.model.camera import CameraIntrinsics, PinholeCamera
from vampc.model.contact import ContactPlane, Environment
from vampc.model.features import PointFeatures
from vampc.model.references import DesiredPath, ForceCommand, PathPhase
from vampc.model.robot import RobotModel

Q_START = np.array([np.pi / 3, -np.pi / 3])
#: Elbow-down configuration with the tool at P1 = (1.5, 0.4) m, on the wall x = 1.5 m, rad
#: (docs/paper_notes.md, "Section 5 geometry"); :func:`paper_camera` sees it at (750, 200) px.
Q_P1 = np.array([0.7293, -1.0687])
Q_P1.setflags(write=False)  # shared by several test modules: copy before modifying
DIRECTION = np.array([1.0, 0.0, 0.0])
#: Desired end-effector pose at P1 = (1.5, 0.4) m, on the wall.
P1_POSE = np.array([[1, 0, 0, 1.5], [0, 1, 0, 0.4], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def paper_camera() -> PinholeCamera:
    """The camera of docs/paper_notes.md: at (0, 0, -2) m, identity rotation, f = 1000 px, c = 0.

    1280 x 720 px.
    """
    pose = np.eye(4)
    pose[:3, 3] = (0.0, 0.0, -2.0)
    return PinholeCamera(
        CameraIntrinsics(1000.0, 1000.0, 0.0, 0.0, 1280, 720), transform_camera_to_world=pose
    )


def paper_features(robot: RobotModel) -> PointFeatures:
    """One feature point at the origin of the ``tool`` frame, seen by :func:`paper_camera`."""
    return PointFeatures(paper_camera(), robot, np.zeros((1, 3)), "tool")


def paper_wall() -> Environment:
    """The wall x = 1.5 m facing -x, k = 1e4 N/m, mu = 0.57."""
    return Environment((ContactPlane((1.5, 0.0, 0.0), (-1.0, 0.0, 0.0), 1e4, 0.57),))


def paper_context(
    robot: RobotModel, features: PointFeatures | None = None, **overrides: Any
) -> ControllerContext:
    """The Section 5 controller context; any :class:`ControllerContext` field can be overridden.

    Without a ``desired_features_at`` override the desired features are those of
    :data:`P1_POSE`, constant in time.
    """
    features = paper_features(robot) if features is None else features
    n, m = robot.n, features.dim
    if "desired_features_at" not in overrides:
        target = features.desired(P1_POSE)
        overrides["desired_features_at"] = lambda t: target
    values: dict[str, Any] = dict(
        robot=robot,
        features=features,
        environment=paper_wall(),
        path=DesiredPath([PathPhase("approach", "hold", 0.0, 5.0, (1.5, 0.4, 0.0))]),
        force_command=ForceCommand(DIRECTION, [(2.0, 4.0, 10.0)]),
        torque_limit_Nm=np.full(n, 20.0),
        acceleration_limit_rad_s2=np.full(n, 5.0),
        position_lower_rad=np.full(n, -np.pi),
        position_upper_rad=np.full(n, np.pi),
        velocity_limit_rad_s=np.full(n, 10.0),
        image_lower_px=np.zeros(m),
        image_upper_px=np.tile([1280.0, 720.0], m // 2),
        plant_rate_Hz=1000.0,
        camera_rate_Hz=50.0,
    )
    values.update(overrides)
    return ControllerContext(**values)


def near_wall(robot: RobotModel, offset_x_m: float, speed_x_m_s: float):
    """(q, dq) with the tip ``offset_x_m`` from P1 along x, moving along x at ``speed_x_m_s``."""
    q = Q_P1.copy()
    for _ in range(20):  # Newton on the tip position
        err = np.array([1.5 + offset_x_m, 0.4]) - robot.ee_position(q)[:2]
        q = q + np.linalg.solve(robot.ee_jacobian(q)[:2], err)
    dq = np.linalg.solve(robot.ee_jacobian(q)[:2], np.array([speed_x_m_s, 0.0]))
    return q, dq
