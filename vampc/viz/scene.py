"""The replay scene: a run drawn into any ``meshcat.Visualizer`` with its animation tracks.

:func:`build_replay` draws into a live server's visualizer (:mod:`vampc.viz.server`) or an
offline one (:mod:`vampc.viz.offline`), from the per-frame kinematics of :mod:`vampc.viz.frames`
and the placement of :mod:`vampc.viz.viewpoint`; one function draws each element. The scene
(node paths under ``/meshcat/vampc``):

- ``robot``: the robot's URDF visuals (:class:`~vampc.viz.robot_visual.RobotVisual`, loaded into
  Meshcat by :class:`pinocchio.visualize.MeshcatVisualizer`; example-robot-data meshes resolve
  through the robot's ``package_dirs``). Locked joints sit at the scenario's ``locked_q_rad``.
- ``camera``: the vision camera as a frustum of lines (apex at the optical centre, rectangle at
  the image corners at the initial feature depth) and a small box; for an eye-in-hand camera the
  frustum moves with its mount frame.
- ``planes/plane_<i>``: each contact plane as a thin translucent box whose front face is the
  plane, centred where the end effector works.
- ``features/point_<j>`` (red): the true 3-D feature points.
- ``desired_features/point_<j>`` (green) and ``reference_features/point_<j>`` (orange): the
  desired features ``s_d`` and the controller's reference ``s_r``, back-projected through the
  camera to 3-D at the true depth of each feature point (where the point would have to be for the
  camera to see it at those pixels).
- ``path/desired`` (green line) and ``path/desired_position`` (green cube): the desired
  end-effector path and the desired position at the current time; ``path/actual`` (blue line): the
  end-effector path that was flown.
- ``force/measured`` (magenta arrow): the contact force the tool exerts on the environment, from
  the tool into the surface (seen through the translucent plane), its length proportional to the
  force; ``force/command`` (translucent green arrow): the commanded force ``F_d`` along the
  command direction, same scale.

The scenario's world is turned so that ``-gravity`` points up in the viewer (the paper's planar
arm, gravity along -y, is drawn upright). The 1 kHz log is subsampled to ``fps`` frames per second
(default :data:`~vampc.viz.replay_data.DEFAULT_FPS`) and played through Meshcat's animation player
(``Open Controls`` > ``Animations``: play / pause / reset, a time slider in s and a speed factor).
"""

from __future__ import annotations

import contextlib
import io
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

with warnings.catch_warnings():  # meshcat's server module imports a deprecated zmq name
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat
    import meshcat.geometry as mg
    from meshcat.animation import Animation, AnimationClip, AnimationTrack

from vampc.viz.errors import ViewerError
from vampc.viz.frames import PointFrames, RobotFrames, camera_depths, point_frames, robot_frames
from vampc.viz.replay_data import DEFAULT_FPS, ReplayData
from vampc.viz.robot_visual import RobotVisual
from vampc.viz.viewpoint import EZ, Viewpoint, fit_scene, rotation_between

if TYPE_CHECKING:
    from vampc.scenario.load import Scenario

__all__ = ["ROBOT_NODE", "ROOT_NODE", "ReplayInfo", "build_replay"]

FloatArray = NDArray[np.float64]

#: The node all of the replay is drawn under (``/meshcat/vampc``).
ROOT_NODE = "vampc"
#: The node of the robot's visuals (``<ROBOT_NODE>/visuals/<visual name>``).
ROBOT_NODE = f"{ROOT_NODE}/robot"

_MIN_FORCE_N = 1e-3  # a force below this is drawn as no arrow
_TINY = 1e-6  # scale of a hidden arrow part

# colours (0xRRGGBB)
_RED = 0xE41A1C
_GREEN = 0x2CA02C
_ORANGE = 0xFF7F0E
_BLUE = 0x1F77B4
_MAGENTA = 0xC51B7D
_DARK = 0x333333
_FRUSTUM = 0x555555
_PLANE = 0x8C96A0
_BACKGROUND_TOP = [0.98, 0.98, 0.98]
_BACKGROUND_BOTTOM = [0.78, 0.80, 0.84]


