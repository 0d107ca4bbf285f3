"""Fault schedules of the simulated sensors: camera frame drops and latency, feature occlusions,
force-sensor dropouts (the scenario's ``faults:`` section, docs/reliability.md "Faults").

A schedule only answers "is this fault active at time t / for this frame?"; the sensors of
:mod:`vampc.sim.sensors` apply it. Random frame drops are drawn from the schedule's own generator,
one uniform number per frame taken, in frame order, so that the same seed gives the same drops
whatever else the run does (pixel noise, other faults).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vampc.errors import ConfigError

if TYPE_CHECKING:
    from vampc.scenario.schema import FaultsConfig

__all__ = [
    "CameraFaults",
    "FeatureOcclusion",
    "ForceSensorFaults",
    "FrameDrops",
    "TimeWindow",
    "camera_faults_from_config",
    "force_sensor_faults_from_config",
]


@dataclass(frozen=True)
class TimeWindow:
    """A time window ``[start_s, end_s)``.

    Attributes:
        start_s: Start, s.
        end_s: End, s (excluded; > start_s).
    """

    start_s: float
    end_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_s) and math.isfinite(self.end_s)):
            raise ConfigError(f"a fault window needs finite times, got {self}")
        if not self.end_s > self.start_s:
            raise ConfigError(f"a fault window needs end_s > start_s, got {self}")

    def contains(self, t_s: float) -> bool:
        """True if ``start_s <= t_s < end_s``."""
        return self.start_s <= t_s < self.end_s


def _in_any(windows: tuple[TimeWindow, ...], t_s: float) -> bool:
    return any(w.start_s <= t_s < w.end_s for w in windows)


@dataclass(frozen=True)
class FeatureOcclusion:
    """One feature point hidden from the camera over a window.

    Attributes:
        point: Index of the point (0-based).
        window: When it is hidden.
    """

    point: int
    window: TimeWindow


@dataclass(frozen=True)
class CameraFaults:
    """The camera's fault schedule (data only; :class:`FrameDrops` draws the random drops).

    Attributes:
        drop_probability: Probability that a frame is dropped, in [0, 1].
        drop_windows: Windows in which every frame is dropped.
        latency_s: Delay between a frame's capture and its delivery, s (>= 0).
        occlusions: Feature points hidden over windows.
    """

    drop_probability: float = 0.0
    drop_windows: tuple[TimeWindow, ...] = ()
    latency_s: float = 0.0
    occlusions: tuple[FeatureOcclusion, ...] = ()

    def __post_init__(self) -> None:
        if not 0.0 <= self.drop_probability <= 1.0:
            raise ConfigError(f"drop_probability must be in [0, 1], got {self.drop_probability}")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0.0):
            raise ConfigError(f"latency_s must be finite and >= 0, got {self.latency_s}")

    @property
    def active(self) -> bool:
        """True if some camera fault is scheduled."""
        return bool(
            self.drop_probability > 0.0
            or self.drop_windows
            or self.latency_s > 0.0
            or self.occlusions
        )

    def visible(self, t_s: float, n_points: int) -> NDArray[np.bool_]:
        """Which of ``n_points`` points are not occluded at ``t_s``, shape (n_points,)."""
        out = np.ones(n_points, dtype=bool)
        for occlusion in self.occlusions:
            if occlusion.window.contains(t_s):
                out[occlusion.point] = False
        return out


class FrameDrops:
    """The seeded drop decisions of a camera: which frames never reach the controller.

    Args:
        faults: The camera's fault schedule.
        seed: Seed of the drop generator (``numpy.random.default_rng(seed)``).
    """

    def __init__(self, faults: CameraFaults, seed: int) -> None:
        self.faults = faults
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self._initial_state = self._rng.bit_generator.state

    def reset(self) -> None:
        """Restore the initial generator state (the same drops again)."""
        self._rng.bit_generator.state = self._initial_state

    def dropped(self, t_s: float) -> bool:
        """Whether the frame taken at ``t_s`` is dropped; call once per frame, in frame order.

        One uniform number is drawn per call when ``drop_probability > 0`` (also inside a drop
        window, so that the random drops do not depend on the windows).
        """
        p = self.faults.drop_probability
        random_drop = p > 0.0 and float(self._rng.random()) < p
        return random_drop or _in_any(self.faults.drop_windows, t_s)


@dataclass(frozen=True)
class ForceSensorFaults:
    """The force sensor's fault schedule.

    Attributes:
        dropouts: Windows in which the sensor delivers no new sample.
    """

    dropouts: tuple[TimeWindow, ...] = ()

    def dropped(self, t_s: float) -> bool:
        """True if a sample due at ``t_s`` is not delivered."""
        return _in_any(self.dropouts, t_s)


def camera_faults_from_config(config: FaultsConfig) -> CameraFaults:
    """The camera faults of a scenario's ``faults:`` section."""
    camera = config.camera
    return CameraFaults(
        drop_probability=float(camera.drop_probability),
        drop_windows=tuple(TimeWindow(w.start_s, w.end_s) for w in camera.drop_windows),
        latency_s=float(camera.latency_s),
        occlusions=tuple(
            FeatureOcclusion(o.point, TimeWindow(o.start_s, o.end_s))
            for o in config.feature_occlusions
        ),
    )


def force_sensor_faults_from_config(config: FaultsConfig) -> ForceSensorFaults:
    """The force-sensor faults of a scenario's ``faults:`` section."""
    return ForceSensorFaults(
        tuple(TimeWindow(w.start_s, w.end_s) for w in config.force_sensor_dropouts)
    )
