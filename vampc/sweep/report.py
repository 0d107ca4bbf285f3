"""The report of a sweep: ``summary.md``, the figures, and the worst runs as scenario files.

``summary.md`` gives the runs per controller and status, the pass rate of each rule per
controller, the percentiles (p5, p50, p95, max) of each numeric metric per controller, and the
worst runs of each rule and the failed runs, each with the command that reproduces it alone
(``vampc run OUT/worst/KEY.yaml -c CONTROLLER``; the file is the run's effective scenario as
run, :meth:`~vampc.scenario.load.Scenario.to_yaml`). Figures (:mod:`vampc.sweep.figures`):
metrics against each numeric varied parameter per controller, and a pass-rate heat map per rule
for a sweep with exactly two grid axes. Every file is written atomically.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vampc._io import atomic_write_text
from vampc.analysis.metrics import METRIC_DESCRIPTIONS
from vampc.sweep.figures import is_number, metric_figure, pass_rate_heatmap
from vampc.sweep.metrics import is_metric_column
from vampc.sweep.spec import Rule, Run, SweepPlan

__all__ = ["CASE_METRICS", "DEFAULT_FIGURE_METRICS", "percentiles", "write_report"]

#: Metrics drawn against the varied parameters besides those of the rules.
DEFAULT_FIGURE_METRICS = (
    "convergence_time_s",
    "force_overshoot_N",
    "force_rms_error_N",
    "peak_force_above_command_N",
    "settled_force_error_N",
    "max_commanded_torque_Nm",
    "torque_limit_violation_Nm",
    "image_rms_error_px",
)
#: Metrics of the per-case table (besides those of the rules) unless the sweep file lists its
#: ``columns``: the columns of issue 8's robustness table.
CASE_METRICS = (
    "convergence_time_s",
    "peak_force_above_command_N",
    "settled_force_error_N",
    "release_time_s",
    "max_commanded_torque_Nm",
    "torque_limit_violation_Nm",
    "image_bound_violation_px",
)
_PERCENTILES = (5.0, 50.0, 95.0)


def percentiles(values: Sequence[float]) -> tuple[float, float, float, float]:
    """p5, p50, p95 and max of ``values`` (linear interpolation; NaN for none)."""
    if not values:
        return (math.nan, math.nan, math.nan, math.nan)
    arr = np.asarray(values, dtype=float)
    p5, p50, p95 = (float(np.percentile(arr, q)) for q in _PERCENTILES)
    return p5, p50, p95, float(arr.max())


def _fmt(value: Any) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else "n/a"
    return str(value)


def _params_text(run: Run) -> str:
    parts = [f"{k}={_fmt(v)}" for k, v in run.params.items()]
    if run.case is not None:
        parts.insert(0, f"case={run.case}")
    return ", ".join([*parts, f"seed={run.seed}"])


def _write_worst(out: Path, plan: SweepPlan, run: Run) -> str:
    """Write the run's scenario to ``OUT/worst/KEY.yaml``; returns the command that reruns it."""
    from vampc.scenario.load import scenario_from_mapping

    folder = out / "worst"
    folder.mkdir(exist_ok=True)
    scenario = scenario_from_mapping(run.mapping, plan.scenario_path)
    file = folder / f"{run.key}.yaml"
    atomic_write_text(file, scenario.to_yaml(controller=run.controller))
    return f"vampc run {file} -c {run.controller}"


def _metric_columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    names: list[str] = []
    for row in rows:
        names += [c for c in row if c not in names and is_metric_column(c)]
    return [c for c in names if any(is_number(r.get(c)) for r in rows)]


