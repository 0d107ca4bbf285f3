"""Peer comparison (issue 10): vampc's MPC step against mim-solvers CSQP and Crocoddyl BoxFDDP.

Runs in its own virtual environment (benchmarks/peers/README.md: Crocoddyl 3.2.1 needs
Pinocchio 4.0.x, the main environment has 4.1), never in CI.

For each case (shipped scenario x horizon N):

1. a reference closed loop of the scenario's ``proposed`` controller with ``horizon_steps = N``
   (the other parameters the scenario's), recording every MPC step (stage, warm start, state)
   through the controller's ``on_step`` hook, as ``vampc bench`` does;
2. on the recorded steps, in this process, each solver is replayed ``--repeats`` times (each
   replay from a reset solver, warm-started along the sequence from its own previous solution),
   keeping each step's fastest time:

   - ``vampc_rti``: ``SQPSolver.solve(stage, guess)`` with the recorded warm starts (the shipped
     ``rti`` mode, one QP; linearisation included), and ``vampc_rti_qp_only`` its time inside
     ProxSuite (``MPCSolution.qp_solve_time_ms``);
   - ``vampc_sqp``: the same steps with the SQP iterated to its tolerance;
   - ``vampc_rti_nc_eq_n`` (when N_c < N): the RTI step with ``control_horizon_steps = N`` (as
     many free inputs as the peers have), warm-started by ``shift_plan`` of its own plans;
   - ``csqp_1iter`` / ``csqp_converged``: mim-solvers CSQP, one SQP iteration / iterated to its
     KKT tolerance, on the Crocoddyl problem below; ``csqp_1iter_accel`` the same with the joint
     acceleration box as extra constraint rows (vampc's hard family A);
   - ``boxfddp_1iter``: Crocoddyl BoxFDDP, one iteration, the same problem with the torque box as
     control bounds (BoxFDDP has no state constraints).

The peer problem (:func:`build_peer_problem`): the scenario's Pinocchio model, torque-driven
free forward dynamics (``DifferentialActionModelFreeFwdDynamics`` + ``IntegratedActionModelEuler``,
N nodes of ``prediction_dt_s``), end-effector tracking of the desired path at each node (a
frame-translation residual for a single feature point, frame placement for several: the closest
analogue of vampc's image error), a torque regularisation about gravity
(``ResidualModelControlGrav``), torque bounds ``|tau| <= tau_max - torque_margin_Nm`` and the
joint position and velocity box (CSQP constraint rows; BoxFDDP control bounds only). It is a
simpler programme than vampc's: no camera projection, no contact model or force rows, no
terminal image rows, no image bounds, and (except ``csqp_1iter_accel``) no acceleration box;
vampc's torque rows are the inverse dynamics of its acceleration inputs (with contact force),
the peers' torques are the inputs themselves. The peers' warm start is their previous solution
shifted by the elapsed time (the same area-preserving shift as vampc's ``shift_plan`` for the
controls, linear interpolation for the states), first state replaced by the measured one.

Writes ``peers.json`` and ``peers.md`` (median / p95 / max per solver and case, the machine) into
``--out`` (default benchmarks/results).

Usage::

    /tmp/peers_venv/bin/python benchmarks/peers/compare.py --repeats 5
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path
from typing import Any

# Crocoddyl and Pinocchio before mim-solvers: its extension needs their Boost libraries loaded.
import crocoddyl
import numpy as np
import pinocchio as pin

import mim_solvers  # isort: skip

import vampc
from vampc.cli.bench import machine_info
from vampc.controllers.mpc.controller import (
    MPCController,
    MPCControllerParams,
    MPCStep,
    make_solver,
)
from vampc.controllers.mpc.problem import MPCStage, shift_plan
from vampc.sim.loop import controller_context

__all__ = ["PeerProblem", "build_peer_problem", "main", "run_case"]

FloatArray = np.ndarray

#: Default cases, "scenario:N". ur5_table:20 is left out: vampc's RTI step takes seconds there
#: (ProxSuite on the dense QP of the 20-step UR5 programme; benchmarks/peers/README.md).
CASES = ("two_link_paper:6", "two_link_paper:20", "ur5_table:6")
RESULTS_DIR = Path(__file__).resolve().parent.parent / "results"

#: Weight of the end-effector tracking residual, 1/m^2 (placement: 1/m^2 and 1/rad^2).
TRACKING_WEIGHT = 1.0e4
#: Weight of the torque regularisation about gravity, 1/(N m)^2.
TORQUE_WEIGHT = 1.0e-2
#: CSQP KKT tolerance of the converged runs (the mim-solvers examples' value).
CSQP_TERMINATION_TOLERANCE = 1.0e-4
#: Iteration cap of the converged runs.
MAX_ITERATIONS = 50

SOLVER_LABELS = {
    "vampc_rti": "vampc RTI step (SQPSolver.solve, 1 QP)",
    "vampc_rti_qp_only": "  of which inside ProxSuite (qp_solve_time_ms)",
    "vampc_rti_nc_eq_n": "vampc RTI step, N_c = N",
    "vampc_sqp": "vampc SQP to tolerance",
    "csqp_1iter": "mim-solvers CSQP, 1 iteration",
    "csqp_1iter_accel": "mim-solvers CSQP, 1 iteration, + acceleration box",
    "csqp_converged": "mim-solvers CSQP to tolerance",
    "boxfddp_1iter": "Crocoddyl BoxFDDP, 1 iteration",
}


def _stats(values: Sequence[float]) -> dict[str, float]:
    arr = np.asarray(values, dtype=float)
    return {
        "median": float(np.median(arr)),
        "p95": float(np.percentile(arr, 95)),
        "max": float(arr.max()),
        "mean": float(arr.mean()),
        "count": int(arr.size),
    }


@dataclass
class _Recorder:
    """``on_step`` hook: each MPC step's stage and warm start (as ``vampc bench`` records)."""

    steps: list[tuple[MPCStage, FloatArray | None]] = field(default_factory=list)

    def __call__(self, step: MPCStep) -> None:
        guess = None if step.initial_guess is None else np.array(step.initial_guess)
        self.steps.append((step.stage, guess))


