"""Camera set-ups shared by the camera and feature tests (the paper's camera, random points)."""

from __future__ import annotations

import numpy as np

from vampc.model.camera import CameraIntrinsics, PinholeCamera

# The paper's camera (Section 5, docs/paper_notes.md): 10 mm x 100 px/mm, 1280 x 720, principal
# point (0, 0).
PAPER_INTRINSICS = CameraIntrinsics.from_focal_length_mm(10.0, 100.0, 1280, 720, 0.0, 0.0)


def transform(rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = position
    return out


def paper_camera(**kwargs) -> PinholeCamera:
    """Camera at (0, 0, -2) m looking along +z: identity rotation maps world x -> u, y -> v."""
    return PinholeCamera(
        PAPER_INTRINSICS,
        transform_camera_to_world=transform(np.eye(3), np.array([0.0, 0.0, -2.0])),
        **kwargs,
    )


def points_in_front(
    camera_to_world: np.ndarray, rng: np.random.Generator, k: int = 4
) -> np.ndarray:
    """k world points 0.4-1.0 m in front of a camera pose, within its field of view."""
    points_camera = np.column_stack(
        [rng.uniform(-0.15, 0.15, k), rng.uniform(-0.15, 0.15, k), rng.uniform(0.4, 1.0, k)]
    )
    return points_camera @ camera_to_world[:3, :3].T + camera_to_world[:3, 3]
