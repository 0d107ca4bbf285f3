"""Tests of vampc.blas_threads: one BLAS thread unless the environment chose."""

from __future__ import annotations

import os

import numpy as np  # noqa: F401  (loads the BLAS)
import pytest
from threadpoolctl import threadpool_info

from vampc.blas_threads import THREAD_VARIABLES, limit_blas_threads


def _bundled_thread_count() -> int | None:
    """The thread count of NumPy's BLAS (threadpoolctl's reading), or None without one."""
    counts = [lib["num_threads"] for lib in threadpool_info() if lib.get("user_api") == "blas"]
    return counts[0] if counts else None


def test_a_thread_count_below_one_is_refused() -> None:
    with pytest.raises(ValueError, match="n_threads must be >= 1, got 0"):
        limit_blas_threads(0)


@pytest.mark.parametrize("variable", THREAD_VARIABLES)
def test_the_environments_choice_is_respected(
    monkeypatch: pytest.MonkeyPatch, variable: str
) -> None:
    for name in THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv(variable, "3")
    before = _bundled_thread_count()
    assert limit_blas_threads() is False
    assert os.environ[variable] == "3"
    assert "OPENBLAS_NUM_THREADS" not in os.environ or variable == "OPENBLAS_NUM_THREADS"
    assert _bundled_thread_count() == before  # nothing changed in this process


def test_otherwise_one_thread_here_and_in_child_processes(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    if _bundled_thread_count() is None:
        pytest.skip("no BLAS library that threadpoolctl can limit here")
    told = limit_blas_threads(2)
    assert os.environ["OPENBLAS_NUM_THREADS"] == "2"  # child processes
    assert told and _bundled_thread_count() == min(2, os.cpu_count() or 2)
    assert limit_blas_threads.__defaults__ == (1,)  # the command line's default: one thread
    monkeypatch.delenv("OPENBLAS_NUM_THREADS")
    assert limit_blas_threads() and _bundled_thread_count() == 1
