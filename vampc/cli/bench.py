"""``vampc bench``: how fast the proposed MPC and the closed loop run, on this machine.

One run does, on one scenario (or on every shipped scenario with ``--all``):

1. the reference closed loop with the ``proposed`` controller (ProxSuite SQP): its real-time
   factor, and the wall time of every MPC control step inside the loop (building the stage and
   solving it), while recording each step's data (``MPCStage``), warm start and solution status
   through the controller's ``on_step`` hook (:class:`~vampc.controllers.mpc.controller.MPCStep`);
2. a replay of that same sequence of MPC steps through a fresh ProxSuite SQP solver,
   ``--repeats`` times, keeping each step's fastest time (the least disturbed by other work on a
   shared machine) and the fastest time of its bare ProxSuite solves
   (``MPCSolution.qp_solve_time_ms``: ``update`` + ``solve`` of every QP of the step);
3. the breakdown of the replayed step (below);
4. the same replay with the SQP iterated to its tolerance, when the controller runs RTI;
5. the same replay through the CasADi/IPOPT reference solver (once).

The solvers of the replays are the controller's own, selected through its parameters
(``solver``, ``sqp.mode``; :func:`~vampc.controllers.mpc.controller.make_solver`).
``--horizon-steps N`` overrides the controller's ``horizon_steps`` (and its
``control_horizon_steps``, keeping the scenario's gap ``N_p - N_c``, at least 1; or
``--control-horizon-steps``): the N = 20 variant of issue 10.

Every step distribution (ms) has ``median`` (p50), ``p95``, ``p99``, ``max``, ``mean`` and
``count``. The deadline is the controller's per-step budget ``sqp.deadline_ms`` (the MPC period
when it is None): ``deadline_misses`` counts the closed loop's MPC steps whose wall time exceeded
it, ``deadline_misses_replay`` the replayed steps whose fastest time did; ``deadline_events``
(and ``deadline_events_replay``, the largest count over the replays) the steps the solver cut
short at its budget (status ``"deadline"``). ``overhead_ratio`` is the median replayed step over
the median bare ProxSuite time of the same steps.

Breakdown (``breakdown``, for one SQP iteration: the whole step in RTI): a third pass through a
fresh solver solves each recorded step (so each QP is the one of the replay, with the same warm
start), then times, each the fastest of ``--repeats``, the solver's public pieces on that step:

- ``linearise``: ``predictor.set_stage`` and ``predictor.linearise`` at the step's guess;
- ``constraint_rows``: every constraint family's ``linearise`` at that linearisation;
- ``qp_build``: :meth:`~vampc.controllers.mpc.qp.SoftQP.solve` of the step's QP (left in the
  solver's QP buffers) outside ProxSuite: scaling the rows, filling ProxSuite's problem, the
  multiplier test;
- ``proxsuite``: the step's bare ProxSuite time (``bare_qp_ms``);
- ``other``: the rest of the replayed step (the Gauss-Newton Hessian and gradient, cost and
  violations, the solution's assembly, the Python in between).

Each piece's ``median_ms`` is its median over the steps and ``share`` that over the median
replayed step (``other`` is what is left; medians, not means, so that a step disturbed by other
work on the machine does not skew the shares). Nothing is patched: the pieces are called as the
solver calls them, on the same data.

Writes ``DIR/bench.json``: one scenario's result (``mpc_step_ms: {proxsuite: {...}, ipopt:
{...}}``, ``bare_qp_ms``, ``overhead_ratio``, ``deadline_misses``, ``breakdown``,
``closed_loop_realtime_factor``, ``controlled_stop`` (``{"time_s", "reason"}`` if the reference run
ended in the controlled stop, e.g. under a budget it cannot keep; else None), the targets of
issue 10 and the machine), or with ``--all``
``{"scenarios": {name: result, ...}, ...}``. ``--runs K`` runs each bench K times and writes the
median of every number over the runs (the targets are checked on the medians).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vampc._io import atomic_write_text
from vampc.cli.common import (
    EXIT_OK,
    RunFolder,
    add_command_parser,
    add_common_arguments,
    deferred_signals,
    json_text,
)

if TYPE_CHECKING:
    from vampc.controllers.mpc.controller import MPCController, MPCStep
    from vampc.controllers.mpc.sqp import SQPSolver
    from vampc.scenario.load import Scenario

__all__ = [
    "BREAKDOWN_PIECES",
    "HIGHER_IS_BETTER",
    "HORIZON_TARGETS",
    "TARGETS",
    "check_targets",
    "cmd_bench",
    "machine_info",
    "median_of_runs",
    "register",
    "run_bench",
    "run_bench_all",
]

FloatArray = NDArray[np.float64]

#: Targets of issue 10 (2-core machines, median of three bench runs), per scenario name, for the
#: scenario's own horizon. Steps: the replayed ProxSuite step (``mpc_step_ms.proxsuite``);
#: deadline misses: the closed loop's (``deadline_misses``).
TARGETS: dict[str, dict[str, float]] = {
    "two_link_paper": {
        "proxsuite_median_ms": 0.2,
        "proxsuite_p99_ms": 0.5,
        "proxsuite_max_ms": 2.0,
        "deadline_misses": 0,
        "overhead_ratio": 3.0,
        "speedup_vs_ipopt": 30.0,
        "closed_loop_realtime_factor": 25.0,
    },
    "ur5_table": {
        "proxsuite_median_ms": 0.5,
        "proxsuite_p99_ms": 2.0,
        "proxsuite_max_ms": 5.0,
        "deadline_misses": 0,
        "overhead_ratio": 3.0,
        "speedup_vs_ipopt": 50.0,
        "closed_loop_realtime_factor": 15.0,
    },
    "panda_eye_in_hand": {
        "proxsuite_median_ms": 0.6,
        "proxsuite_p99_ms": 2.0,
        "proxsuite_max_ms": 5.0,
        "deadline_misses": 0,
    },
}
#: Targets of any shipped scenario at a prediction horizon other than its own, per horizon N_p.
HORIZON_TARGETS: dict[int, dict[str, float]] = {
    20: {
        "proxsuite_median_ms": 1.0,
        "proxsuite_p99_ms": 3.0,
        "proxsuite_max_ms": 10.0,
        "deadline_misses": 0,
    },
}
#: Target keys met from above (the others from below).
HIGHER_IS_BETTER: frozenset[str] = frozenset({"speedup_vs_ipopt", "closed_loop_realtime_factor"})
#: The pieces of ``breakdown``, in the step's order (see the module docstring).
BREAKDOWN_PIECES: tuple[str, ...] = (
    "linearise",
    "constraint_rows",
    "qp_build",
    "proxsuite",
    "other",
)


def _stats(values_ms: Any) -> dict[str, float]:
    arr = np.asarray(values_ms, dtype=float)
    return {
        "median": float(np.median(arr)),
        "p95": float(np.percentile(arr, 95)),
        "p99": float(np.percentile(arr, 99)),
        "max": float(arr.max()),
        "mean": float(arr.mean()),
        "count": int(arr.size),
    }


def machine_info() -> dict[str, Any]:
    """What this machine is (for the record in bench.json)."""
    import casadi
    import pinocchio

    from vampc.controllers.mpc import qp  # imports ProxSuite with the build vampc uses

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {
        "cpu": cpu,
        "logical_cpus": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pinocchio": pinocchio.__version__,
        "proxsuite": getattr(qp.proxsuite, "__version__", "unknown"),
        "proxsuite_module": qp.PROXSUITE_MODULE,
        "casadi": getattr(casadi, "__version__", "unknown"),
        "load_average_1_5_15min": [round(x, 2) for x in load],
    }


@dataclass
class _StepRecorder:
    """The ``on_step`` hook of the timed controller: each MPC step's stage, guess, time, status."""

    calls: list[tuple[Any, Any]] = field(default_factory=list)
    wall_times_ms: list[float] = field(default_factory=list)
    statuses: list[str] = field(default_factory=list)

    def __call__(self, step: MPCStep) -> None:
        guess = None if step.initial_guess is None else np.array(step.initial_guess)
        self.calls.append((step.stage, guess))
        self.wall_times_ms.append(step.wall_time_ms)
        self.statuses.append(step.solution.status)


