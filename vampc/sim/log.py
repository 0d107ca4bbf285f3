"""The record of one run (:class:`Log`), how it ended, and its file ``trajectory.csv``.

The simulator (:mod:`vampc.sim.loop`) fills a :class:`Log`; metrics, figures and the Meshcat
replay read it. :data:`TRAJECTORY_COLUMNS` is the one place that names the columns of
``trajectory.csv``: :meth:`Log.columns` / :meth:`Log.write_csv` write them (atomically) and
:func:`read_trajectory_csv` reads them back.

A run ends in one of :data:`RUN_STATUSES` (``Log.status``): ``"completed"``; ``"failed"`` (an
error after the first step began: :class:`SimulationFailed` carries the log of the rows done);
``"interrupted"`` (``KeyboardInterrupt``, e.g. Ctrl-C or SIGTERM in the command line:
:class:`SimulationInterrupted` carries the log so far).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from vampc._io import atomic_open
from vampc.errors import ConfigError, SimulationError, VampcError

__all__ = [
    "PER_ROW_ATTRIBUTES",
    "RUN_STATUSES",
    "TRAJECTORY_COLUMNS",
    "ColumnGroup",
    "Log",
    "RunStatus",
    "SimulationFailed",
    "SimulationInterrupted",
    "read_trajectory_csv",
]

#: How a run ended: ran to its duration, stopped by an error, or stopped by an interrupt.
RunStatus = Literal["completed", "failed", "interrupted"]
RUN_STATUSES: tuple[RunStatus, ...] = ("completed", "failed", "interrupted")

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ColumnGroup:
    """The columns of ``trajectory.csv`` that hold one :class:`Log` attribute.

    Attributes:
        attribute: The :class:`Log` attribute (``"q"``, ``"force_world_N"``, ...).
        names: Fixed column names, one per column of the attribute (``("f_x", "f_y", "f_z")``;
            one name for a 1-D attribute); empty for a numbered group.
        prefix: For a numbered group, the prefix of its names ``<prefix>0, <prefix>1, ...``
            (one per column of an (N, k) attribute whose width k depends on the run).
        width: For a numbered group, what its width counts: ``"joints"`` (n, at least 1) or
            ``"features"`` (2k, may be 0); the groups of one kind are equally wide.
    """

    attribute: str
    names: tuple[str, ...] = ()
    prefix: str = ""
    width: Literal["", "joints", "features"] = ""

    def header(self, width: int) -> list[str]:
        """The column names for an attribute ``width`` columns wide."""
        return list(self.names) if self.names else [f"{self.prefix}{i}" for i in range(width)]


#: The columns of ``trajectory.csv`` in file order: ``t``; ``q_i, dq_i, tau_i, tau_cmd_i`` (n
#: each); ``f_x, f_y, f_z, fd, p_x, p_y, p_z``; ``s_j, sd_j, sr_j`` (2k each).
TRAJECTORY_COLUMNS: tuple[ColumnGroup, ...] = (
    ColumnGroup("t_s", names=("t",)),
    ColumnGroup("q", prefix="q_", width="joints"),
    ColumnGroup("dq", prefix="dq_", width="joints"),
    ColumnGroup("tau_Nm", prefix="tau_", width="joints"),
    ColumnGroup("tau_cmd_Nm", prefix="tau_cmd_", width="joints"),
    ColumnGroup("force_world_N", names=("f_x", "f_y", "f_z")),
    ColumnGroup("force_command_N", names=("fd",)),
    ColumnGroup("position_world", names=("p_x", "p_y", "p_z")),
    ColumnGroup("features_px", prefix="s_", width="features"),
    ColumnGroup("desired_features_px", prefix="sd_", width="features"),
    ColumnGroup("reference_features_px", prefix="sr_", width="features"),
)

#: The :class:`Log` attributes with one entry per row (first axis); :meth:`Log.head` cuts them.
#: The other array attributes (``force_direction_world``, ``torque_limit_Nm``, the image
#: bounds) hold one value per run.
PER_ROW_ATTRIBUTES: tuple[str, ...] = (
    *(group.attribute for group in TRAJECTORY_COLUMNS),
    "force_measured_N",
    "desired_position_world",
    "true_features_px",
    "phase",
)


@dataclass
class Log:
    """The record of one run, one row per plant step.

    Attributes:
        scenario: Scenario name.
        controller: Controller name.
        t_s: Time, s, (N,).
        q: Joint positions, rad, (N, n).
        dq: Joint velocities, rad/s, (N, n).
        tau_Nm: Applied torques (after saturation), N m, (N, n).
        tau_cmd_Nm: Commanded torques (before saturation), N m, (N, n).
        force_world_N: True contact force the tool exerts on the environment, world, N, (N, 3).
        force_measured_N: Force-sensor reading, world, N, (N, 3).
        force_command_N: Commanded normal force F_d, N, (N,).
        force_direction_world: Unit direction of the force command, (3,).
        position_world: End-effector position, world, m, (N, 3).
        desired_position_world: Desired end-effector position, world, m, (N, 3).
        features_px: Measured features (last camera frame, held), px, (N, 2k).
        desired_features_px: Desired features s_d, px, (N, 2k).
        reference_features_px: Reference features s_r used by the controller, px, (N, 2k).
        true_features_px: Noise-free features of the plant at t, px, (N, 2k).
        phase: Phase name per row, (N,).
        torque_limit_Nm: Torque limits, N m, (n,).
        image_lower_px: Lower image bounds, px, (2k,).
        image_upper_px: Upper image bounds, px, (2k,).
        solve_ms: Solve times of the controller's optimisation calls, ms.
        wall_time_s: Wall time of the whole loop, s.
        events: Diagnostics reported by the controller (e.g. active slacks), as dicts.
        status: How the run ended (:data:`RUN_STATUSES`).
        reason: For a failed or interrupted run, why, in one line (else None).
        stopped_at_s: For a failed or interrupted run, the simulated time of the step that
            failed or was interrupted, s (else None); the log holds the rows before it (and, for a
            state that became non-finite, the row of that step).
    """

    scenario: str
    controller: str
    t_s: FloatArray
    q: FloatArray
    dq: FloatArray
    tau_Nm: FloatArray
    tau_cmd_Nm: FloatArray
    force_world_N: FloatArray
    force_measured_N: FloatArray
    force_command_N: FloatArray
    force_direction_world: FloatArray
    position_world: FloatArray
    desired_position_world: FloatArray
    features_px: FloatArray
    desired_features_px: FloatArray
    reference_features_px: FloatArray
    true_features_px: FloatArray
    phase: NDArray[np.str_]
    torque_limit_Nm: FloatArray
    image_lower_px: FloatArray
    image_upper_px: FloatArray
    solve_ms: list[float] = field(default_factory=list)
    wall_time_s: float = 0.0
    events: list[dict[str, Any]] = field(default_factory=list)
    status: RunStatus = "completed"
    reason: str | None = None
    stopped_at_s: float | None = None

    @property
    def n_steps(self) -> int:
        """Number of rows."""
        return int(self.t_s.shape[0])

    @property
    def normal_force_N(self) -> FloatArray:
        """Contact force along the command direction, N, (N,)."""
        return self.force_world_N @ self.force_direction_world

    def head(self, n_rows: int) -> Log:
        """A copy of the log cut to its first ``n_rows`` rows (:data:`PER_ROW_ATTRIBUTES`).

        The per-run attributes, the solve times and the events are copied whole.

        Raises:
            ValueError: If ``n_rows`` is not in ``[0, n_steps]``.
        """
        if not 0 <= n_rows <= self.n_steps:
            raise ValueError(f"n_rows must be in [0, {self.n_steps}], got {n_rows}")
        cut = {name: getattr(self, name)[:n_rows].copy() for name in PER_ROW_ATTRIBUTES}
        return replace(self, **cut, solve_ms=list(self.solve_ms), events=list(self.events))

    def columns(self) -> tuple[list[str], FloatArray]:
        """Header and data matrix of ``trajectory.csv`` (:data:`TRAJECTORY_COLUMNS`)."""
        names: list[str] = []
        blocks: list[FloatArray] = []
        for group in TRAJECTORY_COLUMNS:
            values = np.asarray(getattr(self, group.attribute), dtype=float)
            block = values.reshape(values.shape[0], math.prod(values.shape[1:]))
            names += group.header(block.shape[1])
            blocks.append(block)
        return names, np.column_stack(blocks)

    def write_csv(self, path: str | Path) -> None:
        """Write ``trajectory.csv``: one row per plant step, :data:`TRAJECTORY_COLUMNS`, 10
        significant digits (``%.10g``); :func:`read_trajectory_csv` reads it back.

        The file is written atomically (:func:`vampc._io.atomic_open`): it is never left
        truncated. A log without rows (a run that failed at its first step) gives the header
        only.
        """
        names, data = self.columns()
        with atomic_open(path, "w", encoding="ascii") as f:
            np.savetxt(f, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")


def _reason(error: BaseException) -> str:
    """The one-line message of an error, without the ``t = ... s: `` of a SimulationError."""
    text = " ".join(str(error).split())  # one line
    if isinstance(error, SimulationError) and error.time_s is not None:
        text = text.removeprefix(f"t = {error.time_s:.4f} s: ")
    if not isinstance(error, VampcError):
        text = f"{type(error).__name__}: {text}" if text else type(error).__name__
    return text


class SimulationFailed(SimulationError):
    """A run failed after its first step began; it carries the log of the rows done.

    Raised by :func:`vampc.sim.loop.simulate` ``from`` the original error (``__cause__``): a
    state that became non-finite, a controller or solver error ("the elastic MPC QP is
    infeasible"), or any other exception in the loop. ``str(error)`` is
    ``t = T s: REASON``.

    Attributes:
        log: The log of the rows done (``status == "failed"``, ``reason``, ``stopped_at_s``).
        time_s: The simulated time of the step that failed, s.
        reason: The original error's one-line message (its type first if it is not a
            :class:`~vampc.errors.VampcError`).
        internal: True if the original error is not a :class:`~vampc.errors.VampcError` (a bug,
            not a property of the scenario).
    """

    def __init__(self, log: Log, time_s: float, cause: BaseException) -> None:
        self.reason = _reason(cause)
        self.internal = not isinstance(cause, VampcError)
        self.log = replace(log, status="failed", reason=self.reason, stopped_at_s=float(time_s))
        super().__init__(self.reason, time_s=float(time_s))


class SimulationInterrupted(KeyboardInterrupt):
    """A run was interrupted (``KeyboardInterrupt``); it carries the log so far.

    A subclass of :class:`KeyboardInterrupt`, so that code that stops on Ctrl-C still does.

    Attributes:
        log: The log of the rows done (``status == "interrupted"``).
        time_s: The simulated time of the step that was interrupted, s.
        reason: Why, in one line (the interrupt's message, default ``"interrupted"``).
    """

    def __init__(self, log: Log, time_s: float, cause: BaseException | None = None) -> None:
        text = " ".join(str(cause).split()) if cause is not None else ""
        self.reason = text or "interrupted"
        self.time_s = float(time_s)
        self.log = replace(log, status="interrupted", reason=self.reason, stopped_at_s=self.time_s)
        super().__init__(f"t = {self.time_s:.4f} s: {self.reason}")


def read_trajectory_csv(path: str | Path) -> dict[str, FloatArray]:
    """Read a ``trajectory.csv`` written by :meth:`Log.write_csv`.

    Args:
        path: The CSV file.

    Returns:
        One array per group of :data:`TRAJECTORY_COLUMNS`, keyed by its :class:`Log` attribute
        and shaped as that attribute: (N,) for ``t_s`` and ``force_command_N``, (N, k)
        otherwise (k = 0 for a numbered group without columns, e.g. a run without features).

    Raises:
        ConfigError: If the file is missing, unreadable or empty, if the header and the rows
            disagree, or if a column is missing (naming the file).
    """
    file = Path(path)
    names, data = _read_table(file)
    index = {name: i for i, name in enumerate(names)}
    out: dict[str, FloatArray] = {}
    widths: dict[str, dict[str, int]] = {"joints": {}, "features": {}}
    for group in TRAJECTORY_COLUMNS:  # a fixed group must be complete, a numbered one counted
        if group.names:
            missing = [name for name in group.names if name not in index]
            if missing:
                raise ConfigError(f"no column '{missing[0]}' in the header", file=file)
            cols = [index[name] for name in group.names]
        else:
            cols = []
            while f"{group.prefix}{len(cols)}" in index:
                cols.append(index[f"{group.prefix}{len(cols)}"])
            widths[group.width][group.prefix] = len(cols)
        values = data[:, cols]
        out[group.attribute] = values[:, 0] if len(group.names) == 1 else values
    _check_widths(widths, file)
    return out


def _read_table(file: Path) -> tuple[list[str], FloatArray]:
    """The header names and the (N, columns) rows of a CSV file with at least one row."""
    if not file.is_file():
        raise ConfigError("file not found", file=file)
    try:
        with file.open(encoding="utf-8") as f:
            header = f.readline().strip()
        with warnings.catch_warnings():  # an empty file is reported below
            warnings.simplefilter("ignore", UserWarning)
            data = np.loadtxt(file, delimiter=",", skiprows=1, ndmin=2, dtype=float)
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ConfigError(f"cannot read the trajectory: {e}", file=file) from e
    names = [name.strip() for name in header.split(",")]
    if data.size == 0:
        raise ConfigError("the trajectory has no rows", file=file)
    if data.shape[1] != len(names):
        raise ConfigError(
            f"the header names {len(names)} columns but the rows have {data.shape[1]}", file=file
        )
    return names, data


def _check_widths(widths: dict[str, dict[str, int]], file: Path) -> None:
    """Each joint group has a column; the numbered groups of one kind are equally wide."""
    for prefix, count in widths["joints"].items():
        if count == 0:
            raise ConfigError(f"no column '{prefix}0' in the header", file=file)
    for kind, by_prefix in widths.items():
        if len(set(by_prefix.values())) > 1:
            found = ", ".join(f"{count} {prefix}" for prefix, count in by_prefix.items())
            raise ConfigError(
                f"expected as many columns per group of {kind}, got {found}", file=file
            )
