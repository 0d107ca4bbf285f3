"""Small input checks shared by the modules (each raises the caller's VampcError subclass)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
from numpy.typing import NDArray

from vampc.errors import VampcError

__all__ = ["finite_float", "fit_and_finite", "non_negative_float", "vector3"]

ErrorFactory = Callable[[str], VampcError]


def finite_float(
    value: object, name: str, error: ErrorFactory, *, reject_bool: bool = False
) -> float:
    """``value`` as a finite float, else ``error(message)`` is raised.

    Args:
        value: The value to convert.
        name: Its name in the message.
        error: Builds the exception from the message.
        reject_bool: Refuse ``True``/``False`` (which ``float`` would accept as 1/0).
    """
    if reject_bool and isinstance(value, bool):
        raise error(f"{name} must be a number, got {value!r}")
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as e:
        raise error(f"{name} must be a number, got {value!r}") from e
    if not math.isfinite(x):
        raise error(f"{name} must be finite, got {value!r}")
    return x


def non_negative_float(value: object, name: str, error: ErrorFactory) -> float:
    """``value`` as a finite float >= 0, else ``error(message)`` is raised."""
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as e:
        raise error(f"{name} must be a number, got {value!r}") from e
    if not (math.isfinite(x) and x >= 0.0):
        raise error(f"{name} must be finite and >= 0, got {value!r}")
    return x


def vector3(value: npt.ArrayLike, name: str, error: ErrorFactory) -> NDArray[np.float64]:
    """``value`` as a finite, read-only float64 array of shape (3,), else ``error(message)``."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise error(f"{name} must be a 3-vector of numbers, got {value!r}") from e
    if arr.shape != (3,):
        raise error(f"{name} must have shape (3,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise error(f"{name} must be finite, got {arr.tolist()}")
    arr.flags.writeable = False
    return arr


def fit_and_finite(shape: tuple[int, ...], *arrays: NDArray[np.float64]) -> bool:
    """Whether every array has ``shape`` and holds no NaN or inf (the 1 kHz paths' one test).

    One shape test per array and one scalar test for all: a sum of Python floats is NaN or inf
    if any term is. The callers run their detailed, per-array checks only when this fails.
    """
    total = 0.0
    for a in arrays:  # a plain loop: cheaper than generators at 1 kHz
        if a.shape != shape:
            return False
        total += sum(a.tolist())
    return math.isfinite(total)
