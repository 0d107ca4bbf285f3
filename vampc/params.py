"""Parameter classes checked once, on construction: constrained numbers and ``params_dataclass``.

The scenario schema (:mod:`vampc.scenario.schema`) and the controllers' parameter classes
(``IBVSParams``, ``PVFCParams``, ``AdmittanceParams``, ``SQPSettings``, ``MPCProgramme``,
``MPCControllerParams``) are frozen pydantic dataclasses built from the same constrained types, so
that a value is checked in one place whether it comes from YAML or from Python, and nested
parameter objects accept a mapping (``admittance: {kp: 5e-4}``) as well as an instance.

:func:`params_dataclass` makes such a class whose construction raises
:class:`~vampc.errors.ConfigError` with the dotted key of the bad value
(``admittance.kp``) instead of pydantic's ``ValidationError``; :func:`config_error` does that
conversion for any pydantic error.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from pathlib import Path
from typing import Annotated, Any, TypeVar, dataclass_transform

from pydantic import AfterValidator, ConfigDict, Field, ValidationError
from pydantic.dataclasses import dataclass as pydantic_dataclass

from vampc.errors import ConfigError

__all__ = [
    "Bool",
    "FiniteNum",
    "Fraction",
    "Int",
    "NonNegativeInt",
    "NonNegativeNum",
    "Num",
    "PositiveInt",
    "PositiveNum",
    "PositiveOrInfNum",
    "config_error",
    "nested_dataclass",
    "params_dataclass",
]


def _check_not_nan(value: float) -> float:
    if math.isnan(value):
        raise ValueError("must be a number, got NaN")
    return value


#: A number: int or float (+-inf allowed, NaN refused), never a bool or a string (YAML's
#: ``on``/``yes`` are refused).
Num = Annotated[float, Field(strict=True), AfterValidator(_check_not_nan)]
#: An integer, never a bool.
Int = Annotated[int, Field(strict=True)]
#: An integer >= 1 (horizons, iteration caps, sub-step counts).
PositiveInt = Annotated[int, Field(strict=True, ge=1)]


def _check_non_negative_int(value: int) -> int:
    if value < 0:
        raise ValueError(f"must be an integer >= 0 (numpy seeds are non-negative), got {value}")
    return value


#: An integer >= 0 (random seeds: numpy's generators take no negative seed).
NonNegativeInt = Annotated[int, Field(strict=True), AfterValidator(_check_non_negative_int)]
#: ``true`` or ``false``, never a number or a string.
Bool = Annotated[bool, Field(strict=True)]


def _check_positive(value: float) -> float:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"must be a finite number > 0, got {value}")
    return value


def _check_non_negative(value: float) -> float:
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"must be >= 0 (and finite), got {value}")
    return value


def _check_finite(value: float) -> float:
    _check_not_nan(value)
    if not math.isfinite(value):
        raise ValueError(f"must be a finite number, got {value}")
    return value


def _check_positive_or_inf(value: float) -> float:
    _check_not_nan(value)
    if not value > 0.0:
        raise ValueError(f"must be a number > 0 (.inf for no limit), got {value}")
    return value


#: A finite number (positions, orientations, vectors): NaN and +-inf refused.
FiniteNum = Annotated[float, Field(strict=True), AfterValidator(_check_finite)]


def _check_fraction(value: float) -> float:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"must be in [0, 1], got {value}")
    return value


#: A probability: a number in [0, 1].
Fraction = Annotated[float, Field(strict=True), AfterValidator(_check_fraction)]


#: A finite number > 0 (rates, durations, gains that must not vanish).
PositiveNum = Annotated[float, Field(strict=True), AfterValidator(_check_positive)]
#: A finite number >= 0 (noise levels, weights, tolerances).
NonNegativeNum = Annotated[float, Field(strict=True), AfterValidator(_check_non_negative)]
#: A number > 0 or ``+inf`` (limits, where ``.inf`` means "no limit"); NaN refused.
PositiveOrInfNum = Annotated[float, Field(strict=True), AfterValidator(_check_positive_or_inf)]

_CONFIG = ConfigDict(extra="forbid")
_TYPE_TAGS = frozenset({"float", "int", "str", "bool", "none", "list", "dict", "tuple"})

T = TypeVar("T")


@dataclass_transform(frozen_default=True, field_specifiers=(Field,))
def params_dataclass(cls: type[T]) -> type[T]:
    """Make ``cls`` a frozen pydantic dataclass that refuses unknown keys and bad values.

    Field types carry their checks (:data:`PositiveNum`, :data:`PositiveInt`, ``Literal``, ...);
    checks between fields are pydantic ``field_validator`` s on the later field (so the error
    names it). A field whose type is another parameter class accepts an instance or a mapping.

    Raises (on construction):
        ConfigError: With the dotted key of the first bad value (``admittance.kp``) and what is
            expected; for an unknown key, the keys that are known.
    """
    pcls = pydantic_dataclass(frozen=True, config=_CONFIG)(cls)
    init = pcls.__init__

    @functools.wraps(init)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        try:
            init(self, *args, **kwargs)
        except ValidationError as e:
            raise config_error(e, pcls) from e

    pcls.__init__ = __init__  # type: ignore[method-assign]
    return typing.cast("type[T]", pcls)


def config_error(
    error: ValidationError, cls: Any, *, file: str | Path | None = None, noun: str = "parameter"
) -> ConfigError:
    """The :class:`~vampc.errors.ConfigError` of a pydantic error raised while building ``cls``.

    The one translation of pydantic's errors into vampc's one-line messages, for the scenario
    schema and the parameter classes alike.

    Args:
        error: The validation error.
        cls: The (dataclass) type being built; used to list the known keys.
        file: The file the values came from (scenario YAML), for the message.
        noun: What an unknown name is called in the message (``"key"`` in a scenario file,
            ``"parameter"`` for a parameter class).

    Returns:
        The error, with ``key`` the dotted path below ``cls`` of the deepest bad value.
    """
    item = max(error.errors(), key=lambda e: len(_clean_loc(tuple(e.get("loc", ())))))
    loc = _clean_loc(tuple(item.get("loc", ())))
    key = ".".join(str(p) for p in loc) or None
    kind = item.get("type", "")
    value = item.get("input")
    if kind in ("unexpected_keyword_argument", "extra_forbidden"):
        parent = _dataclass_at(cls, loc[:-1])
        known = ", ".join(f.name for f in dataclasses.fields(parent)) if parent else "see docs"
        return ConfigError(
            f"unknown {noun} '{loc[-1]}'; expected one of: {known}",
            file=file,
            key=key,
            value=value,
        )
    if kind in ("missing_argument", "missing"):
        if loc and isinstance(loc[-1], int):
            return ConfigError(
                f"too few values: got {loc[-1]}, expected more (see docs/scenarios.md)",
                file=file,
                key=".".join(str(p) for p in loc[:-1]),
            )
        return ConfigError("required key is missing", file=file, key=key)
    if kind == "too_long":
        return ConfigError(str(item.get("msg", "too many values")), file=file, key=key)
    msg = str(item.get("msg", error)).removeprefix("Value error, ")
    if "input" in item and kind not in ("value_error", "assertion_error"):
        msg = f"{msg} (got {value!r})"
    return ConfigError(msg, file=file, key=key, value=value)


def _clean_loc(loc: tuple[Any, ...]) -> tuple[Any, ...]:
    """Drop pydantic's union-member tags (``float``, ``function-after[...]``) from a location."""
    return tuple(
        p
        for p in loc
        if isinstance(p, int) or not (p in _TYPE_TAGS or "[" in str(p) or "-" in str(p))
    )


def _dataclass_at(cls: Any, loc: tuple[Any, ...]) -> Any:
    """The dataclass type reached by following ``loc`` from ``cls`` (None if not a dataclass)."""
    current = cls
    for part in loc:
        if isinstance(part, int) or not dataclasses.is_dataclass(current):
            continue
        if part not in {f.name for f in dataclasses.fields(current)}:
            return None
        current = nested_dataclass(typing.get_type_hints(current)[part])
    return current if dataclasses.is_dataclass(current) else None


def nested_dataclass(tp: Any) -> Any:
    """The dataclass inside ``X | None``, ``list[X]`` or ``Annotated[X, ...]`` (else ``tp``)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType, list, Annotated):
        for arg in typing.get_args(tp):
            inner = nested_dataclass(arg)
            if dataclasses.is_dataclass(inner):
                return inner
    return tp