@dataclass(frozen=True)
class ReplayInfo:
    """What :func:`build_replay` drew.

    Attributes:
        n_frames: Number of animation frames.
        fps: Frames per second of the animation (of simulated time).
        duration_s: Simulated duration of the replay, s.
        force_scale_m_per_N: Length of the force arrows per newton, m/N.
        view_target: Point the viewer camera orbits around, in the scenario's world turned z-up
            (``rotation_world_to_viewer @ p``), m, (3,); the scene is shifted so that it sits at
            Meshcat's origin, which Meshcat's orbit camera always looks at.
        view_position: Viewer camera position, same frame, m, (3,).
        rotation_world_to_viewer: Rotation from the scenario's world to Meshcat's frame (z up).
    """

    n_frames: int
    fps: float
    duration_s: float
    force_scale_m_per_N: float
    view_target: FloatArray
    view_position: FloatArray
    rotation_world_to_viewer: FloatArray


# --------------------------------------------------------------------------------------------
# The orchestration
# --------------------------------------------------------------------------------------------


def build_replay(
    vis: meshcat.Visualizer,
    scenario: Scenario,
    data: ReplayData,
    *,
    fps: float = DEFAULT_FPS,
    force_scale_m_per_N: float | None = None,
    show_robot: bool = True,
    play: bool = True,
) -> ReplayInfo:
    """Draw a run into a Meshcat visualizer and set its animation.

    Args:
        vis: The visualizer: a :class:`~vampc.viz.server.MeshcatServer`'s, or
            :func:`~vampc.viz.offline.offline_visualizer`.
        scenario: The run's scenario (robot, camera, features, planes, path).
        data: The run's data (:meth:`ReplayData.from_log` / :meth:`ReplayData.from_csv`).
        fps: Animation frame rate, frames per simulated second; the log is subsampled to it.
        force_scale_m_per_N: Arrow length per newton, m/N; default: the largest force (measured
            or commanded) is drawn 0.3 times the scene size long.
        show_robot: Draw the robot (False hides it, e.g. to compare screenshots).
        play: Start playing when the viewer loads.

    Returns:
        What was drawn (frame count, force scale, viewer camera).

    Raises:
        ViewerError: If the robot's visual geometry cannot be loaded, ``fps`` is not > 0 or
            ``force_scale_m_per_N`` is not > 0.
        RunDirError: If the data do not fit the scenario.
    """
    if force_scale_m_per_N is not None and not (
        math.isfinite(force_scale_m_per_N) and force_scale_m_per_N > 0
    ):
        raise ViewerError(f"the force scale must be > 0 m/N, got {force_scale_m_per_N}")
    data.check(scenario)
    sub = data.subsample(fps)
    clip_fps, duration_s = _clip_timing(sub.t_s, fps)
    tracks = _Tracks(vis, clip_fps, (sub.t_s - sub.t_s[0]) * clip_fps)
    visual = RobotVisual(scenario)
    robot = robot_frames(visual, sub.q)
    points = point_frames(scenario, sub)
    view = fit_scene(scenario, sub, robot, points)
    scale = _force_scale(sub, view.size_m, force_scale_m_per_N)

    _draw_stage(vis, view)
    _draw_robot(vis, tracks, visual, robot, sub.q[0], show_robot)
    _draw_camera(vis, tracks, scenario, points, view.size_m)
    _draw_planes(vis, scenario, view)
    _draw_feature_points(vis, tracks, points, view.size_m)
    _draw_paths(vis, tracks, sub.position_world, points.desired_position_world, view.size_m)
    _draw_forces(vis, tracks, scenario, sub, scale, view.size_m)
    _set_viewer_camera(vis, view)
    vis.set_animation(tracks.animation, play=play, repetitions=1)
    return ReplayInfo(
        n_frames=sub.n_rows,
        fps=clip_fps,
        duration_s=duration_s,
        force_scale_m_per_N=scale,
        view_target=view.target_viewer,
        view_position=view.eye_viewer,
        rotation_world_to_viewer=view.rotation_world_to_viewer,
    )


def _clip_timing(t_s: FloatArray, fps: float) -> tuple[float, float]:
    """The clip's frame rate (frames/s; one frame per row from the first to the last time) and
    its duration, s."""
    n_frames = t_s.shape[0]
    duration_s = float(t_s[-1] - t_s[0]) if n_frames > 1 else 0.0
    if n_frames > 1 and duration_s > 0:
        return (n_frames - 1) / duration_s, duration_s
    return float(fps), duration_s


