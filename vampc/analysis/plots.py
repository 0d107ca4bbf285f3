"""Figures of a run and of a comparison of runs (the paper's Figures 4-6, Section 5.2).

Five figures, read from the :class:`~vampc.sim.loop.Log` only (and the scenario for tolerances,
contact planes and controller parameters):

``image_trajectory``
    Feature trajectories in the image plane (u right, v down, as in an image): the plant's
    noise-free features ``s``, the desired ``s_d`` and the reference ``s_r``, start and end
    markers, the image bounds of Eq. 30 as a rectangle (Fig. 4A-C).
``image_error``
    Per-point pixel distance ``|s_i - s_d,i|`` against time, with the phase boundaries, the
    convergence tolerance and the approach convergence time (Fig. 4D-F).
``position``
    End-effector path and desired path in the Cartesian plane of a planar robot (the coordinate
    that stays constant is dropped), or in 3-D otherwise, with the contact planes (Fig. 5A).
``force``
    Contact normal force against time with the command ``F_d`` and the band
    ``F_d .. F_d + delta_f`` of Eq. 28 (Fig. 6).
``torque``
    Applied (solid) and commanded (dashed) joint torques, one subplot per joint, the region
    beyond the torque limits shaded red (Fig. 5B).

Only this module (and the sweep report's figures, :mod:`vampc.sweep.figures`) imports
matplotlib. It draws on :class:`matplotlib.figure.Figure` objects
(rendered by the Agg / SVG canvases on save), never through ``pyplot``'s global state, so it runs
headless and from several threads at once.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon, Rectangle
from matplotlib.ticker import MaxNLocator, ScalarFormatter
from matplotlib.transforms import blended_transform_factory

from vampc._io import atomic_open
from vampc.errors import ConfigError

if TYPE_CHECKING:
    from vampc.scenario.load import Scenario
    from vampc.sim.log import Log

__all__ = [
    "DEFAULT_FORCE_TOLERANCE_N",
    "FIGURE_FORMATS",
    "FIGURE_NAMES",
    "write_comparison_figures",
    "write_run_figures",
]

FIGURE_FORMATS: tuple[str, ...] = ("png", "svg")
FIGURE_NAMES: tuple[str, ...] = ("image_trajectory", "image_error", "position", "force", "torque")
DEFAULT_FORCE_TOLERANCE_N = 0.5
"""delta_f of Eq. 28 when the scenario gives no ``force_tolerance_N`` for the controller."""

FIGSIZE_IN = (7.0, 4.5)
DPI = 120
_PLANAR_TOL_M = 1e-6
_LIMIT_RED = "#d62728"
_PHASE_GREY = "0.45"


# -- public API ----------------------------------------------------------------------------------


def write_run_figures(
    log: Log, scenario: Scenario, out_dir: str | Path, *, fmt: str = "png"
) -> list[Path]:
    """Write the five figures of one run into ``out_dir``.

    Args:
        log: The run's log.
        scenario: The scenario it ran (metric tolerances, phases, contact planes, controller
            parameters).
        out_dir: Output folder (created if missing).
        fmt: ``"png"`` or ``"svg"``.

    Returns:
        The written files, in the order of :data:`FIGURE_NAMES`.

    Raises:
        ConfigError: For an unknown ``fmt``.
    """
    return write_comparison_figures({log.controller: log}, scenario, out_dir, fmt=fmt)


def write_comparison_figures(
    logs: Mapping[str, Log], scenario: Scenario, out_dir: str | Path, *, fmt: str = "png"
) -> list[Path]:
    """Write the five figures with several runs side by side on shared axes.

    Image trajectories and image errors get one column per run; position, force and torque
    overlay the runs, one colour per run. With a single run these are the run's own figures.

    Args:
        logs: Runs by label (the label is shown in titles and legends), in display order.
        scenario: The scenario they ran.
        out_dir: Output folder (created if missing).
        fmt: ``"png"`` or ``"svg"``.

    Returns:
        The written files, in the order of :data:`FIGURE_NAMES`.

    Raises:
        ConfigError: For an unknown ``fmt`` or an empty ``logs``.
    """
    fmt = _check_format(fmt)
    if not logs:
        raise ConfigError("no runs to draw: give at least one log", key="logs")
    runs = list(logs.items())
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    builders: dict[str, Callable[[list[tuple[str, Log]], Scenario], Figure]] = {
        "image_trajectory": _image_trajectory_figure,
        "image_error": _image_error_figure,
        "position": _position_figure,
        "force": _force_figure,
        "torque": _torque_figure,
    }
    written = []
    for name in FIGURE_NAMES:
        fig = builders[name](runs, scenario)
        path = out / f"{name}.{fmt}"
        _save(fig, path, fmt)
        written.append(path)
    return written


# -- shared helpers ------------------------------------------------------------------------------


def _check_format(fmt: str) -> str:
    if not isinstance(fmt, str) or fmt.lower() not in FIGURE_FORMATS:
        raise ConfigError(
            f"unknown figure format {fmt!r}: choose one of {', '.join(FIGURE_FORMATS)}",
            key="fmt",
            value=fmt,
        )
    return fmt.lower()


def _save(fig: Figure, path: Path, fmt: str) -> None:
    """Save a figure atomically (a temporary file renamed into place: never a truncated file)."""
    # No date in the SVG so that the same log gives the same file.
    metadata = {"Date": None} if fmt == "svg" else None
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format=fmt, dpi=DPI, metadata=metadata)


def _figure(width_in: float = FIGSIZE_IN[0], height_in: float = FIGSIZE_IN[1]) -> Figure:
    return Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")


def _run_colour(i: int) -> str:
    return f"C{i % 10}"


def _title(runs: Sequence[tuple[str, Log]], what: str) -> str:
    scenario = runs[0][1].scenario
    if len(runs) == 1:
        return f"{what}: {scenario}, controller '{runs[0][0]}'"
    return f"{what}: {scenario}"


def _phase_spans(log: Log) -> list[tuple[float, float, str]]:
    """(start_s, end_s, name) of each contiguous phase in the log."""
    t, phase = log.t_s, log.phase
    if t.size == 0:
        return []
    change = np.flatnonzero(phase[1:] != phase[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [t.size - 1]])
    return [(float(t[a]), float(t[b]), str(phase[a])) for a, b in zip(starts, ends, strict=True)]


def _mark_phases(ax: Axes, log: Log, *, names: bool = True) -> None:
    """Dotted vertical lines at the phase boundaries, phase names along the top."""
    spans = _phase_spans(log)
    trans = blended_transform_factory(ax.transData, ax.transAxes)
    for i, (start, _end, name) in enumerate(spans):
        if i > 0:
            ax.axvline(start, color=_PHASE_GREY, lw=1.0, ls=":", zorder=1)
        if names and len(spans) > 1:
            ax.text(
                start,
                0.98,
                f" {name}",
                transform=trans,
                ha="left",
                va="top",
                fontsize=8,
                color=_PHASE_GREY,
                style="italic",
            )


def _phase_handles(runs: Sequence[tuple[str, Log]]) -> list[Line2D]:
    """The legend entry of the phase boundaries, if any run has one."""
    if not any(len(_phase_spans(log)) > 1 for _, log in runs):
        return []
    return [Line2D([], [], color=_PHASE_GREY, lw=1.0, ls=":", label="phase boundary")]


# -- image plane (Fig. 4A-C) ---------------------------------------------------------------------


def _point_label(j: int, k: int) -> str:
    return "feature" if k == 1 else f"P{j}"


def _expand_to_aspect(
    xlim: tuple[float, float], ylim: tuple[float, float], aspect: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Grow the smaller side of a view about its centre so that width / height = aspect."""
    w, h = xlim[1] - xlim[0], ylim[1] - ylim[0]
    if w <= 0 or h <= 0:
        return xlim, ylim
    if w / h < aspect:
        cx, w = (xlim[0] + xlim[1]) / 2, h * aspect
        xlim = (cx - w / 2, cx + w / 2)
    else:
        cy, h = (ylim[0] + ylim[1]) / 2, w / aspect
        ylim = (cy - h / 2, cy + h / 2)
    return xlim, ylim


