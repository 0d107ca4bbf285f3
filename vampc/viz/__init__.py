"""Visualisation of runs in Meshcat: a replay (live server or static HTML) of a finished run.

Importing :mod:`vampc.viz` (or :mod:`vampc.cli.view`) does **not** import meshcat nor start a
server: the names below that need meshcat are loaded from :mod:`vampc.viz.meshcat` on first
access. The scene shows the robot (its URDF visuals), the camera as a frustum, the contact planes,
the feature points, the desired and reference features back-projected to 3-D, the desired and
actual end-effector paths and the contact force as an arrow; time runs through Meshcat's
animation player ("Open Controls" > Animations: play, pause, time slider, speed).

Typical use::

    from vampc.viz import load_run, write_replay_html, MeshcatServer, build_replay

    scenario, data = load_run("runs/two_link_paper-ibvs")
    write_replay_html("replay.html", scenario, data)      # self-contained, no server needed
    with MeshcatServer() as server:                        # live viewer on localhost
        build_replay(server.visualizer, scenario, data)
        print(server.url)
"""

from __future__ import annotations

import importlib
from typing import Any

from vampc.errors import ConfigError, VampcError

__all__ = [
    "LiveRobot",
    "MeshcatServer",
    "RecordingWindow",
    "ReplayData",
    "ReplayInfo",
    "RunDirError",
    "ViewerError",
    "build_replay",
    "load_run",
    "offline_visualizer",
    "replay_html",
    "write_replay_html",
]

_LAZY = frozenset(__all__) - {"RunDirError", "ViewerError"}


class RunDirError(ConfigError):
    """A run folder lacks a file (``trajectory.csv``, ``scenario.yaml``) or holds a bad one.

    The message names the file; like every :class:`~vampc.errors.ConfigError` the command line
    maps it to exit code 2.
    """


class ViewerError(VampcError):
    """The Meshcat viewer could not be started or written (server failure, unwritable file)."""


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module = importlib.import_module("vampc.viz.meshcat")
        return getattr(module, name)
    raise AttributeError(f"module 'vampc.viz' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
