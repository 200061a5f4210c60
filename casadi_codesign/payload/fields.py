"""What a :class:`~casadi_codesign.payload.Payload` must hold, and which files a payload is read from.

The constructor refuses what :meth:`Payload.from_polygon`, :meth:`Payload.from_mesh`
and the command line refuse, with the same messages (:func:`check_payload_fields`);
payload TOML and mesh files must be regular files, so a FIFO never blocks and a device
is never read (:func:`check_regular_file`), and an unreadable mesh is said to be one
(:func:`read_mesh`).
"""

from __future__ import annotations

import math
import os
import stat
from pathlib import Path

import numpy as np

from ..errors import GeometryError, PayloadFileError
from .sections import MAX_OUTLINE_VERTICES

__all__ = ["check_payload_fields", "check_regular_file", "read_mesh"]


def check_payload_fields(payload) -> None:
    """Check and normalise the fields of ``payload`` (float arrays of the right shapes, mass in range).

    The mass's sign and range are checked by the caller (with the messages of
    :meth:`Payload.from_polygon`).  Raises :class:`GeometryError`.
    """
    what = f"payload {payload.name!r}"
    for key, shape in (("outline", None), ("com", (3,)), ("inertia", (3, 3)), ("origin", (2,))):
        value = getattr(payload, key)
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise GeometryError(f"{what}: {key} must be an array of real numbers, got {value!r}") from None
        if np.iscomplexobj(value) or (shape is not None and arr.shape != shape):
            raise GeometryError(f"{what}: {key} must be real, shape {shape}, got {value!r}")
        if not np.all(np.isfinite(arr)):
            raise GeometryError(f"{what}: {key} contains NaN or infinity")
        object.__setattr__(payload, key, arr)
    outline = payload.outline
    if outline.ndim != 2 or outline.shape[1] != 2 or len(outline) < 3:
        raise GeometryError(f"{what}: outline must have shape (n, 2) with n >= 3, got {outline.shape}")
    if len(outline) > MAX_OUTLINE_VERTICES:
        raise GeometryError(
            f"{what}: the outline has {len(outline)} vertices, more than {MAX_OUTLINE_VERTICES} "
            "(every evaluation and NLP build grows with them); simplify it first, e.g. "
            "shapely.Polygon(vertices).simplify(0.001) for 1 mm, or use a mesh (simplified automatically)"
        )
    for key in ("mass", "thickness"):
        value = getattr(payload, key)
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise GeometryError(f"{what}: {key} must be a real number, got {value!r}")
    if not (math.isfinite(payload.thickness) and payload.thickness >= 0):
        raise GeometryError(f"{what}: thickness must be a finite number of metres >= 0, got {payload.thickness!r}")
    object.__setattr__(payload, "mass", float(payload.mass))
    object.__setattr__(payload, "thickness", float(payload.thickness))


def check_regular_file(path: Path, what: str) -> None:
    """Refuse ``path`` unless it is a regular file (a FIFO would block, a device never end), in one line."""
    from ..files import describe_non_regular

    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise PayloadFileError(f"{what} {str(path)!r} does not exist") from None
    except OSError as exc:
        raise PayloadFileError(f"{what} {str(path)!r} cannot be read ({(exc.strerror or str(exc)).lower()})") from None
    if stat.S_ISDIR(mode):
        raise PayloadFileError(f"{what} {str(path)!r} is a folder, not a file")
    if not stat.S_ISREG(mode):
        raise PayloadFileError(
            f"{what} {str(path)!r} is {describe_non_regular(mode)}, not a regular file; give the file itself"
        )


def read_mesh(path: Path):
    """The mesh in ``path`` (trimesh), or :class:`PayloadFileError` saying what is wrong with the file."""
    import trimesh

    check_regular_file(path, "mesh file")
    try:
        return trimesh.load(path, force="mesh")
    except ImportError as exc:  # trimesh falls back to text decoding of an unreadable file
        raise PayloadFileError(
            f"cannot read mesh {str(path)!r}: it is not a valid {path.suffix.lstrip('.').upper() or 'mesh'} "
            f"file (neither its binary nor its text form could be parsed: {type(exc).__name__})"
        ) from exc
    except Exception as exc:  # trimesh raises many types for bad files
        raise PayloadFileError(f"cannot read mesh {str(path)!r}: {exc}") from exc
