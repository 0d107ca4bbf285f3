"""``vampc bench``: how fast the proposed MPC and the closed loop run, on this machine.

One run does three things on one scenario:

1. the reference closed loop with the ``proposed`` controller (ProxSuite SQP): its real-time
   factor, and the wall time of every MPC control step inside the loop (all SQP iterations,
   linearisation included), while recording each step's data (``MPCStage``) and warm start
   through the controller's ``on_step`` hook (:class:`~vampc.controllers.mpc.controller.MPCStep`);
2. a replay of that same sequence of MPC steps through a fresh ProxSuite SQP solver,
   ``--repeats`` times, keeping each step's fastest time (the least disturbed by other work on a
   shared machine);
3. the same replay through the CasADi/IPOPT reference solver (once).

The solvers of the replays are the controller's own, selected through its parameters
(``solver``, ``sqp.mode``; :func:`~vampc.controllers.mpc.controller.make_solver`).

Writes ``DIR/bench.json`` with ``mpc_step_ms: {proxsuite: {median, p95, max}, ipopt: {...}}``,
``closed_loop_realtime_factor``, the in-loop step times, the targets and the machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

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
    from vampc.controllers.mpc.controller import MPCStep
    from vampc.scenario.load import Scenario

__all__ = ["TARGETS", "cmd_bench", "machine_info", "register", "run_bench"]

#: Targets of the controllers issue (2-core machines), per scenario name.
TARGETS: dict[str, dict[str, float]] = {
    "two_link_paper": {
        "proxsuite_median_ms": 0.5,
        "proxsuite_p95_ms": 1.5,
        "speedup_vs_ipopt": 5.0,
        "closed_loop_realtime_factor": 10.0,
    },
    "ur5_table": {"proxsuite_median_ms": 2.0},
}


def _stats(values_ms: list[float]) -> dict[str, float]:
    arr = np.asarray(values_ms, dtype=float)
    return {
        "median": float(np.median(arr)),
        "p95": float(np.percentile(arr, 95)),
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
    """The ``on_step`` hook of the timed controller: each MPC step's stage, guess and time."""

    calls: list[tuple[Any, Any]] = field(default_factory=list)
    wall_times_ms: list[float] = field(default_factory=list)

    def __call__(self, step: MPCStep) -> None:
        guess = None if step.initial_guess is None else np.array(step.initial_guess)
        self.calls.append((step.stage, guess))
        self.wall_times_ms.append(step.wall_time_ms)


def _replay(solver: Any, calls: list[tuple[Any, Any]]) -> list[float]:
    """Wall time of each solve of the recorded sequence, ms (solver reset first)."""
    solver.reset()
    times = []
    for stage, guess in calls:
        t0 = time.perf_counter()
        solver.solve(stage, guess)
        times.append(1e3 * (time.perf_counter() - t0))
    return times


def run_bench(
    scenario: Scenario | str | Path | None = None,
    *,
    repeats: int = 3,
    ipopt: bool = True,
    controller: str = "proposed",
    duration_s: float | None = None,
) -> dict[str, Any]:
    """Run the benchmark and return the content of ``bench.json``.

    Args:
        scenario: A loaded scenario, or a scenario file or shipped name (default: the two-link
            paper scenario).
        repeats: Replays of the ProxSuite sequence (each step's fastest time is kept).
        ipopt: Also replay the sequence through IPOPT.
        controller: The MPC controller to time (``proposed`` or ``classical``).
        duration_s: Simulated duration of the reference run, s (default: the scenario's).
    """
    from vampc.controllers.mpc.controller import MPCController, make_solver
    from vampc.errors import ConfigError
    from vampc.scenario.load import Scenario, load_scenario
    from vampc.sim.loop import build_controller, controller_context, simulate

    if repeats < 1:
        raise ConfigError(f"--repeats must be >= 1, got {repeats}")
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    ctrl = build_controller(scenario, controller)
    if not isinstance(ctrl, MPCController):
        raise ConfigError(
            f"controller '{controller}' has no MPC solver to time; use proposed or classical"
        )
    recorder = _StepRecorder()
    ctrl.on_step = recorder
    log = simulate(scenario, ctrl, duration_s=duration_s)
    duration = float(log.t_s[-1] - log.t_s[0])
    rtf = duration / log.wall_time_s

    context = controller_context(scenario)
    params = ctrl.params
    proxsuite_params = replace(params, solver="proxsuite")
    proxsuite_solver = make_solver(context, ctrl.programme, proxsuite_params)
    per_call = np.full(len(recorder.calls), np.inf)
    for _ in range(repeats):
        per_call = np.minimum(per_call, _replay(proxsuite_solver, recorder.calls))
    result: dict[str, Any] = {
        "scenario": scenario.name,
        "controller": controller,
        "mpc_calls": len(recorder.calls),
        "method": (
            "mpc_step_ms: replay of the reference run's MPC steps (same stages and warm starts); "
            f"proxsuite: fastest of {repeats} replays per step; ipopt: one replay. "
            "in_loop_mpc_step_ms: wall time of each MPC step inside the closed loop."
        ),
        "mpc_step_ms": {"proxsuite": _stats(per_call.tolist())},
        "in_loop_mpc_step_ms": _stats(recorder.wall_times_ms),
        "closed_loop_realtime_factor": rtf,
        "closed_loop_wall_s": log.wall_time_s,
        "closed_loop_simulated_s": duration,
        "machine": machine_info(),
    }
    mode = proxsuite_params.sqp.mode
    if mode != "sqp":
        # The same steps with the SQP iterated to its tolerance (the controller's other mode).
        sqp_params = replace(proxsuite_params, sqp=replace(proxsuite_params.sqp, mode="sqp"))
        sqp_solver = make_solver(context, ctrl.programme, sqp_params)
        per_call_sqp = np.full(len(recorder.calls), np.inf)
        for _ in range(repeats):
            per_call_sqp = np.minimum(per_call_sqp, _replay(sqp_solver, recorder.calls))
        result["mpc_step_ms"]["proxsuite_sqp_converged"] = _stats(per_call_sqp.tolist())
    result["mode"] = mode
    if ipopt:
        ipopt_solver = make_solver(context, ctrl.programme, replace(params, solver="ipopt"))
        result["mpc_step_ms"]["ipopt"] = _stats(_replay(ipopt_solver, recorder.calls))
        result["speedup_median_ipopt_over_proxsuite"] = (
            result["mpc_step_ms"]["ipopt"]["median"] / result["mpc_step_ms"]["proxsuite"]["median"]
        )
    result["targets"] = _check_targets(scenario.name, result)
    return result


