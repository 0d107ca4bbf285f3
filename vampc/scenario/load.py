"""Load a scenario YAML file and build its parts (robot, camera, features, environment, ...).

``load_scenario(path)`` reads the YAML (``path`` is a file or a shipped scenario's name,
:func:`resolve_scenario`), validates it into a frozen :class:`ScenarioConfig`
(unknown keys and wrong types are refused with the file and the dotted key), and builds the
model parts. The simulator builds its own plant robot (:meth:`Scenario.build_robot`) and its
seeded sensors (:mod:`vampc.sim.sensors`) for each run, so that the same scenario and seed give
the same log bit for bit.

The models built from ``robot:``, ``camera:``, ``features:`` and ``environment:`` are the truth
(plant, sensors, s_d, metrics, viewer); the controller's models (``Scenario.controller_robot``,
``controller_camera``, ``controller_features``, ``controller_environment``) are the same objects
unless the ``controller_model:`` section sets a model mismatch (:mod:`vampc.model.mismatch`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import pinocchio as pin
import yaml
from numpy.typing import NDArray

from vampc.errors import CameraError, ConfigError, RobotModelError, VampcError
from vampc.model.camera import CameraIntrinsics, PinholeCamera
from vampc.model.contact import ContactPlane, Environment
from vampc.model.features import PointFeatures
from vampc.model.mismatch import offset_camera, offset_environment, scaled_link_inertias
from vampc.model.references import DesiredPath, ForceCommand, PathPhase
from vampc.model.robot import RobotModel
from vampc.scenario.schema import ScenarioConfig, parse_scenario_dict

__all__ = [
    "LOG_MEMORY_BUDGET_BYTES",
    "SCENARIO_DIR",
    "Scenario",
    "default_scenario_path",
    "load_scenario",
    "log_bytes_per_row",
    "resolve_scenario",
    "scenario_from_config",
    "scenario_from_mapping",
    "shipped_scenarios",
]

FloatArray = NDArray[np.float64]

#: Memory the log of one run may take, bytes (2 GiB): ``duration_s * plant_rate_Hz`` rows of
#: :func:`log_bytes_per_row` each are checked against it before anything is allocated.
LOG_MEMORY_BUDGET_BYTES = 2 * 1024**3
#: Most times at which the desired path is checked at load (camera frames, or fewer).
_MAX_PATH_SAMPLES = 10_000
# Smallest eigenvalue of M(q0), relative to its largest, below which M counts as singular.
_MASS_MATRIX_RTOL = 1e-12
# A from_urdf argument named by a RobotModelError -> the scenario key it comes from.
_ROBOT_KEYS = {
    "ee_frame": "robot.ee_frame",
    "active_joints": "robot.active_joints",
    "locked_q": "robot.locked_q_rad",
    "gravity_world": "robot.gravity_m_s2",
    "limits": "robot",
}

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


def log_bytes_per_row(n_joints: int, n_feature_coordinates: int) -> int:
    """Memory of one plant step of a run's log, bytes (float64 and one pointer per value).

    The :class:`~vampc.sim.log.Log` arrays (time; q, dq, applied and commanded torques, n each;
    true and measured force, F_d, position, desired position; measured, desired, reference and
    true features, 2k each; the phase) and the simulator's tool rotation per step (9).

    Args:
        n_joints: n.
        n_feature_coordinates: 2k.
    """
    values = 1 + 4 * n_joints + 3 + 3 + 1 + 3 + 3 + 4 * n_feature_coordinates + 1 + 9
    return 8 * values


def _check_log_size(
    duration_s: float,
    plant_rate_Hz: float,
    n_joints: int,
    n_feature_coordinates: int,
    *,
    file: Path | None,
) -> None:
    """Refuse a run whose log would not fit :data:`LOG_MEMORY_BUDGET_BYTES` (before allocating).

    Raises:
        ConfigError: Naming ``simulation.duration_s`` or ``simulation.plant_rate_Hz`` (the one
            farther above its default, 5 s and 1000 Hz), the estimate and the budget.
    """
    rows = duration_s * plant_rate_Hz + 1.0
    per_row = log_bytes_per_row(n_joints, n_feature_coordinates)
    needed = rows * per_row
    if needed <= LOG_MEMORY_BUDGET_BYTES:
        return
    key = (
        "simulation.plant_rate_Hz"
        if plant_rate_Hz / 1000.0 > duration_s / 5.0
        else "simulation.duration_s"
    )
    budget_gib = LOG_MEMORY_BUDGET_BYTES / 1024**3
    raise ConfigError(
        f"{duration_s:g} s at {plant_rate_Hz:g} Hz is {rows:.3g} log rows of {per_row} bytes, "
        f"about {needed / 1024**3:.3g} GiB, over the memory budget of {budget_gib:g} GiB "
        f"(at most {LOG_MEMORY_BUDGET_BYTES // per_row:.3g} rows): shorten "
        "simulation.duration_s or lower simulation.plant_rate_Hz",
        file=file,
        key=key,
        value=duration_s if key.endswith("duration_s") else plant_rate_Hz,
    )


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
        robot: The true robot model (the simulator builds its own plant copy of it).
        camera: The true camera (its pose and intrinsics; the camera sensor projects with it and
            adds the pixel noise; s_d is its image of the desired path).
        point_features: The true feature model (on ``robot`` and ``camera``).
        environment: The true contact planes (the plant's).
        path_reference: The desired end-effector path.
        force_command: The force command profile.
        initial_q: Initial joint positions, rad, (n,).
        initial_dq: Initial joint velocities, rad/s, (n,).
        acceleration_limit_rad_s2: Joint acceleration limits, rad/s^2, (n,).
        image_lower_px: Lower image bounds per feature coordinate, px, (2k,).
        image_upper_px: Upper image bounds per feature coordinate, px, (2k,).
        controller_robot: The controller's robot model (``robot`` itself without a mismatch).
        controller_camera: The controller's camera model (``camera`` itself without a mismatch).
        controller_features: The controller's feature model, on ``controller_robot`` and
            ``controller_camera`` (``point_features`` itself without a mismatch).
        controller_environment: The controller's contact planes (``environment`` itself without
            a mismatch).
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
    controller_robot: RobotModel
    controller_camera: PinholeCamera
    controller_features: PointFeatures
    controller_environment: Environment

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

    def desired_features_at_times(self, times_s: Sequence[float]) -> FloatArray:
        """Desired features at several times: row ``i`` is :meth:`desired_features` at
        ``times_s[i]``, bit for bit, px, shape (len(times_s), 2k).

        For a fixed camera the points of all times are moved and projected at once (the same
        operations per time, broadcast); otherwise one :meth:`desired_features` call per time.

        Args:
            times_s: Times, s (best in increasing order: the path caches its phase index).
        """
        fast = self._desired_fast
        if fast is None:
            rows = [self.desired_features(t) for t in times_s]
            return np.array(rows).reshape(len(rows), self.point_features.dim)
        offsets_camera, r_wc, t_wc, fx, fy, cx, cy = fast
        # (position - t_wc) @ r_wc per time as a stack of (1, 3) @ (3, 3) products.
        moved = (self.path_reference.positions(times_s) - t_wc)[:, None, :] @ r_wc
        p_c = offsets_camera + moved
        z = p_c[:, :, 2]
        out = np.empty((p_c.shape[0], 2 * z.shape[1]))
        out[:, 0::2] = fx * p_c[:, :, 0] / z + cx
        out[:, 1::2] = fy * p_c[:, :, 1] / z + cy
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

    def checked_duration(self, duration_s: float | None = None) -> float:
        """The duration of a run, s: ``duration_s`` (e.g. ``--duration``) or the scenario's.

        Args:
            duration_s: A duration, s, or None for ``simulation.duration_s`` (checked at load).

        Raises:
            ConfigError: If ``duration_s`` is not a finite number > 0, or the run's log would not
                fit :data:`LOG_MEMORY_BUDGET_BYTES` (key ``simulation.duration_s``).
        """
        sim = self.config.simulation
        if duration_s is None:
            return sim.duration_s
        duration = float(duration_s)
        if not (math.isfinite(duration) and duration > 0):
            raise ConfigError(
                f"the run's duration (--duration) must be a finite number > 0 s, got {duration}",
                key="simulation.duration_s",
            )
        try:
            _check_log_size(
                duration, sim.plant_rate_Hz, self.robot.n, self.point_features.dim, file=None
            )
        except ConfigError as e:
            raise ConfigError(
                f"the duration {e.reason}", key="simulation.duration_s", value=duration
            ) from e
        return duration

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
        if self.config.controller_model.robot.urdf is not None:
            urdf = _resolve_urdf(self.config, self.path, _CONTROLLER_URDF_KEY)
            data["controller_model"]["robot"]["urdf"] = str(urdf.resolve())
        if controller is not None:
            data["controller"]["name"] = controller
        if duration_s is not None:
            data["simulation"]["duration_s"] = float(duration_s)
        return yaml.safe_dump(data, sort_keys=False)

    def controller_params(self, name: str) -> Mapping[str, Any]:
        """The parameters the scenario gives for controller ``name`` (may be empty)."""
        return self.config.controller.params.get(name, {})


def _resolve_urdf(config: ScenarioConfig, file: Path | None, key: str = "robot.urdf") -> Path:
    """The URDF file of ``key`` (``robot.urdf`` or ``controller_model.robot.urdf``)."""
    given = config.robot.urdf if key == "robot.urdf" else config.controller_model.robot.urdf
    urdf = Path(str(given))
    if not urdf.is_absolute():
        urdf = (file.parent if file is not None else Path.cwd()) / urdf
    if not urdf.is_file():
        raise ConfigError(
            f"URDF file not found: {urdf} (paths are relative to the scenario file)",
            file=file,
            key=key,
        )
    return urdf


def _build_robot(
    config: ScenarioConfig,
    file: Path | None,
    urdf: Path | None = None,
    like: RobotModel | None = None,
) -> RobotModel:
    """The robot of ``robot:`` (the truth), or the same keys on another URDF file ``urdf``.

    Args:
        config: The configuration.
        file: The scenario file.
        urdf: Another URDF (the controller's, ``controller_model.robot.urdf``), or None.
        like: With ``urdf``: the true robot, whose end effector and (for an
            ``example_robot_data`` robot without ``robot.active_joints``) joints are kept.
    """
    rc = config.robot
    kwargs: dict[str, Any] = {
        "gravity_world": rc.gravity_m_s2,
        "locked_q": dict(rc.locked_q_rad) or None,
    }
    if rc.active_joints is not None:  # else the robot's default (the Panda: its 7 arm joints)
        kwargs["active_joints"] = rc.active_joints
    elif like is not None and rc.example_robot_data is not None:
        kwargs["active_joints"] = list(like.joint_names)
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
    source_key = "robot.urdf" if rc.urdf is not None else "robot.example_robot_data"
    try:
        if urdf is not None:
            ee_frame = rc.ee_frame or (like.ee_frame if like is not None else None)
            if ee_frame is None:
                raise ConfigError("required with 'urdf'", file=file, key="robot.ee_frame")
            return RobotModel.from_urdf(urdf, ee_frame, **kwargs)
        if rc.urdf is not None:
            if rc.ee_frame is None:
                raise ConfigError("required with 'urdf'", file=file, key="robot.ee_frame")
            return RobotModel.from_urdf(_resolve_urdf(config, file), rc.ee_frame, **kwargs)
        return RobotModel.from_example_robot_data(str(rc.example_robot_data), rc.ee_frame, **kwargs)
    except ConfigError:
        raise
    except RobotModelError as e:
        argument = e.argument or "urdf_path"
        if argument.startswith("limits."):
            key = "robot." + argument.removeprefix("limits.")
        else:
            key = _ROBOT_KEYS.get(argument, source_key)
        raise ConfigError(str(e), file=file, key=key) from e
    except VampcError as e:
        raise ConfigError(str(e), file=file, key=source_key) from e


_CONTROLLER_URDF_KEY = "controller_model.robot.urdf"


def _build_controller_robot(
    config: ScenarioConfig, file: Path | None, robot: RobotModel, q0: FloatArray
) -> RobotModel:
    """The controller's robot (``controller_model.robot``): ``robot`` itself without a mismatch.

    Another URDF is built with the ``robot:`` keys and must have the same joints; its joint
    limits are the truth's (they are specifications, not a model). Link scale factors apply on
    top (:func:`~vampc.model.mismatch.scaled_link_inertias`).

    Raises:
        ConfigError: Naming ``controller_model.robot.urdf`` for a URDF that fails to build, has
            other joints than the plant's, or a singular mass matrix at the initial state.
    """
    mc = config.controller_model.robot
    base = robot
    if mc.urdf is not None:
        urdf = _resolve_urdf(config, file, _CONTROLLER_URDF_KEY)
        try:
            base = _build_robot(config, file, urdf, like=robot)
        except ConfigError as e:
            raise ConfigError(
                f"the controller's URDF {urdf} does not build with the robot keys: {e.reason}",
                file=file,
                key=_CONTROLLER_URDF_KEY,
            ) from e
        if base.joint_names != robot.joint_names:
            raise ConfigError(
                f"the controller's URDF has the joints {list(base.joint_names)}, the plant's "
                f"{list(robot.joint_names)}: give a URDF of the same robot (same joints, after "
                "robot.active_joints)",
                file=file,
                key=_CONTROLLER_URDF_KEY,
            )
    elif mc.link_mass_scale == 1.0 and mc.link_inertia_scale == 1.0:
        return robot
    controller = scaled_link_inertias(
        base, mc.link_mass_scale, mc.link_inertia_scale, limits=robot.limits
    )
    if mc.urdf is not None:
        _check_mass_matrix(controller, q0, file, _CONTROLLER_URDF_KEY)
    return controller


def _build_controller_models(
    config: ScenarioConfig,
    file: Path | None,
    robot: RobotModel,
    camera: PinholeCamera,
    features: PointFeatures,
    environment: Environment,
    q0: FloatArray,
) -> tuple[RobotModel, PinholeCamera, PointFeatures, Environment]:
    """The controller's robot, camera, features and environment (``controller_model:``).

    Each is the truth's own object when its section keeps its defaults (no mismatch, bit for
    bit); the features are rebuilt when the robot or the camera differ.

    Raises:
        ConfigError: Naming the ``controller_model`` key at fault (a URDF that does not fit, a
            camera model that cannot see the features at the initial state).
    """
    mismatch = config.controller_model
    summary = mismatch.summary()
    controller_robot = _build_controller_robot(config, file, robot, q0)
    controller_camera = camera
    if "camera" in summary:
        cm = mismatch.camera
        try:
            controller_camera = offset_camera(
                camera,
                focal_length_scale=cm.focal_length_scale,
                principal_point_offset_px=cm.principal_point_offset_px,
                position_offset_m=cm.position_offset_m,
                rpy_offset_rad=cm.rpy_offset_rad,
            )
        except VampcError as e:
            raise ConfigError(str(e), file=file, key="controller_model.camera") from e
    controller_features = features
    if controller_robot is not robot or controller_camera is not camera:
        try:
            controller_features = PointFeatures(
                controller_camera, controller_robot, features.points, features.frame
            )
        except VampcError as e:  # a frame of the features or of the mount missing in the URDF
            raise ConfigError(
                f"the controller's robot has no frame for the features: {e}",
                file=file,
                key=_CONTROLLER_URDF_KEY,
            ) from e
        try:
            controller_features.features(q0)
        except VampcError as e:
            key = "controller_model.camera" if "camera" in summary else _CONTROLLER_URDF_KEY
            raise ConfigError(
                f"the controller's models cannot project the features at the initial state: {e}",
                file=file,
                key=key,
            ) from e
    controller_environment = environment
    if "environment" in summary:
        em = mismatch.environment
        try:
            controller_environment = offset_environment(
                environment,
                plane_offset_m=em.plane_offset_m,
                plane_normal_tilt_rad=em.plane_normal_tilt_rad,
                stiffness_scale=em.stiffness_scale,
            )
        except VampcError as e:
            raise ConfigError(str(e), file=file, key="controller_model.environment") from e
    return controller_robot, controller_camera, controller_features, controller_environment


def _check_initial_state(
    robot: RobotModel, q0: FloatArray, dq0: FloatArray, file: Path | None
) -> None:
    """The initial state lies within the joint limits and M(q0) is positive definite.

    Raises:
        ConfigError: Naming ``initial_state.q_rad`` / ``initial_state.dq_rad_s`` (the joint,
            its value and its limits), or the robot's source for a singular mass matrix (a joint
            that moves no inertia: the dynamics of Eq. 1 cannot be solved for ddq).
    """
    limits = robot.limits
    lower, upper = limits.position_lower_rad, limits.position_upper_rad
    for j in np.flatnonzero((q0 < lower) | (q0 > upper)):
        raise ConfigError(
            f"joint '{robot.joint_names[j]}' starts at {q0[j]:g} rad, outside its position limits "
            f"[{lower[j]:g}, {upper[j]:g}] rad: start inside the limits (or change "
            "robot.position_lower_rad / robot.position_upper_rad)",
            file=file,
            key="initial_state.q_rad",
        )
    v_max = limits.velocity_limit_rad_s
    for j in np.flatnonzero(np.abs(dq0) > v_max):
        raise ConfigError(
            f"joint '{robot.joint_names[j]}' starts at {dq0[j]:g} rad/s, beyond its velocity "
            f"limit {v_max[j]:g} rad/s: start within the limit (or change "
            "robot.velocity_limit_rad_s)",
            file=file,
            key="initial_state.dq_rad_s",
        )
    _check_mass_matrix(robot, q0, file, "robot.urdf" if robot.urdf_path is not None else "robot")


def _check_mass_matrix(robot: RobotModel, q0: FloatArray, file: Path | None, key: str) -> None:
    """M(q0) is positive definite (else ConfigError naming ``key``)."""
    mass = robot.mass_matrix(q0)
    eigenvalues, vectors = np.linalg.eigh(mass)
    if not (
        np.all(np.isfinite(eigenvalues))
        and eigenvalues[0] > _MASS_MATRIX_RTOL * max(float(eigenvalues[-1]), 1e-300)
    ):
        joint = robot.joint_names[int(np.argmax(np.abs(vectors[:, 0])))]
        raise ConfigError(
            f"the joint-space mass matrix M(q) is singular at the initial state (smallest "
            f"eigenvalue {eigenvalues[0]:.3g}, mostly joint '{joint}'): the links that joint "
            f"'{joint}' moves need an <inertial> with mass and inertia "
            "about its axis",
            file=file,
            key=key,
        )


def _check_desired_path(scenario: Scenario, file: Path | None) -> None:
    """The desired path stays in front of the camera and its image inside the image bounds.

    s_d is sampled at the camera frames from the path's start to the end of the run or of the
    path, whichever is later (at most ``_MAX_PATH_SAMPLES`` times), and at every phase's start
    and end.

    Raises:
        ConfigError: Naming ``trajectory.phases.<i>`` (the phase at the first bad time), the
            time, the point and its depth or pixels, and the image bounds.
    """
    path = scenario.path_reference
    config = scenario.config
    start = path.start_s
    end = max(path.end_s, config.simulation.duration_s)
    step = max(1.0 / config.camera.frame_rate_Hz, (end - start) / _MAX_PATH_SAMPLES)
    count = math.floor((end - start) / step) + 1
    ends = [t for ph in path.phases for t in (ph.start_s, ph.end_s)]
    times = np.unique(np.concatenate([start + step * np.arange(count), ends, [end]]))
    index = {ph.name: i for i, ph in enumerate(path.phases)}
    k = scenario.point_features.n_points
    lower, upper = scenario.image_lower_px, scenario.image_upper_px
    for t in times:
        t = float(t)
        key = f"trajectory.phases.{index[path.phase_name(t)]}"
        where = f"at t = {t:.3f} s (desired position {np.round(path.position(t), 4).tolist()} m)"
        depths = _desired_depths(scenario, t)
        if depths is not None and np.any(depths <= 0.0):
            j = int(np.argmax(depths <= 0.0))
            raise ConfigError(
                f"the desired path puts feature point {j} behind the camera {where}, depth "
                f"{depths[j]:.4g} m: keep the path in front of the camera",
                file=file,
                key=key,
            )
        try:
            s_d = scenario.desired_features(t)
        except CameraError as e:
            raise ConfigError(
                f"the desired path cannot be seen {where}: {e}: keep the path in front of "
                "the camera",
                file=file,
                key=key,
            ) from e
        outside = np.flatnonzero((s_d < lower) | (s_d > upper))
        if outside.size:
            j = int(outside[0]) // 2
            bounds = f"{lower[:2].tolist()} to {upper[:2].tolist()} px"
            raise ConfigError(
                f"the desired features leave the image {where}: point {j} of {k} at "
                f"({s_d[2 * j]:.1f}, {s_d[2 * j + 1]:.1f}) px, bounds {bounds}: keep the path "
                "in the camera's view",
                file=file,
                key=key,
            )


def _desired_depths(scenario: Scenario, t_s: float) -> FloatArray | None:
    """Camera-frame depths of the points at the desired pose at ``t_s``, m (fixed camera only).

    None where the general projection is used (it raises CameraError for a point behind).
    """
    fast = scenario._desired_fast
    if fast is None:
        return None
    offsets_camera, r_wc, t_wc = fast[:3]
    p_c = offsets_camera + (scenario.path_reference.position(t_s) - t_wc) @ r_wc
    return np.asarray(p_c[:, 2], dtype=np.float64)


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
            frame, a URDF that fails its checks, an initial state outside the joint limits or a
            singular mass matrix there, a feature behind the camera or outside the image at the
            start, a log over :data:`LOG_MEMORY_BUDGET_BYTES`, a desired path behind the camera
            or leaving the image, ...), naming the file and the key (docs/reliability.md).
    """
    file = path
    robot = _build_robot(config, file)
    q0, dq0 = _initial_state(config, robot.n, file)
    accel = _per_joint(
        config.robot.acceleration_limit_rad_s2, robot.n, "robot.acceleration_limit_rad_s2", file
    )
    _check_initial_state(robot, q0, dq0, file)
    camera = _build_camera(config, file)
    features, s0 = _build_features(config, camera, robot, q0, file)
    _check_faults(config, features.n_points, file)
    image_lower, image_upper = _image_bounds(config, features.n_points, s0, file)
    environment = _build_environment(config, file)
    path_reference, force_command = _build_references(config, robot, q0, file)
    controller_models = _build_controller_models(
        config, file, robot, camera, features, environment, q0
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
        controller_robot=controller_models[0],
        controller_camera=controller_models[1],
        controller_features=controller_models[2],
        controller_environment=controller_models[3],
    )
    try:
        scenario.desired_features(path_reference.start_s)
    except VampcError as e:
        raise ConfigError(
            f"the desired path cannot be projected: {e}", file=file, key="trajectory"
        ) from e
    _check_desired_path(scenario, file)
    return scenario


