"""Visualisation of runs in Meshcat: a replay (live server or static HTML) of a finished run.

Importing :mod:`vampc.viz` (or :mod:`vampc.cli.view`) does **not** import meshcat nor start a
server: each name below is loaded from its module on first access. The modules, one concept
each:

- :mod:`vampc.viz.replay_data`: :class:`ReplayData` (what a replay draws, from a ``Log`` or a
  run folder's ``trajectory.csv``) and :func:`load_run`; no meshcat.
- :mod:`vampc.viz.robot_visual`: the robot's URDF visuals posed by the scenario's joints.
- :mod:`vampc.viz.frames`: the per-frame kinematics of a replay (visuals, camera, points).
- :mod:`vampc.viz.viewpoint`: the world turned z-up, the scene's size, the viewer camera.
- :mod:`vampc.viz.scene`: :func:`build_replay` draws the scene and its animation into any
  ``meshcat.Visualizer``.
- :mod:`vampc.viz.server`: :class:`MeshcatServer` (the live viewer), :class:`LiveRobot`
  (streaming during a run), :func:`open_in_browser`, :func:`stop_on_termination`.
- :mod:`vampc.viz.offline`: the self-contained static HTML page without a server
  (:func:`offline_visualizer`, :class:`RecordingWindow`, :func:`replay_html`,
  :func:`write_replay_html`).
- :mod:`vampc.viz.errors`: :class:`RunDirError`, :class:`ViewerError`.

The scene shows the robot (its URDF visuals), the camera as a frustum, the contact planes, the
feature points, the desired and reference features back-projected to 3-D, the desired and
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
from typing import TYPE_CHECKING, Any

from vampc.viz.errors import RunDirError, ViewerError

if TYPE_CHECKING:  # the types of the lazily loaded names, for type checkers only
    from vampc.viz.offline import (
        RecordingWindow,
        offline_visualizer,
        replay_html,
        write_replay_html,
    )
    from vampc.viz.replay_data import DEFAULT_FPS, ReplayData, load_run
    from vampc.viz.scene import ReplayInfo, build_replay
    from vampc.viz.server import LiveRobot, MeshcatServer, open_in_browser, stop_on_termination

__all__ = [
    "DEFAULT_FPS",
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
    "open_in_browser",
    "replay_html",
    "stop_on_termination",
    "write_replay_html",
]

# where each lazily loaded name lives
_MODULE_OF = {
    "DEFAULT_FPS": "replay_data",
    "ReplayData": "replay_data",
    "load_run": "replay_data",
    "ReplayInfo": "scene",
    "build_replay": "scene",
    "LiveRobot": "server",
    "MeshcatServer": "server",
    "open_in_browser": "server",
    "stop_on_termination": "server",
    "RecordingWindow": "offline",
    "offline_visualizer": "offline",
    "replay_html": "offline",
    "write_replay_html": "offline",
}


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'vampc.viz' has no attribute {name!r}")
    return getattr(importlib.import_module(f"vampc.viz.{module}"), name)


def __dir__() -> list[str]:
    return sorted(__all__)
