"""The record of one run (:class:`Log`) and its file, ``trajectory.csv`` (one row per plant step).

The simulator (:mod:`vampc.sim.loop`) fills a :class:`Log`; metrics, figures and the Meshcat
replay read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["Log"]

FloatArray = NDArray[np.float64]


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

    @property
    def n_steps(self) -> int:
        """Number of rows."""
        return int(self.t_s.shape[0])

    @property
    def normal_force_N(self) -> FloatArray:
        """Contact force along the command direction, N, (N,)."""
        return self.force_world_N @ self.force_direction_world

    def columns(self) -> tuple[list[str], FloatArray]:
        """Header and data matrix of ``trajectory.csv``."""
        n = self.q.shape[1]
        m = self.features_px.shape[1]
        names = ["t"]
        names += [f"q_{i}" for i in range(n)]
        names += [f"dq_{i}" for i in range(n)]
        names += [f"tau_{i}" for i in range(n)]
        names += [f"tau_cmd_{i}" for i in range(n)]
        names += ["f_x", "f_y", "f_z", "fd", "p_x", "p_y", "p_z"]
        names += [f"s_{j}" for j in range(m)]
        names += [f"sd_{j}" for j in range(m)]
        names += [f"sr_{j}" for j in range(m)]
        data = np.column_stack(
            [
                self.t_s,
                self.q,
                self.dq,
                self.tau_Nm,
                self.tau_cmd_Nm,
                self.force_world_N,
                self.force_command_N,
                self.position_world,
                self.features_px,
                self.desired_features_px,
                self.reference_features_px,
            ]
        )
        return names, data

    def write_csv(self, path: str | Path) -> None:
        """Write ``trajectory.csv`` (one row per plant step; columns as in the README)."""
        names, data = self.columns()
        np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