# ------------------------------------------------------------------------------ vampc side


def _replay_vampc(
    solver: Any, steps: list[tuple[MPCStage, FloatArray | None]], repeats: int
) -> tuple[FloatArray, FloatArray, list[int]]:
    """Fastest wall time and ProxSuite time per step, ms, and the SQP iterations (last replay)."""
    wall = np.full(len(steps), np.inf)
    qp = np.full(len(steps), np.inf)
    iterations: list[int] = []
    for _ in range(repeats):
        solver.reset()
        iterations = []
        for i, (stage, guess) in enumerate(steps):
            t0 = time.perf_counter()
            sol = solver.solve(stage, guess)
            wall[i] = min(wall[i], 1e3 * (time.perf_counter() - t0))
            qp[i] = min(qp[i], sol.qp_solve_time_ms)
            iterations.append(sol.sqp_iterations)
    return wall, qp, iterations


def _replay_vampc_own_warm_start(
    solver: Any, steps: list[tuple[MPCStage, FloatArray | None]], dt_s: float, repeats: int
) -> FloatArray:
    """Fastest wall time per step, ms, warm-started by ``shift_plan`` of the solver's own plans."""
    wall = np.full(len(steps), np.inf)
    for _ in range(repeats):
        solver.reset()
        previous: tuple[FloatArray, float] | None = None
        for i, (stage, _guess) in enumerate(steps):
            guess = (
                None if previous is None else shift_plan(previous[0], stage.t_s - previous[1], dt_s)
            )
            t0 = time.perf_counter()
            sol = solver.solve(stage, guess)
            wall[i] = min(wall[i], 1e3 * (time.perf_counter() - t0))
            previous = (sol.u, stage.t_s)
    return wall


# ------------------------------------------------------------------------------ peer side


@dataclass
class PeerProblem:
    """A Crocoddyl shooting problem of a scenario and the handles to update it per MPC step.

    Attributes:
        problem: The shooting problem (N running nodes of ``dt_s`` and a terminal node).
        tracking: The tracking residual of each node (N + 1), to move its reference.
        placement: Whether the tracking residuals are frame placements (else translations).
        dt_s: Node duration, s.
    """

    problem: crocoddyl.ShootingProblem
    tracking: list[Any]
    placement: bool
    dt_s: float

    def set_stage(self, scenario: vampc.Scenario, t_s: float, x0: FloatArray) -> None:
        """Initial state ``x0`` and the desired path at ``t_s + k dt`` for node k."""
        self.problem.x0 = x0
        path = scenario.path_reference
        for k, residual in enumerate(self.tracking):
            t = t_s + k * self.dt_s
            if self.placement:
                residual.reference = pin.SE3(path.pose(t))
            else:
                residual.reference = path.position(t)


