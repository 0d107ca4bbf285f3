"""``vampc sweep``: sweep files, their expansion, the Dask runner, resume, failures, the report."""

from __future__ import annotations

import hashlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from vampc.analysis.metrics import METRIC_DESCRIPTIONS
from vampc.cli.main import main
from vampc.errors import ConfigError
from vampc.sweep.metrics import TIMING_COLUMNS
from vampc.sweep.report import write_report
from vampc.sweep.runner import (
    ROWS_FILE,
    RunTask,
    load_rows,
    read_results,
    run_sweep,
    run_task,
    start_client,
)
from vampc.sweep.spec import (
    SweepPlan,
    code_fingerprint,
    load_sweep,
    parse_key,
    run_key,
    set_key,
    validate_plan,
)

REPO_ROOT = Path(__file__).resolve().parents[1]
PAPER = REPO_ROOT / "scenarios" / "two_link_paper.yaml"
ENV = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
STIFFNESS = "environment.planes[0].stiffness_N_per_m"
# Bounds of the waits on the engine and the sweeps run in subprocesses, s.
WAIT_S = 120.0


def write_sweep(folder: Path, body: dict[str, Any], name: str = "sweep.yaml") -> Path:
    """A sweep file in ``folder`` (the paper scenario by absolute path unless given)."""
    path = folder / name
    path.write_text(
        yaml.safe_dump({"scenario": str(PAPER), **body}, sort_keys=False), encoding="utf-8"
    )
    return path


#: Eight short runs: 2 noise levels x 2 seeds x 2 controllers, 0.2 s each.
SMALL = {
    "controllers": ["proposed", "classical"],
    "seeds": [0, 1],
    # No MPC deadline: with 0.1 N of force noise some steps reach the 5 ms budget, and where a
    # step is cut short depends on the machine's speed (docs/mpc.md, "Deadline"); these tests
    # check that the engines give the same table, bit for bit.
    "vary": {
        "simulation.duration_s": [0.2],
        "force_sensor.noise_std_N": [0.0, 0.1],
        "controller.params.proposed.sqp.deadline_ms": [None],
    },
    "rules": {"torque_limit_violation_Nm": "<= 0"},
}


# -- the sweep file --------------------------------------------------------------------------------


def test_the_example_expands_to_24_runs() -> None:
    plan = load_sweep(REPO_ROOT / "sweeps" / "example.yaml")
    runs = plan.runs
    assert len(runs) == 24 and len({r.key for r in runs}) == 24
    assert {r.controller for r in runs} == {"proposed", "classical"}
    assert sorted(r.seed for r in runs) == [0] * 12 + [1] * 12
    stiffness = [r.params[STIFFNESS] for r in runs]
    assert len(set(stiffness)) == 3 and all(3000 <= k <= 30000 for k in stiffness)
    assert all(stiffness.count(k) == 8 for k in set(stiffness))
    for run in runs:
        assert run.params["force_sensor.noise_std_N"] in (0.0, 0.1)
        m = run.mapping
        assert m["simulation"]["duration_s"] == 2.0
        assert m["simulation"]["seed"] == run.seed
        assert m["controller"]["name"] == run.controller
        assert m["force_sensor"]["noise_std_N"] == run.params["force_sensor.noise_std_N"]
        assert m["environment"]["planes"][0]["stiffness_N_per_m"] == run.params[STIFFNESS]
        assert m["environment"]["planes"][0]["damping_Ns_per_m"] == 0.57  # the base's
    # the grid crossed with the samples: every (noise, stiffness) pair once per seed/controller
    pairs = {(r.params["force_sensor.noise_std_N"], r.params[STIFFNESS]) for r in runs}
    assert len(pairs) == 6
    assert [r.key for r in load_sweep(REPO_ROOT / "sweeps" / "example.yaml").runs] == [
        r.key for r in runs
    ]


