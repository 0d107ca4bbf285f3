"""What the ``vampc`` sub-commands share: exit codes, the parser class, options and run output.

Every sub-command module (:mod:`~vampc.cli.run`, :mod:`~vampc.cli.compare`,
:mod:`~vampc.cli.bench`, :mod:`~vampc.cli.view`) imports from here and from nothing else in
:mod:`vampc.cli`; :mod:`vampc.cli.main` imports the sub-command modules. The imports run one way.

Exit codes: :data:`EXIT_OK` (0: every run completed), :data:`EXIT_RUN_FAILED` /
:data:`EXIT_INTERNAL` (1: a run failed after it started, or a bug; one line, a bug's pointing to
``--debug``), :data:`EXIT_BAD_INPUT` (2: a :class:`~vampc.errors.VampcError` found before the
run started, or a usage error; one line), :data:`EXIT_INTERRUPTED` (130: Ctrl-C, SIGTERM or
SIGHUP).

Run output (docs/reliability.md, "Data"): a command writes its files into a fresh staging folder
beside its output folder and, once written (completed, failed or interrupted), swaps it into
place (:class:`RunFolder`), under a lock; every file is written atomically
(:mod:`vampc._io`); signals that arrive during the final writes are deferred
(:func:`deferred_signals`).
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import glob
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

from vampc._io import atomic_write_text, default_mode, fsync_dir
from vampc.errors import ConfigError, VampcError
from vampc.sim.log import SimulationFailed, SimulationInterrupted

__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_INTERNAL",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_RUN_FAILED",
    "SUMMARY_ROWS",
    "ArgumentParser",
    "RunFolder",
    "SignalReceived",
    "add_command_parser",
    "add_common_arguments",
    "controller_choices_help",
    "debug_options",
    "debug_requested",
    "deferred_signals",
    "error_line",
    "exit_code",
    "interrupt_on_signals",
    "json_text",
    "run_command",
    "run_metrics",
    "run_simulation",
    "stop_line",
    "summary_table",
    "write_run",
]

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_RUN_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


class ArgumentParser(argparse.ArgumentParser):
    """argparse with a one-line usage error and exit code :data:`EXIT_BAD_INPUT`."""

    def error(self, message: str) -> Any:
        """Print ``PROG: error: MESSAGE`` (one line, no usage block) and exit with code 2."""
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def debug_options() -> argparse.ArgumentParser:
    """A parent parser holding ``--debug``, given to every sub-command (``vampc run --debug``)."""
    parent = argparse.ArgumentParser(add_help=False)
    parent.add_argument("--debug", action="store_true", help="show the full traceback of any error")
    return parent


def debug_requested(args: argparse.Namespace) -> bool:
    """Whether the full traceback was asked for: ``vampc --debug``, ``vampc CMD --debug`` or
    ``VAMPC_DEBUG=1`` (as :func:`vampc.cli.main.main` decides)."""
    return bool(
        getattr(args, "debug", False)
        or getattr(args, "debug_top", False)
        or os.environ.get("VAMPC_DEBUG") == "1"
    )


def add_command_parser(
    subparsers: Any, name: str, *, help: str, description: str | None = None
) -> argparse.ArgumentParser:
    """Add the sub-command ``name`` with the shared ``--debug`` option.

    Args:
        subparsers: The object returned by ``ArgumentParser.add_subparsers()``.
        name: The sub-command's name.
        help: One line for ``vampc --help``.
        description: The paragraph of ``vampc NAME --help`` (default: ``help``).

    Returns:
        The sub-command's parser.
    """
    parser: argparse.ArgumentParser = subparsers.add_parser(
        name, help=help, description=description or help, parents=[debug_options()]
    )
    return parser


def controller_choices_help() -> str:
    """``one of: classical, ibvs, ...``: the registered controller names, for option help."""
    from vampc.controllers.base import controller_names

    return "one of: " + ", ".join(controller_names())


def add_common_arguments(
    parser: argparse.ArgumentParser,
    *,
    out_default: str,
    duration_help: str = "simulated duration in s (default: the scenario's)",
    plots: bool = True,
) -> None:
    """Add the options ``run``, ``compare`` and ``bench`` share.

    Adds the optional SCENARIO positional (a file or a shipped scenario name), ``--out``,
    ``--overwrite``, ``--duration``, ``--no-plots`` (unless ``plots`` is False) and ``--quiet``.
    """
    parser.add_argument(
        "scenario",
        nargs="?",
        default=None,
        help="scenario YAML file, or the name of a shipped scenario (`vampc scenarios` lists "
        "them; default: two_link_paper, the paper's Section 5)",
    )
    parser.add_argument(
        "--out",
        "-o",
        default=None,
        help=f"output folder; must be new or empty unless --overwrite (default: {out_default}, "
        "which vampc replaces whole)",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace a non-empty --out (its files are deleted once the new run is written)",
    )
    parser.add_argument("--duration", type=float, default=None, help=duration_help)
    if plots:
        parser.add_argument("--no-plots", action="store_true", help="do not draw figures")
    parser.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")


# -- output folders ------------------------------------------------------------------------------


class RunFolder:
    """An output folder written whole or not at all, by one command at a time.

    ``with RunFolder(out, overwrite=...) as folder:`` takes an exclusive lock (``fcntl.flock`` on
    ``.NAME.lock`` beside the folder), checks the folder and creates a fresh, empty staging folder
    ``.NAME.partial-XXXX`` beside it (``folder.path``); the command writes its files there and
    calls :meth:`commit`, which swaps the staging folder into place (``out`` is renamed to
    ``.NAME.old-XXXX``, the staging folder to ``out``, then the old one is deleted). Leaving the
    block without :meth:`commit` deletes the staging folder and leaves ``out`` as it was.

    A folder left by a command that was killed (``.NAME.partial-*``, ``.NAME.old-*``) is
    cleaned up by the next command on the same folder; if it was killed between the two renames
    of :meth:`commit`, the previous folder is restored first.

    Args:
        out: The output folder (created with its parents).
        overwrite: Replace ``out`` even if it is not empty. Without it a non-empty ``out`` is
            refused.
        option: The option that names the folder, for the messages.

    Attributes:
        target: The output folder, as given.
        path: The staging folder to write into (inside the block).

    Raises:
        ConfigError: (On entering.) If ``out`` cannot be created or written, is a file, a mount
            point or the current folder (or holds it), is not empty and ``overwrite`` is False,
            or another command holds its lock.
    """

    def __init__(self, out: str | Path, *, overwrite: bool, option: str = "--out") -> None:
        self.target = Path(out)
        self.overwrite = overwrite
        self.option = option
        self._real = Path(os.path.abspath(self.target))
        self._lock_fd: int | None = None
        self._staging: Path | None = None
        self.committed = False

    @property
    def path(self) -> Path:
        """The staging folder to write into."""
        if self._staging is None:
            raise RuntimeError("RunFolder.path is only available inside its `with` block")
        return self._staging

    def _error(self, reason: str) -> ConfigError:
        return ConfigError(reason, file=self.target)

    def __enter__(self) -> RunFolder:
        real = self._real
        if real.is_symlink():
            real = self._real = real.resolve()
        parent, name = real.parent, real.name
        cwd = Path.cwd().resolve()
        if not name or cwd == real.resolve() or real.resolve() in cwd.parents:
            raise self._error(
                f"output folder is the current folder or holds it: choose a new {self.option}"
            )
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise self._error(
                f"output folder cannot be written ({e.strerror or e}): choose another {self.option}"
            ) from e
        self._lock()
        try:
            self._recover(parent, name)
            self._check(real)
            try:
                staging = Path(tempfile.mkdtemp(dir=parent, prefix=f".{name}.partial-"))
                os.chmod(staging, default_mode(folder=True))
            except OSError as e:
                raise self._error(
                    f"output folder cannot be written ({e.strerror or e}): choose another "
                    f"{self.option}"
                ) from e
            self._staging = staging
        except BaseException:
            self._unlock()
            raise
        return self

    def _lock(self) -> None:
        """Take the lock ``.NAME.lock`` beside the folder (not blocking), or refuse."""
        lock = self._real.parent / f".{self._real.name}.lock"
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as e:
            raise self._error(
                f"output folder cannot be written ({e.strerror or e}): choose another {self.option}"
            ) from e
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            os.close(fd)
            who = f" (pid {holder})" if holder.isdigit() else ""
            raise self._error(
                f"output folder is in use by another vampc command{who}: wait for it to end, "
                f"or choose another {self.option}"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        self._lock_fd = fd

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # releases the flock
            self._lock_fd = None

    def _recover(self, parent: Path, name: str) -> None:
        """Clean up after a command on this folder that was killed (we hold the lock)."""
        pattern = glob.escape(f".{name}.")
        olds = sorted(parent.glob(f"{pattern}old-*"), key=lambda p: p.stat().st_mtime)
        if olds and not os.path.lexists(parent / name):  # killed between the two renames
            os.rename(olds.pop(), parent / name)
        for stale in [*olds, *parent.glob(f"{pattern}partial-*")]:
            shutil.rmtree(stale, ignore_errors=True)

    def _check(self, real: Path) -> None:
        if not os.path.lexists(real):
            return
        if not real.is_dir():
            raise self._error(f"exists and is not a folder: choose another {self.option}")
        if os.path.ismount(real):
            raise self._error(
                f"output folder is a mount point, which vampc cannot replace: choose a folder "
                f"inside it as {self.option}"
            )
        if not self.overwrite and any(real.iterdir()):
            raise self._error(
                "output folder is not empty (it holds another run or other files): pass "
                f"--overwrite to replace it, or choose another {self.option}"
            )

    def commit(self) -> Path:
        """Swap the staging folder into place; returns the output folder (as given).

        Raises:
            ConfigError: If the folder cannot be replaced (the staging folder is kept, named in
                the message).
        """
        staging, real = self.path, self._real
        fsync_dir(staging)
        old: Path | None = None
        try:
            if os.path.lexists(real):
                old = real.parent / f".{real.name}.old-{staging.name.rsplit('-', 1)[-1]}"
                os.rename(real, old)
            os.rename(staging, real)
        except OSError as e:
            if old is not None and not os.path.lexists(real):
                os.rename(old, real)
            raise self._error(
                f"output folder cannot be replaced ({e.strerror or e}); the new files are in "
                f"{staging}"
            ) from e
        self.committed = True
        fsync_dir(real.parent)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.target

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            if not self.committed and self._staging is not None:
                shutil.rmtree(self._staging, ignore_errors=True)
        finally:
            self._staging = None
            self._unlock()


# -- signals -------------------------------------------------------------------------------------


class SignalReceived(KeyboardInterrupt):
    """SIGINT, SIGTERM or SIGHUP, raised as a :class:`KeyboardInterrupt` whose message names the
    signal (``"SIGTERM received"``)."""


def _termination_signals() -> list[int]:
    return [getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name)]


@contextlib.contextmanager
def interrupt_on_signals() -> Iterator[None]:
    """Inside the block, SIGINT, SIGTERM and SIGHUP raise :class:`SignalReceived` (a
    KeyboardInterrupt naming the signal).

    So a run stopped by ``kill`` or a closed terminal ends as one stopped by Ctrl-C: it writes
    what it has. Outside the main thread nothing is changed.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        raise SignalReceived(f"{signal.Signals(signum).name} received")

    signums = [signal.SIGINT, *_termination_signals()]
    previous = {signum: signal.signal(signum, interrupt) for signum in signums}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextlib.contextmanager
