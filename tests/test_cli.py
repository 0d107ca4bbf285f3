"""Tests of the ``vampc`` command line: ``run``, ``scenarios``, exit codes and error lines."""

from __future__ import annotations

import json
import os
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import vampc.sim.loop
from vampc.cli.main import main
from vampc.controllers.base import controller_names
from vampc.errors import ConfigError
from vampc.scenario.load import load_scenario, resolve_scenario, shipped_scenarios

REPO_ROOT = Path(__file__).resolve().parents[1]
REQUIRED_METRICS = (
    "convergence_time_s",
    "force_overshoot_N",
    "force_rms_error_N",
    "peak_force_above_command_N",
    "settled_force_error_N",
    "release_time_s",
    "first_contact_peak_force_N",
    "max_commanded_torque_Nm",
    "torque_limit_violation_Nm",
    "image_bound_violation_px",
    "image_rms_error_px",
    "realtime_factor",
    "mpc_solve_ms",
)


def strict_json(text: str) -> Any:
    def refuse(name: str) -> Any:
        raise AssertionError(f"metrics.json is not standard JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def bad_input_line(capsys: pytest.CaptureFixture[str], args: list[str]) -> str:
    """Run ``vampc ARGS``; it must exit with 2 and print exactly one error line, no traceback."""
    code = main(args)
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("vampc: error: "), lines[0]
    assert out == ""
    return lines[0]


def run_args(scenario: Path | str | None, out: Path, *extra: str) -> list[str]:
    args = ["run"] + ([str(scenario)] if scenario is not None else [])
    return [*args, "--out", str(out), "--no-plots", "--duration", "0.05", "--quiet", *extra]


# --------------------------------------------------------------------------------------------------
# vampc run
# --------------------------------------------------------------------------------------------------


def test_run_writes_the_log_and_the_metrics(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = main(["run", "--out", str(out), "--no-plots", "--duration", "0.2"])
    stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    assert "Traceback" not in stderr
    assert f"two_link_paper with 'proposed' -> {out}" in stdout
    assert "approach convergence time [s]" in stdout
    csv = out / "trajectory.csv"
    assert csv.is_file()
    header = csv.read_text(encoding="utf-8").splitlines()[0].split(",")
    assert header[:3] == ["t", "q_0", "q_1"]
    assert header[-1] == "sr_1"
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert data.shape == (201, len(header))
    assert data[-1, 0] == pytest.approx(0.2)
    metrics = strict_json((out / "metrics.json").read_text(encoding="utf-8"))
    for key in REQUIRED_METRICS:
        assert key in metrics, key
    assert metrics["scenario"] == "two_link_paper"
    assert metrics["controller"] == "proposed"
    assert metrics["convergence_time_s"] is None  # 0.2 s is too short to converge
    assert metrics["torque_limit_violation_Nm"] == 0.0
    assert metrics["max_commanded_torque_Nm"] > 0.0
    assert metrics["realtime_factor"] > 0.0
    solve = metrics["mpc_solve_ms"]  # the MPC runs at 50 Hz: 11 solves in 0.2 s
    assert solve["count"] == 11 and 0 < solve["median"] <= solve["p95"] <= solve["max"]
    assert not list(out.glob("*.png")) and not list(out.glob("*.pdf"))  # --no-plots


def test_run_folder_keeps_a_loadable_copy_of_the_scenario(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main(run_args(REPO_ROOT / "scenarios" / "ur5_table.yaml", out)) == 0
    assert capsys.readouterr().out == ""  # --quiet
    copy = load_scenario(out / "scenario.yaml")
    assert copy.name == "ur5_table"
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert len(header) == 1 + 4 * 6 + 7 + 3 * 8


def test_run_creates_nested_output_folders(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "a" / "b" / "c"
    assert main(run_args(None, out)) == 0
    assert (out / "metrics.json").is_file()
    assert not (out / ".vampc-write-test").exists()


def test_run_controller_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(run_args(None, out, "--controller", "ibvs")) == 0
    assert strict_json((out / "metrics.json").read_text())["controller"] == "ibvs"


@pytest.mark.parametrize("name", ["ur5_table", "ur5_table.yaml"])
def test_run_a_shipped_scenario_by_name(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # no file of that name here: the name is resolved
    out = tmp_path / "run"
    assert main(run_args(name, out)) == 0
    assert strict_json((out / "metrics.json").read_text())["scenario"] == "ur5_table"


def test_a_file_wins_over_a_shipped_name(
    write_scenario, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = write_scenario({"name": "local_copy"}, name="ur5_table.yaml")
    monkeypatch.chdir(path.parent)
    assert resolve_scenario("ur5_table.yaml") == Path("ur5_table.yaml")
    assert resolve_scenario("ur5_table") == REPO_ROOT / "scenarios" / "ur5_table.yaml"
    assert resolve_scenario(None).name == "two_link_paper.yaml"


def test_unknown_scenario_name_lists_the_shipped_ones(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    line = bad_input_line(capsys, run_args("ur6_table", tmp_path / "out"))
    assert line.startswith("vampc: error: ur6_table: scenario file not found"), line
    for path in shipped_scenarios():
        assert path.stem in line


@pytest.mark.parametrize("command", ["run", "compare"])
def test_help_lists_the_controller_names(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps the help text
    assert "one of: " + ", ".join(controller_names()) in text
    assert "`vampc scenarios` lists them" in text


# --------------------------------------------------------------------------------------------------
# vampc scenarios
# --------------------------------------------------------------------------------------------------


def test_scenarios_lists_the_shipped_ones(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = [line.split()[0] for line in lines]
    assert "two_link_paper" in names
    assert "ur5_table" in names
    paper = next(line for line in lines if line.startswith("two_link_paper"))
    assert "Paper Section 5" in paper


def test_scenarios_paths(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios", "--paths"]) == 0
    out = capsys.readouterr().out
    assert str(REPO_ROOT / "scenarios" / "ur5_table.yaml") in out


# --------------------------------------------------------------------------------------------------
# Bad input: exit code 2 and one line
# --------------------------------------------------------------------------------------------------


def test_missing_scenario_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nowhere.yaml"
    line = bad_input_line(capsys, run_args(missing, tmp_path / "out"))
    assert str(missing) in line
    assert "scenario file not found" in line
    assert not (tmp_path / "out").exists()


def test_unparsable_yaml(write_scenario, tmp_path: Path, capsys) -> None:
    path = write_scenario(text="robot: [1, 2\ncamera: {\n")
    line = bad_input_line(capsys, run_args(path, tmp_path / "out"))
    assert str(path) in line
    assert "YAML does not parse at line 2, column 7" in line


def key_error(key: str, value: Any, text: str, case: str) -> Any:
    """A :func:`test_bad_scenario` case: ``key`` set to ``value``, a line naming it and ``text``."""
    return pytest.param({key: value}, [f"key '{key}'", text], id=case)


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        pytest.param({"bogus": 1}, ["key 'bogus'", "unknown key", "expected one of"], id="unknown"),
        key_error("camera.eye_to_hand.bogus", 1, "position_world_m, rpy_rad", "unknown-nested"),
        key_error("camera.frame_rate_Hz", "fast", "valid number", "wrong-type"),
        key_error("camera.frame_rate_Hz", -50.0, "finite number > 0", "negative-camera-rate"),
        key_error("simulation.plant_rate_Hz", -1000.0, "finite number > 0", "negative-plant-rate"),
        key_error("force_sensor.rate_Hz", -1.0, "finite number > 0", "negative-force-rate"),
        key_error("robot.urdf", "missing.urdf", "URDF file not found", "missing-urdf"),
        pytest.param(
            {"robot.ee_frame": "gripper"},
            ["unknown end-effector frame 'gripper'", "tool"],
            id="unknown-ee-frame",
        ),
        key_error(
            "initial_state.q_rad", [-1.0, 0.0], "outside the image bounds", "feature-outside-image"
        ),
        pytest.param(
            {"controller.params": {"ibvs": {"bogus": 1.0}}},
            ["key 'controller.params.ibvs.bogus'", "unknown parameter"],
            id="unknown-controller-parameter",
        ),
        pytest.param(
            {"controller.params": {"nope": {}}},
            ["key 'controller.params.nope'", "unknown controller 'nope'"],
            id="params-for-unknown-controller",
        ),
        pytest.param(
            {"controller.name": "nope"}, ["unknown controller 'nope'", "ibvs"], id="bad-controller"
        ),
    ],
)
def test_bad_scenario(
    write_scenario, tmp_path: Path, capsys, overrides: dict[str, Any], expected: list[str]
) -> None:
    path = write_scenario(overrides, name="bad.yaml")
    line = bad_input_line(capsys, run_args(path, tmp_path / "out"))
    for text in expected:
        assert text in line, line
    if "controller.name" not in overrides:  # ControllerError: no file (see the report)
        assert str(path) in line
    assert not (tmp_path / "out" / "metrics.json").exists()


@pytest.mark.parametrize("option", ["--controller", "-c"])
def test_unknown_controller_option(
    option: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    line = bad_input_line(capsys, run_args(None, tmp_path / "out", option, "nope"))
    assert line == (
        "vampc: error: unknown controller 'nope'; choose one of: " + ", ".join(controller_names())
    )
    assert not (tmp_path / "out").exists()


def test_unwritable_output_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    regular_file = tmp_path / "file.txt"
    regular_file.write_text("not a folder")
    out = regular_file / "run"
    line = bad_input_line(capsys, run_args(None, out))
    assert str(out) in line
    assert "output folder cannot be written" in line


@pytest.mark.parametrize("duration", ["-1", "0", "nan", "inf"])
def test_bad_duration(tmp_path: Path, capsys: pytest.CaptureFixture[str], duration: str) -> None:
    args = ["run", "--out", str(tmp_path / "out"), "--no-plots", "--duration", duration]
    line = bad_input_line(capsys, args)
    assert "duration (--duration) must be a finite number > 0 s" in line
    assert list(tmp_path.iterdir()) == []  # refused before anything is written


@pytest.mark.parametrize(
    "args",
    [[], ["frobnicate"], ["run", "--bogus"], ["run", "--duration", "abc"]],
    ids=["no-command", "unknown-command", "unknown-option", "bad-number"],
)
def test_usage_errors_exit_2_with_one_line(
    args: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    assert "error:" in err


def bad_input_in_process(command: list[str], cwd: Path) -> list[str]:
    """Run ``command`` in a fresh process; it exits 2 without a traceback: its stderr lines."""
    result = subprocess.run(command, capture_output=True, text=True, timeout=120, cwd=cwd)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    return result.stderr.strip().splitlines()


def test_console_script_end_to_end(write_scenario, tmp_path: Path) -> None:
    """The real console script (or `python -m vampc.cli`) in a fresh process."""
    script = Path(sys.executable).parent / "vampc"
    command = [str(script)] if script.is_file() else [sys.executable, "-m", "vampc.cli"]
    path = write_scenario({"camera.frame_rate_Hz": -50.0}, name="negative_rate.yaml")
    lines = bad_input_in_process(
        [*command, "run", str(path), "--out", str(tmp_path / "out"), "--no-plots"], tmp_path
    )
    assert len(lines) == 1, lines
    assert lines[0].startswith("vampc: error: ")
    assert "camera.frame_rate_Hz" in lines[0]
    assert str(path) in lines[0]


def test_module_entry_point_missing_file(tmp_path: Path) -> None:
    lines = bad_input_in_process(
        [sys.executable, "-m", "vampc.cli", "run", "nowhere.yaml", "--no-plots"], tmp_path
    )
    names = ", ".join(path.stem for path in shipped_scenarios())
    assert lines == [
        "vampc: error: nowhere.yaml: scenario file not found, nor a shipped scenario name "
        f"(shipped: {names})"
    ]


@pytest.mark.parametrize("module", ["run", "compare", "bench", "view", "common"])
def test_sub_command_modules_do_not_import_the_dispatcher(module: str) -> None:
    """The imports run one way: main -> {run, compare, bench, view} -> common."""
    code = (
        "import sys\n"
        f"import vampc.cli.{module}\n"
        "assert 'vampc.cli.main' not in sys.modules, sorted(sys.modules)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_every_sub_command_takes_debug() -> None:
    from vampc.cli.main import build_parser

    parser = build_parser()
    for argv in (["run"], ["scenarios"], ["compare"], ["bench"], ["view", "RUN_DIR"]):
        assert parser.parse_args([*argv, "--debug"]).debug is True, argv
        assert parser.parse_args(argv).debug is False, argv


# --------------------------------------------------------------------------------------------------
# Internal errors: exit code 1 and a pointer to --debug
# --------------------------------------------------------------------------------------------------


def _boom(*args: Any, **kwargs: Any) -> Any:
    raise RuntimeError("boom")


def test_internal_error_exit_1_mentions_debug(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(vampc.sim.loop, "simulate", _boom)
    monkeypatch.delenv("VAMPC_DEBUG", raising=False)
    code = main(run_args(None, tmp_path / "out"))
    err = capsys.readouterr().err
    assert code == 1
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "internal error" in lines[0]
    assert "RuntimeError: boom" in lines[0]
    assert "--debug" in lines[0]


@pytest.mark.parametrize(
    ("position", "env"),
    [("top", None), ("sub", None), (None, "1")],
    ids=["vampc --debug run", "vampc run --debug", "VAMPC_DEBUG=1"],
)
def test_debug_shows_the_exception(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, position: str | None, env: str | None
) -> None:
    monkeypatch.setattr(vampc.sim.loop, "simulate", _boom)
    if env is None:
        monkeypatch.delenv("VAMPC_DEBUG", raising=False)
    else:
        monkeypatch.setenv("VAMPC_DEBUG", env)
    args = run_args(None, tmp_path / "out")
    if position == "top":
        args = ["--debug", *args]
    elif position == "sub":
        args = [*args, "--debug"]
    with pytest.raises(RuntimeError, match="boom"):
        main(args)


def test_debug_reraises_bad_input(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="scenario file not found"):
        main(["--debug", *run_args(tmp_path / "nowhere.yaml", tmp_path / "out")])


def test_keyboard_interrupt(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def interrupt(*args: Any, **kwargs: Any) -> Any:
        raise KeyboardInterrupt

    monkeypatch.setattr(vampc.sim.loop, "simulate", interrupt)
    assert main(run_args(None, tmp_path / "out")) == 130
    assert capsys.readouterr().err.strip() == "vampc: interrupted"


# --------------------------------------------------------------------------------------------------
# The full paper run
# --------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_full_paper_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "paper"
    assert main(["run", "--out", str(out), "--no-plots", "--quiet"]) == 0
    metrics = strict_json((out / "metrics.json").read_text())
    assert metrics["convergence_time_s"] is not None
    assert metrics["convergence_time_s"] < 1.5
    assert metrics["torque_limit_violation_Nm"] == 0.0
    assert metrics["image_bound_violation_px"] == 0.0
    assert metrics["image_rms_error_px"] is not None
    assert metrics["force_rms_error_N"] is not None
    data = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert data.shape[0] == 5001


# --------------------------------------------------------------------------------------------------
# No data lost: failed and interrupted runs, output folders, atomic files (docs/reliability.md)
# --------------------------------------------------------------------------------------------------

VAMPC = [sys.executable, "-m", "vampc.cli"]
FIGURES = ("force", "image_error", "image_trajectory", "position", "torque")


def assert_whole_run_folder(out: Path) -> dict[str, Any]:
    """Every file of a run folder parses, nothing temporary is left in it or beside it.

    Returns:
        Its metrics.json.
    """
    from matplotlib.image import imread

    from vampc.sim.log import read_trajectory_csv

    names = sorted(p.name for p in out.iterdir())
    assert {"trajectory.csv", "metrics.json", "scenario.yaml"} <= set(names), names
    assert not [n for n in names if n.startswith(".")], names  # no temporary file
    beside = [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]
    assert beside in ([], [f".{out.name}.lock"]), beside  # no staging or old folder
    metrics = strict_json((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["status"] in ("completed", "failed", "interrupted")
    load_scenario(out / "scenario.yaml")
    if metrics["rows"] > 0:
        columns = read_trajectory_csv(out / "trajectory.csv")
        assert columns["t_s"].shape == (metrics["rows"],)
    else:
        header = (out / "trajectory.csv").read_text(encoding="ascii").splitlines()
        assert len(header) == 1 and header[0].startswith("t,q_0,")
    for name in names:
        if name.endswith(".png"):
            assert imread(out / name).ndim == 3, name  # the whole image decodes
    return metrics


def scenario_with(write_scenario, name: str, overrides: dict[str, Any]) -> Path:
    return write_scenario(overrides, name=f"{name}.yaml")


@pytest.fixture
def stiff_wall(write_scenario) -> Path:
    """The paper scenario with a wall of 1e9 N/m: `classical` diverges at first contact
    (t ~ 0.45 s; the exact step is chaotic), `pvfc` completes 0.6 s."""
    return scenario_with(
        write_scenario, "stiff_wall", {"environment.planes.0.stiffness_N_per_m": 1.0e9}
    )


@pytest.fixture
def weak_motors(write_scenario) -> Path:
    """The paper scenario with 5 N m motors, below the gravity load: `proposed`'s elastic QP
    becomes infeasible (t ~ 0.26 s). Without the MPC's deadline: ProxSuite needs more than its
    5 ms to certify that, and a step cut short returns the warm start instead of failing."""
    overrides = {"robot.torque_limit_Nm": 5.0, "controller.params.proposed.sqp.deadline_ms": None}
    return scenario_with(write_scenario, "weak_motors", overrides)


@pytest.mark.parametrize(
    ("scenario", "controller", "reason"),
    [
        ("stiff_wall", "classical", "non-finite"),
        ("weak_motors", "proposed", "the elastic MPC QP is infeasible"),
    ],
)
def test_a_failed_run_writes_its_log_and_exits_1(
    request: pytest.FixtureRequest, tmp_path: Path, scenario: str, controller: str, reason: str
) -> None:
    path = request.getfixturevalue(scenario)
    out = tmp_path / "out"
    command = [*VAMPC, "run", str(path), "-c", controller, "--duration", "0.6", "--no-plots"]
    result = subprocess.run(
        [*command, "-q", "--out", str(out)], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 1, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("vampc: error: the run failed at t = "), lines[0]
    assert reason in lines[0] and f"its log up to the failure is in {out}" in lines[0]
    metrics = assert_whole_run_folder(out)
    assert metrics["status"] == "failed"
    assert reason in metrics["reason"] and "\n" not in metrics["reason"]
    assert metrics["controller"] == controller
    t_s = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1, ndmin=2)[:, 0]
    assert 0.1 < metrics["failed_at_s"] < 0.6
    assert metrics["rows"] == t_s.size > 0
    # the rows before the step that failed (and that step's row if its plant step diverged)
    assert metrics["failed_at_s"] in (pytest.approx(t_s[-1]), pytest.approx(t_s[-1] + 1e-3))
    assert metrics["max_commanded_torque_Nm"] > 0  # metrics of the partial log


def test_debug_shows_the_failure_after_writing_the_log(
    weak_motors: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from vampc.errors import SolverError
    from vampc.sim.log import SimulationFailed

    monkeypatch.delenv("VAMPC_DEBUG", raising=False)
    out = tmp_path / "out"
    args = ["run", str(weak_motors), "--duration", "0.6", "--no-plots", "-q", "--debug"]
    with pytest.raises(SimulationFailed, match="the elastic MPC QP is infeasible") as info:
        main([*args, "--out", str(out)])
    assert isinstance(info.value.__cause__, SolverError)  # the traceback shows the cause
    assert assert_whole_run_folder(out)["status"] == "failed"


def test_a_completed_run_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(run_args(None, out)) == 0
    metrics = assert_whole_run_folder(out)
    assert metrics["status"] == "completed" and "reason" not in metrics
    assert metrics["rows"] == 51


class Running:
    """A ``vampc`` command in a subprocess, its stderr on a pseudo-terminal (so that it shows its
    progress bar, which tells how far the simulation is)."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        import fcntl
        import pty
        import struct
        import termios

        master, slave = pty.openpty()
        # a terminal 120 columns wide (tqdm draws nothing on a terminal of width 0)
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
        self.proc = subprocess.Popen(
            [*VAMPC, *args],
            cwd=cwd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=slave,
        )
        os.close(slave)
        self.master = master
        self.stderr = b""

    def _read(self, timeout_s: float) -> bool:
        """Read what stderr has (waiting up to timeout_s); False once it is closed."""
        ready, _, _ = select.select([self.master], [], [], timeout_s)
        if not ready:
            return True
        try:
            chunk = os.read(self.master, 65536)
        except OSError:  # EIO: the process closed its terminal
            return False
        self.stderr += chunk
        return bool(chunk)

    def wait_simulated(self, t_s: float) -> None:
        """Wait until the progress bar shows at least t_s simulated seconds."""
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            done = [
                float(x) for x in re.findall(rb"(\d+\.\d\d)/\d+\.\d\d s simulated", self.stderr)
            ]
            if done and max(done) >= t_s:
                return
            assert self.proc.poll() is None, self.stderr.decode(errors="replace")
            self._read(0.5)
        raise AssertionError(f"the run did not reach t = {t_s} s: {self.stderr[-500:]!r}")

    def finish(self) -> tuple[int, list[str]]:
        """Wait for the exit; its code and stderr lines (progress bar removed)."""
        deadline = time.monotonic() + 300
        while self.proc.poll() is None and time.monotonic() < deadline:
            self._read(0.2)
        while self._read(0.2):
            pass
        os.close(self.master)
        code = self.proc.wait(timeout=60)
        self.proc.stdout.close()  # type: ignore[union-attr]
        text = self.stderr.decode(errors="replace").replace("\r", "\n")
        lines = [line.strip() for line in text.splitlines()]
        return code, [line for line in lines if line and "s simulated" not in line]


def long_run(out: Path, *extra: str) -> list[str]:
    """A run far longer than the tests wait (they stop it): the paper scenario for 60 s."""
    return ["run", "--duration", "60", "--no-plots", "--out", str(out), *extra]


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_interrupted_run_writes_the_log_so_far_and_exits_130(
    tmp_path: Path, signum: signal.Signals
) -> None:
    out = tmp_path / "out"
    run = Running(long_run(out), tmp_path)
    run.wait_simulated(0.2)
    run.proc.send_signal(signum)
    code, lines = run.finish()
    assert code == 130, lines
    name = signal.Signals(signum).name
    assert lines[-1].startswith("vampc: interrupted at t = "), lines
    assert lines[-1].endswith(f" ({name} received); the log so far is in {out}"), lines
    metrics = assert_whole_run_folder(out)
    assert metrics["status"] == "interrupted"
    assert metrics["reason"] == f"{name} received"
    assert metrics["interrupted_at_s"] >= 0.2
    assert metrics["rows"] == round(metrics["interrupted_at_s"] * 1000)  # rows before that step
    t_s = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)[:, 0]
    assert t_s.size == metrics["rows"]
    np.testing.assert_allclose(t_s, 1e-3 * np.arange(t_s.size), atol=1e-9)


def test_signals_during_the_final_writes_never_truncate_a_file(tmp_path: Path) -> None:
    """Once the run is written into its staging folder, a burst of SIGINT and SIGTERM: the
    writes (figures included) finish, the folder is whole, the command exits 130."""
    out = tmp_path / "out"
    run = Running(["run", "--duration", "0.3", "--out", str(out)], tmp_path)
    deadline = time.monotonic() + 300
    while not list(tmp_path.glob(".out.partial-*/trajectory.csv")):  # the final writes began
        assert run.proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.005)
    for signum in [signal.SIGINT, signal.SIGTERM] * 3:  # ~0.1 s; drawing 5 figures takes longer
        run.proc.send_signal(signum)
        time.sleep(0.02)
    code, lines = run.finish()
    assert code == 130, lines
    assert lines[-1] == "vampc: interrupted", lines
    metrics = assert_whole_run_folder(out)
    assert metrics["status"] == "completed"
    assert sorted(p.stem for p in out.glob("*.png")) == sorted(FIGURES)


def test_a_second_run_into_a_busy_folder_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    first = Running(long_run(out), tmp_path)
    first.wait_simulated(0.1)
    second = subprocess.run(
        [*VAMPC, *run_args(None, out, "-c", "ibvs", "--overwrite")],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert second.returncode == 2, second.stderr
    assert second.stderr.strip() == (
        f"vampc: error: {out}: output folder is in use by another vampc command "
        f"(pid {first.proc.pid}): wait for it to end, or choose another --out"
    )
    first.proc.send_signal(signal.SIGINT)
    code, lines = first.finish()
    assert code == 130, lines
    metrics = assert_whole_run_folder(out)
    assert (metrics["controller"], metrics["status"]) == ("proposed", "interrupted")


def test_a_killed_run_leaves_the_previous_folder_whole(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(run_args(None, out, "-c", "ibvs")) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    killed = Running(long_run(out, "--overwrite"), tmp_path)
    killed.wait_simulated(0.1)
    killed.proc.kill()  # SIGKILL: nothing can be cleaned up
    assert killed.finish()[0] == -signal.SIGKILL
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert len(list(tmp_path.glob(".out.partial-*"))) == 1  # what the killed run had written
    assert main(run_args(None, out, "-c", "pvfc", "--overwrite")) == 0  # cleans up after it
    metrics = assert_whole_run_folder(out)
    assert metrics["controller"] == "pvfc"


def test_what_a_killed_command_left_is_cleaned_up(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A staging folder is deleted; a folder renamed away by a swap that was killed half-way
    (the output folder missing) is put back, then treated as any non-empty folder."""
    out = tmp_path / "out"
    assert main(run_args(None, out, "-c", "ibvs")) == 0
    out.rename(tmp_path / ".out.old-abc123")
    (tmp_path / ".out.partial-def456").mkdir()
    (tmp_path / ".out.partial-def456" / "trajectory.csv").write_text("t\n0\n")
    line = bad_input_line(capsys, run_args(None, out))
    assert "output folder is not empty" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.lock", "out"]
    assert assert_whole_run_folder(out)["controller"] == "ibvs"


def test_a_non_empty_out_is_refused_unless_overwrite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    line = bad_input_line(capsys, run_args(None, out))
    assert line == (
        f"vampc: error: {out}: output folder is not empty (it holds another run or other "
        "files): pass --overwrite to replace it, or choose another --out"
    )
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert main(run_args(None, out, "--overwrite")) == 0
    assert "notes.txt" not in {p.name for p in out.iterdir()}  # replaced whole
    assert_whole_run_folder(out)
    assert main(run_args(None, out, "-c", "ibvs")) == 2  # a run is not empty either
    capsys.readouterr()


def test_an_empty_out_is_used(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    out.mkdir()
    assert main(run_args(None, out)) == 0
    assert_whole_run_folder(out)


def test_a_file_is_not_an_output_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    out.write_text("a file")
    line = bad_input_line(capsys, run_args(None, out, "--overwrite"))
    assert line == f"vampc: error: {out}: exists and is not a folder: choose another --out"
    assert out.read_text() == "a file"


@pytest.mark.parametrize("where", ["cwd", "parent-of-cwd"])
def test_the_current_folder_is_not_an_output_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], where: str
) -> None:
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    out = "." if where == "cwd" else ".."
    line = bad_input_line(capsys, run_args(None, Path(out), "--overwrite"))
    assert "output folder is the current folder or holds it" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["work"]


def test_the_default_folder_is_replaced_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`vampc run` twice just works, and a --no-plots rerun leaves no stale figure."""
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "runs" / "two_link_paper-ibvs"
    assert main(["run", "-c", "ibvs", "--duration", "0.1", "-q"]) == 0
    assert sorted(p.stem for p in out.glob("*.png")) == sorted(FIGURES)
    assert main(["run", "-c", "ibvs", "--duration", "0.05", "--no-plots", "-q"]) == 0
    assert not list(out.glob("*.png"))
    metrics = assert_whole_run_folder(out)
    assert metrics["rows"] == 51


def test_the_stored_scenario_is_the_scenario_as_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Re-running the run folder's scenario.yaml (no options) gives the same trajectory.csv."""
    first, again = tmp_path / "first", tmp_path / "again"
    args = ["run", "-c", "pvfc", "--duration", "0.3", "--no-plots", "-q"]
    assert main([*args, "--out", str(first)]) == 0
    stored = load_scenario(first / "scenario.yaml")
    assert stored.config.controller.name == "pvfc"
    assert stored.config.simulation.duration_s == 0.3
    assert main(["run", str(first / "scenario.yaml"), "--no-plots", "-q", "--out", str(again)]) == 0
    assert (again / "trajectory.csv").read_bytes() == (first / "trajectory.csv").read_bytes()
    assert (again / "scenario.yaml").read_text() == (first / "scenario.yaml").read_text()
    assert strict_json((again / "metrics.json").read_text())["controller"] == "pvfc"


# --------------------------------------------------------------------------------------------------
# Bad input stops at the door (issue 9): exit 2, one line naming the file, the key and the fix
# --------------------------------------------------------------------------------------------------


def _urdf_case(variant: str, fix: str) -> Any:
    """A :func:`test_bad_input_stops_at_the_door` case: the scenario's URDF is a broken variant
    (:data:`urdf_variants.VARIANTS`)."""
    return pytest.param(variant, {}, "robot.urdf", fix, id=variant)


def _case(overrides: dict[str, Any], key: str, fix: str, case: str) -> Any:
    """A :func:`test_bad_input_stops_at_the_door` case: dotted keys of the paper scenario set."""
    return pytest.param(None, overrides, key, fix, id=case)


@pytest.mark.parametrize(
    ("urdf_variant", "overrides", "key", "fix"),
    [
        _urdf_case("truncated-xml", "the URDF is not well-formed XML"),
        _urdf_case("no-inertials", "joint 'joint1' moves no mass"),
        _urdf_case("negative-mass", "link 'link2' has mass -1.0 kg: a mass must be finite"),
        _urdf_case("indefinite-inertia", "not positive semi-definite"),
        _urdf_case("continuous", "make it a limited 'revolute' joint, or lock it"),
        _urdf_case("missing-mesh", "fix the path or add the mesh file"),
        _case({"simulation.seed": -1}, "simulation.seed", "must be an integer >= 0", "seed"),
        _case(
            {"simulation.duration_s": 1e12},
            "simulation.duration_s",
            "over the memory budget of 2 GiB",
            "huge-duration",
        ),
        _case(
            {"simulation.plant_rate_Hz": 1e12},
            "simulation.plant_rate_Hz",
            "over the memory budget of 2 GiB",
            "huge-plant-rate",
        ),
        _case(
            {"controller.params.proposed.horizon_steps": 100000},
            "controller.params.proposed.horizon_steps",
            "over the budget of 2 GiB: lower horizon_steps",
            "huge-horizon",
        ),
        _case(
            {"controller.params.proposed.rate_Hz": 1e6},
            "controller.params.proposed.rate_Hz",
            "faster than the plant",
            "mpc-rate-above-plant",
        ),
        _case(
            {"controller.params.proposed.rate_Hz": 1e6, "simulation.plant_rate_Hz": 1e6},
            "controller.params.proposed.rate_Hz",
            "over the budget of 2 GiB: lower rate_Hz or prediction_dt_s",
            "mpc-rate-qp-size",
        ),
        _case(
            {"metrics.convergence_tolerance_px": float("nan")},
            "metrics.convergence_tolerance_px",
            "must be a finite number > 0",
            "nan-tolerance",
        ),
        _case(
            {"metrics.convergence_tolerance_px": -1.0},
            "metrics.convergence_tolerance_px",
            "must be a finite number > 0",
            "negative-tolerance",
        ),
        _case(
            {"simulation.plant_rate_Hz": 20.0},
            "simulation.plant_rate_Hz",
            "slower than camera.frame_rate_Hz",
            "plant-slower-than-camera",
        ),
        _case(
            {"trajectory.phases.1.to_m": [1.5, 0.4, -3.0], "trajectory.phases.1.end_s": 1.52},
            "trajectory.phases.1",
            "behind the camera",
            "path-behind-camera",
        ),
        _case(
            {"initial_state.q_rad": [1.0471975511965976, -3.5]},
            "initial_state.q_rad",
            "outside its position limits",
            "q0-outside-limits",
        ),
        _case(
            {"robot.gravity_m_s2": [0.0, float("nan"), 0.0]},
            "robot.gravity_m_s2.1",
            "must be a number",
            "nan-gravity",
        ),
        _case(
            {"robot.acceleration_limit_rad_s2": float("nan")},
            "robot.acceleration_limit_rad_s2",
            "must be a number",
            "nan-acceleration-limit",
        ),
        _case(
            {"controller.params.proposed.torque_margin_Nm": 25.0},
            "controller.params.proposed.torque_margin_Nm",
            "leaves no room within the torque limits",
            "torque-margin-25",
        ),
    ],
)
def test_bad_input_stops_at_the_door(
    write_scenario,
    tmp_path: Path,
    capfd: pytest.CaptureFixture[str],
    urdf_variant: str | None,
    overrides: dict[str, Any],
    key: str,
    fix: str,
) -> None:
    """Each case of issue 9's list: exit 2 and one stderr line (fd level: urdfdom included)."""
    from urdf_variants import write_variant

    if urdf_variant is not None:
        overrides = {"robot.urdf": str(write_variant(tmp_path, urdf_variant))}
    path = write_scenario(overrides, name="bad.yaml")
    code = main(run_args(path, tmp_path / "out"))
    out, err = capfd.readouterr()
    assert code == 2, err
    assert out == ""
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"vampc: error: {path}: key '{key}': "), err
    assert fix in err, err
    assert not (tmp_path / "out" / "metrics.json").exists()


def test_bad_input_stops_at_the_door_in_a_real_process(write_scenario, tmp_path: Path) -> None:
    """The real CLI in a fresh process: a URDF that does not parse, urdfdom silent (fd 2)."""
    from urdf_variants import write_variant

    path = write_scenario(
        {"robot.urdf": str(write_variant(tmp_path, "truncated-xml"))}, name="bad.yaml"
    )
    result = subprocess.run(
        [sys.executable, "-m", "vampc.cli", "run", str(path), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert result.returncode == 2, result.stderr
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"vampc: error: {path}: key 'robot.urdf': ")
    assert "not well-formed XML" in lines[0] and "fix the file" in lines[0]


def test_a_duration_option_over_the_memory_budget(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    args = ["run", "--out", str(tmp_path / "out"), "--no-plots", "--duration", "1e12"]
    assert main(args) == 2
    out, err = capfd.readouterr()
    assert out == "" and err.count("\n") == 1, err
    assert err.startswith("vampc: error: key 'simulation.duration_s': the duration 1e+12 s ")
    assert "over the memory budget of 2 GiB" in err
