"""The run record and its file (vampc/sim/log.py): trajectory.csv written and read back."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from vampc.errors import ConfigError
from vampc.sim.log import (
    PER_ROW_ATTRIBUTES,
    RUN_STATUSES,
    TRAJECTORY_COLUMNS,
    Log,
    read_trajectory_csv,
)

N_ROWS, N_JOINTS, N_FEATURES = 40, 3, 6


def _log(rng: np.random.Generator) -> Log:
    """A synthetic log whose values span many magnitudes and both signs."""

    def values(*shape: int) -> np.ndarray:
        magnitude = 10.0 ** rng.uniform(-9.0, 4.0, size=shape)
        return rng.choice([-1.0, 1.0], size=shape) * magnitude

    n, m = N_JOINTS, N_FEATURES
    return Log(
        scenario="synthetic",
        controller="none",
        t_s=1e-3 * np.arange(N_ROWS),
        q=values(N_ROWS, n),
        dq=values(N_ROWS, n),
        tau_Nm=values(N_ROWS, n),
        tau_cmd_Nm=values(N_ROWS, n),
        force_world_N=values(N_ROWS, 3),
        force_measured_N=values(N_ROWS, 3),
        force_command_N=values(N_ROWS),
        force_direction_world=np.array([0.0, 0.0, -1.0]),
        position_world=values(N_ROWS, 3),
        desired_position_world=values(N_ROWS, 3),
        features_px=values(N_ROWS, m),
        desired_features_px=values(N_ROWS, m),
        reference_features_px=values(N_ROWS, m),
        true_features_px=values(N_ROWS, m),
        phase=np.array(["approach"] * N_ROWS),
        torque_limit_Nm=np.full(n, 50.0),
        image_lower_px=np.zeros(m),
        image_upper_px=np.full(m, 640.0),
    )


def test_csv_round_trip(tmp_path: Path) -> None:
    """Log -> trajectory.csv -> read back: every written column, to the writer's 10 digits."""
    log = _log(np.random.default_rng(7))
    path = tmp_path / "trajectory.csv"
    log.write_csv(path)
    columns = read_trajectory_csv(path)
    assert list(columns) == [group.attribute for group in TRAJECTORY_COLUMNS]
    to_10_digits = np.vectorize(lambda x: float(f"{x:.10g}"))
    for name, read in columns.items():
        written = getattr(log, name)
        assert read.shape == written.shape, name
        # exactly what the writer's %.10g keeps, i.e. within half a unit of the 10th
        # significant digit: relative error <= 5e-10 (a leading digit of 1)
        np.testing.assert_array_equal(read, to_10_digits(written), err_msg=name)
        np.testing.assert_allclose(read, written, rtol=5e-10, atol=0.0, err_msg=name)


def test_header_follows_the_column_groups() -> None:
    log = _log(np.random.default_rng(0))
    names, data = log.columns()
    assert names[:2] == ["t", "q_0"] and names[-1] == f"sr_{N_FEATURES - 1}"
    assert len(names) == 1 + 4 * N_JOINTS + 3 + 1 + 3 + 3 * N_FEATURES == data.shape[1]
    assert len(set(names)) == len(names)
    np.testing.assert_array_equal(data[:, names.index("fd")], log.force_command_N)
    np.testing.assert_array_equal(data[:, names.index("tau_cmd_2")], log.tau_cmd_Nm[:, 2])


def _write(path: Path, header: str, *rows: str) -> Path:
    path.write_text("\n".join([header, *rows]) + "\n", encoding="utf-8")
    return path