def deferred_signals() -> Iterator[list[str]]:
    """Inside the block, SIGINT, SIGTERM and SIGHUP are recorded instead of acted on.

    Wraps the final writes of a run, so that a signal cannot stop them half-way. The block
    gets the names of the signals received (``["SIGINT"]``), to act on once it is done; on
    leaving it, the previous handlers are restored. Outside the main thread nothing is changed.
    """
    received: list[str] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return

    def record(signum: int, frame: Any) -> None:
        received.append(signal.Signals(signum).name)

    signums = [signal.SIGINT, *_termination_signals()]
    previous = {signum: signal.signal(signum, record) for signum in signums}
    try:
        yield received
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


# -- runs and their files -----------------------------------------------------------------------


def run_simulation(
    scenario: Any, controller: Any, **options: Any
) -> tuple[Any, SimulationFailed | SimulationInterrupted | None]:
    """Simulate, keeping the log of a run that fails or is interrupted once it started.

    Args:
        scenario: The :class:`~vampc.scenario.load.Scenario`.
        controller: The controller (or its name).
        **options: Passed to :func:`~vampc.sim.loop.simulate`.

    Returns:
        The log (its ``status`` says how the run ended) and the exception that stopped it
        (None if it completed).
    """
    from vampc.sim.loop import simulate

    try:
        return simulate(scenario, controller, **options), None
    except SimulationFailed as e:
        return e.log, e
    except SimulationInterrupted as e:
        return e.log, e


