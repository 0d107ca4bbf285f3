"""Meshcat replay of a run: robot, camera frustum, contact planes, features and the contact force.

This is the only module of vampc that imports ``meshcat``; nothing imports it at ``import vampc``
time (:mod:`vampc.viz` loads it lazily).

The scene (node paths under ``/meshcat/vampc``):

- ``robot``: the robot's URDF visuals (Pinocchio visual model loaded by
  :class:`pinocchio.visualize.MeshcatVisualizer`; example-robot-data meshes resolve through the
  robot's ``package_dirs``). Locked joints sit at the scenario's ``locked_q_rad``.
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
(default 50) and played through Meshcat's animation player (``Open Controls`` > ``Animations``:
play / pause / reset, a time slider in s and a speed factor).

Two back ends share the scene code (:func:`build_replay` draws into any ``meshcat.Visualizer``):

- :class:`MeshcatServer`: Meshcat's own server as a subprocess (ZeroMQ and HTTP on 127.0.0.1);
- :func:`offline_visualizer`: a visualizer whose window (:class:`RecordingWindow`) keeps the scene
  in memory instead of sending it to a server, so that :func:`replay_html` writes the same
  self-contained static HTML as Meshcat's ``Visualizer.static_html()`` (the viewer's JavaScript is
  inlined; no network access is needed) without starting any process.
"""

from __future__ import annotations

import base64
import contextlib
import io
import math
import os
import signal
import sys
import threading
import time
import warnings
import webbrowser
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

with warnings.catch_warnings():  # meshcat's server module imports a deprecated zmq name
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat
    import meshcat.geometry as mg
    import umsgpack
    from meshcat.animation import Animation, AnimationClip, AnimationTrack
    from meshcat.servers.tree import SceneTree, find_node, walk

from vampc.viz import RunDirError, ViewerError

if TYPE_CHECKING:
    from vampc.scenario.load import Scenario

__all__ = [
    "DEFAULT_FPS",
    "LiveRobot",
    "MeshcatServer",
    "RecordingWindow",
    "ReplayData",
    "ReplayInfo",
    "build_replay",
    "load_run",
    "offline_visualizer",
    "open_in_browser",
    "replay_html",
    "write_replay_html",
]

FloatArray = NDArray[np.float64]

#: Default animation frame rate of a replay, frames/s.
DEFAULT_FPS = 50.0

_ROOT = "vampc"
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

# The default viewer camera of Meshcat: vertical field of view 75 deg.
_VIEW_HALF_FOV_Y = math.radians(37.5)
_VIEW_ASPECT = 4.0 / 3.0
_VIEW_MARGIN = 1.25


