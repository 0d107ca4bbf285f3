"""``vampc run`` (one controller on one scenario) and ``vampc scenarios`` (the shipped ones).

``vampc run [SCENARIO] [-c NAME]`` simulates the closed loop and writes ``DIR/trajectory.csv``
(one row per plant step), ``DIR/scenario.yaml`` (the scenario as run: ``-c`` and ``--duration``
written in), ``DIR/metrics.json`` (``status``: completed, failed or interrupted) and figures,
then prints the main metrics. SCENARIO is a YAML file or a shipped scenario's name
(``ur5_table``).

Exit codes: 0 (completed), 1 (the run failed after it started: its log up to the failure is
written, ``metrics.json`` says ``"status": "failed"``), 2 (bad input, nothing run, nothing
written), 130 (interrupted: the log so far is written, ``"status": "interrupted"``). The folder
is written whole or not at all (:class:`~vampc.cli.common.RunFolder`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from vampc.cli import view
from vampc.cli.common import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_RUN_FAILED,
    RunFolder,
    add_command_parser,
    add_common_arguments,
    controller_choices_help,
    debug_requested,
    deferred_signals,
    run_simulation,
    stop_line,
    summary_table,
    write_run,
)
from vampc.sim.log import SimulationFailed

__all__ = ["cmd_run", "cmd_scenarios", "register"]


def cmd_run(args: argparse.Namespace) -> int:
    """Run ``vampc run``; returns the exit code (0, 1 if the run failed, 130 if interrupted)."""
    from vampc.scenario.load import load_scenario
    from vampc.sim.loop import build_controller

    scenario = load_scenario(args.scenario)
    controller = build_controller(scenario, args.controller)
    scenario.checked_duration(args.duration)  # before any folder is touched
    as_run = scenario.to_yaml(controller=controller.name, duration_s=args.duration)
    default = Path("runs") / f"{scenario.name}-{controller.name}"
    # Without --out the default folder is vampc's own: it is replaced whole.
    with RunFolder(args.out or default, overwrite=args.overwrite or args.out is None) as folder:
        viewer = view.start_run_viewer(args, scenario)
        try:
            log, stop = run_simulation(
                scenario,
                controller,
                duration_s=args.duration,
                progress=not args.quiet,
                on_step=viewer.on_step if viewer is not None else None,
            )
        except BaseException:
            if viewer is not None:
                viewer.close()
            raise
        with deferred_signals() as received:
            metrics = write_run(
                log, scenario, folder.path, plots=not args.no_plots, scenario_yaml=as_run
            )
            out = folder.commit()
    if stop is not None:
        if viewer is not None:
            viewer.close()
        if not args.quiet:
            print(f"vampc run: {scenario.name} with '{controller.name}' -> {out} ({log.status})")
            print(summary_table(metrics))
        if isinstance(stop, SimulationFailed):
            if debug_requested(args):
                raise stop
            print(stop_line(stop, out), file=sys.stderr)
            return EXIT_RUN_FAILED
        print(stop_line(stop, out), file=sys.stderr)
        return EXIT_INTERRUPTED
    if received:  # a signal during the final writes: they were finished first
        if viewer is not None:
            viewer.close()
        raise KeyboardInterrupt(f"{received[0]} received")
    if not args.quiet:
        print(f"vampc run: {scenario.name} with '{controller.name}' -> {out}")
        print(summary_table(metrics))
    view.handle_run_options(args, scenario, log, viewer)
    return EXIT_OK


def cmd_scenarios(args: argparse.Namespace) -> int:
    """Run ``vampc scenarios``: one line per shipped scenario (name, description); returns 0."""
    import yaml

    from vampc.scenario.load import shipped_scenarios

    for path in shipped_scenarios():
        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
            desc = str(data.get("description", "")) if isinstance(data, dict) else ""
        except (OSError, yaml.YAMLError) as e:
            desc = f"(unreadable: {e})"
        print(f"{path.stem:<22} {desc}")
        if args.paths:
            print(f"{'':<22} {path}")
    return EXIT_OK


def register(subparsers: Any) -> None:
    """Add the ``run`` and ``scenarios`` sub-commands.

    Args:
        subparsers: The object returned by ``ArgumentParser.add_subparsers()``.
    """
    run = add_command_parser(
        subparsers,
        "run",
        help="simulate one controller on a scenario and write its log and metrics",
        description="Simulate the closed loop of one controller on a scenario (a YAML file or "
        "a shipped scenario's name, e.g. `vampc run ur5_table`). Writes DIR/trajectory.csv "
        "(one row per plant step), DIR/scenario.yaml (as run), DIR/metrics.json and figures. "
        "Exit code 0: completed; 1: the run failed (its log up to the failure is written, "
        "metrics.json status 'failed'); 2: bad input (nothing written); 130: interrupted "
        "(Ctrl-C, SIGTERM; the log so far is written).",
    )
    add_common_arguments(run, out_default="runs/SCENARIO-CONTROLLER")
    run.add_argument(
        "--controller",
        "-c",
        default=None,
        metavar="NAME",
        help=f"controller, {controller_choices_help()} (default: the scenario's controller.name)",
    )
    view.add_run_options(run)
    run.set_defaults(func=cmd_run)

    scenarios = add_command_parser(
        subparsers,
        "scenarios",
        help="list the shipped scenarios, one line each (usable by name: `vampc run NAME`)",
    )
    scenarios.add_argument("--paths", action="store_true", help="also print each file's path")
    scenarios.set_defaults(func=cmd_scenarios)
