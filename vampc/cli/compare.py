"""``vampc compare``: several controllers on one scenario, side by side with the paper.

Writes ``DIR/comparison.json`` (``{"controllers": {name: metrics}}``), one sub-folder per
controller with its run files (as ``vampc run`` writes them), ``DIR/comparison.md`` (the metrics
side by side with the values the paper reports, as docs/paper_notes.md summarises them) and,
unless ``--no-plots``, the comparison figures (of the runs that completed).

A controller whose run fails does not stop the others: its sub-folder holds its log up to the
failure, and the table's ``status`` row says ``failed at T s: REASON``. An interrupt stops the
comparison; the runs done so far (and the interrupted one) are written, the controllers not run
are listed as ``not run``. Exit codes: 0 if every run completed, 1 if one failed, 2 for bad input
(nothing run), 130 if interrupted. The folder is written whole or not at all
(:class:`~vampc.cli.common.RunFolder`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from vampc._io import atomic_write_text
from vampc.cli.common import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_RUN_FAILED,
    RunFolder,
    add_command_parser,
    add_common_arguments,
    controller_choices_help,
    deferred_signals,
    json_text,
    run_simulation,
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
    "status_cell",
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
    ("peak_force_above_command_N", "peak true force above F_d, whole run [N]"),
    ("settled_force_error_N", "settled force error F - F_d [N]"),
    ("release_time_s", "release time under the release force [s]"),
    ("first_contact_peak_force_N", "first-contact peak force [N]"),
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


def status_cell(metrics: dict[str, Any]) -> str:
    """How a run ended, for the table: ``completed``, ``failed at T s: REASON``,
    ``interrupted at T s`` or ``not run``."""
    status = str(metrics.get("status", "completed"))
    at = metrics.get(f"{status}_at_s")
    if status == "failed":
        return f"failed at {at:.4g} s: {metrics.get('reason')}"
    if status == "interrupted":
        return f"interrupted at {at:.4g} s"
    return status


def _markdown_cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def comparison_markdown(scenario_name: str, metrics: dict[str, dict[str, Any]]) -> str:
    """The side-by-side table of ``comparison.md``, with the paper's values in a column each.

    Its first row is each run's status (:func:`status_cell`).
    """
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
    status = ["status"]
    for name in names:
        status.append(_markdown_cell(status_cell(metrics[name])))
        if any(name in PAPER_REPORTED[k] for k in PAPER_REPORTED):
            status.append("")
    lines.append("| " + " | ".join(status) + " |")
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
    overwrite: bool = False,
) -> dict[str, dict[str, Any]]:
    """Run each controller on the scenario and write the comparison files.

    A run that fails does not stop the others (its metrics say ``"status": "failed"``); an
    interrupt stops the comparison: what ran is written, the controllers not run get
    ``{"status": "not run"}``, then :class:`~vampc.sim.log.SimulationInterrupted` is raised again.

    Args:
        scenario_path: Scenario file or shipped scenario name (default: the paper scenario).
        controllers: Registered controller names, each run once.
        out: Output folder (:class:`~vampc.cli.common.RunFolder`: new or empty unless
            ``overwrite``).
        plots: Also draw each run's and the comparison's figures.
        progress: Show a progress bar per run on stderr.
        duration_s: Simulated duration of each run, s (default: the scenario's).
        overwrite: Replace a non-empty ``out``.

    Returns:
        The metrics per controller name (each with its ``status``).

    Raises:
        SimulationInterrupted: If a run was interrupted (after the files are written).
        KeyboardInterrupt: If a signal arrived during the final writes (after they are done).
    """
    from vampc.scenario.load import load_scenario
    from vampc.sim.loop import build_controller

    scenario = load_scenario(scenario_path)
    built = [build_controller(scenario, name) for name in controllers]  # fail fast on bad names
    scenario.checked_duration(duration_s)  # before any folder is touched
    metrics: dict[str, dict[str, Any]] = {name: {"status": "not run"} for name in controllers}
    logs = {}
    interrupted = None
    with RunFolder(out, overwrite=overwrite) as folder:
        for controller in built:
            log, stop = run_simulation(
                scenario, controller, duration_s=duration_s, progress=progress
            )
            sub = folder.path / controller.name
            sub.mkdir()
            as_run = scenario.to_yaml(controller=controller.name, duration_s=duration_s)
            with deferred_signals() as received:
                metrics[controller.name] = write_run(
                    log, scenario, sub, plots=plots, scenario_yaml=as_run
                )
            if log.status == "completed":
                logs[controller.name] = log
            if log.status == "interrupted" or received:
                interrupted = stop or KeyboardInterrupt(f"{received[0]} received")
                break
        with deferred_signals() as received:
            atomic_write_text(
                folder.path / "comparison.json",
                json_text({"scenario": scenario.name, "controllers": metrics}),
            )
            atomic_write_text(
                folder.path / "comparison.md", comparison_markdown(scenario.name, metrics)
            )
            if plots and logs and interrupted is None:
                from vampc.analysis.plots import write_comparison_figures

                write_comparison_figures(logs, scenario, folder.path)
            folder.commit()
    if interrupted is not None:
        raise interrupted
    if received:
        raise KeyboardInterrupt(f"{received[0]} received")
    return metrics


def cmd_compare(args: argparse.Namespace) -> int:
    """Run ``vampc compare``; returns the exit code (0; 1 if a run failed; 130 if interrupted)."""
    from vampc.sim.log import SimulationInterrupted

    names = [n.strip() for n in args.controllers.split(",") if n.strip()]
    if not names:
        raise ConfigError("--controllers needs at least one controller name")
    if len(set(names)) != len(names):
        raise ConfigError(f"--controllers names a controller twice: {args.controllers}")
    out = Path(args.out) if args.out else Path("runs") / "compare"
    try:
        metrics = run(
            args.scenario,
            names,
            out,
            plots=not args.no_plots,
            progress=not args.quiet,
            duration_s=args.duration,
            # Without --out the default folder is vampc's own: it is replaced whole.
            overwrite=args.overwrite or args.out is None,
        )
    except SimulationInterrupted as e:
        print(
            f"vampc: interrupted at t = {e.time_s:.4f} s ({e.reason}) in '{e.log.controller}'; "
            f"the runs so far are in {out}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    failed = {name: m for name, m in metrics.items() if m.get("status") == "failed"}
    if not args.quiet:
        print((out / "comparison.md").read_text(encoding="utf-8"))
        print(f"vampc compare: {', '.join(metrics)} -> {out}")
    for name, m in failed.items():
        print(
            f"vampc: error: '{name}' failed at t = {m['failed_at_s']:.4f} s: {m['reason']}; "
            f"its log up to the failure is in {out / name}",
            file=sys.stderr,
        )
    return EXIT_RUN_FAILED if failed else EXIT_OK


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
        "controller with its run files, and comparison figures. A run that fails does not stop "
        "the others; it is reported in the table. Exit code 0: all completed; 1: a run failed; "
        "2: bad input; 130: interrupted.",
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
