"""`vampc bench` on a short run: the file's structure and its consistency (no timing targets)."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest

from vampc.cli.bench import (
    BREAKDOWN_PIECES,
    HORIZON_TARGETS,
    TARGETS,
    median_of_runs,
    run_bench,
)
from vampc.cli.main import main
from vampc.errors import ConfigError
from vampc.scenario.load import shipped_scenarios

VAMPC = [sys.executable, "-m", "vampc.cli"]
DISTRIBUTION_KEYS = {"median", "p95", "p99", "max", "mean", "count"}


@pytest.fixture(scope="module")
def bench_result() -> dict:
    return run_bench(None, repeats=1, duration_s=0.3)


def test_bench_times_both_solvers_on_the_same_steps(bench_result: dict) -> None:
    steps = bench_result["mpc_step_ms"]
    n_calls = bench_result["mpc_calls"]
    assert n_calls == 16  # 0.3 s at 50 Hz, t = 0 included
    for solver in ("proxsuite", "proxsuite_sqp_converged", "ipopt"):
        assert steps[solver]["count"] == n_calls
        assert 0 < steps[solver]["median"] <= steps[solver]["p95"] <= steps[solver]["max"]
    assert bench_result["in_loop_mpc_step_ms"]["count"] == n_calls
    assert bench_result["closed_loop_realtime_factor"] > 0
    ratio = steps["ipopt"]["median"] / steps["proxsuite"]["median"]
    assert bench_result["speedup_median_ipopt_over_proxsuite"] == pytest.approx(ratio)


def test_bench_records_the_machine_and_the_targets(bench_result: dict) -> None:
    machine = bench_result["machine"]
    assert machine["logical_cpus"] >= 1 and machine["pinocchio"] and machine["proxsuite"]
    targets = bench_result["targets"]
    assert (
        set(targets)
        == set(TARGETS["two_link_paper"])
        == {
            "proxsuite_median_ms",
            "proxsuite_p99_ms",
            "proxsuite_max_ms",
            "deadline_misses",
            "overhead_ratio",
            "speedup_vs_ipopt",
            "closed_loop_realtime_factor",
        }
    )
    for key, item in targets.items():
        assert isinstance(item["met"], bool)
        better = item["measured"] >= item["target"] if key in (
            "speedup_vs_ipopt", "closed_loop_realtime_factor"
        ) else item["measured"] <= item["target"]  # fmt: skip
        assert item["met"] == better, key
    assert (
        targets["proxsuite_p99_ms"]["measured"] == bench_result["mpc_step_ms"]["proxsuite"]["p99"]
    )
    assert targets["deadline_misses"]["measured"] == bench_result["deadline_misses"]


def _distributions(result: dict) -> dict[str, dict]:
    return {
        **{f"mpc_step_ms.{k}": v for k, v in result["mpc_step_ms"].items()},
        "bare_qp_ms": result["bare_qp_ms"],
        "in_loop_mpc_step_ms": result["in_loop_mpc_step_ms"],
    }


def test_every_step_distribution_has_p50_p95_p99_max(bench_result: dict) -> None:
    dists = _distributions(bench_result)
    assert len(dists) == 5
    for name, d in dists.items():
        assert set(d) == DISTRIBUTION_KEYS, name
        assert d["count"] == bench_result["mpc_calls"], name
        assert 0 < d["median"] <= d["p95"] <= d["p99"] <= d["max"], name
        assert isinstance(d["count"], int)


def test_bare_qp_time_and_overhead_ratio(bench_result: dict) -> None:
    step, bare = bench_result["mpc_step_ms"]["proxsuite"], bench_result["bare_qp_ms"]
    assert bare["max"] <= step["max"] and bare["median"] <= step["median"]
    assert bench_result["overhead_ratio"] == pytest.approx(step["median"] / bare["median"])
    assert bench_result["overhead_ratio"] >= 1.0


def test_deadline_misses_and_events_are_counts(bench_result: dict) -> None:
    r = bench_result
    # No budget by default (sqp.deadline_ms null): the steps are checked against the period.
    assert r["deadline_ms"] == pytest.approx(20.0)
    assert r["deadline_source"] == "MPC period (sqp.deadline_ms is null)"
    for key, dist in (
        ("deadline_misses", r["in_loop_mpc_step_ms"]),
        ("deadline_misses_replay", r["mpc_step_ms"]["proxsuite"]),
    ):
        assert type(r[key]) is int and 0 <= r[key] <= r["mpc_calls"], key
        assert (r[key] > 0) == (dist["max"] > r["deadline_ms"]), key
    for key in ("deadline_events", "deadline_events_replay"):
        assert type(r[key]) is int and 0 <= r[key] <= r["mpc_calls"], key


def test_breakdown_of_the_step(bench_result: dict) -> None:
    breakdown = bench_result["breakdown"]
    assert tuple(breakdown) == BREAKDOWN_PIECES
    step = bench_result["mpc_step_ms"]["proxsuite"]["median"]
    for item in breakdown.values():
        assert item["median_ms"] >= 0.0 and item["share"] == pytest.approx(item["median_ms"] / step)
    assert breakdown["linearise"]["median_ms"] > 0.0 and breakdown["qp_build"]["median_ms"] > 0.0
    assert breakdown["proxsuite"]["median_ms"] == bench_result["bare_qp_ms"]["median"]
    total = sum(item["median_ms"] for item in breakdown.values())
    # "other" is what the measured pieces leave of the median step (never negative).
    assert total == pytest.approx(step) or breakdown["other"]["median_ms"] == 0.0


def test_horizon_steps_override_changes_the_programme() -> None:
    result = run_bench(
        None, repeats=1, duration_s=0.1, ipopt=False, sqp_converged=False, horizon_steps=20
    )
    assert (result["horizon_steps"], result["control_horizon_steps"]) == (20, 19)  # gap 6 - 5
    assert result["horizon_overridden"] is True
    assert set(result["targets"]) == set(HORIZON_TARGETS[20])
    assert set(result["mpc_step_ms"]) == {"proxsuite"}
    own = run_bench(
        None, repeats=1, duration_s=0.1, ipopt=False, sqp_converged=False, horizon_steps=3,
        control_horizon_steps=1,
    )  # fmt: skip
    assert (own["horizon_steps"], own["control_horizon_steps"]) == (3, 1)
    assert own["targets"] == {}  # no target at N = 3
    # qp_variables: auto solves the long horizon in the velocity changes, the box as rows.
    size, own_size = result["qp_size"], own["qp_size"]
    assert (size["qp_variables"], own_size["qp_variables"]) == ("velocity", "acceleration")
    assert size["proxsuite_rows"] == size["rows"] + size["variables"]
    assert own_size["proxsuite_rows"] == own_size["rows"]
    # row_screening: auto screens the 242 rows of the default scenario at N = 20, not N = 3's.
    assert size["row_screening"] is True and own_size["row_screening"] is False
    # The larger programme costs more linearisation per step than the small one.
    assert (
        result["breakdown"]["linearise"]["median_ms"] > own["breakdown"]["linearise"]["median_ms"]
    )


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"horizon_steps": 0}, "--horizon-steps must be an integer >= 1, got 0"),
        ({"horizon_steps": 4, "control_horizon_steps": 5}, "must not exceed the horizon N_p = 4"),
        ({"repeats": 0}, "--repeats must be an integer >= 1, got 0"),
    ],
)
def test_run_bench_refuses_bad_counts(options: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        run_bench(None, duration_s=0.1, ipopt=False, **options)


def test_a_reference_run_that_stops_says_so(bench_result: dict, write_scenario) -> None:
    assert bench_result["controlled_stop"] is None  # the paper case runs on
    # A 1 N safety force limit: the contact the 10 N command makes (from 2 s) ends in the stop.
    path = write_scenario({"safety.force_limit_N": 1.0})
    r = run_bench(path, repeats=1, duration_s=2.4, ipopt=False, sqp_converged=False)
    stop = r["controlled_stop"]
    assert 2.0 < stop["time_s"] < 2.4 and stop["reason"].startswith("measured force")
    assert r["mpc_calls"] < 120  # 2.4 s at 50 Hz: the steps after the stop are not the MPC's
    runs = [copy.deepcopy(r), copy.deepcopy(bench_result)]
    assert median_of_runs(runs)["controlled_stop"] == stop  # the first run's when mixed


def test_median_of_runs(bench_result: dict) -> None:
    runs = [copy.deepcopy(bench_result) for _ in range(3)]
    for run, factor, misses in zip(runs, (1.0, 3.0, 0.5), (0, 5, 2), strict=True):
        run["mpc_step_ms"]["proxsuite"]["p99"] *= factor
        run["deadline_misses"] = misses
    merged = median_of_runs(runs)
    assert merged["runs"] == 3
    assert (
        merged["mpc_step_ms"]["proxsuite"]["p99"] == bench_result["mpc_step_ms"]["proxsuite"]["p99"]
    )
    assert merged["deadline_misses"] == 2 and type(merged["deadline_misses"]) is int
    assert merged["targets"]["deadline_misses"] == {"target": 0, "measured": 2, "met": False}
    assert merged["scenario"] == "two_link_paper" and merged["machine"] == runs[0]["machine"]
    step = merged["mpc_step_ms"]["proxsuite"]["median"]
    assert merged["overhead_ratio"] == pytest.approx(step / merged["bare_qp_ms"]["median"])


def test_bench_refuses_a_controller_without_solver() -> None:
    with pytest.raises(ConfigError, match="no MPC solver"):
        run_bench(None, controller="ibvs", duration_s=0.1)


def test_bench_cli_writes_bench_json(tmp_path: Path) -> None:
    code = main(
        [
            "bench",
            "--out",
            str(tmp_path),
            "--duration",
            "0.1",
            "--repeats",
            "1",
            "--no-ipopt",
            "--quiet",
        ]
    )
    assert code == 0
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["mode"] == "rti"  # the default: the SQP to convergence is timed beside it
    assert set(data["mpc_step_ms"]) == {"proxsuite", "proxsuite_sqp_converged"}
    assert type(data["deadline_misses"]) is int


def test_bench_all_covers_every_shipped_scenario(tmp_path: Path) -> None:
    """The real CLI in a fresh process: one bench.json keyed by scenario (MuJoCo plants too)."""
    out = tmp_path / "all"
    args = ["bench", "--all", "--duration", "0.1", "--repeats", "1", "--no-ipopt"]
    result = subprocess.run(
        [*VAMPC, *args, "--no-sqp-converged", "--out", str(out)],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    data = json.loads((out / "bench.json").read_text())
    names = {path.stem for path in shipped_scenarios()}
    assert {"two_link_paper", "ur5_table_mujoco", "panda_eye_in_hand"} <= names
    assert set(data["scenarios"]) == names
    assert data["horizon_steps"] is None and data["runs"] == 1
    engines = set()
    for name, item in data["scenarios"].items():
        assert item["scenario"] == name and item["mpc_calls"] == 6  # 0.1 s at 50 Hz, t = 0 too
        assert set(item["mpc_step_ms"]) == {"proxsuite"}
        assert set(item["targets"]) == set(TARGETS.get(name, {})) - {"speedup_vs_ipopt"}
        engines.add(item["engine"])
        assert f"{name} (N_p = {item['horizon_steps']}" in result.stdout
    assert engines == {"pinocchio", "mujoco"}
    assert "  target proxsuite_p99_ms: " in result.stdout  # met / NOT met, printed


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--horizon-steps", "0"], "vampc: error: --horizon-steps must be an integer >= 1, got 0"),
        (["no_such_scenario"], "vampc: error: no_such_scenario: scenario file not found"),
        (["ur5_table", "--all"], "vampc: error: give a SCENARIO or --all, not both"),
    ],
)
def test_bench_cli_bad_values_exit_2_with_one_line(
    tmp_path: Path, args: list[str], message: str
) -> None:
    out = tmp_path / "out"
    result = subprocess.run(
        [*VAMPC, "bench", *args, "--out", str(out)],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message), lines
    assert not out.exists()


def test_a_bench_whose_reference_run_fails_writes_nothing_and_exits_1(
    write_scenario, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """5 N m motors, below the gravity load: the elastic QP becomes infeasible.

    Without a deadline: ProxSuite needs more than 5 ms to certify the infeasibility, and a solve
    cut short by its deadline returns the warm start (a ``deadline`` event) instead of failing.
    """
    overrides = {"robot.torque_limit_Nm": 5.0, "controller.params.proposed.sqp.deadline_ms": None}
    path = write_scenario(overrides, name="weak_motors.yaml")
    out = tmp_path / "out"
    args = ["bench", str(path), "--duration", "0.6", "--repeats", "1", "--no-ipopt", "-q"]
    assert main([*args, "--out", str(out)]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vampc: error: the run failed at t = "), lines
    assert "the elastic MPC QP is infeasible" in lines[0]
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.lock", "weak_motors.yaml"]