def _initial_state(
    config: ScenarioConfig, n: int, file: Path | None
) -> tuple[FloatArray, FloatArray]:
    """``initial_state``: q0 (rad) and dq0 (rad/s, zeros if not given), one value per joint."""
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
    return q0, dq0


def _build_features(
    config: ScenarioConfig,
    camera: PinholeCamera,
    robot: RobotModel,
    q0: FloatArray,
    file: Path | None,
) -> tuple[PointFeatures, FloatArray]:
    """The feature points and their pixels at q0; the log's size is checked against its budget."""
    feature_frame = config.features.frame or robot.ee_frame
    try:
        features = PointFeatures(camera, robot, np.asarray(config.features.points_m), feature_frame)
    except RobotModelError as e:
        raise ConfigError(str(e), file=file, key="features.frame") from e
    except VampcError as e:
        raise ConfigError(str(e), file=file, key="features") from e
    _check_log_size(
        config.simulation.duration_s,
        config.simulation.plant_rate_Hz,
        robot.n,
        features.dim,
        file=file,
    )
    try:
        s0 = features.features(q0)
    except VampcError as e:
        raise ConfigError(
            f"the features cannot be projected at the initial state: {e}",
            file=file,
            key="features.points_m",
        ) from e
    return features, s0


def _image_bounds(
    config: ScenarioConfig, k: int, s0: FloatArray, file: Path | None
) -> tuple[FloatArray, FloatArray]:
    """The image bounds of the k points, px, shape (2k,) each; the start must lie inside them."""
    cc = config.camera
    width, height = cc.resolution_px
    lower = np.asarray(cc.image_lower_px or (0.0, 0.0), dtype=float)
    upper = np.asarray(cc.image_upper_px or (float(width), float(height)), dtype=float)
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
    return image_lower, image_upper


def _build_environment(config: ScenarioConfig, file: Path | None) -> Environment:
    """The contact planes (Eq. 10)."""
    try:
        return Environment(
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


def _build_references(
    config: ScenarioConfig, robot: RobotModel, q0: FloatArray, file: Path | None
) -> tuple[DesiredPath, ForceCommand]:
    """The desired path (Eq. 31; its orientation: ``trajectory.rpy_rad`` or the tool's at q0)
    and the force command; ``metrics.approach_phase`` must name one of the path's phases."""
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
    return path_reference, force_command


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
    return scenario_from_mapping(data, file)


def scenario_from_mapping(data: Any, file: Path) -> Scenario:
    """Validate a scenario mapping (parsed YAML) and build it.

    Args:
        data: The mapping.
        file: The file it came from (named in error messages); relative paths in it (the URDF)
            resolve from its folder.

    Raises:
        ConfigError: For unknown keys, wrong types or inconsistent values, naming ``file`` and
            the key.
    """
    return scenario_from_config(parse_scenario_dict(data, file=file), file.resolve())