@dataclass
class _Replay:
    """Per-step results of one replay: wall time, bare ProxSuite time (ms) and status."""

    step_ms: list[float]
    bare_ms: list[float]
    statuses: list[str]


def _replay(solver: Any, calls: list[tuple[Any, Any]]) -> _Replay:
    """Solve the recorded sequence (solver reset first), timing each solve."""
    solver.reset()
    out = _Replay([], [], [])
    for stage, guess in calls:
        t0 = time.perf_counter()
        solution = solver.solve(stage, guess)
        out.step_ms.append(1e3 * (time.perf_counter() - t0))
        out.bare_ms.append(solution.qp_solve_time_ms)
        out.statuses.append(solution.status)
    return out


def _best_of(repeats: int, fn: Callable[[], float | None]) -> float:
    """Fastest of ``repeats`` calls of ``fn``, ms (``fn`` returns its own time, or None)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        own = fn()
        best = min(best, 1e3 * (time.perf_counter() - t0) if own is None else own)
    return float(best)


def _breakdown(
    solver: SQPSolver,
    calls: list[tuple[Any, Any]],
    step_ms: FloatArray,
    bare_ms: FloatArray,
    repeats: int,
) -> dict[str, dict[str, float]]:
    """Time the solver's public pieces on each recorded step (module docstring, "Breakdown").

    Args:
        solver: A fresh ProxSuite SQP solver of the controller's programme and settings.
        calls: The recorded steps (stage, warm start).
        step_ms: The replay's fastest time of each step, ms.
        bare_ms: The replay's fastest bare ProxSuite time of each step, ms.
        repeats: Calls of each piece (the fastest is kept).
    """
    solver.reset()
    p, qp = solver.predictor, solver.qp
    lin = p.allocate()
    timed: dict[str, list[float]] = {"linearise": [], "constraint_rows": [], "qp_build": []}
    rows = [c for c in solver.constraints if c.n_rows]
    for stage, guess in calls:
        solver.solve(stage, guess)  # the replay's QP (same warm start), left in solver.qp
        u = np.zeros(solver.n_u) if guess is None else np.asarray(guess, float).reshape(-1)
        if not np.all(np.isfinite(u)):
            u = np.zeros(solver.n_u)
        u = np.clip(u, qp.box_lower, qp.box_upper)  # the solver starts inside the box

        def linearise(stage: Any = stage, u: FloatArray = u) -> None:
            p.set_stage(stage)
            p.linearise(u, lin)

        def constraint_rows(stage: Any = stage) -> None:
            for c in rows:
                c.linearise(lin, stage)

        def qp_build(u: FloatArray = u) -> float:
            t0 = time.perf_counter()
            res = qp.solve(initial_u=u)
            return max(1e3 * (time.perf_counter() - t0) - res.solve_time_ms, 0.0)

        timed["linearise"].append(_best_of(repeats, linearise))
        timed["constraint_rows"].append(_best_of(repeats, constraint_rows))
        timed["qp_build"].append(_best_of(repeats, qp_build))
    medians = {name: float(np.median(values)) for name, values in timed.items()}
    medians["proxsuite"] = float(np.median(bare_ms))
    step = float(np.median(step_ms))
    medians["other"] = max(step - sum(medians.values()), 0.0)
    return {
        name: {"median_ms": medians[name], "share": medians[name] / step if step > 0 else 0.0}
        for name in BREAKDOWN_PIECES
    }


def _check_counts(**options: int | None) -> None:
    """Refuse an option value below 1 (keyword: the option's name with ``_`` for ``-``)."""
    from vampc.errors import ConfigError

    for name, value in options.items():
        if value is not None and value < 1:
            option = "--" + name.replace("_", "-")
            raise ConfigError(f"{option} must be an integer >= 1, got {value}")


def _deadline_ms(ctrl: MPCController) -> tuple[float, str]:
    """The per-step budget the steps are checked against, ms, and where it comes from."""
    budget = ctrl.params.sqp.deadline_ms
    if budget is None:
        return 1e3 / ctrl.params.rate_Hz, "MPC period (sqp.deadline_ms is null)"
    return float(budget), "sqp.deadline_ms"


def _horizon_overrides(
    ctrl: MPCController, horizon_steps: int | None, control_horizon_steps: int | None
) -> dict[str, int]:
    """Controller parameter overrides of ``--horizon-steps`` / ``--control-horizon-steps``."""
    from vampc.errors import ConfigError

    params = ctrl.params
    overrides: dict[str, int] = {}
    n_p = params.horizon_steps if horizon_steps is None else horizon_steps
    if control_horizon_steps is None:
        gap = params.horizon_steps - params.control_horizon_steps
        n_c = max(1, n_p - gap) if horizon_steps is not None else params.control_horizon_steps
    else:
        n_c = control_horizon_steps
    if n_c > n_p:
        raise ConfigError(
            f"--control-horizon-steps must not exceed the horizon N_p = {n_p}, got {n_c}"
        )
    if n_p != params.horizon_steps:
        overrides["horizon_steps"] = n_p
    if n_c != params.control_horizon_steps:
        overrides["control_horizon_steps"] = n_c
    return overrides


def run_bench(
    scenario: Scenario | str | Path | None = None,
    *,
    repeats: int = 3,
    ipopt: bool = True,
    sqp_converged: bool = True,
    controller: str = "proposed",
    duration_s: float | None = None,
    horizon_steps: int | None = None,
    control_horizon_steps: int | None = None,
) -> dict[str, Any]:
    """Run the benchmark on one scenario and return its result (module docstring).

    Args:
        scenario: A loaded scenario, or a scenario file or shipped name (default: the two-link
            paper scenario).
        repeats: Replays of the ProxSuite sequence (each step's fastest time is kept), and
            repeats of each piece of the breakdown.
        ipopt: Also replay the sequence through IPOPT.
        sqp_converged: Also replay it with the SQP iterated to tolerance (when the controller
            runs RTI).
        controller: The MPC controller to time (``proposed`` or ``classical``).
        duration_s: Simulated duration of the reference run, s (default: the scenario's).
        horizon_steps: Override of the controller's prediction horizon N_p (default: the
            scenario's).
        control_horizon_steps: Override of the control horizon N_c (default: the scenario's, or
            with ``horizon_steps`` the scenario's gap ``N_p - N_c`` kept, at least 1).

    Raises:
        ConfigError: On a bad ``repeats`` or horizon, or a controller without an MPC solver.
    """
    from vampc.controllers.mpc.controller import MPCController, make_solver
    from vampc.controllers.mpc.sqp import SQPSolver
    from vampc.errors import ConfigError
    from vampc.scenario.load import Scenario, load_scenario
    from vampc.sim.loop import build_controller, controller_context, simulate

    _check_counts(
        repeats=repeats, horizon_steps=horizon_steps, control_horizon_steps=control_horizon_steps
    )
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    ctrl = build_controller(scenario, controller)
    if not isinstance(ctrl, MPCController):
        raise ConfigError(
            f"controller '{controller}' has no MPC solver to time; use proposed or classical"
        )
    overrides = _horizon_overrides(ctrl, horizon_steps, control_horizon_steps)
    if overrides:
        ctrl = build_controller(scenario, controller, overrides)
        assert isinstance(ctrl, MPCController)
    deadline_ms, deadline_source = _deadline_ms(ctrl)
    recorder = _StepRecorder()
    ctrl.on_step = recorder
    log = simulate(scenario, ctrl, duration_s=duration_s)
    duration = float(log.t_s[-1] - log.t_s[0])
    rtf = duration / log.wall_time_s

    context = controller_context(scenario)
    params = ctrl.params
    proxsuite_params = replace(params, solver="proxsuite")
    proxsuite_solver = make_solver(context, ctrl.programme, proxsuite_params)
    n_calls = len(recorder.calls)
    per_call = np.full(n_calls, np.inf)
    bare = np.full(n_calls, np.inf)
    replay_events = 0
    for _ in range(repeats):
        replay = _replay(proxsuite_solver, recorder.calls)
        per_call = np.minimum(per_call, replay.step_ms)
        bare = np.minimum(bare, replay.bare_ms)
        replay_events = max(replay_events, replay.statuses.count("deadline"))
    step = _stats(per_call)
    bare_stats = _stats(bare)
    breakdown_solver = make_solver(context, ctrl.programme, proxsuite_params)
    assert isinstance(breakdown_solver, SQPSolver)  # solver: proxsuite
    result: dict[str, Any] = {
        "scenario": scenario.name,
        "controller": controller,
        "mode": proxsuite_params.sqp.mode,
        "horizon_steps": ctrl.programme.horizon_steps,
        "control_horizon_steps": ctrl.programme.control_horizon_steps,
        "horizon_overridden": bool(overrides),
        "engine": scenario.config.simulation.engine,
        "qp_size": {  # the hard-stage QP of every step (the elastic one adds a slack per soft row)
            "variables": breakdown_solver.n_u,
            "rows": breakdown_solver.n_rows,
            "soft_rows": breakdown_solver.qp.n_slacks,
            # What ProxSuite solves: in U, or in the velocity changes with the box as rows.
            "qp_variables": "acceleration" if breakdown_solver.qp.variables is None else "velocity",
            "proxsuite_rows": breakdown_solver.qp.hard.n_in,
            # Whether the hard stage is solved on a working set of those rows (row_screening).
            "row_screening": breakdown_solver.qp.screening is not None,
        },
        "mpc_calls": n_calls,
        "repeats": repeats,
        "method": (
            "mpc_step_ms: replay of the reference run's MPC steps (same stages and warm starts); "
            f"proxsuite: fastest of {repeats} replays per step; ipopt: one replay. "
            "bare_qp_ms: fastest ProxSuite update + solve time of the same steps. "
            "in_loop_mpc_step_ms: wall time of each MPC step inside the closed loop. "
            "breakdown: the solver's public pieces on each step, fastest of "
            f"{repeats} (vampc/cli/bench.py)."
        ),
        "mpc_step_ms": {"proxsuite": step},
        "bare_qp_ms": bare_stats,
        "overhead_ratio": (
            step["median"] / bare_stats["median"] if bare_stats["median"] > 0 else float("inf")
        ),
        "breakdown": _breakdown(breakdown_solver, recorder.calls, per_call, bare, repeats),
        "in_loop_mpc_step_ms": _stats(recorder.wall_times_ms),
        "deadline_ms": deadline_ms,
        "deadline_source": deadline_source,
        "deadline_misses": int(np.sum(np.asarray(recorder.wall_times_ms) > deadline_ms)),
        "deadline_misses_replay": int(np.sum(per_call > deadline_ms)),
        "deadline_events": recorder.statuses.count("deadline"),
        "deadline_events_replay": replay_events,
        "closed_loop_realtime_factor": rtf,
        "closed_loop_wall_s": log.wall_time_s,
        "closed_loop_simulated_s": duration,
        "controlled_stop": _controlled_stop(log),
    }
    if result["mode"] != "sqp" and sqp_converged:
        # The same steps with the SQP iterated to its tolerance (the controller's other mode).
        sqp_params = replace(proxsuite_params, sqp=replace(proxsuite_params.sqp, mode="sqp"))
        sqp_solver = make_solver(context, ctrl.programme, sqp_params)
        per_call_sqp = np.full(n_calls, np.inf)
        for _ in range(repeats):
            per_call_sqp = np.minimum(per_call_sqp, _replay(sqp_solver, recorder.calls).step_ms)
        result["mpc_step_ms"]["proxsuite_sqp_converged"] = _stats(per_call_sqp)
    if ipopt:
        ipopt_solver = make_solver(context, ctrl.programme, replace(params, solver="ipopt"))
        result["mpc_step_ms"]["ipopt"] = _stats(_replay(ipopt_solver, recorder.calls).step_ms)
        result["speedup_median_ipopt_over_proxsuite"] = (
            result["mpc_step_ms"]["ipopt"]["median"] / step["median"]
        )
    result["machine"] = machine_info()
    result["targets"] = check_targets(result)
    return result


def run_bench_all(
    *, runs: int = 1, horizon_steps: int | None = None, **options: Any
) -> dict[str, Any]:
    """:func:`run_bench` on every shipped scenario (``vampc bench --all``).

    Args:
        runs: Bench runs per scenario; with more than one, each scenario's result is the
            :func:`median_of_runs` of its runs.
        horizon_steps: Override of every scenario's prediction horizon (e.g. 20).
        **options: The other arguments of :func:`run_bench` (``repeats``, ``duration_s``, ...).

    Returns:
        ``{"horizon_steps": ..., "runs": ..., "scenarios": {name: result, ...}}``.
    """
    from vampc.scenario.load import load_scenario, shipped_scenarios

    scenarios = [load_scenario(path) for path in shipped_scenarios()]
    for scenario in scenarios:  # every duration checked before anything runs
        scenario.checked_duration(options.get("duration_s"))
    out: dict[str, Any] = {"horizon_steps": horizon_steps, "runs": runs, "scenarios": {}}
    for scenario in scenarios:
        results = [run_bench(scenario, horizon_steps=horizon_steps, **options) for _ in range(runs)]
        out["scenarios"][scenario.name] = median_of_runs(results)
    return out


def check_targets(result: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The targets of one bench result, each with its measured value and whether it is met.

    The targets are :data:`TARGETS` of the scenario at its own horizons, else (``--horizon-steps``
    or ``--control-horizon-steps``) :data:`HORIZON_TARGETS` of the horizon N_p, if any.

    Args:
        result: A :func:`run_bench` result (or the median of several).

    Returns:
        ``{key: {"target", "measured", "met"}}`` for the targets that were measured.
    """
    if result["horizon_overridden"]:
        targets = HORIZON_TARGETS.get(int(result["horizon_steps"]), {})
    else:
        targets = TARGETS.get(result["scenario"], {})
    prox = result["mpc_step_ms"]["proxsuite"]
    measured: dict[str, float] = {
        "proxsuite_median_ms": prox["median"],
        "proxsuite_p99_ms": prox["p99"],
        "proxsuite_max_ms": prox["max"],
        "deadline_misses": result["deadline_misses"],
        "overhead_ratio": result["overhead_ratio"],
        "closed_loop_realtime_factor": result["closed_loop_realtime_factor"],
    }
    if "speedup_median_ipopt_over_proxsuite" in result:
        measured["speedup_vs_ipopt"] = result["speedup_median_ipopt_over_proxsuite"]
    out = {}
    for key, target in targets.items():
        if key not in measured:
            continue
        value = measured[key]
        ok = value >= target if key in HIGHER_IS_BETTER else value <= target
        out[key] = {"target": target, "measured": value, "met": bool(ok)}
    return out


def _controlled_stop(log: Any) -> dict[str, Any] | None:
    """The reference run's controlled stop (``{"time_s", "reason"}``), or None if it ran on: a
    budget that cuts the solves short may end the run early (docs/mpc.md "Deadline"), and a
    bench of such a run times fewer MPC steps."""
    for event in log.events:
        if event.get("kind") == "controlled_stop":
            return {"time_s": float(event["t_s"]), "reason": str(event.get("reason", ""))}
    return None


def _median_value(values: list[Any]) -> Any:
    first = values[0]
    if any(v is None for v in values):  # absent in some runs (a controlled stop): the first's
        return first
    if isinstance(first, dict):
        return {k: _median_value([v[k] for v in values if k in v]) for k in first}
    if isinstance(first, bool) or not isinstance(first, int | float):
        return first
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return statistics.median_high(values)  # an integer stays an integer (deadline_misses)
    return float(statistics.median(float(v) for v in values))


def median_of_runs(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The median of every number over several :func:`run_bench` results of one scenario.

    Integers (counts, ``deadline_misses``) take the upper median, so they stay integers; strings,
    booleans and lists (the machine) are the first run's; ``overhead_ratio`` and the IPOPT
    speed-up are the ratios of the medians. The targets are checked again on the medians. One
    result is returned as it is.

    Args:
        results: The results, at least one, of the same scenario and options.
    """
    if len(results) == 1:
        return results[0]
    merged = {k: _median_value([r[k] for r in results]) for k in results[0] if k != "targets"}
    merged["runs"] = len(results)
    # The ratios of the medians, as in one run (not the medians of the ratios).
    step = merged["mpc_step_ms"]["proxsuite"]["median"]
    bare = merged["bare_qp_ms"]["median"]
    merged["overhead_ratio"] = step / bare if bare > 0 else float("inf")
    if "speedup_median_ipopt_over_proxsuite" in merged:
        merged["speedup_median_ipopt_over_proxsuite"] = (
            merged["mpc_step_ms"]["ipopt"]["median"] / step
        )
    merged["method"] += f" Every number: the median of {len(results)} bench runs."
    merged["targets"] = check_targets(merged)
    return merged


def _print_result(result: dict[str, Any]) -> None:
    prox = result["mpc_step_ms"]["proxsuite"]

    def dist(d: dict[str, float]) -> str:
        return (
            f"median {d['median']:.3f}  p95 {d['p95']:.3f}  p99 {d['p99']:.3f}  "
            f"max {d['max']:.3f} ms"
        )

    variables = result["qp_size"].get("qp_variables", "acceleration")
    screened = ", rows screened" if result["qp_size"].get("row_screening") else ""
    print(
        f"{result['scenario']} (N_p = {result['horizon_steps']}, N_c = "
        f"{result['control_horizon_steps']}, {result['engine']} plant, QP in the "
        f"{'velocity changes' if variables == 'velocity' else 'accelerations'}{screened}): "
        f"{result['mpc_calls']} MPC steps"
    )
    print(f"  proxsuite ({result['mode']}) step   {dist(prox)}")
    bare = result["bare_qp_ms"]
    print(f"  bare ProxSuite        {dist(bare)}  (step / bare {result['overhead_ratio']:.2f}x)")
    shares = ", ".join(
        f"{name} {100 * result['breakdown'][name]['share']:.0f} %" for name in BREAKDOWN_PIECES
    )
    print(f"  breakdown             {shares}")
    if "proxsuite_sqp_converged" in result["mpc_step_ms"]:
        print(f"  SQP to tolerance      {dist(result['mpc_step_ms']['proxsuite_sqp_converged'])}")
    if "ipopt" in result["mpc_step_ms"]:
        ip = result["mpc_step_ms"]["ipopt"]
        print(
            f"  ipopt step            {dist(ip)}  "
            f"({result['speedup_median_ipopt_over_proxsuite']:.1f}x)"
        )
    loop = result["in_loop_mpc_step_ms"]
    print(
        f"  in-loop MPC step      {dist(loop)}; closed loop "
        f"{result['closed_loop_realtime_factor']:.1f}x real time"
    )
    stop = result.get("controlled_stop")
    if stop is not None:
        print(
            f"  closed loop: controlled stop at {stop['time_s']:.3f} s ({stop['reason']}): "
            "fewer MPC steps timed"
        )
    print(
        f"  deadline {result['deadline_ms']:.3g} ms: {result['deadline_misses']} misses in the "
        f"loop, {result['deadline_misses_replay']} in the replay; {result['deadline_events']} "
        f"deadline events in the loop, {result['deadline_events_replay']} in the replay"
    )
    for key, item in result["targets"].items():
        mark = "met" if item["met"] else "NOT met"
        print(f"  target {key}: {item['measured']:.3g} vs {item['target']:.3g} -> {mark}")


def cmd_bench(args: argparse.Namespace) -> int:
    """Run ``vampc bench``; returns the exit code (0).

    The folder is written whole or not at all (:class:`~vampc.cli.common.RunFolder`): a
    benchmark whose reference run fails or is interrupted writes nothing (exit code 1 or 130).
    """
    from vampc.errors import ConfigError
    from vampc.scenario.load import load_scenario

    _check_counts(  # before anything is loaded or written
        runs=args.runs,
        repeats=args.repeats,
        horizon_steps=args.horizon_steps,
        control_horizon_steps=args.control_horizon_steps,
    )
    if args.all and args.scenario is not None:
        raise ConfigError(f"give a SCENARIO or --all, not both (got {args.scenario} and --all)")
    options: dict[str, Any] = {
        "repeats": args.repeats,
        "ipopt": not args.no_ipopt,
        "sqp_converged": not args.no_sqp_converged,
        "controller": args.controller,
        "duration_s": args.duration,
        "control_horizon_steps": args.control_horizon_steps,
    }
    scenario = None
    if not args.all:
        scenario = load_scenario(args.scenario)  # loaded once, checked before the folder is used
        scenario.checked_duration(args.duration)
    # Without --out the default folder is vampc's own: it is replaced whole.
    with RunFolder(
        args.out or Path("runs") / "bench", overwrite=args.overwrite or args.out is None
    ) as folder:
        if scenario is None:
            result = run_bench_all(runs=args.runs, horizon_steps=args.horizon_steps, **options)
            results = list(result["scenarios"].values())
        else:
            result = median_of_runs(
                [
                    run_bench(scenario, horizon_steps=args.horizon_steps, **options)
                    for _ in range(args.runs)
                ]
            )
            results = [result]
        with deferred_signals() as received:
            atomic_write_text(folder.path / "bench.json", json_text(result))
            out = folder.commit()
    if received:  # a signal during the final write: it was finished first
        raise KeyboardInterrupt(f"{received[0]} received")
    if not args.quiet:
        runs = f", median of {args.runs} runs" if args.runs > 1 else ""
        print(f"vampc bench -> {out / 'bench.json'}{runs}")
        for item in results:
            _print_result(item)
        machine = results[-1]["machine"]
        print(
            f"machine: {machine['cpu']}, {machine['logical_cpus']} CPUs, "
            f"load {machine['load_average_1_5_15min'][0]:.2f}"
        )
    return EXIT_OK


def register(subparsers: Any) -> None:
    """Add the ``bench`` sub-command.

    Args:
        subparsers: The object returned by ``ArgumentParser.add_subparsers()``.
    """
    p = add_command_parser(
        subparsers,
        "bench",
        help="time the proposed MPC step (ProxSuite vs IPOPT) and the closed loop",
        description="Time, in one run, the proposed MPC's control step (all SQP iterations, "
        "linearisation included) with ProxSuite and with IPOPT on the same sequence of states "
        "from the reference run, its bare ProxSuite solves and its breakdown, the deadline "
        "misses, and the whole closed loop; check the targets of issue 10. Writes "
        "DIR/bench.json.",
    )
    add_common_arguments(
        p,
        out_default="runs/bench",
        duration_help="simulated duration of the reference run in s (default: the scenario's)",
        plots=False,
    )
    p.add_argument(
        "--all",
        action="store_true",
        help="bench every shipped scenario (one bench.json keyed by scenario name)",
    )
    p.add_argument(
        "--horizon-steps",
        type=int,
        default=None,
        metavar="N",
        help="override the controller's prediction horizon N_p (e.g. 20); the control horizon "
        "keeps the scenario's gap N_p - N_c (at least 1) unless --control-horizon-steps",
    )
    p.add_argument(
        "--control-horizon-steps",
        type=int,
        default=None,
        metavar="N_C",
        help="override the controller's control horizon N_c (<= N_p)",
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="ProxSuite replays; each step's fastest is kept (default: %(default)s)",
    )
    p.add_argument(
        "--runs",
        type=int,
        default=1,
        help="bench runs; bench.json holds the median of every number (default: %(default)s)",
    )
    p.add_argument(
        "--controller",
        default="proposed",
        choices=("proposed", "classical"),
        help="MPC controller to time (default: %(default)s)",
    )
    p.add_argument("--no-ipopt", action="store_true", help="skip the IPOPT replay")
    p.add_argument(
        "--no-sqp-converged",
        action="store_true",
        help="skip the replay with the SQP iterated to tolerance",
    )
    p.set_defaults(func=cmd_bench)
