"""Argument checks shared by the Python API and the command line.

Each check returns the cleaned value or raises the package's own error naming the
value, what was expected and how to fix it.  Output paths are checked before any
computation starts, so a bad ``--json`` target never costs a whole run.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from pathlib import Path

import numpy as np

from .errors import ParameterError

__all__ = [
    "check_seed",
    "check_count",
    "check_output_file",
    "check_output_dir",
    "safe_slug",
    "MAX_SEED",
]

#: Largest seed accepted: numpy's ``SeedSequence`` takes any non-negative integer, but a
#: study stores seeds in SQLite integers (signed 64 bit).
MAX_SEED = 2**63 - 1


def check_seed(seed, what: str = "seed") -> int:
    """``seed`` as a non-negative integer (``0 <= seed <= 2**63 - 1``), else :class:`ParameterError`."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ParameterError(f"{what} must be a non-negative integer, got {seed!r} ({type(seed).__name__})")
    if not 0 <= int(seed) <= MAX_SEED:
        raise ParameterError(f"{what} must be a non-negative integer below 2**63, got {seed}")
    return int(seed)


def check_count(value, what: str, low: int = 1) -> int:
    """``value`` as an integer ``>= low`` (a count: modules, starts, ...), else :class:`ParameterError`.

    Floats are refused even when integral (``4.0``): a count written as a float is
    usually a unit or column mix-up in an input file.
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ParameterError(f"{what} must be an integer >= {low}, got {value!r} ({type(value).__name__})")
    if int(value) < low:
        raise ParameterError(f"{what} must be an integer >= {low}, got {value}")
    return int(value)


def _describe_dir_problem(parent: Path) -> str | None:
    """Why files cannot be created in ``parent`` (the nearest existing ancestor is checked), or None."""
    probe = parent
    while not probe.exists():
        if probe.parent == probe:
            return f"no part of {str(parent)!r} exists"
        probe = probe.parent
    if not probe.is_dir():
        return f"{str(probe)!r} is a file, not a folder"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"the folder {str(probe)!r} is not writable"
    # Permission bits do not tell everything (read-only mounts, /proc, quotas): try it.
    try:
        fd, tmp = tempfile.mkstemp(dir=probe, prefix=".casadi-codesign-probe-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        return f"files cannot be created in the folder {str(probe)!r} ({(exc.strerror or str(exc)).lower()})"
    return None


def check_output_file(path, what: str) -> Path:
    """Check that ``path`` can be written as a file (before computing anything).

    The target must not be a folder; its folder must exist or be creatable, and be
    writable.  Raises :class:`ParameterError` naming ``what`` (e.g. ``"--json"``), the
    path and the problem in plain words.
    """
    p = Path(os.fspath(path)).expanduser()
    if str(path) == "" or p.name in ("", ".", ".."):
        raise ParameterError(f"{what}: {str(path)!r} is not a file name; give a path like out/result.json")
    if p.is_dir():
        raise ParameterError(f"{what}: {str(p)!r} is a folder; give a file name inside it, e.g. {str(p / 'out')!r}")
    if p.exists() and not os.access(p, os.W_OK):
        raise ParameterError(f"{what}: {str(p)!r} exists and is not writable; choose another path")
    problem = _describe_dir_problem(p.parent if str(p.parent) else Path("."))
    if problem:
        raise ParameterError(f"{what}: cannot write {str(p)!r}: {problem}; choose another path")
    return p


def check_output_dir(path, what: str) -> Path:
    """Check that ``path`` is (or can become) a writable folder; :class:`ParameterError` otherwise."""
    p = Path(os.fspath(path)).expanduser()
    if str(path) == "":
        raise ParameterError(f"{what}: the folder name is empty")
    if p.exists() and not p.is_dir():
        raise ParameterError(f"{what}: {str(p)!r} is a file, not a folder; give a folder path")
    problem = _describe_dir_problem(p)
    if problem:
        raise ParameterError(f"{what}: cannot use {str(p)!r} as output folder: {problem}")
    return p


_SLUG_BAD = re.compile(r"[^A-Za-z0-9_.-]+")


def safe_slug(name: str, fallback: str = "payload", max_length: int = 64) -> str:
    """A file-name stem made from ``name``: letters, digits, ``_``, ``.``, ``-`` only.

    Path separators, ``..`` and leading dots are removed, so the result is always a
    single name inside the folder it is joined to (``"../escaped"`` → ``"escaped"``,
    ``"/etc/x"`` → ``"etc-x"``, ``"a/b/c"`` → ``"a-b-c"``).
    """
    slug = _SLUG_BAD.sub("-", str(name))
    slug = re.sub(r"\.{2,}", ".", slug).strip(".-_")[:max_length].strip(".-_")
    return slug or fallback


def finite_or_none(x: float) -> float | None:
    """``x`` if it is a finite float, else ``None`` (JSON has no NaN or infinity)."""
    x = float(x)
    return x if math.isfinite(x) else None
