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

``proposed`` stacks every constraint family of docs/mpc.md; ``classical`` is the same MPC
without the torque (Eq. 24-25) and force (Eq. 28) constraints (Section 5.1, Controller 2). The
solver is chosen by name: ``proxsuite`` (the SQP, :class:`~vampc.controllers.mpc.sqp.SQPSolver`,
modes ``sqp`` and ``rti``) or ``ipopt`` (the CasADi reference,
:class:`~vampc.controllers.mpc.ipopt.IpoptSolver`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from vampc.controllers.admittance import AdmittanceParams, VisualAdmittance
from vampc.controllers.base import (
    Controller,
    ControllerContext,
    ControlOutput,
    FloatArray,
    Observation,
    register_controller,
)
from vampc.controllers.mpc.problem import MPCProgramme, MPCSolution, MPCSolver, MPCStage, shift_plan
from vampc.controllers.mpc.substeps import force_substep_schedule
from vampc.controllers.torque_generator import TorqueGenerator
from vampc.errors import ConfigError

__all__ = [
    "SOLVERS",
    "ClassicalMPC",
    "MPCController",
    "MPCControllerParams",
    "ProposedMPC",
    "make_solver",
]

#: Names accepted by ``MPCControllerParams.solver``.
SOLVERS: tuple[str, ...] = ("proxsuite", "ipopt")
# A slack larger than this (family units) is reported as an event.
_SLACK_EVENT_TOL = 1e-6
# Tolerance on "the MPC is due", s.
_DUE_EPS_S = 1e-9


@dataclass(frozen=True)
class MPCControllerParams:
    """Parameters of the ``proposed`` and ``classical`` MPC controllers (Section 5.1).

    Attributes:
        horizon_steps: Prediction horizon N_p (paper: 6).
        control_horizon_steps: Control horizon N_c (paper: 5).
        prediction_dt_s: Prediction step dt, s (paper: 0.1).
        rate_Hz: MPC rate, Hz (paper: 50, with the camera). The controller itself is called at
            the plant rate; the torque generator and the admittance run at every call.
        q_x: Feature weight Q_x = Q_p = q_x I (Eq. 21), 1/px^2 (paper: 1000).
        q_u: Input weight Q_u = q_u I (Eq. 21), 1/(rad/s^2)^2 (paper: 0.001).
        k_fm_N_per_m: Predictor contact stiffness K_fm (Eq. 23), N/m (paper: 10000).
        terminal_tolerance_px: delta_tc of Eq. 26, px (paper: 100).
        force_tolerance_N: delta_f of Eq. 28, N (not given by the paper; 0.5).
        force_substeps: S: the force rows (Eq. 28) hold at the grid points, at the MPC times
            ``k / rate_Hz`` inside the first interval, and at the S - 1 interior points
            ``i dt + j dt / S`` of every later interval. 1: no points in the later intervals.
            Default 2 (their midpoints; docs/mpc.md for the cost of larger S).
        slack_penalty: rho, exact-penalty weight per unit of slack.
        torque_margin_Nm: m_T, torque rows use +-(T_max - m_T), N m. Not in the paper: a
            robustness margin for the drift of the measured state during the 20 ms between MPC
            updates (the torque generator recomputes the torque at 1 kHz); without it the
            commanded torque exceeds 20 N m by about 0.13 N m in the paper scenario.
        soft_torque_beyond_first: Torque rows of steps i >= 1 are soft (step 0 stays hard).
        mode: ``"rti"`` (real-time iteration: one linearisation and QP per MPC call, warm
            started from the shifted previous plan, the default) or ``"sqp"`` (iterate to
            ``sqp_tolerance_rad_s2`` or ``sqp_max_iterations``); ProxSuite only. Both give the
            same closed loop on the paper scenario (docs/performance.md); RTI meets the real-time
            targets, SQP to convergence does not in the contact phase.
        solver: ``"proxsuite"`` (SQP) or ``"ipopt"`` (CasADi/IPOPT reference).
        sqp_max_iterations: Cap on SQP iterations per MPC call.
        sqp_tolerance_rad_s2: SQP step tolerance ``||dU||_inf``, rad/s^2.
        warm_start_shift: Shift the previous plan by the elapsed time (else reuse it as is).
        admittance: Use the visual admittance (else s_r = s_d, no force feedback).
        admittance_kp: K_p of Eq. 19 (paper: 5e-4).
        admittance_ki_per_s: K_i of Eq. 19, 1/s (paper: 6e-4).
        admittance_kd_s: K_d of Eq. 19, s (paper: 2e-5).
        admittance_stiffness_N_per_m: K_S of the admittance (Eq. 10, 15), N/m. Default 0, the
            pure-damper reading of Eq. 15-16 (docs/theory.md): the literal reading with the
            environment's 10000 N/m gives a force loop with a 1670 s time constant.
        admittance_damping_Ns_per_m: K_D of the admittance (Eq. 10, 15), Ns/m (paper: 0.57).
        admittance_mass_kg: K_M of the admittance, kg (paper: 0).
        admittance_integral_limit_Ns: Anti-windup clamp of the force integral, N s, or None.
    """

    horizon_steps: int = 6
    control_horizon_steps: int = 5
    prediction_dt_s: float = 0.1
    rate_Hz: float = 50.0
    q_x: float = 1000.0
    q_u: float = 0.001
    k_fm_N_per_m: float = 10000.0
    terminal_tolerance_px: float = 100.0
    force_tolerance_N: float = 0.5
    force_substeps: int = 2
    slack_penalty: float = 1e6
    torque_margin_Nm: float = 0.5
    soft_torque_beyond_first: bool = True
    mode: str = "rti"
    solver: str = "proxsuite"
    sqp_max_iterations: int = 10
    sqp_tolerance_rad_s2: float = 1e-3
    warm_start_shift: bool = True
    admittance: bool = True
    admittance_kp: float = 5e-4
    admittance_ki_per_s: float = 6e-4
    admittance_kd_s: float = 2e-5
    admittance_stiffness_N_per_m: float = 0.0
    admittance_damping_Ns_per_m: float = 0.57
    admittance_mass_kg: float = 0.0
    admittance_integral_limit_Ns: float | None = None

    def __post_init__(self) -> None:
        for name in (
            "horizon_steps",
            "control_horizon_steps",
            "sqp_max_iterations",
            "force_substeps",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"must be an integer >= 1, got {value!r}", key=name, value=value)
        if self.control_horizon_steps > self.horizon_steps:
            raise ConfigError(
                f"must not exceed horizon_steps = {self.horizon_steps}, got "
                f"{self.control_horizon_steps}",
                key="control_horizon_steps",
                value=self.control_horizon_steps,
            )
        positive = (
            "prediction_dt_s",
            "rate_Hz",
            "k_fm_N_per_m",
            "terminal_tolerance_px",
            "slack_penalty",
            "sqp_tolerance_rad_s2",
        )
        non_negative = ("q_x", "q_u", "force_tolerance_N", "torque_margin_Nm")
        for name in positive + non_negative:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"must be a number, got {value!r}", key=name, value=value)
            ok = value > 0.0 if name in positive else value >= 0.0
            if not (math.isfinite(value) and ok):
                bound = "> 0" if name in positive else ">= 0"
                raise ConfigError(
                    f"must be finite and {bound}, got {value!r}", key=name, value=value
                )
        if self.q_x == 0.0 and self.q_u == 0.0:
            raise ConfigError("q_x and q_u must not both be 0", key="q_x", value=0.0)
        if self.mode not in ("sqp", "rti"):
            raise ConfigError(
                f"must be 'sqp' or 'rti', got {self.mode!r}", key="mode", value=self.mode
            )
        if self.solver not in SOLVERS:
            raise ConfigError(
                f"unknown solver {self.solver!r}; choose one of: {', '.join(SOLVERS)}",
                key="solver",
                value=self.solver,
            )
        if self.solver == "ipopt" and self.mode != "sqp":
            raise ConfigError(
                "mode 'rti' is a ProxSuite SQP mode; the ipopt solver always solves to convergence",
                key="mode",
                value=self.mode,
            )
        self.admittance_params()  # validates the admittance gains (ConfigError with the key)

    def admittance_params(self) -> AdmittanceParams:
        """The :class:`~vampc.controllers.admittance.AdmittanceParams` of the ``admittance_*``."""
        values = {f.name: getattr(self, f"admittance_{f.name}") for f in fields(AdmittanceParams)}
        try:
            return AdmittanceParams(**values)
        except ConfigError as e:
            key = f"admittance_{e.key}" if e.key else None
            raise ConfigError(e.reason, key=key, value=e.value) from e

    def programme(self, *, torque_and_force: bool) -> MPCProgramme:
        """The :class:`~vampc.controllers.mpc.sqp.MPCProgramme` of these parameters."""
        return MPCProgramme(
            horizon_steps=self.horizon_steps,
            control_horizon_steps=self.control_horizon_steps,
            prediction_dt_s=self.prediction_dt_s,
            q_x=self.q_x,
            q_u=self.q_u,
            k_fm_N_per_m=self.k_fm_N_per_m,
            terminal_tolerance_px=self.terminal_tolerance_px,
            force_tolerance_N=self.force_tolerance_N,
            slack_penalty=self.slack_penalty,
            torque_margin_Nm=self.torque_margin_Nm,
            soft_torque_beyond_first=self.soft_torque_beyond_first,
            torque_limits=torque_and_force,
            force_limit=torque_and_force,
            force_substeps=self.force_substeps,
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
    name: str, context: ControllerContext, programme: MPCProgramme, params: MPCControllerParams
) -> MPCSolver:
    """Build the MPC solver called ``name`` (``proxsuite`` or ``ipopt``).

    Args:
        name: Solver name (:data:`SOLVERS`).
        context: The controller's models and limits.
        programme: The programme.
        params: The controller parameters (SQP mode, iterations, tolerance).

    Returns:
        The solver (built once; reuse it for every MPC call).

    Raises:
        ConfigError: For an unknown name.
    """
    if name == "proxsuite":
        from vampc.controllers.mpc.sqp import SQPSolver

        return SQPSolver(
            context,
            programme,
            mode=params.mode,
            max_iterations=params.sqp_max_iterations,
            step_tolerance_rad_s2=params.sqp_tolerance_rad_s2,
        )
    if name == "ipopt":
        from vampc.controllers.mpc.ipopt import IpoptSolver

        return IpoptSolver(context, programme)
    raise ConfigError(
        f"unknown solver {name!r}; choose one of: {', '.join(SOLVERS)}", key="solver", value=name
    )