# --------------------------------------------------------------------------------------------
# Run data
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ReplayData:
    """The part of a run's log that a replay draws, one row per logged step.

    Attributes:
        t_s: Time, s, (N,).
        q: Joint positions, rad, (N, n).
        force_world_N: Contact force the tool exerts on the environment, world, N, (N, 3).
        force_command_N: Commanded normal force F_d, N, (N,).
        position_world: End-effector position, world, m, (N, 3).
        features_px: Measured features s, px, (N, 2k).
        desired_features_px: Desired features s_d, px, (N, 2k).
        reference_features_px: Reference features s_r of the controller, px, (N, 2k).
    """

    t_s: FloatArray
    q: FloatArray
    force_world_N: FloatArray
    force_command_N: FloatArray
    position_world: FloatArray
    features_px: FloatArray
    desired_features_px: FloatArray
    reference_features_px: FloatArray

    @property
    def n_rows(self) -> int:
        """Number of rows N."""
        return int(self.t_s.shape[0])

    @classmethod
    def from_log(cls, log: Any) -> ReplayData:
        """Take the replayed columns of a :class:`vampc.sim.loop.Log`."""
        return cls(
            t_s=np.asarray(log.t_s, dtype=float),
            q=np.asarray(log.q, dtype=float),
            force_world_N=np.asarray(log.force_world_N, dtype=float),
            force_command_N=np.asarray(log.force_command_N, dtype=float),
            position_world=np.asarray(log.position_world, dtype=float),
            features_px=np.asarray(log.features_px, dtype=float),
            desired_features_px=np.asarray(log.desired_features_px, dtype=float),
            reference_features_px=np.asarray(log.reference_features_px, dtype=float),
        )

    @classmethod
    def from_csv(cls, path: str | Path) -> ReplayData:
        """Read a ``trajectory.csv`` written by ``vampc run`` (:meth:`Log.write_csv`).

        Args:
            path: The CSV file.

        Raises:
            RunDirError: If the file is missing, unreadable, empty, or lacks a column.
        """
        file = Path(path)
        if not file.is_file():
            raise RunDirError("file not found", file=file)
        try:
            with file.open(encoding="utf-8") as f:
                header = f.readline().strip()
            with warnings.catch_warnings():  # an empty file is reported below
                warnings.simplefilter("ignore", UserWarning)
                data = np.loadtxt(file, delimiter=",", skiprows=1, ndmin=2, dtype=float)
        except (OSError, UnicodeDecodeError, ValueError) as e:
            raise RunDirError(f"cannot read the trajectory: {e}", file=file) from e
        names = [name.strip() for name in header.split(",")]
        if data.size == 0:
            raise RunDirError("the trajectory has no rows", file=file)
        if data.shape[1] != len(names):
            raise RunDirError(
                f"the header names {len(names)} columns but the rows have {data.shape[1]}",
                file=file,
            )
        index = {name: i for i, name in enumerate(names)}

        def columns(prefix: str, required: bool = True) -> FloatArray:
            cols: list[int] = []
            while f"{prefix}{len(cols)}" in index:
                cols.append(index[f"{prefix}{len(cols)}"])
            if required and not cols:
                raise RunDirError(f"no column '{prefix}0' in the header", file=file)
            return data[:, cols]

        def column(name: str) -> FloatArray:
            if name not in index:
                raise RunDirError(f"no column '{name}' in the header", file=file)
            return data[:, index[name]]

        features = columns("s_", required=False)
        m = features.shape[1]
        desired = columns("sd_", required=False)
        reference = columns("sr_", required=False)
        if desired.shape[1] != m or reference.shape[1] != m:
            raise RunDirError(
                f"expected as many s_, sd_ and sr_ columns, got {m}, {desired.shape[1]} and "
                f"{reference.shape[1]}",
                file=file,
            )
        return cls(
            t_s=column("t"),
            q=columns("q_"),
            force_world_N=np.column_stack([column("f_x"), column("f_y"), column("f_z")]),
            force_command_N=column("fd"),
            position_world=np.column_stack([column("p_x"), column("p_y"), column("p_z")]),
            features_px=features,
            desired_features_px=desired,
            reference_features_px=reference,
        )

    @classmethod
    def initial(cls, scenario: Scenario, duration_s: float | None = None) -> ReplayData:
        """The scenario's initial state held over ``duration_s`` (for a scene before a run).

        Args:
            scenario: The scenario.
            duration_s: Time span of the desired path to show, s; default the scenario's
                ``simulation.duration_s``.
        """
        duration = scenario.config.simulation.duration_s if duration_s is None else duration_s
        t = np.linspace(0.0, max(float(duration), 0.0), 51)
        n_rows = t.size
        q0 = np.asarray(scenario.initial_q, dtype=float)
        s0 = scenario.features(q0)
        s_d = np.array([scenario.desired_features(float(ti)) for ti in t])
        return cls(
            t_s=t,
            q=np.tile(q0, (n_rows, 1)),
            force_world_N=np.zeros((n_rows, 3)),
            force_command_N=np.array([scenario.force_command.magnitude_N(float(ti)) for ti in t]),
            position_world=np.tile(scenario.robot.ee_position(q0), (n_rows, 1)),
            features_px=np.tile(s0, (n_rows, 1)),
            desired_features_px=s_d,
            reference_features_px=s_d.copy(),
        )

    def subsample(self, fps: float) -> ReplayData:
        """Every k-th row so that the rows are about ``1 / fps`` apart (the last row is kept).

        Args:
            fps: Target frame rate, frames/s; > 0.

        Raises:
            ViewerError: If ``fps`` is not a finite number > 0.
        """
        if not (math.isfinite(fps) and fps > 0):
            raise ViewerError(f"the frame rate must be > 0 frames/s, got {fps}")
        if self.n_rows < 2:
            return self
        dt = float(np.median(np.diff(self.t_s)))
        step = max(1, round(1.0 / (fps * dt))) if dt > 0 else 1
        idx = np.arange(0, self.n_rows, step)
        if idx[-1] != self.n_rows - 1:
            idx = np.append(idx, self.n_rows - 1)
        return replace(
            self,
            **{
                name: getattr(self, name)[idx]
                for name in (
                    "t_s",
                    "q",
                    "force_world_N",
                    "force_command_N",
                    "position_world",
                    "features_px",
                    "desired_features_px",
                    "reference_features_px",
                )
            },
        )

    def check(self, scenario: Scenario, source: Path | None = None) -> None:
        """Check that the data fit the scenario (number of joints and features).

        Raises:
            RunDirError: If they do not, naming ``source``.
        """
        n = scenario.robot.n
        m = scenario.point_features.dim
        if self.q.shape[1] != n:
            raise RunDirError(
                f"the trajectory has {self.q.shape[1]} joint columns but the scenario's robot "
                f"has {n} joints: does the scenario belong to this run?",
                file=source,
            )
        if self.features_px.shape[1] != m:
            raise RunDirError(
                f"the trajectory has {self.features_px.shape[1]} feature columns but the "
                f"scenario has {m} (2 per point): does the scenario belong to this run?",
                file=source,
            )