def write_report(out: Path, plan: SweepPlan, rows: dict[str, dict[str, Any]]) -> Path:
    """Write ``OUT/summary.md``, the figures and ``OUT/worst/*.yaml``.

    Args:
        out: The sweep's folder.
        plan: The sweep.
        rows: Its rows by key (runs without a row are counted as missing).

    Returns:
        The summary file.
    """
    runs = {r.key: r for r in plan.runs}
    table = [rows[r.key] for r in plan.runs if r.key in rows]
    controllers = list(plan.spec.controllers)
    lines = [f"# Sweep `{plan.name}`", ""]
    if plan.description:
        lines += [plan.description, ""]
    lines += [
        f"Sweep file `{plan.file}`, base scenario `{plan.scenario_path}`; {len(plan.runs)} runs, "
        f"{len(table)} with a row (`results.parquet`). Regenerate with "
        f"`vampc sweep {plan.file} --out {out}` (runs already done are skipped).",
        "",
        "## Runs",
        "",
        "| controller | runs | completed | failed | lost | missing |",
        "|---|---|---|---|---|---|",
    ]
    for c in controllers:
        of_c = [r for r in plan.runs if r.controller == c]
        statuses = [rows[r.key].get("status") for r in of_c if r.key in rows]
        lines.append(
            f"| {c} | {len(of_c)} | {statuses.count('completed')} | {statuses.count('failed')} "
            f"| {statuses.count('lost')} | {len(of_c) - len(statuses)} |"
        )
    lines.append("")
    lines += _rules_section(plan, table, controllers)
    lines += _cases_section(plan, table)
    lines += [
        "## Metrics (completed runs)",
        "",
        "| metric | controller | n | p5 | p50 | p95 | max |",
        "|---|---|---|---|---|---|---|",
    ]
    completed = [r for r in table if r.get("status") == "completed"]
    for metric in _metric_columns(completed):
        for c in controllers:
            values = [
                float(r[metric]) for r in completed if r["controller"] == c and is_number(r[metric])
            ]
            if values:
                cells = " | ".join(_fmt(v) for v in percentiles(values))
                lines.append(f"| `{metric}` | {c} | {len(values)} | {cells} |")
    lines.append("")
    lines += _worst_sections(out, plan, runs, table)
    lines += _figures_section(out, plan, table, controllers)
    summary = out / "summary.md"
    atomic_write_text(summary, "\n".join(lines).rstrip() + "\n")
    if plan.spec.publish is not None:
        write_published_table((plan.file.parent / plan.spec.publish).resolve(), plan, table)
    return summary


def write_published_table(page: Path, plan: SweepPlan, table: list[dict[str, Any]]) -> Path:
    """Write the sweep's rules and cases tables to ``page`` (the sweep file's ``publish``).

    The page holds what does not depend on the output folder (no figures, no worst-run files),
    so that a page under ``docs/`` (e.g. docs/robustness.md) is regenerated by ``vampc sweep``.

    Args:
        page: The page to write (``publish`` resolved against the sweep file's folder).
        plan: The sweep.
        table: Its rows.

    Returns:
        ``page``.
    """
    try:
        command_file = Path(os.path.relpath(plan.file, Path.cwd()))
    except ValueError:  # another drive (Windows)
        command_file = plan.file
    controllers = list(plan.spec.controllers)
    lines = [f"# {plan.description or plan.name}", ""]
    lines += [
        f"Generated by `vampc sweep {command_file}` from `{plan.file.name}` "
        f"({len(plan.runs)} runs, {len(table)} with a row); do not edit by hand.",
        "",
    ]
    lines += _rules_section(plan, table, controllers)
    lines += _cases_section(plan, table)
    page.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(page, "\n".join(lines).rstrip() + "\n")
    return page


def _rules_section(
    plan: SweepPlan, table: list[dict[str, Any]], controllers: list[str]
) -> list[str]:
    """The pass rate of each rule per controller."""
    if not plan.rules:
        return []
    lines = [
        "## Rules",
        "",
        "A run passes a rule when it completed and its metric is a number that satisfies it.",
        "",
        "| rule | controller | passed | runs | pass rate |",
        "|---|---|---|---|---|",
    ]
    for rule in plan.rules:
        own = any(rule.metric in rules for rules in plan.case_rules.values())
        text = f"`{rule.text}`" + (" (cases' own below)" if own else "")
        for c in controllers:
            rows_c = [r for r in table if r["controller"] == c]
            passed = sum(_passes(plan, rule, r) for r in rows_c)
            rate = f"{passed / len(rows_c):.1%}" if rows_c else "n/a"
            lines.append(f"| {text} | {c} | {passed} | {len(rows_c)} | {rate} |")
    lines.append("")
    if plan.case_rules:
        lines += [
            "Cases with their own thresholds (they replace the rule above for their runs):",
            "",
        ]
        for case, rules in plan.case_rules.items():
            lines.append(f"- {case}: " + ", ".join(f"`{r.text}`" for r in rules.values()))
        lines.append("")
    return lines


def _cell(rows: list[dict[str, Any]], metric: str) -> str:
    """``median (max)`` of a metric over rows (``never``-style null counts shown as n/a)."""
    values = [float(r[metric]) for r in rows if is_number(r.get(metric))]
    missing = len(rows) - len(values)
    if not values:
        return "n/a"
    text = _fmt(float(np.median(values)))
    if len(rows) > 1:
        text += f" ({_fmt(max(values))})"
    return text + (f", {missing} n/a" if missing else "")


