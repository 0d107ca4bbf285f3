"""``vampc compare``: several controllers on one scenario, side by side with the paper.

Writes ``DIR/comparison.json`` (``{"controllers": {name: metrics}}``), one sub-folder per
controller with its run files (as ``vampc run`` writes them), ``DIR/comparison.md`` (the metrics
side by side with the values the paper reports, as docs/paper_notes.md summarises them) and,
unless ``--no-plots``, the comparison figures.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from vampc.cli.common import (
    EXIT_OK,
    add_command_parser,
    add_common_arguments,
    controller_choices_help,
    prepare_output_dir,
    write_run,
)
from vampc.errors import ConfigError

__all__ = [
    "DEFAULT_CONTROLLERS",
    "PAPER_REPORTED",
    "cmd_compare",
    "comparison_markdown",
    "register",
    "run",
]

DEFAULT_CONTROLLERS = ("proposed", "classical", "pvfc")

#: Section 5.2 of the paper, as summarised in docs/paper_notes.md (qualitative where the paper is).
PAPER_REPORTED: dict[str, dict[str, str]] = {
    "convergence_time_s": {"proposed": "~0.8", "classical": "~0.75", "pvfc": "~1.25"},
    "force_overshoot_N": {
        "proposed": "eliminated",
        "classical": "remains",
        "pvfc": "most serious",
    },
    "torque_limit_violation_Nm": {
        "proposed": "0 (within +-20)",
        "classical": "> 0 (violates)",
        "pvfc": "0 (input-constrained)",
    },
    "position_rms_error_mm": {"proposed": "better than PVFC", "classical": "", "pvfc": "worst"},
    "mpc_solve_ms": {"proposed": "fmincon, not real time", "classical": "fmincon", "pvfc": "n/a"},
}

_ROWS: tuple[tuple[str, str], ...] = (
    ("convergence_time_s", "approach convergence time [s]"),
    ("force_overshoot_N", "force overshoot [N]"),
    ("peak_normal_force_N", "peak normal force [N]"),
    ("force_rms_error_N", "force RMS error [N]"),
    ("max_commanded_torque_Nm", "max commanded torque [N m]"),
    ("torque_limit_violation_Nm", "torque limit violation [N m]"),
    ("image_bound_violation_px", "image bound violation [px]"),
    ("image_rms_error_px", "image RMS error after approach [px]"),
    ("position_rms_error_mm", "position RMS error after approach [mm]"),
    ("approach_path_length_m", "approach path length [m]"),
    ("realtime_factor", "real-time factor [x]"),
    ("mpc_solve_ms", "MPC solve median / p95 / max [ms]"),
)


def _cell(value: Any) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, dict):
        return " / ".join(f"{value[k]:.3g}" for k in ("median", "p95", "max") if k in value)
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def comparison_markdown(scenario_name: str, metrics: dict[str, dict[str, Any]]) -> str:
    """The side-by-side table of ``comparison.md``, with the paper's values in a column each."""
    names = list(metrics)
    header = ["metric"]
    for name in names:
        header.append(f"{name} (vampc)")
        if any(name in PAPER_REPORTED[key] for key in PAPER_REPORTED):
            header.append(f"{name} (paper)")
    lines = [
        f"# Comparison on `{scenario_name}`",
        "",
        "Measured by `vampc compare`; the paper's values are those of Section 5.2 as "
        "docs/paper_notes.md summarises them (qualitative where the paper is).",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for key, label in _ROWS:
        row = [label]
        for name in names:
            row.append(_cell(metrics[name].get(key)))
            if any(name in PAPER_REPORTED[k] for k in PAPER_REPORTED):
                row.append(PAPER_REPORTED.get(key, {}).get(name, ""))
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def run(
    scenario_path: str | Path | None,
    controllers: list[str],
    out: Path,
    *,
    plots: bool = True,
    progress: bool = False,
    duration_s: float | None = None,
) -> dict[str, dict[str, Any]]:
    """Run each controller on the scenario and write the comparison files.

    Args:
        scenario_path: Scenario file or shipped scenario name (default: the paper scenario).
        controllers: Registered controller names, each run once.
        out: Output folder (created).
        plots: Also draw each run's and the comparison's figures.
        progress: Show a progress bar per run on stderr.
        duration_s: Simulated duration of each run, s (default: the scenario's).

    Returns:
        The metrics per controller name.
    """
    from vampc.scenario.load import load_scenario
    from vampc.sim.loop import build_controller, simulate

    scenario = load_scenario(scenario_path)
    built = [build_controller(scenario, name) for name in controllers]  # fail fast on bad names
    out = prepare_output_dir(out)
    metrics: dict[str, dict[str, Any]] = {}
    logs = {}
    for controller in built:
        log = simulate(scenario, controller, duration_s=duration_s, progress=progress)
        sub = prepare_output_dir(out / controller.name)
        metrics[controller.name] = write_run(log, scenario, sub, plots=plots)
        logs[controller.name] = log
    (out / "comparison.json").write_text(
        json.dumps({"scenario": scenario.name, "controllers": metrics}, indent=2) + "\n",
        encoding="utf-8",
    )
    (out / "comparison.md").write_text(
        comparison_markdown(scenario.name, metrics), encoding="utf-8"
    )
    if plots:
        from vampc.analysis.plots import write_comparison_figures

        write_comparison_figures(logs, scenario, out)
    return metrics


def cmd_compare(args: argparse.Namespace) -> int:
    """Run ``vampc compare``; returns the exit code (0)."""
    names = [n.strip() for n in args.controllers.split(",") if n.strip()]
    if not names:
        raise ConfigError("--controllers needs at least one controller name")
    if len(set(names)) != len(names):
        raise ConfigError(f"--controllers names a controller twice: {args.controllers}")
    out = Path(args.out) if args.out else Path("runs") / "compare"
    metrics = run(
        args.scenario,
        names,
        out,
        plots=not args.no_plots,
        progress=not args.quiet,
        duration_s=args.duration,
    )
    if not args.quiet:
        print((out / "comparison.md").read_text(encoding="utf-8"))
        print(f"vampc compare: {', '.join(metrics)} -> {out}")
    return EXIT_OK


def register(subparsers: Any) -> None:
    """Add the ``compare`` sub-command.

    Args:
        subparsers: The object returned by ``ArgumentParser.add_subparsers()``.
    """
    p = add_command_parser(
        subparsers,
        "compare",
        help="run several controllers on one scenario and tabulate them beside the paper",
        description="Run several controllers (default: proposed, classical, pvfc) on one "
        "scenario. Writes DIR/comparison.json, DIR/comparison.md, one sub-folder per "
        "controller with its run files, and comparison figures.",
    )
    add_common_arguments(p, out_default="runs/compare")
    p.add_argument(
        "--controllers",
        default=",".join(DEFAULT_CONTROLLERS),
        metavar="NAMES",
        help=f"comma-separated controller names, each {controller_choices_help()} "
        "(default: %(default)s)",
    )
    p.set_defaults(func=cmd_compare)
