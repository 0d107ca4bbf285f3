"""Command-line parts of the Meshcat viewer: ``vampc view`` and ``vampc run --viz / --html``.

``vampc.cli.main`` wires these in: :func:`register` adds the ``view`` sub-command;
:func:`add_run_options` adds ``--viz`` and ``--html FILE`` to ``run`` and
:func:`handle_run_options` acts on them once the run is written. Nothing here imports meshcat
until one of these options is actually used.

``vampc run --viz`` replays the run in Meshcat right after the simulation has finished, with the
animation player's time controls. To also watch the robot *during* the run, start the viewer
before simulating with :func:`start_run_viewer` and pass its ``on_step(t_s, q)`` to the
simulator's per-step hook (``vampc.sim.loop.simulate(..., on_step=...)``; it streams the robot
at ~30 Hz of wall-clock time). A run that fails or is interrupted is not replayed (its files are
written; ``vampc view`` replays them). The ``--html`` page is written atomically.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from vampc.cli.common import EXIT_OK, add_command_parser

__all__ = [
    "RunViewer",
    "add_run_options",
    "cmd_view",
    "handle_run_options",
    "register",
    "start_run_viewer",
]


def _fps(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of frames/s, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"the frame rate must be > 0, got {text}")
    return value


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``view`` sub-command to ``vampc``'s sub-parsers.

    Args:
        subparsers: The object returned by ``ArgumentParser.add_subparsers()``.

    Returns:
        The ``view`` parser.
    """
    view = add_command_parser(
        subparsers,
        "view",
        help="replay a finished run in Meshcat (live viewer, or a static HTML file)",
        description="Replay a run folder written by `vampc run` (trajectory.csv and "
        "scenario.yaml) in Meshcat: the robot, the camera frustum, the contact planes, the "
        "feature points (red), the desired (green) and reference (orange) features "
        "back-projected to 3-D, the desired and actual end-effector paths and the contact force "
        "(magenta arrow; commanded force: translucent green). Without --html, starts a Meshcat "
        "server on 127.0.0.1, prints its URL and serves until Ctrl-C. Time controls: "
        "'Open Controls' > Animations (play, pause, time slider, speed).",
    )
    view.add_argument("run_dir", metavar="RUN_DIR", help="a folder written by `vampc run`")
    view.add_argument(
        "--html",
        metavar="FILE",
        default=None,
        help="write a self-contained static HTML replay to FILE instead of starting a server "
        "(opens in any browser, offline)",
    )
    view.add_argument(
        "--no-open", action="store_true", help="do not open a web browser (just print the URL)"
    )
    view.add_argument(
        "--scenario",
        metavar="FILE",
        default=None,
        help="scenario YAML file or shipped scenario name of the run "
        "(default: RUN_DIR/scenario.yaml)",
    )
    view.add_argument(
        "--fps",
        type=_fps,
        default=None,
        help="animation frames per simulated second (default: 50)",
    )
    view.set_defaults(func=cmd_view)
    return view


def cmd_view(args: argparse.Namespace) -> int:
    """Run ``vampc view``; returns the exit code (0)."""
    from vampc.scenario.load import resolve_scenario
    from vampc.viz import DEFAULT_FPS, load_run

    scenario_file = None if args.scenario is None else resolve_scenario(args.scenario)
    scenario, data = load_run(args.run_dir, scenario_file)
    options = {"fps": args.fps or DEFAULT_FPS}
    if args.html is not None:
        _write_html(args.html, scenario, data, options, open_browser=not args.no_open)
        return EXIT_OK
    _serve(scenario, data, options, open_browser=not args.no_open, prog="vampc view")
    return EXIT_OK


def add_run_options(run_parser: argparse.ArgumentParser) -> None:
    """Add ``--viz`` and ``--html FILE`` to the ``run`` sub-command."""
    group = run_parser.add_argument_group("visualisation")
    group.add_argument(
        "--viz",
        action="store_true",
        help="show the run in Meshcat: starts a server on 127.0.0.1, prints its URL, streams "
        "the robot during the run, then replays it and serves until Ctrl-C",
    )
    group.add_argument(
        "--html",
        metavar="FILE",
        default=None,
        help="after the run, write a self-contained static HTML replay to FILE",
    )


