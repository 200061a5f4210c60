"""Loading payloads by name or path: a preset, a payload TOML file or a mesh file."""

from __future__ import annotations

from pathlib import Path

from ..errors import PayloadFileError
from .geometry import Payload, load_payload_file
from .presets import PRESETS, preset

__all__ = ["MESH_SUFFIXES", "load_payload"]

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
    if path.is_dir():
        raise PayloadFileError(
            f"payload {spec_s!r} is a folder; give a preset name, a payload .toml file or a mesh file"
        )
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
