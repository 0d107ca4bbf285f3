"""Sweeps: Monte Carlo and grid campaigns of many runs on Dask (``vampc sweep``).

:mod:`~vampc.sweep.spec` reads and expands a sweep file into runs, each with its effective
scenario and its key; :mod:`~vampc.sweep.runner` runs them on a Dask cluster and keeps one row
per run on disk; :mod:`~vampc.sweep.report` writes ``summary.md`` and the figures. The package
sits between :mod:`vampc.analysis` and :mod:`vampc.cli`; Dask and pyarrow are imported by the
runner only (``pip install 'vampc[sweep]'``), so ``import vampc`` stays light.
"""

from __future__ import annotations

__all__: list[str] = []
