"""The errors of the Meshcat replay (both :class:`~vampc.errors.VampcError`).

The command line maps them to exit code 2 with a one-line message.
"""

from __future__ import annotations

from vampc.errors import ConfigError, VampcError

__all__ = ["RunDirError", "ViewerError"]


class RunDirError(ConfigError):
    """A run folder lacks a file (``trajectory.csv``, ``scenario.yaml``) or holds a bad one.

    The message names the file; like every :class:`~vampc.errors.ConfigError` the command line
    maps it to exit code 2.
    """


class ViewerError(VampcError):
    """The Meshcat viewer could not be started or written (server failure, unwritable file)."""