def _box_aspect(fig: Figure, ax: Axes) -> float:
    """Width / height of an axes box once the figure is laid out (one layout pass)."""
    fig.draw_without_rendering()
    pos = ax.get_position()
    width_in, height_in = fig.get_size_inches()
    return float(pos.width * width_in / max(pos.height * height_in, 1e-9))


def _free_corner(
    xlim: tuple[float, float],
    ylim: tuple[float, float],
    curves: Sequence[np.ndarray],
    size: float | tuple[float, float],
    *,
    y_down: bool = False,
) -> tuple[float, float]:
    """Lower-left corner (axes fraction) of the corner box of ``size`` that holds least data."""
    w, h = (size, size) if isinstance(size, float | int) else size
    pts = np.vstack([c for c in curves if c.size]) if curves else np.empty((0, 2))
    fx = (pts[:, 0] - xlim[0]) / (xlim[1] - xlim[0])
    fy = (pts[:, 1] - ylim[0]) / (ylim[1] - ylim[0])
    if y_down:
        fy = 1.0 - fy
    pad = 0.03
    best, best_count = (1 - pad - w, 1 - pad - h), math.inf
    for x0 in (1 - pad - w, pad + 0.06):  # leave the y tick labels of a left inset clear
        for y0 in (0.84 - h, pad + 0.06):  # and the phase names at the top
            inside = (fx >= x0 - pad) & (fx <= x0 + w + pad) & (fy >= y0 - pad)
            count = int(np.count_nonzero(inside & (fy <= y0 + h + pad)))
            if count < best_count:
                best, best_count = (x0, y0), count
    return best


