"""CasADi/IPOPT reference solver of the MPC programme of docs/mpc.md (Section 4, Eq. 21-28).

:class:`IpoptSolver` solves exactly the nonlinear programme that the ProxSuite SQP
(``vampc/controllers/mpc/sqp.py``) solves, with the prediction written out in CasADi
(``vampc/controllers/mpc/casadi_model.py``: the robot's dynamics and the camera features from
the same URDF):

- decision variables ``x = (U, slacks)``: ``U = (u_0, ..., u_{N_c-1})`` joint accelerations
  (rad/s^2, ``u_i = u_{N_c-1}`` for ``i >= N_c``) and one non-negative slack per soft row (a
  two-sided soft row ``lb <= g <= ub`` shares one slack between its two sides, which is the same
  L1 penalty at the optimum since at most one side is violated);
- prediction (Eq. 23, exact for piecewise-constant accelerations): ``q_{i+1} = q_i + dt dq_i +
  dt^2/2 u_i``, ``dq_{i+1} = dq_i + dt u_i``, ``s_i = s0 + sigma(q_i) - sigma(q0)``, penetration
  ``phi_i = phi0 + d . (p(q_i) - p(q0))`` and ``F_i = K max(0, phi_i)`` (``phi0`` and ``K``
  the stage's ``initial_penetration_m`` and ``contact_stiffness_N_per_m``, or where None the
  measured or model penetration and the programme's ``k_fm_N_per_m``, as in the predictor);
- cost (Eq. 21): ``sum_{i=1}^{N_p} q_x |s_i - s_r,i|^2 + sum_{i<N_c} q_u |u_i|^2`` (with
  ``q_posture > 0`` also the posture term ``q_posture sum_{i=1}^{N_p} |R (q_i - q_p)|^2`` of
  :mod:`~vampc.controllers.mpc.posture`, R and q_p parameters) plus
  ``sum rho_f slack`` (``rho_f``: the slack's family's penalty,
  ``MPCProgrammeParams.family_slack_penalty``);
- hard rows: the acceleration box (Eq. 22b, 30; as variable bounds) and the torque rows of step 0
  (Eq. 24-25, ``M u + C dq + G + J^T f`` within ``+-(T_max - m_T)``); soft rows: torque at steps
  ``i >= 1`` (if ``soft_torque_beyond_first``; within ``+-(T_max - m_T - m_T')``), image
  bounds (Eq. 27), force ``K phi <= F* + delta_f`` (Eq. 28) at the grid points and at the
  force sub-steps ``i dt + theta`` inside the intervals (state ``q_i + theta dq_i + theta^2/2
  u_i``, exact), terminal
  ``sqrt(e^T e + 1e-12) <= delta_tc`` (Eq. 26), joint position and velocity limits (Eq. 22c).

The ``nlpsol('ipopt')`` is built once, in the constructor: the measured state, the force
direction, the initial penetration, the contact stiffness and the feature references are its
parameters ``p`` (so a stage's own ``phi0`` and ``K`` need no rebuild); the
per-step and per-sub-step force bounds are its constraint bounds. Each solve warm-starts the
primal point and the multipliers from the previous solution. CasADi is imported lazily (only
this module and ``vampc/controllers/mpc/casadi_model.py`` import it).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from vampc.controllers.mpc.constraints import torque_row_bounds_Nm
from vampc.controllers.mpc.posture import stage_posture
from vampc.controllers.mpc.prediction import find_contact_plane
from vampc.controllers.mpc.problem import (
    CONSTRAINT_FAMILIES,
    MPCEvaluation,
    MPCProgramme,
    MPCSolution,
    MPCStage,
)
from vampc.controllers.mpc.substeps import force_substep_schedule, force_substep_upper
from vampc.errors import ControllerError, SolverError

if TYPE_CHECKING:
    from vampc.controllers.base import ControllerContext

__all__ = ["IPOPT_STATUS", "IpoptSolver"]

FloatArray = NDArray[np.float64]

#: IPOPT return status -> vampc status. Statuses not listed here (infeasible problem,
#: restoration failure, errors in the evaluations, ...) raise :class:`SolverError`.
IPOPT_STATUS: dict[str, str] = {
    "Solve_Succeeded": "converged",
    "Solved_To_Acceptable_Level": "acceptable",
    "Maximum_Iterations_Exceeded": "max_iterations",
    "Maximum_CpuTime_Exceeded": "max_time",
    "Maximum_WallTime_Exceeded": "max_time",
    "Search_Direction_Becomes_Too_Small": "search_direction_too_small",
    "Feasible_Point_Found": "feasible_point",
}
_CONVERGED = frozenset({"converged", "acceptable"})

#: Smoothing of the terminal norm, px^2 (docs/mpc.md: sqrt(e^T e + 1e-12)).
_TERMINAL_EPS_PX2 = 1e-12


@dataclass(frozen=True)
class _Rows:
    """Bookkeeping of one family's rows in ``g`` and of its slacks in ``x``."""

    g_start: int
    g_stop: int
    slack_start: int
    slack_stop: int


