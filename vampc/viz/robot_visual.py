"""The robot's URDF visuals, posed by the scenario's (reduced) joint positions.

:class:`RobotVisual` loads the full URDF with its visual geometry (Pinocchio) and places every
visual for a configuration of the scenario's active joints (the locked joints sit at the
scenario's ``locked_q_rad``). The replay scene (:mod:`vampc.viz.scene`) records these placements
as animation tracks; :class:`vampc.viz.server.LiveRobot` streams them to a live viewer.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from vampc.viz.errors import ViewerError

if TYPE_CHECKING:
    from vampc.scenario.load import Scenario

__all__ = ["RobotVisual"]

FloatArray = NDArray[np.float64]


class RobotVisual:
    """The robot's full URDF model with its visual geometry, driven by the reduced joints.

    Args:
        scenario: The scenario whose robot (URDF, package folders, active and locked joints) is
            drawn.

    Attributes:
        model: The full Pinocchio model of the URDF.
        data: Its data (joint placements after :meth:`update`).
        visual_model: The visual geometry model.
        visual_data: Its data (``oMg``: visual placements in the world after :meth:`update`).

    Raises:
        ViewerError: If the robot was not built from a URDF or its visual geometry cannot be
            loaded.
    """

    def __init__(self, scenario: Scenario) -> None:
        robot = scenario.robot
        if robot.urdf_path is None:
            raise ViewerError("the scenario's robot was not built from a URDF: nothing to draw")
        urdf = Path(robot.urdf_path)
        package_dirs = [*robot.package_dirs, str(urdf.parent), *(str(p) for p in urdf.parents)]
        try:
            self.model, self.visual_model = pin.buildModelsFromUrdf(
                str(urdf), package_dirs, geometry_types=pin.GeometryType.VISUAL
            )
        except Exception as e:  # Pinocchio raises ValueError / RuntimeError
            raise ViewerError(f"cannot load the visual geometry of {urdf}: {e}") from e
        self.data = self.model.createData()
        self.visual_data = pin.GeometryData(self.visual_model)
        self._corners = [_local_box_corners(g) for g in self.visual_model.geometryObjects]
        self._q_ref = pin.neutral(self.model)
        for name, value in dict(scenario.config.robot.locked_q_rad).items():
            if self.model.existJointName(name):
                joint = self.model.joints[self.model.getJointId(name)]
                self._q_ref[joint.idx_q : joint.idx_q + joint.nq] = value
        self._idx_q = []
        for name in robot.joint_names:
            if not self.model.existJointName(name):  # pragma: no cover - same URDF as the robot
                raise ViewerError(f"joint {name!r} is not in the visual model of {urdf}")
            self._idx_q.append(self.model.joints[self.model.getJointId(name)].idx_q)

    @property
    def moving(self) -> list[bool]:
        """Per visual: True if it moves with a joint (False: attached to the world)."""
        return [g.parentJoint != 0 for g in self.visual_model.geometryObjects]

    def full_q(self, q: FloatArray) -> FloatArray:
        """The full model's configuration for the active joints at ``q`` (rad, (n,))."""
        out = self._q_ref.copy()
        out[self._idx_q] = q
        return out

    def update(self, q: FloatArray) -> None:
        """Place the joints and the visuals for the active joints at ``q`` (rad, (n,))."""
        pin.forwardKinematics(self.model, self.data, self.full_q(q))
        pin.updateGeometryPlacements(self.model, self.data, self.visual_model, self.visual_data)

    def extent_points(self) -> FloatArray:
        """Joint origins and the corners of each visual's bounding box, world, m, (p, 3)."""
        points = [np.array([m.translation for m in self.data.oMi])]
        for g, corners in enumerate(self._corners):
            if corners is not None:
                placement = self.visual_data.oMg[g]
                points.append(corners @ placement.rotation.T + placement.translation)
        return np.vstack(points)


def _local_box_corners(obj: Any) -> FloatArray | None:
    """The 8 corners of a visual's local bounding box (scaled), or None if it has none."""
    try:
        geometry = obj.geometry
        geometry.computeLocalAABB()
        lo = np.asarray(geometry.aabb_local.min_, dtype=float)
        hi = np.asarray(geometry.aabb_local.max_, dtype=float)
    except Exception:  # a geometry without a bounding box: the joint origins still count
        return None
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return None
    scale = np.asarray(obj.meshScale, dtype=float)
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    return corners * scale
