"""`vampc bench` on a short run: the file's structure and its consistency (no timing targets)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vampc.cli.bench import run_bench
from vampc.cli.main import main
from vampc.errors import ConfigError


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
    assert set(targets) == {
        "proxsuite_median_ms",
        "proxsuite_p95_ms",
        "speedup_vs_ipopt",
        "closed_loop_realtime_factor",
    }
    for item in targets.values():
        assert isinstance(item["met"], bool)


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
