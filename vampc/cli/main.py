"""The ``vampc`` command line: the parser and the dispatch to one module per sub-command.

Sub-commands: ``run`` and ``scenarios`` (:mod:`vampc.cli.run`), ``compare``
(:mod:`vampc.cli.compare`), ``bench`` (:mod:`vampc.cli.bench`), ``view`` (:mod:`vampc.cli.view`),
``sweep`` (:mod:`vampc.cli.sweep`).
Each module's ``register(subparsers)`` adds its parser and sets ``func``, the command function.
Exit codes (:func:`vampc.cli.common.run_command`, docs/reliability.md): 0 done; 1 a run that
failed after it started (its partial log and ``metrics.json`` with ``"status": "failed"`` are
written) or an internal error (one line pointing to ``--debug``); 2 bad input, found before
anything runs (a :class:`~vampc.errors.VampcError`: one line naming the file, the key and the
fix); 130 interrupted (SIGINT/SIGTERM; the partial log is written, ``"status": "interrupted"``).
Every command runs NumPy's BLAS on one thread unless ``OPENBLAS_NUM_THREADS`` or
``OMP_NUM_THREADS`` is set (:func:`vampc.blas_threads.limit_blas_threads`).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from vampc.blas_threads import limit_blas_threads
from vampc.cli import bench, compare, run, sweep, view
from vampc.cli.common import ArgumentParser, run_command

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``vampc``, with every sub-command registered."""
    parser = ArgumentParser(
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
    subparsers = parser.add_subparsers(
        dest="command", metavar="COMMAND", parser_class=ArgumentParser
    )
    subparsers.required = True
    run.register(subparsers)
    compare.register(subparsers)
    bench.register(subparsers)
    view.register(subparsers)
    sweep.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vampc`` console script; returns the exit code.

    Args:
        argv: The arguments (default: ``sys.argv[1:]``).
    """
    args = build_parser().parse_args(argv)
    # One BLAS thread per process unless the environment chose (vampc/blas_threads.py): the
    # MPC's small products slowed fivefold by OpenBLAS's threads on a busy machine.
    limit_blas_threads()
    debug = bool(args.debug or args.debug_top or os.environ.get("VAMPC_DEBUG") == "1")
    return run_command(args.func, args, debug=debug)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
