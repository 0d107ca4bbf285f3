"""The live Meshcat viewer: Meshcat's server as a subprocess, and a run streamed into it.

- :class:`MeshcatServer`: Meshcat's own server (ZeroMQ and HTTP on 127.0.0.1) started through
  the public ``meshcat.Visualizer()``; :meth:`MeshcatServer.serve_forever` blocks until Ctrl-C,
  SIGTERM or SIGHUP (:func:`stop_on_termination`).
- :class:`LiveRobot`: streams the robot's configuration to such a server while a run is
  simulated, throttled to a wall-clock rate.
- :func:`open_in_browser`: best-effort opening of the viewer's URL.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import signal
import sys
import threading
import time
import warnings
import webbrowser
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

with warnings.catch_warnings():  # meshcat's server module imports a deprecated zmq name
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat

from vampc.viz.errors import ViewerError
from vampc.viz.replay_data import ReplayData
from vampc.viz.robot_visual import RobotVisual
from vampc.viz.scene import ROBOT_NODE, build_replay

if TYPE_CHECKING:
    from vampc.scenario.load import Scenario

__all__ = ["LiveRobot", "MeshcatServer", "open_in_browser", "stop_on_termination"]

FloatArray = NDArray[np.float64]


class MeshcatServer:
    """Meshcat's server as a subprocess (ZeroMQ and HTTP on 127.0.0.1) and a visualizer on it.

    Use it as a context manager, or call :meth:`close`; the subprocess is also killed when the
    Python process exits.

    Attributes:
        visualizer: The ``meshcat.Visualizer`` connected to the server.

    Raises:
        ViewerError: If the server does not start.
    """

    def __init__(self) -> None:
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints the URL itself
                self.visualizer = meshcat.Visualizer()
        except Exception as e:  # RuntimeError from meshcat, zmq errors, OSError
            raise ViewerError(f"the Meshcat server did not start: {e}") from e
        self._closed = False

    @property
    def url(self) -> str:
        """The viewer's web address (``http://127.0.0.1:<port>/static/``)."""
        return str(self.visualizer.url())

    @property
    def zmq_url(self) -> str:
        """The server's ZeroMQ address."""
        return str(self.visualizer.window.zmq_url)

    @property
    def alive(self) -> bool:
        """True while the server subprocess runs."""
        proc = self.visualizer.window.server_proc
        return not self._closed and proc is not None and proc.poll() is None

    def static_html(self) -> str:
        """Meshcat's static HTML of the scene the server holds (``Visualizer.static_html``)."""
        return str(self.visualizer.static_html())

    def serve_forever(
        self, poll_s: float = 0.5, *, sleep: Callable[[float], None] = time.sleep
    ) -> None:
        """Block until Ctrl-C (or SIGTERM / SIGHUP) or until the server exits, then close.

        Args:
            poll_s: How often the server subprocess is checked, s (wall clock).
            sleep: Waits between two checks (``time.sleep``; a test passes its own).

        Raises:
            ViewerError: If the server subprocess exits on its own.
        """
        previous = stop_on_termination()
        try:
            while self.alive:
                sleep(poll_s)
        except KeyboardInterrupt:
            pass
        else:
            if not self._closed:
                code = self.visualizer.window.server_proc.poll()
                raise ViewerError(f"the Meshcat server exited with code {code}")
        finally:
            self.close()
            for signum, handler in previous.items():
                signal.signal(signum, handler)

    def close(self) -> None:
        """Stop the server subprocess and close the connection (idempotent)."""
        if self._closed:
            return
        self._closed = True
        window = self.visualizer.window
        with contextlib.suppress(Exception):
            window.zmq_socket.close(linger=0)
        proc = window.server_proc
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        for stream in (proc.stdout, proc.stderr) if proc is not None else ():
            with contextlib.suppress(Exception):
                stream.close()

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def stop_on_termination() -> dict[int, Any]:
    """Turn SIGTERM / SIGHUP into KeyboardInterrupt (main thread only).

    Returns:
        The previous handlers by signal number (restore them with ``signal.signal``); empty
        outside the main thread, where nothing is changed.
    """
    if threading.current_thread() is not threading.main_thread():
        return {}

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = {}
    for name in ("SIGTERM", "SIGHUP"):
        signum = getattr(signal, name, None)
        if signum is not None:
            previous[signum] = signal.signal(signum, interrupt)
    return previous


def open_in_browser(url: str) -> bool:
    """Open a URL or a file in the default web browser (best effort).

    On Linux without a graphical session (no ``DISPLAY`` / ``WAYLAND_DISPLAY``) and no
    ``BROWSER`` variable nothing is opened: Python would otherwise start a console browser in the
    terminal. The caller prints the URL in any case.

    Returns:
        True if a browser was launched.
    """
    graphical = any(os.environ.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "BROWSER"))
    if sys.platform.startswith("linux") and not graphical:
        return False
    try:
        return bool(webbrowser.open(url, new=2))
    except Exception:  # no browser, or a broken BROWSER variable: the URL is printed anyway
        return False


class LiveRobot:
    """Streams robot configurations to a Meshcat viewer while a run is simulated.

    On creation it draws the scene at the initial state (:meth:`ReplayData.initial`, not
    playing); each call then moves the robot's visuals, at most ``rate_Hz`` times per second of
    wall-clock time (the other calls cost one clock read), so that a fast simulation is slowed
    only by the few updates it sends (one ZeroMQ round trip per visual, ~0.2 ms each). The
    simulation is not paced to real time: a run faster than real time streams sped up.

    Args:
        vis: The visualizer of a :class:`MeshcatServer`.
        scenario: The scenario being simulated.
        rate_Hz: Largest update rate, Hz (wall clock).
        clock: The wall clock, s (``time.perf_counter``; a test passes its own).

    Attributes:
        n_updates: Number of updates sent.

    Raises:
        ViewerError: If ``rate_Hz`` is not > 0 or the robot's visuals cannot be loaded.
    """

    def __init__(
        self,
        vis: meshcat.Visualizer,
        scenario: Scenario,
        *,
        rate_Hz: float = 30.0,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        if not (math.isfinite(rate_Hz) and rate_Hz > 0):
            raise ViewerError(f"the streaming rate must be > 0 Hz, got {rate_Hz}")
        self._vis = vis
        self._visual = RobotVisual(scenario)
        self._period_s = 1.0 / rate_Hz
        self._clock = clock
        self._last_s = -math.inf
        self.n_updates = 0
        build_replay(vis, scenario, ReplayData.initial(scenario), play=False)
        self._nodes = [
            (g, vis[f"{ROBOT_NODE}/visuals/{obj.name}"])
            for g, obj in enumerate(self._visual.visual_model.geometryObjects)
            if obj.parentJoint != 0
        ]
        self._scales = [
            np.diag([*np.asarray(obj.meshScale, dtype=float), 1.0])
            for obj in self._visual.visual_model.geometryObjects
        ]

    def __call__(self, t_s: float, q: FloatArray) -> None:
        """Show configuration ``q`` (rad, (n,)) at time ``t_s`` (s), if an update is due."""
        now = self._clock()
        if now - self._last_s < self._period_s:
            return
        self._last_s = now
        self.update(q)

    def update(self, q: FloatArray) -> None:
        """Show configuration ``q`` (rad, (n,)) now."""
        self._visual.update(np.asarray(q, dtype=float))
        for g, node in self._nodes:
            node.set_transform(self._visual.visual_data.oMg[g].homogeneous @ self._scales[g])
        self.n_updates += 1
