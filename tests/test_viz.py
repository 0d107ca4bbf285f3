"""The Meshcat replay: run folders, the scene, the CLI, and real renders in headless Chromium.

The browser tests (``-m browser`` selects them) load the static HTML replay and the live
Meshcat server in headless Chromium, take screenshots and check the pixels: the robot is drawn
(screenshots with and without the robot differ), the animation plays (the final frame differs
from the first), and the live viewer shows the same scene as the static file. Set
``VAMPC_VIZ_SHOTS=DIR`` to keep the screenshots in DIR.
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from browser import chromium_missing, chromium_path, differing_pixels, read_png, screenshot

from vampc.errors import ConfigError, VampcError

REPO_ROOT = Path(__file__).resolve().parents[1]
SCENARIO_DIR = REPO_ROOT / "scenarios"

needs_chromium = pytest.mark.skipif(chromium_path() is None, reason=chromium_missing())


# --------------------------------------------------------------------------------------------
# Fixtures: short runs written as run folders
# --------------------------------------------------------------------------------------------


def _write_run_dir(out: Path, scenario_name: str, duration_s: float) -> tuple[Path, Any, Any]:
    """Simulate a shipped scenario briefly and write a run folder like `vampc run` does."""
    from vampc.scenario.load import load_scenario
    from vampc.sim.loop import simulate

    source = SCENARIO_DIR / f"{scenario_name}.yaml"
    scenario = load_scenario(source)
    log = simulate(scenario, duration_s=duration_s)
    out.mkdir(parents=True, exist_ok=True)
    log.write_csv(out / "trajectory.csv")
    (out / "metrics.json").write_text(json.dumps({"scenario": scenario.name}) + "\n")
    data = yaml.safe_load(source.read_text(encoding="utf-8"))
    if data["robot"].get("urdf"):
        data["robot"]["urdf"] = str((source.parent / data["robot"]["urdf"]).resolve())
    (out / "scenario.yaml").write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return out, scenario, log


@pytest.fixture(scope="module")
def two_link_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any, Any]:
    """A 1 s run of the paper's two-link scenario: (run folder, scenario, log)."""
    return _write_run_dir(tmp_path_factory.mktemp("two_link_run"), "two_link_paper", 1.0)


@pytest.fixture(scope="module")
def ur5_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any, Any]:
    """A 0.5 s run of the UR5 table scenario: (run folder, scenario, log)."""
    return _write_run_dir(tmp_path_factory.mktemp("ur5_run"), "ur5_table", 0.5)