def _image_curves(log: Log) -> list[np.ndarray]:
    out = []
    for arr in (log.true_features_px, log.desired_features_px, log.reference_features_px):
        for j in range(arr.shape[1] // 2):
            out.append(arr[:, 2 * j : 2 * j + 2])
    return out


def _image_view(
    runs: list[tuple[str, Log]], lo: tuple[float, float], hi: tuple[float, float], aspect: float
) -> tuple[tuple[float, float], tuple[float, float], bool]:
    """The (u, v) view: the whole image, or a zoom on the trajectories when they are small."""
    pts = np.vstack([c for _, log in runs for c in _image_curves(log)])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    width, height = hi[0] - lo[0], hi[1] - lo[1]
    if pts.size == 0:
        return (lo[0], hi[0]), (lo[1], hi[1]), False
    d_lo, d_hi = pts.min(axis=0), pts.max(axis=0)
    full_u = (min(lo[0], d_lo[0]), max(hi[0], d_hi[0]))
    full_v = (min(lo[1], d_lo[1]), max(hi[1], d_hi[1]))
    span = d_hi - d_lo
    zoom = span[0] < 0.5 * width and span[1] < 0.5 * height
    if not zoom:
        mu, mv = 0.03 * (full_u[1] - full_u[0]), 0.03 * (full_v[1] - full_v[0])
        return (full_u[0] - mu, full_u[1] + mu), (full_v[0] - mv, full_v[1] + mv), False
    margin = max(0.12 * float(span.max()), 15.0)
    ulim = [d_lo[0] - margin, d_hi[0] + margin]
    vlim = [d_lo[1] - margin, d_hi[1] + margin]
    # show an image edge that is close to the data
    near_u, near_v = 0.1 * width, 0.1 * height
    if d_lo[0] - lo[0] < near_u:
        ulim[0] = min(ulim[0], lo[0] - 0.02 * width)
    if hi[0] - d_hi[0] < near_u:
        ulim[1] = max(ulim[1], hi[0] + 0.02 * width)
    if d_lo[1] - lo[1] < near_v:
        vlim[0] = min(vlim[0], lo[1] - 0.02 * height)
    if hi[1] - d_hi[1] < near_v:
        vlim[1] = max(vlim[1], hi[1] + 0.02 * height)
    u_view, v_view = _expand_to_aspect((ulim[0], ulim[1]), (vlim[0], vlim[1]), aspect)
    return u_view, v_view, True


def _draw_image_run(ax: Axes, log: Log, lo, hi, *, lw: float = 1.8, markers: bool = True) -> bool:
    """Draw one run's feature trajectories; returns whether s_r differs from s_d."""
    s, sd, sr = log.true_features_px, log.desired_features_px, log.reference_features_px
    k = s.shape[1] // 2
    has_ref = bool(np.any(np.abs(sr - sd) > 1e-6))
    ax.add_patch(
        Rectangle(
            (lo[0], lo[1]),
            hi[0] - lo[0],
            hi[1] - lo[1],
            facecolor="0.97",
            edgecolor="0.2",
            lw=1.2,
            zorder=0,
        )
    )
    for j in range(k):
        c = _run_colour(j)
        u, v = s[:, 2 * j], s[:, 2 * j + 1]
        ud, vd = sd[:, 2 * j], sd[:, 2 * j + 1]
        ax.plot(ud, vd, color="k", ls="--", lw=0.7 * lw, zorder=3)
        if has_ref:
            ax.plot(sr[:, 2 * j], sr[:, 2 * j + 1], color=c, ls=":", lw=0.8 * lw, zorder=3)
        ax.plot(u, v, color=c, lw=lw, zorder=2)
        if markers:
            ax.plot(u[0], v[0], "o", mfc="white", mec=c, mew=1.5, ms=7, zorder=4)
            ax.plot(u[-1], v[-1], "s", color=c, ms=5, zorder=4)
            ax.plot(ud[-1], vd[-1], "x", color="k", ms=7, mew=1.5, zorder=5)
            if k > 1:
                ax.annotate(
                    _point_label(j, k),
                    (u[0], v[0]),
                    xytext=(6, 4),
                    textcoords="offset points",
                    color=c,
                    fontsize=8,
                    fontweight="bold",
                )
    return has_ref


def _image_trajectory_figure(runs: list[tuple[str, Log]], scenario: Scenario) -> Figure:
    nc = len(runs)
    lo, hi = _image_bounds(runs[0][1])
    fig = _figure(max(FIGSIZE_IN[0], 3.4 * nc), FIGSIZE_IN[1])
    if nc == 1:
        grid = fig.add_gridspec(2, 2, width_ratios=(3.0, 1.0), height_ratios=(1.1, 1.0))
        main = fig.add_subplot(grid[:, 0])
        axes = [main]
        aspect = 1.25
    else:
        axes = list(fig.subplots(1, nc, sharex=True, sharey=True, squeeze=False)[0])
        aspect = 0.95
    u_view, v_view, zoomed = _image_view(runs, lo, hi, aspect)
    any_reference = False
    for ax, (label, log) in zip(axes, runs, strict=True):
        any_reference |= _draw_image_run(ax, log, lo, hi)
        if nc > 1:
            ax.set_title(label, fontsize=10)
        ax.set_xlabel("u [px]")
        ax.grid(True, alpha=0.3)
        ax.set_xlim(*u_view)
        ax.set_ylim(v_view[1], v_view[0])  # v grows downwards, as in an image
    axes[0].set_ylabel("v [px] (pointing down)")
    bounds_text = f"image bounds ({lo[0]:g}..{hi[0]:g} x {lo[1]:g}..{hi[1]:g} px)"
    handles: list[Any] = [
        Line2D([], [], color="C0", lw=1.8, label=r"$s$ (true features)"),
        Line2D([], [], color="k", ls="--", lw=1.2, label=r"$s_d$ (desired)"),
    ]
    if any_reference:
        handles.append(Line2D([], [], color="C0", ls=":", lw=1.4, label=r"$s_r$ (reference)"))
    else:
        handles[1].set_label(r"$s_d$ (desired; $s_r = s_d$)")
    handles += [
        Line2D([], [], ls="", marker="o", mfc="white", mec="0.3", mew=1.5, ms=7, label="start"),
        Line2D([], [], ls="", marker="s", color="0.3", ms=5, label="end"),
        Line2D([], [], ls="", marker="x", color="k", ms=7, mew=1.5, label=r"final $s_d$"),
        Patch(facecolor="0.97", edgecolor="0.2", label=bounds_text.replace(" (", "\n(")),
    ]
    if nc == 1:
        legend_ax = fig.add_subplot(grid[0, 1])
        legend_ax.axis("off")
        legend_ax.legend(handles=handles, loc="center", fontsize=8)
        if zoomed:
            over = fig.add_subplot(grid[1, 1])
            _draw_image_run(over, runs[0][1], lo, hi, lw=1.0, markers=False)
            w, h = hi[0] - lo[0], hi[1] - lo[1]
            over.set_xlim(lo[0] - 0.04 * w, hi[0] + 0.04 * w)
            over.set_ylim(hi[1] + 0.04 * h, lo[1] - 0.04 * h)
            over.set_aspect("equal", adjustable="box")
            over.set_title("whole image (red: zoom)", fontsize=8)
            over.tick_params(labelsize=7)
            over.set_xlabel("u [px]", fontsize=7)
            over.set_ylabel("v [px]", fontsize=7)
    else:
        handles[-1].set_label(bounds_text)
        fig.legend(handles=handles, loc="outside lower center", ncols=4, fontsize=8)
    fig.suptitle(_title(runs, "Image trajectory"), fontsize=11)
    # equal pixel scales: fit the view to the laid-out axes box, then fix the aspect
    u_view, v_view, zoomed = _image_view(runs, lo, hi, _box_aspect(fig, axes[0]))
    for ax in axes:
        ax.set_xlim(*u_view)
        ax.set_ylim(v_view[1], v_view[0])
        ax.set_aspect("equal", adjustable="box")
    if nc == 1 and zoomed:
        over.add_patch(
            Rectangle(
                (u_view[0], v_view[0]),
                u_view[1] - u_view[0],
                v_view[1] - v_view[0],
                fill=False,
                edgecolor="C3",
                lw=1.0,
                ls="--",
                zorder=6,
            )
        )
    return fig


def _image_bounds(log: Log) -> tuple[tuple[float, float], tuple[float, float]]:
    lower, upper = log.image_lower_px, log.image_upper_px
    lo = (float(np.min(lower[0::2])), float(np.min(lower[1::2])))
    hi = (float(np.max(upper[0::2])), float(np.max(upper[1::2])))
    return lo, hi


# -- image error (Fig. 4D-F) ---------------------------------------------------------------------


def _convergence_time(log: Log, scenario: Scenario) -> float | None:
    from vampc.analysis.metrics import compute_metrics

    value = compute_metrics(log, scenario).get("convergence_time_s")
    return None if value is None else float(value)


def _draw_image_error(ax: Axes, log: Log, tol: float) -> list[np.ndarray]:
    """Per-point error norms (and u, v errors for a single point); returns the (t, e) curves."""
    err = log.true_features_px - log.desired_features_px
    per_point = np.hypot(err[:, 0::2], err[:, 1::2])
    k = per_point.shape[1]
    curves = []
    for j in range(k):
        label = r"$\|s - s_d\|$" if k == 1 else f"P{j}: $\\|s_{j} - s_{{d,{j}}}\\|$"
        ax.plot(log.t_s, per_point[:, j], color=_run_colour(j), lw=1.6, label=label, zorder=3)
        curves.append(np.column_stack([log.t_s, per_point[:, j]]))
    if k == 1:
        ax.plot(log.t_s, err[:, 0], color="C1", lw=1.0, ls="--", label=r"$u - u_d$", zorder=2)
        ax.plot(log.t_s, err[:, 1], color="C2", lw=1.0, ls="-.", label=r"$v - v_d$", zorder=2)
        curves += [np.column_stack([log.t_s, err[:, 0]]), np.column_stack([log.t_s, err[:, 1]])]
    ax.axhline(tol, color=_LIMIT_RED, lw=1.0, ls="--", zorder=1)
    ax.axhline(0.0, color="0.6", lw=0.6, zorder=0)
    return curves


def _image_error_figure(runs: list[tuple[str, Log]], scenario: Scenario) -> Figure:
    nc = len(runs)
    fig = _figure(max(FIGSIZE_IN[0], 3.4 * nc), FIGSIZE_IN[1])
    axes = fig.subplots(1, nc, sharex=True, sharey=True, squeeze=False)[0]
    tol = float(scenario.config.metrics.convergence_tolerance_px)
    approach = scenario.config.metrics.approach_phase
    all_curves = []
    for ax, (label, log) in zip(axes, runs, strict=True):
        curves = _draw_image_error(ax, log, tol)
        all_curves.append(curves)
        _mark_phases(ax, log)
        conv = _convergence_time(log, scenario)
        if conv is not None:
            ax.axvline(conv, color="k", lw=1.0, ls="-", alpha=0.6, zorder=1)
            ax.annotate(
                f"converged\n{conv:.2f} s",
                xy=(conv, tol),
                xytext=(8, 30),
                textcoords="offset points",
                fontsize=8,
                arrowprops={"arrowstyle": "->", "color": "0.3", "lw": 0.8},
                bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.0},
                zorder=6,
            )
        if nc > 1:
            ax.set_title(label, fontsize=10)
        ax.set_xlabel("time [s]")
        ax.grid(True, alpha=0.3)
    values = np.concatenate([c[:, 1] for curves in all_curves for c in curves] + [[0.0, tol]])
    values = values[np.isfinite(values)]
    peak, low = float(values.max()), float(values.min())
    ylim = (low - 0.05 * (peak - low), peak + 0.12 * (peak - low))  # room for the phase names
    axes[0].set_ylim(*ylim)
    axes[0].set_ylabel("image error (true features) [px]")
    for ax, (_, log), curves in zip(axes, runs, all_curves, strict=True):
        _image_error_inset(ax, log, curves, tol, approach, ylim)
    handles, _ = axes[0].get_legend_handles_labels()
    handles += [
        Line2D([], [], color=_LIMIT_RED, lw=1.0, ls="--", label=f"tolerance {tol:g} px"),
        Line2D([], [], color="k", lw=1.0, alpha=0.6, label="convergence time"),
        *_phase_handles(runs),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(4, len(handles)), fontsize=8)
    k_max = max(log.true_features_px.shape[1] // 2 for _, log in runs)
    what = "Image error" + (" per point" if k_max > 1 else "")
    fig.suptitle(_title(runs, what), fontsize=11)
    return fig


def _image_error_inset(
    ax: Axes,
    log: Log,
    curves: list[np.ndarray],
    tol: float,
    approach: str,
    ylim: tuple[float, float],
) -> None:
    """A zoom on the error after the approach phase, when it is small on the main scale."""
    rows = _interaction_window(log, approach)
    if np.count_nonzero(rows) < 2 or rows.all():
        return
    after = np.concatenate([c[rows, 1] for c in curves])
    after = after[np.isfinite(after)]
    if after.size == 0:
        return
    hi = max(float(after.max()), tol)
    lo = min(float(after.min()), 0.0)
    if hi - lo > 0.25 * (ylim[1] - ylim[0]):
        return  # readable on the main scale
    size = (0.5, 0.36)
    xlim = ax.get_xlim()
    x0, y0 = _free_corner(xlim, ylim, curves, size)
    inset = ax.inset_axes((x0, y0, *size))
    _draw_image_error(inset, log, tol)
    t_after = log.t_s[rows]
    inset.set_xlim(float(t_after[0]), float(t_after[-1]))
    pad = 0.12 * (hi - lo)
    inset.set_ylim(lo - pad, hi + pad)
    inset.tick_params(labelsize=7)
    inset.grid(True, alpha=0.3)
    inset.set_title("zoom: after the approach [px]", fontsize=7, pad=2)
    for axis in (inset.xaxis, inset.yaxis):
        axis.set_major_locator(MaxNLocator(nbins=4))


# -- Cartesian position (Fig. 5A) ----------------------------------------------------------------

_AXIS_NAMES = ("x", "y", "z")


def _planar_axes(points: np.ndarray) -> tuple[int, int, int] | None:
    """(a, b, c): plot a and b, c is (nearly) constant; None when the motion is spatial."""
    span = np.ptp(points, axis=0)
    c = int(np.argmin(span))
    if span[c] <= max(_PLANAR_TOL_M, 1e-6 * float(np.max(span))):
        a, b = (i for i in range(3) if i != c)
        return a, b, c
    return None


def _position_figure(runs: list[tuple[str, Log]], scenario: Scenario) -> Figure:
    points = np.vstack(
        [np.vstack([log.position_world, log.desired_position_world]) for _, log in runs]
    )
    points = points[np.all(np.isfinite(points), axis=1)]
    planar = _planar_axes(points) if points.size else (0, 1, 2)
    planes = list(getattr(scenario.environment, "planes", ()))
    if planar is not None:
        fig = _figure()
        ax = fig.add_subplot()
        approach = scenario.config.metrics.approach_phase
        _position_2d(fig, ax, runs, points, planar, planes, approach)
    else:
        fig = _figure(FIGSIZE_IN[0], FIGSIZE_IN[1] + 0.5)
        ax = fig.add_subplot(projection="3d")
        _position_3d(ax, runs, points, planes)
    fig.suptitle(_title(runs, "End-effector position"), fontsize=11)
    return fig


def _run_style(i: int, nruns: int) -> str:
    return "C0" if nruns == 1 else _run_colour(i)


def _position_handles(runs: list[tuple[str, Log]], has_plane: bool) -> list[Any]:
    n = len(runs)
    handles: list[Any] = []
    if n == 1:
        handles.append(Line2D([], [], color="C0", lw=1.8, label="end effector"))
    else:
        handles += [
            Line2D([], [], color=_run_colour(i), lw=1.8, label=label)
            for i, (label, _) in enumerate(runs)
        ]
    handles += [
        Line2D([], [], color="k", ls="--", lw=1.4, label="desired path"),
        Line2D([], [], ls="", marker="o", mfc="white", mec="0.3", mew=1.5, ms=7, label="start"),
        Line2D([], [], ls="", marker="s", color="0.3", ms=5, label="end"),
        Line2D([], [], ls="", marker="x", color="k", ms=8, mew=1.8, label="final desired"),
    ]
    if has_plane:
        handles.append(
            Patch(facecolor="0.88", edgecolor="0.5", hatch="//", label="contact plane (solid side)")
        )
    return handles


def _draw_planes_2d(
    ax: Axes,
    planes: list[Any],
    planar: tuple[int, int, int],
    c_value: float,
    xlim: tuple[float, float],
    ylim: tuple[float, float],
) -> bool:
    """Draw each contact plane's trace in the drawing plane, solid side hatched."""
    a, b, c = planar
    has_plane = False
    span = max(xlim[1] - xlim[0], ylim[1] - ylim[0])
    centre = np.array([(xlim[0] + xlim[1]) / 2, (ylim[0] + ylim[1]) / 2])
    square = centre + 5.0 * span * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)
    for plane in planes:
        normal = np.asarray(plane.normal_world, dtype=float)
        normal = normal / np.linalg.norm(normal)
        point = np.asarray(plane.point_world, dtype=float)
        n2 = normal[[a, b]]
        if np.linalg.norm(n2) < 1e-9:
            continue  # parallel to the drawing plane: not a line in it
        # the plane's trace in the drawing plane: n2 . x = n . p - n_c c_value
        offset = float(n2 @ point[[a, b]] + normal[c] * (point[c] - c_value))
        inside = _clip_halfspace(square, n2, offset)  # n2 . x <= offset: the solid side
        if inside.shape[0] < 3:
            continue
        ax.add_patch(
            Polygon(
                inside,
                closed=True,
                facecolor="0.88",
                edgecolor="0.6",
                hatch="//",
                lw=0.0,
                zorder=1,
            )
        )
        foot = offset * n2 / float(n2 @ n2)
        tangent = np.array([-n2[1], n2[0]])
        ax.axline(tuple(foot), tuple(foot + tangent), color="0.3", lw=1.5, zorder=1.5)
        has_plane = True
    return has_plane