def load_run(
    run_dir: str | Path, scenario_path: str | Path | None = None
) -> tuple[Scenario, ReplayData]:
    """Load a run folder written by ``vampc run``: its scenario and its trajectory.

    Args:
        run_dir: The folder holding ``trajectory.csv`` (and ``metrics.json``, ``scenario.yaml``).
        scenario_path: The scenario file; default ``run_dir/scenario.yaml``.

    Returns:
        ``(scenario, data)``.

    Raises:
        RunDirError: If the folder, ``trajectory.csv`` or the scenario is missing, or they do not
            fit each other.
        ConfigError: If the scenario file is invalid.
    """
    from vampc.scenario.load import load_scenario

    folder = Path(run_dir)
    if not folder.is_dir():
        raise RunDirError(
            "run folder not found (give a folder written by `vampc run`)", file=folder
        )
    csv = folder / "trajectory.csv"
    if not csv.is_file():
        raise RunDirError(
            "no trajectory.csv in this folder: is it a folder written by `vampc run`?",
            file=folder,
        )
    scenario_file = Path(scenario_path) if scenario_path is not None else folder / "scenario.yaml"
    if not scenario_file.is_file():
        hint = (
            "pass the scenario with --scenario FILE"
            if scenario_path is None
            else "check the path given with --scenario"
        )
        raise RunDirError(f"scenario file not found: {hint}", file=scenario_file)
    scenario = load_scenario(scenario_file)
    data = ReplayData.from_csv(csv)
    data.check(scenario, csv)
    return scenario, data


# --------------------------------------------------------------------------------------------
# Offline window: the scene in memory, static HTML without a server
# --------------------------------------------------------------------------------------------


def _create_command(data: bytes) -> str:
    # as meshcat.servers.zmqserver.create_command
    return """
fetch("data:application/octet-binary;base64,{}")
    .then(res => res.arrayBuffer())
    .then(buffer => viewer.handle_command_bytearray(new Uint8Array(buffer)));
    """.format(base64.b64encode(data).decode("utf-8"))


# the page of meshcat.servers.zmqserver's "get_scene" (one line wrapped)
_STATIC_HTML = """
                <!DOCTYPE html>
                <html>
                    <head> <meta charset=utf-8> <title>MeshCat</title> </head>
                    <body>
                        <div id="meshcat-pane">
                        </div>
                        <script>
                            {mainminjs}
                        </script>
                        <script>
                            var viewer = new MeshCat.Viewer(
                                document.getElementById("meshcat-pane"));
                            {commands}
                        </script>
                         <style>
                            body {{margin: 0; }}
                            #meshcat-pane {{
                                width: 100vw;
                                height: 100vh;
                                overflow: hidden;
                            }}
                        </style>
                        <script id="embedded-json"></script>
                    </body>
                </html>
            """


def _viewer_js() -> str:
    path = Path(meshcat.__file__).resolve().parent / "viewer" / "dist" / "main.min.js"
    try:
        return path.read_text(encoding="utf-8")
    except OSError as e:  # pragma: no cover - a broken meshcat installation
        raise ViewerError(f"cannot read Meshcat's viewer script {path}: {e}") from e


