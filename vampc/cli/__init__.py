"""The ``vampc`` command line, one module per sub-command.

- :mod:`vampc.cli.main`: the parser and the dispatch (:func:`main`, the console script);
- :mod:`vampc.cli.run`: ``vampc run`` and ``vampc scenarios``;
- :mod:`vampc.cli.compare`, :mod:`vampc.cli.bench`, :mod:`vampc.cli.view`,
  :mod:`vampc.cli.sweep`: the other sub-commands;
- :mod:`vampc.cli.common`: what they share (options, run output, exit codes).

Imports run one way: ``main`` -> sub-command modules -> ``common``.
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``vampc`` command line (see :func:`vampc.cli.main.main`); returns the exit code."""
    from vampc.cli.main import main as _main

    return _main(argv)