def _interaction_window(log: Log, approach: str) -> np.ndarray:
    """Rows after the approach phase (all rows if there is no approach phase)."""
    approach_rows = log.phase == approach
    if not approach_rows.any():
        return np.ones(log.t_s.shape, dtype=bool)
    return log.t_s > log.t_s[approach_rows].max()


def _position_2d(
    fig: Figure,
    ax: Axes,
    runs: list[tuple[str, Log]],
    points: np.ndarray,
    planar: tuple[int, int, int],
    planes: list[Any],
    approach: str,
) -> None:
    a, b, c = planar
    c_value = float(np.median(points[:, c]))
    lo, hi = points[:, [a, b]].min(axis=0), points[:, [a, b]].max(axis=0)
    span = float(max(np.max(hi - lo), 1e-3))
    margin = 0.08 * span
    data_x, data_y = (lo[0] - margin, hi[0] + margin), (lo[1] - margin, hi[1] + margin)
    xlim, ylim = _expand_to_aspect(data_x, data_y, 1.3)  # provisional, for the layout pass
    curves = _draw_paths_2d(ax, runs, a, b)
    has_plane = _draw_planes_2d(ax, planes, planar, c_value, xlim, ylim)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_xlabel(f"{_AXIS_NAMES[a]} [m]")
    ax.set_ylabel(f"{_AXIS_NAMES[b]} [m]")
    ax.grid(True, alpha=0.3)
    ax.set_title(
        f"{_AXIS_NAMES[a]}-{_AXIS_NAMES[b]} plane ({_AXIS_NAMES[c]} = {c_value:.3g} m)",
        fontsize=10,
    )
    ax.legend(
        handles=_position_handles(runs, has_plane),
        loc="center left",
        bbox_to_anchor=(1.02, 0.5),
        fontsize=8,
    )
    # equal metric scales: fit the view to the laid-out axes box, then fix the aspect
    xlim, ylim = _expand_to_aspect(data_x, data_y, _box_aspect(fig, ax))
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal", adjustable="box")
    # zoom on the interaction phase, where the positioning accuracy shows
    zoom_pts = []
    for _, log in runs:
        rows = _interaction_window(log, approach)
        zoom_pts += [
            log.position_world[rows][:, [a, b]],
            log.desired_position_world[rows][:, [a, b]],
        ]
    zpts = np.vstack(zoom_pts)
    zpts = zpts[np.all(np.isfinite(zpts), axis=1)]
    if zpts.shape[0] < 2:
        return
    z_lo, z_hi = zpts.min(axis=0), zpts.max(axis=0)
    z_span = float(np.max(z_hi - z_lo))
    if z_span <= 0 or z_span > 0.3 * span:
        return
    pad = np.maximum(0.15 * z_span, 0.2 * z_span - 0.5 * (z_hi - z_lo))
    zx = (z_lo[0] - pad[0], z_hi[0] + pad[0])
    zy = (z_lo[1] - pad[1], z_hi[1] + pad[1])
    size = 0.4
    x0, y0 = _free_corner(xlim, ylim, curves, size)
    inset = ax.inset_axes((x0, y0, size, size))
    _draw_paths_2d(inset, runs, a, b, markers=False)
    _draw_planes_2d(inset, planes, planar, c_value, zx, zy)
    inset.set_xlim(*zx)
    inset.set_ylim(*zy)
    inset.tick_params(labelsize=7)
    inset.grid(True, alpha=0.3)
    for axis in (inset.xaxis, inset.yaxis):
        axis.set_major_locator(MaxNLocator(nbins=3))
        axis.set_major_formatter(ScalarFormatter(useOffset=False))
    inset.text(
        0.03,
        0.97,
        "zoom: after the approach\n(axes not to scale)",
        transform=inset.transAxes,
        ha="left",
        va="top",
        fontsize=7,
        bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.85, "pad": 1.5},
        zorder=10,
    )
    ax.indicate_inset_zoom(inset, edgecolor="0.4")