class MPCController(Controller):
    """Visual-admittance MPC with a 1 kHz torque generator (see module docstring).

    Subclasses set ``name`` and ``torque_and_force`` (whether families T and F are stacked).

    Args:
        context: The controller's models, limits and references.
        params: The parameters (default :class:`MPCControllerParams`).

    Attributes:
        solver: The MPC solver (built once).
        torque_generator: The torque generator.
        admittance: The visual admittance, or None when ``params.admittance`` is off.
        solution: The last MPC solution, or None before the first call.
    """

    Params: ClassVar[type] = MPCControllerParams
    torque_and_force: ClassVar[bool] = True

    def __init__(self, context: ControllerContext, params: MPCControllerParams | None = None):
        super().__init__(context, params)
        p: MPCControllerParams = self.params
        self.programme = p.programme(torque_and_force=self.torque_and_force)
        self.solver: MPCSolver = make_solver(p.solver, context, self.programme, p)
        self.torque_generator = TorqueGenerator(context.robot, context.torque_limit_Nm)
        self.admittance = VisualAdmittance(context, p.admittance_params()) if p.admittance else None
        self.mpc_period_s = 1.0 / p.rate_Hz
        self._plant_dt_s = 1.0 / context.plant_rate_Hz
        self._dt_steps = p.prediction_dt_s * np.arange(1, p.horizon_steps + 1)
        self._substep_times_s = force_substep_schedule(self.programme).time_s
        self._zero_offset = np.zeros(context.features.dim)
        self.reset()

    def reset(self) -> None:
        """Forget the plan, the warm starts and the admittance state."""
        self.solver.reset()
        if self.admittance is not None:
            self.admittance.reset()
        self.solution: MPCSolution | None = None
        self._solve_time_s = -math.inf
        self._next_solve_s = -math.inf
        self._frame_time_s = -math.inf
        self._q_frame: FloatArray | None = None

    def step(self, obs: Observation) -> ControlOutput:
        """One call at the plant rate: admittance, MPC when due, torque generator."""
        if obs.new_camera_frame or self._q_frame is None:
            self._q_frame = np.array(obs.q, dtype=np.float64)
            self._frame_time_s = obs.camera_time_s
        offset = (
            self.admittance.update(obs, self._plant_dt_s)
            if self.admittance is not None
            else self._zero_offset
        )
        s_r = np.asarray(obs.desired_features_px, dtype=np.float64) + offset
        solve_ms = None
        solved = False
        if self.solution is None or obs.t_s >= self._next_solve_s - _DUE_EPS_S:
            self._solve(obs, offset)
            solve_ms = self.solution.solve_time_ms if self.solution is not None else None
            solved = True
        sol = self.solution
        assert sol is not None
        command = self.torque_generator.torque(obs.q, obs.dq, sol.u[0], obs.force_world_N)
        info: dict[str, Any] = {
            "mpc_solved": solved,
            "status": sol.status,
            "sqp_iterations": sol.sqp_iterations,
            "qp_iterations": sol.qp_iterations,
            "active_slacks": dict(sol.active_slacks),
            "planned_acceleration_rad_s2": sol.u[0].copy(),
            "torque_saturates": command.saturates,
        }
        if solved:
            active = {f: v for f, v in sol.active_slacks.items() if v > _SLACK_EVENT_TOL}
            if active or not sol.converged:
                info["events"] = {
                    "kind": "mpc",
                    "status": sol.status,
                    "active_slacks": active,
                }
        return ControlOutput(
            torque_Nm=command.torque_Nm,
            reference_features_px=s_r,
            solve_ms=solve_ms,
            info=info,
        )

    def _solve(self, obs: Observation, offset: FloatArray) -> None:
        """Solve the MPC of docs/mpc.md for this observation."""
        p: MPCControllerParams = self.params
        ctx = self.context
        t = obs.t_s
        q0 = np.asarray(obs.q, dtype=np.float64)
        s0 = np.asarray(obs.features_px, dtype=np.float64)
        if self._q_frame is not None and self._frame_time_s < t - _DUE_EPS_S:
            # The frame is older than the joint state: move it to q0 with the feature model.
            s0 = s0 + ctx.features.features(q0) - ctx.features.features(self._q_frame)
        times = t + self._dt_steps
        reference = np.array([ctx.desired_features_at(float(ti)) for ti in times]) + offset
        command = ctx.force_command.magnitude_N
        force_upper = np.array([command(float(ti)) for ti in times]) + p.force_tolerance_N
        force_upper_sub = (
            np.array([command(t + float(tk)) for tk in self._substep_times_s]) + p.force_tolerance_N
        )
        stage = MPCStage(
            t_s=t,
            q0=q0,
            dq0=np.asarray(obs.dq, dtype=np.float64),
            features_px=s0,
            force_world_N=np.asarray(obs.force_world_N, dtype=np.float64),
            force_direction_world=np.asarray(obs.force_direction_world, dtype=np.float64),
            reference_features_px=reference,
            force_upper_N=force_upper,
            force_upper_substeps_N=force_upper_sub,
        )
        guess = None
        if self.solution is not None:
            guess = (
                shift_plan(self.solution.u, t - self._solve_time_s, p.prediction_dt_s)
                if p.warm_start_shift
                else self.solution.u
            )
        self.solution = self.solver.solve(stage, guess)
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