def test_reader_errors_name_the_file(tmp_path: Path) -> None:
    full = "t,q_0,dq_0,tau_0,tau_cmd_0,f_x,f_y,f_z,fd,p_x,p_y,p_z"
    no_q = "t,dq_0,tau_0,tau_cmd_0,f_x,f_y,f_z,fd,p_x,p_y,p_z"
    row = ",".join(["0"] * 12)
    cases = [
        ("missing.csv", None, "file not found"),
        ("empty.csv", (full,), "no rows"),
        ("text.csv", ("t,q_0", "0.0,abc"), "cannot read"),
        ("short.csv", (full, ",".join(["0"] * 11)), "header names 12 columns but the rows have 11"),
        ("no_fd.csv", (full.replace(",fd", ""), ",".join(["0"] * 11)), "no column 'fd'"),
        ("no_q.csv", (no_q, ",".join(["0"] * 11)), "no column 'q_0'"),
        ("joints.csv", (full.replace("dq_0,", "dq_0,dq_1,"), f"{row},0"), "2 dq_"),
        ("features.csv", (f"{full},s_0,s_1,sd_0,sd_1,sr_0", f"{row},0,0,0,0,0"), "1 sr_"),
    ]
    for name, lines, match in cases:
        path = tmp_path / name
        if lines is not None:
            _write(path, *lines)
        with pytest.raises(ConfigError, match=match) as info:
            read_trajectory_csv(path)
        assert info.value.file == path


def test_reader_accepts_a_run_without_features(tmp_path: Path) -> None:
    header = "t,q_0,dq_0,tau_0,tau_cmd_0,f_x,f_y,f_z,fd,p_x,p_y,p_z"
    path = _write(tmp_path / "t.csv", header, ",".join(str(i) for i in range(12)))
    columns = read_trajectory_csv(path)
    assert columns["features_px"].shape == (1, 0)
    np.testing.assert_array_equal(columns["force_world_N"], [[5.0, 6.0, 7.0]])
    np.testing.assert_array_equal(columns["force_command_N"], [8.0])


# --------------------------------------------------------------------------------------------------
# A log cut to its rows done (a run that failed or was interrupted)
# --------------------------------------------------------------------------------------------------

#: The array attributes of a Log with one value per run, not one per row.
PER_RUN_ARRAYS = {"force_direction_world", "torque_limit_Nm", "image_lower_px", "image_upper_px"}


def test_every_array_of_the_log_is_per_row_or_per_run() -> None:
    """Log.head cuts PER_ROW_ATTRIBUTES: a new per-row array must be listed there."""
    log = _log(np.random.default_rng(1))
    arrays = {
        f.name for f in dataclasses.fields(Log) if isinstance(getattr(log, f.name), np.ndarray)
    }
    assert arrays == set(PER_ROW_ATTRIBUTES) | PER_RUN_ARRAYS
    assert not set(PER_ROW_ATTRIBUTES) & PER_RUN_ARRAYS


@pytest.mark.parametrize("n_rows", [0, 1, 17, N_ROWS])
def test_head_cuts_every_per_row_array(n_rows: int) -> None:
    log = _log(np.random.default_rng(2))
    head = log.head(n_rows)
    assert head.n_steps == n_rows
    for name in PER_ROW_ATTRIBUTES:
        np.testing.assert_array_equal(getattr(head, name), getattr(log, name)[:n_rows])
        assert not np.shares_memory(getattr(head, name), getattr(log, name)), name
    for name in PER_RUN_ARRAYS:
        np.testing.assert_array_equal(getattr(head, name), getattr(log, name))
    with pytest.raises(ValueError, match="n_rows"):
        log.head(N_ROWS + 1)


def test_a_log_without_rows_writes_the_header_only(tmp_path: Path) -> None:
    log = _log(np.random.default_rng(3))
    path = tmp_path / "trajectory.csv"
    log.head(0).write_csv(path)
    assert path.read_text(encoding="ascii") == ",".join(log.columns()[0]) + "\n"
    assert [p.name for p in tmp_path.iterdir()] == ["trajectory.csv"]  # no temporary file left
    with pytest.raises(ConfigError, match="no rows"):
        read_trajectory_csv(path)


def test_run_statuses() -> None:
    assert RUN_STATUSES == ("completed", "failed", "interrupted")
    assert _log(np.random.default_rng(4)).status == "completed"