@pytest.mark.parametrize(("sweep", "runs"), [("monte_carlo", 200), ("robustness", 90)])
def test_the_shipped_sweeps_are_valid(sweep: str, runs: int) -> None:
    plan = load_sweep(REPO_ROOT / "sweeps" / f"{sweep}.yaml")
    assert len(plan.runs) == runs
    validate_plan(plan)


def test_distributions_are_seeded_reproducible_and_independent(tmp_path: Path) -> None:
    vary: dict[str, Any] = {
        "force_sensor.noise_std_N": {"uniform": [0.0, 0.5], "samples": 200},
        STIFFNESS: {"log_uniform": [1000.0, 100000.0], "samples": 200},
        "initial_state.q_rad[0]": {"normal": [1.0, 0.1], "samples": 200},
    }
    body = {"controllers": ["ibvs"], "vary": vary}
    first = load_sweep(write_sweep(tmp_path, body, "a.yaml")).runs
    again = load_sweep(write_sweep(tmp_path, body, "b.yaml")).runs
    assert [r.params for r in first] == [r.params for r in again]
    noise = [r.params["force_sensor.noise_std_N"] for r in first]
    stiffness = [r.params[STIFFNESS] for r in first]
    q0 = [r.params["initial_state.q_rad[0]"] for r in first]
    assert all(0.0 <= x <= 0.5 for x in noise) and len(set(noise)) == 200
    assert all(1000.0 <= k <= 100000.0 for k in stiffness)
    # log-uniform: the median of log10 k is near the middle, 4 (a uniform k would give ~4.7)
    assert abs(sorted(math.log10(k) for k in stiffness)[100] - 4.0) < 0.25
    mean = sum(q0) / len(q0)
    std = math.sqrt(sum((q - mean) ** 2 for q in q0) / (len(q0) - 1))
    assert abs(mean - 1.0) < 0.03 and abs(std - 0.1) < 0.02
    other = load_sweep(write_sweep(tmp_path, {**body, "sample_seed": 1}, "c.yaml")).runs
    assert [r.params for r in other] != [r.params for r in first]
    # another axis leaves the draws of an axis unchanged
    fewer = {k: v for k, v in vary.items() if k != STIFFNESS}
    alone = load_sweep(write_sweep(tmp_path, {**body, "vary": fewer}, "d.yaml")).runs
    assert [r.params["force_sensor.noise_std_N"] for r in alone] == noise


def test_ranges_include_their_stop_and_cases_carry_their_seeds(tmp_path: Path) -> None:
    body = {
        "controllers": ["ibvs", "pvfc"],
        "seeds": [0],
        "vary": {"force_sensor.noise_std_N": {"range": [0.0, 0.1], "step": 0.025}},
        "cases": [
            {"name": "nominal"},
            {"name": "noisy camera", "set": {"camera.pixel_noise_std_px": 1.0}, "seeds": [3, 4]},
        ],
    }
    plan = load_sweep(write_sweep(tmp_path, body))
    values = sorted({r.params["force_sensor.noise_std_N"] for r in plan.runs})
    assert values == pytest.approx([0.0, 0.025, 0.05, 0.075, 0.1])
    assert len(plan.runs) == 5 * (1 + 2) * 2
    noisy = [r for r in plan.runs if r.case == "noisy camera"]
    assert {r.seed for r in noisy} == {3, 4}
    assert all(r.mapping["camera"]["pixel_noise_std_px"] == 1.0 for r in noisy)


def test_dotted_keys() -> None:
    assert parse_key(STIFFNESS) == ("environment", "planes", 0, "stiffness_N_per_m")
    assert parse_key("a.b[1][2].c") == ("a", "b", 1, 2, "c")
    data: dict[str, Any] = {"x": [{"y": 1}], "z": None}
    set_key(data, "x[0].y", 2)
    set_key(data, "z.w.v", 3)  # missing mappings are created
    assert data == {"x": [{"y": 2}], "z": {"w": {"v": 3}}}
    for key in ("x[1].y", "x.y", "a..b", "x[0]y"):
        with pytest.raises(ValueError):
            set_key(data, key, 0)


