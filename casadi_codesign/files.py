"""Writing results atomically (JSON and bytes), with numpy values made JSON-safe.

The policy of every output the package writes (:func:`atomic_write_bytes`):

* the target is a regular file or absent; a device node, FIFO, socket or folder is
  refused (:class:`~casadi_codesign.errors.OutputError`), never replaced;
* a symbolic link is written through: the file it points to is replaced and the link
  stays (a link to something that is not a regular file is refused like that thing);
* a new file gets the permissions ordinary tools give (``0o666`` less the umask), a
  replaced file keeps its own;
* every error names the path.
"""

from __future__ import annotations

import json
import math
import os
import stat
import tempfile
import threading
from pathlib import Path

import numpy as np

from .errors import OutputError, ParameterError

__all__ = [
    "write_json_atomic",
    "atomic_write_bytes",
    "to_jsonable",
    "json_text",
    "output_target",
    "describe_non_regular",
]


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


def describe_non_regular(mode: int) -> str | None:
    """What a ``st_mode`` is when it is not a regular file (``"a character device"``, ...), else None."""
    for test, name in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return None if stat.S_ISREG(mode) else "not a regular file"


def output_target(path: str | Path) -> Path:
    """The file that writing ``path`` replaces: ``path`` with symbolic links resolved.

    Raises :class:`OutputError` when that file exists and is not a regular file
    (device node, FIFO, socket, folder): outputs never replace such things.
    """
    path = Path(os.fspath(path)).expanduser()
    target = Path(os.path.realpath(path))
    try:
        st = os.stat(target)
    except (FileNotFoundError, NotADirectoryError):  # absent (its folder is checked where it is created)
        return target
    except OSError as exc:
        raise OutputError(f"cannot write {str(path)!r}: {(exc.strerror or str(exc)).lower()}") from None
    what = describe_non_regular(st.st_mode)
    if what is not None:
        via = "" if target == path.absolute() else f" (the link points to {str(target)!r})"
        raise OutputError(
            f"cannot write {str(path)!r}: it is {what}{via}; outputs are written only to regular files: "
            "choose another path"
        )
    return target


_UMASK_LOCK = threading.Lock()


def current_umask() -> int:
    """The process's umask (read from ``/proc`` where it can be, else set and restored)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``.

    A reader never sees a half-written file and a crash leaves the old file intact.
    The target must be a regular file or absent; a symbolic link is written through
    (see the module docstring).  A new file gets ``0o666`` less the umask, a replaced one
    keeps its permissions.  Any failure (a full disk, a read-only folder) raises
    :class:`OutputError` naming ``path``.  Returns ``path`` as given.
    """
    path = Path(os.fspath(path)).expanduser()
    target = output_target(path)
    tmp = None
    try:
        try:
            mode = stat.S_IMODE(os.stat(target).st_mode)
        except FileNotFoundError:
            mode = 0o666 & ~current_umask()
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), mode)
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
        tmp = None
    except OSError as exc:
        raise OutputError(f"cannot write {str(path)!r}: {(exc.strerror or str(exc)).lower()}") from exc
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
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