def build_peer_problem(
    scenario: vampc.Scenario,
    params: MPCControllerParams,
    *,
    constraint_rows: bool,
    acceleration_rows: bool = False,
    tracking_weight: float = TRACKING_WEIGHT,
    torque_weight: float = TORQUE_WEIGHT,
) -> PeerProblem:
    """The Crocoddyl problem of the peers (see the module docstring).

    Args:
        scenario: The scenario (its robot model, limits, path).
        params: The vampc controller parameters (``horizon_steps``, ``prediction_dt_s``,
            ``torque_margin_Nm``).
        constraint_rows: Torque and state boxes as constraint rows (CSQP); else none.
        acceleration_rows: Also the joint acceleration box as constraint rows.
        tracking_weight: Weight of the tracking residual, 1/m^2.
        torque_weight: Weight of the torque regularisation, 1/(N m)^2.

    Returns:
        The problem; the torque box is also set as control bounds (``u_lb``, ``u_ub``, read by
        BoxFDDP).
    """
    context = controller_context(scenario)
    robot = context.robot  # the controller's model (scenario.controller_robot)
    model = robot.model
    state = crocoddyl.StateMultibody(model)
    actuation = crocoddyl.ActuationModelFull(state)
    nu = actuation.nu
    frame_id = model.getFrameId(scenario.point_features.frame)
    placement = scenario.point_features.n_points > 1
    torque = np.asarray(context.torque_limit_Nm) - params.torque_margin_Nm
    x_upper = np.concatenate([context.position_upper_rad, context.velocity_limit_rad_s])
    x_lower = np.concatenate([context.position_lower_rad, -context.velocity_limit_rad_s])
    acceleration = np.asarray(context.acceleration_limit_rad_s2)
    dt = params.prediction_dt_s
    x_zero = np.zeros(state.nx)
    tracking: list[Any] = []

    def node(terminal: bool) -> crocoddyl.IntegratedActionModelEuler:
        if placement:
            identity = pin.SE3.Identity()
            residual = crocoddyl.ResidualModelFramePlacement(state, frame_id, identity, nu)
        else:
            residual = crocoddyl.ResidualModelFrameTranslation(state, frame_id, np.zeros(3), nu)
        tracking.append(residual)
        costs = crocoddyl.CostModelSum(state, nu)
        costs.addCost("track", crocoddyl.CostModelResidual(state, residual), tracking_weight)
        if not terminal:
            reg = crocoddyl.ResidualModelControlGrav(state, nu)
            costs.addCost("torque_reg", crocoddyl.CostModelResidual(state, reg), torque_weight)
        constraints = crocoddyl.ConstraintModelManager(state, nu)
        if constraint_rows:
            box = crocoddyl.ResidualModelState(state, x_zero, nu)
            constraints.addConstraint(
                "state_box", crocoddyl.ConstraintModelResidual(state, box, x_lower, x_upper)
            )
            if not terminal:
                u = crocoddyl.ResidualModelControl(state, nu)
                constraints.addConstraint(
                    "torque_box", crocoddyl.ConstraintModelResidual(state, u, -torque, torque)
                )
            if acceleration_rows and not terminal:
                a = crocoddyl.ResidualModelJointAcceleration(state, nu)
                constraints.addConstraint(
                    "acceleration_box",
                    crocoddyl.ConstraintModelResidual(state, a, -acceleration, acceleration),
                )
        dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs, constraints)
        iam = crocoddyl.IntegratedActionModelEuler(dam, 0.0 if terminal else dt)
        if not terminal:
            iam.u_lb = -torque
            iam.u_ub = torque
        return iam

    running = [node(terminal=False) for _ in range(params.horizon_steps)]
    terminal = node(terminal=True)
    x0 = np.concatenate([scenario.initial_q, scenario.initial_dq])
    problem = crocoddyl.ShootingProblem(x0, running, terminal)
    # One thread, as vampc: Crocoddyl's default of 2 OpenMP threads on a loaded 2-core machine
    # stalls calls by hundreds of ms whenever one of them is descheduled.
    problem.nthreads = 1
    return PeerProblem(problem=problem, tracking=tracking, placement=placement, dt_s=dt)


def _shift(values: list[FloatArray], delta: float) -> list[FloatArray]:
    """``values`` moved earlier by ``delta`` nodes, the last one held.

    ``(1 - f) v_j + f v_{j+1}`` with ``j = k + floor(delta)``, ``f`` the fraction: for the
    controls the area-preserving shift of ``shift_plan``, for the states the linear
    interpolation between the nodes.
    """
    n = len(values)
    whole = math.floor(delta)
    frac = delta - whole
    out = []
    for k in range(n):
        j0 = min(k + whole, n - 1)
        j1 = min(k + whole + 1, n - 1)
        out.append((1.0 - frac) * values[j0] + frac * values[j1])
    return out