class RecordingWindow:
    """A stand-in for ``meshcat.visualizer.ViewerWindow`` that keeps the scene in memory.

    It applies each command to a scene tree exactly as Meshcat's ZeroMQ server does, so that
    :meth:`get_scene` returns the same static HTML as the server's ``get_scene`` (what
    ``Visualizer.static_html()`` asks for), with no server and no network.

    Attributes:
        tree: The scene tree (``meshcat.servers.tree.SceneTree``).
        n_commands: Number of commands received.
    """

    web_url: str | None = None
    server_proc: None = None

    def __init__(self) -> None:
        self.tree = SceneTree()
        self.n_commands = 0

    def send(self, command: Any) -> None:
        """Apply a Meshcat command (anything with a ``lower()`` giving ``type`` and ``path``)."""
        data = command.lower()
        kind = data["type"]
        path = [part for part in str(data.get("path", "")).split("/") if part]
        packed = umsgpack.packb(data)
        self.n_commands += 1
        if kind == "delete":
            if path:
                parent = find_node(self.tree, path[:-1])
                parent.pop(path[-1], None)
            else:
                self.tree = SceneTree()
            return
        node = find_node(self.tree, path)
        if kind == "set_transform":
            node.transform = packed
        elif kind == "set_object":
            node.object = packed
            node.properties = []
        elif kind == "set_property":
            node.properties.append(packed)
        elif kind == "set_animation":
            node.animation = packed
        else:
            raise ViewerError(f"unsupported Meshcat command {kind!r} in an offline scene")

    def get_scene(self) -> str:
        """The static HTML of the scene (Meshcat's viewer script and the commands inlined)."""
        commands = []
        for node in walk(self.tree):
            if node.object is not None:
                commands.append(_create_command(node.object))
            for prop in node.properties:
                commands.append(_create_command(prop))
            if node.transform is not None:
                commands.append(_create_command(node.transform))
            if node.animation is not None:
                commands.append(_create_command(node.animation))
        return _STATIC_HTML.format(mainminjs=_viewer_js(), commands="".join(commands))

    def open(self) -> None:
        """Offline scenes have no URL to open."""
        raise ViewerError("an offline Meshcat scene has no server to open; write its HTML")

    def wait(self) -> str:
        """Nothing to wait for: there is no server."""
        return "ok"

    def get_image(self) -> None:
        """Offline scenes cannot render images."""
        raise ViewerError("an offline Meshcat scene cannot capture images")


def offline_visualizer() -> meshcat.Visualizer:
    """A ``meshcat.Visualizer`` drawing into a :class:`RecordingWindow` (no server)."""
    return meshcat.Visualizer(window=RecordingWindow())


# --------------------------------------------------------------------------------------------
# Live server
# --------------------------------------------------------------------------------------------


class MeshcatServer:
    """Meshcat's server as a subprocess (ZeroMQ and HTTP on 127.0.0.1) and a visualizer on it.

    Use it as a context manager, or call :meth:`close`; the subprocess is also killed when the
    Python process exits.

    Attributes:
        visualizer: The ``meshcat.Visualizer`` connected to the server.

    Raises:
        ViewerError: If the server does not start.
    """

    def __init__(self) -> None:
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints the URL itself
                self.visualizer = meshcat.Visualizer()
        except Exception as e:  # RuntimeError from meshcat, zmq errors, OSError
            raise ViewerError(f"the Meshcat server did not start: {e}") from e
        self._closed = False

    @property
    def url(self) -> str:
        """The viewer's web address (``http://127.0.0.1:<port>/static/``)."""
        return str(self.visualizer.url())

    @property
    def zmq_url(self) -> str:
        """The server's ZeroMQ address."""
        return str(self.visualizer.window.zmq_url)

    @property
    def alive(self) -> bool:
        """True while the server subprocess runs."""
        proc = self.visualizer.window.server_proc
        return not self._closed and proc is not None and proc.poll() is None

    def static_html(self) -> str:
        """Meshcat's static HTML of the scene the server holds."""
        return str(self.visualizer.static_html())

    def serve_forever(self, poll_s: float = 0.5) -> None:
        """Block until Ctrl-C (or SIGTERM / SIGHUP) or until the server exits, then close.

        Raises:
            ViewerError: If the server subprocess exits on its own.
        """
        previous = _stop_on_termination()
        try:
            while self.alive:
                time.sleep(poll_s)
        except KeyboardInterrupt:
            pass
        else:
            if not self._closed:
                code = self.visualizer.window.server_proc.poll()
                raise ViewerError(f"the Meshcat server exited with code {code}")
        finally:
            self.close()
            for signum, handler in previous.items():
                signal.signal(signum, handler)

    def close(self) -> None:
        """Stop the server subprocess and close the connection (idempotent)."""
        if self._closed:
            return
        self._closed = True
        window = self.visualizer.window
        with contextlib.suppress(Exception):
            window.zmq_socket.close(linger=0)
        proc = window.server_proc
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        for stream in (proc.stdout, proc.stderr) if proc is not None else ():
            with contextlib.suppress(Exception):
                stream.close()

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _stop_on_termination() -> dict[int, Any]:
    """Turn SIGTERM / SIGHUP into KeyboardInterrupt (main thread only); the old handlers."""
    if threading.current_thread() is not threading.main_thread():
        return {}

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = {}
    for name in ("SIGTERM", "SIGHUP"):
        signum = getattr(signal, name, None)
        if signum is not None:
            previous[signum] = signal.signal(signum, interrupt)
    return previous