def test_run_keys_are_stable() -> None:
    mapping = {"simulation": {"seed": 1, "duration_s": 0.5}, "force_sensor": {"noise_std_N": 0.1}}
    shuffled = {"force_sensor": {"noise_std_N": 0.1}, "simulation": {"duration_s": 0.5, "seed": 1}}
    # fixed: a change of the key's definition would orphan every sweep folder on disk
    canonical = (
        '{"controller":"proposed","scenario":{"force_sensor":{"noise_std_N":0.1},'
        '"simulation":{"duration_s":0.5,"seed":1}}}'
    )
    assert run_key(mapping, "proposed") == hashlib.sha256(canonical.encode()).hexdigest()[:16]
    assert run_key(mapping, "proposed") == "89147197749de8f9"
    assert run_key(shuffled, "proposed") == run_key(mapping, "proposed")
    assert run_key(mapping, "classical") != run_key(mapping, "proposed")
    assert run_key({**mapping, "simulation": {"seed": 2, "duration_s": 0.5}}, "proposed") != (
        run_key(mapping, "proposed")
    )


BAD_SWEEPS = [
    ({"controllers": ["proposed"], "sedes": [0]}, "sedes", "unknown key 'sedes'"),
    ({"controllers": ["nope"]}, "controllers.0", "unknown controller 'nope'"),
    ({"controllers": ["proposed"], "seeds": [-1]}, "seeds.0", ">= 0"),
    (
        {"controllers": ["ibvs"], "vary": {"force_sensor.noise_std_N": {"uniform": [0, 1]}}},
        "vary.force_sensor.noise_std_N.samples",
        "required",
    ),
    (
        {"controllers": ["ibvs"], "vary": {"force_sensor.noise_std_N": {"uniformm": [0, 1]}}},
        "vary.force_sensor.noise_std_N",
        "exactly one of",
    ),
    (
        {"controllers": ["ibvs"], "vary": {"force_sensor.noise_std_N": 0.1}},
        "vary.force_sensor.noise_std_N",
        "expected a list",
    ),
    (
        {"controllers": ["ibvs"], "vary": {"force_sensor..noise": [0.1]}},
        "vary.force_sensor..noise",
        "not a dotted scenario key",
    ),
    (
        {"controllers": ["ibvs"], "vary": {"environment.planes[3].stiffness_N_per_m": [1.0]}},
        "vary.environment.planes[3].stiffness_N_per_m",
        "past the end",
    ),
    (
        {
            "controllers": ["ibvs"],
            "vary": {
                "force_sensor.noise_std_N": {"uniform": [0, 1], "samples": 3},
                STIFFNESS: {"uniform": [1, 2], "samples": 4},
            },
        },
        f"vary.{STIFFNESS}.samples",
        "share one sample count",
    ),
    (
        {"controllers": ["ibvs"], "rules": {"torque_violation": "<= 0"}},
        "rules.torque_violation",
        "unknown metric",
    ),
    (
        {"controllers": ["ibvs"], "rules": {"force_overshoot_N": "at most 1"}},
        "rules.force_overshoot_N",
        "expected a comparison",
    ),
    (
        {"controllers": ["ibvs"], "rules": {"settled_force_error_N": "abs 0.2"}},
        "rules.settled_force_error_N",
        "or of the magnitude ('abs <= 0.2')",
    ),
    (
        {"controllers": ["ibvs"], "cases": [{"name": "x", "rules": {"release_time_s": "<= 1"}}]},
        "cases.0.rules.release_time_s",
        "add a rule on release_time_s to the sweep's rules",
    ),
    (
        {
            "controllers": ["ibvs"],
            "rules": {"release_time_s": "<= 0.3"},
            "cases": [{"name": "x"}, {"name": "y", "rules": {"release_time_s": "below 1"}}],
        },
        "cases.1.rules.release_time_s",
        "expected a comparison",
    ),
    (
        {"controllers": ["ibvs"], "columns": ["convergence_time_s", "settle_error_N"]},
        "columns.1",
        "unknown metric",
    ),
    ({"controllers": ["ibvs"], "scenario": "no_such_scenario"}, "scenario", "not found"),
    # the effective scenarios, checked by the scenario loader before any run
    (
        {"controllers": ["ibvs"], "vary": {"force_sensor.noise_std_N": [0.1, -0.1]}},
        "vary.force_sensor.noise_std_N",
        "must be >= 0",
    ),
    (
        {"controllers": ["ibvs"], "vary": {"force_sensor.noise_N": [0.1]}},
        "vary.force_sensor.noise_N",
        "unknown key 'noise_N'",
    ),
    (
        {"controllers": ["proposed"], "vary": {"controller.params.proposed.force_tol_N": [1.0]}},
        "vary.controller.params.proposed.force_tol_N",
        "force_tol_N",
    ),
    (
        {"controllers": ["ibvs"], "vary": {"initial_state.q_rad[0]": [1.0, 9.0]}},
        "vary.initial_state.q_rad[0]",
        "initial_state.q_rad",
    ),
    (
        {"controllers": ["ibvs"], "cases": [{"name": "x", "set": {"camera.frame_rate_Hz": -1}}]},
        "cases.0.set.camera.frame_rate_Hz",
        "> 0",
    ),
]