def _force_scale(sub: ReplayData, size_m: float, given_m_per_N: float | None) -> float:
    """Arrow length per newton, m/N: ``given_m_per_N``, else the largest force 0.3 scene sizes."""
    if given_m_per_N is not None:
        return float(given_m_per_N)
    f_max = max(
        float(np.max(np.linalg.norm(sub.force_world_N, axis=1), initial=0.0)),
        float(np.max(np.abs(sub.force_command_N), initial=0.0)),
    )
    return 0.3 * size_m / f_max if f_max > _MIN_FORCE_N else 0.3 * size_m / 10.0


# --------------------------------------------------------------------------------------------
# The scene elements, one function each
# --------------------------------------------------------------------------------------------


def _draw_stage(vis: meshcat.Visualizer, view: Viewpoint) -> None:
    """Background, the scene root turned z-up and shifted to the view target, the world triad.

    Meshcat's orbit camera always looks at the viewer's origin: the scene is shifted so that the
    target lands there (the grid moves with it; Meshcat's own axes are replaced by a triad of
    the scenario's world frame).
    """
    vis["/Background"].set_property("top_color", _BACKGROUND_TOP)
    vis["/Background"].set_property("bottom_color", _BACKGROUND_BOTTOM)
    vis[ROOT_NODE].delete()
    vis[ROOT_NODE].set_transform(_transform(view.rotation_world_to_viewer, -view.target_viewer))
    vis["/Grid"].set_transform(_transform(None, -view.target_viewer))
    vis["/Axes"].set_property("visible", False)
    vis[f"{ROOT_NODE}/world_axes"].set_object(mg.triad(0.1 * view.size_m))


def _draw_robot(
    vis: meshcat.Visualizer,
    tracks: _Tracks,
    visual: RobotVisual,
    frames: RobotFrames,
    q0: FloatArray,
    show: bool,
) -> None:
    """The URDF visuals at ``q0`` (rad) and one pose track per moving visual."""
    from pinocchio.visualize import MeshcatVisualizer

    viz = MeshcatVisualizer(visual.model, None, visual.visual_model)
    viz.initViewer(viewer=vis)
    with contextlib.redirect_stdout(io.StringIO()):
        viz.loadViewerModel(rootNodeName=ROBOT_NODE)
    viz.display(visual.full_q(q0))
    if not show:
        vis[ROBOT_NODE].set_property("visible", False)
    for g, (obj, moving) in enumerate(
        zip(visual.visual_model.geometryObjects, visual.moving, strict=True)
    ):
        if moving:
            path = viz.getViewerNodeName(obj, pin.GeometryType.VISUAL)
            tracks.pose(
                path,
                frames.geometry_position_world[:, g],
                list(frames.geometry_rotation_world[:, g]),
            )


def _draw_camera(
    vis: meshcat.Visualizer,
    tracks: _Tracks,
    scenario: Scenario,
    points: PointFrames,
    size_m: float,
) -> None:
    """The camera's frustum (to the image corners at the initial feature depth) and body."""
    intr = scenario.camera.intrinsics
    transforms = points.transform_camera_to_world
    depth0 = np.nanmedian(camera_depths(points.features_world[0], transforms[0]))
    depth = float(
        np.clip(depth0 if np.isfinite(depth0) else 0.3 * size_m, 0.05 * size_m, 3 * size_m)
    )
    corners_px = np.array(
        [[0.0, 0.0], [intr.width_px, 0.0], [intr.width_px, intr.height_px], [0.0, intr.height_px]]
    )
    corners = np.column_stack(
        [
            (corners_px[:, 0] - intr.cx_px) / intr.fx_px * depth,
            (corners_px[:, 1] - intr.cy_px) / intr.fy_px * depth,
            np.full(4, depth),
        ]
    )
    segments = []
    for c in range(4):
        segments += [np.zeros(3), corners[c], corners[c], corners[(c + 1) % 4]]
    node = f"{ROOT_NODE}/camera"
    vis[f"{node}/frustum"].set_object(_lines(np.array(segments), _FRUSTUM, segments=True))
    body = 0.03 * size_m
    vis[f"{node}/body"].set_object(mg.Box([body, body, 0.6 * body]), _material(_DARK, opacity=0.8))
    vis[node].set_transform(transforms[0])
    if scenario.camera.is_eye_in_hand:
        tracks.pose(node, transforms[:, :3, 3], list(transforms[:, :3, :3]))


