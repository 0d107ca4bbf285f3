"""``vampc run`` (one controller on one scenario) and ``vampc scenarios`` (the shipped ones).

``vampc run [SCENARIO] [-c NAME]`` simulates the closed loop and writes ``DIR/trajectory.csv``
(one row per plant step), ``DIR/scenario.yaml``, ``DIR/metrics.json`` and figures, then prints
the main metrics. SCENARIO is a YAML file or a shipped scenario's name (``ur5_table``).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from vampc.cli import view
from vampc.cli.common import (
    EXIT_OK,
    add_command_parser,
    add_common_arguments,
    controller_choices_help,
    prepare_output_dir,
    summary_table,
    write_run,
)

__all__ = ["cmd_run", "cmd_scenarios", "register"]


def cmd_run(args: argparse.Namespace) -> int:
    """Run ``vampc run``; returns the exit code (0)."""
    from vampc.scenario.load import load_scenario
    from vampc.sim.loop import build_controller, simulate

    scenario = load_scenario(args.scenario)
    controller = build_controller(scenario, args.controller)
    out = prepare_output_dir(args.out or Path("runs") / f"{scenario.name}-{controller.name}")
    viewer = view.start_run_viewer(args, scenario)
    log = simulate(
        scenario,
        controller,
        duration_s=args.duration,
        progress=not args.quiet,
        on_step=viewer.on_step if viewer is not None else None,
    )
    metrics = write_run(log, scenario, out, plots=not args.no_plots)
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
        "(one row per plant step), DIR/metrics.json and figures.",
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
