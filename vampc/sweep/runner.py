"""Run a sweep on Dask distributed: one task per run, one row per run on disk, resumable.

:func:`run_task` is the task a worker runs: it builds the run's scenario from its effective
mapping, simulates it (:func:`vampc.sim.loop.simulate`) and returns its row (the run's key,
controller, seed, case, varied values, status, reason, wall time and every metric, flattened by
:func:`~vampc.sweep.metrics.flatten_metrics`). A run that fails is a row with ``status``
``failed`` and its ``reason``, never an error of the sweep.

:func:`run_sweep` submits the runs not yet done to a :class:`distributed.Client`
(``client.submit`` and ``distributed.as_completed``: Dask schedules them) and appends each row,
as it arrives, to ``OUT/rows.jsonl`` (one JSON line, flushed and ``fsync``-ed: a killed sweep
loses no finished row); ``OUT/results.parquet`` is rewritten from those rows atomically every
few seconds and at the end. A rerun into the same folder skips the keys already there (rows of
runs lost to the engine, status ``lost``, are run again). :func:`start_client` starts a
``LocalCluster`` sized to the machine, or connects to a scheduler by address.

Dask and pyarrow are imported here only (``pip install 'vampc[sweep]'``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from vampc._io import atomic_open, atomic_write_text, fsync_dir
from vampc.errors import ConfigError
from vampc.sweep.metrics import flatten_metrics
from vampc.sweep.spec import Run, SweepPlan

__all__ = [
    "DONE_STATUSES",
    "ROWS_FILE",
    "RUN_COLUMNS",
    "RunTask",
    "SweepOutcome",
    "load_rows",
    "lock_folder",
    "read_results",
    "run_sweep",
    "run_task",
    "start_client",
    "write_results",
]

#: The rows store: one JSON object per line, appended as runs finish.
ROWS_FILE = "rows.jsonl"
#: The results table, rewritten atomically from the rows store.
RESULTS_FILE = "results.parquet"
#: Statuses of a run that is done (a rerun skips it): it ran to its end, or it failed (a
#: property of the scenario, which a rerun would repeat). ``lost`` (the engine lost the task:
#: a worker died) is run again.
DONE_STATUSES = frozenset({"completed", "failed"})
#: The columns every row starts with, before the varied values and the metrics.
RUN_COLUMNS = (
    "key",
    "controller",
    "seed",
    "case",
    "status",
    "reason",
    "failed_at_s",
    "wall_time_s",
    "code",
)


@dataclasses.dataclass(frozen=True)
class RunTask:
    """What a worker needs for one run (picklable: plain data).

    Attributes:
        run: The run (key, controller, seed, case, varied values, effective scenario).
        scenario_path: The base scenario file (absolute; relative URDF paths resolve from it).
        log_dir: Folder to write ``trajectory.csv`` and ``scenario.yaml`` into (``--keep-logs``),
            or None.
        code: The plan's code fingerprint, recorded in the row.
    """

    run: Run
    scenario_path: str
    log_dir: str | None = None
    code: str = ""

    @classmethod
    def of(cls, run: Run, plan: SweepPlan, log_root: Path | None) -> RunTask:
        """The task of ``run``; its log goes to ``log_root/KEY`` if ``log_root`` is given."""
        return cls(
            run=run,
            scenario_path=str(plan.scenario_path),
            log_dir=None if log_root is None else str(log_root.resolve() / run.key),
            code=plan.code,
        )


def _head(task: RunTask) -> dict[str, Any]:
    run = task.run
    head: dict[str, Any] = {"key": run.key, "controller": run.controller, "seed": run.seed}
    if run.case is not None:
        head["case"] = run.case
    return {**head, **run.params, "code": task.code}


def run_task(task: RunTask) -> dict[str, Any]:
    """Run one run of a sweep (on a worker); returns its row, whatever happens in the run.

    Args:
        task: The run.

    Returns:
        The row: key, controller, seed, case (with cases), the varied values, ``status``
        (``completed`` or ``failed``), ``reason`` (None, or one line: ``t = T s: REASON`` for a
        run that failed after it started), ``failed_at_s``, ``wall_time_s`` (of the whole task,
        s) and the
        flattened metrics (of the rows done, for a failed run, where they can be computed).
    """
    from vampc.analysis.metrics import compute_metrics
    from vampc.scenario.load import scenario_from_mapping
    from vampc.sim.log import SimulationFailed
    from vampc.sim.loop import simulate

    start = time.perf_counter()
    row = _head(task)
    log = None
    scenario = None
    status, reason, failed_at = "completed", None, None
    try:
        path = Path(task.scenario_path)
        scenario = scenario_from_mapping(task.run.mapping, path)
        log = simulate(scenario, task.run.controller)
    except SimulationFailed as e:
        log, status, failed_at = e.log, "failed", float(e.time_s or 0.0)
        reason = f"t = {failed_at:.4f} s: {e.reason}"
    except Exception as e:  # a run must never abort the sweep: it is a row
        status, reason = "failed", f"{type(e).__name__}: {' '.join(str(e).split())}"
    metrics: dict[str, Any] = {}
    if log is not None and scenario is not None and log.n_steps > 0:
        try:
            metrics = flatten_metrics(compute_metrics(log, scenario))
        except Exception as e:  # a partial log: keep the status and the reason
            if status == "completed":
                status, reason = "failed", f"metrics: {type(e).__name__}: {e}"
        if task.log_dir is not None:
            folder = Path(task.log_dir)
            folder.mkdir(parents=True, exist_ok=True)
            log.write_csv(folder / "trajectory.csv")
            atomic_write_text(
                folder / "scenario.yaml", scenario.to_yaml(controller=task.run.controller)
            )
    row.update(status=status, reason=reason, failed_at_s=failed_at)
    row["wall_time_s"] = time.perf_counter() - start
    row.update(metrics)
    return row


def _lost_row(task: RunTask, error: BaseException | None) -> dict[str, Any]:
    text = "" if error is None else " ".join(str(error).split())
    reason = f"lost by the engine: {type(error).__name__}: {text}" if error else "cancelled"
    return {**_head(task), "status": "lost", "reason": reason, "wall_time_s": None}


# -- the rows store and the results table -------------------------------------------------------


def load_rows(out: Path) -> dict[str, dict[str, Any]]:
    """The rows in ``OUT/rows.jsonl``, by key (a later row of a key replaces an earlier one).

    A last line cut short by a kill is ignored (and dropped by the next append).
    """
    file = out / ROWS_FILE
    rows: dict[str, dict[str, Any]] = {}
    if not file.is_file():
        return rows
    for line in file.read_text(encoding="utf-8").splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and isinstance(row.get("key"), str):
            rows[row["key"]] = row
    return rows


class _RowStore:
    """``OUT/rows.jsonl``, opened for appending; each row is flushed and ``fsync``-ed."""

    def __init__(self, out: Path) -> None:
        file = out / ROWS_FILE
        if file.is_file():  # drop a last line cut short by a kill
            data = file.read_bytes()
            if data and not data.endswith(b"\n"):
                with open(file, "r+b") as f:
                    f.truncate(data.rfind(b"\n") + 1)
        self._file = open(file, "a", encoding="utf-8")  # closed by close()
        fsync_dir(out)

    def append(self, row: dict[str, Any]) -> None:
        self._file.write(json.dumps(row, separators=(",", ":")) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()


def _column(values: list[Any]) -> Any:
    """A pyarrow array of one column (inferred; mixed types fall back to JSON text)."""
    import pyarrow as pa

    try:
        return pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return pa.array([None if v is None else json.dumps(v) for v in values], type=pa.string())


def write_results(out: Path, plan: SweepPlan, rows: dict[str, dict[str, Any]]) -> Path:
    """Write ``OUT/results.parquet`` atomically: one row per run of ``plan`` that has a row, in
    the plan's order.

    Columns: key, controller, seed, case (only with cases), the varied keys, status, reason,
    failed_at_s, wall_time_s, code (the code fingerprint), then the metrics
    (the union over the rows; a metric a row lacks is null).

    Returns:
        The file.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    selected = [rows[r.key] for r in plan.runs if r.key in rows]
    head = ["key", "controller", "seed", *(["case"] if plan.spec.cases else [])]
    names = [*head, *plan.axes, "status", "reason", "failed_at_s", "wall_time_s", "code"]
    for row in selected:
        names += [c for c in row if c not in names]
    names = list(dict.fromkeys(names))  # a varied key named like a run column appears once
    table = pa.table({name: _column([row.get(name) for row in selected]) for name in names})
    file = out / RESULTS_FILE
    with atomic_open(file, "wb") as f:
        pq.write_table(table, f)
    return file