def _replay_peer(
    make: Callable[[], tuple[PeerProblem, Any]],
    scenario: vampc.Scenario,
    steps: list[tuple[MPCStage, FloatArray | None]],
    max_iterations: int,
    repeats: int,
) -> tuple[FloatArray, list[int], list[bool]]:
    """Fastest wall time of ``solver.solve`` per step, ms; iterations and convergence (last)."""
    wall = np.full(len(steps), np.inf)
    iterations: list[int] = []
    converged: list[bool] = []
    for _ in range(repeats):
        peer, solver = make()  # a fresh solver per replay (no state kept between replays)
        problem = peer.problem
        previous: tuple[list[FloatArray], list[FloatArray], float] | None = None
        iterations, converged = [], []
        for i, (stage, _guess) in enumerate(steps):
            x0 = np.concatenate([stage.q0, stage.dq0])
            peer.set_stage(scenario, stage.t_s, x0)
            if previous is None:
                xs = [x0.copy() for _ in range(problem.T + 1)]
                us = list(problem.quasiStatic(xs[:-1]))
            else:
                delta = (stage.t_s - previous[2]) / peer.dt_s
                xs = _shift(previous[0], delta)
                us = _shift(previous[1], delta)
                xs[0] = x0
            t0 = time.perf_counter()
            ok = solver.solve(xs, us, max_iterations, False)
            wall[i] = min(wall[i], 1e3 * (time.perf_counter() - t0))
            previous = (
                [np.array(x) for x in solver.xs],
                [np.array(u) for u in solver.us],
                stage.t_s,
            )
            iterations.append(int(solver.iter))
            converged.append(bool(ok))
    return wall, iterations, converged


def _csqp_factory(
    scenario: vampc.Scenario, params: MPCControllerParams, *, acceleration_rows: bool, tol: float
) -> Callable[[], tuple[PeerProblem, Any]]:
    def make() -> tuple[PeerProblem, Any]:
        peer = build_peer_problem(
            scenario, params, constraint_rows=True, acceleration_rows=acceleration_rows
        )
        solver = mim_solvers.SolverCSQP(peer.problem)
        solver.termination_tolerance = tol
        return peer, solver

    return make


def _boxfddp_factory(
    scenario: vampc.Scenario, params: MPCControllerParams
) -> Callable[[], tuple[PeerProblem, Any]]:
    def make() -> tuple[PeerProblem, Any]:
        peer = build_peer_problem(scenario, params, constraint_rows=False)
        return peer, crocoddyl.SolverBoxFDDP(peer.problem)

    return make


# ------------------------------------------------------------------------------ one case


