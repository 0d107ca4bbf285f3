"""The controller interface: what a controller sees, what it returns, and the name registry.

A controller never touches the plant: it is built from a :class:`ControllerContext` (its own
models of the robot, camera features and environment, the limits and the references) and, at its
own rate, turns an :class:`Observation` (sensor readings) into a :class:`ControlOutput` (a
joint-torque command). The simulator applies actuator saturation after the controller, so the
torque a controller returns is the *commanded* torque, logged before saturation.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from vampc.errors import ConfigError, ControllerError
from vampc.params import config_error

if TYPE_CHECKING:
    from vampc.model.contact import Environment
    from vampc.model.features import PointFeatures
    from vampc.model.references import DesiredPath, ForceCommand
    from vampc.model.robot import RobotModel

__all__ = [
    "CONTROLLERS",
    "STOP_REQUEST",
    "ControlOutput",
    "Controller",
    "ControllerContext",
    "Observation",
    "controller_names",
    "make_controller",
    "parse_params",
    "register_controller",
]

FloatArray = NDArray[np.float64]

#: Key of ``ControlOutput.info`` by which a controller asks for the controlled stop: its value is
#: the reason (a string); the :class:`~vampc.controllers.safety.SafetySupervisor` latches the stop
#: at that call (docs/reliability.md, "The safe set and the controlled stop").
STOP_REQUEST = "stop_request"


@dataclass(frozen=True)
class Observation:
    """Everything a controller may read at one call (sensor readings and current references).

    Attributes:
        t_s: Simulated time, s.
        q: Measured joint positions, rad (or m for prismatic joints), shape (n,).
        dq: Measured joint velocities, rad/s, shape (n,).
        features_px: Last camera frame's feature pixels (u0, v0, u1, v1, ...), shape (2k,), held
            between frames.
        camera_time_s: Time at which that frame was taken, s.
        new_camera_frame: True on the first call after a new camera frame arrived.
        force_world_N: Measured force the tool exerts on the environment, world frame, N, (3,).
        desired_features_px: Desired features s_d(t), px, shape (2k,).
        desired_position_world: Desired end-effector position p_d(t), world frame, m, (3,).
        force_command_N: Commanded normal force F_d(t) along `force_direction_world`, N.
        force_direction_world: Unit direction of the force command, world frame, (3,).
        phase: Name of the current phase of the desired path.
        features_valid: Which feature points the last frame saw, shape (k,) (False: occluded
            or outside the image; its pixels in `features_px` are the last seen ones), or None
            if all were seen.
        camera_q: Joint positions at the capture of the last frame, rad, shape (n,) (the joint
            reading timestamped with the frame; differs from `q` under camera latency), or None
            (then `q` at the frame's arrival stands for it).
        force_valid: False while the force sensor is in a dropout (`force_world_N` is then the
            last sample, taken at `force_time_s`).
        force_time_s: Time of the force sample in `force_world_N`, s, or None if unknown.
    """

    t_s: float
    q: FloatArray
    dq: FloatArray
    features_px: FloatArray
    camera_time_s: float
    new_camera_frame: bool
    force_world_N: FloatArray
    desired_features_px: FloatArray
    desired_position_world: FloatArray
    force_command_N: float
    force_direction_world: FloatArray
    phase: str
    features_valid: NDArray[np.bool_] | None = None
    camera_q: FloatArray | None = None
    force_valid: bool = True
    force_time_s: float | None = None


@dataclass(frozen=True)
class ControlOutput:
    """What a controller returns at one call.

    Attributes:
        torque_Nm: Commanded joint torques, N m (before actuator saturation), shape (n,).
        reference_features_px: Reference features s_r the controller tracks (Eq. 18), px, or None
            for controllers without a separate reference (then s_r = s_d is logged).
        solve_ms: Wall time of the optimisation solve done at this call, ms, or None.
        info: Free-form diagnostics (solver status, iterations, active slacks, ...); the entry
            :data:`STOP_REQUEST` (a reason) asks the safety supervisor for the controlled stop.
    """

    torque_Nm: FloatArray
    reference_features_px: FloatArray | None = None
    solve_ms: float | None = None
    info: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ControllerContext:
    """The controller's own models and the limits and references it is given.

    These are models, not the plant: a controller reads the true state only through
    :class:`Observation`.

    Attributes:
        robot: The controller's robot model.
        features: The controller's camera/feature model (projection, J_s, drift).
        environment: The controller's model of the contact environment (planes, stiffness).
        path: The desired end-effector path.
        force_command: The force command profile.
        torque_limit_Nm: Symmetric actuator torque limit per joint, N m, shape (n,).
        acceleration_limit_rad_s2: Symmetric joint acceleration limit, rad/s^2, shape (n,).
        position_lower_rad: Joint position lower limits, rad, shape (n,).
        position_upper_rad: Joint position upper limits, rad, shape (n,).
        velocity_limit_rad_s: Symmetric joint velocity limits, rad/s, shape (n,).
        image_lower_px: Lower image bounds per feature coordinate, px, shape (2k,).
        image_upper_px: Upper image bounds per feature coordinate, px, shape (2k,).
        plant_rate_Hz: Rate of the plant and of the joint/force sensors, Hz.
        camera_rate_Hz: Rate of the camera, Hz.
        desired_features_at: Function t_s -> s_d(t), px, shape (2k,) (the "virtual camera" of
            Section 5.1 applied to the desired path).
        desired_features_at_times: Optional batched form of ``desired_features_at``: times
            (a sequence of s) -> s_d at each, px, a new array of shape (len(times), 2k), row
            ``i`` bit for bit ``desired_features_at(times[i])``; None: callers call
            ``desired_features_at`` per time.
    """

    robot: RobotModel
    features: PointFeatures
    environment: Environment
    path: DesiredPath
    force_command: ForceCommand
    torque_limit_Nm: FloatArray
    acceleration_limit_rad_s2: FloatArray
    position_lower_rad: FloatArray
    position_upper_rad: FloatArray
    velocity_limit_rad_s: FloatArray
    image_lower_px: FloatArray
    image_upper_px: FloatArray
    plant_rate_Hz: float
    camera_rate_Hz: float
    desired_features_at: Callable[[float], FloatArray]
    desired_features_at_times: Callable[[Sequence[float]], FloatArray] | None = None


P = TypeVar("P")


def parse_params(params_type: type[P], values: Mapping[str, Any] | None, *, where: str) -> P:
    """Build a controller's frozen parameter dataclass from a mapping, refusing unknown keys.

    A parameter class may list renamed keys in a class attribute ``MOVED_KEYS`` (old key ->
    new dotted place below ``where``); an old key is refused with a message naming its new
    place. The values themselves are checked by the class on construction
    (:func:`vampc.params.params_dataclass`).

    Args:
        params_type: A (frozen) dataclass type whose fields all have defaults.
        values: Mapping of field name to value, or None for all defaults.
        where: Dotted key prefix used in error messages (e.g. ``controller.params``).

    Returns:
        The parameter object.

    Raises:
        ConfigError: For a moved key (naming its new place), an unknown key (the message lists
            the known ones) or a bad value (the key is the dotted path below ``where``).
    """
    values = dict(values or {})
    moved: Mapping[str, str] = getattr(params_type, "MOVED_KEYS", {})
    for old in values:
        if old in moved:
            raise ConfigError(f"was moved: use {where}.{moved[old]}", key=f"{where}.{old}")
    known = [f.name for f in dataclasses.fields(params_type)]  # type: ignore[arg-type]
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ConfigError(
            f"unknown parameter(s) {', '.join(unknown)}; known: {', '.join(known)}",
            key=f"{where}.{unknown[0]}",
        )
    try:
        return params_type(**values)
    except ConfigError as e:
        key = f"{where}.{e.key}" if e.key else where
        raise ConfigError(e.reason, file=e.file, key=key, value=e.value) from e
    except ValidationError as e:  # a pydantic class not made with params_dataclass
        error = config_error(e, params_type)
        key = f"{where}.{error.key}" if error.key else where
        raise ConfigError(error.reason, key=key, value=error.value) from e
    except (TypeError, ValueError) as e:
        raise ConfigError(str(e), key=where) from e


class Controller(ABC):
    """Base class of every controller.

    Subclasses set the class attributes ``name`` (registry key) and ``Params`` (a frozen
    dataclass with defaults) and implement :meth:`step`. The simulator calls :meth:`step` at
    ``rate_Hz`` (at most the plant rate) and holds the torque in between.
    """

    name: ClassVar[str]
    Params: ClassVar[type]

    def __init__(self, context: ControllerContext, params: Any = None) -> None:
        self.context = context
        self.params = params if params is not None else self.Params()
        self.rate_Hz: float = context.plant_rate_Hz

    def reset(self) -> None:  # noqa: B027 - optional hook, empty by default
        """Forget internal state (integrators, warm starts) before a new run."""

    @abstractmethod
    def step(self, obs: Observation) -> ControlOutput:
        """Compute the torque command for one call.

        Args:
            obs: The current observation.

        Returns:
            The control output.
        """


CONTROLLERS: dict[str, type[Controller]] = {}

C = TypeVar("C", bound=type[Controller])


def register_controller(cls: C) -> C:
    """Class decorator adding a controller to the name registry."""
    CONTROLLERS[cls.name] = cls
    return cls


def _load_builtin_controllers() -> None:
    # Imported here, not at module import, so that `vampc.controllers.base` stays light.
    import importlib

    for module in _BUILTIN_CONTROLLER_MODULES:
        importlib.import_module(module)


_BUILTIN_CONTROLLER_MODULES = (
    "vampc.controllers.ibvs",
    "vampc.controllers.pvfc",
    "vampc.controllers.mpc.controller",
)


def controller_names() -> list[str]:
    """Names of all registered controllers, sorted."""
    _load_builtin_controllers()
    return sorted(CONTROLLERS)


def make_controller(
    name: str, context: ControllerContext, params: Mapping[str, Any] | None = None
) -> Controller:
    """Build a registered controller by name.

    Args:
        name: Registry name (``ibvs``, ``proposed``, ``classical``, ``pvfc``, ...).
        context: The controller's models, limits and references.
        params: Controller parameters (mapping onto the controller's ``Params``).

    Raises:
        ControllerError: For an unknown name (the message lists the known ones).
        ConfigError: For unknown or bad parameters, or parameters that do not fit the context
            (key ``controller.params.<key>``), e.g. a ``rate_Hz`` above the plant rate.
    """
    _load_builtin_controllers()
    if name not in CONTROLLERS:
        raise ControllerError(
            f"unknown controller '{name}'; choose one of: {', '.join(sorted(CONTROLLERS))}"
        )
    cls = CONTROLLERS[name]
    parsed: Any = parse_params(cls.Params, params, where="controller.params")
    rate = getattr(parsed, "rate_Hz", None)
    if rate is not None and rate > context.plant_rate_Hz:
        # Before the controller allocates anything for that rate (MPC force sub-steps).
        raise ConfigError(
            f"{rate:g} Hz is faster than the plant (simulation.plant_rate_Hz = "
            f"{context.plant_rate_Hz:g} Hz): a controller runs at most at the plant rate; "
            "lower rate_Hz",
            key="controller.params.rate_Hz",
            value=rate,
        )
    try:
        return cls(context, parsed)
    except ConfigError as e:
        # A parameter that does not fit the context (e.g. a torque margin above the limits).
        if e.file is not None or not e.key or e.key.startswith("controller."):
            raise
        raise ConfigError(e.reason, key=f"controller.params.{e.key}", value=e.value) from e
