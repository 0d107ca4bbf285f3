"""The same scenario and seed give the same ``trajectory.csv``, bit for bit (issue 9, item 2).

ProxSuite's AVX2/AVX-512 builds made a solve's rounding depend on the address of the QP
workspace modulo 64, so two processes (different heap histories) gave different logs from the
first contact, t = 0.70 s, of the two-link paper case on. vampc loads ProxSuite's portable build
(``vampc.controllers.mpc.qp``); these tests check the result:

- the real CLI in two processes gives byte-identical logs;
- so it does with every heap block moved by 16, 32 bytes or a random multiple of 16 bytes
  (``tests/native/malloc_jitter.c`` preloaded), which changed the log with the AVX builds;
- in one process, fresh solvers (fresh workspaces at other addresses) give bitwise-identical
  solutions of a recorded contact-phase MPC step;
- ProxSuite is imported only through ``vampc.controllers.mpc.qp``, and the test process has the
  portable build.

docs/reliability.md, "Reproducibility", has the cause and the evidence.
"""

from __future__ import annotations

import ast
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import vampc
from vampc.controllers.mpc import qp
from vampc.controllers.mpc.controller import make_solver
from vampc.sim.loop import build_controller, controller_context, simulate

REPO_ROOT = Path(__file__).resolve().parents[1]
JITTER_SOURCE = Path(__file__).resolve().parent / "native" / "malloc_jitter.c"
# The vampc this test imported, so that the subprocesses run the same copy.
PACKAGE_PARENT = Path(vampc.__file__).resolve().parents[1]
# The two-link case parts at its first contact (t = 0.70 s) without the fix: run past it.
RUN_DURATION_S = 1.0
# Heap layouts of the preloaded runs: every block 16 or 32 bytes past a 64-byte boundary (so
# every buffer's address modulo 32 differs between the two), and random offsets.
JITTER_LAYOUTS: dict[str, dict[str, str]] = {
    "offset16": {"MALLOC_JITTER_OFFSET": "16"},
    "offset32": {"MALLOC_JITTER_OFFSET": "32"},
    "seed1": {"MALLOC_JITTER_SEED": "1"},
}


def _env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a subprocess: this test's vampc first on the path, plus ``extra``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(PACKAGE_PARENT), env.get("PYTHONPATH", "")) if p
    )
    env.update(extra or {})
    return env


