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

from .errors import OutputError, ParameterError

__all__ = [
    "check_seed",
    "check_count",
    "check_output_file",
    "check_output_dir",
    "check_distinct_paths",
    "check_regular_input",
    "plot_format",
    "safe_slug",
    "MAX_SEED",
    "PLOT_FORMATS",
]

#: Figure formats by file suffix: a plot is written in the format its suffix names.
PLOT_FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}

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

    The target must be a regular file or absent (a device node, FIFO, socket or folder
    is refused; a symbolic link is checked at the file it points to, which an output
    replaces); its folder must exist or be creatable, and be writable.  Raises
    :class:`ParameterError` naming ``what`` (e.g. ``"--json"``), the path and the problem
    in plain words.
    """
    from .files import output_target

    p = Path(os.fspath(path)).expanduser()
    if str(path) == "" or p.name in ("", ".", ".."):
        raise ParameterError(f"{what}: {str(path)!r} is not a file name; give a path like out/result.json")
    if p.is_dir():
        raise ParameterError(f"{what}: {str(p)!r} is a folder; give a file name inside it, e.g. {str(p / 'out')!r}")
    try:
        target = output_target(p)
    except OutputError as exc:
        raise ParameterError(f"{what}: {exc}") from None
    if target.exists() and not os.access(target, os.W_OK):
        raise ParameterError(f"{what}: {str(p)!r} exists and is not writable; choose another path")
    problem = _describe_dir_problem(target.parent)
    if problem:
        raise ParameterError(f"{what}: cannot write {str(p)!r}: {problem}; choose another path")
    return p


def plot_format(path, what: str = "plot") -> str:
    """The figure format that the suffix of ``path`` names (:data:`PLOT_FORMATS`), else :class:`ParameterError`."""
    suffix = Path(os.fspath(path)).suffix.lower()
    if suffix not in PLOT_FORMATS:
        raise ParameterError(
            f"{what}: cannot tell the figure format of {str(path)!r} from its suffix "
            f"{suffix or '(none)'}; use one of {', '.join(PLOT_FORMATS)}"
        )
    return PLOT_FORMATS[suffix]


def check_regular_input(path, what: str, error=ParameterError) -> None:
    """Refuse an input ``path`` that exists but is not a regular file (a FIFO would block reading it).

    Raises ``error`` (a package exception class) naming ``what`` and what the path is;
    a missing path is left to the reader, which says so in its own words.
    """
    import stat

    from .files import describe_non_regular

    try:
        mode = os.stat(os.fspath(path)).st_mode
    except OSError:
        return
    if not stat.S_ISREG(mode) and not stat.S_ISDIR(mode):
        raise error(f"{what} {str(path)!r} is {describe_non_regular(mode)}, not a regular file; give the file itself")


def _same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file (symbolic links resolved, hard links compared by inode)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_distinct_paths(outputs: dict, inputs: dict | None = None) -> None:
    """Refuse an output path that names an input file or another output of the same command.

    ``outputs`` and ``inputs`` map what a path is (``"--json"``, ``"--payload"``) to the
    path; ``None`` values are skipped.  Raises :class:`ParameterError` naming both.
    """
    outs = [(what, Path(os.fspath(p)).expanduser()) for what, p in outputs.items() if p is not None]
    ins = [(what, Path(os.fspath(p)).expanduser()) for what, p in (inputs or {}).items() if p is not None]
    for i, (what, path) in enumerate(outs):
        for other, ipath in ins:
            if _same_file(path, ipath):
                raise ParameterError(
                    f"{what} {str(path)!r} is the file given as {other}: writing it would destroy that input; "
                    "choose another output path"
                )
        for other, opath in outs[:i]:
            if _same_file(path, opath):
                raise ParameterError(
                    f"{what} and {other} are the same file {str(path)!r}: one output would overwrite the other; "
                    "give each its own path"
                )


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
