"""Load a scenario YAML file and build its parts (robot, camera, features, environment, ...).

``load_scenario(path)`` reads the YAML (``path`` is a file or a shipped scenario's name,
:func:`resolve_scenario`), validates it into a frozen :class:`ScenarioConfig`
(unknown keys and wrong types are refused with the file and the dotted key), and builds the
model parts. The simulator builds its own plant robot (:meth:`Scenario.build_robot`) and its
seeded sensors (:mod:`vampc.sim.sensors`) for each run, so that the same scenario and seed give
the same log bit for bit.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np
import pinocchio as pin
import yaml
from numpy.typing import NDArray

from vampc.errors import ConfigError, RobotModelError, VampcError
from vampc.model.camera import CameraIntrinsics, PinholeCamera
from vampc.model.contact import ContactPlane, Environment
from vampc.model.features import PointFeatures
from vampc.model.references import DesiredPath, ForceCommand, PathPhase
from vampc.model.robot import RobotModel
from vampc.scenario.schema import ScenarioConfig, parse_scenario_dict

__all__ = [
    "SCENARIO_DIR",
    "Scenario",
    "default_scenario_path",
    "load_scenario",
    "resolve_scenario",
    "scenario_from_config",
    "shipped_scenarios",
]

FloatArray = NDArray[np.float64]

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "scenarios"
_PACKAGED_SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"


def _scenario_dir() -> Path:
    return SCENARIO_DIR if SCENARIO_DIR.is_dir() else _PACKAGED_SCENARIO_DIR


def shipped_scenarios() -> list[Path]:
    """The scenario files shipped with vampc, sorted by name."""
    return sorted(_scenario_dir().glob("*.yaml"))


def default_scenario_path() -> Path:
    """The shipped two-link paper scenario (Section 5)."""
    return _scenario_dir() / "two_link_paper.yaml"


def resolve_scenario(name_or_path: str | Path | None) -> Path:
    """The scenario file meant by a path or by a shipped scenario's name.

    An existing file wins; otherwise a bare name (``ur5_table`` or ``ur5_table.yaml``, no folder)
    is looked up among :func:`shipped_scenarios`.

    Args:
        name_or_path: A scenario file, a shipped scenario name, or None for the shipped two-link
            paper scenario.

    Returns:
        The scenario file (not necessarily absolute).

    Raises:
        ConfigError: If neither a file nor a shipped name matches; the message lists the names.
    """
    if name_or_path is None:
        return default_scenario_path()
    file = Path(name_or_path)
    if file.is_file():
        return file
    if file.parent == Path(".") and file.suffix in ("", ".yaml"):
        shipped = _scenario_dir() / f"{file.stem}.yaml"
        if shipped.is_file():
            return shipped
    names = ", ".join(p.stem for p in shipped_scenarios())
    raise ConfigError(
        f"scenario file not found, nor a shipped scenario name (shipped: {names})", file=file
    )


def _transform(
    position: tuple[float, float, float], rpy_rad: tuple[float, float, float]
) -> FloatArray:
    """4x4 pose from a position (m) and URDF roll-pitch-yaw (rad): Rz(yaw) Ry(pitch) Rx(roll)."""
    out = np.eye(4)
    out[:3, :3] = pin.rpy.rpyToMatrix(*rpy_rad)
    out[:3, 3] = position
    return out


def _per_joint(value: float | list[float], n: int, key: str, file: Path | None) -> FloatArray:
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.shape == (1,):
        arr = np.full(n, float(arr[0]))
    if arr.shape != (n,):
        raise ConfigError(f"expected a number or {n} numbers, got {len(arr)}", file=file, key=key)
    return arr


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """A loaded scenario: its configuration and its built parts.

    Attributes:
        config: The validated configuration.
        path: The scenario file (None for a scenario built from a mapping).
        robot: The robot model (the controller's; the simulator builds its own plant copy).
        camera: The camera (its pose and intrinsics; the simulator adds the pixel noise).
        point_features: The feature model of the controller.
        environment: Contact planes.
        path_reference: The desired end-effector path.
        force_command: The force command profile.
        initial_q: Initial joint positions, rad, (n,).
        initial_dq: Initial joint velocities, rad/s, (n,).
        acceleration_limit_rad_s2: Joint acceleration limits, rad/s^2, (n,).
        image_lower_px: Lower image bounds per feature coordinate, px, (2k,).
        image_upper_px: Upper image bounds per feature coordinate, px, (2k,).
    """

    config: ScenarioConfig
    path: Path | None
    robot: RobotModel
    camera: PinholeCamera
    point_features: PointFeatures
    environment: Environment
    path_reference: DesiredPath
    force_command: ForceCommand
    initial_q: FloatArray
    initial_dq: FloatArray
    acceleration_limit_rad_s2: FloatArray
    image_lower_px: FloatArray
    image_upper_px: FloatArray

    @property
    def name(self) -> str:
        """The scenario's name."""
        return self.config.name

    def features(self, q: FloatArray) -> FloatArray:
        """Feature pixels at q, stacked (u0, v0, u1, v1, ...), px, (2k,)."""
        return self.point_features.features(q)

    def feature_jacobian(self, q: FloatArray) -> FloatArray:
        """Feature Jacobian J_s = ds/dq at q, px/rad, (2k, n) (Eq. 6)."""
        return self.point_features.jacobian(q)

    def desired_features(self, t_s: float) -> FloatArray:
        """Desired features s_d(t): the desired path seen by the camera (Section 5.1), px.

        The points are placed at the desired pose (path position, fixed path orientation) and
        projected by the camera (Eq. 2). For a fixed camera this runs every plant step, so it
        uses precomputed camera-frame offsets instead of the general
        :meth:`PointFeatures.desired`.
        """
        fast = self._desired_fast
        if fast is None:
            return self.point_features.desired(self.path_reference.pose(t_s))
        offsets_camera, r_wc, t_wc, fx, fy, cx, cy = fast
        p_c = offsets_camera + (self.path_reference.position(t_s) - t_wc) @ r_wc
        z = p_c[:, 2]
        out = np.empty(2 * z.size)
        out[0::2] = fx * p_c[:, 0] / z + cx
        out[1::2] = fy * p_c[:, 1] / z + cy
        return out

    @functools.cached_property
    def _desired_fast(self) -> tuple[Any, ...] | None:
        """Precomputed camera-frame data of the fixed-camera fast path, or None."""
        features = self.point_features
        if self.camera.is_eye_in_hand or features.in_world:
            return None
        t_wc_full = self.camera.transform_camera_to_world()
        r_wc, t_wc = t_wc_full[:3, :3], t_wc_full[:3, 3]
        rotation = self.path_reference.rotation_frame_to_world
        offsets_camera = (features.points @ rotation.T) @ r_wc
        intr = self.camera.intrinsics
        return (offsets_camera, r_wc, t_wc, intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px)

    # -- parts built anew for each run -------------------------------------------------------

    def build_robot(self) -> RobotModel:
        """A fresh robot model (the plant's own copy)."""
        return _build_robot(self.config, self.path)

    def to_yaml(self, *, controller: str | None = None, duration_s: float | None = None) -> str:
        """The scenario as run, as YAML, with the URDF path made absolute (a run folder's copy).

        Loading the text back (:func:`load_scenario`) and running it gives the same run: the
        overrides of the command line are written in.

        Args:
            controller: The controller that ran, written as ``controller.name`` (default: the
                scenario's).
            duration_s: The simulated duration that ran, s, written as
                ``simulation.duration_s`` (default: the scenario's).
        """
        import json

        # ScenarioConfig is a pydantic dataclass made by the ``_frozen`` decorator, which mypy
        # does not see as a dataclass.
        data = json.loads(json.dumps(dataclasses.asdict(cast(Any, self.config))))
        if self.config.robot.urdf is not None:
            data["robot"]["urdf"] = str(_resolve_urdf(self.config, self.path).resolve())
        if controller is not None:
            data["controller"]["name"] = controller
        if duration_s is not None:
            data["simulation"]["duration_s"] = float(duration_s)
        return yaml.safe_dump(data, sort_keys=False)

    def controller_params(self, name: str) -> Mapping[str, Any]:
        """The parameters the scenario gives for controller ``name`` (may be empty)."""
        return self.config.controller.params.get(name, {})


def _resolve_urdf(config: ScenarioConfig, file: Path | None) -> Path:
    urdf = Path(str(config.robot.urdf))
    if not urdf.is_absolute():
        urdf = (file.parent if file is not None else Path.cwd()) / urdf
    if not urdf.is_file():
        raise ConfigError(
            f"URDF file not found: {urdf} (paths are relative to the scenario file)",
            file=file,
            key="robot.urdf",
        )
    return urdf


def _build_robot(config: ScenarioConfig, file: Path | None) -> RobotModel:
    rc = config.robot
    kwargs: dict[str, Any] = {
        "gravity_world": rc.gravity_m_s2,
        "active_joints": rc.active_joints,
        "locked_q": dict(rc.locked_q_rad) or None,
    }
    limits = {
        key: getattr(rc, key)
        for key in (
            "torque_limit_Nm",
            "velocity_limit_rad_s",
            "position_lower_rad",
            "position_upper_rad",
        )
        if getattr(rc, key) is not None
    }
    kwargs["limits"] = limits or None
    try:
        if rc.urdf is not None:
            if rc.ee_frame is None:
                raise ConfigError("required with 'urdf'", file=file, key="robot.ee_frame")
            return RobotModel.from_urdf(_resolve_urdf(config, file), rc.ee_frame, **kwargs)
        return RobotModel.from_example_robot_data(str(rc.example_robot_data), rc.ee_frame, **kwargs)
    except ConfigError:
        raise
    except VampcError as e:
        text = str(e)
        if "frame" in text:
            key = "robot.ee_frame"
        elif "joint" in text and (rc.active_joints or rc.locked_q_rad):
            key = "robot.active_joints"
        elif "limit" in text:
            key = "robot"
        else:
            key = "robot.urdf" if rc.urdf is not None else "robot.example_robot_data"
        raise ConfigError(text, file=file, key=key) from e


def _build_camera(config: ScenarioConfig, file: Path | None) -> PinholeCamera:
    cc = config.camera
    width, height = cc.resolution_px
    try:
        if cc.fx_px is not None:
            cx, cy = cc.principal_point_px or (width / 2.0, height / 2.0)
            intrinsics = CameraIntrinsics(
                cc.fx_px, cc.fy_px if cc.fy_px is not None else cc.fx_px, cx, cy, width, height
            )
        else:
            pp = cc.principal_point_px
            intrinsics = CameraIntrinsics.from_focal_length_mm(
                float(cc.focal_length_mm),  # type: ignore[arg-type]
                float(cc.pixels_per_mm),  # type: ignore[arg-type]
                width,
                height,
                cx_px=None if pp is None else pp[0],
                cy_px=None if pp is None else pp[1],
            )
        if cc.eye_to_hand is not None:
            return PinholeCamera(
                intrinsics,
                frame_rate_Hz=cc.frame_rate_Hz,
                transform_camera_to_world=_transform(
                    cc.eye_to_hand.position_world_m, cc.eye_to_hand.rpy_rad
                ),
            )
        mount = cc.eye_in_hand
        if mount is None:  # pragma: no cover - CameraConfig's validator guarantees one of them
            raise ConfigError("give 'eye_to_hand' or 'eye_in_hand'", file=file, key="camera")
        return PinholeCamera(
            intrinsics,
            frame_rate_Hz=cc.frame_rate_Hz,
            mount_frame=mount.frame,
            transform_camera_to_frame=_transform(mount.position_m, mount.rpy_rad),
        )
    except VampcError as e:
        raise ConfigError(str(e), file=file, key="camera") from e


def _check_faults(config: ScenarioConfig, n_points: int, file: Path | None) -> None:
    """The ``faults:`` section refers to existing feature points."""
    for i, occlusion in enumerate(config.faults.feature_occlusions):
        if occlusion.point >= n_points:
            raise ConfigError(
                f"there is no feature point {occlusion.point}: features.points_m has "
                f"{n_points} point(s), numbered from 0",
                file=file,
                key=f"faults.feature_occlusions.{i}.point",
            )


def scenario_from_config(config: ScenarioConfig, path: Path | None = None) -> Scenario:
    """Build a :class:`Scenario` from a validated configuration.

    Args:
        config: The configuration.
        path: The file it came from (for relative URDF paths and error messages).

    Raises:
        ConfigError: For values that are well-typed but inconsistent (state length, unknown
            frame, a feature behind the camera or outside the image at the start, ...).
    """
    file = path
    robot = _build_robot(config, file)
    n = robot.n
    q0 = np.asarray(config.initial_state.q_rad, dtype=float)
    if q0.shape != (n,):
        raise ConfigError(
            f"expected {n} joint positions, got {len(config.initial_state.q_rad)} (one per joint)",
            file=file,
            key="initial_state.q_rad",
        )
    dq_list = config.initial_state.dq_rad_s
    dq0 = np.zeros(n) if dq_list is None else np.asarray(dq_list, dtype=float)
    if dq0.shape != (n,):
        raise ConfigError(
            f"expected {n} joint velocities, got {dq0.size}",
            file=file,
            key="initial_state.dq_rad_s",
        )
    accel = _per_joint(
        config.robot.acceleration_limit_rad_s2, n, "robot.acceleration_limit_rad_s2", file
    )
    if np.any(accel <= 0):
        raise ConfigError("must be > 0", file=file, key="robot.acceleration_limit_rad_s2")

    camera = _build_camera(config, file)
    feature_frame = config.features.frame or robot.ee_frame
    try:
        features = PointFeatures(camera, robot, np.asarray(config.features.points_m), feature_frame)
    except RobotModelError as e:
        raise ConfigError(str(e), file=file, key="features.frame") from e
    except VampcError as e:
        raise ConfigError(str(e), file=file, key="features") from e
    try:
        s0 = features.features(q0)
    except VampcError as e:
        raise ConfigError(
            f"the features cannot be projected at the initial state: {e}",
            file=file,
            key="features.points_m",
        ) from e

    _check_faults(config, features.n_points, file)
    cc = config.camera
    width, height = cc.resolution_px
    lower = np.asarray(cc.image_lower_px or (0.0, 0.0), dtype=float)
    upper = np.asarray(cc.image_upper_px or (float(width), float(height)), dtype=float)
    k = features.n_points
    image_lower = np.tile(lower, k)
    image_upper = np.tile(upper, k)
    outside = np.flatnonzero((s0 < image_lower) | (s0 > image_upper))
    if outside.size:
        j = int(outside[0])
        raise ConfigError(
            f"feature point {j // 2} is outside the image bounds at the initial state "
            f"(pixel {s0[2 * (j // 2)]:.1f}, {s0[2 * (j // 2) + 1]:.1f}; bounds {lower.tolist()} "
            f"to {upper.tolist()} px): move the camera or the initial state",
            file=file,
            key="initial_state.q_rad",
        )

    try:
        environment = Environment(
            tuple(
                # ContactPlane.__post_init__ converts the 3-tuples to read-only float arrays.
                ContactPlane(
                    cast(FloatArray, p.point_world_m),
                    cast(FloatArray, p.normal_world),
                    p.stiffness_N_per_m,
                    p.damping_Ns_per_m,
                )
                for p in config.environment.planes
            )
        )
    except VampcError as e:
        raise ConfigError(str(e), file=file, key="environment.planes") from e

    tc = config.trajectory
    if tc.rpy_rad is not None:
        rotation = pin.rpy.rpyToMatrix(*tc.rpy_rad)
    else:
        rotation = robot.frame_placement(q0, robot.ee_frame)[0]
    try:
        path_reference = DesiredPath(
            tuple(
                # PathPhase.__post_init__ converts the 3-tuples to read-only float arrays.
                PathPhase(
                    ph.name,
                    ph.kind,
                    ph.start_s,
                    ph.end_s,
                    cast(FloatArray, ph.from_m),
                    cast("FloatArray | None", ph.to_m),
                )
                for ph in tc.phases
            ),
            rotation,
        )
    except VampcError as e:
        raise ConfigError(str(e), file=file, key="trajectory.phases") from e
    fc = config.force_command
    try:
        force_command = ForceCommand(
            fc.direction_world,
            tuple((seg.start_s, seg.end_s, seg.force_N) for seg in fc.segments),
            fc.ramp_s,
        )
    except VampcError as e:
        raise ConfigError(str(e), file=file, key="force_command") from e

    if config.metrics.approach_phase not in {ph.name for ph in tc.phases}:
        raise ConfigError(
            f"no phase named '{config.metrics.approach_phase}' in trajectory.phases",
            file=file,
            key="metrics.approach_phase",
        )
    scenario = Scenario(
        config=config,
        path=path,
        robot=robot,
        camera=camera,
        point_features=features,
        environment=environment,
        path_reference=path_reference,
        force_command=force_command,
        initial_q=q0,
        initial_dq=dq0,
        acceleration_limit_rad_s2=accel,
        image_lower_px=image_lower,
        image_upper_px=image_upper,
    )
    try:
        scenario.desired_features(path_reference.start_s)
    except VampcError as e:
        raise ConfigError(
            f"the desired path cannot be projected: {e}", file=file, key="trajectory"
        ) from e
    return scenario


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load and build a scenario YAML file.

    Args:
        path: The scenario file, or a shipped scenario's name (``ur5_table``); None for the
            shipped two-link paper scenario.

    Returns:
        The built scenario.

    Raises:
        ConfigError: For a missing or unreadable file, YAML that does not parse, unknown keys,
            wrong types or inconsistent values, naming the file and the key.
    """
    file = resolve_scenario(path)
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot read the file: {e}", file=file) from e
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(f"YAML does not parse{where}: {problem}", file=file) from e
    config = parse_scenario_dict(data, file=file)
    return scenario_from_config(config, file.resolve())
