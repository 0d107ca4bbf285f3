"""Sequential quadratic programming on ProxSuite for the MPC programme of docs/mpc.md.

The programme, the stage, the solution and the solver protocol are in
:mod:`vampc.controllers.mpc.problem`; the CasADi/IPOPT reference is
:mod:`vampc.controllers.mpc.ipopt`.

The SQP (:class:`SQPSolver`, ``solver: proxsuite``):

- Linearise along the current guess (:class:`~vampc.controllers.mpc.prediction.Predictor`),
  build the QP in the absolute plan U: the Gauss-Newton model of the cost (Eq. 21; the
  Hessian ``2 q_x A^T A + 2 q_u I`` with ``A = ds/dU``, scaled by ``1 / (2 q_x)`` for
  conditioning) and the linearised constraint rows of every family
  (:mod:`~vampc.controllers.mpc.constraints`), soft rows with L1 slacks
  (:class:`~vampc.controllers.mpc.qp.SoftQP`).
- Step ``dU = U_qp - U`` with backtracking (halving, at most ``max_backtracks`` times) on the
  L1 merit ``J(U) + sum_r rho_r violation_r`` (rho_r: the family's penalty,
  ``MPCProgrammeParams.family_slack_penalty``; exact, except that a row's violation up to
  the residual the QP solution itself leaves on it is not counted,
  :meth:`SQPSolver._merit_value`) with an Armijo test against the decrease predicted by the QP
  model.
- Stop when ``||alpha dU||_inf < step_tolerance_rad_s2`` or after ``max_iterations`` QPs. When
  the QP step itself is below the tolerance, the full step is taken without a new evaluation and
  the reported prediction is the one linearised at the last guess (q, dq exact; s, F, tau with
  an error of the order of the squared step).
- Real-time iteration (``mode="rti"``, the default of
  :class:`~vampc.controllers.mpc.problem.SQPSettings`): exactly one QP per call, full step, the
  linearised prediction as above; its lean path :meth:`SQPSolver._solve_rti` computes no exact
  cost, violations or merit (nothing in the step uses them).
- Deadline (``SQPSettings.deadline_ms``, docs/mpc.md "Deadline"): the time is checked before
  every QP and between backtracks, each QP's ProxSuite iterations are capped by the time left
  (:class:`~vampc.controllers.mpc.qp.SoftQP`); a solve cut short returns the best plan it has
  that meets the hard rows (:meth:`SQPSolver._deadline_solution`) with ``status="deadline"``.

A fixed point of the SQP is a KKT point of the programme whatever the (positive definite) Hessian
approximation, so the SQP converges to the same optimum as the IPOPT reference (checked in
tests/test_mpc_sqp.py with SciPy's SLSQP on the same programme).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import fields, replace
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from vampc.controllers.mpc.constraints import MPCConstraint, build_constraints, row_violation
from vampc.controllers.mpc.posture import add_posture_to_qp, posture_cost, stage_posture
from vampc.controllers.mpc.prediction import Linearisation, Predictor, predict_states
from vampc.controllers.mpc.problem import (
    AUTO_CASADI_MAX_JOINTS,
    MPCEvaluation,
    MPCProgramme,
    MPCSolution,
    MPCStage,
    SQPSettings,
    resolve_qp_variables,
    resolve_row_screening,
)
from vampc.controllers.mpc.qp import DEADLINE_CLOCK, HARD_FEASIBILITY_TOL, SoftQP, SoftQPResult
from vampc.controllers.mpc.variables import VelocityVariables
from vampc.errors import ControllerError

if TYPE_CHECKING:
    from vampc.controllers.base import ControllerContext
    from vampc.controllers.mpc.casadi_model import CasadiRobotModel
    from vampc.model.robot import RobotModel

__all__ = [
    "COLD_START_BUDGET_MS",
    "DEADLINE_CLOCKS",
    "SQPSolver",
    "resolve_linearisation",
]

FloatArray = NDArray[np.float64]

# Weight of a faster newest measurement in SQPSolver.after_qp_ms (a slower one is taken whole).
_AFTER_QP_WEIGHT = 0.25
#: Budget of the cold start, the first solve after construction or :meth:`SQPSolver.reset`, ms
#: (or ``deadline_ms`` if larger): the plan a robot makes before it moves, in effect not cut
#: short. It starts ProxSuite cold (``init``, equilibration, 30-150 iterations on the shipped
#: robots against 2-20 warm) and measures the iteration times from which the later solves' caps
#: are computed; under a 5 ms budget it was cut short on every shipped scenario (at 1.4-2.8 ms:
#: its caps came from a prior) and on the Panda the next two solves too. Finite only so that the
#: solve is measured; large so that its caps do not bind (with 1 s they bound ProxSuite's inner
#: iterations and changed the plan).
COLD_START_BUDGET_MS = 60_000.0
#: The clocks ``SQPSettings.deadline_clock`` names, s.
DEADLINE_CLOCKS: dict[str, Callable[[], float]] = {
    "thread_cpu": DEADLINE_CLOCK,
    "wall": time.perf_counter,
}


def resolve_linearisation(setting: str, robot: RobotModel) -> Literal["pinocchio", "casadi"]:
    """The linearisation ``SQPSettings.linearisation`` asks for, with ``"auto"`` decided.

    ``"auto"``: ``"casadi"`` for a robot of at most :data:`AUTO_CASADI_MAX_JOINTS` joints built
    from a URDF file whose inertias are the robot model's (no scaled links), else
    ``"pinocchio"``.

    Args:
        setting: ``"auto"``, ``"pinocchio"`` or ``"casadi"``.
        robot: The controller's robot model.

    Returns:
        ``"pinocchio"`` or ``"casadi"``.
    """
    return _resolve_linearisation(setting, robot)[0]


def _resolve_linearisation(
    setting: str, robot: RobotModel
) -> tuple[Literal["pinocchio", "casadi"], CasadiRobotModel | None]:
    """:func:`resolve_linearisation`, with the CasADi robot model ``auto`` built to decide."""
    if setting == "pinocchio":
        return "pinocchio", None
    if setting == "casadi":
        return "casadi", None
    if robot.n > AUTO_CASADI_MAX_JOINTS or robot.urdf_path is None:
        return "pinocchio", None
    from vampc.controllers.mpc.casadi_model import CasadiRobotModel, same_inertias

    casadi_robot = CasadiRobotModel.from_robot_model(robot)
    if same_inertias(robot, casadi_robot):
        return "casadi", casadi_robot
    return "pinocchio", None


class SQPSolver:
    """Sequential QP on ProxSuite for the programme of docs/mpc.md (see module docstring).

    Everything is built here, once: the predictor, the constraint stack, the QP buffers and the
    two ProxSuite objects of :class:`~vampc.controllers.mpc.qp.SoftQP`.

    :meth:`solve` and :meth:`evaluate` do not check their stage (the MPC controller builds it
    correct by construction, and the check would cost every call): check a stage built by hand
    with :func:`~vampc.controllers.mpc.problem.check_stage` first.

    Args:
        context: The controller's models and limits.
        programme: The programme (checked on its construction).
        settings: SQP settings (default :class:`~vampc.controllers.mpc.problem.SQPSettings`).
        clock: The clock of the deadline (``settings.deadline_ms``), s, or None (default) for
            the one ``settings.deadline_clock`` names (:data:`DEADLINE_CLOCKS`; a test may pass
            a fake one to make a deadline deterministic). The reported times
            (``solve_time_ms``) are wall time whatever the clock.
        **options: Overrides of ``settings`` fields (e.g. ``mode="sqp"``, ``max_iterations=5``).

    Raises:
        ControllerError: On an unknown option, or limits of the context that do not fit.
        ConfigError: On a bad option value, or a torque margin that leaves no room.
    """

    name = "proxsuite"

    def __init__(
        self,
        context: ControllerContext,
        programme: MPCProgramme,
        settings: SQPSettings | None = None,
        *,
        clock: Callable[[], float] | None = None,
        **options: Any,
    ) -> None:
        settings = settings or SQPSettings()
        known = {f.name for f in fields(SQPSettings)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ControllerError(
                f"unknown SQP option(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}"
            )
        self.settings = replace(settings, **options) if options else settings
        if clock is None:
            clock = DEADLINE_CLOCKS[self.settings.deadline_clock]
        self.mode: Literal["sqp", "rti"] = self.settings.mode
        self.context = context
        self.programme = programme
        #: The linearisation in use, ``"pinocchio"`` or ``"casadi"`` (``auto`` resolved).
        self.linearisation, casadi_robot = _resolve_linearisation(
            self.settings.linearisation, context.robot
        )
        self.predictor: Predictor
        if self.linearisation == "casadi":
            from vampc.controllers.mpc.casadi_linearisation import CasadiPredictor

            self.predictor = CasadiPredictor(
                context.robot, context.features, context.environment, programme, casadi_robot
            )
        else:
            self.predictor = Predictor(
                context.robot, context.features, context.environment, programme
            )
        p = self.predictor
        self.n, self.m = p.n, p.m
        self.n_u = p.n_u
        self.constraints: list[MPCConstraint] = build_constraints(context, programme, p.matrices)
        self._box_lower = np.full(self.n_u, -np.inf)
        self._box_upper = np.full(self.n_u, np.inf)
        for c in self.constraints:
            box = c.box()
            if box is not None:
                np.maximum(self._box_lower, box[0], out=self._box_lower)
                np.minimum(self._box_upper, box[1], out=self._box_upper)
        self._slices: list[slice] = []
        start = 0
        for c in self.constraints:
            self._slices.append(slice(start, start + c.n_rows))
            start += c.n_rows
        self.n_rows = start
        soft = (
            np.concatenate([c.rows.soft for c in self.constraints]) if start else np.zeros(0, bool)
        )
        # rho of each row: its family's (MPCProgrammeParams.family_slack_penalty), for the soft
        # rows' slacks and the L1 merit.
        self._row_penalty = (
            np.concatenate(
                [
                    np.full(c.n_rows, programme.family_slack_penalty(c.family))
                    for c in self.constraints
                ]
            )
            if start
            else np.zeros(0)
        )
        # Objective scaled by 1 / (2 q_x) (or 1 / (2 q_u)) for conditioning; rho scaled alike.
        self._scale = 1.0 / (2.0 * (programme.q_x if programme.q_x > 0.0 else programme.q_u))
        variables = (
            VelocityVariables(self.n, programme.control_horizon_steps, programme.prediction_dt_s)
            if resolve_qp_variables(self.settings.qp_variables, programme) == "velocity"
            else None
        )
        self.qp = SoftQP(
            self.n_u,
            soft,
            self._row_penalty * self._scale,
            eps_abs=self.settings.qp_eps_abs,
            max_iterations=self.settings.qp_max_iterations,
            clock=clock,
            variables=variables,
            screening=resolve_row_screening(
                self.settings.row_screening, self.n_rows + (0 if variables is None else self.n_u)
            ),
        )
        self.clock = clock
        #: Measured time from the end of the RTI step's QP to the step's return (the solution),
        #: ms on :attr:`clock`: the slowest of the recent steps (a slower step sets it, a faster
        #: one moves it by a quarter of the difference); before the first step with a deadline
        #: measures it, that step's work before its QP (the linearisation, a larger piece) as a
        #: prior. Reserved from the QP's share of the deadline (docs/mpc.md, "Deadline").
        self.after_qp_ms = 0.0
        self._after_qp_measured = False
        #: True until the first solve (and again after :meth:`reset`): that solve, the cold
        #: start, has the budget :data:`COLD_START_BUDGET_MS`. Settable (a test of a budgeted
        #: first solve).
        self.cold_start = True
        self.qp.box_lower[:] = self._box_lower
        self.qp.box_upper[:] = self._box_upper
        self._lin = p.allocate()
        self._trial = p.allocate()
        self._eval = p.allocate()
        self._row_values = np.zeros(self.n_rows)
        self._row_lower = np.zeros(self.n_rows)
        self._row_upper = np.zeros(self.n_rows)
        # Each family writes its rows straight into the QP's rows G and the stacked values and
        # bounds (constant parts copied once, here): no copy per linearisation (_rows).
        for c, sl in zip(self.constraints, self._slices, strict=True):
            c.bind(self.qp.G[sl], self._row_values[sl], self._row_lower[sl], self._row_upper[sl])
        self._row_families = [c for c in self.constraints if c.n_rows]
        self._soft = soft
        self._hard_rows = np.flatnonzero(~soft)
        # The force rows (family F: the grid points, then the sub-steps), which the plan of a
        # solve cut short keeps before its merit (_deadline_solution), and of those the rows of
        # the first prediction interval (grid point 1 and the sub-steps inside it: what the
        # closed loop runs of a plan before the next solve; _near_peak_force).
        self._force_rows = self._near_force_rows = np.zeros(0, dtype=np.intp)
        for c, sl in zip(self.constraints, self._slices, strict=True):
            if c.family == "force" and c.n_rows:
                self._force_rows = np.arange(sl.start, sl.stop)
                near = [sl.start]  # grid point i = 1
                sub = getattr(c, "substeps", None)
                if sub is not None:
                    n_p = programme.horizon_steps
                    near += [sl.start + n_p + k for k in np.flatnonzero(sub.interval == 0)]
                self._near_force_rows = np.array(near, dtype=np.intp)
        self._soft_rows_by_family = [
            (c.family, np.flatnonzero(c.rows.soft) + sl.start)
            for c, sl in zip(self.constraints, self._slices, strict=True)
            if np.any(c.rows.soft)
        ]
        # active_slacks when the QP needed no slack (its hard stage solved it).
        self._no_slacks = {family: 0.0 for family, _ in self._soft_rows_by_family}
        self._hess_reg = 2.0 * programme.q_u * self._scale * np.eye(self.n_u)
        # The posture term (docs/mpc.md "Posture"; q_posture 0: none): its R and q_p, set per
        # stage by _set_posture, and S_q,1 .. S_q,N_p.
        self._posture = programme.q_posture > 0.0
        self._posture_r = np.eye(self.n)
        self._posture_q = np.zeros(self.n)
        self._posture_s = p.matrices.q_from_u[1:]
        # Exact violations of the current guess and of the trial (swapped on acceptance), and the
        # line search's tolerances (see _merit_value).
        self._viol = np.zeros(self.n_rows)
        self._viol_trial = np.zeros(self.n_rows)
        self._box_viol = np.zeros(self.n_u)
        self._box_viol_trial = np.zeros(self.n_u)
        self._tol_rows = np.zeros(self.n_rows)
        self._tol_box = np.zeros(self.n_u)
        #: ``||alpha dU||_inf`` of each iteration of the last solve, rad/s^2 (diagnostics).
        self.step_norms: list[float] = []

    # ------------------------------------------------------------------ public

    def reset(self) -> None:
        """Drop the QP warm starts; the next solve is a cold start (COLD_START_BUDGET_MS)."""
        self.qp.reset()
        self.cold_start = True

    @property
    def families(self) -> list[str]:
        """Constraint family names of the stack, in row order."""
        return [c.family for c in self.constraints]

    def solve(self, stage: MPCStage, initial_guess: FloatArray | None = None) -> MPCSolution:
        """Solve the programme for one MPC call (see :class:`MPCSolver`; stage not checked).

        Within ``settings.deadline_ms`` (module docstring; the cold start, the first solve after
        construction or :meth:`reset`, within :data:`COLD_START_BUDGET_MS`): a solve cut short
        returns :meth:`_deadline_solution` with ``status="deadline"`` and ``deadline_hit`` set.
        """
        start = time.perf_counter()
        clock = self.clock
        s = self.settings
        budget_ms = s.deadline_ms
        if budget_ms is not None and self.cold_start:
            budget_ms = max(budget_ms, COLD_START_BUDGET_MS)
        self.cold_start = False
        deadline = None if budget_ms is None else clock() + 1e-3 * budget_ms
        if self.mode == "rti":
            return self._solve_rti(stage, initial_guess, start, deadline)
        p = self.predictor
        p.set_stage(stage)
        self._set_posture(stage)
        u = self._initial_plan(initial_guess)
        u_start = u.copy()
        lin = p.linearise(u, self._lin)
        self._tol_rows[:] = 0.0
        self._tol_box[:] = 0.0
        merit, cost = self._merit(lin, stage, self._viol, self._box_viol)
        qp_iterations = 0
        qp_time_ms = 0.0
        iterations = 0
        converged = False
        status = "max_iterations"
        final_qp = None
        deadline_hit = False
        truncated: FloatArray | None = None  # the last iterate of a QP cut short
        last_qp: FloatArray | None = None  # the last QP solution (mode sqp)
        self.step_norms = []
        for iterations in range(1, s.max_iterations + 1):
            if deadline is not None and clock() >= deadline:
                deadline_hit = True
                iterations -= 1
                break
            self._build_qp(lin, stage)
            res = self.qp.solve(initial_u=lin.u_flat, deadline_s=deadline)
            qp_iterations += res.iterations
            qp_time_ms += res.solve_time_ms
            if res.deadline_hit:
                deadline_hit = True
                truncated = res.u
                break
            step = res.u - u
            step_norm = float(np.max(np.abs(step), initial=0.0))
            if step_norm < s.step_tolerance_rad_s2:
                # Converged: take the full step and report the prediction linearised at the last
                # guess (exact in q, dq; O(step^2) in s, F, tau): no extra evaluation.
                self.step_norms.append(step_norm)
                final_qp = (res, step)
                converged = True
                status = "converged"
                break
            last_qp = res.u
            model = self._model_cost(lin, stage, res.u) + float(self._row_penalty @ res.row_slack)
            self._qp_residual_tolerance(res)
            merit = self._merit_value(cost, self._viol, self._box_viol)
            predicted = min(model - merit, 0.0)
            alpha = 1.0
            for backtrack in range(s.max_backtracks + 1):
                trial_u = u + alpha * step
                trial = p.linearise(trial_u, self._trial)
                trial_merit, trial_cost = self._merit(
                    trial, stage, self._viol_trial, self._box_viol_trial
                )
                if (
                    not s.line_search
                    or trial_merit <= merit + s.armijo * alpha * predicted
                    or backtrack == s.max_backtracks
                    or (deadline is not None and clock() >= deadline)
                ):
                    break
                alpha *= 0.5
            self._lin, self._trial = trial, lin
            self._viol, self._viol_trial = self._viol_trial, self._viol
            self._box_viol, self._box_viol_trial = self._box_viol_trial, self._box_viol
            lin, u, merit, cost = trial, trial_u, trial_merit, trial_cost
            self.step_norms.append(alpha * step_norm)
            if self.step_norms[-1] < s.step_tolerance_rad_s2:
                converged = True
                status = "converged"
                break
        if deadline_hit:
            guess = u if self.step_norms else None
            solution = self._deadline_solution(
                lin, stage, cost, (guess, truncated, last_qp), u_start
            )
            status = "deadline"
        elif final_qp is not None:
            solution = self._linearised_solution(lin, stage, *final_qp)
        else:
            solution = self._solution(lin, stage, cost)
        elapsed_ms = 1e3 * (time.perf_counter() - start)
        return replace(
            solution,
            status=status,
            converged=converged,
            sqp_iterations=iterations,
            qp_iterations=qp_iterations,
            solve_time_ms=elapsed_ms,
            qp_solve_time_ms=qp_time_ms,
            deadline_hit=deadline_hit,
        )

    def evaluate(self, stage: MPCStage, u: FloatArray) -> MPCEvaluation:
        """Exact nonlinear cost and constraint violations of plan ``u`` (N_c, n; stage not checked).

        Raises:
            ControllerError: If ``u`` has the wrong shape.
        """
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (self.programme.control_horizon_steps, self.n):
            raise ControllerError(
                f"plan must have shape ({self.programme.control_horizon_steps}, {self.n}), "
                f"got {u.shape}"
            )
        self.predictor.set_stage(stage)
        self._set_posture(stage)
        lin = self.predictor.linearise(u.reshape(-1).copy(), self._eval)
        cost = self._cost(lin, stage)
        violations: dict[str, float] = {}
        l1: dict[str, float] = {}
        hard = 0.0
        box_viol = row_violation(lin.u_flat, self._box_lower, self._box_upper)
        violations["acceleration"] = float(np.max(box_viol, initial=0.0))
        hard = max(hard, violations["acceleration"])
        penalised = 0.0
        for c in self.constraints:
            if c.n_rows == 0:
                continue
            rows = c.linearise(lin, stage)
            v = rows.violation()
            violations[c.family] = float(np.max(v, initial=0.0))
            l1[c.family] = float(v[rows.soft].sum())
            penalised += self.programme.family_slack_penalty(c.family) * l1[c.family]
            if np.any(~rows.soft):
                hard = max(hard, float(np.max(v[~rows.soft])))
        merit = cost + penalised
        return MPCEvaluation(
            cost=cost, violations=violations, l1_violation=l1, merit=merit, max_hard_violation=hard
        )

    # ------------------------------------------------------------------ internals

    def _solve_rti(
        self,
        stage: MPCStage,
        initial_guess: FloatArray | None,
        start: float,
        deadline: float | None,
    ) -> MPCSolution:
        """The real-time iteration: one linearisation, one QP, the full step (mode ``rti``).

        Only what the step uses: the linearisation at the guess, the rows (:meth:`_rows`), the
        QP (:meth:`_build_qp`), its solution and the linearised prediction at its plan
        (:meth:`_linearised_solution`); no exact cost, violations or merit (the SQP's line
        search needs them, one QP with a full step does not). The same numbers as the first
        iteration of :meth:`solve` in mode ``sqp`` with a full step.

        Args:
            stage: The data of this call (not checked).
            initial_guess: The warm start, shape (N_c, n), or None.
            start: ``time.perf_counter()`` at the call, s.
            deadline: The time (on :attr:`clock`) by which the step must return, or None.
        """
        p = self.predictor
        prior_start = self.clock() if deadline is not None and not self._after_qp_measured else 0.0
        p.set_stage(stage)
        self._set_posture(stage)
        u = self._initial_plan(initial_guess)
        lin = p.linearise(u, self._lin)
        self._rows(lin, stage)
        res: SoftQPResult | None = None
        if deadline is None or self.clock() < deadline:
            self._build_qp(lin, stage)
            if deadline is not None and not self._after_qp_measured:
                self.after_qp_ms = 1e3 * (self.clock() - prior_start)
            res = self.qp.solve(initial_u=lin.u_flat, deadline_s=self._qp_deadline(deadline))
        if deadline is None or res is None:
            return self._rti_solution(lin, stage, u, res, start)
        qp_end = self.clock()
        solution = self._rti_solution(lin, stage, u, res, start)
        # The work after the QP, reserved from the next steps' QP budgets (_qp_deadline).
        measured = 1e3 * (self.clock() - qp_end)
        if not self._after_qp_measured or measured >= self.after_qp_ms:
            self.after_qp_ms = measured
        else:
            self.after_qp_ms += _AFTER_QP_WEIGHT * (measured - self.after_qp_ms)
        self._after_qp_measured = True
        return solution

    def _qp_deadline(self, deadline: float | None) -> float | None:
        """The time by which the QP must end: the step's deadline less the measured work after
        the QP (:attr:`after_qp_ms`, building the solution), on :attr:`clock`, s."""
        if deadline is None:
            return None
        return deadline - 1e-3 * self.after_qp_ms

    def _rti_solution(
        self,
        lin: Linearisation,
        stage: MPCStage,
        u: FloatArray,
        res: SoftQPResult | None,
        start: float,
    ) -> MPCSolution:
        """The RTI step's solution from its QP result (None: not run, the deadline had passed)."""
        if res is None or res.deadline_hit:
            # Cut short (docs/mpc.md "Deadline"): the best plan that meets the hard rows.
            solution = self._deadline_solution(
                lin, stage, self._cost(lin, stage), (None, None if res is None else res.u, None), u
            )
            return replace(
                solution,
                status="deadline",
                converged=False,
                sqp_iterations=0 if res is None else 1,
                qp_iterations=0 if res is None else res.iterations,
                solve_time_ms=1e3 * (time.perf_counter() - start),
                qp_solve_time_ms=0.0 if res is None else res.solve_time_ms,
                deadline_hit=True,
            )
        step = res.u - u
        self.step_norms = [float(np.abs(step).max())]  # n_u >= 1 entries
        return self._linearised_solution(
            lin,
            stage,
            res,
            step,
            status="rti",
            qp_iterations=res.iterations,
            qp_solve_time_ms=res.solve_time_ms,
            start=start,
        )

    def _initial_plan(self, initial_guess: FloatArray | None) -> FloatArray:
        if initial_guess is None:
            u = np.zeros(self.n_u)
        else:
            guess = np.asarray(initial_guess, dtype=np.float64)
            if guess.size != self.n_u:
                raise ControllerError(
                    f"initial_guess must have shape ({self.programme.control_horizon_steps}, "
                    f"{self.n}), got {guess.shape}"
                )
            u = guess.reshape(-1).copy()
            if not np.isfinite(u).all():
                u[:] = 0.0
        # The box is hard and linear: start inside it (np.clip, without its overhead).
        np.maximum(u, self._box_lower, out=u)
        np.minimum(u, self._box_upper, out=u)
        return u

    def _set_posture(self, stage: MPCStage) -> None:
        """R and q_p of the posture term for ``stage`` (nothing without the term)."""
        if self._posture:
            self._posture_r, self._posture_q = stage_posture(self.context.features, stage)

    def _cost(self, lin: Linearisation, stage: MPCStage) -> float:
        """J of Eq. 21 (without slacks) at the guess of ``lin``, with the posture term."""
        e = lin.s[1:] - stage.reference_features_px
        cost = float(
            self.programme.q_x * np.vdot(e, e) + self.programme.q_u * lin.u_flat @ lin.u_flat
        )
        if self._posture:
            cost += posture_cost(
                lin.q[1:], self._posture_q, self._posture_r, self.programme.q_posture
            )
        return cost

    def _model_cost(self, lin: Linearisation, stage: MPCStage, u: FloatArray) -> float:
        """Gauss-Newton model of J at plan ``u`` around the guess of ``lin`` (the posture term,
        quadratic in U, exactly)."""
        du = u - lin.u_flat
        e = (lin.s[1:] - stage.reference_features_px).reshape(-1)
        e = e + lin.ds_du[1:].reshape(e.shape[0], -1) @ du
        cost = float(self.programme.q_x * e @ e + self.programme.q_u * u @ u)
        if self._posture:
            q = lin.q[1:] + self._posture_s @ du  # Eq. 23: affine in U
            cost += posture_cost(q, self._posture_q, self._posture_r, self.programme.q_posture)
        return cost

    def _rows(self, lin: Linearisation, stage: MPCStage) -> None:
        """The linearised rows of every family at the guess of ``lin``, into the buffers.

        Each family writes into its views (:meth:`MPCConstraint.bind`): the Jacobians into the
        QP's rows ``qp.G``, the values and bounds into the stacked row buffers.
        """
        for c in self._row_families:
            c.linearise(lin, stage)

    def _merit(
        self,
        lin: Linearisation,
        stage: MPCStage,
        viol: FloatArray,
        box_viol: FloatArray,
    ) -> tuple[float, float]:
        """(L1 merit, cost) at the guess of ``lin``; leaves the rows of ``lin`` in the buffers.

        ``viol`` and ``box_viol`` receive the exact violations of the rows and of the box;
        the merit is :meth:`_merit_value` of them.
        """
        cost = self._cost(lin, stage)
        box_viol[:] = row_violation(lin.u_flat, self._box_lower, self._box_upper)
        self._rows(lin, stage)
        if self.n_rows:
            viol[:] = row_violation(self._row_values, self._row_lower, self._row_upper)
        return self._merit_value(cost, viol, box_viol), cost

    def _merit_value(self, cost: float, viol: FloatArray, box_viol: FloatArray) -> float:
        """``J + sum(rho_r max(0, violation_r - tolerance_r))`` over the rows and the box.

        The tolerances (:meth:`_qp_residual_tolerance`) are the QP's own residuals at the step
        being tried: a row's violation up to what the QP solution itself leaves on the
        linearised row is QP noise, which ``rho`` (1e6; 1e7 on the torque rows) would turn into
        merit increases that reject every full step along active curved rows (the SQP then
        crawls with the smallest step). They are 0 before the first QP; :meth:`evaluate` and the
        reported slacks are exact.
        """
        merit = cost + self.programme.slack_penalty * float(
            np.maximum(box_viol - self._tol_box, 0.0).sum()
        )
        if self.n_rows:
            merit += float(self._row_penalty @ np.maximum(viol - self._tol_rows, 0.0))
        return merit

    def _qp_residual_tolerance(self, res: Any) -> None:
        """Per-row (and box) violation the QP solution leaves beyond its slacks."""
        qp = self.qp
        self._tol_box[:] = row_violation(res.u, self._box_lower, self._box_upper)
        if self.n_rows:
            resid = row_violation(qp.G @ res.u, qp.lower, qp.upper)
            np.maximum(resid - res.row_slack, 0.0, out=self._tol_rows)

    def _build_qp(self, lin: Linearisation, stage: MPCStage) -> None:
        """QP in U at the guess of ``lin`` (rows already in the buffers, see :meth:`_rows`)."""
        qp = self.qp
        n_rows = self.n_rows
        a = lin.ds_du[1:].reshape(-1, self.n_u)
        c = (lin.s[1:] - stage.reference_features_px).reshape(-1) - a @ lin.u_flat
        w = 2.0 * self.programme.q_x * self._scale
        np.matmul(a.T, a, out=qp.H)
        qp.H *= w
        qp.H += self._hess_reg
        np.matmul(a.T, c, out=qp.g)
        qp.g *= w
        if self._posture:
            add_posture_to_qp(
                qp.H,
                qp.g,
                lin.q[1:],
                self._posture_s,
                lin.u_flat,
                self._posture_q,
                self._posture_r,
                self.programme.q_posture * self._scale,
            )
        if n_rows:
            shift = qp.G @ lin.u_flat - self._row_values
            np.add(self._row_lower, shift, out=qp.lower)
            np.add(self._row_upper, shift, out=qp.upper)

    def _deadline_solution(
        self,
        lin: Linearisation,
        stage: MPCStage,
        cost: float,
        candidates: tuple[FloatArray | None, FloatArray | None, FloatArray | None],
        warm_start: FloatArray,
    ) -> MPCSolution:
        """The solution of a solve cut short by its deadline (docs/mpc.md, "Deadline").

        The candidates: ``candidates`` (the SQP's current guess if a step was taken, the last
        iterate of a QP cut short, the last QP solution; None: absent) and ``warm_start`` (the
        initial plan), each clipped to the box. Of those that meet the hard rows
        (:meth:`_hard_violation`: the box, the first step's torque rows), the plan is the one
        that violates the force bound least (the force rows of family F, linearised at
        ``lin``, soft in the programme but a bound the fallback must keep; a violation within
        ``force_tolerance_N``, delta_f, counts as none), and of those the one of lowest model
        merit (:meth:`_model_merit`): a truncated QP's iterate can meet the hard rows and still
        be far from the soft ones (large slacks), the merit keeps the warm start then. When no
        such plan keeps the force bound, the braking plan (:meth:`braking_plan`) is a candidate
        too (it wins if it violates the bound less). The warm start is the plan when no
        candidate meets the hard rows (the torque generator then saturates at the limits,
        reported as ever); ``deadline_peak_force_N`` is :meth:`_near_peak_force` of the plan. The
        prediction is the guess's own if the plan is the guess of ``lin``, else linearised at
        it (as in RTI).
        """
        names = ("sqp_guess", "qp_iterate", "qp_solution", "warm_start", "braking")
        plans = (*candidates, warm_start, None)
        plan, name, best = warm_start, "warm_start", (np.inf, np.inf)
        tolerance = self.programme.force_tolerance_N
        for candidate, candidate_name in zip(plans, names, strict=True):
            if candidate_name == "braking" and best[0] > 0.0:
                # The last resort, only when no other plan keeps the force bound: on merit
                # alone it would win over every iterate with a soft row off (rho 1e6) and
                # stall the arm.
                candidate = self.braking_plan()
            if candidate is None or not np.all(np.isfinite(candidate)):
                continue
            # Inside the box exactly (a QP iterate may leave it by ProxSuite's tolerance).
            clipped = np.clip(candidate, self._box_lower, self._box_upper)
            if self._hard_violation(lin, clipped) > HARD_FEASIBILITY_TOL:
                continue
            force = self._force_violation(lin, clipped)
            key = (force if force > tolerance else 0.0, self._model_merit(lin, stage, clipped))
            if key < best:
                plan, name, best = clipped, candidate_name, key
        if np.array_equal(plan, lin.u_flat):
            solution = self._solution(lin, stage, cost)
        else:
            step = plan - lin.u_flat
            res = SoftQPResult(
                u=plan, row_slack=self._soft_violation(lin, plan), elastic=False,
                status="deadline", iterations=0, solve_time_ms=0.0,
            )  # fmt: skip
            solution = self._linearised_solution(lin, stage, res, step)
        # The next call starts from the furthest point this one reached (the truncated QP's
        # iterate, else the plan), so that a QP needing more than one budget's iterations gets
        # them over successive calls instead of restarting from the same warm start each time.
        progress = next((c for c in candidates if c is not None and np.all(np.isfinite(c))), plan)
        continuation = np.clip(progress, self._box_lower, self._box_upper).reshape(
            self.programme.control_horizon_steps, self.n
        )
        return replace(
            solution,
            deadline_plan=name,
            continuation_u=continuation,
            deadline_peak_force_N=self._near_peak_force(lin, plan),
        )

    def braking_plan(self) -> FloatArray:
        """The plan that brakes every joint to rest as fast as the box allows, rad/s^2,
        shape (N_c n,) (the U layout): ``u_k = clip(-dq_k / dt, box_k)``, ``dq_{k+1} = dq_k +
        dt u_k`` from the stage's ``dq0`` (Eq. 23's double integrator), then zero.

        A candidate of a solve cut short (:meth:`_deadline_solution`): it moves the tool no
        farther than its stopping distance, so that it keeps the force bound where a truncated
        QP iterate or a stale warm start would press on. The stage must be set.
        """
        dt = self.programme.prediction_dt_s
        n_c, n = self.programme.control_horizon_steps, self.n
        u = np.zeros((n_c, n))
        dq = np.array(self.predictor.dq0, dtype=np.float64)
        lower = self._box_lower.reshape(n_c, n)
        upper = self._box_upper.reshape(n_c, n)
        for k in range(n_c):
            np.clip(-dq / dt, lower[k], upper[k], out=u[k])
            dq += dt * u[k]
        return u.reshape(-1)

    def _force_violation(self, lin: Linearisation, plan: FloatArray) -> float:
        """Largest violation of the force rows (family F) by ``plan``, linearised at ``lin``,
        N (0 without force rows). The rows of ``lin`` must be in the buffers."""
        f = self._force_rows
        if not f.shape[0]:
            return 0.0
        values = self._rows_at(lin, plan, f)
        violation = row_violation(values, self._row_lower[f], self._row_upper[f])
        return float(np.max(violation, initial=0.0))

    def _near_peak_force(self, lin: Linearisation, plan: FloatArray) -> float:
        """The largest force ``plan`` predicts in its first prediction interval (grid point 1
        and the sub-steps inside it: what the closed loop runs before the next solve), from the
        force rows linearised at ``lin``, N (0 without force rows)."""
        f = self._near_force_rows
        if not f.shape[0]:
            return 0.0
        return max(0.0, float(np.max(self._rows_at(lin, plan, f))))

    def _soft_violation(self, lin: Linearisation, plan: FloatArray) -> FloatArray:
        """Violation of each soft row by ``plan`` (0 on the hard rows), linearised at ``lin``."""
        values = self._row_values + self.qp.G @ (plan - lin.u_flat)
        return np.where(self._soft, row_violation(values, self._row_lower, self._row_upper), 0.0)

    def _model_merit(self, lin: Linearisation, stage: MPCStage, plan: FloatArray) -> float:
        """The QP model of the L1 merit at ``plan``: Gauss-Newton cost + rho_r * soft violations."""
        soft = float(self._row_penalty @ self._soft_violation(lin, plan))
        return self._model_cost(lin, stage, plan) + soft

    def _hard_violation(self, lin: Linearisation, plan: FloatArray) -> float:
        """Largest violation of the box and the hard rows by ``plan``, linearised at ``lin``.

        Row units (rad/s^2, N m, N); exact for the box and the first step's torque rows (linear
        in U), first order for hard force rows. The rows of ``lin`` must be in the buffers
        (:meth:`_merit`).
        """
        worst = float(np.max(row_violation(plan, self._box_lower, self._box_upper), initial=0.0))
        h = self._hard_rows
        if h.shape[0]:
            viol = row_violation(
                self._rows_at(lin, plan, h), self._row_lower[h], self._row_upper[h]
            )
            worst = max(worst, float(np.max(viol, initial=0.0)))
        return worst

    def _rows_at(self, lin: Linearisation, plan: FloatArray, rows: NDArray[np.intp]) -> FloatArray:
        """The values of ``rows`` at ``plan``, linearised at ``lin`` (row units; the rows of
        ``lin`` must be in the buffers)."""
        return self._row_values[rows] + self.qp.G[rows] @ (plan - lin.u_flat)

    def _family_max(self, per_row: FloatArray) -> dict[str, float]:
        """Largest value of ``per_row`` over each family's soft rows."""
        return {family: float(per_row[idx].max()) for family, idx in self._soft_rows_by_family}

    def _active_slacks(self, res: Any) -> dict[str, float]:
        """Largest slack of each family in the QP solution ``res`` (0 for a hard-stage one)."""
        if not res.row_slack.any():
            return dict(self._no_slacks)
        return self._family_max(res.row_slack)

    def _solution(self, lin: Linearisation, stage: MPCStage, cost: float) -> MPCSolution:
        viol = row_violation(self._row_values, self._row_lower, self._row_upper)
        return MPCSolution(
            u=lin.u_flat.reshape(self.programme.control_horizon_steps, self.n).copy(),
            q_pred=lin.q.copy(),
            dq_pred=lin.dq.copy(),
            s_pred=lin.s.copy(),
            force_pred=lin.force_N.copy(),
            torque_pred=lin.tau.copy(),
            force_substep_pred=lin.substep_force_N.copy(),
            status="",
            converged=False,
            sqp_iterations=0,
            qp_iterations=0,
            active_slacks=self._family_max(viol),
            cost=cost,
            solve_time_ms=0.0,
        )

    def _linearised_solution(
        self,
        lin: Linearisation,
        stage: MPCStage,
        res: Any,
        step: FloatArray,
        *,
        status: str = "rti",
        sqp_iterations: int = 1,
        qp_iterations: int = 0,
        qp_solve_time_ms: float = 0.0,
        start: float | None = None,
    ) -> MPCSolution:
        """Solution at the QP's plan with the prediction linearised at the guess of ``lin``.

        ``q`` and ``dq`` are exact (Eq. 23 is linear in U, :func:`predict_states`); ``s``, ``F``
        and ``tau`` are first order in ``step``. Every array is new (nothing aliases a buffer);
        ``solve_time_ms`` is measured from ``start`` (0 without it).
        """
        p = self.predictor
        n_c = self.programme.control_horizon_steps
        u = res.u
        q, dq = predict_states(p.q0, p.dq0, u, p.matrices)  # Eq. 23
        s_pred = lin.ds_du @ step
        s_pred += lin.s
        tau = lin.dtau_du @ step
        tau += lin.tau
        k = lin.contact_stiffness_N_per_m
        if lin.has_force_model:
            force = lin.dphi_du @ step
            force += lin.phi
            np.maximum(force, 0.0, out=force)
            force *= k
            force_sub = lin.substep_dphi_du @ step
            force_sub += lin.substep_phi
            np.maximum(force_sub, 0.0, out=force_sub)
            force_sub *= k
        else:
            force = np.zeros_like(lin.force_N)
            force_sub = np.zeros_like(lin.substep_force_N)
        cost = self._model_cost(lin, stage, u)
        active = self._active_slacks(res)
        elapsed_ms = 0.0 if start is None else 1e3 * (time.perf_counter() - start)
        return MPCSolution(
            u=u.reshape(n_c, self.n),
            q_pred=q,
            dq_pred=dq,
            s_pred=s_pred,
            force_pred=force,
            torque_pred=tau,
            force_substep_pred=force_sub,
            status=status,
            converged=True,
            sqp_iterations=sqp_iterations,
            qp_iterations=qp_iterations,
            active_slacks=active,
            cost=cost,
            solve_time_ms=elapsed_ms,
            qp_solve_time_ms=qp_solve_time_ms,
        )
