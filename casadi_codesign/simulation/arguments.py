"""Checks of simulation arguments: finite numbers and 3-vectors, with the unit in the message."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError

__all__ = ["finite_number", "vector3"]


def finite_number(name: str, value, unit: str, low: float | None = None, strict: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number ({unit}), got {value!r}") from None
    if not math.isfinite(v) or (low is not None and (v <= low if strict else v < low)):
        bound = "" if low is None else (f" > {low}" if strict else f" >= {low}")
        raise ParameterError(f"{name} must be a finite number{bound} ({unit}), got {value!r}")
    return v


def vector3(name: str, value, unit: str) -> tuple[float, float, float]:
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be three numbers ({unit}), got {value!r}") from None
    if v.size != 3 or not np.all(np.isfinite(v)):
        raise ParameterError(f"{name} must be three finite numbers ({unit}), got {value!r}")
    return tuple(float(c) for c in v)