def _draw_paths_2d(
    ax: Axes, runs: list[tuple[str, Log]], a: int, b: int, *, markers: bool = True
) -> list[np.ndarray]:
    desired = runs[0][1].desired_position_world
    ax.plot(desired[:, a], desired[:, b], "k--", lw=1.4, zorder=4)
    curves = [desired[:, [a, b]]]
    for i, (_, log) in enumerate(runs):
        p = log.position_world
        col = _run_style(i, len(runs))
        ax.plot(p[:, a], p[:, b], color=col, lw=1.8, zorder=3)
        curves.append(p[:, [a, b]])
        if markers:
            ax.plot(p[0, a], p[0, b], "o", mfc="white", mec=col, mew=1.5, ms=7, zorder=5)
            ax.plot(p[-1, a], p[-1, b], "s", color=col, ms=5, zorder=5)
    if markers:
        ax.plot(desired[-1, a], desired[-1, b], "x", color="k", ms=8, mew=1.8, zorder=6)
    return curves


def _clip_halfspace(poly: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Sutherland-Hodgman: the part of a convex polygon with ``normal . x <= offset``."""
    out = []
    m = poly.shape[0]
    for i in range(m):
        p, q = poly[i], poly[(i + 1) % m]
        dp, dq = float(normal @ p - offset), float(normal @ q - offset)
        if dp <= 0:
            out.append(p)
        if dp * dq < 0:
            out.append(p + (q - p) * dp / (dp - dq))
    return np.asarray(out, dtype=float).reshape(-1, poly.shape[1])


def _plane_box_polygon(point: np.ndarray, normal: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """The polygon where a plane cuts an axis-aligned box (empty if it misses it), (m, 3)."""
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    d = (corners - point) @ normal
    pts = []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.count_nonzero(corners[i] != corners[j]) != 1:
                continue  # not an edge of the box
            if d[i] == 0:
                pts.append(corners[i])
            elif d[i] * d[j] < 0:
                pts.append(corners[i] + (corners[j] - corners[i]) * d[i] / (d[i] - d[j]))
    if len(pts) < 3:
        return np.empty((0, 3))
    pts_arr = np.unique(np.round(np.asarray(pts), 12), axis=0)
    if pts_arr.shape[0] < 3:
        return np.empty((0, 3))
    centre = pts_arr.mean(axis=0)
    e1 = np.cross(normal, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(normal, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    rel = pts_arr - centre
    order = np.argsort(np.arctan2(rel @ e2, rel @ e1))
    return pts_arr[order]


def _position_3d(ax: Any, runs: list[tuple[str, Log]], points: np.ndarray, planes: list[Any]):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    lo, hi = points.min(axis=0), points.max(axis=0)
    span = float(max(np.max(hi - lo), 1e-3))
    centre = (lo + hi) / 2
    half = 0.55 * span
    box_lo, box_hi = centre - half, centre + half  # a cube: equal scales on the three axes
    desired = runs[0][1].desired_position_world
    ax.plot(desired[:, 0], desired[:, 1], desired[:, 2], "k--", lw=1.4, zorder=3)
    ax.plot(*desired[-1], "x", color="k", ms=8, mew=1.8)
    for i, (_, log) in enumerate(runs):
        p = log.position_world
        col = _run_style(i, len(runs))
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=col, lw=1.8)
        ax.plot(*p[0], "o", mfc="white", mec=col, mew=1.5, ms=7)
        ax.plot(*p[-1], "s", color=col, ms=6)
    has_plane = False
    for plane in planes:
        normal = np.asarray(plane.normal_world, dtype=float)
        normal = normal / np.linalg.norm(normal)
        poly = _plane_box_polygon(
            np.asarray(plane.point_world, dtype=float), normal, box_lo, box_hi
        )
        if poly.shape[0] < 3:
            continue
        ax.add_collection3d(
            Poly3DCollection([poly], facecolor="0.6", edgecolor="0.3", alpha=0.3, lw=1.0)
        )
        has_plane = True
    ax.set_xlim(box_lo[0], box_hi[0])
    ax.set_ylim(box_lo[1], box_hi[1])
    ax.set_zlim(box_lo[2], box_hi[2])
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.tick_params(labelsize=8)
    handles = _position_handles(runs, has_plane)
    if has_plane:
        handles[-1] = Patch(facecolor="0.6", edgecolor="0.3", alpha=0.5, label="contact plane")
    ax.figure.legend(handles=handles, loc="outside right center", fontsize=8)


# -- force (Fig. 6) ------------------------------------------------------------------------------


def _force_tolerance(scenario: Scenario, names: Sequence[str]) -> tuple[float, bool]:
    """delta_f and whether the scenario gave it (else the default)."""
    for name in names:
        params = scenario.controller_params(name)
        value = params.get("force_tolerance_N") if params else None
        if value is not None:
            try:
                value = float(value)
            except (TypeError, ValueError):
                continue
            if math.isfinite(value):
                return value, True
    return DEFAULT_FORCE_TOLERANCE_N, False


def _force_active(log: Log, scenario: Scenario) -> np.ndarray:
    t = log.t_s
    active = np.zeros(t.shape, dtype=bool)
    for start, end, _ in scenario.force_command.segments:
        active |= (t >= start) & (t < end)
    return active | (np.abs(log.force_command_N) > 0)


def _force_figure(runs: list[tuple[str, Log]], scenario: Scenario) -> Figure:
    fig = _figure()
    ax = fig.add_subplot()
    n = len(runs)
    tolerances = [_force_tolerance(scenario, (log.controller, label)) for label, log in runs]
    same_tol = len({tol for tol, _ in tolerances}) == 1
    ref_log = runs[0][1]
    handles: list[Any] = []
    for i, ((label, log), (tol, given)) in enumerate(zip(runs, tolerances, strict=True)):
        t = log.t_s
        fd = log.force_command_N
        active = _force_active(log, scenario)
        source = "from the scenario" if given else "default: not in the scenario"
        if i == 0 or not same_tol:
            band_colour = "C2" if (same_tol or n == 1) else _run_colour(i)
            ax.fill_between(
                t, fd, fd + tol, where=active, color=band_colour, alpha=0.2, lw=0, zorder=1
            )
            ax.plot(t, np.where(active, fd + tol, np.nan), color=band_colour, lw=0.8, ls="-")
            who = "" if same_tol else f" {label}"
            handles.append(
                Patch(
                    facecolor=band_colour,
                    alpha=0.35,
                    label=rf"$F_d$ to $F_d + \delta_f${who} "
                    rf"(Eq. 28; $\delta_f$ = {tol:g} N, {source})",
                )
            )
        col = "C0" if n == 1 else _run_colour(i)
        fn = log.normal_force_N
        ax.plot(t, fn, color=col, lw=1.6, zorder=3, label=r"$F_n$ (contact)" if n == 1 else label)
        measured = log.force_measured_N @ log.force_direction_world
        if n == 1 and np.max(np.abs(measured - fn), initial=0.0) > 1e-9:
            ax.plot(t, measured, color="C0", lw=0.7, alpha=0.4, zorder=2, label="sensor")
    ax.plot(ref_log.t_s, ref_log.force_command_N, "k--", lw=1.3, zorder=4, label=r"$F_d$ (command)")
    _mark_phases(ax, ref_log)
    line_handles, _ = ax.get_legend_handles_labels()
    fig.legend(
        handles=line_handles + handles + _phase_handles(runs),
        loc="outside lower center",
        ncols=2 if len(handles) == 1 else 3,
        fontsize=8,
    )
    direction = np.asarray(ref_log.force_direction_world, dtype=float)
    dir_text = ", ".join(f"{x:g}" for x in np.round(direction, 3))
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"normal force along ({dir_text}) [N]")
    ax.grid(True, alpha=0.3)
    top = max(
        float(np.nanmax(np.concatenate([log.normal_force_N for _, log in runs]), initial=0.0)),
        float(np.nanmax(ref_log.force_command_N, initial=0.0)) + max(t for t, _ in tolerances),
        1.0,
    )
    bottom = min(
        float(np.nanmin(np.concatenate([log.normal_force_N for _, log in runs]), initial=0.0)),
        0.0,
    )
    ax.set_ylim(bottom - 0.05 * (top - bottom), top + 0.1 * (top - bottom))
    fig.suptitle(_title(runs, "Contact force"), fontsize=11)
    return fig


# -- torques (Fig. 5B) ---------------------------------------------------------------------------


def _torque_figure(runs: list[tuple[str, Log]], scenario: Scenario) -> Figure:
    ref_log = runs[0][1]
    n = ref_log.tau_Nm.shape[1]
    ncols = 1 if n <= 3 else 2
    nrows = math.ceil(n / ncols)
    height = FIGSIZE_IN[1] if nrows <= 2 else 1.6 * nrows + 0.9
    fig = _figure(FIGSIZE_IN[0], height)
    axes = fig.subplots(nrows, ncols, sharex=True, squeeze=False)
    nruns = len(runs)
    limits = np.asarray(ref_log.torque_limit_Nm, dtype=float)
    any_band = False
    for j in range(nrows * ncols):
        ax = axes[j // ncols, j % ncols]
        if j >= n:
            ax.set_visible(False)
            continue
        lo_data, hi_data = math.inf, -math.inf
        for i, (_, log) in enumerate(runs):
            col = "C0" if nruns == 1 else _run_colour(i)
            cmd_col = "C3" if nruns == 1 else col
            ax.plot(log.t_s, log.tau_Nm[:, j], color=col, lw=1.6, zorder=2)
            ax.plot(log.t_s, log.tau_cmd_Nm[:, j], color=cmd_col, lw=0.9, ls="--", zorder=3)
            both = np.concatenate([log.tau_Nm[:, j], log.tau_cmd_Nm[:, j]])
            both = both[np.isfinite(both)]
            if both.size:
                lo_data = min(lo_data, float(both.min()))
                hi_data = max(hi_data, float(both.max()))
        if not math.isfinite(lo_data):
            lo_data, hi_data = -1.0, 1.0
        lim = float(limits[j]) if j < limits.size else math.inf
        peak = max(abs(lo_data), abs(hi_data))
        if math.isfinite(lim) and peak >= 0.4 * lim:
            # near the limits: show both, the region beyond them in red (the paper's Fig. 5B)
            top = max(1.25 * lim, 1.05 * peak)
            ax.axhspan(lim, top * 2, color=_LIMIT_RED, alpha=0.18, lw=0, zorder=0)
            ax.axhspan(-top * 2, -lim, color=_LIMIT_RED, alpha=0.18, lw=0, zorder=0)
            ax.axhline(lim, color=_LIMIT_RED, lw=0.8)
            ax.axhline(-lim, color=_LIMIT_RED, lw=0.8)
            ax.set_ylim(-top, top)
            any_band = True
        else:
            # far below the limits: zoom on the torques and print the limit instead
            pad = max(0.15 * (hi_data - lo_data), 0.05 * peak, 0.05)
            ax.set_ylim(lo_data - pad, hi_data + 2.2 * pad)
            if math.isfinite(lim):
                ax.text(
                    0.99,
                    0.04,
                    f"limit \u00b1{lim:g} N m: off scale",
                    transform=ax.transAxes,
                    ha="right",
                    va="bottom",
                    fontsize=7,
                    color=_LIMIT_RED,
                )
        _mark_phases(ax, ref_log, names=(j == 0))
        name = _joint_name(scenario, j)
        ax.set_ylabel(f"{name}\n[N m]", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    if n > 1 and n % ncols:
        axes[-2, -1].tick_params(labelbottom=True)
        axes[-2, -1].set_xlabel("time [s]")
    handles: list[Any] = []
    if nruns == 1:
        handles += [
            Line2D([], [], color="C0", lw=1.4, label="applied"),
            Line2D([], [], color="C3", lw=1.0, ls="--", label="commanded"),
        ]
    else:
        handles += [
            Line2D([], [], color=_run_colour(i), lw=1.4, label=label)
            for i, (label, _) in enumerate(runs)
        ]
        handles += [
            Line2D([], [], color="0.3", lw=1.4, label="applied"),
            Line2D([], [], color="0.3", lw=1.0, ls="--", label="commanded"),
        ]
    if any_band:
        handles.append(Patch(facecolor=_LIMIT_RED, alpha=0.3, label="beyond torque limit"))
    handles += _phase_handles(runs)
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 4), fontsize=8)
    fig.suptitle(_title(runs, "Joint torques"), fontsize=11)
    return fig


def _joint_name(scenario: Scenario, j: int) -> str:
    try:
        names = scenario.robot.joint_names
        name = str(names[j])
    except (AttributeError, IndexError, TypeError):
        return f"joint {j + 1}"
    return name if len(name) <= 22 else f"joint {j + 1}"