def _run_cli_concurrently(runs: dict[str, dict[str, str]], tmp_path: Path) -> dict[str, bytes]:
    """Run ``vampc run two_link_paper`` once per entry (its extra environment), concurrently.

    Returns:
        Each run's ``trajectory.csv``, as bytes.
    """
    procs = {}
    for name, extra in runs.items():
        command = [
            sys.executable, "-m", "vampc.cli", "run", "two_link_paper",
            "--duration", str(RUN_DURATION_S), "--no-plots", "-q", "--out", str(tmp_path / name),
        ]  # fmt: skip
        procs[name] = subprocess.Popen(
            command,
            cwd=tmp_path,
            env=_env(extra),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
    logs = {}
    for name, proc in procs.items():
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, f"{name}: {err}"
        logs[name] = (tmp_path / name / "trajectory.csv").read_bytes()
    return logs


def _assert_identical(logs: dict[str, bytes]) -> None:
    """All logs are byte-identical; otherwise say where and by how much two of them part."""
    (first_name, first), *others = logs.items()
    for name, log in others:
        if log == first:
            continue
        rows_a, rows_b = first.splitlines()[1:], log.splitlines()[1:]
        row = next(i for i, (a, b) in enumerate(zip(rows_a, rows_b, strict=True)) if a != b)
        a = np.loadtxt(rows_a, delimiter=",", ndmin=2)
        b = np.loadtxt(rows_b, delimiter=",", ndmin=2)
        pytest.fail(
            f"trajectory.csv of {first_name} and {name} part at t = {a[row, 0]} s "
            f"(max difference {np.max(np.abs(a - b)):.3g})"
        )


def test_two_processes_give_the_same_trajectory_csv(tmp_path: Path) -> None:
    logs = _run_cli_concurrently({"first": {}, "second": {}}, tmp_path)
    _assert_identical(logs)
    # the runs got past the first contact (t = 0.702 s), where the AVX builds parted
    t_s = np.loadtxt(tmp_path / "first" / "trajectory.csv", delimiter=",", skiprows=1)[:, 0]
    assert t_s[-1] == pytest.approx(RUN_DURATION_S)


@pytest.fixture(scope="module")
def malloc_jitter(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``tests/native/malloc_jitter.c`` compiled to a shared object (glibc and a C compiler)."""
    if sys.platform != "linux" or platform.libc_ver()[0] != "glibc":
        pytest.skip("the malloc-jitter shim needs Linux with glibc (LD_PRELOAD, __libc_memalign)")
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        pytest.skip("no C compiler (cc or gcc) on PATH to build tests/native/malloc_jitter.c")
    library = tmp_path_factory.mktemp("native") / "malloc_jitter.so"
    subprocess.run(
        [compiler, "-O2", "-shared", "-fPIC", "-o", str(library), str(JITTER_SOURCE)],
        check=True,
        capture_output=True,
    )
    return library


def _heap_offsets(library: Path, layout: dict[str, str]) -> set[int]:
    """Addresses modulo 64 of 200 ``malloc`` blocks in a process with the shim preloaded."""
    code = (
        "import ctypes; m = ctypes.CDLL(None).malloc; m.restype = ctypes.c_void_p; "
        "print(*sorted({m(n) % 64 for n in range(1, 201)}))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code],
        env=_env({"LD_PRELOAD": str(library), **layout}),
        capture_output=True,
        text=True,
        check=True,
    )
    return {int(v) for v in result.stdout.split()}


def test_the_log_does_not_depend_on_heap_addresses(malloc_jitter: Path, tmp_path: Path) -> None:
    """With ProxSuite's AVX builds these runs part at t = 0.70 s; the portable build's do not."""
    # the shim does move the blocks as its environment says
    assert _heap_offsets(malloc_jitter, JITTER_LAYOUTS["offset16"]) == {16}
    assert _heap_offsets(malloc_jitter, JITTER_LAYOUTS["offset32"]) == {32}
    assert _heap_offsets(malloc_jitter, JITTER_LAYOUTS["seed1"]) == {0, 16, 32, 48}
    runs = {
        name: {"LD_PRELOAD": str(malloc_jitter), **layout}
        for name, layout in JITTER_LAYOUTS.items()
    }
    _assert_identical(_run_cli_concurrently(runs, tmp_path))


def test_fresh_solvers_solve_a_contact_step_bit_for_bit(paper_scenario) -> None:
    """The first contact-phase MPC step, solved by 20 solvers allocated at other addresses."""
    controller = build_controller(paper_scenario, "proposed")
    calls = []
    controller.on_step = lambda step: calls.append((step.stage, step.initial_guess))
    simulate(paper_scenario, controller, duration_s=0.8)
    stage, guess = next(
        (stage, guess) for stage, guess in calls if np.any(stage.force_world_N != 0.0)
    )
    assert 0.74 <= stage.t_s <= 0.8  # the contact begins at 0.741 s
    context = controller_context(paper_scenario)
    rng = np.random.default_rng(0)
    solvers, ballast, solutions = [], [], set()
    for _ in range(20):
        # keep every solver and some ballast alive: each workspace is at a new address
        ballast.append(bytearray(int(rng.integers(16, 4000))))
        solver = make_solver(context, controller.programme, controller.params)
        solvers.append(solver)
        solution = solver.solve(stage, guess)
        assert solution.converged
        solutions.add(solution.u.tobytes())
    assert len(solutions) == 1


def test_the_test_process_has_the_portable_build() -> None:
    """tests/conftest.py imports vampc's QP module first, so no test can load the AVX build."""
    assert qp.PROXSUITE_MODULE == "proxsuite.proxsuite_pywrap"


def _imported_modules(path: Path) -> set[str]:
    """Top-level names of the modules a Python file imports."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module is not None and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_proxsuite_is_imported_only_through_the_qp_module() -> None:
    qp_module = REPO_ROOT / "vampc" / "controllers" / "mpc" / "qp.py"
    files = [*(REPO_ROOT / "vampc").rglob("*.py"), *(REPO_ROOT / "tests").rglob("*.py")]
    direct = [f for f in files if f != qp_module and "proxsuite" in _imported_modules(f)]
    assert direct == [], f"import ProxSuite through vampc.controllers.mpc.qp: {direct}"
    assert "proxsuite" in _imported_modules(qp_module)
