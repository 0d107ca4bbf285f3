"""The force sub-steps of the MPC: where, inside the prediction intervals, the force rows hold.

The force rows of Eq. 28 hold at the grid points and at sub-steps ``tau_k = i dt + theta`` inside
the intervals (docs/mpc.md, "force sub-steps"): :func:`force_substep_schedule` lists them for a
programme, :func:`force_substep_upper` gives the bound at each.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from vampc.controllers.mpc.problem import MPCProgramme, MPCStage

__all__ = [
    "SUBSTEP_MERGE_FRACTION",
    "ForceSubsteps",
    "force_substep_schedule",
    "force_substep_upper",
]

FloatArray = NDArray[np.float64]

#: Sub-step offsets closer than this fraction of dt are one sub-step (or a grid point).
SUBSTEP_MERGE_FRACTION = 1e-9


@dataclass(frozen=True, eq=False)
class ForceSubsteps:
    """The force sub-steps of a programme (docs/mpc.md, family F), sorted by time.

    Sub-step ``k`` lies in prediction interval ``interval[k]`` = i, at ``offset_s[k]`` in
    ``(0, dt)`` after its start ``t + i dt``; its predicted state is the exact
    constant-acceleration state ``q(i dt + offset)`` (docs/mpc.md, "Prediction model").

    Attributes:
        interval: i per sub-step, shape (n_sub,), int.
        offset_s: Offset inside the interval, s, shape (n_sub,).
        time_s: ``i dt + offset`` after the call, s, shape (n_sub,).
    """

    interval: NDArray[np.intp]
    offset_s: FloatArray
    time_s: FloatArray

    @property
    def count(self) -> int:
        """Number of sub-steps n_sub."""
        return int(self.time_s.shape[0])


def force_substep_schedule(programme: MPCProgramme) -> ForceSubsteps:
    """The force sub-steps of ``programme`` (empty without family F).

    Inside the first interval: ``force_first_interval_times_s`` (the MPC times, which the closed
    loop executes) if there are any, else the S - 1 interior points ``j dt / S`` (S =
    ``force_substeps``); inside every later interval: the S - 1 interior points. Offsets within
    ``1e-9 dt`` of each other are merged.

    Args:
        programme: The programme.

    Returns:
        The sub-steps, sorted by time.
    """
    s = programme.force_substeps
    dt = float(programme.prediction_dt_s)
    tol = SUBSTEP_MERGE_FRACTION * dt
    extra = [float(x) for x in programme.force_first_interval_times_s]
    intervals: list[int] = []
    offsets: list[float] = []
    if programme.force_limit:
        regular = [j * dt / s for j in range(1, s)]
        for i in range(int(programme.horizon_steps)):
            candidates = sorted(extra) if i == 0 and extra else regular
            kept: list[float] = []
            for x in candidates:
                if not kept or x - kept[-1] > tol:
                    kept.append(x)
            intervals += [i] * len(kept)
            offsets += kept
    interval = np.array(intervals, dtype=np.intp)
    offset = np.array(offsets, dtype=np.float64)
    time_s = dt * interval + offset
    for a in (interval, offset, time_s):
        a.setflags(write=False)
    return ForceSubsteps(interval, offset, time_s)


def force_substep_upper(stage: MPCStage, substeps: ForceSubsteps) -> FloatArray:
    """The force bounds at the sub-steps: the stage's, or those of the intervals' end points.

    The stage is not checked (:func:`~vampc.controllers.mpc.problem.check_stage` does).

    Args:
        stage: The data of the call.
        substeps: The programme's sub-steps.

    Returns:
        F* + delta_f per sub-step, N, shape (n_sub,).
    """
    if stage.force_upper_substeps_N is None:
        return np.asarray(stage.force_upper_N, dtype=np.float64)[substeps.interval]
    return np.asarray(stage.force_upper_substeps_N, dtype=np.float64)
