"""`vampc compare`: files, table and error paths (short runs)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vampc.cli.compare import PAPER_REPORTED, comparison_markdown, run
from vampc.cli.main import main
from vampc.errors import ControllerError

REQUIRED = ("convergence_time_s", "force_overshoot_N", "max_commanded_torque_Nm", "mpc_solve_ms")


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