def _check_targets(name: str, result: dict[str, Any]) -> dict[str, Any]:
    targets = TARGETS.get(name, {})
    prox = result["mpc_step_ms"]["proxsuite"]
    measured = {
        "proxsuite_median_ms": prox["median"],
        "proxsuite_p95_ms": prox["p95"],
        "closed_loop_realtime_factor": result["closed_loop_realtime_factor"],
    }
    if "speedup_median_ipopt_over_proxsuite" in result:
        measured["speedup_vs_ipopt"] = result["speedup_median_ipopt_over_proxsuite"]
    out = {}
    for key, target in targets.items():
        if key not in measured:
            continue
        value = measured[key]
        higher_is_better = key in ("speedup_vs_ipopt", "closed_loop_realtime_factor")
        ok = value >= target if higher_is_better else value <= target
        out[key] = {"target": target, "measured": value, "met": bool(ok)}
    return out


def cmd_bench(args: argparse.Namespace) -> int:
    """Run ``vampc bench``; returns the exit code (0).

    The folder is written whole or not at all (:class:`~vampc.cli.common.RunFolder`): a
    benchmark whose reference run fails or is interrupted writes nothing (exit code 1 or 130).
    """
    from vampc.scenario.load import load_scenario

    scenario = load_scenario(args.scenario)  # loaded once, checked before the folder is touched
    scenario.checked_duration(args.duration)
    # Without --out the default folder is vampc's own: it is replaced whole.
    with RunFolder(
        args.out or Path("runs") / "bench", overwrite=args.overwrite or args.out is None
    ) as folder:
        result = run_bench(
            scenario,
            repeats=args.repeats,
            ipopt=not args.no_ipopt,
            controller=args.controller,
            duration_s=args.duration,
        )
        with deferred_signals() as received:
            atomic_write_text(folder.path / "bench.json", json_text(result))
            out = folder.commit()
    if received:  # a signal during the final write: it was finished first
        raise KeyboardInterrupt(f"{received[0]} received")
    path = out / "bench.json"
    if not args.quiet:
        prox = result["mpc_step_ms"]["proxsuite"]
        print(f"vampc bench: {result['scenario']}, {result['mpc_calls']} MPC steps -> {path}")
        print(
            f"  proxsuite ({result['mode']}) step  median {prox['median']:.3f} ms  "
            f"p95 {prox['p95']:.3f} ms  max {prox['max']:.3f} ms"
        )
        if "proxsuite_sqp_converged" in result["mpc_step_ms"]:
            sq = result["mpc_step_ms"]["proxsuite_sqp_converged"]
            print(
                f"  proxsuite, SQP iterated to tolerance  median {sq['median']:.3f} ms  "
                f"p95 {sq['p95']:.3f} ms  max {sq['max']:.3f} ms"
            )
        if "ipopt" in result["mpc_step_ms"]:
            ip = result["mpc_step_ms"]["ipopt"]
            print(
                f"  ipopt step          median {ip['median']:.3f} ms  p95 {ip['p95']:.3f} ms  "
                f"max {ip['max']:.3f} ms  ({result['speedup_median_ipopt_over_proxsuite']:.1f}x)"
            )
        loop = result["in_loop_mpc_step_ms"]
        print(
            f"  in-loop MPC step    median {loop['median']:.3f} ms  p95 {loop['p95']:.3f} ms; "
            f"closed loop {result['closed_loop_realtime_factor']:.1f}x real time"
        )
        for key, item in result["targets"].items():
            mark = "met" if item["met"] else "NOT met"
            print(f"  target {key}: {item['measured']:.3g} vs {item['target']:.3g} -> {mark}")
        print(
            f"  machine: {result['machine']['cpu']}, {result['machine']['logical_cpus']} CPUs, "
            f"load {statistics.fmean(result['machine']['load_average_1_5_15min'][:1]):.2f}"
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
        "from the reference run, and the whole closed loop. Writes DIR/bench.json.",
    )
    add_common_arguments(
        p,
        out_default="runs/bench",
        duration_help="simulated duration of the reference run in s (default: the scenario's)",
        plots=False,
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="ProxSuite replays; each step's fastest is kept (default: %(default)s)",
    )
    p.add_argument(
        "--controller",
        default="proposed",
        choices=("proposed", "classical"),
        help="MPC controller to time (default: %(default)s)",
    )
    p.add_argument("--no-ipopt", action="store_true", help="skip the IPOPT replay")
    p.set_defaults(func=cmd_bench)
