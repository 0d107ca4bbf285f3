"""``vampc sweep``: run a sweep file's campaign on Dask and write its table and report.

``vampc sweep SWEEP.yaml [--scheduler ADDRESS] [--workers N] [--out DIR] [--keep-logs] [-q]``
reads and checks the sweep (:mod:`vampc.sweep.spec`; every effective scenario is validated
before any run starts), runs it on a Dask ``LocalCluster`` of N worker processes (default: one
per CPU) or on the scheduler at ADDRESS (:mod:`vampc.sweep.runner`), and writes into DIR
(default ``runs/sweep-NAME``): ``rows.jsonl`` (each row as it arrives), ``results.parquet``
(one row per run), ``summary.md``, figures and ``worst/KEY.yaml`` (:mod:`vampc.sweep.report`).
Rerunning into the same DIR skips the runs done.

Exit codes: 0 every run has its row (completed or failed: a run that fails is a result of the
sweep, its row says ``status: failed`` and why); 1 some runs were lost by the engine (a worker
died; rerun to retry them) or an internal error; 2 bad input (one line naming the sweep file and
the key; nothing run); 130 interrupted (the rows that arrived are kept; rerun to resume).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from vampc.cli.common import (
    EXIT_INTERNAL,
    EXIT_OK,
    add_command_parser,
    deferred_signals,
)

__all__ = ["cmd_sweep", "register"]


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run ``vampc sweep``; returns the exit code (0, 1 if runs were lost, 130 if interrupted)."""
    from vampc._io import atomic_write_text
    from vampc.errors import ConfigError
    from vampc.sweep.report import write_report
    from vampc.sweep.runner import lock_folder, run_sweep, start_client
    from vampc.sweep.spec import load_sweep, validate_plan

    if args.workers is not None and args.scheduler is not None:
        raise ConfigError(
            "--workers sizes the LocalCluster; with --scheduler the cluster's own workers run",
            key="--workers",
        )
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"needs at least 1 worker, got {args.workers}", key="--workers")
    plan = load_sweep(args.sweep)
    validate_plan(plan)
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{plan.name}"
    if args.quiet:
        logging.getLogger("distributed").setLevel(logging.ERROR)
    with lock_folder(out):
        atomic_write_text(out / "sweep.yaml", plan.file.read_text(encoding="utf-8"))
        client, cluster = start_client(args.scheduler, args.workers)
        try:
            outcome = run_sweep(
                plan, out, client, keep_logs=args.keep_logs, progress=not args.quiet
            )
        except KeyboardInterrupt:
            print(
                f"vampc sweep: interrupted; the finished rows are kept in {out}: rerun the same "
                "command to resume",
                file=sys.stderr,
            )
            raise
        finally:
            _close(client, cluster)
        with deferred_signals():
            summary = write_report(out, plan, outcome.rows)
    if not args.quiet:
        print(
            f"vampc sweep: {plan.name}: {outcome.total} runs ({outcome.skipped} already done, "
            f"{outcome.completed} completed, {outcome.failed} failed, {outcome.lost} lost) -> "
            f"{out / 'results.parquet'}, {summary}"
        )
    if outcome.lost:
        print(
            f"vampc sweep: {outcome.lost} runs were lost by the engine (see their 'reason'); "
            "rerun the same command to retry them",
            file=sys.stderr,
        )
        return EXIT_INTERNAL
    return EXIT_OK


def _close(client: Any, cluster: Any) -> None:
    """Close the client, then the local cluster (if any)."""
    try:
        client.close()
    finally:
        if cluster is not None:
            cluster.close()


def register(subparsers: Any) -> None:
    """Add the ``sweep`` sub-command.

    Args:
        subparsers: The object returned by ``ArgumentParser.add_subparsers()``.
    """
    sweep = add_command_parser(
        subparsers,
        "sweep",
        help="run a sweep file (grid or Monte Carlo campaign) on Dask; one row per run",
        description="Run every run of a sweep file (docs/sweeps.md) on a Dask LocalCluster or "
        "an existing scheduler; write DIR/results.parquet (one row per run), DIR/summary.md "
        "and figures. Rerunning into the same DIR skips the runs done. Exit code 0: every run "
        "has its row (failed runs included); 1: runs lost by the engine (rerun to retry); 2: "
        "bad input (nothing run); 130: interrupted (the finished rows are kept).",
    )
    sweep.add_argument("sweep", help="the sweep YAML file")
    sweep.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="address of a running Dask scheduler (tcp://HOST:8786); its workers need vampc "
        "installed (default: start a LocalCluster on this machine)",
    )
    sweep.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="worker processes of the LocalCluster, one thread each (default: the CPU count)",
    )
    sweep.add_argument(
        "--out",
        "-o",
        default=None,
        help="output folder; an existing one is resumed (default: runs/sweep-NAME)",
    )
    sweep.add_argument(
        "--keep-logs",
        action="store_true",
        help="also write each run's trajectory.csv and scenario.yaml under DIR/runs/KEY/",
    )
    sweep.add_argument(
        "--quiet", "-q", action="store_true", help="no progress bar, nothing printed on success"
    )
    sweep.set_defaults(func=cmd_sweep)
