"""The MPC programme of docs/mpc.md as data: what every MPC solver of vampc takes and returns.

- :class:`MPCProgramme`: the static definition of the nonlinear programme (horizons, weights,
  tolerances, which constraint families are present, the force sub-steps). Built once per
  controller.
- :class:`MPCStage`: the data of one MPC call (measured state, references, force bounds).
- :class:`MPCSolution`: what a solve returns (plan, predicted trajectories, diagnostics).
- :class:`MPCEvaluation`: the exact nonlinear cost and constraint violations at a given plan.
- :class:`MPCSolver`: the protocol, ``solver = Cls(context, programme, **options)``,
  ``solver.reset()``, ``solver.solve(stage, initial_guess=None) -> MPCSolution``,
  ``solver.evaluate(stage, u) -> MPCEvaluation``; implemented by
  :class:`~vampc.controllers.mpc.sqp.SQPSolver` (ProxSuite) and
  :class:`~vampc.controllers.mpc.ipopt.IpoptSolver` (CasADi/IPOPT).
- :class:`SQPSettings`: the settings of the ProxSuite SQP.
- :func:`shift_plan`: the warm start of the next call.

This module imports no solver: the predictor, the constraint rows and both solvers import it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from vampc.errors import ControllerError

__all__ = [
    "CONSTRAINT_FAMILIES",
    "MPCEvaluation",
    "MPCProgramme",
    "MPCSolution",
    "MPCSolver",
    "MPCStage",
    "SQPSettings",
    "shift_plan",
]

FloatArray = NDArray[np.float64]

#: Names of the constraint families of docs/mpc.md, used as keys of ``MPCSolution.active_slacks``
#: and ``MPCEvaluation.violations``. Units: acceleration rad/s^2, torque N m, image px, force N,
#: terminal px, joint_position rad, joint_velocity rad/s.
CONSTRAINT_FAMILIES: tuple[str, ...] = (
    "acceleration",  # A, hard, Eq. 22b / 30
    "torque",  # T, Eq. 24-25 (step 0 hard, steps >= 1 soft if soft_torque_beyond_first)
    "image",  # I, soft, Eq. 27
    "force",  # F, soft, Eq. 28
    "terminal",  # E, soft, Eq. 26
    "joint_position",  # Q, soft, Eq. 22c
    "joint_velocity",  # Q, soft, Eq. 22c
)


@dataclass(frozen=True)
class MPCProgramme:
    """Static definition of the nonlinear programme of docs/mpc.md (one per controller).

    Attributes:
        horizon_steps: Prediction horizon N_p (>= 1).
        control_horizon_steps: Control horizon N_c (1 <= N_c <= N_p); u_i = u_{N_c-1} for i >= N_c.
        prediction_dt_s: Prediction step dt, s.
        q_x: Feature weight, Q_x = Q_p = q_x I (Eq. 21), 1/px^2.
        q_u: Input weight, Q_u = q_u I (Eq. 21), 1/(rad/s^2)^2.
        k_fm_N_per_m: Predictor's contact stiffness K_fm (Eq. 23), N/m.
        terminal_tolerance_px: delta_tc of Eq. 26, px.
        force_tolerance_N: delta_f of Eq. 28, N.
        slack_penalty: rho, exact-penalty weight per unit of slack (each family's unit).
        torque_margin_Nm: m_T, torque rows use [T_min + m_T, T_max - m_T], N m.
        soft_torque_beyond_first: Torque rows of steps i >= 1 get slacks (step 0 stays hard).
        torque_limits: Include family T (False for the ``classical`` controller).
        force_limit: Include family F (False for the ``classical`` controller).
        force_substeps: S >= 1: the force rows also hold at the S - 1 interior points
            ``i dt + j dt / S`` of the prediction intervals (1: at the grid points only).
        force_first_interval_times_s: If not empty, the times in ``(0, dt)`` at which the force
            rows hold inside the first interval instead of its S - 1 points (offsets from the
            call; the controller passes the MPC times ``k / rate_Hz``, the part of the plan the
            closed loop executes before the first grid point).
    """

    horizon_steps: int = 6
    control_horizon_steps: int = 5
    prediction_dt_s: float = 0.1
    q_x: float = 1000.0
    q_u: float = 0.001
    k_fm_N_per_m: float = 10000.0
    terminal_tolerance_px: float = 100.0
    force_tolerance_N: float = 0.5
    slack_penalty: float = 1e6
    torque_margin_Nm: float = 0.0
    soft_torque_beyond_first: bool = True
    torque_limits: bool = True
    force_limit: bool = True
    force_substeps: int = 2
    force_first_interval_times_s: tuple[float, ...] = ()


@dataclass(frozen=True)
class MPCStage:
    """Data of one MPC call (docs/mpc.md, "Notation").

    Attributes:
        t_s: Time of the call, s.
        q0: Measured joint positions, rad, shape (n,).
        dq0: Measured joint velocities, rad/s, shape (n,).
        features_px: Measured features s0 (last camera frame), px, shape (2k,).
        force_world_N: Measured force F0 the tool exerts on the environment, world, N, (3,).
        force_direction_world: Unit direction d of the force command, world, shape (3,).
        reference_features_px: s_r,i for i = 1 .. N_p (row i-1), px, shape (N_p, 2k).
        force_upper_N: F*_{t+i} + delta_f for i = 1 .. N_p (row i-1), N, shape (N_p,).
        force_upper_substeps_N: F* + delta_f at the force sub-steps (``t +
            force_substep_schedule(programme).time_s``), N, shape (n_sub,); None: each sub-step
            takes the bound of the grid point that ends its interval (:func:`force_substep_upper`).
    """

    t_s: float
    q0: FloatArray
    dq0: FloatArray
    features_px: FloatArray
    force_world_N: FloatArray
    force_direction_world: FloatArray
    reference_features_px: FloatArray
    force_upper_N: FloatArray
    force_upper_substeps_N: FloatArray | None = None


@dataclass(frozen=True)
class MPCSolution:
    """Result of one MPC solve.

    Attributes:
        u: Planned accelerations u_0 .. u_{N_c-1}, rad/s^2, shape (N_c, n).
        q_pred: Predicted q_0 .. q_{N_p}, rad, shape (N_p + 1, n) (row 0 = q0).
        dq_pred: Predicted dq_0 .. dq_{N_p}, rad/s, shape (N_p + 1, n).
        s_pred: Predicted features s_0 .. s_{N_p}, px, shape (N_p + 1, 2k) (row 0 = s0).
        force_pred: Predicted normal force F_0 .. F_{N_p} along d, N, shape (N_p + 1,).
        torque_pred: Predicted torques of the T rows, i = 0 .. N_p - 1, N m, shape (N_p, n).
        status: Solver status ("converged", "max_iterations", "rti", or the solver's own).
        converged: True if the solver met its own convergence test (always True in RTI mode).
        sqp_iterations: Outer (SQP) iterations, or the NLP solver's iterations.
        qp_iterations: Total inner QP iterations (0 for IPOPT).
        active_slacks: Family name -> largest slack of that family at the solution (0 if none).
        cost: Exact nonlinear cost J of Eq. 21 at ``u`` (without the slack penalty).
        solve_time_ms: Wall time of the whole solve (all linearisations and QPs), ms.
        force_substep_pred: Predicted normal force at the force sub-steps
            (:func:`force_substep_schedule`), N, shape (n_sub,).
    """

    u: FloatArray
    q_pred: FloatArray
    dq_pred: FloatArray
    s_pred: FloatArray
    force_pred: FloatArray
    torque_pred: FloatArray
    status: str
    converged: bool
    sqp_iterations: int
    qp_iterations: int
    active_slacks: Mapping[str, float]
    cost: float
    solve_time_ms: float
    force_substep_pred: FloatArray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class MPCEvaluation:
    """Exact nonlinear cost and constraint violations at a plan (for solver comparisons).

    Attributes:
        cost: J of Eq. 21 without slacks.
        violations: Family name -> largest violation of its rows (>= 0, family units).
        l1_violation: Family name -> sum of the violations of its soft rows (what rho multiplies).
        merit: cost + rho * sum of the soft rows' violations (the L1 merit function).
        max_hard_violation: Largest violation of the hard rows (acceleration box, torque step 0).
    """

    cost: float
    violations: Mapping[str, float]
    l1_violation: Mapping[str, float] = field(default_factory=dict)
    merit: float = 0.0
    max_hard_violation: float = 0.0


@runtime_checkable
class MPCSolver(Protocol):
    """What the MPC controller needs from a solver of the programme of docs/mpc.md.

    Construction: ``Cls(context: ControllerContext, programme: MPCProgramme, **options)``; the
    solver builds all its models and buffers there (never per solve).
    """

    # Read-only properties, so an implementation may declare them as instance attributes with a
    # narrower type (SQPSolver.mode) or as class variables (IpoptSolver).
    @property
    def name(self) -> str:
        """The solver's name (:data:`SOLVERS`)."""
        ...

    @property
    def mode(self) -> Literal["sqp", "rti", "nlp"]:
        """``"sqp"``, ``"rti"`` or ``"nlp"``."""
        ...

    def reset(self) -> None:
        """Forget warm-start information before a new run."""
        ...

    def solve(self, stage: MPCStage, initial_guess: FloatArray | None = None) -> MPCSolution:
        """Solve the programme for one MPC call.

        Args:
            stage: The data of this call.
            initial_guess: Initial plan U, rad/s^2, shape (N_c, n) (the controller passes the
                shifted previous solution), or None for zeros.

        Returns:
            The solution.

        Raises:
            SolverError: If the hard part is infeasible or the solver fails (status attached).
        """
        ...

    def evaluate(self, stage: MPCStage, u: FloatArray) -> MPCEvaluation:
        """Exact nonlinear cost and constraint violations of plan ``u`` (N_c, n)."""
        ...


def shift_plan(u: FloatArray, elapsed_s: float, dt_s: float) -> FloatArray:
    """Warm start for the next MPC call: the previous plan shifted by the elapsed time.

    The MPC runs every 20 ms while a prediction step is 0.1 s, so the shift is a fraction
    ``delta = elapsed / dt`` of a step. Step i of the new plan covers ``[t + i dt, t + (i+1) dt]``,
    which is ``(1 - delta)`` of old step ``i + floor`` and ``delta`` of the next one; the
    area-preserving (same velocity change) shift is ``(1 - delta) u_j + delta u_{j+1}``, with the
    last input held (Section 4.1).

    Args:
        u: Previous plan, rad/s^2, shape (N_c, n).
        elapsed_s: Time since the previous solve, s (>= 0).
        dt_s: Prediction step, s.

    Returns:
        The shifted plan, shape (N_c, n).
    """
    n_c = u.shape[0]
    position = max(elapsed_s, 0.0) / dt_s
    whole = int(np.floor(position))
    frac = position - whole
    idx = np.minimum(np.arange(n_c) + whole, n_c - 1)
    nxt = np.minimum(idx + 1, n_c - 1)
    return (1.0 - frac) * u[idx] + frac * u[nxt]


@dataclass(frozen=True)
class SQPSettings:
    """Settings of :class:`SQPSolver`.

    Attributes:
        mode: ``"sqp"`` (iterate to convergence) or ``"rti"`` (one QP per call).
        max_iterations: Cap on the SQP iterations (QPs) per call.
        step_tolerance_rad_s2: Stop when ``||alpha dU||_inf`` falls below, rad/s^2.
        line_search: Backtrack on the L1 merit (else always take the full step).
        max_backtracks: Halvings of the step before the smallest one is taken anyway.
        armijo: Sufficient-decrease fraction of the QP model's predicted decrease.
        qp_eps_abs: ProxSuite absolute tolerance (on the QP rows scaled to unit norm, so about
            rad/s^2 along each row's normal; :class:`~vampc.controllers.mpc.qp.SoftQP`). 1e-6
            is three orders below ``step_tolerance_rad_s2``; 1e-7 made the degenerate QPs of a
            tool held at its force bound (many nearly parallel active force rows) take up to
            hundreds of ProxSuite iterations.
        qp_max_iterations: ProxSuite iteration cap per QP.
    """

    mode: Literal["sqp", "rti"] = "sqp"
    max_iterations: int = 10
    step_tolerance_rad_s2: float = 1e-3
    line_search: bool = True
    max_backtracks: int = 6
    armijo: float = 1e-4
    qp_eps_abs: float = 1e-6
    qp_max_iterations: int = 1000

    def __post_init__(self) -> None:
        if self.mode not in ("sqp", "rti"):
            raise ControllerError(f"SQP mode must be 'sqp' or 'rti', got {self.mode!r}")
        if self.max_iterations < 1:
            raise ControllerError(f"SQP max_iterations must be >= 1, got {self.max_iterations}")
        if not self.step_tolerance_rad_s2 > 0.0:
            raise ControllerError(
                f"SQP step_tolerance_rad_s2 must be > 0, got {self.step_tolerance_rad_s2}"
            )
