"""The figures of a sweep's report: metrics against each varied parameter, pass-rate heat maps.

Drawn on :class:`matplotlib.figure.Figure` objects (the Agg canvas on save, never ``pyplot``'s
global state), saved atomically as PNG (:func:`vampc._io.atomic_open`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from vampc._io import atomic_open
from vampc.sweep.spec import Rule

__all__ = ["is_number", "metric_figure", "pass_rate_heatmap"]

_DPI = 110


def is_number(value: Any) -> bool:
    """Whether ``value`` is a finite int or float (not a bool)."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_")


def _save(fig: Figure, path: Path) -> Path:
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=_DPI)
    return path


def metric_figure(
    rows: Sequence[dict[str, Any]],
    parameter: str,
    metrics: Sequence[str],
    controllers: Sequence[str],
    folder: Path,
) -> Path | None:
    """Each metric against one varied parameter, one colour per controller (completed runs).

    Args:
        rows: The results' rows.
        parameter: The varied key (its values must be numbers).
        metrics: The metric columns, one subplot each (those without numbers are skipped).
        controllers: The controllers, in legend order.
        folder: Where ``param-<parameter>.png`` goes.

    Returns:
        The file, or None if there is nothing to draw.
    """
    done = [r for r in rows if r.get("status") == "completed" and is_number(r.get(parameter))]
    shown = [m for m in metrics if any(is_number(r.get(m)) for r in done)]
    if not shown:
        return None
    cols = min(3, len(shown))
    nrows = math.ceil(len(shown) / cols)
    fig = Figure(figsize=(4.2 * cols, 3.2 * nrows), layout="constrained")
    axes = fig.subplots(nrows, cols, squeeze=False)
    for ax, metric in zip(axes.flat, shown, strict=False):
        for controller in controllers:
            pts = [
                (r[parameter], r[metric])
                for r in done
                if r["controller"] == controller and is_number(r.get(metric))
            ]
            if pts:
                x, y = zip(*pts, strict=True)
                ax.plot(x, y, "o", ms=4, alpha=0.7, label=controller)
        ax.set_xlabel(parameter)
        ax.set_ylabel(metric)
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(shown) :]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize="small")
    fig.suptitle(f"metrics against {parameter} (completed runs)")
    return _save(fig, folder / f"param-{_slug(parameter)}.png")


def pass_rate_heatmap(
    rows: Sequence[dict[str, Any]],
    rule: Rule,
    x_key: str,
    y_key: str,
    controllers: Sequence[str],
    folder: Path,
    passes: Callable[[dict[str, Any]], bool] | None = None,
) -> Path | None:
    """The pass rate of a rule on a two-parameter grid, one panel per controller.

    Each cell holds every run at that grid point (seeds, samples, cases); a run that did not
    complete fails the rule.

    Args:
        rows: The results' rows.
        rule: The rule.
        x_key: The varied key along x (numbers).
        y_key: The varied key along y (numbers).
        controllers: The controllers, one panel each.
        folder: Where ``heatmap-<metric>.png`` goes.
        passes: Whether a row passes (default: it completed and ``rule`` passes its metric;
            the report gives one that applies a case's own threshold).

    Returns:
        The file, or None if the grid values are not numbers.
    """
    if not all(is_number(r.get(x_key)) and is_number(r.get(y_key)) for r in rows) or not rows:
        return None
    xs = sorted({float(r[x_key]) for r in rows})
    ys = sorted({float(r[y_key]) for r in rows})
    fig = Figure(figsize=(4.4 * len(controllers), 3.6), layout="constrained")
    axes = fig.subplots(1, len(controllers), squeeze=False)[0]
    image = None
    for ax, controller in zip(axes, controllers, strict=True):
        rate = np.full((len(ys), len(xs)), np.nan)
        for i, y in enumerate(ys):
            for j, x in enumerate(xs):
                cell = [
                    r
                    for r in rows
                    if r["controller"] == controller
                    and float(r[x_key]) == x
                    and float(r[y_key]) == y
                ]
                if cell:
                    passed = sum(
                        passes(r)
                        if passes is not None
                        else r.get("status") == "completed" and rule.passes(r.get(rule.metric))
                        for r in cell
                    )
                    rate[i, j] = passed / len(cell)
        image = ax.imshow(rate, origin="lower", vmin=0.0, vmax=1.0, cmap="RdYlGn", aspect="auto")
        for i in range(len(ys)):
            for j in range(len(xs)):
                if np.isfinite(rate[i, j]):
                    ax.text(j, i, f"{rate[i, j]:.0%}", ha="center", va="center", fontsize=8)
        ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs], rotation=45)
        ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
        ax.set_xlabel(x_key)
        ax.set_ylabel(y_key)
        ax.set_title(controller)
    if image is not None:
        fig.colorbar(image, ax=list(axes), label="pass rate")
    fig.suptitle(f"pass rate of {rule.text}")
    return _save(fig, folder / f"heatmap-{_slug(rule.metric)}.png")