def read_results(out: Path) -> list[dict[str, Any]]:
    """The rows of ``OUT/results.parquet`` (one dict per run)."""
    import pyarrow.parquet as pq

    return list(pq.read_table(out / RESULTS_FILE).to_pylist())


@contextlib.contextmanager
def lock_folder(out: Path) -> Iterator[None]:
    """Hold ``OUT/.lock`` (``fcntl.flock``, not blocking) while the block runs.

    Raises:
        ConfigError: If another ``vampc sweep`` holds it (naming its pid).
    """
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / ".lock", os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            raise ConfigError(
                f"output folder is in use by another vampc sweep (pid {holder or '?'}): wait for "
                "it to end, or choose another --out",
                file=out,
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        yield
    finally:
        os.close(fd)


# -- the engine ---------------------------------------------------------------------------------


def start_client(
    scheduler: str | None = None, workers: int | None = None, *, timeout_s: float = 20.0
) -> tuple[Any, Any]:
    """A Dask client: connected to ``scheduler``, or to a new ``LocalCluster``.

    Args:
        scheduler: A scheduler's address (``tcp://HOST:8786``), or None for a local cluster.
        workers: Worker processes of the local cluster (one thread each); default
            ``os.cpu_count()``.
        timeout_s: How long to try to reach ``scheduler``, s.

    Returns:
        ``(client, cluster)``; ``cluster`` is None for a scheduler given by address (close both
        when done: the client first).

    Raises:
        ConfigError: If the scheduler cannot be reached (key ``--scheduler``) or ``workers``
            is < 1.
    """
    import distributed

    if scheduler is not None:
        try:
            return distributed.Client(scheduler, timeout=f"{timeout_s}s"), None
        except OSError as e:
            raise ConfigError(
                f"cannot reach the Dask scheduler {scheduler}: {e}", key="--scheduler"
            ) from e
    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise ConfigError(f"needs at least 1 worker, got {n}", key="--workers")
    cluster = distributed.LocalCluster(
        n_workers=n,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        host="127.0.0.1",
    )
    return distributed.Client(cluster), cluster


@dataclasses.dataclass(frozen=True)
class SweepOutcome:
    """How a sweep ended.

    Attributes:
        total: Runs in the sweep.
        skipped: Runs already done in the folder (not run again).
        completed: Runs of this call that completed.
        failed: Runs of this call that failed (rows with status ``failed``).
        lost: Runs the engine lost (status ``lost``; a rerun retries them).
        rows: Every row of the sweep's runs, by key.
    """

    total: int
    skipped: int
    completed: int
    failed: int
    lost: int
    rows: dict[str, dict[str, Any]]


def run_sweep(
    plan: SweepPlan,
    out: Path,
    client: Any,
    *,
    keep_logs: bool = False,
    progress: bool = True,
    flush_every_s: float = 5.0,
) -> SweepOutcome:
    """Run the sweep's runs not yet done in ``out`` on ``client``; keep one row per run.

    A run is done if ``out`` has a row of its key, completed or failed, made by this code (the
    row's ``code``, :func:`~vampc.sweep.spec.code_fingerprint`): after a change of vampc's code
    every run is run again (the earlier rows stay in ``rows.jsonl``).

    Args:
        plan: The sweep (validated: :func:`~vampc.sweep.spec.validate_plan`).
        out: The output folder (created; the caller holds :func:`lock_folder`).
        client: A :class:`distributed.Client`.
        keep_logs: Write each run's ``trajectory.csv`` and ``scenario.yaml`` under
            ``OUT/runs/KEY/``.
        progress: Show a progress bar (runs done, failed, ETA) on stderr.
        flush_every_s: Rewrite ``results.parquet`` at most this often while runs finish, s
            (every row is on disk in ``rows.jsonl`` as soon as it arrives).

    Returns:
        The outcome (its rows include those of earlier calls).

    Raises:
        KeyboardInterrupt: If interrupted; the rows that arrived are kept and
            ``results.parquet`` is written first.
    """
    import distributed
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    rows = load_rows(out)
    plan_keys = {r.key for r in plan.runs}
    code = plan.code
    # A row is reused only if this code made it (rows of other code stay in rows.jsonl).
    done = {
        k
        for k, r in rows.items()
        if k in plan_keys and r.get("status") in DONE_STATUSES and r.get("code") == code
    }
    log_root = out / "runs" if keep_logs else None
    tasks = {r.key: RunTask.of(r, plan, log_root) for r in plan.runs if r.key not in done}
    counts = {"completed": 0, "failed": 0, "lost": 0}
    store = _RowStore(out)
    bar = tqdm(
        total=len(plan.runs),
        initial=len(done),
        disable=not progress,
        unit="run",
        desc=f"vampc sweep {plan.name}",
        dynamic_ncols=True,
    )
    futures: dict[Any, str] = {}
    try:
        for key, task in tasks.items():
            future = client.submit(run_task, task, key=f"vampc-run-{key}", pure=False)
            futures[future] = key
        last_flush = time.monotonic()
        for future in distributed.as_completed(list(futures)):
            task = tasks[futures[future]]
            if future.status == "finished":
                row = future.result()
            else:
                row = _lost_row(task, future.exception() if future.status == "error" else None)
            future.release()
            store.append(row)
            rows[row["key"]] = row
            status = str(row["status"])
            counts[status] = counts.get(status, 0) + 1
            bar.set_postfix(failed=counts["failed"], lost=counts["lost"], refresh=False)
            bar.update(1)
            if time.monotonic() - last_flush >= flush_every_s:
                write_results(out, plan, rows)
                last_flush = time.monotonic()
    finally:
        bar.close()
        store.close()
        pending = [f for f in futures if f.status == "pending"]
        if pending:
            with contextlib.suppress(Exception):
                client.cancel(pending)
        write_results(out, plan, rows)
    return SweepOutcome(
        total=len(plan.runs),
        skipped=len(done),
        completed=counts["completed"],
        failed=counts["failed"],
        lost=counts["lost"],
        rows={k: rows[k] for k in (r.key for r in plan.runs) if k in rows},
    )
