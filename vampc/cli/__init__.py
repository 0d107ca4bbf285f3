"""The ``vampc`` command line: :func:`main` dispatches to one module per sub-command."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``vampc`` command line (see :func:`vampc.cli.main.main`)."""
    from vampc.cli.main import main as _main

    return _main(argv)
