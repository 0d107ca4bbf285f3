"""The self-contained static HTML replay, written without starting a Meshcat server.

Meshcat's public API makes a static page with ``Visualizer.static_html()``, which asks the
visualizer's *window* for the scene (``window.get_scene()``); ``meshcat.Visualizer(window=...)``
accepts any window. :class:`RecordingWindow` is such a window: it keeps the scene tree in memory
(Meshcat's own ``meshcat.servers.tree``), applying each command as Meshcat's server does, and
renders the page from it with Meshcat's own ``create_command`` and viewer script
(``meshcat.viewer_assets_path()``). Only the page template is not reachable through Meshcat's
API (:func:`_static_page`). The page inlines the viewer's JavaScript and every command, so it
opens in any browser without network access.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import umsgpack

with warnings.catch_warnings():  # meshcat's server module imports a deprecated zmq name
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat
    from meshcat.servers.tree import SceneTree, find_node, walk
    from meshcat.servers.zmqserver import create_command

from vampc._io import atomic_write_text
from vampc.viz.errors import ViewerError
from vampc.viz.scene import build_replay

if TYPE_CHECKING:
    from vampc.scenario.load import Scenario
    from vampc.viz.replay_data import ReplayData

__all__ = ["RecordingWindow", "offline_visualizer", "replay_html", "write_replay_html"]


class RecordingWindow:
    """A ``meshcat.Visualizer`` window that keeps the scene in memory instead of a server.

    It applies each command to a scene tree exactly as Meshcat's ZeroMQ server does, so that
    :meth:`get_scene` (what ``Visualizer.static_html()`` asks for) returns the same static HTML
    as the server's ``get_scene``, with no server and no network.

    Attributes:
        tree: The scene tree (``meshcat.servers.tree.SceneTree``).
        n_commands: Number of commands received.
    """

    web_url: str | None = None
    server_proc: None = None

    def __init__(self) -> None:
        self.tree = SceneTree()
        self.n_commands = 0

    def send(self, command: Any) -> None:
        """Apply a Meshcat command (anything with a ``lower()`` giving ``type`` and ``path``).

        Raises:
            ViewerError: For a command a static scene cannot hold (e.g. ``capture_image``).
        """
        data = command.lower()
        kind = data["type"]
        path = [part for part in str(data.get("path", "")).split("/") if part]
        packed = umsgpack.packb(data)
        self.n_commands += 1
        if kind == "delete":
            if path:
                parent = find_node(self.tree, path[:-1])
                parent.pop(path[-1], None)
            else:
                self.tree = SceneTree()
            return
        node = find_node(self.tree, path)
        if kind == "set_transform":
            node.transform = packed
        elif kind == "set_object":
            node.object = packed
            node.properties = []
        elif kind == "set_property":
            node.properties.append(packed)
        elif kind == "set_animation":
            node.animation = packed
        else:
            raise ViewerError(f"unsupported Meshcat command {kind!r} in an offline scene")

    def get_scene(self) -> str:
        """The static HTML of the scene (Meshcat's viewer script and the commands inlined).

        The commands come in the order of Meshcat's server: per node, depth first, its object,
        its properties, its transform and its animation.
        """
        commands = []
        for node in walk(self.tree):
            if node.object is not None:
                commands.append(create_command(node.object))
            for prop in node.properties:
                commands.append(create_command(prop))
            if node.transform is not None:
                commands.append(create_command(node.transform))
            if node.animation is not None:
                commands.append(create_command(node.animation))
        return _static_page(_viewer_script(), "".join(commands))

    def open(self) -> None:
        """Offline scenes have no URL to open."""
        raise ViewerError("an offline Meshcat scene has no server to open; write its HTML")

    def wait(self) -> str:
        """Nothing to wait for: there is no server."""
        return "ok"

    def get_image(self) -> None:
        """Offline scenes cannot render images."""
        raise ViewerError("an offline Meshcat scene cannot capture images")


def offline_visualizer() -> meshcat.Visualizer:
    """A ``meshcat.Visualizer`` drawing into a :class:`RecordingWindow` (no server)."""
    return meshcat.Visualizer(window=RecordingWindow())


def replay_html(scenario: Scenario, data: ReplayData, **options: Any) -> str:
    """The self-contained static HTML replay of a run (no server, no network needed).

    Args:
        scenario: The run's scenario.
        data: The run's data.
        **options: Keyword arguments of :func:`~vampc.viz.scene.build_replay`.

    Returns:
        The HTML text.
    """
    vis = offline_visualizer()
    build_replay(vis, scenario, data, **options)
    return str(vis.static_html())


def write_replay_html(
    path: str | Path, scenario: Scenario, data: ReplayData, **options: Any
) -> Path:
    """Write :func:`replay_html` to ``path`` (parent folders are created), atomically.

    Raises:
        ViewerError: If the file cannot be written.
    """
    out = Path(path)
    html = replay_html(scenario, data, **options)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, html)
    except OSError as e:
        raise ViewerError(f"{out}: cannot write the HTML replay ({e.strerror or e})") from e
    return out


def _viewer_script() -> str:
    """Meshcat's viewer JavaScript (``viewer/dist/main.min.js`` of its public assets folder)."""
    path = Path(meshcat.viewer_assets_path()) / "dist" / "main.min.js"
    try:
        return path.read_text(encoding="utf-8")
    except OSError as e:  # pragma: no cover - a broken meshcat installation
        raise ViewerError(f"cannot read Meshcat's viewer script {path}: {e}") from e


def _static_page(viewer_script: str, commands: str) -> str:
    """Meshcat's static page around its viewer script and the scene's drawing commands.

    Why a copy: meshcat-python 0.3.2 builds this page only inside its server's ``get_scene``
    handler (``meshcat.servers.zmqserver.ZMQWebSocketBridge.handle_zmq``), with no function of
    its own to call; the template below is that page (one line wrapped).
    ``tests/test_viz.py::test_live_server_serves_the_same_scene`` checks that it still
    matches the server's page, so a Meshcat upgrade that changes the page is noticed.

    Args:
        viewer_script: Meshcat's ``main.min.js``.
        commands: The scene as ``create_command`` JavaScript snippets.
    """
    return _STATIC_PAGE.format(mainminjs=viewer_script, commands=commands)


_STATIC_PAGE = """
                <!DOCTYPE html>
                <html>
                    <head> <meta charset=utf-8> <title>MeshCat</title> </head>
                    <body>
                        <div id="meshcat-pane">
                        </div>
                        <script>
                            {mainminjs}
                        </script>
                        <script>
                            var viewer = new MeshCat.Viewer(
                                document.getElementById("meshcat-pane"));
                            {commands}
                        </script>
                         <style>
                            body {{margin: 0; }}
                            #meshcat-pane {{
                                width: 100vw;
                                height: 100vh;
                                overflow: hidden;
                            }}
                        </style>
                        <script id="embedded-json"></script>
                    </body>
                </html>
            """