class IpoptSolver:
    """Interior-point (IPOPT) solve of the MPC programme of docs/mpc.md, a reference for the SQP.

    Implements :class:`vampc.controllers.mpc.sqp.MPCSolver`.

    Args:
        context: The controller's models (robot, features, environment) and limits.
        programme: The static definition of the programme (horizons, weights, families).
        tol: IPOPT's convergence tolerance (``tol``, on the scaled NLP error).
        acceptable_tol: IPOPT's ``acceptable_tol``.
        max_iterations: IPOPT's ``max_iter``.
        warm_start: Warm-start the primal point and the multipliers from the previous solve.
        ipopt_options: Further IPOPT options (names without the ``ipopt.`` prefix), override the
            defaults above.

    :meth:`solve` and :meth:`evaluate` do not check their stage: check a stage built by hand with
    :func:`~vampc.controllers.mpc.problem.check_stage` first.

    Raises:
        ControllerError: If the limits or the feature model do not fit the robot.
        ConfigError: If the torque margin leaves no room within the torque limits.
        RobotModelError: If the robot model was not built from a URDF file (the CasADi model is
            built from the same file).
        SolverError: If CasADi cannot build the NLP (the CasADi error is chained).
    """

    name: ClassVar[str] = "ipopt"
    mode: ClassVar[Literal["sqp", "rti", "nlp"]] = "nlp"

    def __init__(
        self,
        context: ControllerContext,
        programme: MPCProgramme,
        *,
        tol: float = 1e-10,
        acceptable_tol: float = 1e-7,
        max_iterations: int = 500,
        warm_start: bool = True,
        ipopt_options: Mapping[str, Any] | None = None,
    ) -> None:
        import casadi as cs

        from vampc.controllers.mpc.casadi_model import (
            CasadiPointFeatures,
            CasadiRobotModel,
            check_same_inertias,
        )

        self.context = context
        self.programme = programme
        self.warm_start = bool(warm_start)
        robot = context.robot
        n = self.n = int(robot.n)
        self.horizon_steps = programme.horizon_steps
        self.control_horizon_steps = programme.control_horizon_steps
        m = self.m = int(context.features.dim)
        self.substeps = force_substep_schedule(programme)

        def per_joint(values: Any, what: str) -> FloatArray:
            array = np.asarray(values, dtype=np.float64)
            if array.shape != (n,):
                raise ControllerError(f"{what} must have shape ({n},), got {array.shape}")
            return array

        def per_feature(values: Any, what: str) -> FloatArray:
            array = np.asarray(values, dtype=np.float64)
            if array.shape != (m,):
                raise ControllerError(f"{what} must have shape ({m},), got {array.shape}")
            return array

        self._accel_limit = per_joint(context.acceleration_limit_rad_s2, "acceleration limit")
        self._torque_limit = per_joint(context.torque_limit_Nm, "torque limit")
        self._q_lower = per_joint(context.position_lower_rad, "position lower limit")
        self._q_upper = per_joint(context.position_upper_rad, "position upper limit")
        self._dq_limit = per_joint(context.velocity_limit_rad_s, "velocity limit")
        self._s_lower = per_feature(context.image_lower_px, "image lower bound")
        self._s_upper = per_feature(context.image_upper_px, "image upper bound")
        # Per step i: +-(T_max - m_T) at step 0, +-(T_max - m_T - m_T') later (constraints.py).
        self._tau_upper = (
            torque_row_bounds_Nm(  # ConfigError if no room is left
                self._torque_limit,
                programme.torque_margin_Nm,
                programme.torque_margin_beyond_first_Nm,
                programme.horizon_steps,
            )
            if programme.torque_limits
            else np.tile(self._torque_limit, (programme.horizon_steps, 1))
        )
        self._tau_lower = -self._tau_upper

        try:
            self._robot_cs = CasadiRobotModel.from_robot_model(robot)
            check_same_inertias(robot, self._robot_cs, "solver 'ipopt'")
            self._features_cs = CasadiPointFeatures.from_point_features(
                context.features, self._robot_cs
            )
            self._build(cs)
            options: dict[str, Any] = {
                "print_time": False,
                "ipopt.print_level": 0,
                "ipopt.sb": "yes",
                "ipopt.tol": float(tol),
                "ipopt.acceptable_tol": float(acceptable_tol),
                "ipopt.max_iter": int(max_iterations),
                "ipopt.warm_start_init_point": "yes" if self.warm_start else "no",
                "ipopt.warm_start_bound_push": 1e-8,
                "ipopt.warm_start_mult_bound_push": 1e-8,
                # Hard rows exactly (IPOPT relaxes bounds by 1e-8 relative by default).
                "ipopt.bound_relax_factor": 0.0,
            }
            for key, value in (ipopt_options or {}).items():
                options[f"ipopt.{key}"] = value
            self._solver = cs.nlpsol("mpc_ipopt", "ipopt", self._nlp, options)
        except RuntimeError as e:
            raise SolverError(f"CasADi cannot build the IPOPT solver: {e}") from e
        self.reset()

    # ---------------------------------------------------------------- NLP construction

    def _build(self, cs: Any) -> None:
        """Write the programme of docs/mpc.md as a CasADi NLP (called once)."""
        prog = self.programme
        n, m, n_p, n_c = self.n, self.m, self.horizon_steps, self.control_horizon_steps
        dt = float(prog.prediction_dt_s)
        robot_cs, features_cs = self._robot_cs, self._features_cs

        # Parameters p = (q0, dq0, s0, d, phi0, has_force, K, s_r,1 .. s_r,N_p).
        q0, dq0 = cs.SX.sym("q0", n), cs.SX.sym("dq0", n)
        s0 = cs.SX.sym("s0", m)
        direction = cs.SX.sym("d", 3)
        phi0 = cs.SX.sym("phi0")
        has_force = cs.SX.sym("has_force")
        stiffness = cs.SX.sym("stiffness")  # the stiffness K of the force model, N/m
        s_ref = cs.SX.sym("s_ref", m, n_p)  # column i-1 = s_r,i
        p = cs.vertcat(q0, dq0, s0, direction, phi0, has_force, stiffness, cs.vec(s_ref))
        # The posture term (q_posture > 0): its R (vec, column-major) and q_p, after the rest.
        posture_r = cs.SX.sym("posture_r", n, n)
        posture_q = cs.SX.sym("posture_q", n)
        if prog.q_posture > 0.0:
            p = cs.vertcat(p, cs.vec(posture_r), posture_q)
        self._n_params = int(p.numel())
        self._stiffness_index = 2 * n + m + 5  # K in p

        u_all = cs.SX.sym("U", n, n_c)  # column i = u_i
        inputs = [u_all[:, min(i, n_c - 1)] for i in range(n_p)]  # u_i = u_{N_c-1}, i >= N_c

        # Prediction (Eq. 23, exact integration of piecewise-constant accelerations).
        q_pred, dq_pred = [q0], [dq0]
        for i in range(n_p):
            q_pred.append(q_pred[i] + dt * dq_pred[i] + 0.5 * dt**2 * inputs[i])
            dq_pred.append(dq_pred[i] + dt * inputs[i])
        sigma0 = features_cs.features(q0)
        s_pred = [s0] + [s0 + features_cs.features(q_pred[i]) - sigma0 for i in range(1, n_p + 1)]
        p0 = robot_cs.ee_position(q0)
        phi = [phi0] + [
            phi0 + cs.dot(direction, robot_cs.ee_position(q_pred[i]) - p0)
            for i in range(1, n_p + 1)
        ]
        force = [
            has_force * stiffness * cs.fmax(0.0, phi_i) for phi_i in phi
        ]  # Eq. 10, K_M = K_D = 0
        # Force sub-steps: the exact state inside interval i, theta after its start.
        phi_sub = []
        for i, theta in zip(self.substeps.interval, self.substeps.offset_s, strict=True):
            i, theta = int(i), float(theta)
            q_sub = q_pred[i] + theta * dq_pred[i] + 0.5 * theta**2 * inputs[i]
            phi_sub.append(phi0 + cs.dot(direction, robot_cs.ee_position(q_sub) - p0))
        force_sub = [has_force * stiffness * cs.fmax(0.0, phi_k) for phi_k in phi_sub]
        torque = [
            robot_cs.mass_matrix(q_pred[i]) @ inputs[i]
            + robot_cs.nonlinear_effects(q_pred[i], dq_pred[i])
            + robot_cs.ee_jacobian(q_pred[i]).T @ (force[i] * direction)  # Eq. 1, +J^T f_ee
            for i in range(n_p)
        ]

        # Cost (Eq. 21), without the slack penalty.
        cost = 0
        for i in range(1, n_p + 1):
            error = s_pred[i] - s_ref[:, i - 1]
            cost += prog.q_x * cs.dot(error, error)
        for i in range(n_c):
            cost += prog.q_u * cs.dot(u_all[:, i], u_all[:, i])
        if prog.q_posture > 0.0:  # docs/mpc.md "Posture" (posture.posture_cost)
            for i in range(1, n_p + 1):
                error = posture_r @ (q_pred[i] - posture_q)
                cost += prog.q_posture * cs.dot(error, error)
        terminal_error = s_pred[n_p] - s_ref[:, n_p - 1]
        terminal_norm = cs.sqrt(cs.dot(terminal_error, terminal_error) + _TERMINAL_EPS_PX2)

        # Constraint rows.
        g: list[Any] = []
        g_index: list[int] = []  # the element of its expression each row of g bounds (joint)
        lbg: list[float] = []
        ubg: list[float] = []
        slacks: list[Any] = []
        penalties: list[float] = []  # rho of each slack (its family's)
        n_slack = 0
        rows: dict[str, list[_Rows]] = {family: [] for family in CONSTRAINT_FAMILIES}

        def add_hard(family: str, expr: Any, lower: FloatArray, upper: FloatArray) -> None:
            start = len(g)
            for j in range(expr.numel()):
                if math.isfinite(lower[j]) or math.isfinite(upper[j]):
                    g.append(expr[j])
                    g_index.append(j)
                    lbg.append(float(lower[j]))
                    ubg.append(float(upper[j]))
            rows[family].append(_Rows(start, len(g), n_slack, n_slack))

        def add_soft(family: str, expr: Any, lower: FloatArray, upper: FloatArray) -> None:
            nonlocal n_slack
            start, slack_start = len(g), n_slack
            for j in range(expr.numel()):
                has_lower, has_upper = math.isfinite(lower[j]), math.isfinite(upper[j])
                if not (has_lower or has_upper):
                    continue
                slack = cs.SX.sym(f"{family}_slack_{n_slack}")
                slacks.append(slack)
                penalties.append(prog.family_slack_penalty(family))
                n_slack += 1
                if has_upper:  # g - sigma <= ub
                    g.append(expr[j] - slack)
                    g_index.append(j)
                    lbg.append(-math.inf)
                    ubg.append(float(upper[j]))
                if has_lower:  # g + sigma >= lb
                    g.append(expr[j] + slack)
                    g_index.append(j)
                    lbg.append(float(lower[j]))
                    ubg.append(math.inf)
            rows[family].append(_Rows(start, len(g), slack_start, n_slack))

        if prog.torque_limits:  # T (Eq. 24-25): step 0 hard, later steps soft if requested
            add_hard("torque", torque[0], self._tau_lower[0], self._tau_upper[0])
            for i in range(1, n_p):
                if prog.soft_torque_beyond_first:
                    add_soft("torque", torque[i], self._tau_lower[i], self._tau_upper[i])
                else:
                    add_hard("torque", torque[i], self._tau_lower[i], self._tau_upper[i])
        for i in range(1, n_p + 1):  # I (Eq. 27)
            add_soft("image", s_pred[i], self._s_lower, self._s_upper)
        force_g_rows: list[int] = []
        if prog.force_limit:  # F (Eq. 28) as K phi_i <= F* + delta_f; bound set per solve
            for phi_k in phi[1:] + phi_sub:  # grid points, then sub-steps (constraints.py)
                force_g_rows.append(len(g))
                add_soft("force", stiffness * phi_k, np.array([-math.inf]), np.array([0.0]))
        add_soft(  # E (Eq. 26)
            "terminal",
            terminal_norm,
            np.array([-math.inf]),
            np.array([float(prog.terminal_tolerance_px)]),
        )
        for i in range(1, n_p + 1):  # Q (Eq. 22c)
            add_soft("joint_position", q_pred[i], self._q_lower, self._q_upper)
            add_soft("joint_velocity", dq_pred[i], -self._dq_limit, self._dq_limit)

        slack_vector = cs.vertcat(*slacks) if slacks else cs.SX(0, 1)
        x = cs.vertcat(cs.vec(u_all), slack_vector)
        objective = cost + cs.dot(cs.DM(penalties), slack_vector) if slacks else cost
        self._nlp = {"x": x, "p": p, "f": objective, "g": cs.vertcat(*g)}
        self._n_u = n * n_c
        self._n_slack = n_slack
        self._n_x = self._n_u + n_slack
        self._n_g = len(g)
        self._lbg = np.array(lbg, dtype=np.float64)
        self._ubg = np.array(ubg, dtype=np.float64)
        self._force_g_rows = np.array(force_g_rows, dtype=int)
        # The torque rows of g and their joints: a stage's torque_offset_Nm shifts their bounds.
        self._torque_g_rows = np.array(
            [i for r in rows["torque"] for i in range(r.g_start, r.g_stop)], dtype=int
        )
        self._torque_g_joint = np.array(g_index, dtype=int)[self._torque_g_rows]
        self._rows = rows
        a_max = np.tile(self._accel_limit, n_c)  # A (Eq. 22b, 30): hard box on U
        self._lbx = np.concatenate([-a_max, np.zeros(n_slack)])
        self._ubx = np.concatenate([a_max, np.full(n_slack, math.inf)])

        # Predicted trajectories and the exact cost at a plan (solution output and evaluate()).
        u_flat = cs.vec(u_all)
        self._trajectory = cs.Function(
            "mpc_trajectory",
            [u_flat, p],
            [
                cs.horzcat(*q_pred).T,
                cs.horzcat(*dq_pred).T,
                cs.horzcat(*s_pred).T,
                cs.vertcat(*phi),
                cs.vertcat(*force),
                cs.horzcat(*torque).T,
                cs.sqrt(cs.dot(terminal_error, terminal_error)),
                cost,
                cs.vertcat(*phi_sub) if phi_sub else cs.SX(0, 1),
                cs.vertcat(*force_sub) if force_sub else cs.SX(0, 1),
            ],
            ["u", "p"],
            [
                "q", "dq", "s", "phi", "force", "torque", "terminal_px", "cost", "phi_sub",
                "force_sub",
            ],
        )  # fmt: skip

    # ---------------------------------------------------------------- public API

    def reset(self) -> None:
        """Forget the warm start (primal point and multipliers) before a new run."""
        self._x_prev: FloatArray | None = None
        self._lam_x_prev: FloatArray | None = None
        self._lam_g_prev: FloatArray | None = None

    def solve(self, stage: MPCStage, initial_guess: FloatArray | None = None) -> MPCSolution:
        """Solve the programme for one MPC call (see :class:`MPCSolver`).

        Args:
            stage: The data of this call.
            initial_guess: Initial plan U, rad/s^2, shape (N_c, n), or None: the previous
                solution (if any), else zeros.

        Returns:
            The solution; ``sqp_iterations`` holds IPOPT's iteration count, ``qp_iterations`` 0.

        Raises:
            ControllerError: If ``initial_guess`` has the wrong shape.
            SolverError: If IPOPT fails (infeasible hard rows, restoration failure, evaluation
                errors); the IPOPT return status is attached.
        """
        start = time.perf_counter()
        p, lbg, ubg = self._parameters(stage)
        x0 = np.zeros(self._n_x)
        if self._x_prev is not None:
            x0[:] = self._x_prev
        if initial_guess is not None:
            guess = np.asarray(initial_guess, dtype=np.float64)
            shape = (self.control_horizon_steps, self.n)
            if guess.shape != shape:
                raise ControllerError(f"initial_guess must have shape {shape}, got {guess.shape}")
            x0[: self._n_u] = guess.ravel()  # row i = u_i, stacked like vec(U)
        x0 = np.clip(x0, self._lbx, self._ubx)
        arguments: dict[str, Any] = {
            "x0": x0,
            "p": p,
            "lbx": self._lbx,
            "ubx": self._ubx,
            "lbg": lbg,
            "ubg": ubg,
        }
        if self.warm_start and self._lam_x_prev is not None:
            arguments["lam_x0"] = self._lam_x_prev
            arguments["lam_g0"] = self._lam_g_prev
        try:
            result = self._solver(**arguments)
        except RuntimeError as e:
            raise SolverError(f"IPOPT failed: {e}", status="exception") from e
        stats = self._solver.stats()
        ipopt_status = str(stats.get("return_status", "unknown"))
        status = IPOPT_STATUS.get(ipopt_status)
        if status is None:
            self.reset()
            raise SolverError(
                f"IPOPT failed with status {ipopt_status} at t = {stage.t_s:.4f} s",
                status=ipopt_status,
            )
        x = np.array(result["x"], dtype=np.float64).ravel()
        self._x_prev = x
        self._lam_x_prev = np.array(result["lam_x"], dtype=np.float64).ravel()
        self._lam_g_prev = np.array(result["lam_g"], dtype=np.float64).ravel()

        u = x[: self._n_u].reshape(self.control_horizon_steps, self.n)
        q, dq, s, _, force, torque, _, cost, _, force_sub = self._trajectory(x[: self._n_u], p)
        slack = x[self._n_u :]
        active = {
            family: max(
                (float(slack[r.slack_start : r.slack_stop].max(initial=0.0)) for r in rows),
                default=0.0,
            )
            for family, rows in self._rows.items()
        }
        return MPCSolution(
            u=u,
            q_pred=np.array(q),
            dq_pred=np.array(dq),
            s_pred=np.array(s),
            force_pred=np.array(force).ravel(),
            torque_pred=np.array(torque),
            force_substep_pred=np.array(force_sub).ravel(),
            status=status,
            converged=status in _CONVERGED,
            sqp_iterations=int(stats.get("iter_count", 0)),
            qp_iterations=0,
            active_slacks=active,
            cost=float(cost),
            solve_time_ms=1e3 * (time.perf_counter() - start),
        )

    def evaluate(self, stage: MPCStage, u: FloatArray) -> MPCEvaluation:
        """Exact nonlinear cost (Eq. 21) and constraint violations of a plan.

        Args:
            stage: The data of the call.
            u: Plan, rad/s^2, shape (N_c, n).

        Returns:
            The evaluation (violations in each family's unit; the terminal norm is exact, not
            smoothed).

        Raises:
            ControllerError: If ``u`` has the wrong shape.
        """
        prog = self.programme
        plan = np.asarray(u, dtype=np.float64)
        if plan.shape != (self.control_horizon_steps, self.n):
            raise ControllerError(
                f"u must have shape {(self.control_horizon_steps, self.n)}, got {plan.shape}"
            )
        p, _, ubg = self._parameters(stage)
        stiffness = float(p[self._stiffness_index])
        q, dq, s, phi, _, torque, terminal_px, cost_dm, phi_sub, _ = (
            np.array(v) for v in self._trajectory(plan.ravel(), p)
        )
        cost = float(cost_dm.item())

        def excess(values: FloatArray, lower: Any, upper: Any) -> FloatArray:
            return np.maximum(0.0, np.maximum(values - upper, lower - values))

        acceleration = excess(plan, -self._accel_limit, self._accel_limit)
        violations: dict[str, FloatArray] = {
            "acceleration": acceleration,
            "image": excess(s[1:], self._s_lower, self._s_upper),
            "terminal": np.maximum(0.0, terminal_px.ravel() - prog.terminal_tolerance_px),
            "joint_position": excess(q[1:], self._q_lower, self._q_upper),
            "joint_velocity": excess(dq[1:], -self._dq_limit, self._dq_limit),
        }
        hard = [acceleration.ravel()]
        if prog.torque_limits:
            if stage.torque_offset_Nm is not None:  # the applied torque is T + offset
                torque = torque + np.asarray(stage.torque_offset_Nm, dtype=np.float64)
            tau = excess(torque, self._tau_lower, self._tau_upper)
            violations["torque"] = tau
            hard.append(tau[0])
            if not prog.soft_torque_beyond_first:
                hard.append(tau[1:].ravel())
        if prog.force_limit and self._force_g_rows.size:
            upper = ubg[self._force_g_rows]
            phi_rows = np.concatenate([phi.ravel()[1:], phi_sub.ravel()])
            violations["force"] = np.maximum(0.0, stiffness * phi_rows - upper)
        maxima = {
            family: float(violations[family].max(initial=0.0)) if family in violations else 0.0
            for family in CONSTRAINT_FAMILIES
        }
        l1 = {f: float(violations[f].sum()) for f in violations if f != "acceleration"}
        if "torque" in violations:
            l1["torque"] = (
                float(violations["torque"][1:].sum()) if prog.soft_torque_beyond_first else 0.0
            )
        return MPCEvaluation(
            cost=cost,
            violations=maxima,
            l1_violation=l1,
            merit=cost + sum(prog.family_slack_penalty(f) * v for f, v in l1.items()),
            max_hard_violation=float(np.concatenate(hard).max(initial=0.0)),
        )

    # ---------------------------------------------------------------- helpers

    def _parameters(self, stage: MPCStage) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The NLP parameters ``p`` and constraint bounds of one call (stage not checked)."""
        q0 = np.asarray(stage.q0, dtype=np.float64)
        dq0 = np.asarray(stage.dq0, dtype=np.float64)
        s0 = np.asarray(stage.features_px, dtype=np.float64)
        force0 = np.asarray(stage.force_world_N, dtype=np.float64)
        direction = np.asarray(stage.force_direction_world, dtype=np.float64)
        s_ref = np.asarray(stage.reference_features_px, dtype=np.float64)
        force_upper = np.asarray(stage.force_upper_N, dtype=np.float64)
        force_upper_sub = force_substep_upper(stage, self.substeps)

        norm = float(np.linalg.norm(direction))
        plane = (
            find_contact_plane(self.context.environment, direction / norm) if norm > 1e-12 else None
        )
        has_force = plane is not None
        stiffness = (
            float(self.programme.k_fm_N_per_m)
            if stage.contact_stiffness_N_per_m is None
            else float(stage.contact_stiffness_N_per_m)
        )
        if plane is not None:
            direction = direction / norm
            measured = float(force0 @ direction)
            if stage.initial_penetration_m is not None:  # the controller's estimate
                phi0 = float(stage.initial_penetration_m)
            elif measured > 0.0:  # in contact: the measured penetration
                phi0 = measured / stiffness
            else:  # model: minus the distance to the wall
                phi0 = plane.penetration_m(self.context.robot.ee_position(q0))
        else:
            direction = np.zeros(3)
            phi0 = 0.0
        p = np.concatenate(
            [
                q0,
                dq0,
                s0,
                direction,
                [phi0, 1.0 if has_force else 0.0, stiffness],
                s_ref.ravel(),
            ]
        )  # s_ref.ravel() of (N_p, m) row-major == vec of the (m, N_p) symbol
        if self.programme.q_posture > 0.0:
            weight_sqrt, posture = stage_posture(self.context.features, stage)
            p = np.concatenate([p, weight_sqrt.ravel(order="F"), posture])
        ubg = self._ubg.copy()
        if self._force_g_rows.size:
            bounds = np.concatenate([force_upper, force_upper_sub])
            ubg[self._force_g_rows] = bounds if has_force else math.inf
        lbg = self._lbg
        if stage.torque_offset_Nm is not None and self._torque_g_rows.size:
            # lower <= T + offset <= upper  <=>  lower - offset <= T <= upper - offset
            shift = np.asarray(stage.torque_offset_Nm, dtype=np.float64)[self._torque_g_joint]
            lbg = lbg.copy()
            lbg[self._torque_g_rows] -= shift
            ubg[self._torque_g_rows] -= shift
        return p, lbg, ubg