def _json_safe(value: Any) -> Any:
    """``value`` with non-finite floats replaced by None (standard JSON)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def json_text(data: Any) -> str:
    """``data`` as indented, standard JSON (non-finite floats as null), ending in a newline."""
    return json.dumps(_json_safe(data), indent=2, allow_nan=False) + "\n"


def run_metrics(log: Any, scenario: Any) -> dict[str, Any]:
    """The content of ``metrics.json``: how the run ended, then its metrics.

    ``status`` (``completed``, ``failed`` or ``interrupted``); for a failed run ``reason`` (one
    line) and ``failed_at_s``, for an interrupted one ``reason`` and ``interrupted_at_s`` (the
    simulated time, s); then :func:`~vampc.analysis.metrics.compute_metrics` of the log (of the
    rows done, for a run that stopped early: the metrics that cannot be computed from a partial
    log are left out).
    """
    from vampc.analysis.metrics import compute_metrics

    head: dict[str, Any] = {"status": log.status}
    if log.status != "completed":
        head["reason"] = log.reason
        head[f"{log.status}_at_s"] = log.stopped_at_s
    base = {"scenario": log.scenario, "controller": log.controller}
    if log.status == "completed":
        metrics = compute_metrics(log, scenario)
    elif log.n_steps == 0:
        metrics = base
    else:
        try:
            metrics = compute_metrics(log, scenario)
        except Exception:  # a partial log: keep what is known
            metrics = base
    return {**head, **metrics, "rows": log.n_steps}


def write_run(
    log: Any,
    scenario: Any,
    out: Path,
    *,
    plots: bool = True,
    scenario_yaml: str | None = None,
) -> dict[str, Any]:
    """Write a run's files into ``out`` and return its metrics.

    Writes ``trajectory.csv`` (one row per plant step done), ``scenario.yaml`` (the scenario as
    run), ``metrics.json`` (:func:`run_metrics`) and, if ``plots``, the run's figures (not for
    an interrupted run, nor for fewer than 2 rows; for a failed run a figure that cannot be
    drawn is reported on stderr and skipped). Each file is written atomically.

    Args:
        log: The run's :class:`~vampc.sim.log.Log` (any status).
        scenario: The run's :class:`~vampc.scenario.load.Scenario`.
        out: An existing, writable folder (:attr:`RunFolder.path`).
        plots: Also draw the figures.
        scenario_yaml: The scenario as run (:meth:`~vampc.scenario.load.Scenario.to_yaml`
            with the command line's overrides); default the scenario's own.

    Returns:
        The metrics (:func:`run_metrics`).
    """
    metrics = run_metrics(log, scenario)
    log.write_csv(out / "trajectory.csv")
    atomic_write_text(out / "scenario.yaml", scenario_yaml or scenario.to_yaml())
    atomic_write_text(out / "metrics.json", json_text(metrics))
    if plots and log.status != "interrupted" and log.n_steps >= 2:
        from vampc.analysis.plots import write_run_figures

        if log.status == "completed":
            write_run_figures(log, scenario, out)
        else:
            try:
                write_run_figures(log, scenario, out)
            except Exception as e:  # the partial log of a failed run
                print(f"vampc: warning: figures of the failed run not drawn: {e}", file=sys.stderr)
    return metrics


def stop_line(stop: SimulationFailed | SimulationInterrupted, out: Path | str) -> str:
    """The one stderr line of a run that failed or was interrupted, naming where its log is."""
    if isinstance(stop, SimulationInterrupted):
        return (
            f"vampc: interrupted at t = {stop.time_s:.4f} s ({stop.reason}); the log so far is "
            f"in {out}"
        )
    kind = "internal error" if stop.internal else "error"
    line = f"vampc: {kind}: the run failed at {stop}; its log up to the failure is in {out}"
    return line + (" (run with --debug for the traceback)" if stop.internal else "")


def _fmt(value: Any) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, dict):
        return "/".join(_fmt(value[k]) for k in ("median", "p95", "max") if k in value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "n/a"
        return f"{value:.4g}"
    return str(value)


#: (metrics key, label with unit) of the table ``vampc run`` prints.
SUMMARY_ROWS: tuple[tuple[str, str], ...] = (
    ("convergence_time_s", "approach convergence time [s]"),
    ("force_overshoot_N", "force overshoot [N]"),
    ("force_rms_error_N", "force RMS error [N]"),
    ("peak_force_above_command_N", "peak force above F_d, whole run [N]"),
    ("settled_force_error_N", "settled force error [N]"),
    ("release_time_s", "release time [s]"),
    ("max_commanded_torque_Nm", "max |commanded torque| [N m]"),
    ("torque_limit_violation_Nm", "torque limit violation [N m]"),
    ("image_bound_violation_px", "image bound violation [px]"),
    ("image_rms_error_px", "image RMS error after approach [px]"),
    ("position_rms_error_mm", "position RMS error after approach [mm]"),
    ("realtime_factor", "real-time factor [x]"),
    ("mpc_solve_ms", "MPC solve median/p95/max [ms]"),
)


def summary_table(metrics: dict[str, Any]) -> str:
    """A short two-column text table of the main metrics (``n/a`` where a metric is None)."""
    width = max(len(label) for _, label in SUMMARY_ROWS)
    lines = [f"{label:<{width}}  {_fmt(metrics.get(key))}" for key, label in SUMMARY_ROWS]
    return "\n".join(lines)


def exit_code(error: BaseException) -> int:
    """The exit code of an exception that ends a sub-command.

    Returns:
        :data:`EXIT_RUN_FAILED` for a :class:`~vampc.sim.log.SimulationFailed` (a run that
        failed after it started), :data:`EXIT_BAD_INPUT` for any other
        :class:`~vampc.errors.VampcError`, :data:`EXIT_INTERRUPTED` for a
        :class:`KeyboardInterrupt`, else :data:`EXIT_INTERNAL`.
    """
    if isinstance(error, SimulationFailed):
        return EXIT_RUN_FAILED
    if isinstance(error, VampcError):
        return EXIT_BAD_INPUT
    if isinstance(error, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    return EXIT_INTERNAL


def error_line(error: BaseException) -> str:
    """The one line ``vampc`` prints on stderr for an exception that ends a sub-command."""
    if isinstance(error, SimulationFailed):
        kind = "internal error" if error.internal else "error"
        return f"vampc: {kind}: the run failed at {error}"
    code = exit_code(error)
    if code == EXIT_BAD_INPUT:
        return f"vampc: error: {error}"
    if code == EXIT_INTERRUPTED:
        return "vampc: interrupted"
    return (
        f"vampc: internal error: {type(error).__name__}: {error} "
        "(run with --debug for the traceback)"
    )


def run_command(
    command: Callable[[argparse.Namespace], int], args: argparse.Namespace, *, debug: bool
) -> int:
    """Run a sub-command and map what it raises to one stderr line and an exit code.

    While the command runs, SIGINT (Ctrl-C), SIGTERM and SIGHUP raise :class:`SignalReceived`
    (:func:`interrupt_on_signals`), so that they all end a command as Ctrl-C does.

    Args:
        command: The sub-command function (``args -> exit code``).
        args: Its parsed arguments.
        debug: Re-raise errors (bad input and internal) instead, for the full traceback; a
            Ctrl-C is always reported as one line.

    Returns:
        The command's exit code, or that of :func:`exit_code` for what it raised.
    """
    try:
        with interrupt_on_signals():
            return int(command(args))
    except KeyboardInterrupt as e:
        print(error_line(e), file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:
        if debug:
            raise
        print(error_line(e), file=sys.stderr)
        return exit_code(e)
