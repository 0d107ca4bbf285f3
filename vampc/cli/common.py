"""What the ``vampc`` sub-commands share: exit codes, the parser class, options and run output.

Every sub-command module (:mod:`~vampc.cli.run`, :mod:`~vampc.cli.compare`,
:mod:`~vampc.cli.bench`, :mod:`~vampc.cli.view`) imports from here and from nothing else in
:mod:`vampc.cli`; :mod:`vampc.cli.main` imports the sub-command modules. The imports run one way.

Exit codes: :data:`EXIT_OK` (0), :data:`EXIT_INTERNAL` (1: a bug, one line pointing to
``--debug``), :data:`EXIT_BAD_INPUT` (2: a :class:`~vampc.errors.VampcError` or a usage error,
one line), :data:`EXIT_INTERRUPTED` (130: Ctrl-C).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vampc.errors import ConfigError, VampcError

__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_INTERNAL",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "SUMMARY_ROWS",
    "ArgumentParser",
    "add_command_parser",
    "add_common_arguments",
    "controller_choices_help",
    "debug_options",
    "error_line",
    "exit_code",
    "prepare_output_dir",
    "run_command",
    "summary_table",
    "write_run",
]

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


class ArgumentParser(argparse.ArgumentParser):
    """argparse with a one-line usage error and exit code :data:`EXIT_BAD_INPUT`."""

    def error(self, message: str) -> Any:
        """Print ``PROG: error: MESSAGE`` (one line, no usage block) and exit with code 2."""
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def debug_options() -> argparse.ArgumentParser:
    """A parent parser holding ``--debug``, given to every sub-command (``vampc run --debug``)."""
    parent = argparse.ArgumentParser(add_help=False)
    parent.add_argument("--debug", action="store_true", help="show the full traceback of any error")
    return parent


def add_command_parser(
    subparsers: Any, name: str, *, help: str, description: str | None = None
) -> argparse.ArgumentParser:
    """Add the sub-command ``name`` with the shared ``--debug`` option.

    Args:
        subparsers: The object returned by ``ArgumentParser.add_subparsers()``.
        name: The sub-command's name.
        help: One line for ``vampc --help``.
        description: The paragraph of ``vampc NAME --help`` (default: ``help``).

    Returns:
        The sub-command's parser.
    """
    parser: argparse.ArgumentParser = subparsers.add_parser(
        name, help=help, description=description or help, parents=[debug_options()]
    )
    return parser


def controller_choices_help() -> str:
    """``one of: classical, ibvs, ...``: the registered controller names, for option help."""
    from vampc.controllers.base import controller_names

    return "one of: " + ", ".join(controller_names())


def add_common_arguments(
    parser: argparse.ArgumentParser,
    *,
    out_default: str,
    duration_help: str = "simulated duration in s (default: the scenario's)",
    plots: bool = True,
) -> None:
    """Add the options ``run``, ``compare`` and ``bench`` share.

    Adds the optional SCENARIO positional (a file or a shipped scenario name), ``--out``,
    ``--duration``, ``--no-plots`` (unless ``plots`` is False) and ``--quiet``.
    """
    parser.add_argument(
        "scenario",
        nargs="?",
        default=None,
        help="scenario YAML file, or the name of a shipped scenario (`vampc scenarios` lists "
        "them; default: two_link_paper, the paper's Section 5)",
    )
    parser.add_argument("--out", "-o", default=None, help=f"output folder (default: {out_default})")
    parser.add_argument("--duration", type=float, default=None, help=duration_help)
    if plots:
        parser.add_argument("--no-plots", action="store_true", help="do not draw figures")
    parser.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")


def prepare_output_dir(path: str | Path) -> Path:
    """Create an output folder (and parents), checking that it can be written.

    Raises:
        ConfigError: If the folder cannot be created or written.
    """
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".vampc-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise ConfigError(
            f"output folder cannot be written ({e.strerror or e}): choose another --out", file=out
        ) from e
    return out


def write_run(log: Any, scenario: Any, out: Path, *, plots: bool = True) -> dict[str, Any]:
    """Write a run's files into ``out`` and return its metrics.

    Writes ``trajectory.csv`` (one row per plant step), ``scenario.yaml`` (a loadable copy),
    ``metrics.json`` and, if ``plots``, the run's figures.

    Args:
        log: The run's :class:`~vampc.sim.log.Log`.
        scenario: The run's :class:`~vampc.scenario.load.Scenario`.
        out: An existing, writable folder (:func:`prepare_output_dir`).
        plots: Also draw the figures.

    Returns:
        The metrics of :func:`~vampc.analysis.metrics.compute_metrics`.
    """
    from vampc.analysis.metrics import compute_metrics

    metrics = compute_metrics(log, scenario)
    log.write_csv(out / "trajectory.csv")
    (out / "scenario.yaml").write_text(scenario.to_yaml(), encoding="utf-8")
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    if plots:
        from vampc.analysis.plots import write_run_figures

        write_run_figures(log, scenario, out)
    return metrics


def _fmt(value: Any) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, dict):
        return "/".join(_fmt(value[k]) for k in ("median", "p95", "max") if k in value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "n/a"
        return f"{value:.4g}"
    return str(value)


#: (metrics key, label with unit) of the table ``vampc run`` prints.
SUMMARY_ROWS: tuple[tuple[str, str], ...] = (
    ("convergence_time_s", "approach convergence time [s]"),
    ("force_overshoot_N", "force overshoot [N]"),
    ("force_rms_error_N", "force RMS error [N]"),
    ("max_commanded_torque_Nm", "max |commanded torque| [N m]"),
    ("torque_limit_violation_Nm", "torque limit violation [N m]"),
    ("image_bound_violation_px", "image bound violation [px]"),
    ("image_rms_error_px", "image RMS error after approach [px]"),
    ("position_rms_error_mm", "position RMS error after approach [mm]"),
    ("realtime_factor", "real-time factor [x]"),
    ("mpc_solve_ms", "MPC solve median/p95/max [ms]"),
)


def summary_table(metrics: dict[str, Any]) -> str:
    """A short two-column text table of the main metrics (``n/a`` where a metric is None)."""
    width = max(len(label) for _, label in SUMMARY_ROWS)
    lines = [f"{label:<{width}}  {_fmt(metrics.get(key))}" for key, label in SUMMARY_ROWS]
    return "\n".join(lines)


def exit_code(error: BaseException) -> int:
    """The exit code of an exception that ends a sub-command.

    Returns:
        :data:`EXIT_BAD_INPUT` for a :class:`~vampc.errors.VampcError`,
        :data:`EXIT_INTERRUPTED` for a :class:`KeyboardInterrupt`, else :data:`EXIT_INTERNAL`.
    """
    if isinstance(error, VampcError):
        return EXIT_BAD_INPUT
    if isinstance(error, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    return EXIT_INTERNAL


def error_line(error: BaseException) -> str:
    """The one line ``vampc`` prints on stderr for an exception that ends a sub-command."""
    code = exit_code(error)
    if code == EXIT_BAD_INPUT:
        return f"vampc: error: {error}"
    if code == EXIT_INTERRUPTED:
        return "vampc: interrupted"
    return (
        f"vampc: internal error: {type(error).__name__}: {error} "
        "(run with --debug for the traceback)"
    )


def run_command(
    command: Callable[[argparse.Namespace], int], args: argparse.Namespace, *, debug: bool
) -> int:
    """Run a sub-command and map what it raises to one stderr line and an exit code.

    Args:
        command: The sub-command function (``args -> exit code``).
        args: Its parsed arguments.
        debug: Re-raise errors (bad input and internal) instead, for the full traceback; a
            Ctrl-C is always reported as one line.

    Returns:
        The command's exit code, or that of :func:`exit_code` for what it raised.
    """
    try:
        return int(command(args))
    except KeyboardInterrupt as e:
        print(error_line(e), file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:
        if debug:
            raise
        print(error_line(e), file=sys.stderr)
        return exit_code(e)
