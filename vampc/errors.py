"""The one exception hierarchy of vampc.

Every error that vampc raises on purpose derives from :class:`VampcError`. The command line maps
it to exit code 2 with a one-line message; anything else is an internal error (exit code 1).
Errors from Pinocchio, ProxSuite, CasADi or YAML are wrapped with ``raise ... from e`` so that the
original traceback stays available under ``--debug``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = [
    "CameraError",
    "ConfigError",
    "ContactError",
    "ControllerError",
    "RobotModelError",
    "SimulationError",
    "SolverError",
    "VampcError",
]


class VampcError(Exception):
    """Base class of every error vampc raises on purpose (bad input, infeasible set-up, ...)."""


class ConfigError(VampcError):
    """A scenario or configuration value is missing, unknown, of the wrong type or out of range.

    Attributes:
        file: The scenario file the value came from, if any.
        key: Dotted path of the offending key (``camera.frame_rate_Hz``), if any.
        value: The offending value, if any.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | Path | None = None,
        key: str | None = None,
        value: Any = None,
    ) -> None:
        self.file = None if file is None else Path(file)
        self.key = key
        self.value = value
        self.reason = message
        parts = []
        if self.file is not None:
            parts.append(str(self.file))
        if key:
            parts.append(f"key '{key}'")
        prefix = ": ".join(parts)
        super().__init__(f"{prefix}: {message}" if prefix else message)


class RobotModelError(VampcError):
    """A URDF cannot be loaded, a frame or joint is missing, or a state has the wrong shape.

    Attributes:
        source: The URDF path or robot name involved, if any.
        argument: The argument of :meth:`~vampc.model.robot.RobotModel.from_urdf` at fault, if
            known: ``"urdf_path"`` (the file itself), ``"ee_frame"``, ``"active_joints"``,
            ``"locked_q"``, ``"gravity_world"`` or ``"limits.<key>"`` (``limits.torque_limit_Nm``).
            The scenario loader maps it onto the scenario key (``robot.urdf``, ...).
    """

    def __init__(
        self, message: str, *, source: str | Path | None = None, argument: str | None = None
    ) -> None:
        self.source = None if source is None else str(source)
        self.argument = argument
        self.reason = message
        super().__init__(f"{self.source}: {message}" if self.source else message)


class CameraError(VampcError):
    """A camera is mis-configured, or a point lies behind the camera (depth <= 0).

    Attributes:
        depths_m: The offending depths, if the error is about depth.
    """

    def __init__(self, message: str, *, depths_m: Any = None) -> None:
        self.depths_m = depths_m
        super().__init__(message)


class ContactError(VampcError):
    """An environment or force sensor is mis-configured (zero normal, negative stiffness, ...)."""


class ControllerError(VampcError):
    """A controller name is unknown, or a controller cannot run on the given robot or scenario."""


class SolverError(VampcError):
    """An optimisation solver failed in a way the controller cannot recover from.

    Attributes:
        status: The solver's own status string or code.
    """

    def __init__(self, message: str, *, status: Any = None) -> None:
        self.status = status
        super().__init__(message)


class SimulationError(VampcError):
    """The simulation diverged (non-finite state) or was asked for something impossible.

    Attributes:
        time_s: Simulated time at which the problem occurred, if known.
    """

    def __init__(self, message: str, *, time_s: float | None = None) -> None:
        self.time_s = time_s
        super().__init__(f"t = {time_s:.4f} s: {message}" if time_s is not None else message)
