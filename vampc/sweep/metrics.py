"""The metric columns of a sweep's results: a run's metrics flattened to one value per column.

Nested metrics become dotted columns: ``mpc_solve_ms`` -> ``mpc_solve_ms.median``,
``mpc_solve_ms.p95``, ``mpc_solve_ms.max``, ``mpc_solve_ms.count``; ``controlled_stop`` ->
``controlled_stop.time_s``, ``controlled_stop.reason``; ``fault_events`` ->
``fault_events.<kind>`` (and ``fault_events.total``); ``model_mismatch`` -> one text column,
``section.key=value`` pairs joined by ``"; "`` (``"none"`` without a mismatch).
"""

from __future__ import annotations

from typing import Any

from vampc.analysis.metrics import METRIC_DESCRIPTIONS

__all__ = ["TIMING_COLUMNS", "flatten_metrics", "is_metric_column", "mismatch_text"]

#: Columns that depend on the machine's speed, not on the run (left out when two sweeps' tables
#: are compared, and from the figures' defaults).
TIMING_COLUMNS = frozenset(
    {
        "realtime_factor",
        "wall_time_s",
        "mpc_solve_ms.median",
        "mpc_solve_ms.p95",
        "mpc_solve_ms.max",
    }
)
#: Metrics of ``compute_metrics`` without a line in METRIC_DESCRIPTIONS.
_EXTRA = ("slack_events", "convergence_tolerance_px", "wall_time_s")
_NESTED = {
    "mpc_solve_ms": ("median", "p95", "max", "count"),
    "controlled_stop": ("time_s", "reason"),
}
# Not metrics: they repeat the run's own columns.
_DROP = ("scenario", "controller")
# Text columns that label a run (no rule can compare them with a number).
_LABELS = ("model_mismatch",)


def flatten_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """``metrics`` (:func:`~vampc.analysis.metrics.compute_metrics`) with one value per column.

    Args:
        metrics: The metrics of one run.

    Returns:
        Column -> value (numbers, strings or None); a nested metric that is None gives its
        columns as None.
    """
    out: dict[str, Any] = {}
    for name, value in metrics.items():
        if name in _DROP:
            continue
        if name in _NESTED:
            for part in _NESTED[name]:
                out[f"{name}.{part}"] = None if value is None else value.get(part)
        elif name == "fault_events":
            events = dict(value or {})
            for kind, count in sorted(events.items()):
                out[f"fault_events.{kind}"] = int(count)
            out["fault_events.total"] = int(sum(events.values()))
        elif name == "model_mismatch":
            out[name] = mismatch_text(value)
        else:
            out[name] = value
    return out


def mismatch_text(mismatch: dict[str, dict[str, Any]] | None) -> str:
    """The ``model_mismatch`` metric as one text value.

    Args:
        mismatch: ``{section: {key: value}}``
            (:meth:`~vampc.scenario.schema.ControllerModelConfig.summary`).

    Returns:
        ``"camera.focal_length_scale=1.05; robot.link_mass_scale=0.9"`` (sorted), or ``"none"``.
    """
    parts = [
        f"{section}.{key}={value}"
        for section, keys in sorted((mismatch or {}).items())
        for key, value in sorted(keys.items())
    ]
    return "; ".join(parts) or "none"


def is_metric_column(name: str) -> bool:
    """Whether ``name`` is a metric column of the results (a rule may use it)."""
    if name in _LABELS:
        return False
    head, _, part = name.partition(".")
    if head in _NESTED:
        return part in _NESTED[head]
    if head == "fault_events":
        return bool(part)
    return not part and (name in METRIC_DESCRIPTIONS or name in _EXTRA) and name not in _NESTED