@pytest.mark.parametrize(("body", "key", "reason"), BAD_SWEEPS)
def test_a_bad_sweep_file_is_one_line_naming_the_file_and_the_key(
    tmp_path: Path, body: dict[str, Any], key: str, reason: str
) -> None:
    path = write_sweep(tmp_path, body)
    with pytest.raises(ConfigError) as info:
        validate_plan(load_sweep(path))
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(f"{path}: key '{key}': "), text
    assert reason in text, text


def test_the_cli_refuses_a_bad_sweep_with_exit_2_before_any_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_sweep(tmp_path, {**SMALL, "vary": {"force_sensor.noise_std_N": [-1.0]}})
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "-q"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"vampc: error: {path}: key 'vary."), lines
    assert not out.exists()


# -- the engine ------------------------------------------------------------------------------------


def comparable(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Rows by key without the columns that depend on the machine's speed."""
    return {r["key"]: {k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows}


@pytest.fixture(scope="module")
def small_plan(tmp_path_factory: pytest.TempPathFactory) -> SweepPlan:
    plan = load_sweep(write_sweep(tmp_path_factory.mktemp("small"), SMALL))
    validate_plan(plan)
    return plan


@pytest.fixture(scope="module")
def serial_rows(small_plan: SweepPlan) -> dict[str, dict[str, Any]]:
    """The small sweep run in this process, one run after the other (no engine)."""
    rows = [run_task(RunTask.of(run, small_plan, None)) for run in small_plan.runs]
    assert all(r["status"] == "completed" for r in rows)
    return comparable(rows)


@pytest.fixture(scope="module")
def local_client() -> Iterator[Any]:
    """A Dask LocalCluster of two worker processes."""
    client, cluster = start_client(workers=2)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def test_a_two_worker_local_cluster_gives_the_serial_table(
    tmp_path: Path, small_plan: SweepPlan, serial_rows: dict[str, Any], local_client: Any
) -> None:
    assert len(local_client.scheduler_info()["workers"]) == 2
    outcome = run_sweep(small_plan, tmp_path, local_client, progress=False)
    assert (outcome.total, outcome.completed, outcome.failed, outcome.skipped) == (8, 8, 0, 0)
    rows = read_results(tmp_path)
    assert [r["key"] for r in rows] == [r.key for r in small_plan.runs]
    assert comparable(rows) == serial_rows
    assert {r["force_sensor.noise_std_N"] for r in rows} == {0.0, 0.1}
    # a rerun into the same folder runs nothing
    again = run_sweep(small_plan, tmp_path, local_client, progress=False)
    assert (again.skipped, again.completed) == (8, 0)
    assert len((tmp_path / ROWS_FILE).read_text().splitlines()) == 8
    # rows another code made (another fingerprint) are not reused: those runs run again
    lines = (tmp_path / ROWS_FILE).read_text().splitlines()
    stale = [json.loads(line) for line in lines[:3]]
    assert all(row["code"] == code_fingerprint() for row in stale)
    for row in stale:
        row["code"] = "0123456789abcdef"
    fresh = [json.dumps(row) for row in stale] + lines[3:]
    (tmp_path / ROWS_FILE).write_text("\n".join(fresh) + "\n")
    third = run_sweep(small_plan, tmp_path, local_client, progress=False)
    assert (third.skipped, third.completed) == (5, 3)
    assert comparable(read_results(tmp_path)) == serial_rows


def test_a_failed_run_is_a_row_not_an_abort(tmp_path: Path, local_client: Any) -> None:
    body = {
        "controllers": ["proposed"],
        # 5 N m: the elastic MPC QP becomes infeasible at t ~ 0.26 s (tests/test_cli.py; no
        # deadline, which would cut the solve short before ProxSuite certifies it)
        "vary": {
            "simulation.duration_s": [0.4],
            "controller.params.proposed.sqp.deadline_ms": [None],
            "robot.torque_limit_Nm": [20.0, 5.0],
        },
    }
    plan = load_sweep(write_sweep(tmp_path, body))
    validate_plan(plan)
    out = tmp_path / "out"
    outcome = run_sweep(plan, out, local_client, progress=False, keep_logs=True)
    assert (outcome.completed, outcome.failed) == (1, 1)
    rows = {r["robot.torque_limit_Nm"]: r for r in read_results(out)}
    assert rows[20.0]["status"] == "completed" and rows[20.0]["reason"] is None
    failed = rows[5.0]
    assert failed["status"] == "failed"
    assert failed["reason"].startswith("t = ") and "infeasible" in failed["reason"]
    assert 0.1 < failed["failed_at_s"] < 0.4
    assert failed["max_commanded_torque_Nm"] is not None  # metrics of the rows done
    for row in rows.values():  # --keep-logs
        assert (out / "runs" / row["key"] / "trajectory.csv").is_file()


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[str]:
    """A real ``dask scheduler`` and one ``dask worker`` on 127.0.0.1; yields the address."""
    scheduler_file = tmp_path / "scheduler.json"
    processes: list[subprocess.Popen[bytes]] = []
    log = open(tmp_path / "dask.log", "wb")  # closed in the finally
    try:
        processes.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "distributed.cli.dask_scheduler",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    "0",
                    "--no-dashboard",
                    "--scheduler-file",
                    str(scheduler_file),
                ],
                env=ENV,
                stdout=log,
                stderr=log,
            )
        )
        deadline = time.monotonic() + WAIT_S
        while not scheduler_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert scheduler_file.is_file(), "the scheduler did not start"
        processes.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "distributed.cli.dask_worker",
                    "--scheduler-file",
                    str(scheduler_file),
                    "--nthreads",
                    "1",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                ],
                env=ENV,
                stdout=log,
                stderr=log,
            )
        )
        time.sleep(0.5)
        yield json.loads(scheduler_file.read_text())["address"]
    finally:
        for process in reversed(processes):
            process.terminate()
        for process in reversed(processes):
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=30)
        log.close()