def run_case(
    name: str,
    horizon_steps: int,
    repeats: int,
    duration_s: float | None = None,
    *,
    sqp: bool = True,
) -> dict[str, Any]:
    """Time every solver on the MPC steps of one scenario at one horizon (module docstring).

    Args:
        name: Shipped scenario name.
        horizon_steps: N.
        repeats: Replays per solver (each step's fastest kept).
        duration_s: Simulated duration of the reference loop, s (default: the scenario's).
        sqp: Also the solvers iterated to convergence (``vampc_sqp``, ``csqp_converged``).
    """
    scenario = vampc.load_scenario(name)
    ctrl = vampc.build_controller(scenario, "proposed", {"horizon_steps": horizon_steps})
    assert isinstance(ctrl, MPCController)
    recorder = _Recorder()
    ctrl.on_step = recorder
    t0 = time.perf_counter()
    vampc.simulate(scenario, ctrl, duration_s=duration_s)
    loop_s = time.perf_counter() - t0
    steps = recorder.steps
    params: MPCControllerParams = ctrl.params
    context = controller_context(scenario)
    times: dict[str, dict[str, float]] = {}
    iterations: dict[str, dict[str, float]] = {}

    replay_s: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(key: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        replay_s[key] = now - clock
        clock = now

    rti_params = replace(params, solver="proxsuite", sqp=replace(params.sqp, mode="rti"))
    wall, qp, _ = _replay_vampc(make_solver(context, ctrl.programme, rti_params), steps, repeats)
    times["vampc_rti"] = _stats(wall)
    times["vampc_rti_qp_only"] = _stats(qp)
    lap("vampc_rti")
    if params.control_horizon_steps < horizon_steps:
        full = replace(rti_params, control_horizon_steps=horizon_steps)
        solver = make_solver(context, full.programme(torque_and_force=True), full)
        wall = _replay_vampc_own_warm_start(solver, steps, params.prediction_dt_s, repeats)
        times["vampc_rti_nc_eq_n"] = _stats(wall)
        lap("vampc_rti_nc_eq_n")
    if sqp:
        sqp_params = replace(rti_params, sqp=replace(params.sqp, mode="sqp"))
        solver = make_solver(context, ctrl.programme, sqp_params)
        wall, _, its = _replay_vampc(solver, steps, repeats)
        times["vampc_sqp"] = _stats(wall)
        iterations["vampc_sqp"] = _stats(its)
        lap("vampc_sqp")

    tol = CSQP_TERMINATION_TOLERANCE
    peers: dict[str, tuple[Callable[[], tuple[PeerProblem, Any]], int]] = {
        "csqp_1iter": (_csqp_factory(scenario, params, acceleration_rows=False, tol=tol), 1),
        "csqp_1iter_accel": (_csqp_factory(scenario, params, acceleration_rows=True, tol=tol), 1),
        "boxfddp_1iter": (_boxfddp_factory(scenario, params), 1),
    }
    if sqp:
        peers["csqp_converged"] = (
            _csqp_factory(scenario, params, acceleration_rows=False, tol=tol),
            MAX_ITERATIONS,
        )
    converged_share: dict[str, float] = {}
    for key, (make, max_it) in peers.items():
        wall, its, conv = _replay_peer(make, scenario, steps, max_it, repeats)
        times[key] = _stats(wall)
        if max_it > 1:
            iterations[key] = _stats(its)
            converged_share[key] = float(np.mean(conv))
        lap(key)
    return {
        "scenario": name,
        "horizon_steps": horizon_steps,
        "control_horizon_steps": params.control_horizon_steps,
        "prediction_dt_s": params.prediction_dt_s,
        "n_joints": scenario.robot.n,
        "mpc_steps": len(steps),
        "reference_loop_wall_s": loop_s,
        "tracking_residual": "frame placement"
        if scenario.point_features.n_points > 1
        else "frame translation",
        "step_ms": times,
        "iterations": iterations,
        "peer_converged_share": converged_share,
        "replay_wall_s": replay_s,
    }


# ------------------------------------------------------------------------------ output

DIFFERENCES = (
    "vampc's programme: decision variables the joint accelerations of N_c = 5 steps (N_c = N in "
    "vampc_rti_nc_eq_n), condensed exact double-integrator prediction; cost = image-feature error "
    "(camera projection of the tool points, px) + acceleration regularisation; rows: hard "
    "acceleration box, torque rows (inverse dynamics M u + C dq + G + J^T F with the predicted "
    "contact force, step 0 hard, later soft), soft image bounds, soft force rows at the grid and "
    "force sub-steps (contact model), soft terminal image rows, soft joint position and velocity "
    "rows; L1 slacks; one dense ProxSuite QP per iteration.",
    "Peer programme (Crocoddyl): torque inputs at all N nodes and the states as decision "
    "variables (multiple shooting), free forward dynamics (ABA) with explicit Euler steps of dt; "
    "cost = end-effector tracking of the desired path in Cartesian space (translation for one "
    "feature point, placement for several) + torque regularisation about gravity; rows: torque "
    "box and joint position/velocity box (CSQP), torque box as control bounds only (BoxFDDP); "
    "csqp_1iter_accel adds the joint acceleration box. No camera, no image rows, no contact or "
    "force rows, no terminal rows, no slacks.",
    "Same: the robot model, N and dt, the MPC states (q, dq) and times of vampc's reference "
    "closed loop, the torque limits and margin, the joint limits, warm starts from the "
    "solver's own previous solution shifted by the elapsed time (vampc_rti and vampc_sqp: the "
    "recorded warm starts of the closed loop, i.e. vampc's own), timing of the solve call only "
    "(stage/references built beforehand), best of the repeats per step, one process.",
)


def _markdown(result: dict[str, Any]) -> str:
    machine = result["machine"]
    lines = [
        "# Peer comparison: vampc MPC step vs mim-solvers CSQP and Crocoddyl BoxFDDP",
        "",
        f"Command: `{result['command']}`. Best of {result['repeats']} replays per MPC step, ms.",
        "",
        f"Machine: {machine['cpu']}, {machine['logical_cpus']} CPUs, load average "
        f"{machine['load_average_1_5_15min']} (at the end); pinocchio {machine['pinocchio']}, "
        f"proxsuite {machine['proxsuite']}, crocoddyl {machine['crocoddyl']}, "
        f"mim-solvers {machine['mim_solvers']}, numpy {machine['numpy']}.",
        "",
        "| scenario | N | solver | median | p95 | max | iterations (median / max) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for case in result["cases"]:
        for key, s in case["step_ms"].items():
            it = case["iterations"].get(key)
            its = f"{it['median']:.0f} / {it['max']:.0f}" if it else ""
            share = case["peer_converged_share"].get(key)
            if share is not None:
                its += f" ({100 * share:.0f}% converged)"
            lines.append(
                f"| {case['scenario']} | {case['horizon_steps']} | {SOLVER_LABELS[key]} | "
                f"{s['median']:.3f} | {s['p95']:.3f} | {s['max']:.3f} | {its} |"
            )
    lines += ["", f"MPC steps per case: {', '.join(_steps_summary(result))}.", ""]
    lines += ["## What differs between the programmes", ""]
    lines += [f"- {text}" for text in DIFFERENCES]
    lines += [
        "",
        f"Peer settings: tracking weight {result['peer_settings']['tracking_weight']}, torque "
        f"weight {result['peer_settings']['torque_weight']}, CSQP defaults (eps_abs = eps_rel = "
        f"1e-4, max_qp_iters 1000) with termination_tolerance "
        f"{result['peer_settings']['csqp_termination_tolerance']}, converged runs capped at "
        f"{result['peer_settings']['max_iterations']} iterations.",
        "",
    ]
    return "\n".join(lines)


def _steps_summary(result: dict[str, Any]) -> list[str]:
    return [f"{c['scenario']} N={c['horizon_steps']}: {c['mpc_steps']}" for c in result["cases"]]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the comparison and write ``peers.json`` and ``peers.md``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--repeats", type=int, default=5, help="replays per solver (best kept)")
    parser.add_argument(
        "--cases",
        nargs="+",
        default=list(CASES),
        help="scenario:N pairs (default: %(default)s)",
    )
    parser.add_argument("--duration", type=float, default=None, help="simulated s per loop")
    parser.add_argument(
        "--no-converged", action="store_true", help="skip vampc_sqp and csqp_converged"
    )
    parser.add_argument("--out", type=Path, default=RESULTS_DIR)
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    cases = []
    start = time.perf_counter()
    for spec in args.cases:
        name, _, n_text = spec.partition(":")
        if not n_text.isdigit() or int(n_text) < 1:
            parser.error(f"a case is scenario:N with N >= 1, got {spec!r}")
        n = int(n_text)
        t0 = time.perf_counter()
        case = run_case(name, n, args.repeats, args.duration, sqp=not args.no_converged)
        cases.append(case)
        s = case["step_ms"]
        print(
            f"{name} N={n}: vampc RTI {s['vampc_rti']['median']:.3f} ms, CSQP 1 it "
            f"{s['csqp_1iter']['median']:.3f} ms, BoxFDDP 1 it "
            f"{s['boxfddp_1iter']['median']:.3f} ms (median; {time.perf_counter() - t0:.1f} s)",
            flush=True,
        )
    machine = machine_info()
    machine["crocoddyl"] = metadata.version("crocoddyl")
    machine["mim_solvers"] = metadata.version("mim-solvers")
    result = {
        "command": " ".join(
            ["python benchmarks/peers/compare.py", f"--repeats {args.repeats}"]
            + ([f"--duration {args.duration}"] if args.duration else [])
            + (["--cases", *args.cases] if args.cases != list(CASES) else [])
            + (["--no-converged"] if args.no_converged else [])
        ),
        "total_wall_s": time.perf_counter() - start,
        "repeats": args.repeats,
        "method": "best of the repeats per MPC step of the reference closed loop, wall ms of the "
        "solve call; see benchmarks/peers/README.md",
        "differences": list(DIFFERENCES),
        "peer_settings": {
            "tracking_weight": TRACKING_WEIGHT,
            "torque_weight": TORQUE_WEIGHT,
            "csqp_termination_tolerance": CSQP_TERMINATION_TOLERANCE,
            "max_iterations": MAX_ITERATIONS,
        },
        "cases": cases,
        "machine": machine,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "peers.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    (args.out / "peers.md").write_text(_markdown(result), encoding="utf-8")
    print(f"-> {args.out / 'peers.json'}, {args.out / 'peers.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
