"""Loading payloads by name or path, and writing results atomically."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import PayloadFileError
from .geometry import Payload, load_payload_file
from .presets import PRESETS, preset

__all__ = ["load_payload", "write_json_atomic", "atomic_write_bytes", "to_jsonable"]

MESH_SUFFIXES = {".stl", ".obj", ".ply", ".off", ".glb", ".gltf"}


def load_payload(spec: str | Path, mass: float | None = None) -> tuple[Payload, int | None]:
    """A payload from a preset name, a payload TOML file or a mesh file.

    Parameters
    ----------
    spec : str or Path
        ``"panel-a"`` (see :mod:`.presets`), ``"pallet.toml"``, or ``"part.stl"``.
    mass : float, optional
        Payload mass in kg: required for a mesh, overrides a preset's or file's mass.

    Returns
    -------
    payload : Payload
    modules : int or None
        The default module count of the preset or file, if it has one.
    """
    spec_s = str(spec)
    if spec_s in PRESETS:
        payload, modules = preset(spec_s)
        return (payload if mass is None else payload.with_mass(mass)), modules
    path = Path(spec_s)
    suffix = path.suffix.lower()
    if suffix == ".toml":
        return load_payload_file(path, mass)
    if suffix in MESH_SUFFIXES:
        if mass is None:
            raise PayloadFileError(f"mesh payload {spec_s!r} needs a mass: pass --mass KG (or mass=...)")
        return Payload.from_mesh(path, mass), None
    raise PayloadFileError(
        f"cannot load payload {spec_s!r}: give a preset ({', '.join(PRESETS)}), a .toml file, "
        f"or a mesh ({', '.join(sorted(MESH_SUFFIXES))})"
    )


def to_jsonable(obj):
    """Recursively convert numpy types; non-finite floats become strings ("inf", "nan")."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else str(f)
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


def write_json_atomic(path: str | Path, data) -> Path:
    """Write ``data`` as indented JSON atomically (see :func:`atomic_write_bytes`)."""
    text = json.dumps(to_jsonable(data), indent=2, allow_nan=False) + "\n"
    return atomic_write_bytes(path, text.encode())
