"""The ``vampc`` command line.

Sub-commands: ``run``, ``scenarios`` (and, where installed, ``compare``, ``bench``, ``view``).
A :class:`~vampc.errors.VampcError` (bad input) prints one line and exits with code 2; any other
exception is an internal error: one line pointing to ``--debug`` and exit code 1.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from vampc.errors import ConfigError, VampcError

__all__ = ["add_common_arguments", "main", "prepare_output_dir", "write_run"]

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2


class _ArgumentParser(argparse.ArgumentParser):
    """argparse with exit code 2 and a one-line message (argparse's own default is 2 too)."""

    def error(self, message: str) -> Any:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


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


def add_common_arguments(
    parser: argparse.ArgumentParser,
    *,
    out_default: str,
    duration_help: str = "simulated duration in s (default: the scenario's)",
    plots: bool = True,
) -> None:
    """Add the options ``run``, ``compare`` and ``bench`` share.

    Adds the optional SCENARIO positional, ``--out``, ``--duration``, ``--no-plots`` (unless
    ``plots`` is False) and ``--quiet``.
    """
    parser.add_argument(
        "scenario",
        nargs="?",
        default=None,
        help="scenario YAML file (default: the shipped two-link paper scenario)",
    )
    parser.add_argument("--out", "-o", default=None, help=f"output folder (default: {out_default})")
    parser.add_argument("--duration", type=float, default=None, help=duration_help)
    if plots:
        parser.add_argument("--no-plots", action="store_true", help="do not draw figures")
    parser.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")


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
    """A short two-column text table of the main metrics."""
    width = max(len(label) for _, label in SUMMARY_ROWS)
    lines = [f"{label:<{width}}  {_fmt(metrics.get(key))}" for key, label in SUMMARY_ROWS]
    return "\n".join(lines)


def write_run(log: Any, scenario: Any, out: Path, *, plots: bool = True) -> dict[str, Any]:
    """Write ``trajectory.csv``, ``metrics.json`` (and figures) of a run into ``out``."""
    from vampc.analysis.metrics import compute_metrics

    metrics = compute_metrics(log, scenario)
    log.write_csv(out / "trajectory.csv")
    (out / "scenario.yaml").write_text(scenario.to_yaml(), encoding="utf-8")
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    if plots:
        from vampc.analysis.plots import write_run_figures

        write_run_figures(log, scenario, out)
    return metrics


def _cmd_run(args: argparse.Namespace) -> int:
    from vampc.cli.view import handle_run_options, start_run_viewer
    from vampc.scenario.load import load_scenario
    from vampc.sim.loop import build_controller, simulate

    scenario = load_scenario(args.scenario)
    controller = build_controller(scenario, args.controller)
    out = prepare_output_dir(args.out or Path("runs") / f"{scenario.name}-{controller.name}")
    viewer = start_run_viewer(args, scenario)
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
    handle_run_options(args, scenario, log, viewer)
    return EXIT_OK


def _cmd_scenarios(args: argparse.Namespace) -> int:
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


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``vampc``."""
    parser = _ArgumentParser(
        prog="vampc",
        description="Vision/force model predictive control of robot manipulators "
        "(visual-admittance MPC): run, compare and benchmark controllers on YAML scenarios.",
    )
    parser.add_argument(
        "--debug",
        dest="debug_top",
        action="store_true",
        help="show the full traceback of any error",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_ArgumentParser)
    sub.add_parser = _with_common_options(sub.add_parser)  # type: ignore[method-assign]
    sub.required = True

    run = sub.add_parser(
        "run",
        help="simulate one controller on a scenario and write its log and metrics",
        description="Simulate the closed loop of one controller on a scenario. Writes "
        "DIR/trajectory.csv (one row per plant step), DIR/metrics.json and figures.",
    )
    add_common_arguments(run, out_default="runs/SCENARIO-CONTROLLER")
    run.add_argument(
        "--controller",
        "-c",
        default=None,
        help="controller name (default: the scenario's controller.name)",
    )
    from vampc.cli import view as viz_cli  # no meshcat import until --viz/--html is used

    viz_cli.add_run_options(run)
    run.set_defaults(func=_cmd_run)

    scen = sub.add_parser("scenarios", help="list the shipped scenarios, one line each")
    scen.add_argument("--paths", action="store_true", help="also print each file's path")
    scen.set_defaults(func=_cmd_scenarios)

    from vampc.cli import bench, compare

    compare.register_cli(sub)
    bench.register_cli(sub)
    viz_cli.register_cli(sub)

    return parser


def _common_options() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", help="show the full traceback of any error")
    return common


def _with_common_options(add_parser: Callable[..., Any]) -> Callable[..., Any]:
    def add(*args: Any, **kwargs: Any) -> Any:
        kwargs.setdefault("parents", [_common_options()])
        return add_parser(*args, **kwargs)

    return add


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vampc`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = getattr(args, "debug", False) or args.debug_top or os.environ.get("VAMPC_DEBUG") == "1"
    try:
        return int(args.func(args))
    except VampcError as e:
        if debug:
            raise
        print(f"vampc: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("vampc: interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        if debug:
            raise
        print(
            f"vampc: internal error: {type(e).__name__}: {e} (run with --debug for the traceback)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
