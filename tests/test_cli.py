"""Tests of the ``vampc`` command line: ``run``, ``scenarios``, exit codes and error lines."""

from __future__ import annotations

import json
import subprocess
import sys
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


def test_bad_duration(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["run", "--out", str(tmp_path / "out"), "--no-plots", "--duration", "-1"]
    line = bad_input_line(capsys, args)
    assert "duration must be > 0" in line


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