def _cases_section(plan: SweepPlan, table: list[dict[str, Any]]) -> list[str]:
    """One row per case and controller: runs, runs passing every rule (the case's own
    thresholds where it sets them), and the median (max) of the sweep's ``columns`` (default:
    the rule metrics and :data:`CASE_METRICS`) over its runs (seeds, samples, grid)."""
    if not plan.spec.cases:
        return []
    metrics = plan.spec.columns or list(
        dict.fromkeys([*(r.metric for r in plan.rules), *CASE_METRICS])
    )
    lines = [
        "## Cases",
        "",
        "Median (max) over each case's runs; n/a: the metric has no value (e.g. the approach "
        "never converged) or the run did not complete.",
        "",
        "| case | controller | runs | pass all rules | " + " | ".join(metrics) + " |",
        "|---|---|---|---|" + "---|" * len(metrics),
    ]
    for case in plan.spec.cases:
        for c in plan.spec.controllers:
            rows = [r for r in table if r.get("case") == case.name and r["controller"] == c]
            if not rows:
                continue
            passed = sum(all(_passes(plan, rule, r) for rule in plan.rules) for r in rows)
            cells = " | ".join(
                _cell([r for r in rows if r.get("status") == "completed"], m) for m in metrics
            )
            lines.append(f"| {case.name} | {c} | {len(rows)} | {passed} | {cells} |")
    described = [m for m in metrics if m in METRIC_DESCRIPTIONS]
    if described:
        lines += ["", "Columns:", ""]
        lines += [f"- `{m}`: {METRIC_DESCRIPTIONS[m]}" for m in described]
    return [*lines, ""]


def _passes(plan: SweepPlan, rule: Rule, row: dict[str, Any]) -> bool:
    """Whether a row passes ``rule`` (its case's own threshold on that metric, if any)."""
    own = plan.rule_for(rule, row.get("case"))
    return row.get("status") == "completed" and own.passes(row.get(rule.metric))


def _badness(plan: SweepPlan, rule: Rule, row: dict[str, Any]) -> float:
    """How far a row is on the failing side of ``rule`` (its case's own threshold, if any)."""
    return plan.rule_for(rule, row.get("case")).badness(row.get(rule.metric))


def _worst_sections(
    out: Path, plan: SweepPlan, runs: dict[str, Run], table: list[dict[str, Any]]
) -> list[str]:
    lines: list[str] = []
    n = plan.spec.worst_runs
    for rule in plan.rules:
        failing = [r for r in table if not _passes(plan, rule, r)]
        lines += [f"## Worst runs of `{rule.text}`", ""]
        if not failing:
            lines += ["Every run passes.", ""]
            continue
        failing.sort(key=functools.partial(_badness, plan, rule), reverse=True)
        lines.append(f"{len(failing)} runs fail; the worst {min(n, len(failing))}:")
        lines.append("")
        for row in failing[:n]:
            run = runs[row["key"]]
            value = _fmt(row.get(rule.metric)) if row.get("status") == "completed" else "-"
            lines.append(
                f"- `{run.key}` {run.controller} ({_params_text(run)}): {rule.metric} = {value}, "
                f"status {row.get('status')}; reproduce: `{_write_worst(out, plan, run)}`"
            )
        lines.append("")
    failed = [r for r in table if r.get("status") != "completed"]
    if failed:
        lines += [f"## Failed runs ({len(failed)})", ""]
        for row in failed[:n]:
            run = runs[row["key"]]
            lines.append(
                f"- `{run.key}` {run.controller} ({_params_text(run)}): {row.get('status')}, "
                f"{row.get('reason')}; reproduce: `{_write_worst(out, plan, run)}`"
            )
        lines.append("")
    return lines


def _figures_section(
    out: Path, plan: SweepPlan, table: list[dict[str, Any]], controllers: list[str]
) -> list[str]:
    metrics = list(dict.fromkeys([*(r.metric for r in plan.rules), *DEFAULT_FIGURE_METRICS]))
    files: list[Path] = []
    for key in plan.axes:
        values = {row.get(key) for row in table if is_number(row.get(key))}
        if len(values) > 1:
            figure = metric_figure(table, key, metrics, controllers, out)
            if figure is not None:
                files.append(figure)
    grid = [k for k in plan.grid_keys if len({str(r.get(k)) for r in table}) > 1]
    if len(grid) == 2:
        for rule in plan.rules:
            passes = functools.partial(_passes, plan, rule)
            figure = pass_rate_heatmap(table, rule, grid[0], grid[1], controllers, out, passes)
            if figure is not None:
                files.append(figure)
    if not files:
        return []
    return ["## Figures", "", *(f"![{f.stem}]({f.name})" for f in files), ""]