def _draw_planes(vis: meshcat.Visualizer, scenario: Scenario, view: Viewpoint) -> None:
    """Each contact plane as a thin translucent box, its front face on the plane."""
    thickness = 0.01 * view.size_m
    extent = 0.5 * view.size_m
    for j, plane in enumerate(scenario.environment.planes):
        normal = np.asarray(plane.normal_world, dtype=float)
        normal = normal / np.linalg.norm(normal)
        point = np.asarray(plane.point_world, dtype=float)
        on_plane = view.centre_world - ((view.centre_world - point) @ normal) * normal
        box_centre = on_plane - 0.5 * thickness * normal
        node = vis[f"{ROOT_NODE}/planes/plane_{j}"]
        node.set_object(mg.Box([extent, extent, thickness]), _material(_PLANE, opacity=0.45))
        node.set_transform(_transform(rotation_between(EZ, normal), box_centre))


def _draw_feature_points(
    vis: meshcat.Visualizer, tracks: _Tracks, points: PointFrames, size_m: float
) -> None:
    """Spheres at the true (red), desired (green) and reference (orange) feature points."""
    radius = _marker_radius(size_m)
    for name, color, world, r in (
        ("features", _RED, points.features_world, radius),
        ("desired_features", _GREEN, points.desired_features_world, 0.8 * radius),
        ("reference_features", _ORANGE, points.reference_features_world, 0.8 * radius),
    ):
        for j in range(world.shape[1]):
            path = f"{ROOT_NODE}/{name}/point_{j}"
            vis[path].set_object(mg.Sphere(r), _material(color, opacity=0.9))
            vis[path].set_transform(_transform(None, world[0, j]))
            tracks.pose(path, world[:, j])


def _draw_paths(
    vis: meshcat.Visualizer,
    tracks: _Tracks,
    position_world: FloatArray,
    desired_position_world: FloatArray,
    size_m: float,
) -> None:
    """The desired (green) and flown (blue) end-effector paths; a cube at the desired position."""
    vis[f"{ROOT_NODE}/path/desired"].set_object(_lines(desired_position_world, _GREEN))
    vis[f"{ROOT_NODE}/path/actual"].set_object(_lines(position_world, _BLUE))
    cube = 1.2 * _marker_radius(size_m)
    node = f"{ROOT_NODE}/path/desired_position"
    vis[node].set_object(mg.Box([cube, cube, cube]), _material(_GREEN, opacity=0.6))
    vis[node].set_transform(_transform(None, desired_position_world[0]))
    tracks.pose(node, desired_position_world)


def _draw_forces(
    vis: meshcat.Visualizer,
    tracks: _Tracks,
    scenario: Scenario,
    sub: ReplayData,
    scale_m_per_N: float,
    size_m: float,
) -> None:
    """Arrows at the end effector: the measured force (magenta) and the command F_d (green)."""
    direction = np.asarray(scenario.force_command.direction_world, dtype=float)
    direction = direction / np.linalg.norm(direction)
    command = sub.force_command_N[:, None] * direction[None, :]
    for name, color, opacity, vectors, shaft_r in (
        ("measured", _MAGENTA, 1.0, sub.force_world_N, 0.005 * size_m),
        ("command", _GREEN, 0.35, command, 0.009 * size_m),
    ):
        _arrow(
            vis,
            tracks,
            f"{ROOT_NODE}/force/{name}",
            sub.position_world,
            vectors,
            scale=scale_m_per_N,
            shaft_radius=shaft_r,
            head_radius=2.4 * shaft_r,
            head_length=0.04 * size_m,
            material=_material(color, opacity=opacity),
        )


def _set_viewer_camera(vis: meshcat.Visualizer, view: Viewpoint) -> None:
    """Place Meshcat's orbit camera at the eye (it orbits the viewer's origin, the target)."""
    offset = view.eye_viewer - view.target_viewer
    # Meshcat's camera sits in a y-up frame: (x, y, z) -> (x, z, -y)
    vis["/Cameras/default/rotated/<object>"].set_property(
        "position", [float(offset[0]), float(offset[2]), float(-offset[1])]
    )


def _marker_radius(size_m: float) -> float:
    """Radius of a feature-point sphere, m (the other markers are sized from it)."""
    return 0.012 * size_m


