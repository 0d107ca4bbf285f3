"""The scenario schema: typed, frozen dataclasses that a scenario YAML file maps onto.

Every field has its unit in its name. Unknown keys and wrong types are refused with a
:class:`~vampc.errors.ConfigError` naming the file and the dotted key. `docs/scenarios.md` is
generated from these classes (``python -m vampc.scenario.schema``) and a test keeps it in step.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic.dataclasses import dataclass
from pydantic.fields import FieldInfo

from vampc.errors import ConfigError
from vampc.params import (
    FiniteNum,
    Fraction,
    Int,
    NonNegativeInt,
    NonNegativeNum,
    Num,
    PositiveNum,
    PositiveOrInfNum,
    config_error,
    nested_dataclass,
)

__all__ = [
    "CameraConfig",
    "CameraFaultsConfig",
    "ControllerCameraConfig",
    "ControllerEnvironmentConfig",
    "ControllerModelConfig",
    "ControllerRobotConfig",
    "ControllerSelection",
    "EnvironmentConfig",
    "EyeInHandConfig",
    "EyeToHandConfig",
    "FaultWindowConfig",
    "FaultsConfig",
    "FeatureOcclusionConfig",
    "FeaturesConfig",
    "ForceCommandConfig",
    "ForceSegmentConfig",
    "ForceSensorConfig",
    "InitialStateConfig",
    "MetricsConfig",
    "PhaseConfig",
    "PlaneConfig",
    "RobotConfig",
    "SafetyConfig",
    "ScenarioConfig",
    "SimulationConfig",
    "TrajectoryConfig",
    "parse_scenario_dict",
    "schema_markdown",
]

_CONFIG = ConfigDict(extra="forbid")

Vec3 = tuple[FiniteNum, FiniteNum, FiniteNum]
#: A limit per joint, or one for all: > 0, ``.inf`` for none.
PositiveLimits = PositiveOrInfNum | list[PositiveOrInfNum]
#: A position limit per joint, or one for all: a number, ``.inf``/``-.inf`` for none.
PositionLimits = Num | list[Num]


def _frozen(cls: type) -> Any:
    return dataclass(frozen=True, config=_CONFIG)(cls)


def _end_after_start(value: float, info: ValidationInfo) -> float:
    """``end_s`` of a time interval must come after its ``start_s`` (the one check of phases,
    force segments and fault windows)."""
    start = info.data.get("start_s")
    if start is not None and not value > start:
        raise ValueError(f"must be after start_s = {start}, got {value}")
    return value


@_frozen
class RobotConfig:
    """The robot: a URDF (path relative to the scenario file) or an example-robot-data name.

    Attributes:
        urdf: URDF path, relative to the scenario file (exactly one of urdf/example_robot_data).
        example_robot_data: Name of a robot shipped by example-robot-data (``ur5``, ``panda``).
        ee_frame: End-effector frame (a URDF link or fixed-joint frame); default per robot.
        gravity_m_s2: Gravity vector in the world frame, m/s^2 (finite).
        active_joints: Joints the controller actuates; the others are locked at ``locked_q_rad``.
        locked_q_rad: Positions of the locked joints, rad (default 0; finite).
        torque_limit_Nm: Symmetric torque limit(s), N m (scalar or per joint, > 0, ``.inf``:
            none); default URDF.
        velocity_limit_rad_s: Symmetric velocity limit(s), rad/s (> 0, ``.inf``: none); default
            URDF.
        position_lower_rad: Lower position limit(s), rad (``-.inf``: none); default URDF.
        position_upper_rad: Upper position limit(s), rad (``.inf``: none); default URDF.
        acceleration_limit_rad_s2: Symmetric joint acceleration limit(s), rad/s^2 (> 0,
            ``.inf``: none).
    """

    urdf: str | None = None
    example_robot_data: str | None = None
    ee_frame: str | None = None
    gravity_m_s2: Vec3 = (0.0, 0.0, -9.81)
    active_joints: list[str] | None = None
    locked_q_rad: dict[str, FiniteNum] = Field(default_factory=dict)
    torque_limit_Nm: PositiveLimits | None = None
    velocity_limit_rad_s: PositiveLimits | None = None
    position_lower_rad: PositionLimits | None = None
    position_upper_rad: PositionLimits | None = None
    acceleration_limit_rad_s2: PositiveLimits = math.inf

    @model_validator(mode="after")
    def _one_source(self) -> RobotConfig:
        if (self.urdf is None) == (self.example_robot_data is None):
            raise ValueError("give exactly one of 'urdf' (a path) or 'example_robot_data' (a name)")
        return self


@_frozen
class InitialStateConfig:
    """Initial joint state, checked at load against the joint limits and the image.

    Attributes:
        q_rad: Joint positions, rad (length n; within the position limits, the features in
            front of the camera and inside the image bounds).
        dq_rad_s: Joint velocities, rad/s (length n; default zeros; within the velocity limits).
    """

    q_rad: list[FiniteNum]
    dq_rad_s: list[FiniteNum] | None = None


@_frozen
class EyeToHandConfig:
    """A camera fixed in the world.

    Attributes:
        position_world_m: Camera optical centre in the world frame, m.
        rpy_rad: Roll-pitch-yaw of the camera frame (z optical axis, x right, y down) in the
            world, rad (rotation = Rz(yaw) Ry(pitch) Rx(roll)).
    """

    position_world_m: Vec3
    rpy_rad: Vec3 = (0.0, 0.0, 0.0)


@_frozen
class EyeInHandConfig:
    """A camera attached to a robot frame.

    Attributes:
        frame: Robot frame the camera is mounted on.
        position_m: Camera optical centre in that frame, m.
        rpy_rad: Roll-pitch-yaw of the camera frame relative to the mount frame, rad.
    """

    frame: str
    position_m: Vec3 = (0.0, 0.0, 0.0)
    rpy_rad: Vec3 = (0.0, 0.0, 0.0)


@_frozen
class CameraConfig:
    """A pinhole camera (Eq. 2).

    Give the focal length either in pixels (``fx_px``/``fy_px``) or in mm with the pixel
    density (``focal_length_mm`` and ``pixels_per_mm``).

    Attributes:
        resolution_px: Image width and height, px.
        fx_px: Horizontal focal length, px.
        fy_px: Vertical focal length, px (default fx_px).
        focal_length_mm: Focal length, mm.
        pixels_per_mm: Pixel density on the sensor, px/mm.
        principal_point_px: Principal point (c_x, c_y), px; default the image centre.
        frame_rate_Hz: Camera frame rate, Hz (at most ``simulation.plant_rate_Hz``).
        pixel_noise_std_px: Standard deviation of Gaussian pixel noise, px (seeded).
        image_lower_px: Lower image bound (u, v) for the constraints, px; default (0, 0).
        image_upper_px: Upper image bound (u, v), px (above the lower one); default the
            resolution.
        eye_to_hand: Pose of a fixed camera (exactly one of eye_to_hand/eye_in_hand).
        eye_in_hand: Mount of a camera on the robot.
    """

    resolution_px: tuple[Int, Int]
    fx_px: PositiveNum | None = None
    fy_px: PositiveNum | None = None
    focal_length_mm: PositiveNum | None = None
    pixels_per_mm: PositiveNum | None = None
    principal_point_px: tuple[FiniteNum, FiniteNum] | None = None
    frame_rate_Hz: PositiveNum = 50.0
    pixel_noise_std_px: NonNegativeNum = 0.0
    image_lower_px: tuple[FiniteNum, FiniteNum] | None = None
    image_upper_px: tuple[FiniteNum, FiniteNum] | None = None
    eye_to_hand: EyeToHandConfig | None = None
    eye_in_hand: EyeInHandConfig | None = None

    @model_validator(mode="after")
    def _check(self) -> CameraConfig:
        if (self.eye_to_hand is None) == (self.eye_in_hand is None):
            raise ValueError("give exactly one of 'eye_to_hand' or 'eye_in_hand'")
        px = self.fx_px is not None
        mm = self.focal_length_mm is not None or self.pixels_per_mm is not None
        if px == mm:
            raise ValueError(
                "give the focal length either as 'fx_px' (and optionally 'fy_px') or as "
                "'focal_length_mm' with 'pixels_per_mm'"
            )
        if mm and (self.focal_length_mm is None or self.pixels_per_mm is None):
            raise ValueError("'focal_length_mm' needs 'pixels_per_mm' and vice versa")
        return self

    @field_validator("image_upper_px")
    @classmethod
    def _image_bounds(
        cls, value: tuple[float, float] | None, info: ValidationInfo
    ) -> tuple[float, float] | None:
        lower = info.data.get("image_lower_px") or (0.0, 0.0)
        if value is not None and not (value[0] > lower[0] and value[1] > lower[1]):
            raise ValueError(
                f"must exceed image_lower_px = {list(lower)} in u and v, got {list(value)}"
            )
        return value

    @field_validator("resolution_px")
    @classmethod
    def _resolution(cls, value: tuple[Int, Int]) -> tuple[Int, Int]:
        if min(value) <= 0:
            raise ValueError(f"the resolution must be positive, got {value}")
        return value


@_frozen
class FeaturesConfig:
    """Point features.

    Attributes:
        frame: Frame the points are fixed in: a robot frame (default: the end effector) or
            ``world`` (e.g. a target seen by an eye-in-hand camera).
        points_m: Point coordinates in that frame, m, one [x, y, z] per point.
    """

    points_m: list[Vec3]
    frame: str | None = None

    @model_validator(mode="after")
    def _check(self) -> FeaturesConfig:
        if not self.points_m:
            raise ValueError("points_m needs at least one point")
        return self


@_frozen
class PlaneConfig:
    """A unilateral spring-damper contact plane (Eq. 10 with K_M neglected).

    Attributes:
        point_world_m: A point on the plane, world frame, m.
        normal_world: Normal pointing out of the surface into free space (normalised).
        stiffness_N_per_m: K_S, N/m (>= 0).
        damping_Ns_per_m: K_D, N s/m (>= 0).
        friction: Coulomb friction coefficient mu (>= 0; 0: frictionless). Only the MuJoCo
            plant (``simulation.engine: mujoco``) models friction; a nonzero value with the
            Pinocchio plant is refused.
    """

    point_world_m: Vec3
    normal_world: Vec3
    stiffness_N_per_m: NonNegativeNum
    damping_Ns_per_m: NonNegativeNum = 0.0
    friction: NonNegativeNum = 0.0


@_frozen
class EnvironmentConfig:
    """The contact environment.

    Attributes:
        planes: Contact planes (may be empty: free space).
    """

    planes: list[PlaneConfig] = Field(default_factory=list)


@_frozen
class ControllerRobotConfig:
    """The controller's robot model (the plant keeps ``robot:``); default: the plant's.

    Attributes:
        urdf: Another URDF for the controller's model, relative to the scenario file like
            ``robot.urdf``; built with the same ``robot.*`` keys (end effector, active and
            locked joints, gravity) and it must have the same joints (names, n). Default
            (null): the plant's URDF.
        link_mass_scale: Factor on every link's mass in the controller's model (> 0; 1: none);
            the centres of mass stay.
        link_inertia_scale: Factor on every link's rotational inertia about its centre of mass
            in the controller's model (> 0; 1: none). With both factors equal to s, M(q) scales
            by s; G(q) scales by ``link_mass_scale``.
    """

    urdf: str | None = None
    link_mass_scale: PositiveNum = 1.0
    link_inertia_scale: PositiveNum = 1.0


@_frozen
class ControllerEnvironmentConfig:
    """The controller's model of the contact planes (the plant keeps ``environment:``).

    Attributes:
        plane_offset_m: Shift of every modelled plane along its own normal, m (finite; 0:
            none). Positive moves the modelled surface toward free space: the controller
            expects contact that much earlier than the true wall.
        plane_normal_tilt_rad: Rotation vector (axis times angle, world frame) applied to every
            modelled normal, rad (about the shifted plane point; its norm below pi/2; zero:
            none).
        stiffness_scale: Factor on every modelled plane's stiffness K_S (> 0; 1: none).
    """

    plane_offset_m: FiniteNum = 0.0
    plane_normal_tilt_rad: Vec3 = (0.0, 0.0, 0.0)
    stiffness_scale: PositiveNum = 1.0

    @field_validator("plane_normal_tilt_rad")
    @classmethod
    def _small_tilt(cls, value: tuple[float, float, float]) -> tuple[float, float, float]:
        if not math.hypot(*value) < math.pi / 2:
            raise ValueError(f"the tilt angle must be below pi/2 rad, got {math.hypot(*value):g}")
        return value


@_frozen
class ControllerCameraConfig:
    """The controller's camera model (the camera sensor keeps ``camera:``).

    Attributes:
        focal_length_scale: Factor on both focal lengths fx, fy (> 0; 1: none).
        principal_point_offset_px: (du, dv) added to the principal point (c_x, c_y), px.
        position_offset_m: Added to the camera's position, m: in the world for
            ``eye_to_hand``, in the mount frame for ``eye_in_hand``.
        rpy_offset_rad: Roll-pitch-yaw of a rotation composed on the right of the camera's
            orientation (about the camera's own axes: x right, y down, z optical), rad:
            ``R_model = R_true Rz(yaw) Ry(pitch) Rx(roll)``.
    """

    focal_length_scale: PositiveNum = 1.0
    principal_point_offset_px: tuple[FiniteNum, FiniteNum] = (0.0, 0.0)
    position_offset_m: Vec3 = (0.0, 0.0, 0.0)
    rpy_offset_rad: Vec3 = (0.0, 0.0, 0.0)


@_frozen
class ControllerModelConfig:
    """Model mismatch: the controller's own robot, environment and camera models.

    The plant, the sensors, s_d (the desired path seen by the true camera) and the metrics stay
    the truth; every controller (and the safety supervisor) gets these models instead. Default:
    no mismatch (the controller shares the truth's models, bit for bit).

    Attributes:
        robot: The controller's robot (another URDF, scaled link masses and inertias).
        environment: The controller's contact planes (offset, tilt, stiffness).
        camera: The controller's camera (intrinsics and pose errors).
    """

    robot: ControllerRobotConfig = Field(default_factory=ControllerRobotConfig)
    environment: ControllerEnvironmentConfig = Field(default_factory=ControllerEnvironmentConfig)
    camera: ControllerCameraConfig = Field(default_factory=ControllerCameraConfig)

    def summary(self) -> dict[str, dict[str, Any]]:
        """The keys that differ from their defaults, by section (``{}``: no mismatch).

        Returns:
            ``{section: {key: value}}`` with vectors as lists (JSON-ready), e.g.
            ``{"camera": {"focal_length_scale": 1.05}}``.
        """
        out: dict[str, dict[str, Any]] = {}
        # A pydantic dataclass made by ``_frozen``, which mypy does not see as a dataclass.
        for section in dataclasses.fields(typing.cast(Any, self)):
            part = getattr(self, section.name)
            changed = {
                f.name: list(value) if isinstance(value, tuple) else value
                for f in dataclasses.fields(part)
                if (value := getattr(part, f.name)) != _default_of(f)
            }
            if changed:
                out[section.name] = changed
        return out


def _default_of(field: dataclasses.Field[Any]) -> Any:
    """The default value of a config field (plain or pydantic ``Field(default=...)``)."""
    default = field.default
    return default.default if isinstance(default, FieldInfo) else default


@_frozen
class ForceSensorConfig:
    """The end-effector force sensor.

    Attributes:
        rate_Hz: Sample rate, Hz (at most ``simulation.plant_rate_Hz``).
        noise_std_N: Standard deviation of Gaussian noise per axis, N (seeded).
        bias_N: Constant bias, world frame, N.
    """

    rate_Hz: PositiveNum = 1000.0
    noise_std_N: NonNegativeNum = 0.0
    bias_N: Vec3 = (0.0, 0.0, 0.0)


@_frozen
class PhaseConfig:
    """One phase of the desired end-effector path.

    Attributes:
        name: Phase name (``approach`` is used for the convergence metric).
        kind: ``hold`` (stay at from_m), ``linear`` or ``min_jerk`` (from_m to to_m).
        start_s: Phase start, s (>= 0).
        end_s: Phase end, s (after start_s).
        from_m: Start position, world frame, m.
        to_m: End position, world frame, m (default from_m).
    """

    name: str
    kind: Literal["hold", "linear", "min_jerk"]
    start_s: NonNegativeNum
    end_s: PositiveNum
    from_m: Vec3
    to_m: Vec3 | None = None

    _after_start = field_validator("end_s")(_end_after_start)


@_frozen
class TrajectoryConfig:
    """The desired end-effector path (Eq. 31); its image is s_d (the "virtual camera").

    Attributes:
        phases: Contiguous phases, in time order.
        rpy_rad: Desired end-effector orientation (roll-pitch-yaw in the world), rad; default
            the initial orientation (only matters with several feature points).
    """

    phases: list[PhaseConfig]
    rpy_rad: Vec3 | None = None


@_frozen
class ForceSegmentConfig:
    """A constant force command over an interval.

    Attributes:
        start_s: Segment start, s (>= 0).
        end_s: Segment end, s (after start_s).
        force_N: Commanded normal force, N (>= 0).
    """

    start_s: NonNegativeNum
    end_s: PositiveNum
    force_N: NonNegativeNum

    _after_start = field_validator("end_s")(_end_after_start)


@_frozen
class ForceCommandConfig:
    """The force command profile F_d(t).

    Attributes:
        direction_world: Direction in which the tool pushes, world frame (normalised).
        segments: Piecewise-constant command segments.
        ramp_s: Linear ramp at each segment start and end, s (>= 0).
    """

    direction_world: Vec3 = (1.0, 0.0, 0.0)
    segments: list[ForceSegmentConfig] = Field(default_factory=list)
    ramp_s: NonNegativeNum = 0.0


@_frozen
class ControllerSelection:
    """Which controller runs, and the parameters of each controller.

    Attributes:
        name: Controller run by ``vampc run`` unless ``--controller`` says otherwise.
        params: Parameters per controller name (see each controller's ``Params``; those of
            ``proposed``/``classical`` nest ``admittance`` and ``sqp``, docs/mpc.md; e.g.
            ``sqp.deadline_ms``, the MPC solve's budget per step, ms of the solver thread's CPU
            time, default ``null``: none).
    """

    name: str = "ibvs"
    params: dict[str, dict[str, Any]] = Field(default_factory=dict)


@_frozen
class SimulationConfig:
    """The simulation.

    Attributes:
        duration_s: Simulated duration, s (the log, ``duration_s * plant_rate_Hz`` rows, must
            fit the memory budget of ``vampc.scenario.load.LOG_MEMORY_BUDGET_BYTES``).
        plant_rate_Hz: Plant integration and joint-sensor rate, Hz (at least the camera, force
            sensor and controller rates).
        seed: Seed of every random number generator (noise), an integer >= 0, for bit-for-bit
            reproducible runs.
        engine: The plant: ``pinocchio`` (the controller's own model with spring-damper planes,
            Section 5.2) or ``mujoco`` (the URDF in MuJoCo, its contact solver and friction;
            needs the ``mujoco`` extra, docs/theory.md).
    """

    duration_s: PositiveNum = 5.0
    plant_rate_Hz: PositiveNum = 1000.0
    seed: NonNegativeInt = 0
    engine: Literal["pinocchio", "mujoco"] = "pinocchio"


@_frozen
class MetricsConfig:
    """Metric settings.

    Attributes:
        convergence_tolerance_px: Image error (largest per-point pixel distance to s_d) under
            which the approach counts as converged, px (> 0).
        approach_phase: Name of the path phase in which convergence is measured.
        settle_window_s: Length of the end of each force segment over which
            ``settled_force_error_N`` averages F - F_d, s (> 0; the whole segment if shorter).
        settle_window_lead_s: The window ends this long before the segment's end, s (>= 0): a
            controller that keeps F <= F_d(t) + delta_f through a step down of F_d must unload
            before it (the MPC's force rows see the step up to one prediction interval, 0.1 s,
            ahead), which is the release, not the settled force.
        release_force_N: True force under which the tool counts as released after a segment
            whose command returns to 0 (``release_time_s``), N (> 0).
    """

    convergence_tolerance_px: PositiveNum = 5.0
    approach_phase: str = "approach"
    settle_window_s: PositiveNum = 1.0
    settle_window_lead_s: NonNegativeNum = 0.2
    release_force_N: PositiveNum = 0.1


@_frozen
class FaultWindowConfig:
    """A time window ``[start_s, end_s)`` in which a fault is active.

    Attributes:
        start_s: Window start, s (>= 0).
        end_s: Window end, s (> start_s; the window excludes it).
    """

    start_s: NonNegativeNum
    end_s: NonNegativeNum

    _after_start = field_validator("end_s")(_end_after_start)


@_frozen
class CameraFaultsConfig:
    """Camera faults: dropped frames and latency (the first frame, at t = 0, always arrives).

    Attributes:
        drop_probability: Probability that a frame is dropped (never delivered), drawn per
            frame from a generator seeded with ``simulation.seed + 2``; 0: none.
        drop_windows: Windows in which every frame taken is dropped.
        latency_s: Delay between a frame's capture and its delivery to the controller, s (the
            observation carries the capture time and the image of then); 0: none.
    """

    drop_probability: Fraction = 0.0
    drop_windows: list[FaultWindowConfig] = Field(default_factory=list)
    latency_s: NonNegativeNum = 0.0


@_frozen
class FeatureOcclusionConfig(FaultWindowConfig):
    """One feature point hidden from the camera over a time window ``[start_s, end_s)``.

    Attributes:
        start_s: Occlusion start, s (>= 0).
        end_s: Occlusion end, s (> start_s; the window excludes it).
        point: Index of the point in ``features.points_m`` (0-based).
    """

    point: NonNegativeInt


@_frozen
class FaultsConfig:
    """Injected sensor faults (docs/reliability.md, "Faults"); default: none.

    A feature point that leaves the image ``[0, width] x [0, height]`` is lost in every run,
    faults or not.

    Attributes:
        camera: Frame drops and latency.
        feature_occlusions: Feature points hidden over time windows (lost while hidden).
        force_sensor_dropouts: Windows in which the force sensor delivers no new sample (the
            last one is held and flagged stale).
    """

    camera: CameraFaultsConfig = Field(default_factory=CameraFaultsConfig)
    feature_occlusions: list[FeatureOcclusionConfig] = Field(default_factory=list)
    force_sensor_dropouts: list[FaultWindowConfig] = Field(default_factory=list)


@_frozen
class SafetyConfig:
    """The safe set and the controlled stop (:mod:`vampc.controllers.safety`).

    Outside the safe set (a joint beyond its position or velocity limit, the measured force
    above ``force_limit_N``, a lost feature point, a force sensor stale for longer than
    ``force_stale_limit_s``) every controller is replaced by the controlled stop: brake to rest
    within the torque limits, then hold with gravity compensation and no force feed-forward.

    Attributes:
        force_limit_N: Largest measured contact force magnitude, N; default (null)
            ``max(200 N, 20 max F_d)``, a sensor-protection bound above the baselines' impact
            peaks (the paper's classical MPC peaks at 110 N).
        force_stale_limit_s: Longest tolerated force-sensor dropout, s.
        brake_rate_per_s: Braking gain k: the stop commands ``ddq = -k dq``, its torque clipped
            to the torque limits, 1/s.
    """

    force_limit_N: PositiveNum | None = None
    force_stale_limit_s: NonNegativeNum = 0.1
    brake_rate_per_s: PositiveNum = 10.0


@_frozen
class ScenarioConfig:
    """A whole scenario.

    Attributes:
        name: Short name.
        description: One line shown by ``vampc scenarios``.
        robot: The robot.
        initial_state: Initial joint state.
        camera: The camera.
        features: Feature points.
        environment: Contact planes.
        force_sensor: Force sensor.
        trajectory: Desired path.
        force_command: Force command profile.
        controller: Controller selection and parameters.
        simulation: Duration, rates, seed.
        metrics: Metric settings.
        faults: Injected sensor faults (default: none).
        safety: The safe set and the controlled stop.
        controller_model: Model mismatch: the controller's own models (default: none).
    """

    robot: RobotConfig
    initial_state: InitialStateConfig
    camera: CameraConfig
    features: FeaturesConfig
    trajectory: TrajectoryConfig
    name: str = "scenario"
    description: str = ""
    environment: EnvironmentConfig = Field(default_factory=EnvironmentConfig)
    force_sensor: ForceSensorConfig = Field(default_factory=ForceSensorConfig)
    force_command: ForceCommandConfig = Field(default_factory=ForceCommandConfig)
    controller: ControllerSelection = Field(default_factory=ControllerSelection)
    simulation: SimulationConfig = Field(default_factory=SimulationConfig)
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)
    faults: FaultsConfig = Field(default_factory=FaultsConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    controller_model: ControllerModelConfig = Field(default_factory=ControllerModelConfig)


def parse_scenario_dict(data: Any, *, file: str | Path | None = None) -> ScenarioConfig:
    """Validate a parsed YAML mapping into a :class:`ScenarioConfig`.

    Args:
        data: The mapping read from YAML.
        file: The scenario file (for error messages).

    Raises:
        ConfigError: Naming the file, the dotted key and what is expected.
    """
    if not isinstance(data, dict):
        raise ConfigError(
            f"a scenario must be a mapping of keys, got {type(data).__name__}", file=file
        )
    try:
        config = ScenarioConfig(**data)
    except ValidationError as e:
        raise config_error(e, ScenarioConfig, file=file, noun="key") from e
    _check_rates(config, file)
    _check_engine(config, file)
    return config


def _check_engine(config: ScenarioConfig, file: str | Path | None) -> None:
    """Friction needs the MuJoCo plant (the Pinocchio plant's planes are frictionless).

    Raises:
        ConfigError: Naming the first plane's ``friction`` key that is nonzero under
            ``simulation.engine: pinocchio``.
    """
    if config.simulation.engine == "mujoco":
        return
    for i, plane in enumerate(config.environment.planes):
        if plane.friction > 0.0:
            raise ConfigError(
                "friction needs the MuJoCo plant: set simulation.engine: mujoco, or friction: 0",
                file=file,
                key=f"environment.planes.{i}.friction",
                value=plane.friction,
            )


def _check_rates(config: ScenarioConfig, file: str | Path | None) -> None:
    """The plant (and its sensor sampling) runs at least as fast as the camera, the force sensor
    and every controller rate given in ``controller.params`` (they are sampled at plant steps).

    Raises:
        ConfigError: Naming ``simulation.plant_rate_Hz`` (camera, force sensor) or the
            controller's ``rate_Hz`` key.
    """
    plant = config.simulation.plant_rate_Hz
    for key, rate in (
        ("camera.frame_rate_Hz", config.camera.frame_rate_Hz),
        ("force_sensor.rate_Hz", config.force_sensor.rate_Hz),
    ):
        if rate > plant:
            raise ConfigError(
                f"{plant:g} Hz is slower than {key} = {rate:g} Hz: the plant rate must be at "
                f"least the sensor rates; raise plant_rate_Hz or lower {key}",
                file=file,
                key="simulation.plant_rate_Hz",
                value=plant,
            )
    for name, params in config.controller.params.items():
        given = params.get("rate_Hz") if isinstance(params, dict) else None
        # Only a number is compared here; its type and range are the parameter class's.
        if isinstance(given, int | float) and not isinstance(given, bool) and given > plant:
            raise ConfigError(
                f"{given:g} Hz is faster than the plant (simulation.plant_rate_Hz = {plant:g} Hz): "
                "a controller runs at most at the plant rate; lower rate_Hz",
                file=file,
                key=f"controller.params.{name}.rate_Hz",
                value=given,
            )


def _type_name(tp: Any) -> str:
    """A readable name of a field type (``Num`` shows as ``float``)."""
    origin = typing.get_origin(tp)
    if origin is Annotated:
        return _type_name(typing.get_args(tp)[0])
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if origin is not None:
        args = ", ".join(_type_name(a) for a in typing.get_args(tp))
        return f"{getattr(origin, '__name__', str(origin))}[{args}]"
    if tp is type(None):
        return "None"
    return getattr(tp, "__name__", str(tp))


#: The "Model mismatch" section of docs/scenarios.md (after the generated tables).
_MODEL_MISMATCH_DOC = """
## Model mismatch

The plant stays the truth; the `controller_model:` section gives the controller its own models.
Without the section (or with every key at its default) the controller gets the true models
themselves, the same objects, and a run is the same bit for bit. `vampc.scenario.load.Scenario`
holds both: `robot`, `camera`, `point_features`, `environment` (the truth) and
`controller_robot`, `controller_camera`, `controller_features`, `controller_environment`
(the controller's; `vampc.model.mismatch` builds them). Every controller (`proposed`,
`classical`, `pvfc`, `ibvs`) gets the controller's models in its `ControllerContext`
(`vampc.sim.loop.controller_context`), and so does the safety supervisor's controlled stop
(its gravity compensation uses the controller's robot).

**What stays the truth:** the plant (`robot:`, `environment:`, with either engine); the sensors
(the camera sensor projects with the true `camera:`, the force sensor measures the true contact
force); the desired features s_d(t), the desired path seen by the *true* camera (the user
teaches the target in the real image); the joint, torque and acceleration limits and the image
bounds (specifications, not models: a `controller_model.robot.urdf` gets the truth's limits);
the metrics and the viewer. A force-sensor bias the controller does not know about is
`force_sensor.bias_N` (and its noise `force_sensor.noise_std_N`).

{table}

Notes:

- The MPC (`proposed`, `classical`) predicts the contact force with its own stiffness
  `controller.params.<name>.k_fm_N_per_m` (Eq. 23), not with the planes' stiffness; it uses the
  modelled planes for where the wall is (the penetration out of contact). `stiffness_scale`
  therefore changes no shipped controller's command today; a wall stiffer or softer than the
  MPC assumes is `k_fm_N_per_m` against the true `environment.planes.<i>.stiffness_N_per_m`.
- `solver: ipopt` rebuilds the robot from its URDF file and refuses a controller robot with
  scaled links (give the scaled robot as `controller_model.robot.urdf` instead).
- Bad values are refused at load with the file and the key, as everywhere (e.g.
  `key 'controller_model.robot.link_mass_scale': must be a finite number > 0, got 0.0`).
- Every run's `metrics.json` names the mismatch applied: `model_mismatch`, the keys that differ
  from their defaults by section (`{}`: none), e.g.
  `{"camera": {"focal_length_scale": 1.05}}`; a sweep's results have it as one text column
  (`camera.focal_length_scale=1.05`, `none` without a mismatch).
"""


def schema_markdown() -> str:
    """The scenario schema as Markdown (the body of docs/scenarios.md)."""
    lines = [
        "# Scenario schema",
        "",
        "Generated from `vampc/scenario/schema.py` by",
        "`python -m vampc.scenario.schema > docs/scenarios.md`;",
        "`tests/test_config.py` fails when this page and the code disagree.",
        "Every key has its unit in its name. Unknown keys are refused.",
        "",
    ]
    seen: set[type] = set()

    def walk(cls: Any, prefix: str) -> None:
        if cls in seen:
            return
        seen.add(cls)
        doc = (cls.__doc__ or "").strip().split("\n\n")
        attrs = _attribute_docs(cls.__doc__ or "")
        lines.append(f"## `{prefix or 'top level'}` ({cls.__name__})")
        lines.append("")
        lines.append(doc[0].replace("\n", " ").strip())
        lines.append("")
        lines.append("| key | type | default | meaning |")
        lines.append("|---|---|---|---|")
        hints = typing.get_type_hints(cls)
        children = []
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            factory = f.default.default_factory if isinstance(f.default, FieldInfo) else None
            if factory is not None:
                # The config's factories take no arguments (none uses pydantic's data-taking form).
                no_arg_factory = typing.cast("Callable[[], Any]", factory)
                default = (
                    "(see below)"
                    if dataclasses.is_dataclass(factory)
                    else f"`{no_arg_factory()!r}`"
                )
            elif isinstance(f.default, FieldInfo):
                default = f"`{f.default.default!r}`"
            elif f.default is not dataclasses.MISSING:
                default = f"`{f.default!r}`"
            else:
                default = "required"
            type_cell = _type_name(tp).replace("|", "\\|")
            lines.append(f"| `{f.name}` | `{type_cell}` | {default} | {attrs.get(f.name, '')} |")
            inner = nested_dataclass(tp)
            if dataclasses.is_dataclass(inner):
                children.append((inner, f"{prefix}.{f.name}" if prefix else f.name))
        lines.append("")
        for child, child_prefix in children:
            walk(child, child_prefix)

    walk(ScenarioConfig, "")
    mismatch_doc = _MODEL_MISMATCH_DOC.strip("\n").replace("{table}", _mismatch_table())
    lines += mismatch_doc.splitlines()
    # The robust force path's parameters of `proposed` (issue 8), from their classes. Imported
    # here only: the schema itself does not depend on the controllers (their parameters are
    # checked when the controller is built, vampc.controllers.base.parse_params).
    from vampc.controllers.disturbance_observer import DisturbanceObserverParams
    from vampc.controllers.force_estimation import ForceEstimationParams
    from vampc.controllers.force_reference import ForceReferenceParams
    from vampc.controllers.mpc.controller import MPCControllerParams
    from vampc.controllers.mpc.problem import MPCProgrammeParams

    lines += [
        "",
        "# Controller parameters of the robust force path",
        "",
        "Keys of `controller.params.proposed` (and of `classical`, where its defaults are null)",
        'beyond the paper (docs/theory.md, "Beyond the paper: the robust force path"); every',
        'other key of the MPC controllers is in docs/mpc.md, "Parameters". Top level:',
        "",
        "| key | default | meaning |",
        "|---|---|---|",
    ]
    top_docs = {
        **_attribute_docs(MPCProgrammeParams.__doc__ or ""),
        **_attribute_docs(MPCControllerParams.__doc__ or ""),
    }
    top_fields = {f.name: f for f in dataclasses.fields(typing.cast(Any, MPCControllerParams))}
    for name in _ROBUST_FORCE_TOP_LEVEL_KEYS:
        lines.append(f"| `{name}` | `{_default_of(top_fields[name])!r}` | {top_docs[name]} |")
    lines.append("")
    for cls, prefix in (
        (ForceEstimationParams, "controller.params.proposed.force_estimation"),
        (ForceReferenceParams, "controller.params.proposed.force_reference"),
        (DisturbanceObserverParams, "controller.params.proposed.disturbance_observer"),
    ):
        walk(cls, prefix)
    return "\n".join(lines).rstrip() + "\n"


#: Top-level keys of ``controller.params.proposed`` added by the robust force path (issue 8).
_ROBUST_FORCE_TOP_LEVEL_KEYS = (
    "contact_feedforward_margin_N",
    "feature_offset_time_constant_s",
    "force_margin_N",
    "force_unload_time_s",
    "torque_margin_beyond_first_Nm",
    "torque_slack_penalty_per_Nm",
)

#: The unit of a ``controller_model`` key, by the end of its name.
_UNITS = {"_m": "m", "_px": "px", "_rad": "rad", "_scale": "1 (a factor)", "urdf": "a path"}


def _mismatch_table() -> str:
    """Every ``controller_model`` key with its unit, default and meaning (a Markdown table)."""
    rows = ["| key | unit | default | meaning |", "|---|---|---|---|"]
    for section in dataclasses.fields(typing.cast(Any, ControllerModelConfig)):
        cls = nested_dataclass(typing.get_type_hints(ControllerModelConfig)[section.name])
        attrs = _attribute_docs(cls.__doc__ or "")
        for f in dataclasses.fields(cls):
            unit = next(u for end, u in _UNITS.items() if f.name.endswith(end))
            default = _default_of(f)
            shown = (
                "null"
                if default is None
                else repr(list(default) if isinstance(default, tuple) else default)
            )
            key = f"controller_model.{section.name}.{f.name}"
            rows.append(f"| `{key}` | {unit} | `{shown}` | {attrs.get(f.name, '')} |")
    return "\n".join(rows)


def _attribute_docs(doc: str) -> dict[str, str]:
    out: dict[str, str] = {}
    in_attrs = False
    current = None
    for raw in doc.splitlines():
        line = raw.strip()
        if line == "Attributes:":
            in_attrs = True
            continue
        if not in_attrs or not line:
            continue
        if ":" in line and not raw.startswith(" " * 12):
            name, _, text = line.partition(":")
            if name.isidentifier():
                current = name
                out[name] = text.strip()
                continue
        if current:
            out[current] += " " + line
    return out


if __name__ == "__main__":  # pragma: no cover
    # Import the module by name so that the classes are vampc.scenario.schema's, not __main__'s.
    from vampc.scenario.schema import schema_markdown as _schema_markdown

    print(_schema_markdown(), end="")