class RunViewer:
    """A Meshcat server that shows a run live (:func:`start_run_viewer`) and then replays it.

    Attributes:
        server: The :class:`~vampc.viz.server.MeshcatServer`.
        on_step: ``on_step(t_s, q)`` streams the robot (throttled to ~30 Hz wall clock); pass it
            to the simulator's per-step hook.
    """

    def __init__(self, scenario: Any, *, rate_Hz: float = 30.0) -> None:
        from vampc.viz import LiveRobot, MeshcatServer

        self.server = MeshcatServer()
        try:
            self.on_step = LiveRobot(self.server.visualizer, scenario, rate_Hz=rate_Hz)
        except BaseException:
            self.server.close()
            raise

    def close(self) -> None:
        """Stop the server."""
        self.server.close()


def start_run_viewer(args: argparse.Namespace, scenario: Any) -> RunViewer | None:
    """Before a run: with ``--viz``, start the viewer and print its URL (else return None).

    Optional: pass ``viewer.on_step`` to the simulator to watch the run live, and the viewer to
    :func:`handle_run_options` to replay the run in the same browser tab afterwards.
    """
    if not getattr(args, "viz", False):
        return None
    from vampc.viz import open_in_browser

    viewer = RunViewer(scenario)
    print(f"vampc run: Meshcat viewer at {viewer.server.url} (live during the run)", flush=True)
    open_in_browser(viewer.server.url)
    return viewer


def handle_run_options(
    args: argparse.Namespace, scenario: Any, log: Any, viewer: RunViewer | None = None
) -> None:
    """Act on ``--viz`` / ``--html`` once a run has finished and been written.

    With ``--viz`` this replays the run in Meshcat (in ``viewer``'s server if given, else a new
    one), prints the URL and serves until Ctrl-C.

    Args:
        args: The parsed ``run`` arguments (``viz``, ``html``, optionally ``quiet``).
        scenario: The run's :class:`~vampc.scenario.load.Scenario`.
        log: The run's :class:`~vampc.sim.loop.Log`.
        viewer: The viewer of :func:`start_run_viewer`, if one was started before the run.

    Raises:
        ViewerError: If the HTML cannot be written or the server does not start.
    """
    viz = bool(getattr(args, "viz", False))
    html = getattr(args, "html", None)
    if not viz and html is None:
        if viewer is not None:
            viewer.close()
        return
    from vampc.viz import ReplayData

    data = ReplayData.from_log(log)
    quiet = bool(getattr(args, "quiet", False))
    try:
        if html is not None:
            _write_html(html, scenario, data, {}, open_browser=False, quiet=quiet)
    except BaseException:
        if viewer is not None:
            viewer.close()
        raise
    if viz:
        _serve(
            scenario,
            data,
            {},
            open_browser=viewer is None,
            prog="vampc run",
            server=None if viewer is None else viewer.server,
        )
    elif viewer is not None:
        viewer.close()


def _write_html(
    path: str | Path,
    scenario: Any,
    data: Any,
    options: dict[str, Any],
    *,
    open_browser: bool,
    quiet: bool = False,
) -> Path:
    from vampc.viz import open_in_browser, write_replay_html

    out = write_replay_html(path, scenario, data, **options)
    if not quiet:
        print(f"Meshcat replay written to {out} (open it in any web browser)")
    if open_browser:
        open_in_browser(out.resolve().as_uri())
    return out


def _serve(
    scenario: Any,
    data: Any,
    options: dict[str, Any],
    *,
    open_browser: bool,
    prog: str,
    server: Any = None,
) -> None:
    import signal

    from vampc.viz import MeshcatServer, build_replay, open_in_browser, stop_on_termination

    if server is None:
        server = MeshcatServer()
    try:
        info = build_replay(server.visualizer, scenario, data, **options)
    except BaseException:
        server.close()
        raise
    previous = stop_on_termination()  # SIGTERM/SIGHUP -> KeyboardInterrupt from here on
    try:
        print(
            f"{prog}: Meshcat replay of {scenario.name} ({info.duration_s:.2f} s, "
            f"{info.n_frames} frames) at {server.url}",
            flush=True,
        )
        print("  time controls: 'Open Controls' > Animations; press Ctrl-C to stop", flush=True)
        if open_browser:
            open_in_browser(server.url)
    except KeyboardInterrupt:  # Ctrl-C before serving started: stop just as cleanly
        server.close()
    else:
        server.serve_forever()  # until Ctrl-C; raises ViewerError if the server dies
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    print(f"{prog}: viewer stopped")
