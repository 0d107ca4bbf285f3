"""What a replay draws: :class:`ReplayData` (from a :class:`~vampc.sim.log.Log` or a run folder).

:func:`load_run` reads a run folder written by ``vampc run`` (``trajectory.csv`` through
:func:`vampc.sim.log.read_trajectory_csv`, and ``scenario.yaml``). Nothing here imports meshcat.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vampc.errors import ConfigError
from vampc.sim.log import Log, read_trajectory_csv
from vampc.viz.errors import RunDirError, ViewerError

if TYPE_CHECKING:
    from vampc.scenario.load import Scenario

__all__ = ["DEFAULT_FPS", "ReplayData", "load_run"]

FloatArray = NDArray[np.float64]

#: Default animation frame rate of a replay, frames per simulated second.
DEFAULT_FPS = 50.0


@dataclass(frozen=True, eq=False)
class ReplayData:
    """The part of a run's log that a replay draws, one row per logged step.

    The fields are named as the :class:`~vampc.sim.log.Log` attributes they are taken from.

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
    def from_log(cls, log: Log) -> ReplayData:
        """Take the replayed columns of a :class:`~vampc.sim.log.Log`."""
        return cls(**{f.name: np.asarray(getattr(log, f.name), dtype=float) for f in fields(cls)})

    @classmethod
    def from_csv(cls, path: str | Path) -> ReplayData:
        """Read a ``trajectory.csv`` written by ``vampc run`` (:meth:`Log.write_csv`).

        Args:
            path: The CSV file.

        Raises:
            RunDirError: If the file is missing, unreadable, empty, or lacks a column.
        """
        try:
            columns = read_trajectory_csv(path)
        except ConfigError as e:
            raise RunDirError(e.reason, file=e.file) from e
        return cls(**{f.name: columns[f.name] for f in fields(cls)})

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
        s_d = scenario.desired_features_at_times(t.tolist())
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
        return replace(self, **{f.name: getattr(self, f.name)[idx] for f in fields(self)})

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
