"""Payloads: their geometry (outline, mass properties, ray exit distances), the presets and loading.

:mod:`.geometry` holds :class:`Payload` (a prism or a mesh: outline polygon, mass,
centre of mass and inertia) and the geometric helpers on its outline; :mod:`.presets`
the named payloads of the paper (``panel-a`` …) with their module counts;
:mod:`.loading` turns a preset name, a payload TOML file or a mesh file into a payload.
"""

from .geometry import Payload, load_payload_file, polygon_area_moments, ray_exit_distance
from .loading import MESH_SUFFIXES, load_payload
from .presets import PRESETS, preset, preset_names

__all__ = [
    "MESH_SUFFIXES",
    "PRESETS",
    "Payload",
    "load_payload",
    "load_payload_file",
    "polygon_area_moments",
    "preset",
    "preset_names",
    "ray_exit_distance",
]
