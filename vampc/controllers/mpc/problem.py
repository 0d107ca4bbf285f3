"""The MPC programme of docs/mpc.md as data: what every MPC solver of vampc takes and returns.

- :class:`MPCProgrammeParams`: the user-facing parameters of the programme (horizons, weights,
  tolerances, the force sub-steps), the top level of the MPC controllers' parameters.
- :class:`MPCProgramme`: the static definition of the nonlinear programme: those parameters plus
  which constraint families are present and the first interval's force times. Built once per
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
- :func:`check_stage`: the check of a hand-built stage (the solvers do not check theirs).
- :func:`shift_plan`: the warm start of the next call.

The parameter classes check their values on construction (:mod:`vampc.params`): a programme or
settings object that exists is valid, and nothing downstream checks it again. This module imports
no solver: the predictor, the constraint rows and both solvers import it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Annotated, Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, ValidationInfo, field_validator

from vampc.controllers.mpc.screening import working_set_capacities
from vampc.controllers.mpc.substeps import SUBSTEP_MERGE_FRACTION, force_substep_schedule
from vampc.errors import ConfigError, ControllerError
from vampc.params import (
    Bool,
    NonNegativeNum,
    Num,
    PositiveInt,
    PositiveNum,
    params_dataclass,
)

if TYPE_CHECKING:
    from vampc.controllers.base import ControllerContext

__all__ = [
    "AUTO_CASADI_MAX_JOINTS",
    "AUTO_SCREENING_MIN_ROWS",
    "AUTO_VELOCITY_MIN_CONTROL_STEPS",
    "CONSTRAINT_FAMILIES",
    "QP_MEMORY_BUDGET_BYTES",
    "DenseQPSize",
    "MPCEvaluation",
    "MPCProgramme",
    "MPCProgrammeParams",
    "MPCSolution",
    "MPCSolver",
    "MPCStage",
    "SQPSettings",
    "check_qp_memory",
    "check_stage",
    "dense_qp_size",
    "resolve_qp_variables",
    "resolve_row_screening",
    "shift_plan",
]

FloatArray = NDArray[np.float64]

#: Names of the constraint families of docs/mpc.md, used as keys of ``MPCSolution.active_slacks``
#: and ``MPCEvaluation.violations``. Units: acceleration rad/s^2, torque N m, image px, force N,
#: terminal px, joint_position rad, joint_velocity rad/s, depth m.
CONSTRAINT_FAMILIES: tuple[str, ...] = (
    "acceleration",  # A, hard, Eq. 22b / 30
    "torque",  # T, Eq. 24-25 (step 0 hard, steps >= 1 soft if soft_torque_beyond_first)
    "image",  # I, soft, Eq. 27
    "force",  # F, soft, Eq. 28
    "terminal",  # E, soft, Eq. 26
    "joint_position",  # Q, soft, Eq. 22c
    "joint_velocity",  # Q, soft, Eq. 22c
    "depth",  # Z, soft, not in the paper: predicted depths >= min_depth_m (docs/mpc.md)
)


@params_dataclass
class MPCProgrammeParams:
    """The user-facing parameters of the programme of docs/mpc.md (Section 5.1).

    The top level of the ``proposed`` / ``classical`` controller parameters
    (:class:`~vampc.controllers.mpc.controller.MPCControllerParams` extends this class);
    :class:`MPCProgramme` adds the structure the controller derives from its class and rate.

    Attributes:
        horizon_steps: Prediction horizon N_p (paper: 6).
        control_horizon_steps: Control horizon N_c, 1 <= N_c <= N_p (paper: 5); u_i = u_{N_c-1}
            for i >= N_c.
        prediction_dt_s: Prediction step dt, s (paper: 0.1).
        q_x: Feature weight Q_x = Q_p = q_x I (Eq. 21), 1/px^2 (paper: 1000).
        q_u: Input weight Q_u = q_u I (Eq. 21), 1/(rad/s^2)^2 (paper: 0.001); q_x and q_u must
            not both be 0.
        k_fm_N_per_m: Predictor contact stiffness K_fm (Eq. 23), N/m (paper: 10000).
        terminal_tolerance_px: delta_tc of Eq. 26, px (paper: 100).
        force_tolerance_N: delta_f of Eq. 28, N (not given by the paper; 0.5).
        force_substeps: S: the force rows (Eq. 28) hold at the grid points, at the MPC times
            ``k / rate_Hz`` inside the first interval, and at the S - 1 interior points
            ``i dt + j dt / S`` of every later interval. 1: no points in the later intervals.
            Default 2 (their midpoints; docs/mpc.md for the cost of larger S).
        slack_penalty: rho, exact-penalty weight per unit of slack (each family's unit), for
            every family but the torque rows (``torque_slack_penalty_per_Nm``).
        torque_margin_Nm: m_T, torque rows use [T_min + m_T, T_max - m_T], N m. Not in the paper:
            a robustness margin for the drift of the measured state during the 20 ms between MPC
            updates (the torque generator recomputes the torque at 1 kHz); without it the
            commanded torque exceeds 20 N m by about 0.13 N m in the paper scenario.
        soft_torque_beyond_first: Torque rows of steps i >= 1 get slacks (step 0 stays hard).
        torque_margin_beyond_first_Nm: m_T', extra margin of the torque rows of steps i >= 1:
            they use [T_min + m_T + m_T', T_max - m_T - m_T'], N m (step 0 keeps m_T). Not in
            the paper: a reserve for braking (docs/mpc.md, "Braking under saturation"). The
            closed loop executes 20 ms of each plan's 0.1 s first step and re-plans, so a plan
            that saves its braking for a later step at the torque limit postpones it again at
            every call; with the future steps' limits tightened, the plan brakes earlier and
            the first step's looser limit leaves room to brake harder than planned. 0 turns it
            off.
        torque_slack_penalty_per_Nm: rho of the torque rows' slacks, per N m. Larger than
            ``slack_penalty`` so that the soft torque rows are exact (met whenever a plan within
            the limits exists): during the approach the feature error (up to about 250 px)
            gives the torque rows multipliers above 1e6, and with rho = 1e6 the plan assumed
            up to 6 N m of braking torque past the limit. 3e6 was not enough from the farthest
            start measured; 1e8 made the elastic QP at first contact on the paper case take
            20 ms (docs/mpc.md, "Braking under saturation").
        min_depth_m: Z_min, m: the depth rows (family ``depth``) ask every predicted depth
            ``Z_i`` (i >= 1) of every point to stay >= Z_min, and the linearisation evaluates
            the features of a predicted state with a depth below Z_min at Z_min instead of
            refusing it (docs/mpc.md, "Depth rows"). Not in the paper. The measured state's
            depths must still be > 0 (the real camera).
        depth_slack_penalty_per_m: rho of the depth rows' slacks, per m. 1e9: a millimetre of
            depth costs what a pixel of the image rows costs (``slack_penalty``); with 1e6 per
            m the QP of a plan that turns the camera away traded 0.2 m of depth for pixels.
        depth_activation_m: A depth row enters the QP only where the predicted depth at the
            guess is below this, m (> ``min_depth_m``); elsewhere it is an empty row
            (``-inf <= 0 <= inf``), so that plans with every depth above it are those of the
            programme without the rows, bit for bit.
        q_posture: Weight of the posture term, 1/rad^2 (>= 0; 0: none, the paper's cost): ``J +=
            q_posture sum_{i=1}^{N_p} (q_i - q_p)^T W (q_i - q_p)`` with W the damped projector
            onto the joint motion the features do not see at the measured joints
            (:mod:`~vampc.controllers.mpc.posture`, docs/mpc.md "Posture") and q_p the stage's
            ``posture_q_rad``. Not in the paper: it holds the self-motion of a joint chain the
            features do not pin (a 7-joint arm with a camera pose); 1000 on the 7-joint Panda
            (scenarios/panda_7dof_eye_in_hand.yaml).
    """

    horizon_steps: PositiveInt = 6
    control_horizon_steps: PositiveInt = 5
    prediction_dt_s: PositiveNum = 0.1
    q_x: NonNegativeNum = 1000.0
    q_u: NonNegativeNum = 0.001
    k_fm_N_per_m: PositiveNum = 10000.0
    terminal_tolerance_px: PositiveNum = 100.0
    force_tolerance_N: NonNegativeNum = 0.5
    force_substeps: PositiveInt = 2
    slack_penalty: PositiveNum = 1e6
    torque_margin_Nm: NonNegativeNum = 0.5
    soft_torque_beyond_first: Bool = True
    torque_margin_beyond_first_Nm: NonNegativeNum = 0.75
    torque_slack_penalty_per_Nm: PositiveNum = 1e7
    min_depth_m: PositiveNum = 0.02
    depth_slack_penalty_per_m: PositiveNum = 1e9
    depth_activation_m: PositiveNum = 0.05
    q_posture: NonNegativeNum = 0.0

    @field_validator("control_horizon_steps")
    @classmethod
    def _control_horizon(cls, value: int, info: ValidationInfo) -> int:
        n_p = info.data.get("horizon_steps")
        if n_p is not None and value > n_p:
            raise ValueError(f"must not exceed horizon_steps = {n_p}, got {value}")
        return value

    @field_validator("depth_activation_m")
    @classmethod
    def _depth_activation(cls, value: float, info: ValidationInfo) -> float:
        z_min = info.data.get("min_depth_m")
        if z_min is not None and not value > z_min:
            raise ValueError(f"must exceed min_depth_m = {z_min} m, got {value}")
        return value

    @field_validator("q_u")
    @classmethod
    def _weights(cls, value: float, info: ValidationInfo) -> float:
        if value == 0.0 and info.data.get("q_x") == 0.0:
            raise ValueError("q_x and q_u must not both be 0")
        return value

    def family_slack_penalty(self, family: str) -> float:
        """rho of the slacks of one constraint family (:data:`CONSTRAINT_FAMILIES`).

        ``torque_slack_penalty_per_Nm`` for ``"torque"``, ``depth_slack_penalty_per_m`` for
        ``"depth"``, ``slack_penalty`` for the others. The
        L1 merit of docs/mpc.md is ``J + sum_f rho_f * (sum of family f's slacks)``.

        Args:
            family: The family's name.
        """
        if family == "torque":
            return self.torque_slack_penalty_per_Nm
        if family == "depth":
            return self.depth_slack_penalty_per_m
        return self.slack_penalty


@params_dataclass
class MPCProgramme(MPCProgrammeParams):
    """Static definition of the nonlinear programme of docs/mpc.md (one per controller).

    The parameters of :class:`MPCProgrammeParams` plus the programme's structure, which the MPC
    controller sets from its class and rate (:meth:`from_params`) and a direct user of a solver
    may set by hand. Checked on construction (:class:`~vampc.errors.ConfigError` naming the key).

    Attributes:
        torque_limits: Include family T (False for the ``classical`` controller).
        force_limit: Include family F (False for the ``classical`` controller).
        force_first_interval_times_s: If not empty, the times in ``(0, dt)`` at which the force
            rows hold inside the first interval instead of its S - 1 points (offsets from the
            call; the controller passes the MPC times ``k / rate_Hz``, the part of the plan the
            closed loop executes before the first grid point).
    """

    torque_limits: Bool = True
    force_limit: Bool = True
    force_first_interval_times_s: tuple[Num, ...] = ()

    @field_validator("force_first_interval_times_s")
    @classmethod
    def _first_interval_times(
        cls, value: tuple[float, ...], info: ValidationInfo
    ) -> tuple[float, ...]:
        dt = info.data.get("prediction_dt_s")
        if dt is not None:
            tol = SUBSTEP_MERGE_FRACTION * dt
            for x in value:
                if not tol < x < dt - tol:
                    raise ValueError(f"must lie inside (0, dt = {dt}) s, got {x!r}")
        return value

    @classmethod
    def from_params(
        cls,
        params: MPCProgrammeParams,
        *,
        torque_limits: bool,
        force_limit: bool,
        force_first_interval_times_s: tuple[float, ...] = (),
    ) -> MPCProgramme:
        """The programme of ``params`` (the fields of :class:`MPCProgrammeParams`) and a structure.

        Args:
            params: The parameters (any subclass: only the programme's fields are read).
            torque_limits: Include family T.
            force_limit: Include family F.
            force_first_interval_times_s: The first interval's force times, s.
        """
        values = {f.name: getattr(params, f.name) for f in fields(MPCProgrammeParams)}
        return cls(
            **values,
            torque_limits=torque_limits,
            force_limit=force_limit,
            force_first_interval_times_s=force_first_interval_times_s,
        )


#: Memory the MPC's two dense QPs (hard and elastic, :class:`~vampc.controllers.mpc.qp.SoftQP`)
#: may take, bytes (2 GiB); :func:`check_qp_memory` refuses larger programmes before allocating.
QP_MEMORY_BUDGET_BYTES = 2 * 1024**3


@dataclass(frozen=True)
class DenseQPSize:
    """Dimensions and estimated memory of the MPC's dense QPs (docs/mpc.md, "Solver").

    Attributes:
        variables: Variables of the elastic QP: N_c n accelerations and one slack per soft row.
        rows: Constraint rows of the elastic QP (each soft row split into two one-sided rows).
        hard_variables: Variables of the hard QP (N_c n).
        hard_rows: Rows of the hard QP (every family's rows, no slacks).
        bytes: Estimated memory of both ProxSuite dense QPs, bytes: 8 (2 n_x + n_in)^2 each,
            ProxSuite's dense KKT system over the variables, the box and the inequality rows
            (the hard stage in the velocity changes has no box: 8 (n_x + n_in)^2).
    """

    variables: int
    rows: int
    hard_variables: int
    hard_rows: int
    bytes: float


def dense_qp_size(
    params: MPCProgrammeParams,
    n_joints: int,
    n_feature_coordinates: int,
    *,
    torque_and_force: bool,
    first_interval_times: int,
    depth_rows: bool = True,
    velocity_variables: bool = False,
    row_screening: str = "off",
) -> DenseQPSize:
    """The size of the dense QPs of a programme, counted from its parameters (nothing allocated).

    Rows per family (docs/mpc.md): torque N_p n (step 0 hard), image N_p 2k, force N_p plus the
    sub-steps (``first_interval_times`` or S - 1 in the first interval, S - 1 in each later one),
    terminal 1, joint positions and velocities N_p n each, depth N_p k (if ``depth_rows``); all
    soft except the hard torque rows.

    Args:
        params: The programme's parameters.
        n_joints: n.
        n_feature_coordinates: 2k.
        torque_and_force: With the torque (Eq. 24-25) and force (Eq. 28) families.
        first_interval_times: The number of force times inside the first interval (the MPC
            times ``k / rate_Hz`` < dt).
        depth_rows: With the depth rows (family ``depth``; absent where the depths cannot vary,
            :func:`~vampc.controllers.mpc.constraints.depths_vary`).
        velocity_variables: The QPs in the velocity changes (``SQPSettings.qp_variables``,
            :func:`resolve_qp_variables`): the acceleration box is N_c n more rows of both.
        row_screening: ``SQPSettings.row_screening``: with the screening
            (:func:`resolve_row_screening`), the hard stage's smaller ProxSuite QPs of about
            1/2, 1/4, ... of its rows (:class:`~vampc.controllers.mpc.qp.ScreenedQPSolver`)
            count too.
    """
    n, m = int(n_joints), int(n_feature_coordinates)
    n_p, n_c, s = params.horizon_steps, params.control_horizon_steps, params.force_substeps
    hard = soft = 0
    if torque_and_force:
        torque_soft = (n_p - 1) * n if params.soft_torque_beyond_first else 0
        hard += n_p * n - torque_soft
        first = first_interval_times if first_interval_times > 0 else s - 1
        soft += torque_soft + n_p + first + (n_p - 1) * (s - 1)
    soft += n_p * m + 1 + 2 * n_p * n  # image, terminal, joint positions and velocities
    if depth_rows:
        soft += n_p * (m // 2)
    n_u = n_c * n
    # ProxSuite's box over the hard stage's variables; in the velocity changes the box is rows.
    hard_box = n_u
    if velocity_variables:
        hard, hard_box = hard + n_u, 0
    variables, rows = n_u + soft, hard + 2 * soft
    kkt = 8.0 * ((2 * variables + rows) ** 2 + (n_u + hard_box + hard + soft) ** 2)
    if resolve_row_screening(row_screening, hard + soft):
        for size in working_set_capacities(hard + soft):
            kkt += 8.0 * (n_u + hard_box + size) ** 2
    return DenseQPSize(variables, rows, n_u, hard + soft, kkt)


def check_qp_memory(
    params: MPCProgrammeParams,
    n_joints: int,
    n_feature_coordinates: int,
    *,
    torque_and_force: bool,
    rate_Hz: float,
    depth_rows: bool = True,
    velocity_variables: bool = False,
    row_screening: str = "off",
) -> DenseQPSize:
    """Refuse a programme whose dense QPs would not fit :data:`QP_MEMORY_BUDGET_BYTES`.

    Args:
        params: The programme's parameters.
        n_joints: n.
        n_feature_coordinates: 2k.
        torque_and_force: With the torque and force families.
        rate_Hz: The MPC rate, Hz (its times inside the first interval are force rows).
        depth_rows: With the depth rows (:func:`dense_qp_size`).
        velocity_variables: The QPs in the velocity changes (:func:`dense_qp_size`).
        row_screening: ``SQPSettings.row_screening`` (:func:`dense_qp_size`).

    Returns:
        The size (:func:`dense_qp_size`), when it fits.

    Raises:
        ConfigError: Naming the parameter to lower (``rate_Hz`` if the force times of the first
            interval alone break the budget, else ``force_substeps``, else ``horizon_steps``),
            the estimate and the budget.
    """
    # k / rate_Hz < dt for k = 1 .. ceil(rate dt) - 1 (MPCControllerParams' first-interval times).
    first = max(0, math.ceil(rate_Hz * params.prediction_dt_s * (1.0 - 1e-9)) - 1)

    def size(first_times: int, substeps: int | None = None) -> DenseQPSize:
        p = params if substeps is None else _with_substeps(params, substeps)
        return dense_qp_size(
            p,
            n_joints,
            n_feature_coordinates,
            torque_and_force=torque_and_force,
            first_interval_times=first_times,
            depth_rows=depth_rows,
            velocity_variables=velocity_variables,
            row_screening=row_screening,
        )

    estimate = size(first)
    if estimate.bytes <= QP_MEMORY_BUDGET_BYTES:
        return estimate
    if torque_and_force and size(0).bytes <= QP_MEMORY_BUDGET_BYTES:
        key, fix = "rate_Hz", "lower rate_Hz or prediction_dt_s (force rows at every MPC time)"
    elif torque_and_force and size(first, 1).bytes <= QP_MEMORY_BUDGET_BYTES:
        key, fix = "force_substeps", "lower force_substeps"
    else:
        key, fix = "horizon_steps", "lower horizon_steps (and control_horizon_steps)"
    raise ConfigError(
        f"the MPC's dense QPs would need about {estimate.bytes / 1024**3:.3g} GiB "
        f"({estimate.variables} variables, {estimate.rows} rows for {n_joints} joints and "
        f"{n_feature_coordinates} feature coordinates), over the budget of "
        f"{QP_MEMORY_BUDGET_BYTES / 1024**3:g} GiB: {fix}",
        key=key,
        value=getattr(params, key, None),
    )


def _with_substeps(params: MPCProgrammeParams, substeps: int) -> MPCProgrammeParams:
    """The programme's parameters with another ``force_substeps`` (for the size estimate)."""
    values = {f.name: getattr(params, f.name) for f in fields(MPCProgrammeParams)}
    return MPCProgrammeParams(**{**values, "force_substeps": substeps})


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
        initial_penetration_m: phi0, the penetration along d at the call, m (> 0 inside the wall,
            < 0 the distance to it), finite: the controller's estimate of the contact (e.g. from
            a filtered force and the model's penetration). None: decided from this stage alone,
            ``F0 . d / K`` if the measured ``F0 . d > 0``, else the model plane's
            ``penetration_m(p(q0))`` (docs/mpc.md, "Prediction model"). Unused when no
            environment plane lies along d.
        contact_stiffness_N_per_m: K, the stiffness of the force model ``F = K max(0, phi)`` for
            this call, N/m (finite, > 0), e.g. an online estimate of the wall's stiffness; it
            also converts a measured force into phi0 when ``initial_penetration_m`` is None.
            None: the programme's ``k_fm_N_per_m``.
        torque_offset_Nm: What the controller adds to the torque generator's command, N m, shape
            (n,), held over the horizon (the disturbance observer's ``-r``): the applied torque
            is ``T + offset``, so the torque rows (Eq. 24-25) bound ``T_i + offset``. None: zeros.
        posture_q_rad: The posture q_p of the posture term (``MPCProgrammeParams.q_posture``),
            rad, shape (n,). None: ``q0``. Unused when ``q_posture`` is 0.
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
    initial_penetration_m: float | None = None
    contact_stiffness_N_per_m: float | None = None
    torque_offset_Nm: FloatArray | None = None
    posture_q_rad: FloatArray | None = None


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
        qp_solve_time_ms: Wall time spent inside ProxSuite (``update`` + ``solve`` of every QP
            of the call), ms: the bare QP share of ``solve_time_ms`` (0 for IPOPT).
        deadline_hit: True if the solve was cut short by its time budget
            (``SQPSettings.deadline_ms``); ``status`` is then ``"deadline"``.
        deadline_plan: Which plan a solve cut short returned (``""`` otherwise):
            ``"sqp_guess"`` (the SQP's current guess, mode ``sqp``), ``"qp_iterate"`` (the
            truncated QP's last iterate), ``"qp_solution"`` (the last QP solved to tolerance,
            mode ``sqp``), ``"warm_start"`` (the initial guess clipped to the box),
            ``"braking"`` (:meth:`~vampc.controllers.mpc.sqp.SQPSolver.braking_plan`, when no
            other keeps the force bound): of those that meet the hard rows (acceleration box,
            hard torque rows, linearised at the last guess, within
            :data:`~vampc.controllers.mpc.qp.HARD_FEASIBILITY_TOL`), the one that presses least
            past the force rows, then of lowest merit (docs/mpc.md, "Deadline"); the warm start
            if none meets them.
        continuation_u: For a solve cut short, the point the next call should start from
            (shifted), rad/s^2, shape (N_c, n): the furthest iterate it reached (the SQP's
            guess, or the truncated QP's iterate), clipped to the box; None otherwise (start
            from ``u``).
        deadline_peak_force_N: For a solve cut short, the largest force the plan returned
            predicts in its first prediction interval (its force rows, linearised at the last
            guess), N (0 for a solve not cut short).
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
    qp_solve_time_ms: float = 0.0
    deadline_hit: bool = False
    deadline_plan: str = ""
    continuation_u: FloatArray | None = None
    deadline_peak_force_N: float = 0.0


@dataclass(frozen=True)
class MPCEvaluation:
    """Exact nonlinear cost and constraint violations at a plan (for solver comparisons).

    Attributes:
        cost: J of Eq. 21 without slacks.
        violations: Family name -> largest violation of its rows (>= 0, family units).
        l1_violation: Family name -> sum of the violations of its soft rows (what rho multiplies).
        merit: cost + sum over the families of rho_f * the sum of their soft rows' violations
            (the L1 merit function; :meth:`MPCProgrammeParams.family_slack_penalty`).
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


#: ``SQPSettings.linearisation: auto`` uses the CasADi linearisation up to this many joints. The
#: virtual machine's instruction count grows about as n^3 (5 k at 2 joints, 141 k at 6: docs/
#: performance.md, "Lean RTI path"), at 2.5-4 ns each, against 100-270 us for the Pinocchio
#: linearisation: 3 times faster at 2 joints, 2.5 times slower at 6, even at about 4.
AUTO_CASADI_MAX_JOINTS = 3


#: ``SQPSettings.qp_variables: auto`` solves the QP in the velocity changes from this many free
#: control steps N_c on: what conditions the QP in U badly is the number of its blocks, not N_p.
#: Measured (docs/performance.md, "QP variables"; MPC step median in the closed loop, U -> y): at
#: N_c = 5 y costs 8-18 % at N_p = 6 and up to 45 % at N_p = 20 (the 7-joint Panda's maximum 61 ->
#: 181 ms there); at N_c = 9 the two-link arm, the UR5 and the 6-joint Panda are within 11 %
#: either way and the 7-joint Panda 3.3 -> 2.0 ms; at N_c = 19 and 39 the two-link arm's median
#: costs up to 25 % (its p99 falls), the UR5's is within 6 % at N_c = 19 and halves at 39, the
#: Pandas' are 2-12x shorter.
AUTO_VELOCITY_MIN_CONTROL_STEPS = 10


def resolve_qp_variables(
    setting: str, programme: MPCProgrammeParams
) -> Literal["acceleration", "velocity"]:
    """The QP variables ``SQPSettings.qp_variables`` asks for, with ``"auto"`` decided.

    ``"auto"``: ``"velocity"`` from :data:`AUTO_VELOCITY_MIN_CONTROL_STEPS` control steps on,
    else ``"acceleration"`` (docs/mpc.md, "QP variables").

    Args:
        setting: ``"auto"``, ``"acceleration"`` or ``"velocity"``.
        programme: The programme's parameters (its ``control_horizon_steps``).

    Returns:
        ``"acceleration"`` or ``"velocity"``.
    """
    if setting == "acceleration":
        return "acceleration"
    if setting == "velocity" or programme.control_horizon_steps >= AUTO_VELOCITY_MIN_CONTROL_STEPS:
        return "velocity"
    return "acceleration"


#: ``SQPSettings.row_screening: auto`` screens the hard stage's rows from this many rows (the rows
#: ProxSuite sees: the programme's, plus the acceleration box's in the velocity changes) on.
#: Measured (docs/performance.md, "Row screening"; ``vampc bench`` replays, step median / p99,
#: ms, off -> on): the two-link arm's 64 rows at N = 6 0.145 / 0.35 -> 0.170 / 0.48 (the
#: screening's own work, two products with every row and the working set's copy, about 25 us,
#: exceeds what ProxSuite saves), the UR5's 196 0.352 / 1.05 -> 0.361 / 0.70, the 6-joint Panda's
#: 196 0.497 / 1.31 -> 0.429 / 0.96, the 7-joint Panda's 0.935 / 2.89 -> 0.684 / 1.56; at N = 20
#: (242-837 rows) the medians 0-25 % shorter and the p99 tails 20-50 %.
AUTO_SCREENING_MIN_ROWS = 128


def resolve_row_screening(setting: str, n_rows: int) -> bool:
    """Whether the hard stage screens its rows (``SQPSettings.row_screening``, ``"auto"`` decided).

    ``"auto"``: from :data:`AUTO_SCREENING_MIN_ROWS` rows on.

    Args:
        setting: ``"auto"``, ``"on"`` or ``"off"``.
        n_rows: The rows of the hard stage's QP (ProxSuite's ``n_in``).

    Returns:
        True to screen (:class:`~vampc.controllers.mpc.qp.ScreenedQPSolver`).
    """
    if setting == "auto":
        return n_rows >= AUTO_SCREENING_MIN_ROWS
    return setting == "on"


@params_dataclass
class SQPSettings:
    """Settings of :class:`~vampc.controllers.mpc.sqp.SQPSolver` (the ``sqp`` block of the MPC).

    Attributes:
        mode: ``"rti"`` (real-time iteration: one linearisation and QP per MPC call, warm
            started from the shifted previous plan; the default) or ``"sqp"`` (iterate to
            ``step_tolerance_rad_s2`` or ``max_iterations``). Both give the same closed loop on
            the paper scenario (docs/performance.md); RTI meets the real-time targets, SQP to
            convergence does not in the contact phase.
        max_iterations: Cap on the SQP iterations (QPs) per call (mode ``sqp``).
        step_tolerance_rad_s2: Stop when ``||alpha dU||_inf`` falls below, rad/s^2.
        line_search: Backtrack on the L1 merit (else always take the full step).
        max_backtracks: Halvings of the step before the smallest one is taken anyway (>= 0).
        armijo: Sufficient-decrease fraction of the QP model's predicted decrease, in (0, 1).
        qp_eps_abs: ProxSuite absolute tolerance (on the QP rows scaled to unit norm, so about
            rad/s^2 along each row's normal; :class:`~vampc.controllers.mpc.qp.SoftQP`). 1e-6
            is three orders below ``step_tolerance_rad_s2``; 1e-7 made the degenerate QPs of a
            tool held at its force bound (many nearly parallel active force rows) take up to
            hundreds of ProxSuite iterations.
        qp_max_iterations: ProxSuite iteration cap per QP (of the elastic stage; the hard
            stage has its own, lower cap, :class:`~vampc.controllers.mpc.qp.SoftQP`).
        deadline_ms: Budget of one MPC solve, ms on the clock ``deadline_clock`` names (e.g.
            5, a quarter of the 20 ms period at 50 Hz), or None (YAML ``null``, the default) for
            no budget. Off by default: on made-up variants of the paper case (a 3x stiffer wall
            at 6 N from another start; 0.05 N of force noise) a 5 ms budget let the true force
            peak at 65-80 N and the command pass the torque limit by up to 2.7 N m, against
            7.5-10.7 N and 0.19 N m without it (docs/mpc.md, "Deadline"). The SQP checks the time
            between its iterations and before the elastic stage, and caps each ProxSuite solve's
            iterations by the time left and the measured time per iteration; a solve cut short
            returns the best plan it has that meets the hard rows (or the shifted warm start)
            with ``status="deadline"`` and ``deadline_hit`` set (docs/mpc.md, "Deadline").
        deadline_clock: What ``deadline_ms`` counts: ``"thread_cpu"`` (default; the CPU time of
            the solver's thread: on a core given to the controller it is the wall time, and on a
            shared machine or in simulation it leaves out the time the OS gives other processes,
            so the closed loop does not depend on the machine's load and stays reproducible) or
            ``"wall"`` (``time.perf_counter``: what a robot's control period sees; use it on the
            real-time target).
        linearisation: How each SQP iteration linearises the prediction: ``"pinocchio"`` (one
            Pinocchio pass per predicted state and batched NumPy,
            :class:`~vampc.controllers.mpc.prediction.Predictor`), ``"casadi"`` (one CasADi
            SX function of the plan evaluated in CasADi's virtual machine,
            :class:`~vampc.controllers.mpc.casadi_linearisation.CasadiPredictor`; the same model
            to rounding, about 1e-12 relative; needs the robot's URDF file and refuses scaled
            links) or ``"auto"`` (the default: ``"casadi"`` for robots of at most
            :data:`AUTO_CASADI_MAX_JOINTS` joints whose URDF has the controller's inertias, else
            ``"pinocchio"``). ``"casadi"`` is faster on a two-joint arm (RTI step median 0.24 ->
            0.15 ms on two_link_paper) and slower from six joints (UR5 0.41 -> 0.80 ms, Panda
            0.56 -> 1.52 ms; docs/performance.md, "Lean RTI path").
        qp_variables: The variables ProxSuite solves each QP in: ``"acceleration"`` (U
            itself), ``"velocity"`` (the velocity changes ``v_k = dq_k - dq0``, ``U = T y``
            with T constant and block bidiagonal,
            :class:`~vampc.controllers.mpc.variables.VelocityVariables`) or ``"auto"`` (the
            default: ``"velocity"`` from :data:`AUTO_VELOCITY_MIN_CONTROL_STEPS` control steps
            N_c, else ``"acceleration"``). The programme and its solution are the same (to
            the QP's tolerance); the QP in y is better conditioned at long horizons: MPC step
            median at N = 20 (``vampc bench``) on the 7-joint Panda 55.3 -> 6.4 ms, on the
            6-joint one 7.6 -> 3.1 ms, the UR5 1.83 -> 1.83 ms and the two-link arm 0.41 -> 0.49
            ms with shorter p99 tails (docs/performance.md, "QP variables").
        row_screening: Whether the hard stage hands ProxSuite only the rows that may bind:
            ``"on"``, ``"off"`` or ``"auto"`` (the default: on from
            :data:`AUTO_SCREENING_MIN_ROWS` rows). The rows within
            :data:`~vampc.controllers.mpc.screening.SCREENING_MARGIN` of a bound at the warm
            start or active in the previous solve; every other row is checked at the solution,
            and those violated join and the QP is solved again (exact: the same QP solution to
            ``qp_eps_abs``; :class:`~vampc.controllers.mpc.qp.ScreenedQPSolver`). The UR5's
            hard QP at N = 20 has 758 rows, none active at the median step; ``vampc bench``
            step median / p99 there 1.83 / 9.26 -> 1.48 / 5.28 ms (docs/performance.md, "Row
            screening").
    """

    mode: Literal["sqp", "rti"] = "rti"
    max_iterations: PositiveInt = 10
    step_tolerance_rad_s2: PositiveNum = 1e-3
    line_search: Bool = True
    max_backtracks: Annotated[int, Field(strict=True, ge=0)] = 6
    armijo: Annotated[float, Field(strict=True, gt=0.0, lt=1.0)] = 1e-4
    qp_eps_abs: PositiveNum = 1e-6
    qp_max_iterations: PositiveInt = 1000
    deadline_ms: PositiveNum | None = None
    deadline_clock: Literal["thread_cpu", "wall"] = "thread_cpu"
    linearisation: Literal["auto", "pinocchio", "casadi"] = "auto"
    qp_variables: Literal["auto", "acceleration", "velocity"] = "auto"
    row_screening: Literal["auto", "on", "off"] = "auto"


def check_stage(
    stage: MPCStage, programme: MPCProgramme, context: ControllerContext | None = None
) -> None:
    """Check a hand-built :class:`MPCStage` against a programme (and a controller context).

    The solvers do not check their stages (the MPC controller builds them correct by
    construction, and the check would run at every call): call this first on a stage built by
    hand.

    Args:
        stage: The data of one MPC call.
        programme: The programme the stage is for (N_p, the force sub-steps).
        context: If given, the joint count and feature dimension must also match its robot and
            feature model; else they are read from ``stage.q0`` and ``stage.features_px``.

    Raises:
        ControllerError: Naming the first field of the stage with a wrong shape or a non-finite
            value (NaN force bounds; +-inf force bounds mean no bound and are allowed), a
            non-finite ``initial_penetration_m``, or a ``contact_stiffness_N_per_m`` that is not
            a finite number > 0.
    """
    if context is not None:
        n, m = int(context.robot.n), int(context.features.dim)
    else:
        n, m = (int(np.size(stage.q0)), int(np.size(stage.features_px)))
    n_p = programme.horizon_steps
    if not math.isfinite(stage.t_s):
        raise ControllerError(f"MPC stage: t_s must be finite, got {stage.t_s}")
    n_sub = force_substep_schedule(programme).count
    arrays: tuple[tuple[str, object, tuple[int, ...], bool], ...] = (
        ("q0", stage.q0, (n,), True),
        ("dq0", stage.dq0, (n,), True),
        ("features_px", stage.features_px, (m,), True),
        ("force_world_N", stage.force_world_N, (3,), True),
        ("force_direction_world", stage.force_direction_world, (3,), True),
        ("reference_features_px", stage.reference_features_px, (n_p, m), True),
        ("force_upper_N", stage.force_upper_N, (n_p,), False),
        ("force_upper_substeps_N", stage.force_upper_substeps_N, (n_sub,), False),
        ("torque_offset_Nm", stage.torque_offset_Nm, (n,), True),
        ("posture_q_rad", stage.posture_q_rad, (n,), True),
    )
    optional = ("force_upper_substeps_N", "torque_offset_Nm", "posture_q_rad")
    for name, value, shape, finite in arrays:
        if value is None and name in optional:
            continue
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != shape:
            raise ControllerError(f"MPC stage: {name} must have shape {shape}, got {arr.shape}")
        if finite and not np.all(np.isfinite(arr)):
            raise ControllerError(f"MPC stage: {name} must be finite, got {arr.tolist()}")
        if not finite and np.any(np.isnan(arr)):
            raise ControllerError(f"MPC stage: {name} must not be NaN, got {arr.tolist()}")
    phi0 = stage.initial_penetration_m
    if phi0 is not None and not _is_finite_number(phi0):
        raise ControllerError(
            f"MPC stage: initial_penetration_m must be a finite number (m) or None, got {phi0!r}"
        )
    stiffness = stage.contact_stiffness_N_per_m
    if stiffness is not None and not (_is_finite_number(stiffness) and float(stiffness) > 0.0):
        raise ControllerError(
            "MPC stage: contact_stiffness_N_per_m must be a finite number > 0 (N/m) or None, "
            f"got {stiffness!r}"
        )


def _is_finite_number(value: object) -> bool:
    """True for a real, finite number (not a bool, not an array)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        return False
    return math.isfinite(float(value))