def test_a_real_scheduler_and_worker_give_the_serial_table(
    tmp_path: Path, small_plan: SweepPlan, serial_rows: dict[str, Any], dask_cluster: str
) -> None:
    assert dask_cluster.startswith("tcp://127.0.0.1:")
    out = tmp_path / "out"
    code = main(
        ["sweep", str(small_plan.file), "--scheduler", dask_cluster, "--out", str(out), "-q"]
    )
    assert code == 0
    assert comparable(read_results(out)) == serial_rows
    summary = (out / "summary.md").read_text()
    assert "| `torque_limit_violation_Nm <= 0` | proposed | 4 | 4 | 100.0% |" in summary


def test_an_unreachable_scheduler_is_bad_input() -> None:
    # port 9 (discard) on loopback: nothing listens there
    with pytest.raises(ConfigError, match=r"cannot reach the Dask scheduler tcp://127\.0\.0\.1:9"):
        start_client("tcp://127.0.0.1:9", timeout_s=2.0)


def test_a_killed_sweep_resumes_without_losing_or_rerunning_a_row(tmp_path: Path) -> None:
    body = {
        "controllers": ["proposed", "classical"],
        "seeds": [0, 1, 2, 3],
        "vary": {"simulation.duration_s": [1.0], "force_sensor.noise_std_N": [0.0, 0.05]},
    }
    path = write_sweep(tmp_path, body)
    total = len(load_sweep(path).runs)
    assert total == 16
    out = tmp_path / "out"
    command = [
        sys.executable,
        "-m",
        "vampc.cli",
        "sweep",
        str(path),
        "--out",
        str(out),
        "--workers",
        "1",
        "-q",
    ]
    process = subprocess.Popen(
        command,
        env=ENV,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + WAIT_S
        while len(load_rows(out)) < 2 and time.monotonic() < deadline:
            assert process.poll() is None, "the sweep ended before it was killed"
            time.sleep(0.05)
    finally:
        os.killpg(process.pid, signal.SIGKILL)  # the sweep, its scheduler and its worker
        process.wait(timeout=30)
    before = load_rows(out)
    assert 2 <= len(before) < total, "kill the sweep midway"
    result = subprocess.run(
        [*command[:-1]], env=ENV, capture_output=True, text=True, timeout=WAIT_S * 3
    )
    assert result.returncode == 0, result.stderr
    assert f"({len(before)} already done, {total - len(before)} completed" in result.stdout
    lines = (out / ROWS_FILE).read_text().splitlines()
    assert len(lines) == total  # no finished run ran again
    after = {r["key"]: r for r in read_results(out)}
    assert len(after) == total and all(r["status"] == "completed" for r in after.values())
    for key, row in before.items():  # the rows on disk when it was killed are kept as they were
        assert after[key]["wall_time_s"] == row["wall_time_s"]
    assert (out / "summary.md").is_file()


# -- the report ------------------------------------------------------------------------------------


def serial_sweep(plan: SweepPlan) -> dict[str, dict[str, Any]]:
    """Every run of ``plan`` in this process, by key."""
    return {run.key: run_task(RunTask.of(run, plan, None)) for run in plan.runs}


def test_the_report_gives_pass_rates_worst_runs_and_a_heat_map(tmp_path: Path) -> None:
    body = {
        "controllers": ["proposed"],
        "vary": {
            "simulation.duration_s": [0.4],
            "force_sensor.noise_std_N": [0.0, 0.05],
            # 5 N m: the elastic MPC QP becomes infeasible at t ~ 0.26 s (without the deadline)
            "controller.params.proposed.sqp.deadline_ms": [None],
            "robot.torque_limit_Nm": [20.0, 5.0],
        },
        "rules": {"torque_limit_violation_Nm": "<= 0", "max_commanded_torque_Nm": "<= 100"},
        "worst_runs": 5,
    }
    plan = load_sweep(write_sweep(tmp_path, body))
    rows = serial_sweep(plan)
    assert sorted(r["status"] for r in rows.values()) == ["completed"] * 2 + ["failed"] * 2
    summary = write_report(tmp_path, plan, rows).read_text()
    assert "| proposed | 4 | 2 | 2 | 0 | 0 |" in summary  # runs, completed, failed, lost, missing
    # a failed run fails every rule
    assert "| `torque_limit_violation_Nm <= 0` | proposed | 2 | 4 | 50.0% |" in summary
    assert "| `max_commanded_torque_Nm <= 100` | proposed | 2 | 4 | 50.0% |" in summary
    failed = sorted(k for k, r in rows.items() if r["status"] == "failed")
    for key in failed:
        command = f"`vampc run {tmp_path / 'worst' / key}.yaml -c proposed`"
        assert summary.count(command) == 3  # worst of both rules, and failed
        assert (tmp_path / "worst" / f"{key}.yaml").is_file()
    assert sorted(p.stem for p in (tmp_path / "worst").iterdir()) == failed
    assert "## Failed runs (2)" in summary and "infeasible" in summary
    # the percentiles of the completed runs (two: p50 is their mean, max their max)
    torques = [r["max_commanded_torque_Nm"] for r in rows.values() if r["status"] == "completed"]
    p50, top = (sum(torques) / 2, max(torques))
    assert "| `max_commanded_torque_Nm` | proposed | 2 | " in summary
    line = next(x for x in summary.splitlines() if x.startswith("| `max_commanded_torque_Nm`"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert float(cells[4]) == pytest.approx(p50, rel=1e-3)
    assert float(cells[6]) == pytest.approx(top, rel=1e-3)
    # two grid axes (the duration has one value): a heat map per rule
    assert (tmp_path / "heatmap-torque_limit_violation_Nm.png").is_file()
    assert (tmp_path / "param-force_sensor_noise_std_N.png").is_file()
    assert "![heatmap-max_commanded_torque_Nm](heatmap-max_commanded_torque_Nm.png)" in summary


def test_the_report_has_one_row_per_case(tmp_path: Path) -> None:
    body = {
        "controllers": ["ibvs", "pvfc"],
        "vary": {"simulation.duration_s": [0.2]},
        "cases": [
            {"name": "nominal"},
            {"name": "noisy camera", "set": {"camera.pixel_noise_std_px": 1.0}, "seeds": [0, 1]},
        ],
        "rules": {"image_bound_violation_px": "<= 0"},
    }
    plan = load_sweep(write_sweep(tmp_path, body))
    rows = serial_sweep(plan)
    summary = write_report(tmp_path, plan, rows).read_text()
    section = summary.split("## Cases")[1].split("\n## ")[0]
    table = [x for x in section.splitlines() if x.startswith("| ")]
    assert table[0].startswith("| case | controller | runs | pass all rules | ")
    assert [x.split(" | ")[:3] for x in table[1:]] == [
        ["| nominal", "ibvs", "1"],
        ["| nominal", "pvfc", "1"],
        ["| noisy camera", "ibvs", "2"],
        ["| noisy camera", "pvfc", "2"],
    ]


def test_a_published_page_holds_the_rules_and_cases_and_nothing_of_the_folder(
    tmp_path: Path,
) -> None:
    body = {
        "description": "Robustness of a tiny case",
        "controllers": ["ibvs"],
        "vary": {"simulation.duration_s": [0.2]},
        "cases": [{"name": "nominal"}, {"name": "noisy", "set": {"camera.pixel_noise_std_px": 1}}],
        "rules": {"image_bound_violation_px": "<= 0"},
        "publish": "docs/page.md",
    }
    plan = load_sweep(write_sweep(tmp_path, body))
    rows = serial_sweep(plan)
    out = tmp_path / "out"
    out.mkdir()
    summary = write_report(out, plan, rows).read_text()
    page = (tmp_path / "docs" / "page.md").read_text()
    assert page.startswith("# Robustness of a tiny case\n")
    assert "Generated by `vampc sweep " in page and "do not edit by hand" in page
    for section in ("## Rules", "## Cases"):
        # the same table as in summary.md
        assert (
            page.split(section)[1].split("\n## ")[0] == summary.split(section)[1].split("\n## ")[0]
        )
    assert str(out) not in page and "## Worst runs" not in page and ".png" not in page


def test_rules_on_the_magnitude_per_case_thresholds_and_the_cases_columns(tmp_path: Path) -> None:
    body = {
        "controllers": ["ibvs"],
        "cases": [
            {"name": "quiet"},
            {
                "name": "noisy",
                "set": {"force_sensor.noise_std_N": 0.1},
                "seeds": [0, 1],
                "rules": {"peak_force_above_command_N": "<= 0.8"},  # 0.5 + 3 sigma
            },
        ],
        "rules": {"settled_force_error_N": "abs <= 0.2", "peak_force_above_command_N": "<= 0.5"},
        "columns": ["peak_force_above_command_N", "settled_force_error_N"],
    }
    plan = load_sweep(write_sweep(tmp_path, body))
    settled, peak = plan.rules
    assert settled.text == "abs(settled_force_error_N) <= 0.2"
    assert [settled.passes(v) for v in (-0.15, 0.2, -0.25, 0.21, None, math.nan)] == [
        True,
        True,
        False,
        False,
        False,
        False,
    ]
    assert settled.badness(-0.5) == pytest.approx(0.3)
    assert plan.rule_for(peak, "quiet") is peak and plan.rule_for(peak, None) is peak
    assert plan.rule_for(peak, "noisy").threshold == 0.8
    assert plan.rule_for(settled, "noisy") is settled
    values = {  # (case, seed) -> (peak above F_d, settled error)
        ("quiet", 0): (0.6, -0.25),  # fails both
        ("noisy", 0): (0.7, -0.15),  # passes both, with the case's 0.8 N
        ("noisy", 1): (0.85, 0.19),  # fails the case's 0.8 N
    }
    rows = {}
    for run in plan.runs:
        above, error = values[(run.case, run.seed)]
        rows[run.key] = {
            "key": run.key,
            "controller": run.controller,
            "seed": run.seed,
            "case": run.case,
            "status": "completed",
            "peak_force_above_command_N": above,
            "settled_force_error_N": error,
            "convergence_time_s": 0.5,
        }
    summary = write_report(tmp_path, plan, rows).read_text()
    assert "| `abs(settled_force_error_N) <= 0.2` | ibvs | 2 | 3 | 66.7% |" in summary
    assert "| `peak_force_above_command_N <= 0.5` (cases' own below) | ibvs | 1 | 3 | 33.3% |" in (
        summary
    )
    assert "- noisy: `peak_force_above_command_N <= 0.8`" in summary
    cases = summary.split("## Cases")[1].split("\n## ")[0]
    table = [x for x in cases.splitlines() if x.startswith("| ")]
    assert f"- `release_time_s`: {METRIC_DESCRIPTIONS['release_time_s']}" not in cases
    assert f"- `settled_force_error_N`: {METRIC_DESCRIPTIONS['settled_force_error_N']}" in cases
    assert table[0] == (
        "| case | controller | runs | pass all rules | peak_force_above_command_N "
        "| settled_force_error_N |"
    )
    assert table[1:] == [
        "| quiet | ibvs | 1 | 0 | 0.6 | -0.25 |",
        "| noisy | ibvs | 2 | 1 | 0.775 (0.85) | 0.02 (0.19) |",
    ]
    # the worst runs by their own threshold: 0.6 N is 0.1 N past 0.5 N, 0.85 N 0.05 N past 0.8 N
    worst = summary.split("## Worst runs of `peak_force_above_command_N <= 0.5`")[1]
    lines = [x for x in worst.split("\n## ")[0].splitlines() if x.startswith("- ")]
    assert ["case=quiet" in lines[0], "case=noisy" in lines[1], len(lines)] == [True, True, 2]
