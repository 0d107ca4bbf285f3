"""`vampc compare`: files, table, failed runs and error paths (short runs)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vampc.cli.compare import PAPER_REPORTED, comparison_markdown, run, status_cell
from vampc.cli.main import main
from vampc.errors import ControllerError

REQUIRED = (
    "convergence_time_s",
    "force_overshoot_N",
    "peak_force_above_command_N",
    "settled_force_error_N",
    "release_time_s",
    "first_contact_peak_force_N",
    "max_commanded_torque_Nm",
    "mpc_solve_ms",
)


def test_compare_writes_json_markdown_and_one_folder_per_controller(tmp_path: Path) -> None:
    metrics = run(None, ["ibvs", "pvfc"], tmp_path, plots=False, duration_s=0.2)
    assert list(metrics) == ["ibvs", "pvfc"]
    data = json.loads((tmp_path / "comparison.json").read_text())
    assert set(data["controllers"]) == {"ibvs", "pvfc"}
    for name in ("ibvs", "pvfc"):
        assert (tmp_path / name / "trajectory.csv").is_file()
        saved = json.loads((tmp_path / name / "metrics.json").read_text())
        assert all(key in saved for key in REQUIRED)
        assert data["controllers"][name] == saved
    table = (tmp_path / "comparison.md").read_text()
    assert "| pvfc (vampc) | pvfc (paper) |" in table
    assert PAPER_REPORTED["convergence_time_s"]["pvfc"] in table


def test_markdown_has_a_row_per_metric_and_a_paper_column_only_for_paper_controllers() -> None:
    text = comparison_markdown("s", {"ibvs": {"force_overshoot_N": 1.5}})
    assert "ibvs (paper)" not in text
    assert "| force overshoot [N] | 1.5 |" in text


def test_unknown_controller_fails_before_any_run(tmp_path: Path) -> None:
    with pytest.raises(ControllerError, match="unknown controller 'nope'"):
        run(None, ["ibvs", "nope"], tmp_path / "out", plots=False, duration_s=0.1)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value", ["", "ibvs,ibvs"])
def test_cli_refuses_bad_controller_lists(
    tmp_path: Path, value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["compare", "--controllers", value, "--out", str(tmp_path), "--no-plots"])
    assert code == 2
    err = capsys.readouterr().err
    assert "--controllers" in err and "Traceback" not in err


def test_all_completed_exit_0_and_the_table_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    args = ["compare", "--controllers", "ibvs,pvfc", "--duration", "0.1", "--no-plots", "-q"]
    assert main([*args, "--out", str(out)]) == 0
    assert "| status | completed | completed |  |" in (out / "comparison.md").read_text()
    data = json.loads((out / "comparison.json").read_text())
    assert [m["status"] for m in data["controllers"].values()] == ["completed", "completed"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.lock", "out"]  # nothing else


def test_a_non_empty_out_is_refused_unless_overwrite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    args = ["compare", "--controllers", "ibvs", "--duration", "0.05", "--no-plots", "-q"]
    assert main([*args, "--out", str(out)]) == 2
    assert "output folder is not empty" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    assert main([*args, "--out", str(out), "--overwrite"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["comparison.json", "comparison.md", "ibvs"]


def test_a_failed_run_does_not_stop_the_others(write_scenario, tmp_path: Path) -> None:
    """`classical` diverges against a 1e9 N/m wall; `pvfc` and `ibvs` still run: exit code 1."""
    path = write_scenario({"environment.planes.0.stiffness_N_per_m": 1.0e9}, name="stiff.yaml")
    out = tmp_path / "out"
    command = [sys.executable, "-m", "vampc.cli", "compare", str(path), "--duration", "0.6"]
    result = subprocess.run(
        [*command, "--controllers", "pvfc,classical,ibvs", "--no-plots", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 1, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vampc: error: 'classical' failed at t = ")
    assert lines[0].endswith(f"its log up to the failure is in {out / 'classical'}")
    data = json.loads((out / "comparison.json").read_text())
    status = {name: m["status"] for name, m in data["controllers"].items()}
    assert status == {"pvfc": "completed", "classical": "failed", "ibvs": "completed"}
    failed = data["controllers"]["classical"]
    assert "non-finite" in failed["reason"] and 0.1 < failed["failed_at_s"] < 0.6
    assert json.loads((out / "classical" / "metrics.json").read_text()) == failed
    table = (out / "comparison.md").read_text()
    status_row = next(line for line in table.splitlines() if line.startswith("| status |"))
    assert f"| failed at {failed['failed_at_s']:.4g} s: controller 'classical'" in status_row
    assert status_row.startswith("| status | completed |  | failed at ")
    assert table in result.stdout  # printed too
    for name in ("pvfc", "ibvs"):
        rows = np.loadtxt(out / name / "trajectory.csv", delimiter=",", skiprows=1)
        assert rows.shape[0] == 601


def test_status_cell() -> None:
    assert status_cell({"status": "completed"}) == "completed"
    assert status_cell({}) == "completed"
    assert status_cell({"status": "not run"}) == "not run"
    failed = {"status": "failed", "failed_at_s": 0.26, "reason": "QP infeasible"}
    assert status_cell(failed) == "failed at 0.26 s: QP infeasible"
    assert status_cell({"status": "interrupted", "interrupted_at_s": 1.5}) == (
        "interrupted at 1.5 s"
    )
    text = comparison_markdown(
        "s", {"a": {"status": "failed", "failed_at_s": 0.1, "reason": "x | y"}}
    )
    assert "| status | failed at 0.1 s: x \\| y |" in text