def _arrow(
    vis: meshcat.Visualizer,
    tracks: _Tracks,
    path: str,
    tails: FloatArray,
    vectors: FloatArray,
    *,
    scale: float,
    shaft_radius: float,
    head_radius: float,
    head_length: float,
    material: mg.Material,
) -> None:
    """An animated arrow from ``tails`` along ``vectors`` (length ``scale |v|``), (n, 3) each."""
    shaft = f"{path}/shaft"
    head = f"{path}/head"
    vis[shaft].set_object(mg.Cylinder(1.0, shaft_radius), material)
    vis[head].set_object(mg.Cylinder(1.0, radiusTop=0.0, radiusBottom=head_radius), material)
    ey = np.array([0.0, 1.0, 0.0])
    n = tails.shape[0]
    shaft_pos, head_pos = np.empty((n, 3)), np.empty((n, 3))
    shaft_scale, head_scale = np.empty((n, 3)), np.empty((n, 3))
    rotations = []
    for i in range(n):
        magnitude = float(np.linalg.norm(vectors[i]))
        if magnitude < _MIN_FORCE_N:
            rotations.append(np.eye(3))
            shaft_pos[i] = head_pos[i] = tails[i]
            shaft_scale[i] = head_scale[i] = (_TINY, _TINY, _TINY)
            continue
        u = vectors[i] / magnitude
        length = scale * magnitude
        h = min(head_length, length)
        s = max(length - h, _TINY)
        rotations.append(rotation_between(ey, u))
        head_pos[i] = tails[i] + (s + 0.5 * h) * u
        shaft_pos[i] = tails[i] + 0.5 * s * u
        head_scale[i] = (1.0, h, 1.0)
        shaft_scale[i] = (1.0 if s > _TINY else _TINY, s, 1.0 if s > _TINY else _TINY)
    for node, pos, scl in ((shaft, shaft_pos, shaft_scale), (head, head_pos, head_scale)):
        first = _transform(rotations[0], pos[0]) @ np.diag([*scl[0], 1.0])
        vis[node].set_transform(first)
        tracks.pose(node, pos, rotations, scl)


# --------------------------------------------------------------------------------------------
# Meshcat primitives
# --------------------------------------------------------------------------------------------


class _Tracks:
    """Keyframes of one animation, collected per node path."""

    def __init__(self, vis: meshcat.Visualizer, fps: float, frames: Any) -> None:
        self.vis = vis
        self.fps = fps
        self.frames = [float(f) for f in frames]
        self.animation = Animation(default_framerate=fps)

    def add(self, path: str, prop: str, jstype: str, values: Any) -> None:
        """One track: ``values`` (one sequence of numbers per frame) of property ``prop``."""
        node_path = self.vis[path].path
        clip = self.animation.clips.get(node_path)
        if clip is None:
            clip = self.animation.clips[node_path] = AnimationClip(fps=self.fps)
        clip.tracks[prop] = AnimationTrack(
            prop, jstype, list(self.frames), [[float(v) for v in value] for value in values]
        )

    def pose(
        self,
        path: str,
        positions: FloatArray,
        rotations: Sequence[FloatArray] | None = None,
        scales: FloatArray | None = None,
    ) -> None:
        """Position (and orientation, scale) tracks of the node at ``path``, one row per frame."""
        self.add(path, "position", "vector3", np.asarray(positions))
        if rotations is not None:
            self.add(path, "quaternion", "quaternion", [_quaternion_xyzw(r) for r in rotations])
        if scales is not None:
            self.add(path, "scale", "vector3", np.asarray(scales))


def _material(color: int, opacity: float = 1.0, **kwargs: Any) -> mg.MeshPhongMaterial:
    if opacity < 1.0:
        kwargs.update(transparent=True, opacity=opacity)
    return mg.MeshPhongMaterial(color=color, **kwargs)


def _lines(points: FloatArray, color: int, segments: bool = False) -> mg.Object:
    geometry = mg.PointsGeometry(np.asarray(points, dtype=np.float32).T)
    material = mg.LineBasicMaterial(color=color)
    return mg.LineSegments(geometry, material) if segments else mg.Line(geometry, material)


def _quaternion_xyzw(rotation: FloatArray) -> list[float]:
    quat = pin.Quaternion(np.asarray(rotation, dtype=float))
    quat.normalize()
    return [float(v) for v in quat.coeffs()]  # three.js order x, y, z, w


def _transform(rotation: FloatArray | None, position: FloatArray) -> FloatArray:
    out = np.eye(4)
    if rotation is not None:
        out[:3, :3] = rotation
    out[:3, 3] = position
    return out
