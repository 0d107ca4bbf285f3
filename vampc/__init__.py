"""vampc: vision/force model predictive control of robot manipulators.

The public API is importable from here; heavy modules (Pinocchio, ProxSuite, pydantic) load on
first use of a name, so ``import vampc`` stays fast::

    import vampc
    scenario = vampc.load_scenario("scenarios/two_link_paper.yaml")
    log = vampc.simulate(scenario, "proposed")
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from vampc.errors import (
    CameraError,
    ConfigError,
    ContactError,
    ControllerError,
    RobotModelError,
    SimulationError,
    SolverError,
    VampcError,
)

if TYPE_CHECKING:
    from vampc.analysis.metrics import compute_metrics
    from vampc.controllers.base import (
        Controller,
        ControllerContext,
        ControlOutput,
        Observation,
        controller_names,
        make_controller,
        register_controller,
    )
    from vampc.controllers.mpc.problem import MPCStage
    from vampc.model.camera import CameraIntrinsics, PinholeCamera
    from vampc.model.contact import ContactPlane, Environment
    from vampc.model.features import PointFeatures
    from vampc.model.references import DesiredPath, ForceCommand, PathPhase
    from vampc.model.robot import JointLimits, RobotModel
    from vampc.scenario.load import Scenario, load_scenario
    from vampc.sim.log import Log
    from vampc.sim.loop import build_controller, simulate
    from vampc.sim.sensors import ForceSensor

__version__ = "0.1.0"

#: Public name -> module that defines it (imported on first access).
_LAZY: dict[str, str] = {
    "CameraIntrinsics": "vampc.model.camera",
    "PinholeCamera": "vampc.model.camera",
    "PointFeatures": "vampc.model.features",
    "ContactPlane": "vampc.model.contact",
    "Environment": "vampc.model.contact",
    "ForceSensor": "vampc.sim.sensors",
    "ControlOutput": "vampc.controllers.base",
    "Controller": "vampc.controllers.base",
    "ControllerContext": "vampc.controllers.base",
    "Observation": "vampc.controllers.base",
    "controller_names": "vampc.controllers.base",
    "make_controller": "vampc.controllers.base",
    "register_controller": "vampc.controllers.base",
    "MPCStage": "vampc.controllers.mpc.problem",
    "compute_metrics": "vampc.analysis.metrics",
    "DesiredPath": "vampc.model.references",
    "ForceCommand": "vampc.model.references",
    "PathPhase": "vampc.model.references",
    "JointLimits": "vampc.model.robot",
    "RobotModel": "vampc.model.robot",
    "Scenario": "vampc.scenario.load",
    "load_scenario": "vampc.scenario.load",
    "Log": "vampc.sim.log",
    "build_controller": "vampc.sim.loop",
    "simulate": "vampc.sim.loop",
}

__all__ = [
    "CameraError",
    "CameraIntrinsics",
    "ConfigError",
    "ContactError",
    "ContactPlane",
    "ControlOutput",
    "Controller",
    "ControllerContext",
    "ControllerError",
    "DesiredPath",
    "Environment",
    "ForceCommand",
    "ForceSensor",
    "JointLimits",
    "Log",
    "MPCStage",
    "Observation",
    "PathPhase",
    "PinholeCamera",
    "PointFeatures",
    "RobotModel",
    "RobotModelError",
    "Scenario",
    "SimulationError",
    "SolverError",
    "VampcError",
    "__version__",
    "build_controller",
    "compute_metrics",
    "controller_names",
    "load_scenario",
    "make_controller",
    "register_controller",
    "simulate",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'vampc' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
