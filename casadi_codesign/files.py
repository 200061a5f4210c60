"""Writing results atomically (JSON and bytes), with numpy values made JSON-safe."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import ParameterError

__all__ = ["write_json_atomic", "atomic_write_bytes", "to_jsonable", "json_text"]

def to_jsonable(obj):
    """Recursively convert numpy types for JSON.

    JSON has no NaN or infinity: a non-finite float (an infinite facet distance of a
    rotor without variance, an undefined ratio) becomes ``null``.  Nothing else maps to
    ``null`` except ``None`` itself, and :func:`write_json_atomic` refuses anything that
    is still not a valid JSON number.
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``.

    A reader never sees a half-written file and a crash leaves the old file intact.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def json_text(data) -> str:
    """``data`` as indented JSON text with only valid JSON numbers (see :func:`to_jsonable`).

    The one encoder of the package's JSON outputs: ``allow_nan=False`` makes any
    non-finite float that escaped the conversion an error instead of ``NaN`` text.
    """
    try:
        return json.dumps(to_jsonable(data), indent=2, allow_nan=False) + "\n"
    except ValueError as exc:  # pragma: no cover - to_jsonable maps every float
        raise ParameterError(f"result cannot be written as JSON: {exc}") from None


def write_json_atomic(path: str | Path, data) -> Path:
    """Write ``data`` as indented JSON atomically (see :func:`atomic_write_bytes`, :func:`json_text`)."""
    return atomic_write_bytes(path, json_text(data).encode())