def open_in_browser(url: str) -> bool:
    """Open a URL or a file in the default web browser (best effort).

    On Linux without a graphical session (no ``DISPLAY`` / ``WAYLAND_DISPLAY``) and no
    ``BROWSER`` variable nothing is opened: Python would otherwise start a console browser in the
    terminal. The caller prints the URL in any case.

    Returns:
        True if a browser was launched.
    """
    graphical = any(os.environ.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "BROWSER"))
    if sys.platform.startswith("linux") and not graphical:
        return False
    try:
        return bool(webbrowser.open(url, new=2))
    except Exception:  # no browser, or a broken BROWSER variable: the URL is printed anyway
        return False


# --------------------------------------------------------------------------------------------
# Scene
# --------------------------------------------------------------------------------------------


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


def _material(color: int, opacity: float = 1.0, **kwargs: Any) -> mg.MeshPhongMaterial:
    if opacity < 1.0:
        kwargs.update(transparent=True, opacity=opacity)
    return mg.MeshPhongMaterial(color=color, **kwargs)


def _lines(points: FloatArray, color: int, segments: bool = False) -> mg.Object:
    geometry = mg.PointsGeometry(np.asarray(points, dtype=np.float32).T)
    material = mg.LineBasicMaterial(color=color)
    return mg.LineSegments(geometry, material) if segments else mg.Line(geometry, material)


