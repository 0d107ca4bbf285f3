"""The visual-admittance MPC controllers `proposed` (Controller 1) and `classical` (Controller 2).

Per call, at the plant rate (1 kHz, Section 5.2):

1. the visual admittance (:class:`~vampc.controllers.admittance.VisualAdmittance`, Eq. 16-19)
   advances one force-sensor sample and gives the image offset ``e_s``; ``s_r = s_d + e_s``;
2. when due (every ``1 / rate_Hz`` s: 50 Hz, with the camera frames), the MPC of docs/mpc.md is
   solved from the observation (``q, dq``, the last camera frame, the measured force) with the
   references ``s_r,i = s_d(t + i dt) + e_s(t)`` and the force bounds
   ``F*(t + i dt) + delta_f`` at the grid points and ``F*(t + tau_k) + delta_f`` at the force
   sub-steps (the MPC times ``t + k / rate_Hz`` in the first interval, every
   ``dt / force_substeps`` in the later ones; docs/mpc.md), warm-started from the previous plan
   shifted by the elapsed time (:func:`~vampc.controllers.mpc.sqp.shift_plan`);
3. the torque generator (:mod:`vampc.controllers.torque_generator`) turns the planned
   acceleration of the current step, ``u_0`` of the last plan, into
   ``tau_cmd = M u_0 + C dq + G + J^T F_meas`` with the measured state and force;
4. unless ``disturbance_observer`` is None, the generalized-momentum observer
   (:mod:`vampc.controllers.disturbance_observer`) estimates the torque ``r`` the robot model
   gets wrong and ``tau = tau_cmd - r`` is returned; the MPC's torque rows bound ``T - r``
   (the stage's ``torque_offset_Nm``), the torque actually applied (docs/mpc.md,
   "Disturbance observer").

Camera faults (docs/reliability.md "Faults"): the MPC's measured features are those of the last
frame that *arrived*, moved to the current joint state by the feature model,
``s0 = s_frame + s(q0) - s(q_frame)`` with ``q_frame`` the joints at the frame's capture; a
dropped or late frame therefore holds the last prediction (a held frame is never taken for a
new one), and the MPC keeps solving at its rate. A lost feature or a state outside the safe set
is handled by the controlled stop of :mod:`vampc.controllers.safety`, not here.

``proposed`` stacks every constraint family of docs/mpc.md; ``classical`` is the same MPC
without the torque (Eq. 24-25) and force (Eq. 28) constraints (Section 5.1, Controller 2). The
solver is chosen by the parameter ``solver``: ``proxsuite`` (the SQP,
:class:`~vampc.controllers.mpc.sqp.SQPSolver`, settings ``sqp``, modes ``rti`` and ``sqp``) or
``ipopt`` (the CasADi reference, :class:`~vampc.controllers.mpc.ipopt.IpoptSolver`). The
parameters nest (:class:`MPCControllerParams`): the programme's at the top level,
``admittance: {...}`` and ``sqp: {...}`` below.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Any, ClassVar, Literal, get_args

import numpy as np
from pydantic import field_validator, model_validator

from vampc._validation import fit_and_finite
from vampc.controllers.admittance import AdmittanceParams, VisualAdmittance
from vampc.controllers.base import (
    STOP_REQUEST,
    Controller,
    ControllerContext,
    ControlOutput,
    FloatArray,
    Observation,
    register_controller,
)
from vampc.controllers.disturbance_observer import DisturbanceObserver, DisturbanceObserverParams
from vampc.controllers.force_estimation import ForceEstimate, ForceEstimationParams, ForceEstimator
from vampc.controllers.force_reference import ForceReference, ForceReferenceParams
from vampc.controllers.mpc.constraints import depths_vary
from vampc.controllers.mpc.problem import (
    MPCProgramme,
    MPCProgrammeParams,
    MPCSolution,
    MPCSolver,
    MPCStage,
    SQPSettings,
    check_qp_memory,
    resolve_qp_variables,
    shift_plan,
)
from vampc.controllers.mpc.substeps import force_substep_schedule
from vampc.controllers.torque_generator import TorqueGenerator
from vampc.errors import ConfigError, ControllerError
from vampc.model.contact import find_contact_plane
from vampc.params import (
    Bool,
    FiniteNum,
    NonNegativeNum,
    PositiveInt,
    PositiveNum,
    params_dataclass,
)

__all__ = [
    "SOLVERS",
    "ClassicalMPC",
    "ClassicalMPCParams",
    "MPCController",
    "MPCControllerParams",
    "MPCStep",
    "ProposedMPC",
    "SolverName",
    "make_solver",
]

#: Names of the MPC solvers (``MPCControllerParams.solver``).
SolverName = Literal["proxsuite", "ipopt"]
#: Names accepted by ``MPCControllerParams.solver``.
SOLVERS: tuple[str, ...] = get_args(SolverName)
# A slack larger than this (family units) is reported as an event.
_SLACK_EVENT_TOL = 1e-6
# Tolerance on "the MPC is due", s.
_DUE_EPS_S = 1e-9


@params_dataclass
class MPCControllerParams(MPCProgrammeParams):
    """Parameters of the ``proposed`` and ``classical`` MPC controllers (Section 5.1).

    The programme's parameters (:class:`~vampc.controllers.mpc.problem.MPCProgrammeParams`:
    ``horizon_steps``, ``control_horizon_steps``, ``prediction_dt_s``, ``q_x``, ``q_u``,
    ``k_fm_N_per_m``, ``terminal_tolerance_px``, ``force_tolerance_N``, ``force_substeps``,
    ``slack_penalty``, ``torque_margin_Nm``, ``soft_torque_beyond_first``,
    ``torque_margin_beyond_first_Nm``, ``torque_slack_penalty_per_Nm``) at the top level, the
    visual admittance and the SQP nested::

        proposed:
          horizon_steps: 6
          rate_Hz: 50
          admittance: {kp: 5.0e-4, stiffness_N_per_m: 0}   # or null: no admittance
          sqp: {mode: rti, max_iterations: 10}

    Which constraint families are present (``proposed``: all; ``classical``: no torque and
    force rows) and the force times inside the first interval (``k / rate_Hz``) are not
    parameters: the controller sets them (:meth:`programme`). Checked on construction
    (:class:`~vampc.errors.ConfigError` naming the dotted key, e.g. ``sqp.max_iterations``).

    Attributes:
        rate_Hz: MPC rate, Hz (paper: 50, with the camera). The controller itself is called at
            the plant rate; the torque generator and the admittance run at every call.
        solver: ``"proxsuite"`` (the SQP, settings ``sqp``) or ``"ipopt"`` (the CasADi/IPOPT
            reference, which always solves to convergence and does not read ``sqp``).
        warm_start_shift: Shift the previous plan by the elapsed time (else reuse it as is).
        admittance: Gains of the visual admittance
            (:class:`~vampc.controllers.admittance.AdmittanceParams`), or None (YAML ``null``)
            for none: s_r = s_d, no force feedback.
        force_estimation: The force estimator
            (:class:`~vampc.controllers.force_estimation.ForceEstimationParams`: filter, tare,
            contact hysteresis, online wall estimate), or None for the paper's raw force
            everywhere (and ``k_fm_N_per_m`` as the force model's stiffness).
        force_reference: Placement of the reference in the estimated wall
            (:class:`~vampc.controllers.force_reference.ForceReferenceParams`: feed-forward,
            correction, release, soft landing; beyond the paper, docs/theory.md), or None for
            the paper's generator with the ``admittance`` gains. Needs ``force_estimation``.
        contact_feedforward_margin_N: The torque generator's contact feed-forward (the
            estimated wall's force, :func:`contact_feedforward_N`) never exceeds the filtered
            measured force by more than this, N (>= 0).
        force_margin_N: m_F: the force rows (Eq. 28) bound ``F*(t) + delta_f - m_F``, N (>= 0,
            below ``force_tolerance_N``). Not in the paper: like ``torque_margin_Nm``, a margin for
            what happens between MPC updates (the 1 kHz loop, the disturbance observer), so that
            the true force stays under ``F* + delta_f``.
        force_unload_time_s: T_u: ahead of each decrease of F* (a segment's end) the force
            rows bound the line from the force before to the force after over the last T_u of
            the segment, where that is lower than F*
            (:meth:`~vampc.model.references.ForceCommand.unloading_bound_N`), s (> 0), or None
            for the command as it is. Not in the paper: at a step down of F* the plan must
            otherwise drop the whole force between two sub-steps, which the hard stage cannot
            (the elastic QP then took 4.4 ms of ProxSuite at the paper case's 4 s step); the
            true force must fall under ``F* + delta_f`` at the step anyway. The force reference
            follows the same profile one prediction interval ahead (the tool lags it).
        feature_offset_time_constant_s: The MPC starts from the feature model at the measured
            joints plus the camera-model offset ``s_frame - s(q_frame)`` low-passed with this
            time constant over the frames (:func:`feature_offset_step_px`), s (>= 0; 0: the last
            frame moved to the current joints, as the paper): pixel noise is averaged out, a
            calibration error kept.
        sqp: Settings of the ProxSuite SQP (:class:`~vampc.controllers.mpc.problem.SQPSettings`:
            ``mode`` ``rti`` or ``sqp``, ``max_iterations``, ``step_tolerance_rad_s2``, ...).
        disturbance_observer: The generalized-momentum observer of the robot model's torque
            error, subtracted from the torque generator's command
            (:class:`~vampc.controllers.disturbance_observer.DisturbanceObserverParams`:
            ``bandwidth_per_s``), or None (YAML ``null``) for none.
        deadline_stop_solves: With ``sqp.deadline_ms``: after this many consecutive MPC solves
            cut short by the budget whose plan presses, in its first prediction interval
            (``MPCSolution.deadline_peak_force_N``), more than ``force_tolerance_N`` past the
            highest force bound of the solve (or the measured force, when a falling bound has
            left it behind but under the highest bound of the last prediction interval), the
            controller asks for the controlled stop (``STOP_REQUEST``; docs/mpc.md
            "Deadline"), or None (YAML ``null``) for never. Not in the paper: a budget the QP
            does not fit in otherwise ends in plans that press on (the UR5 at N = 20 with
            5 ms: 18-190 N past a 10 N command, docs/mpc.md).
        posture_q_rad: The posture q_p of the posture term (``q_posture``), rad, one value per
            active joint; None (YAML ``null``): the joints measured at the first MPC solve
            after a reset (the start posture). Unused when ``q_posture`` is 0.
    """

    #: Keys of the former flat layout -> their place now (refused with that message).
    MOVED_KEYS: ClassVar[Mapping[str, str]] = {
        "mode": "sqp.mode",
        "sqp_max_iterations": "sqp.max_iterations",
        "sqp_tolerance_rad_s2": "sqp.step_tolerance_rad_s2",
        **{f"admittance_{f.name}": f"admittance.{f.name}" for f in fields(AdmittanceParams)},
    }

    rate_Hz: PositiveNum = 50.0
    solver: SolverName = "proxsuite"
    warm_start_shift: Bool = True
    admittance: AdmittanceParams | None = AdmittanceParams()
    force_estimation: ForceEstimationParams | None = ForceEstimationParams()
    force_reference: ForceReferenceParams | None = ForceReferenceParams()
    contact_feedforward_margin_N: NonNegativeNum = 0.5
    feature_offset_time_constant_s: NonNegativeNum = 0.3
    force_margin_N: NonNegativeNum = 0.2
    force_unload_time_s: PositiveNum | None = 0.2
    sqp: SQPSettings = SQPSettings()
    disturbance_observer: DisturbanceObserverParams | None = DisturbanceObserverParams()
    deadline_stop_solves: PositiveInt | None = 3
    posture_q_rad: tuple[FiniteNum, ...] | None = None

    @model_validator(mode="after")
    def _force_path_consistent(self) -> MPCControllerParams:
        if self.force_margin_N >= self.force_tolerance_N and self.force_margin_N > 0.0:
            raise ConfigError(
                f"must be below force_tolerance_N ({self.force_tolerance_N:g} N): the force rows "
                "bound F* + force_tolerance_N - force_margin_N",
                key="force_margin_N",
                value=self.force_margin_N,
            )
        if self.force_reference is not None and self.force_estimation is None:
            raise ConfigError(
                "the force reference places the reference in the estimated wall: it needs "
                "force_estimation (force_estimation: {} for its defaults), or set "
                "force_reference: null for the paper's generator",
                key="force_reference",
            )
        admittance = self.admittance
        if (
            self.force_reference is not None
            and admittance is not None
            and admittance != AdmittanceParams()
        ):
            raise ConfigError(
                "the admittance gains (Eq. 16-19) are used by the paper's generator only; with "
                "force_reference (the default) the correction has its own law "
                "(force_reference.correction_time_constant_s): set force_reference: null to use "
                "these gains, or leave admittance at its defaults",
                key="admittance",
            )
        return self

    @field_validator("admittance", mode="before")
    @classmethod
    def _admittance_is_not_a_flag(cls, value: object) -> object:
        if isinstance(value, bool):
            raise ValueError(
                f"'admittance: {str(value).lower()}' was replaced: give the admittance gains as a "
                "mapping (admittance: {kp: 5.0e-4, ...}; {} for the defaults), or "
                "'admittance: null' to switch the admittance off"
            )
        return value

    def programme(self, *, torque_and_force: bool) -> MPCProgramme:
        """The :class:`~vampc.controllers.mpc.problem.MPCProgramme` of these parameters.

        Args:
            torque_and_force: Include the torque (Eq. 24-25) and force (Eq. 28) families.
        """
        return MPCProgramme.from_params(
            self,
            torque_limits=torque_and_force,
            force_limit=torque_and_force,
            force_first_interval_times_s=self.mpc_times_in_first_interval_s(),
        )

    def mpc_times_in_first_interval_s(self) -> tuple[float, ...]:
        """The MPC times ``k / rate_Hz`` strictly inside ``(0, prediction_dt_s)``, s."""
        period, dt = 1.0 / self.rate_Hz, self.prediction_dt_s
        times = []
        k = 1
        while k * period < dt * (1.0 - 1e-9):
            times.append(k * period)
            k += 1
        return tuple(times)


def make_solver(
    context: ControllerContext, programme: MPCProgramme, params: MPCControllerParams
) -> MPCSolver:
    """Build the MPC solver that ``params.solver`` names (``proxsuite`` or ``ipopt``).

    Args:
        context: The controller's models and limits.
        programme: The programme.
        params: The controller parameters (``solver``; ``sqp`` for ProxSuite).

    Returns:
        The solver (built once; reuse it for every MPC call).
    """
    if params.solver == "ipopt":
        from vampc.controllers.mpc.ipopt import IpoptSolver

        return IpoptSolver(context, programme)
    from vampc.controllers.mpc.sqp import SQPSolver

    return SQPSolver(context, programme, params.sqp)


def feature_offset_step_px(
    offset_px: FloatArray | None, measured_px: FloatArray, dt_s: float, time_constant_s: float
) -> FloatArray:
    """One camera frame of the camera-model offset's low-pass, ``o += (1 - a)(m - o)``.

    ``m = s_frame - s(q_frame)`` is the measured offset of the frame's pixels from the feature
    model at the frame's joints (calibration error plus pixel noise), ``a = exp(-dt / T)``; the
    first frame initialises the filter. Beyond the paper: the MPC starts from ``s(q0) + o``.

    Args:
        offset_px: The filtered offset so far, px, or None before the first frame.
        measured_px: ``m``, px, shape (2k,).
        dt_s: Time since the previous frame, s (inf for the first).
        time_constant_s: ``T``, s (> 0).

    Returns:
        The new filtered offset, px (a new array).
    """
    if offset_px is None or not math.isfinite(dt_s):
        return np.array(measured_px, dtype=float)
    keep = math.exp(-max(dt_s, 0.0) / time_constant_s)
    return measured_px + keep * (offset_px - measured_px)


def along_force_from_joints_px(
    features_px: FloatArray,
    desired_px: FloatArray,
    image_direction_px_per_m: FloatArray,
    offset_along_force_m: float,
) -> FloatArray:
    """Features whose component along the image of d comes from the joints (beyond the paper).

    ``s0 + u (u . (s_d + m e) - u . s0)`` with ``m = J_s J^+ d`` (px/m), ``u = m / |m|`` and ``e``
    the tool's offset from the desired point along d measured by the joints (m): the camera
    keeps every other image direction.

    Args:
        features_px: ``s0``, px, shape (2k,).
        desired_px: ``s_d(t)``, px, shape (2k,).
        image_direction_px_per_m: ``m``, px/m, shape (2k,).
        offset_along_force_m: ``e = d . (p(q0) - p_d(t))``, m.

    Returns:
        The features, px (a new array).
    """
    m = image_direction_px_per_m
    u = m / math.sqrt(float(m @ m))
    target = float(u @ desired_px) + offset_along_force_m * float(u @ m)
    return features_px + u * (target - float(u @ features_px))


def _prior_stiffness_N_per_m(context: ControllerContext, params: MPCControllerParams) -> float:
    """The estimator's prior: the controller's plane along the command, else ``k_fm_N_per_m``."""
    plane = find_contact_plane(context.environment, context.force_command.direction_world)
    if plane is not None and plane.stiffness_N_per_m > 0.0:
        return float(plane.stiffness_N_per_m)
    return float(params.k_fm_N_per_m)


def contact_feedforward_N(
    estimate: ForceEstimate, direction_world: FloatArray, margin_N: float
) -> FloatArray:
    """The contact force the torque generator compensates, ``J^T F`` (beyond the paper).

    ``F = d clip(k_est max(0, pen), F_f, F_f + margin)`` with ``F_f = max(0, F_filtered . d)``:
    the estimated wall's force at the measured joints (no noise, no filter lag), kept between
    the filtered measured force and that force plus ``margin_N``. The upper cap stops an
    over-estimated stiffness from pushing the tool in by more than the margin (a negative spring
    of ``k_est - k``); the lower one compensates a touch the estimator has not yet called contact
    (a light touch would otherwise hold the tool back for ever). The paper compensates the raw
    measured force, which puts the sensor noise straight into the torque and, once filtered,
    acts as a damper of ``k tau_filter`` on the tool.

    Args:
        estimate: The force estimator's estimate at this sample.
        direction_world: Unit force direction d, world.
        margin_N: The cap's margin over the filtered measured normal force, N.

    Returns:
        The force on the environment, world, N, shape (3,).
    """
    measured_N = max(estimate.normal_force_N, 0.0)
    model_N = estimate.stiffness_N_per_m * max(0.0, estimate.penetration_m)
    force_N = min(max(model_N, measured_N), measured_N + margin_N)
    return np.asarray(direction_world, dtype=float) * force_N


@dataclass(frozen=True, eq=False)
class MPCStep:
    """One MPC step of the closed loop, as passed to ``MPCController.on_step``.

    Attributes:
        stage: The data of the call (built by the controller).
        initial_guess: The warm start passed to the solver, rad/s^2, shape (N_c, n), or None.
        solution: The solver's solution.
        wall_time_ms: Wall time of the whole step (building the stage and solving), ms.
    """

    stage: MPCStage
    initial_guess: FloatArray | None
    solution: MPCSolution
    wall_time_ms: float


class MPCController(Controller):
    """Visual-admittance MPC with a 1 kHz torque generator (see module docstring).

    Subclasses set ``name`` and ``torque_and_force`` (whether families T and F are stacked).
    The solver is the one ``params.solver`` names, with ``params.sqp`` (:func:`make_solver`).

    Args:
        context: The controller's models, limits and references.
        params: The parameters (default :class:`MPCControllerParams`).
        on_step: Called after every MPC step with its :class:`MPCStep` (stage, warm start,
            solution, wall time), e.g. to record or time the steps (``vampc bench``); also
            settable later as the attribute ``on_step``. It must not modify what it receives.

    Attributes:
        programme: The programme (built once from ``params``).
        solver: The MPC solver (built once).
        torque_generator: The torque generator.
        admittance: The visual admittance, or None when ``params.admittance`` is None.
        disturbance_observer: The disturbance observer, or None when
            ``params.disturbance_observer`` is None.
        solution: The last MPC solution, or None before the first call.
        on_step: The MPC-step hook, or None.
    """

    Params: ClassVar[type] = MPCControllerParams
    torque_and_force: ClassVar[bool] = True

    def __init__(
        self,
        context: ControllerContext,
        params: MPCControllerParams | None = None,
        *,
        on_step: Callable[[MPCStep], None] | None = None,
    ):
        super().__init__(context, params)
        p: MPCControllerParams = self.params
        check_qp_memory(  # before anything of the programme's size is allocated
            p,
            context.robot.n,
            context.features.dim,
            torque_and_force=self.torque_and_force,
            rate_Hz=p.rate_Hz,
            depth_rows=depths_vary(context.features),
            velocity_variables=resolve_qp_variables(p.sqp.qp_variables, p) == "velocity",
            row_screening=p.sqp.row_screening,
        )
        if p.posture_q_rad is not None and len(p.posture_q_rad) != context.robot.n:
            raise ConfigError(
                f"must have one value per active joint ({context.robot.n}), got "
                f"{len(p.posture_q_rad)}",
                key="posture_q_rad",
                value=list(p.posture_q_rad),
            )
        self.programme = p.programme(torque_and_force=self.torque_and_force)
        # q_p of the posture term: the parameter's, else the first solve's measured joints.
        self._posture_param = (
            None if p.posture_q_rad is None else np.array(p.posture_q_rad, dtype=float)
        )
        self.solver: MPCSolver = make_solver(context, self.programme, p)
        self.torque_generator = TorqueGenerator(context.robot, context.torque_limit_Nm)
        self.admittance = (
            VisualAdmittance(context, p.admittance)
            if p.admittance is not None and p.force_reference is None
            else None
        )
        self.force_reference = (
            ForceReference(
                context,
                p.force_reference,
                unload_time_s=p.force_unload_time_s,
                unload_lead_s=p.prediction_dt_s,
            )
            if p.admittance is not None and p.force_reference is not None
            else None
        )
        self.force_estimator = (
            None
            if p.force_estimation is None
            else ForceEstimator(
                context.environment,
                p.force_estimation,
                prior_stiffness_N_per_m=_prior_stiffness_N_per_m(context, p),
                rate_Hz=context.plant_rate_Hz,
            )
        )
        self.disturbance_observer = (
            DisturbanceObserver(
                context.robot, p.disturbance_observer, torque_limit_Nm=context.torque_limit_Nm
            )
            if p.disturbance_observer is not None
            else None
        )
        self.on_step = on_step
        self.mpc_period_s = 1.0 / p.rate_Hz
        self._plant_dt_s = 1.0 / context.plant_rate_Hz
        self._dt_steps = p.prediction_dt_s * np.arange(1, p.horizon_steps + 1)
        self._substep_times_s = force_substep_schedule(self.programme).time_s
        # The force bounds' offsets from the call: the grid points, then the sub-steps.
        self._force_offsets_s = np.concatenate([self._dt_steps, self._substep_times_s])
        self._zero_offset = np.zeros(context.features.dim)
        self._joints_shape = (context.robot.n,)
        self.reset()

    def reset(self) -> None:
        """Forget the plan, the warm starts, the admittance and the observer state."""
        self.solver.reset()
        if self.admittance is not None:
            self.admittance.reset()
        if self.force_reference is not None:
            self.force_reference.reset()
        if self.force_estimator is not None:
            self.force_estimator.reset()
        if self.disturbance_observer is not None:
            self.disturbance_observer.reset()
        self.solution: MPCSolution | None = None
        # (u_0, the info's entries of the solution) of the last solve; set by _solve before
        # the first use.
        self._solution_info: tuple[FloatArray, Mapping[str, Any]] = (self._zero_offset, {})
        self._solve_time_s = -math.inf
        self._next_solve_s = -math.inf
        self._frame_time_s = -math.inf
        self._q_frame: FloatArray | None = None
        self._feature_offset_px: FloatArray | None = None
        # Consecutive solves cut short with a plan pressing past the force bound
        # (deadline_stop_solves), and the force bounds of the recent solves (time, highest).
        self._force_unsafe_solves = 0
        self._force_bounds_N: deque[tuple[float, float]] = deque()
        self._posture_q = self._posture_param

    def step(self, obs: Observation) -> ControlOutput:
        """One call at the plant rate: admittance, MPC when due, torque generator.

        Raises:
            ControllerError: If ``obs.q`` or ``obs.dq`` is not n finite values, or the force the
                torque generator compensates is not finite (checked here once: the torque
                generator and the observer then run without their own checks).
        """
        q, dq = self._checked_joints(obs)
        # The feature model at this call's q when this call evaluated it (a new frame without
        # latency), for the MPC's s0 of the same call; None otherwise.
        model_px_at_q: FloatArray | None = None
        if obs.new_camera_frame or self._q_frame is None:
            # The joint positions of the frame's capture (they differ from q under latency).
            q_frame = q if obs.camera_q is None else obs.camera_q
            self._q_frame = np.array(q_frame, dtype=float)
            frame_dt_s = obs.camera_time_s - self._frame_time_s
            self._frame_time_s = obs.camera_time_s
            if self.params.feature_offset_time_constant_s > 0.0:
                model_px = self.context.features.features(self._q_frame)
                # The same joints (no latency, or the frame taken at this call): the same model
                # features (one evaluation instead of two, the MPC's s0 below).
                if obs.camera_q is None or self._q_frame.tolist() == q.tolist():
                    model_px_at_q = model_px
                self._feature_offset_px = feature_offset_step_px(
                    self._feature_offset_px,
                    np.asarray(obs.features_px, dtype=float) - model_px,
                    frame_dt_s,
                    self.params.feature_offset_time_constant_s,
                )
        estimate: ForceEstimate | None = None
        position: FloatArray | None = None
        if self.force_estimator is not None:
            # Filter, tare, contact and the wall's estimate (docs/force_estimation.md).
            position = self.context.robot.ee_position_unchecked(q)
            estimate = self.force_estimator.update(
                obs.force_world_N,
                obs.force_valid,
                position,
                obs.force_direction_world,
                self._plant_dt_s,
            )
        if self.force_reference is not None and estimate is not None and position is not None:
            offset = self.force_reference.update(obs, self._plant_dt_s, estimate, position)
        elif self.admittance is not None:
            offset = self.admittance.update(obs, self._plant_dt_s)
        else:
            offset = self._zero_offset
        s_r = np.asarray(obs.desired_features_px, dtype=float) + offset
        solve_ms = None
        solved = False
        if self.solution is None or obs.t_s >= self._next_solve_s - _DUE_EPS_S:
            self._solve(obs, offset, estimate, position, model_px_at_q)
            solve_ms = self.solution.solve_time_ms if self.solution is not None else None
            solved = True
        # The parts of the info that change only when the MPC solves (read-only, shared by the
        # calls until the next solve).
        u0, solution_info = self._solution_info
        force = (
            np.asarray(obs.force_world_N, dtype=float)
            if estimate is None
            else contact_feedforward_N(
                estimate, obs.force_direction_world, self.params.contact_feedforward_margin_N
            )
        )
        if force.shape != (3,):
            raise ControllerError(f"force_world_N must be a finite 3-vector, got {force}")
        fx, fy, fz = force.tolist()
        if not math.isfinite(fx + fy + fz):
            raise ControllerError(f"force_world_N must be a finite 3-vector, got {force}")
        # Eq. 24 solved for T; J^T 0 = 0: no Jacobian for a zero force.
        torque, contact = self.torque_generator.torque_unchecked(
            q, dq, u0, None if fx == 0.0 and fy == 0.0 and fz == 0.0 else force
        )
        if self.disturbance_observer is not None:
            # tau = tau_cmd - r: the observer's estimate of the model's torque error (its model
            # of the contact is the force the torque generator compensates, and its J^T F).
            torque, excess = self.disturbance_observer.compensate_unchecked(
                obs.t_s, q, dq, torque, contact
            )
        else:
            excess = self.torque_generator.max_excess_Nm(torque)
        info: dict[str, Any] = {
            "mpc_solved": solved,
            **solution_info,
            "torque_saturates": excess > 0.0,
        }
        if solved:
            sol = self.solution
            assert sol is not None
            # Solves in a row cut short with a plan that presses past the force bound (a fault
            # after deadline_stop_solves of them: docs/mpc.md "Deadline").
            force_excess = (
                sol.deadline_peak_force_N - self._recent_force_level_N(obs, estimate)
                if sol.deadline_hit
                else 0.0
            )
            unsafe = force_excess > self.params.force_tolerance_N
            self._force_unsafe_solves = self._force_unsafe_solves + 1 if unsafe else 0
            limit = self.params.deadline_stop_solves
            if limit is not None and self._force_unsafe_solves >= limit:
                info[STOP_REQUEST] = (
                    f"{self._force_unsafe_solves} MPC solves in a row cut short by "
                    "sqp.deadline_ms with a plan that presses past the force bound (the last "
                    f"by {force_excess:.3g} N)"
                )
            active = {f: v for f, v in sol.active_slacks.items() if v > _SLACK_EVENT_TOL}
            if active or not sol.converged or sol.deadline_hit:
                event: dict[str, Any] = {
                    "kind": "mpc",
                    "status": sol.status,
                    "active_slacks": active,
                }
                if sol.deadline_hit:
                    # The solve was cut short by sqp.deadline_ms: say so, and with which plan.
                    event["deadline_plan"] = sol.deadline_plan
                    event["solve_ms"] = sol.solve_time_ms
                info["events"] = event
        return ControlOutput(
            torque_Nm=torque,
            reference_features_px=s_r,
            solve_ms=solve_ms,
            info=info,
        )

    def _checked_joints(self, obs: Observation) -> tuple[FloatArray, FloatArray]:
        """``obs.q, obs.dq`` as float64 arrays, checked: shape (n,), finite."""
        q = np.asarray(obs.q, dtype=float)
        dq = np.asarray(obs.dq, dtype=float)
        if not fit_and_finite(self._joints_shape, q, dq):
            for name, value in (("q", q), ("dq", dq)):
                if value.shape != self._joints_shape or not np.all(np.isfinite(value)):
                    raise ControllerError(
                        f"obs.{name} must be {self._joints_shape[0]} finite values, got {value}"
                    )
        return q, dq

    def _stage_posture(self, q0: FloatArray) -> FloatArray | None:
        """q_p of this solve's posture term (None without the term): ``posture_q_rad``, else
        the joints of the first solve since the last reset."""
        if self.programme.q_posture == 0.0:
            return None
        if self._posture_q is None:
            self._posture_q = q0.copy()
            self._posture_q.setflags(write=False)
        return self._posture_q

    def _recent_force_level_N(self, obs: Observation, estimate: ForceEstimate | None) -> float:
        """The force a plan of a solve cut short may reach in its first interval before
        ``force_tolerance_N`` more is a fault, N: the highest force bound of this solve, or the
        measured normal force now if higher but not above the highest bound of the solves of
        the last prediction interval (a force behind a falling bound: unloading).

        Args:
            obs: This call's observation.
            estimate: This call's force estimate (its normal force), or None for the raw one.
        """
        recent = self._force_bounds_N  # this solve's last: _solve ran before this call
        highest = max(bound for _, bound in recent)
        normal = (
            float(estimate.normal_force_N)
            if estimate is not None
            else float(np.asarray(obs.force_world_N) @ np.asarray(obs.force_direction_world))
        )
        return max(recent[-1][1], min(normal, highest))

    def _model_penetration_m(self, obs: Observation, estimate: ForceEstimate) -> float:
        """phi0 of the MPC's force model: the tool's penetration into the estimated wall, m.

        While a force is commanded and the tool, out of contact, is at the estimated wall (the
        estimator's ratchet holds it there: the real wall is farther), the wall is put at the
        force reference instead (``-(pen_ref - pen)``): the reference runs ahead at the approach
        speed, and a wall at the tool would let the MPC advance only ``F_bound / k`` per stage.
        """
        pen = float(estimate.penetration_m)
        fr = self.force_reference
        if (
            fr is not None
            and not estimate.in_contact
            and float(obs.force_command_N) > 0.0
            and pen >= 0.0
        ):
            pen -= max(0.0, fr.reference_penetration_m - pen)
        return pen

    def _solve(
        self,
        obs: Observation,
        offset: FloatArray,
        estimate: ForceEstimate | None,
        position_world: FloatArray | None,
        model_px_at_q0: FloatArray | None = None,
    ) -> None:
        """Solve the MPC of docs/mpc.md for this observation.

        ``estimate`` and ``position_world`` (the model's tool position at ``obs.q``) are this
        call's, from :meth:`step` (None without a force estimator); ``model_px_at_q0`` is the
        feature model at ``obs.q`` when :meth:`step` evaluated it in this call (else None: it is
        evaluated here).
        """
        start = time.perf_counter()
        p: MPCControllerParams = self.params
        ctx = self.context
        t = obs.t_s
        q0 = np.asarray(obs.q, dtype=float)
        s0 = np.asarray(obs.features_px, dtype=float)
        if self._feature_offset_px is not None:
            # The model's features at q0 plus the filtered camera-model offset (pixel noise
            # averaged out, calibration error kept).
            model_px = ctx.features.features(q0) if model_px_at_q0 is None else model_px_at_q0
            s0 = model_px + self._feature_offset_px
        elif self._q_frame is not None and self._frame_time_s < t - _DUE_EPS_S:
            # The frame is older than the joint state: move it to q0 with the feature model.
            s0 = s0 + ctx.features.features(q0) - ctx.features.features(self._q_frame)
        image_d = None if self.force_reference is None else self.force_reference.image_direction
        if (
            estimate is not None
            and estimate.in_contact
            and image_d is not None
            and position_world is not None
        ):
            # In contact the joints, not the camera, say where the tool is along the force
            # direction d: s0's component along the image of d is the desired features' plus
            # the image of the tool's measured offset from p_d along d (pixel noise and
            # calibration error would otherwise move the pressing force).
            s0 = along_force_from_joints_px(
                s0,
                np.asarray(obs.desired_features_px, dtype=float),
                image_d,
                float(
                    np.asarray(obs.force_direction_world, dtype=float)
                    @ (position_world - np.asarray(obs.desired_position_world))
                ),
            )
        # s_r,i = s_d(t + i dt) + e_s and F*(t + tau) + delta_f at the grid points and the
        # sub-steps: the desired features of all grid times in one call when the context has
        # the batched form, the force command one call per time, into one array.
        times = (t + self._force_offsets_s).tolist()
        n_p = p.horizon_steps
        batched = ctx.desired_features_at_times
        if batched is not None:
            reference = batched(times[:n_p])
        else:
            reference = np.array([ctx.desired_features_at(ti) for ti in times[:n_p]])
        reference += offset
        if p.force_unload_time_s is None:
            bounds = np.fromiter(map(ctx.force_command.magnitude_N, times), float, len(times))
        else:
            # A step down of F* becomes an unloading ramp the plan can follow.
            bounds = ctx.force_command.unloading_bound_N(times, p.force_unload_time_s)
        bounds += p.force_tolerance_N - p.force_margin_N
        force_upper, force_upper_sub = bounds[:n_p], bounds[n_p:]
        # The highest force bound of this solve, kept over one prediction interval for
        # _recent_force_level_N (the newest last).
        recent = self._force_bounds_N
        recent.append((t, float(bounds.max())))
        while recent[0][0] < t - p.prediction_dt_s - _DUE_EPS_S:
            recent.popleft()
        stage = MPCStage(
            t_s=t,
            q0=q0,
            dq0=np.asarray(obs.dq, dtype=float),
            features_px=s0,
            force_world_N=np.asarray(
                obs.force_world_N if estimate is None else estimate.force_world_N, dtype=float
            ),
            force_direction_world=np.asarray(obs.force_direction_world, dtype=float),
            reference_features_px=reference,
            force_upper_N=force_upper,
            force_upper_substeps_N=force_upper_sub,
            # The wall's estimate: phi0 from the estimated plane at the measured joints (never
            # from one noisy sample), K the estimated stiffness.
            initial_penetration_m=(
                self._model_penetration_m(obs, estimate)
                if estimate is not None and estimate.has_contact_model
                else None
            ),
            contact_stiffness_N_per_m=(
                float(estimate.stiffness_N_per_m)
                if estimate is not None and estimate.has_contact_model
                else None
            ),
            # The torque applied is the command minus the observer's estimate r (step()).
            torque_offset_Nm=(
                None
                if self.disturbance_observer is None
                else -self.disturbance_observer.estimate_Nm
            ),
            posture_q_rad=self._stage_posture(q0),
        )
        guess = None
        if self.solution is not None:
            # A solve cut short by its deadline continues from the furthest point it reached.
            last = self.solution.continuation_u
            previous = self.solution.u if last is None else last
            guess = (
                shift_plan(previous, t - self._solve_time_s, p.prediction_dt_s)
                if p.warm_start_shift
                else previous
            )
        sol = self.solution = self.solver.solve(stage, guess)
        u0 = np.array(sol.u[0], dtype=float)
        if not fit_and_finite(self._joints_shape, u0):  # checked once per plan, not per call
            raise ControllerError(
                f"the MPC's planned acceleration u_0 must be {self._joints_shape[0]} finite "
                f"values, got {u0}"
            )
        u0.setflags(write=False)
        self._solution_info = (
            u0,
            {
                "status": sol.status,
                "sqp_iterations": sol.sqp_iterations,
                "qp_iterations": sol.qp_iterations,
                "active_slacks": MappingProxyType(dict(sol.active_slacks)),
                "planned_acceleration_rad_s2": u0,
            },
        )
        if self.on_step is not None:
            wall_ms = 1e3 * (time.perf_counter() - start)
            self.on_step(MPCStep(stage, guess, self.solution, wall_ms))
        self._solve_time_s = t
        # Next solve on the MPC grid (no drift): first grid time after t.
        if math.isinf(self._next_solve_s):
            self._next_solve_s = t + self.mpc_period_s
        else:
            while self._next_solve_s <= t + _DUE_EPS_S:
                self._next_solve_s += self.mpc_period_s


@register_controller
class ProposedMPC(MPCController):
    """Controller 1: the visual-admittance MPC with torque and force constraints."""

    name = "proposed"
    torque_and_force = True


@params_dataclass
class ClassicalMPCParams(MPCControllerParams):
    """Parameters of ``classical``: those of ``proposed`` with the paper's force path.

    The paper's Controller 2 measures the force raw and generates its reference with the paper's
    admittance (Eq. 16-19), so ``force_estimation`` and ``force_reference`` default to null here;
    give them (``{}`` for their defaults) to run the robust force path without the torque and
    force rows.
    """

    force_estimation: ForceEstimationParams | None = None
    force_reference: ForceReferenceParams | None = None


@register_controller
class ClassicalMPC(MPCController):
    """Controller 2: the same MPC without the torque (Eq. 24-25) and force (Eq. 28) rows."""

    name = "classical"
    Params: ClassVar[type] = ClassicalMPCParams
    torque_and_force = False
