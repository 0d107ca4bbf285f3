"""The sweep file: its schema, its expansion into runs, and each run's effective scenario and key.

A sweep file (YAML, docs/sweeps.md) names a base scenario, the controllers, the seeds, the varied
scenario keys (``vary``: a grid, a range or a distribution each), optional named ``cases`` (sets
of overrides, one row of a table each, with their own rule thresholds if need be), pass/fail
``rules`` on the metrics (on a metric or its magnitude) and the ``columns`` of the cases table.
It is validated like a scenario: unknown keys and wrong types are refused with one line naming
the file and the key (:class:`~vampc.errors.ConfigError`).

Expansion: the grid axes (lists and ranges) and the cases are crossed; the distributions are
drawn jointly (they share one ``samples`` count: sample i takes the i-th draw of each, from a
generator seeded by ``sample_seed`` and the key); the result is crossed with the seeds and the
controllers. The issue's example (a 1 x 2 grid, 3 samples, 2 seeds, 2 controllers) gives 24 runs.

Each run's effective scenario is the base scenario's YAML mapping with the case's and the
varied values written in, ``simulation.seed`` and ``controller.name`` set; it is validated by
the scenario loader before any run starts (:func:`validate_plan`). Its key is the SHA-256 of the
canonical JSON of that mapping and the controller (:func:`run_key`), so that a rerun of the
same sweep recognises the runs already done.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import operator
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import Field

from vampc.errors import ConfigError, ControllerError
from vampc.params import FiniteNum, NonNegativeInt, PositiveInt, PositiveNum, params_dataclass

__all__ = [
    "MAX_RUNS",
    "Case",
    "DistributionAxis",
    "GridAxis",
    "RangeAxis",
    "Rule",
    "Run",
    "SweepFile",
    "SweepPlan",
    "code_fingerprint",
    "expand",
    "load_sweep",
    "parse_key",
    "run_key",
    "set_key",
    "validate_plan",
]

#: Most runs a sweep may expand to (a guard against a typo that crosses huge grids).
MAX_RUNS = 1_000_000
#: Most values one range axis may give.
_MAX_RANGE_VALUES = 100_000
_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")
_RULE = re.compile(r"^\s*(abs\s+)?(<=|>=|==|<|>)\s*(\S+)\s*$")
_COMPARE: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le,
    "<": operator.lt,
    ">=": operator.ge,
    ">": operator.gt,
    "==": operator.eq,
}
Distribution = Literal["uniform", "normal", "log_uniform"]


@params_dataclass
class Case:
    """A named set of overrides: one row of a table (``cases:``), crossed with ``vary``.

    Attributes:
        name: The case's name (the ``case`` column of the results).
        set: Dotted scenario key -> value, as in ``vary`` but one value each.
        seeds: The case's own seeds (e.g. several for a noisy case, one for a noise-free one);
            default the sweep's ``seeds``.
        rules: The case's own thresholds: metric -> comparison (as in the sweep's ``rules``),
            replacing the sweep's rule on that metric for the case's runs (e.g. a bound that
            allows 3 sigma of the case's noise); the metric must have a sweep rule.
    """

    name: str
    set: dict[str, Any] = Field(default_factory=dict)
    seeds: list[NonNegativeInt] | None = None
    rules: dict[str, str] = Field(default_factory=dict)


@params_dataclass
class SweepFile:
    """A sweep file as written (docs/sweeps.md).

    Attributes:
        scenario: The base scenario: a path relative to the sweep file, or a shipped scenario's
            name (``two_link_paper``).
        controllers: The controllers to run (each run once per controller).
        seeds: Values of ``simulation.seed`` (integers >= 0), each run once per seed.
        vary: Dotted scenario key (``environment.planes[0].stiffness_N_per_m``) -> a list of
            values (grid), ``{range: [start, stop], step: x}`` (start to stop inclusive) or
            ``{uniform|normal|log_uniform: [a, b], samples: n}`` (normal: mean and standard
            deviation; the distributions share one ``samples``).
        cases: Named sets of overrides, crossed with ``vary`` (default: none).
        rules: Metric -> a comparison with a number (``"<= 0"``), or of the metric's magnitude
            (``"abs <= 0.2"``: a two-sided bound); a run passes a rule when its metric is a
            number that satisfies it.
        columns: The metric columns of the cases table, in order (default: the rules' metrics,
            then :data:`vampc.sweep.report.CASE_METRICS`).
        sample_seed: Seed of the generator that draws the distributions (integer >= 0).
        name: The sweep's name (default: the file's stem).
        description: One line for the report.
        worst_runs: How many of the worst runs per rule the report lists.
        publish: A Markdown page (path relative to the sweep file, e.g.
            ``../docs/robustness.md``) that each run of the sweep rewrites with its rules and
            cases tables (default: none).
    """

    scenario: str
    controllers: list[str]
    seeds: list[NonNegativeInt] = Field(default_factory=lambda: [0])
    vary: dict[str, Any] = Field(default_factory=dict)
    cases: list[Case] = Field(default_factory=list)
    rules: dict[str, str] = Field(default_factory=dict)
    columns: list[str] | None = None
    sample_seed: NonNegativeInt = 0
    name: str | None = None
    description: str = ""
    worst_runs: PositiveInt = 3
    publish: str | None = None


@params_dataclass
class RangeAxis:
    """``{range: [start, stop], step: x}``: start, start + x, ... up to stop (inclusive).

    Attributes:
        range: Start and stop (stop >= start).
        step: The step, > 0.
    """

    range: tuple[FiniteNum, FiniteNum]
    step: PositiveNum

    def values(self) -> list[float]:
        """The values, start to stop inclusive (stop within 1e-9 steps counts)."""
        start, stop = self.range
        count = math.floor((stop - start) / self.step + 1e-9) + 1
        return [float(start + i * self.step) for i in range(count)]


@params_dataclass
class DistributionAxis:
    """``{uniform|normal|log_uniform: [a, b], samples: n}``: n seeded draws.

    Attributes:
        uniform: Bounds [low, high] of a uniform draw.
        normal: Mean and standard deviation (>= 0) of a normal draw.
        log_uniform: Bounds [low, high] (0 < low <= high) of a draw uniform in log.
        samples: Number of draws n.
    """

    samples: PositiveInt
    uniform: tuple[FiniteNum, FiniteNum] | None = None
    normal: tuple[FiniteNum, FiniteNum] | None = None
    log_uniform: tuple[FiniteNum, FiniteNum] | None = None

    @property
    def kind(self) -> Distribution:
        """Which distribution is given (exactly one is checked by :func:`_parse_axis`)."""
        if self.uniform is not None:
            return "uniform"
        if self.normal is not None:
            return "normal"
        return "log_uniform"

    def draw(self, sample_seed: int, key: str) -> list[float]:
        """The n draws, from a generator seeded by ``sample_seed`` and the key's hash (so that
        adding another axis leaves these draws unchanged)."""
        digest = int.from_bytes(hashlib.sha256(key.encode("utf-8")).digest()[:8], "big")
        rng = np.random.default_rng([sample_seed, digest])
        n = self.samples
        if self.uniform is not None:
            out = rng.uniform(self.uniform[0], self.uniform[1], n)
        elif self.normal is not None:
            out = rng.normal(self.normal[0], self.normal[1], n)
        else:
            low, high = self.log_uniform or (1.0, 1.0)
            out = np.exp(rng.uniform(math.log(low), math.log(high), n))
        return [float(x) for x in out]


@dataclasses.dataclass(frozen=True)
class GridAxis:
    """A list of values (a grid axis).

    Attributes:
        values: The values, in the file's order.
    """

    values: tuple[Any, ...]


Axis = GridAxis | RangeAxis | DistributionAxis


@dataclasses.dataclass(frozen=True)
class Rule:
    """A pass/fail rule on one metric: ``metric OP threshold``, or ``|metric| OP threshold``.

    Attributes:
        metric: The metric's column (``torque_limit_violation_Nm``, ``mpc_solve_ms.p95``).
        op: ``<=``, ``<``, ``>=``, ``>`` or ``==``.
        threshold: The number compared with.
        absolute: Compare the metric's magnitude (written ``abs <= 0.2``): a two-sided bound
            on a signed metric such as ``settled_force_error_N``.
    """

    metric: str
    op: str
    threshold: float
    absolute: bool = False

    @property
    def text(self) -> str:
        """``metric <= 0`` (``abs(metric) <= 0.2`` on the magnitude: no ``|``, which would split
        a Markdown table's cell)."""
        name = f"abs({self.metric})" if self.absolute else self.metric
        return f"{name} {self.op} {self.threshold:g}"

    def _number(self, value: Any) -> float:
        """The value compared (its magnitude if ``absolute``), NaN for no number."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            return math.nan
        return abs(float(value)) if self.absolute else float(value)

    def passes(self, value: Any) -> bool:
        """Whether a metric value passes (None, NaN, a non-number and a bool fail)."""
        number = self._number(value)
        if math.isnan(number):
            return False
        return _COMPARE[self.op](number, self.threshold)

    def badness(self, value: Any) -> float:
        """How far a value is on the failing side (larger is worse; +inf for no number)."""
        number = self._number(value)
        if math.isnan(number):
            return math.inf
        if self.op in ("<=", "<"):
            return number - self.threshold
        if self.op in (">=", ">"):
            return self.threshold - number
        return abs(number - self.threshold)


@dataclasses.dataclass(frozen=True)
class Run:
    """One run of a sweep.

    Attributes:
        key: :func:`run_key` of the effective scenario and the controller (16 hex digits).
        controller: The controller's name.
        seed: ``simulation.seed``.
        case: The case's name (None without ``cases``).
        params: Varied key -> value of this run (the ``vary`` keys, in the file's order).
        mapping: The effective scenario (a YAML mapping; paths as in the base scenario).
    """

    key: str
    controller: str
    seed: int
    case: str | None
    params: dict[str, Any]
    mapping: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class SweepPlan:
    """A sweep file, read and expanded.

    Attributes:
        file: The sweep file.
        name: The sweep's name.
        description: Its description.
        scenario_path: The base scenario file (absolute).
        spec: The file as validated.
        axes: Varied key -> its axis.
        rules: The rules, in the file's order.
        runs: Every run, in expansion order (keys unique).
        case_rules: Case name -> its own rules by metric (the cases' ``rules``).
        code: The fingerprint of the code that expanded it (:func:`code_fingerprint`): each
            row records it, and a resumed sweep reuses only the rows of the same code.
    """

    file: Path
    name: str
    description: str
    scenario_path: Path
    spec: SweepFile
    axes: dict[str, Axis]
    rules: tuple[Rule, ...]
    runs: tuple[Run, ...]
    case_rules: dict[str, dict[str, Rule]] = dataclasses.field(default_factory=dict)
    code: str = dataclasses.field(default_factory=lambda: code_fingerprint())

    def rule_for(self, rule: Rule, case: str | None) -> Rule:
        """The rule that judges a run of ``case`` on ``rule``'s metric: the case's own, if it
        sets one, else ``rule``."""
        if case is None:
            return rule
        return self.case_rules.get(case, {}).get(rule.metric, rule)

    @property
    def grid_keys(self) -> list[str]:
        """The varied keys given as a list or a range (the grid axes)."""
        return [k for k, a in self.axes.items() if not isinstance(a, DistributionAxis)]


# -- dotted keys -------------------------------------------------------------------------------


def parse_key(key: str) -> tuple[str | int, ...]:
    """A dotted scenario key as a path: ``environment.planes[0].stiffness_N_per_m`` ->
    ``("environment", "planes", 0, "stiffness_N_per_m")``.

    Raises:
        ValueError: For a key that is not dotted names with optional ``[index]`` suffixes.
    """
    path: list[str | int] = []
    for segment in key.split("."):
        match = _SEGMENT.match(segment)
        if match is None:
            raise ValueError(
                f"'{key}' is not a dotted scenario key (names joined by '.', list items as "
                "[index], e.g. environment.planes[0].stiffness_N_per_m)"
            )
        path.append(match.group(1))
        path.extend(int(i) for i in re.findall(r"\[(\d+)\]", match.group(2)))
    return tuple(path)


def set_key(mapping: dict[str, Any], key: str, value: Any) -> None:
    """Write ``value`` at the dotted ``key`` of a scenario mapping (in place).

    Missing mappings on the way are created (``faults.camera.latency_s`` in a scenario without
    ``faults``); list items must exist.

    Raises:
        ValueError: For a malformed key, a list index past the end, or a step into a value that
            is not a mapping (or not a list, for an index).
    """
    path = parse_key(key)
    current: Any = mapping
    for i, part in enumerate(path):
        last = i == len(path) - 1
        where = key if last else _format_path(path[: i + 1])
        if isinstance(part, int):
            if not isinstance(current, list):
                raise ValueError(f"'{_format_path(path[:i])}' is not a list in the base scenario")
            if part >= len(current):
                raise ValueError(
                    f"'{where}': index {part} is past the end of a list of {len(current)} in the "
                    "base scenario"
                )
        elif not isinstance(current, dict):
            raise ValueError(f"'{_format_path(path[:i])}' is not a mapping in the base scenario")
        if last:
            current[part] = value
            return
        if isinstance(part, str) and current.get(part) is None:
            current[part] = {}
        current = current[part]


def _format_path(path: Sequence[str | int]) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


def code_fingerprint() -> str:
    """A fingerprint of the code that runs the sweep: the first 16 hex digits of the SHA-256 of
    every ``.py`` file of the ``vampc`` package (relative path and bytes, in path order).

    A sweep resumed into a folder reuses a run's row only if the same code made it: a run's key
    says what was run, the fingerprint with what.
    """
    root = Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    for file in sorted(root.rglob("*.py")):
        digest.update(file.relative_to(root).as_posix().encode("utf-8"))
        digest.update(b"\0")
        digest.update(file.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()[:16]


def run_key(mapping: dict[str, Any], controller: str) -> str:
    """The key of a run: the first 16 hex digits of the SHA-256 of the canonical JSON (sorted
    keys, no spaces) of the effective scenario and the controller.

    Args:
        mapping: The effective scenario (JSON-compatible values, finite floats).
        controller: The controller's name.
    """
    text = json.dumps(
        {"controller": controller, "scenario": mapping},
        sort_keys=True,
        separators=(",", ":"),
        allow_nan=False,
    )
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


# -- reading -----------------------------------------------------------------------------------


def _read_yaml(file: Path) -> Any:
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot read the file: {e}", file=file) from e
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(f"YAML does not parse{where}: {problem}", file=file) from e


def _parse_axis(value: Any, key: str, file: Path) -> Axis:
    where = f"vary.{key}"
    if isinstance(value, list):
        if not value:
            raise ConfigError("an empty list of values gives no run", file=file, key=where)
        return GridAxis(tuple(value))
    if isinstance(value, dict):
        try:
            if "range" in value:
                axis = RangeAxis(**value)
                if axis.range[1] < axis.range[0]:
                    raise ConfigError(
                        f"stop {axis.range[1]:g} is below start {axis.range[0]:g}", key="range"
                    )
                if (axis.range[1] - axis.range[0]) / axis.step >= _MAX_RANGE_VALUES:
                    raise ConfigError(
                        f"gives more than {_MAX_RANGE_VALUES} values: raise the step", key="step"
                    )
                return axis
            kinds = [k for k in ("uniform", "normal", "log_uniform") if k in value]
            if len(kinds) != 1:
                raise ConfigError(
                    "give exactly one of uniform, normal or log_uniform (with samples), or "
                    "range (with step)"
                )
            dist = DistributionAxis(**value)
            a, b = getattr(dist, kinds[0])
            if kinds[0] == "normal" and b < 0:
                raise ConfigError(f"the standard deviation must be >= 0, got {b:g}", key="normal")
            if kinds[0] != "normal" and b < a:
                raise ConfigError(f"high {b:g} is below low {a:g}", key=kinds[0])
            if kinds[0] == "log_uniform" and a <= 0:
                raise ConfigError(f"low must be > 0, got {a:g}", key="log_uniform")
            return dist
        except ConfigError as e:
            raise ConfigError(
                e.reason, file=file, key=f"{where}.{e.key}" if e.key else where
            ) from e
    raise ConfigError(
        f"expected a list of values, {{range: [start, stop], step: x}} or "
        f"{{uniform|normal|log_uniform: [a, b], samples: n}}, got {value!r}",
        file=file,
        key=where,
    )


def _check_metric(metric: str, file: Path, key: str) -> None:
    from vampc.sweep.metrics import is_metric_column

    if not is_metric_column(metric):
        raise ConfigError(
            "unknown metric; use a key of metrics.json (docs/sweeps.md lists them), nested ones "
            "as mpc_solve_ms.p95",
            file=file,
            key=key,
        )


def _parse_rule(metric: str, text: str, file: Path, where: str = "rules") -> Rule:
    key = f"{where}.{metric}"
    _check_metric(metric, file, key)
    match = _RULE.match(str(text))
    threshold = math.nan
    if match is not None:
        try:
            threshold = float(match.group(3))
        except ValueError:
            match = None
    if match is None or not math.isfinite(threshold):
        raise ConfigError(
            f"expected a comparison with a finite number ('<= 0', '< 1.2', '>= 0.5', '== 0'), "
            f"or of the magnitude ('abs <= 0.2'), got {text!r}",
            file=file,
            key=key,
        )
    return Rule(metric, match.group(2), threshold, absolute=match.group(1) is not None)


def load_sweep(path: str | Path) -> SweepPlan:
    """Read, validate and expand a sweep file (the effective scenarios are not checked yet:
    :func:`validate_plan`).

    Args:
        path: The sweep file.

    Raises:
        ConfigError: For a missing or unreadable file, bad YAML, unknown keys, wrong types, an
            unknown controller or metric, a malformed vary key, distributions with different
            sample counts, or more than :data:`MAX_RUNS` runs; one line naming the file and the
            key.
    """
    from vampc.controllers.base import controller_names
    from vampc.scenario.load import resolve_scenario

    file = Path(path)
    data = _read_yaml(file)
    if not isinstance(data, dict):
        raise ConfigError(
            f"a sweep file must be a mapping of keys, got {type(data).__name__}", file=file
        )
    try:
        spec = SweepFile(**data)
    except ConfigError as e:
        raise ConfigError(e.reason.replace("parameter", "key"), file=file, key=e.key) from e
    if not spec.controllers:
        raise ConfigError("give at least one controller", file=file, key="controllers")
    if not spec.seeds:
        raise ConfigError("give at least one seed", file=file, key="seeds")
    names = controller_names()
    for i, name in enumerate(spec.controllers):
        if name not in names:
            raise ConfigError(
                f"unknown controller '{name}'; choose from: {', '.join(names)}",
                file=file,
                key=f"controllers.{i}",
            )
    scenario_ref = Path(spec.scenario)
    candidate = scenario_ref if scenario_ref.is_absolute() else file.parent / scenario_ref
    try:
        scenario_path = resolve_scenario(candidate if candidate.is_file() else spec.scenario)
    except ConfigError as e:
        raise ConfigError(
            f"{e.reason} (paths are relative to the sweep file)", file=file, key="scenario"
        ) from e
    axes: dict[str, Axis] = {}
    for key, value in spec.vary.items():
        try:
            parse_key(key)
        except ValueError as e:
            raise ConfigError(str(e), file=file, key=f"vary.{key}") from e
        axes[key] = _parse_axis(value, key, file)
    counts = {k: a.samples for k, a in axes.items() if isinstance(a, DistributionAxis)}
    if len(set(counts.values())) > 1:
        first = next(iter(counts))
        other = next(k for k, n in counts.items() if n != counts[first])
        raise ConfigError(
            f"samples {counts[other]} differs from {counts[first]} of '{first}': the "
            "distributions are drawn jointly and share one sample count",
            file=file,
            key=f"vary.{other}.samples",
        )
    for i, case in enumerate(spec.cases):
        for key in case.set:
            try:
                parse_key(key)
            except ValueError as e:
                raise ConfigError(str(e), file=file, key=f"cases.{i}.set.{key}") from e
        if case.seeds is not None and not case.seeds:
            raise ConfigError("give at least one seed", file=file, key=f"cases.{i}.seeds")
    if len({c.name for c in spec.cases}) != len(spec.cases):
        raise ConfigError("case names must be unique", file=file, key="cases")
    rules = tuple(_parse_rule(m, t, file) for m, t in spec.rules.items())
    case_rules: dict[str, dict[str, Rule]] = {}
    for i, case in enumerate(spec.cases):
        for metric, text in case.rules.items():
            rule = _parse_rule(metric, text, file, where=f"cases.{i}.rules")
            if metric not in spec.rules:
                raise ConfigError(
                    "a case's rule replaces the sweep's rule on the same metric: add a rule on "
                    f"{metric} to the sweep's rules",
                    file=file,
                    key=f"cases.{i}.rules.{metric}",
                )
            case_rules.setdefault(case.name, {})[metric] = rule
    for i, column in enumerate(spec.columns or []):
        _check_metric(column, file, f"columns.{i}")
    base = _read_yaml(scenario_path)
    if not isinstance(base, dict):
        raise ConfigError("a scenario must be a mapping of keys", file=scenario_path)
    plan = SweepPlan(
        file=file,
        name=spec.name or file.stem,
        description=spec.description,
        scenario_path=scenario_path.resolve(),
        spec=spec,
        axes=axes,
        rules=rules,
        runs=(),
        case_rules=case_rules,
    )
    return dataclasses.replace(plan, runs=tuple(expand(plan, base)))


def _run_count(plan: SweepPlan) -> int:
    spec = plan.spec
    seeds = [len(c.seeds or spec.seeds) for c in spec.cases] or [len(spec.seeds)]
    count = sum(seeds) * len(spec.controllers)
    samples = 1
    for axis in plan.axes.values():
        if isinstance(axis, DistributionAxis):
            samples = axis.samples
        else:
            count *= len(_grid_values(axis))
    return count * samples


def _grid_values(axis: Axis) -> list[Any]:
    if isinstance(axis, GridAxis):
        return list(axis.values)
    if isinstance(axis, RangeAxis):
        return axis.values()
    raise TypeError("a distribution is not a grid axis")


def expand(plan: SweepPlan, base: dict[str, Any]) -> list[Run]:
    """The runs of a sweep: cases x grid x samples x seeds x controllers, in that order.

    Args:
        plan: The sweep (its ``runs`` are ignored).
        base: The base scenario's YAML mapping (not modified).

    Raises:
        ConfigError: For more than :data:`MAX_RUNS` runs, a vary key that cannot be written
            into the base scenario (an index past a list's end, ...), or two runs with the same
            effective scenario (naming the sweep file).
    """
    file = plan.file
    spec = plan.spec
    total = _run_count(plan)
    if total > MAX_RUNS:
        raise ConfigError(f"expands to {total} runs, more than {MAX_RUNS}", file=file, key="vary")
    grid_keys = plan.grid_keys
    grid_values = [_grid_values(plan.axes[k]) for k in grid_keys]
    dist_keys = [k for k, a in plan.axes.items() if isinstance(a, DistributionAxis)]
    draws = {k: plan.axes[k].draw(spec.sample_seed, k) for k in dist_keys}  # type: ignore[union-attr]
    n_samples = len(next(iter(draws.values()))) if draws else 1
    cases: list[Case | None] = list(spec.cases) or [None]
    runs: list[Run] = []
    seen: dict[str, int] = {}
    for case in cases:
        for point in itertools.product(*grid_values):
            for sample in range(n_samples):
                params = dict(zip(grid_keys, point, strict=True))
                params.update({k: draws[k][sample] for k in dist_keys})
                params = {k: params[k] for k in plan.axes}  # the file's order
                for seed in (case.seeds if case is not None else None) or spec.seeds:
                    for controller in spec.controllers:
                        mapping = copy.deepcopy(base)
                        overrides: list[tuple[str, str, Any]] = []
                        if case is not None:
                            i = spec.cases.index(case)
                            overrides += [(f"cases.{i}.set.{k}", k, v) for k, v in case.set.items()]
                        overrides += [(f"vary.{k}", k, v) for k, v in params.items()]
                        overrides += [
                            ("seeds", "simulation.seed", seed),
                            ("controllers", "controller.name", controller),
                        ]
                        for where, key, value in overrides:
                            try:
                                set_key(mapping, key, value)
                            except ValueError as e:
                                raise ConfigError(str(e), file=file, key=where) from e
                        key = run_key(mapping, controller)
                        if key in seen:
                            raise ConfigError(
                                f"runs {seen[key]} and {len(runs)} have the same effective "
                                "scenario (a varied value repeats, or a case repeats another)",
                                file=file,
                                key="vary",
                            )
                        seen[key] = len(runs)
                        runs.append(
                            Run(
                                key=key,
                                controller=controller,
                                seed=seed,
                                case=None if case is None else case.name,
                                params=params,
                                mapping=mapping,
                            )
                        )
    return runs


# -- validation of the effective scenarios ------------------------------------------------------


def _override_keys(plan: SweepPlan, run: Run) -> list[tuple[str, tuple[str | int, ...]]]:
    """(sweep-file key, scenario path) of every value a run writes into the base scenario."""
    out: list[tuple[str, tuple[str | int, ...]]] = []
    if run.case is not None:
        i = next(j for j, c in enumerate(plan.spec.cases) if c.name == run.case)
        out += [(f"cases.{i}.set.{k}", parse_key(k)) for k in plan.spec.cases[i].set]
    out += [(f"vary.{k}", parse_key(k)) for k in run.params]
    out += [("controllers", ("controller", "name")), ("seeds", ("simulation", "seed"))]
    return out


def _blame(plan: SweepPlan, run: Run, error: ConfigError) -> ConfigError:
    """The error of an effective scenario, naming the sweep file and the key that made it."""
    error_path: tuple[str | int, ...] = ()
    if error.key:
        error_path = tuple(
            int(p) if p.isdigit() else p for p in re.split(r"[.\[\]]+", error.key) if p
        )
    reason = error.reason
    for where, path in _override_keys(plan, run):
        n = min(len(path), len(error_path))
        if n and path[:n] == error_path[:n]:
            value = run.params.get(where.removeprefix("vary."))
            shown = f" (value {value!r}, run {run.key})" if where.startswith("vary.") else ""
            detail = f"scenario key '{error.key}': " if error.key != where.split(".", 1)[1] else ""
            return ConfigError(f"{detail}{reason}{shown}", file=plan.file, key=where)
    return ConfigError(
        f"the base scenario {plan.scenario_path}: {error}", file=plan.file, key="scenario"
    )


def validate_plan(plan: SweepPlan) -> None:
    """Check every run's effective scenario with the scenario loader and its controller's
    parameters, before any run starts.

    Runs that differ only by seed share one check.

    Raises:
        ConfigError: For a bad value, naming the sweep file and the vary (or case) key that
            wrote it, the scenario key and the run.
    """
    from vampc.scenario.load import scenario_from_mapping
    from vampc.sim.loop import build_controller

    checked: set[str] = set()
    for run in plan.runs:
        unseeded = copy.deepcopy(run.mapping)
        unseeded.get("simulation", {}).pop("seed", None)
        check_key = run_key(unseeded, run.controller)
        if check_key in checked:
            continue
        checked.add(check_key)
        try:
            scenario = scenario_from_mapping(run.mapping, plan.scenario_path)
            build_controller(scenario)
        except ConfigError as e:
            raise _blame(plan, run, e) from e
        except ControllerError as e:
            raise ConfigError(
                f"controller '{run.controller}' cannot run this scenario: {e} (run {run.key})",
                file=plan.file,
                key="controllers",
            ) from e