def _rotation_between(a: FloatArray, b: FloatArray) -> FloatArray:
    """The smallest rotation taking direction a onto direction b."""
    quat = pin.Quaternion.FromTwoVectors(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    return np.asarray(quat.toRotationMatrix(), dtype=float)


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
        self.add(path, "position", "vector3", np.asarray(positions))
        if rotations is not None:
            self.add(path, "quaternion", "quaternion", [_quaternion_xyzw(r) for r in rotations])
        if scales is not None:
            self.add(path, "scale", "vector3", np.asarray(scales))


class _RobotVisual:
    """The robot's full URDF model with its visual geometry, driven by the reduced joints."""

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

    def full_q(self, q: FloatArray) -> FloatArray:
        out = self._q_ref.copy()
        out[self._idx_q] = q
        return out

    def update(self, q: FloatArray) -> None:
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


def _back_project(
    pixels: FloatArray, depths: FloatArray, transform_camera_to_world: FloatArray, intr: Any
) -> FloatArray:
    """World points seen at ``pixels`` (2k,) at camera depths ``depths`` (k,), (k, 3)."""
    uv = np.asarray(pixels, dtype=float).reshape(-1, 2)
    z = np.asarray(depths, dtype=float)
    points_camera = np.column_stack(
        [(uv[:, 0] - intr.cx_px) / intr.fx_px * z, (uv[:, 1] - intr.cy_px) / intr.fy_px * z, z]
    )
    rotation = transform_camera_to_world[:3, :3]
    return points_camera @ rotation.T + transform_camera_to_world[:3, 3]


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


def _view_direction(
    scenario: Scenario,
    q0: FloatArray,
    rotation: FloatArray,
) -> FloatArray:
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
        vis: The visualizer: :class:`MeshcatServer`'s, or :func:`offline_visualizer`.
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
        ViewerError: If the robot's visual geometry cannot be loaded or ``fps`` is not > 0.
        RunDirError: If the data do not fit the scenario.
    """
    from pinocchio.visualize import MeshcatVisualizer

    if force_scale_m_per_N is not None and not (
        math.isfinite(force_scale_m_per_N) and force_scale_m_per_N > 0
    ):
        raise ViewerError(f"the force scale must be > 0 m/N, got {force_scale_m_per_N}")
    data.check(scenario)
    sub = data.subsample(fps)
    n_frames = sub.n_rows
    t = sub.t_s
    duration = float(t[-1] - t[0]) if n_frames > 1 else 0.0
    t0 = float(t[0])
    if n_frames > 1:
        clip_fps = (n_frames - 1) / duration if duration > 0 else float(fps)
    else:
        clip_fps = float(fps)
    frames = (t - t0) * clip_fps
    tracks = _Tracks(vis, clip_fps, frames)

    robot = scenario.robot
    camera = scenario.camera
    intr = camera.intrinsics
    features = scenario.point_features
    visual = _RobotVisual(scenario)

    gravity = robot.gravity_world
    up_world = -gravity / np.linalg.norm(gravity) if np.linalg.norm(gravity) > 0 else None
    ez = np.array([0.0, 0.0, 1.0])
    rotation = np.eye(3) if up_world is None else _rotation_between(up_world, ez)

    # -- per-frame kinematics -------------------------------------------------------------------
    n_geoms = len(visual.visual_model.geometryObjects)
    moving = [g.parentJoint != 0 for g in visual.visual_model.geometryObjects]
    geom_pos = np.empty((n_frames, n_geoms, 3))
    geom_rot = np.empty((n_frames, n_geoms, 3, 3))
    origins = []
    k = features.n_points
    feat_world = np.empty((n_frames, k, 3))
    desired_world = np.empty((n_frames, k, 3))
    reference_world = np.empty((n_frames, k, 3))
    cam_T = np.empty((n_frames, 4, 4))
    desired_position = np.array([scenario.path_reference.position(float(ti)) for ti in t])
    points_local = np.asarray(features.points, dtype=float)
    for i in range(n_frames):
        q = sub.q[i]
        visual.update(q)
        for g in range(n_geoms):
            placement = visual.visual_data.oMg[g]
            geom_pos[i, g] = placement.translation
            geom_rot[i, g] = placement.rotation
        origins.append(visual.extent_points())
        if features.in_world:
            feat_world[i] = points_local
        else:
            r_f, p_f = robot.frame_placement(q, features.frame)
            feat_world[i] = points_local @ np.asarray(r_f).T + np.asarray(p_f)
        cam_T[i] = camera.transform_camera_to_world(q, robot)
        depths = (feat_world[i] - cam_T[i][:3, 3]) @ cam_T[i][:3, :3][:, 2]
        depths = np.where(depths > 1e-6, depths, np.nan)
        desired_world[i] = _back_project(sub.desired_features_px[i], depths, cam_T[i], intr)
        reference_world[i] = _back_project(sub.reference_features_px[i], depths, cam_T[i], intr)
    desired_world = np.nan_to_num(desired_world, nan=0.0)
    reference_world = np.nan_to_num(reference_world, nan=0.0)

    key_points = np.vstack(
        [np.vstack(origins), sub.position_world, desired_position, feat_world.reshape(-1, 3)]
    )
    lo, hi = key_points.min(axis=0), key_points.max(axis=0)
    centre = 0.5 * (lo + hi)
    size = max(float(np.linalg.norm(hi - lo)), 0.2)

    # -- scene set-up ---------------------------------------------------------------------------
    vis["/Background"].set_property("top_color", _BACKGROUND_TOP)
    vis["/Background"].set_property("bottom_color", _BACKGROUND_BOTTOM)
    vis[_ROOT].delete()
    # Meshcat's orbit camera always looks at the viewer's origin: the scene is shifted so that
    # the target lands there (the grid moves with it; Meshcat's own axes are replaced by a
    # triad of the scenario's world frame).
    key_viewer = key_points @ rotation.T
    direction_view = _view_direction(scenario, sub.q[0], rotation)
    target, eye = _fit_view(key_viewer, direction_view)
    vis[_ROOT].set_transform(_transform(rotation, -target))
    vis["/Grid"].set_transform(_transform(None, -target))
    vis["/Axes"].set_property("visible", False)
    vis[f"{_ROOT}/world_axes"].set_object(mg.triad(0.1 * size))

    # robot
    viz = MeshcatVisualizer(visual.model, None, visual.visual_model)
    viz.initViewer(viewer=vis)
    with contextlib.redirect_stdout(io.StringIO()):
        viz.loadViewerModel(rootNodeName=f"{_ROOT}/robot")
    viz.display(visual.full_q(sub.q[0]))
    if not show_robot:
        vis[f"{_ROOT}/robot"].set_property("visible", False)
    for g, obj in enumerate(visual.visual_model.geometryObjects):
        if moving[g]:
            path = viz.getViewerNodeName(obj, pin.GeometryType.VISUAL)
            tracks.pose(path, geom_pos[:, g], list(geom_rot[:, g]))

    # camera frustum
    depth0 = np.nanmedian((feat_world[0] - cam_T[0][:3, 3]) @ cam_T[0][:3, :3][:, 2])
    depth = float(np.clip(depth0 if np.isfinite(depth0) else 0.3 * size, 0.05 * size, 3 * size))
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
    cam_path = f"{_ROOT}/camera"
    vis[f"{cam_path}/frustum"].set_object(_lines(np.array(segments), _FRUSTUM, segments=True))
    body = 0.03 * size
    vis[f"{cam_path}/body"].set_object(
        mg.Box([body, body, 0.6 * body]), _material(_DARK, opacity=0.8)
    )
    vis[cam_path].set_transform(cam_T[0])
    if camera.is_eye_in_hand:
        tracks.pose(cam_path, cam_T[:, :3, 3], list(cam_T[:, :3, :3]))

    # contact planes
    thickness = 0.01 * size
    extent = 0.5 * size
    for j, plane in enumerate(scenario.environment.planes):
        normal = np.asarray(plane.normal_world, dtype=float)
        normal = normal / np.linalg.norm(normal)
        point = np.asarray(plane.point_world, dtype=float)
        on_plane = centre - ((centre - point) @ normal) * normal
        r_plane = _rotation_between(ez, normal)
        box_centre = on_plane - 0.5 * thickness * normal
        node = vis[f"{_ROOT}/planes/plane_{j}"]
        node.set_object(mg.Box([extent, extent, thickness]), _material(_PLANE, opacity=0.45))
        node.set_transform(_transform(r_plane, box_centre))

    # features, desired and reference points
    radius = 0.012 * size
    for name, color, points, r in (
        ("features", _RED, feat_world, radius),
        ("desired_features", _GREEN, desired_world, 0.8 * radius),
        ("reference_features", _ORANGE, reference_world, 0.8 * radius),
    ):
        for j in range(k):
            path = f"{_ROOT}/{name}/point_{j}"
            vis[path].set_object(mg.Sphere(r), _material(color, opacity=0.9))
            vis[path].set_transform(_transform(None, points[0, j]))
            tracks.pose(path, points[:, j])

    # paths
    vis[f"{_ROOT}/path/desired"].set_object(_lines(desired_position, _GREEN))
    vis[f"{_ROOT}/path/actual"].set_object(_lines(sub.position_world, _BLUE))
    cube = 1.2 * radius
    vis[f"{_ROOT}/path/desired_position"].set_object(
        mg.Box([cube, cube, cube]), _material(_GREEN, opacity=0.6)
    )
    vis[f"{_ROOT}/path/desired_position"].set_transform(_transform(None, desired_position[0]))
    tracks.pose(f"{_ROOT}/path/desired_position", desired_position)

    # force arrows
    force = sub.force_world_N
    direction = np.asarray(scenario.force_command.direction_world, dtype=float)
    direction = direction / np.linalg.norm(direction)
    command = sub.force_command_N[:, None] * direction[None, :]
    f_max = max(
        float(np.max(np.linalg.norm(force, axis=1), initial=0.0)),
        float(np.max(np.abs(sub.force_command_N), initial=0.0)),
    )
    if force_scale_m_per_N is None:
        scale = 0.3 * size / f_max if f_max > _MIN_FORCE_N else 0.3 * size / 10.0
    else:
        scale = float(force_scale_m_per_N)
    for name, color, opacity, vectors, shaft_r in (
        ("measured", _MAGENTA, 1.0, force, 0.005 * size),
        ("command", _GREEN, 0.35, command, 0.009 * size),
    ):
        _arrow(
            vis,
            tracks,
            f"{_ROOT}/force/{name}",
            sub.position_world,
            vectors,
            scale=scale,
            shaft_radius=shaft_r,
            head_radius=2.4 * shaft_r,
            head_length=0.04 * size,
            material=_material(color, opacity=opacity),
        )

    # viewer camera (orbiting around the viewer's origin, i.e. the target)
    offset = eye - target  # Meshcat's camera sits in a y-up frame: (x, y, z) -> (x, z, -y)
    vis["/Cameras/default/rotated/<object>"].set_property(
        "position", [float(offset[0]), float(offset[2]), float(-offset[1])]
    )

    vis.set_animation(tracks.animation, play=play, repetitions=1)
    return ReplayInfo(
        n_frames=n_frames,
        fps=clip_fps,
        duration_s=duration,
        force_scale_m_per_N=scale,
        view_target=target,
        view_position=eye,
        rotation_world_to_viewer=rotation,
    )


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
        rotations.append(_rotation_between(ey, u))
        head_pos[i] = tails[i] + (s + 0.5 * h) * u
        shaft_pos[i] = tails[i] + 0.5 * s * u
        head_scale[i] = (1.0, h, 1.0)
        shaft_scale[i] = (1.0 if s > _TINY else _TINY, s, 1.0 if s > _TINY else _TINY)
    for node, pos, scl in ((shaft, shaft_pos, shaft_scale), (head, head_pos, head_scale)):
        first = _transform(rotations[0], pos[0]) @ np.diag([*scl[0], 1.0])
        vis[node].set_transform(first)
        tracks.pose(node, pos, rotations, scl)


def replay_html(scenario: Scenario, data: ReplayData, **options: Any) -> str:
    """The self-contained static HTML replay of a run (no server, no network needed).

    Args:
        scenario: The run's scenario.
        data: The run's data.
        **options: Keyword arguments of :func:`build_replay`.

    Returns:
        The HTML text.
    """
    vis = offline_visualizer()
    build_replay(vis, scenario, data, **options)
    return str(vis.static_html())


def write_replay_html(
    path: str | Path, scenario: Scenario, data: ReplayData, **options: Any
) -> Path:
    """Write :func:`replay_html` to ``path`` (parent folders are created).

    Raises:
        ViewerError: If the file cannot be written.
    """
    out = Path(path)
    html = replay_html(scenario, data, **options)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(html, encoding="utf-8")
    except OSError as e:
        raise ViewerError(f"{out}: cannot write the HTML replay ({e.strerror or e})") from e
    return out


class LiveRobot:
    """Streams robot configurations to a Meshcat viewer while a run is simulated.

    On creation it draws the scene at the initial state (:meth:`ReplayData.initial`, not
    playing); each call then moves the robot's visuals, at most ``rate_Hz`` times per second of
    wall-clock time (the other calls cost one clock read), so that a fast simulation is slowed
    only by the few updates it sends (one ZeroMQ round trip per visual, ~0.2 ms each). The
    simulation is not paced to real time: a run faster than real time streams sped up.

    Args:
        vis: The visualizer of a :class:`MeshcatServer`.
        scenario: The scenario being simulated.
        rate_Hz: Largest update rate, Hz (wall clock).

    Attributes:
        n_updates: Number of updates sent.
    """

    def __init__(self, vis: meshcat.Visualizer, scenario: Scenario, *, rate_Hz: float = 30.0):
        if not (math.isfinite(rate_Hz) and rate_Hz > 0):
            raise ViewerError(f"the streaming rate must be > 0 Hz, got {rate_Hz}")
        self._vis = vis
        self._visual = _RobotVisual(scenario)
        self._period_s = 1.0 / rate_Hz
        self._last_s = -math.inf
        self.n_updates = 0
        build_replay(vis, scenario, ReplayData.initial(scenario), play=False)
        self._nodes = [
            (g, vis[f"{_ROOT}/robot/visuals/{obj.name}"])
            for g, obj in enumerate(self._visual.visual_model.geometryObjects)
            if obj.parentJoint != 0
        ]
        self._scales = [
            np.diag([*np.asarray(obj.meshScale, dtype=float), 1.0])
            for obj in self._visual.visual_model.geometryObjects
        ]

    def __call__(self, t_s: float, q: FloatArray) -> None:
        """Show configuration ``q`` (rad, (n,)) at time ``t_s`` (s), if an update is due."""
        now = time.perf_counter()
        if now - self._last_s < self._period_s:
            return
        self._last_s = now
        self.update(q)

    def update(self, q: FloatArray) -> None:
        """Show configuration ``q`` (rad, (n,)) now."""
        self._visual.update(np.asarray(q, dtype=float))
        for g, node in self._nodes:
            node.set_transform(self._visual.visual_data.oMg[g].homogeneous @ self._scales[g])
        self.n_updates += 1
