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
   ``tau = M u_0 + C dq + G + J^T F_meas`` with the measured state and force.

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
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Any, ClassVar, Literal, get_args

import numpy as np
from pydantic import field_validator

from vampc.controllers.admittance import AdmittanceParams, VisualAdmittance
from vampc.controllers.base import (
    Controller,
    ControllerContext,
    ControlOutput,
    FloatArray,
    Observation,
    register_controller,
)
from vampc.controllers.mpc.problem import (
    MPCProgramme,
    MPCProgrammeParams,
    MPCSolution,
    MPCSolver,
    MPCStage,
    SQPSettings,
    check_qp_memory,
    shift_plan,
)
from vampc.controllers.mpc.substeps import force_substep_schedule
from vampc.controllers.torque_generator import TorqueGenerator
from vampc.params import Bool, PositiveNum, params_dataclass

__all__ = [
    "SOLVERS",
    "ClassicalMPC",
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
        sqp: Settings of the ProxSuite SQP (:class:`~vampc.controllers.mpc.problem.SQPSettings`:
            ``mode`` ``rti`` or ``sqp``, ``max_iterations``, ``step_tolerance_rad_s2``, ...).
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
    sqp: SQPSettings = SQPSettings()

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
        )
        self.programme = p.programme(torque_and_force=self.torque_and_force)
        self.solver: MPCSolver = make_solver(context, self.programme, p)
        self.torque_generator = TorqueGenerator(context.robot, context.torque_limit_Nm)
        self.admittance = (
            VisualAdmittance(context, p.admittance) if p.admittance is not None else None
        )
        self.on_step = on_step
        self.mpc_period_s = 1.0 / p.rate_Hz
        self._plant_dt_s = 1.0 / context.plant_rate_Hz
        self._dt_steps = p.prediction_dt_s * np.arange(1, p.horizon_steps + 1)
        self._substep_times_s = force_substep_schedule(self.programme).time_s
        # The force bounds' offsets from the call: the grid points, then the sub-steps.
        self._force_offsets_s = np.concatenate([self._dt_steps, self._substep_times_s])
        self._zero_offset = np.zeros(context.features.dim)
        self.reset()

    def reset(self) -> None:
        """Forget the plan, the warm starts and the admittance state."""
        self.solver.reset()
        if self.admittance is not None:
            self.admittance.reset()
        self.solution: MPCSolution | None = None
        # (u_0, the info's entries of the solution) of the last solve; set by _solve before
        # the first use.
        self._solution_info: tuple[FloatArray, Mapping[str, Any]] = (self._zero_offset, {})
        self._solve_time_s = -math.inf
        self._next_solve_s = -math.inf
        self._frame_time_s = -math.inf
        self._q_frame: FloatArray | None = None

    def step(self, obs: Observation) -> ControlOutput:
        """One call at the plant rate: admittance, MPC when due, torque generator."""
        if obs.new_camera_frame or self._q_frame is None:
            # The joint positions of the frame's capture (they differ from q under latency).
            q_frame = obs.q if obs.camera_q is None else obs.camera_q
            self._q_frame = np.array(q_frame, dtype=float)
            self._frame_time_s = obs.camera_time_s
        offset = (
            self.admittance.update(obs, self._plant_dt_s)
            if self.admittance is not None
            else self._zero_offset
        )
        s_r = np.asarray(obs.desired_features_px, dtype=float) + offset
        solve_ms = None
        solved = False
        if self.solution is None or obs.t_s >= self._next_solve_s - _DUE_EPS_S:
            self._solve(obs, offset)
            solve_ms = self.solution.solve_time_ms if self.solution is not None else None
            solved = True
        # The parts of the info that change only when the MPC solves (read-only, shared by the
        # calls until the next solve).
        u0, solution_info = self._solution_info
        command = self.torque_generator.torque(obs.q, obs.dq, u0, obs.force_world_N)
        info: dict[str, Any] = {
            "mpc_solved": solved,
            **solution_info,
            "torque_saturates": command.saturates,
        }
        if solved:
            sol = self.solution
            assert sol is not None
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
            torque_Nm=command.torque_Nm,
            reference_features_px=s_r,
            solve_ms=solve_ms,
            info=info,
        )

    def _solve(self, obs: Observation, offset: FloatArray) -> None:
        """Solve the MPC of docs/mpc.md for this observation."""
        start = time.perf_counter()
        p: MPCControllerParams = self.params
        ctx = self.context
        t = obs.t_s
        q0 = np.asarray(obs.q, dtype=float)
        s0 = np.asarray(obs.features_px, dtype=float)
        if self._q_frame is not None and self._frame_time_s < t - _DUE_EPS_S:
            # The frame is older than the joint state: move it to q0 with the feature model.
            s0 = s0 + ctx.features.features(q0) - ctx.features.features(self._q_frame)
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
        bounds = np.fromiter(map(ctx.force_command.magnitude_N, times), float, len(times))
        bounds += p.force_tolerance_N
        force_upper, force_upper_sub = bounds[:n_p], bounds[n_p:]
        stage = MPCStage(
            t_s=t,
            q0=q0,
            dq0=np.asarray(obs.dq, dtype=float),
            features_px=s0,
            force_world_N=np.asarray(obs.force_world_N, dtype=float),
            force_direction_world=np.asarray(obs.force_direction_world, dtype=float),
            reference_features_px=reference,
            force_upper_N=force_upper,
            force_upper_substeps_N=force_upper_sub,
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
        u0 = sol.u[0].copy()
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


@register_controller
class ClassicalMPC(MPCController):
    """Controller 2: the same MPC without the torque (Eq. 24-25) and force (Eq. 28) rows."""

    name = "classical"
    torque_and_force = False