@pytest.fixture(scope="module")
def shots(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where screenshots go (``VAMPC_VIZ_SHOTS`` keeps them)."""
    keep = os.environ.get("VAMPC_VIZ_SHOTS")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        return Path(keep)
    return tmp_path_factory.mktemp("shots")


def _view_parser() -> argparse.ArgumentParser:
    from vampc.cli.view import add_run_options, register

    parser = argparse.ArgumentParser(prog="vampc")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    run = sub.add_parser("run")
    add_run_options(run)
    return parser


def _commands(html: str) -> list[dict[str, Any]]:
    """The Meshcat commands inlined in a static HTML page, UUIDs blanked."""
    import umsgpack

    def blank(obj: Any) -> Any:
        if isinstance(obj, dict):
            return {
                k: "uuid"
                if k == "uuid" or (k in ("geometry", "material") and isinstance(v, str))
                else blank(v)
                for k, v in obj.items()
            }
        if isinstance(obj, list):
            return [blank(v) for v in obj]
        return obj

    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]*)"', html)
    return [blank(umsgpack.unpackb(base64.b64decode(b))) for b in blobs]


def _page_template(html: str) -> str:
    """A static HTML page without its drawing commands and whitespace."""
    blob = r'fetch\("data:application/octet-binary;base64,[A-Za-z0-9+/=]*"\)'
    without = re.sub(blob, "", html)
    assert "octet-binary" not in without and len(without) > 100_000  # the viewer script stays
    return re.sub(r"\s+", "", without)


# --------------------------------------------------------------------------------------------
# No meshcat at import time
# --------------------------------------------------------------------------------------------


def test_import_vampc_does_not_import_meshcat() -> None:
    """Neither importing vampc.viz nor reading a run folder's data loads meshcat."""
    code = (
        "import sys, vampc, vampc.cli.main, vampc.viz, vampc.cli.view\n"
        "parser = vampc.cli.main.build_parser()\n"
        "from vampc.viz import DEFAULT_FPS, ReplayData, load_run\n"
        "bad = sorted(m for m in sys.modules if m == 'meshcat' or m.startswith('meshcat.'))\n"
        "assert not bad, bad\n"
        "from vampc.viz import build_replay\n"
        "assert 'meshcat' in sys.modules\n"  # the check above can fail
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


class _Untouchable:
    """Fails the test on any attribute access."""

    def __getattr__(self, name: str) -> Any:
        raise AssertionError(f"handle_run_options touched .{name}")


class _FakeViewer:
    """Records :meth:`close` calls (a stand-in for vampc.cli.view.RunViewer)."""

    def __init__(self) -> None:
        self.closed = 0

    def close(self) -> None:
        self.closed += 1


def test_handle_run_options_without_flags_is_a_no_op(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without --viz / --html: no file, the run is not read, a viewer started before is closed."""
    from vampc.cli.view import handle_run_options

    monkeypatch.chdir(tmp_path)
    args = argparse.Namespace(viz=False, html=None)
    handle_run_options(args, scenario=_Untouchable(), log=_Untouchable())
    viewer = _FakeViewer()
    handle_run_options(args, _Untouchable(), _Untouchable(), viewer)  # type: ignore[arg-type]
    assert viewer.closed == 1
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------------------------
# Run folders
# --------------------------------------------------------------------------------------------


def test_replay_data_from_csv_matches_the_log(two_link_run: tuple[Path, Any, Any]) -> None:
    from vampc.viz import ReplayData

    run_dir, _, log = two_link_run
    from_csv = ReplayData.from_csv(run_dir / "trajectory.csv")
    from_log = ReplayData.from_log(log)
    assert from_csv.n_rows == log.n_steps
    for field in dataclasses.fields(ReplayData):
        written = getattr(from_log, field.name)
        np.testing.assert_allclose(
            getattr(from_csv, field.name), written, rtol=5e-10, atol=0.0, err_msg=field.name
        )
        np.testing.assert_array_equal(written, getattr(log, field.name), err_msg=field.name)


def test_subsample_keeps_the_ends(two_link_run: tuple[Path, Any, Any]) -> None:
    from vampc.viz import ReplayData, ViewerError

    data = ReplayData.from_log(two_link_run[2])
    sub = data.subsample(50.0)
    assert sub.t_s[0] == data.t_s[0] and sub.t_s[-1] == data.t_s[-1]
    np.testing.assert_allclose(np.diff(sub.t_s), 0.02, atol=1e-9)
    with pytest.raises(ViewerError, match="frame rate"):
        data.subsample(0.0)


def test_load_run(two_link_run: tuple[Path, Any, Any]) -> None:
    from vampc.viz import load_run

    run_dir, scenario, log = two_link_run
    loaded, data = load_run(run_dir)
    assert loaded.name == scenario.name
    np.testing.assert_allclose(data.q, log.q, rtol=5e-10)
    np.testing.assert_allclose(data.reference_features_px, log.reference_features_px, rtol=5e-10)


def test_load_run_errors(two_link_run: tuple[Path, Any, Any], tmp_path: Path) -> None:
    from vampc.viz import RunDirError, load_run

    with pytest.raises(RunDirError, match="run folder not found"):
        load_run(tmp_path / "nowhere")
    with pytest.raises(RunDirError, match=r"no trajectory\.csv") as info:
        load_run(tmp_path)
    assert isinstance(info.value, ConfigError) and isinstance(info.value, VampcError)
    assert str(tmp_path) in str(info.value)

    run_dir = two_link_run[0]
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "trajectory.csv").write_bytes((run_dir / "trajectory.csv").read_bytes())
    with pytest.raises(RunDirError, match="--scenario"):
        load_run(partial)
    with pytest.raises(RunDirError, match="2 joint columns but the scenario's robot has 6"):
        load_run(partial, SCENARIO_DIR / "ur5_table.yaml")
    (partial / "trajectory.csv").write_text("t,q_0\n")
    with pytest.raises(RunDirError, match="no rows"):
        load_run(partial, SCENARIO_DIR / "two_link_paper.yaml")
    (partial / "trajectory.csv").write_text("t,q_0\n0.0,abc\n")
    with pytest.raises(RunDirError, match="cannot read"):
        load_run(partial, SCENARIO_DIR / "two_link_paper.yaml")
    (partial / "trajectory.csv").write_text("t,q_0\n0.0,1.0\n")
    with pytest.raises(RunDirError, match="no column 'f_x'") as info:
        load_run(partial, SCENARIO_DIR / "two_link_paper.yaml")
    assert info.value.file == partial / "trajectory.csv"


def test_vampc_view_exit_code_2_on_a_bad_run_dir(tmp_path: Path, capsys: Any) -> None:
    from vampc.cli.main import build_parser, main

    commands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert "view" in commands.choices
    assert main(["view", str(tmp_path), "--no-open"]) == 2
    err = capsys.readouterr().err
    assert "no trajectory.csv" in err and str(tmp_path) in err


# --------------------------------------------------------------------------------------------
# The scene
# --------------------------------------------------------------------------------------------


def test_build_replay_scene(two_link_run: tuple[Path, Any, Any]) -> None:
    import umsgpack

    from vampc.viz import ReplayData, build_replay, offline_visualizer

    _, scenario, log = two_link_run
    vis = offline_visualizer()
    info = build_replay(vis, scenario, ReplayData.from_log(log), fps=50.0)
    assert info.n_frames == 51 and info.fps == pytest.approx(50.0)
    assert info.duration_s == pytest.approx(1.0)
    np.testing.assert_allclose(info.rotation_world_to_viewer @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    root = vis.window.tree["meshcat"]["vampc"]
    for name in ("robot", "camera", "planes", "features", "desired_features", "force", "path"):
        assert name in root, name
    visuals = root["robot"]["visuals"]
    assert {"link1_0", "link2_0", "tool_0"} <= set(visuals)
    animation = umsgpack.unpackb(vis.window.tree.animation)
    paths = {a["path"] for a in animation["animations"]}
    assert "/meshcat/vampc/robot/visuals/link2_0" in paths
    assert "/meshcat/vampc/force/measured/shaft" in paths
    clip = next(a["clip"] for a in animation["animations"] if a["path"].endswith("link2_0"))
    assert {t["name"] for t in clip["tracks"]} == {".position", ".quaternion"}
    assert len(clip["tracks"][0]["keys"]) == 51


def test_eye_in_hand_camera_moves_with_its_mount(tmp_path: Path) -> None:
    import umsgpack

    from vampc.scenario.load import load_scenario
    from vampc.viz import ReplayData, build_replay, offline_visualizer

    data = yaml.safe_load((SCENARIO_DIR / "ur5_table.yaml").read_text(encoding="utf-8"))
    data["camera"].pop("eye_to_hand")
    data["camera"]["eye_in_hand"] = {"frame": "tool0", "position_m": [0.0, 0.0, -0.2]}
    data["features"] = {
        "frame": "world",
        "points_m": [[0.4, 0.1, 0.3], [0.5, 0.1, 0.3], [0.5, 0.2, 0.3], [0.4, 0.2, 0.3]],
    }
    path = tmp_path / "eye_in_hand.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    scenario = load_scenario(path)
    replay = ReplayData.initial(scenario, 1.0)
    q = replay.q.copy()
    q[:, 0] += np.linspace(0.0, 0.2, replay.n_rows)  # turn the base joint
    replay = dataclasses.replace(replay, q=q)
    vis = offline_visualizer()
    build_replay(vis, scenario, replay)
    animation = umsgpack.unpackb(vis.window.tree.animation)
    clip = next(a["clip"] for a in animation["animations"] if a["path"] == "/meshcat/vampc/camera")
    track = next(t for t in clip["tracks"] if t["name"] == ".position")
    for key, q_i in zip(track["keys"], q, strict=True):
        expected = scenario.camera.transform_camera_to_world(q_i, scenario.robot)[:3, 3]
        np.testing.assert_allclose(key["value"], expected, atol=1e-9)


def test_static_html_is_self_contained(two_link_run: tuple[Path, Any, Any]) -> None:
    from vampc.viz import ReplayData, replay_html

    _, scenario, log = two_link_run
    html = replay_html(scenario, ReplayData.from_log(log))
    assert "new MeshCat.Viewer" in html
    assert "<script src" not in html and "<link" not in html  # the viewer script is inlined
    assert "viewer.connect" not in html  # no websocket
    urls = set(re.findall(r"https?://[^\s\"'<>)\\]+", html))
    assert urls <= {"http://www.w3.org/1999/xhtml"}, urls  # an XML namespace, never fetched
    kinds = [c["type"] for c in _commands(html)]
    assert kinds.count("set_animation") == 1 and "set_object" in kinds


def test_vampc_view_html(two_link_run: tuple[Path, Any, Any], tmp_path: Path, capsys: Any) -> None:
    out = tmp_path / "sub" / "replay.html"
    args = _view_parser().parse_args(
        ["view", str(two_link_run[0]), "--html", str(out), "--no-open"]
    )
    assert args.func(args) == 0
    assert out.stat().st_size > 100_000
    assert str(out) in capsys.readouterr().out


def test_run_html_option(two_link_run: tuple[Path, Any, Any], tmp_path: Path) -> None:
    from vampc.cli.view import handle_run_options

    _, scenario, log = two_link_run
    out = tmp_path / "run.html"
    args = _view_parser().parse_args(["run", "--html", str(out)])
    assert args.viz is False
    handle_run_options(args, scenario, log)
    assert "new MeshCat.Viewer" in out.read_text(encoding="utf-8")


def test_live_server_serves_the_same_scene(two_link_run: tuple[Path, Any, Any]) -> None:
    from vampc.viz import MeshcatServer, ReplayData, build_replay, replay_html

    _, scenario, log = two_link_run
    data = ReplayData.from_log(log)
    with MeshcatServer() as server:
        assert server.url.startswith("http://127.0.0.1:")
        build_replay(server.visualizer, scenario, data)
        live = server.static_html()
        assert server.alive
    assert not server.alive
    offline = replay_html(scenario, data)
    assert _commands(live) == _commands(offline)
    # the page around the commands is Meshcat's own (vampc.viz.offline copies its template;
    # only whitespace may differ)
    assert _page_template(offline) == _page_template(live)


def test_serve_forever_stops_on_ctrl_c_and_on_a_dead_server() -> None:
    import signal

    from vampc.viz import MeshcatServer, ViewerError

    server = MeshcatServer()
    server.visualizer.window.server_proc.kill()
    server.visualizer.window.server_proc.wait()
    with pytest.raises(ViewerError, match="exited"):
        server.serve_forever(poll_s=0.01)
    assert not server.alive

    before = signal.getsignal(signal.SIGTERM)
    waits: list[tuple[float, Any]] = []

    def interrupt(seconds: float) -> None:  # Ctrl-C during the first wait
        waits.append((seconds, signal.getsignal(signal.SIGTERM)))
        raise KeyboardInterrupt

    server = MeshcatServer()
    server.serve_forever(poll_s=0.25, sleep=interrupt)
    assert len(waits) == 1 and waits[0][0] == 0.25
    assert waits[0][1] is not before  # SIGTERM stops the wait while serving ...
    assert signal.getsignal(signal.SIGTERM) is before  # ... and is restored afterwards
    assert not server.alive


@pytest.fixture
def no_blocking(monkeypatch: Any) -> dict[str, list[str]]:
    """Make serving return at once and record what would be opened in a browser."""
    import vampc.viz.server as vs

    calls: dict[str, list[str]] = {"opened": [], "served": []}

    def serve(self: Any, poll_s: float = 0.5, **kwargs: Any) -> None:
        calls["served"].append(self.url)
        self.close()

    monkeypatch.setattr(vs.MeshcatServer, "serve_forever", serve)

    def record(url: str) -> bool:
        calls["opened"].append(url)
        return True

    monkeypatch.setattr(vs, "open_in_browser", record)
    return calls


def test_vampc_view_serves(
    two_link_run: tuple[Path, Any, Any], no_blocking: dict[str, list[str]], capsys: Any
) -> None:
    parser = _view_parser()
    args = parser.parse_args(["view", str(two_link_run[0]), "--fps", "25"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    url = no_blocking["served"][0]
    assert url in out and "51 frames" not in out and "26 frames" in out
    assert no_blocking["opened"] == [url]
    args = parser.parse_args(["view", str(two_link_run[0]), "--no-open"])
    assert args.func(args) == 0
    assert len(no_blocking["opened"]) == 1
    with pytest.raises(SystemExit):
        parser.parse_args(["view", str(two_link_run[0]), "--fps", "0"])


def test_run_viz_streams_then_replays_in_the_same_server(
    two_link_run: tuple[Path, Any, Any], no_blocking: dict[str, list[str]], capsys: Any
) -> None:
    from vampc.cli.view import handle_run_options, start_run_viewer

    _, scenario, log = two_link_run
    args = _view_parser().parse_args(["run", "--viz"])
    viewer = start_run_viewer(args, scenario)
    assert viewer is not None
    for i in range(0, log.n_steps, 10):
        viewer.on_step(float(log.t_s[i]), log.q[i])
    streamed = viewer.on_step.n_updates
    assert streamed >= 1  # the first step is always shown
    viewer.on_step.update(log.q[-1])
    assert viewer.on_step.n_updates == streamed + 1
    handle_run_options(args, scenario, log, viewer)
    assert no_blocking["served"] == [viewer.server.url]
    assert no_blocking["opened"] == [viewer.server.url]  # opened once, before the run
    assert not viewer.server.alive
    assert start_run_viewer(_view_parser().parse_args(["run"]), scenario) is None


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_vampc_view_serves_until_interrupted(
    two_link_run: tuple[Path, Any, Any], signame: str
) -> None:
    import signal
    import urllib.request

    code = (
        "import argparse, sys\n"
        "from vampc.cli.view import register\n"
        "parser = argparse.ArgumentParser(prog='vampc')\n"
        "register(parser.add_subparsers(dest='command'))\n"
        "args = parser.parse_args(sys.argv[1:])\n"
        "sys.exit(args.func(args))\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-u", "-c", code, "view", str(two_link_run[0]), "--no-open"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines: list[str] = []
        while not lines or "Ctrl-C" not in lines[-1]:
            line = proc.stdout.readline()  # type: ignore[union-attr]
            assert line, f"vampc view exited early: {proc.stderr.read()}"  # type: ignore[union-attr]
            lines.append(line)
        url = re.search(r"http://127\.0\.0\.1:\d+/static/", "".join(lines)).group(0)  # type: ignore[union-attr]
        with urllib.request.urlopen(url, timeout=10) as response:
            assert b"MeshCat.Viewer" in response.read()
        proc.send_signal(getattr(signal, signame))
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "viewer stopped" in out
    with pytest.raises(OSError):  # the server is gone too
        urllib.request.urlopen(url, timeout=5)


class _StepClock:
    """A wall clock that advances ``step_s`` per reading."""

    def __init__(self, step_s: float) -> None:
        self.step_s = step_s
        self.readings = 0

    def __call__(self) -> float:
        self.readings += 1
        return (self.readings - 1) * self.step_s


def test_live_robot_sends_only_the_throttled_updates(two_link_run: tuple[Path, Any, Any]) -> None:
    """At 30 Hz, 1001 steps read 1 ms apart send 30 updates (t = 0, 34, ..., 986 ms); the other
    steps read the clock and send nothing; an update places every moving visual at q."""
    import umsgpack

    from vampc.viz import LiveRobot, ViewerError, offline_visualizer
    from vampc.viz.robot_visual import RobotVisual

    _, scenario, log = two_link_run
    visual = RobotVisual(scenario)
    n_moving = sum(visual.moving)
    vis = offline_visualizer()
    clock = _StepClock(1e-3)
    stream = LiveRobot(vis, scenario, rate_Hz=30.0, clock=clock)
    sent_before = vis.window.n_commands
    assert log.n_steps == 1001
    for i in range(log.n_steps):
        stream(float(log.t_s[i]), log.q[i])
    assert clock.readings == log.n_steps
    assert stream.n_updates == 30
    assert vis.window.n_commands - sent_before == 30 * n_moving

    stream.update(log.q[-1])
    node = vis.window.tree["meshcat"]["vampc"]["robot"]["visuals"]["link2_0"]
    sent = np.array(umsgpack.unpackb(node.transform)["matrix"]).reshape(4, 4).T
    visual.update(log.q[-1])
    g = visual.visual_model.getGeometryId("link2_0")
    np.testing.assert_allclose(sent[:3, 3], visual.visual_data.oMg[g].translation, atol=1e-6)
    with pytest.raises(ViewerError, match="> 0 Hz"):
        LiveRobot(vis, scenario, rate_Hz=0.0)


# --------------------------------------------------------------------------------------------
# Real renders in headless Chromium
# --------------------------------------------------------------------------------------------


def _render_static(
    scenario: Any,
    log: Any,
    out_png: Path,
    *,
    budget_ms: int = 1500,
    size: tuple[int, int] = (1024, 768),
    **options: Any,
) -> np.ndarray:
    from vampc.viz import ReplayData, write_replay_html

    html = write_replay_html(
        out_png.with_suffix(".html"), scenario, ReplayData.from_log(log), **options
    )
    return read_png(screenshot(html.resolve().as_uri(), out_png, budget_ms=budget_ms, size=size))


def _assert_not_blank(image: np.ndarray) -> None:
    """At least 3 % of the pixels stand out from the background (a vertical gradient).

    A page showing only Meshcat's background has 0 % (but ~170 colours, so counting colours
    would not do); the scenes here have 11-22 %. The top rows (the "Open Controls" bar) are
    skipped.
    """
    body = image[24:]
    background = np.median(body, axis=1, keepdims=True)
    drawn = float(np.mean(np.max(np.abs(body - background), axis=2) > 24))
    assert drawn > 0.03, f"only {100 * drawn:.2f} % of the pixels differ from the background"


@pytest.fixture(scope="module")
def two_link_static(two_link_run: tuple[Path, Any, Any], shots: Path) -> dict[str, np.ndarray]:
    """Screenshots of the two-link static HTML: first frame, without robot, final frame."""
    if chromium_path() is None:
        pytest.skip(chromium_missing())
    _, scenario, log = two_link_run
    return {
        "first": _render_static(scenario, log, shots / "two_link_static.png", play=False),
        "empty": _render_static(
            scenario, log, shots / "two_link_static_no_robot.png", play=False, show_robot=False
        ),
        # the 1 s clip played to its end (the robot stays at its final pose) against the first
        # frame, in a smaller window: software WebGL renders every frame of a playing animation
        "first_small": _render_static(
            scenario, log, shots / "two_link_static_small.png", play=False, size=(640, 480)
        ),
        "final_small": _render_static(
            scenario, log, shots / "two_link_static_final.png", budget_ms=2500, size=(640, 480)
        ),
    }


@pytest.mark.browser
@needs_chromium
def test_static_html_two_link_in_chromium(two_link_static: dict[str, np.ndarray]) -> None:
    first, empty = two_link_static["first"], two_link_static["empty"]
    _assert_not_blank(first)
    robot_pixels = differing_pixels(first, empty)
    assert robot_pixels > 8000, f"the robot covers only {robot_pixels} px"
    moved = differing_pixels(two_link_static["first_small"], two_link_static["final_small"])
    assert moved > 1500, f"the animation moved only {moved} px"


@pytest.mark.browser
@needs_chromium
def test_static_html_ur5_in_chromium(ur5_run: tuple[Path, Any, Any], shots: Path) -> None:
    _, scenario, log = ur5_run
    with_robot = _render_static(scenario, log, shots / "ur5_static.png", play=False, budget_ms=3000)
    empty = _render_static(
        scenario, log, shots / "ur5_static_no_robot.png", play=False, show_robot=False
    )
    _assert_not_blank(with_robot)
    robot_pixels = differing_pixels(with_robot, empty)
    assert robot_pixels > 30000, f"the UR5 meshes cover only {robot_pixels} px"


@pytest.mark.browser
@needs_chromium
def test_live_viewer_in_chromium(
    two_link_run: tuple[Path, Any, Any], two_link_static: dict[str, np.ndarray], shots: Path
) -> None:
    from vampc.viz import MeshcatServer, ReplayData, build_replay

    _, scenario, log = two_link_run
    with MeshcatServer() as server:
        build_replay(server.visualizer, scenario, ReplayData.from_log(log), play=False)
        live = read_png(screenshot(server.url, shots / "two_link_live.png", budget_ms=2000))
    _assert_not_blank(live)
    robot_pixels = differing_pixels(live, two_link_static["empty"])
    assert robot_pixels > 8000, f"the robot covers only {robot_pixels} px in the live viewer"
    # the live viewer shows the same scene as the static file
    same = differing_pixels(live, two_link_static["first"])
    assert same < 0.01 * live.shape[0] * live.shape[1], f"{same} px differ from the static HTML"


@pytest.mark.browser
@needs_chromium
@pytest.mark.parametrize("scenario_name", ["ur5_table_mujoco", "panda_eye_in_hand"])
def test_mujoco_run_html_replay_in_chromium(
    tmp_path: Path, shots: Path, scenario_name: str
) -> None:
    """A MuJoCo run (0.3 s) replayed by ``vampc run --html``: the robot's meshes show."""
    from vampc.cli.main import main
    from vampc.viz import load_run, write_replay_html

    run_dir, html = tmp_path / "run", shots / f"{scenario_name}_static.html"
    argv = ["run", scenario_name, "--duration", "0.3", "--no-plots", "--out", str(run_dir)]
    assert main([*argv, "--html", str(html)]) == 0
    with_robot = read_png(
        screenshot(html.resolve().as_uri(), html.with_suffix(".png"), budget_ms=3000)
    )
    scenario, data = load_run(run_dir)
    empty_html = write_replay_html(
        shots / f"{scenario_name}_no_robot.html", scenario, data, play=False, show_robot=False
    )
    empty = read_png(screenshot(empty_html.resolve().as_uri(), empty_html.with_suffix(".png")))
    _assert_not_blank(with_robot)
    robot_pixels = differing_pixels(with_robot, empty)
    assert robot_pixels > 30000, f"the {scenario_name} meshes cover only {robot_pixels} px"
