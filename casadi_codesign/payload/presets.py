"""Built-in payloads: the paper's three panels (Sec. IV) and a large pallet.

The paper gives each panel's side (0.45 m) and mass but not the exact shapes of the
concave and L panels.  The shapes here are chosen so that, at the square panel's
areal density (1.02 kg / 0.2025 m²), their masses match the paper's within 1 %:

``panel-a``  square 0.45 m × 0.45 m, 1.02 kg, 4 modules.
``panel-b``  "concave square": the square with a 0.25 m wide, 0.25 m deep notch
             centred on one side (a U; area 0.1400 m², 0.705 kg at the square's
             density), 0.71 kg, 3 modules.  Not star-shaped about its centroid: rays
             into the notch meet the outline twice, the outer crossing is used.
``panel-c``  L-shape: the square less a 0.225 m × 0.225 m corner (area 0.1519 m²,
             0.765 kg at the square's density), 0.76 kg, 3 modules.
``pallet``   1.2 m × 0.8 m light pallet, 0.02 m thick, 3.0 kg, 8 modules (a many-module
             case; not from the paper).

Thickness 0.008 m for the panels is an estimate (plywood of about 630 kg/m³ at
1.02 kg for the square); it only enters the small ``m t²/12`` inertia terms.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ParameterError
from .geometry import Payload

__all__ = ["PRESETS", "preset", "preset_names"]


@dataclass(frozen=True)
class _Preset:
    vertices: tuple
    thickness: float
    mass: float
    modules: int
    description: str


_S = 0.45
PRESETS: dict[str, _Preset] = {
    "panel-a": _Preset(((0, 0), (_S, 0), (_S, _S), (0, _S)), 0.008, 1.02, 4, "square panel (paper, panel A)"),
    "panel-b": _Preset(
        ((0, 0), (_S, 0), (_S, _S), (0.35, _S), (0.35, 0.20), (0.10, 0.20), (0.10, _S), (0, _S)),
        0.008, 0.71, 3, "concave square with a 0.25 m notch (paper, panel B)",
    ),
    "panel-c": _Preset(
        ((0, 0), (_S, 0), (_S, 0.225), (0.225, 0.225), (0.225, _S), (0, _S)),
        0.008, 0.76, 3, "L-shaped panel (paper, panel C)",
    ),
    "pallet": _Preset(((0, 0), (1.2, 0), (1.2, 0.8), (0, 0.8)), 0.02, 3.0, 8, "1.2 m x 0.8 m light pallet"),
}


def preset_names() -> list[str]:
    return list(PRESETS)


def preset(name: str) -> tuple[Payload, int]:
    """The preset payload ``name`` and its module count."""
    try:
        p = PRESETS[name]
    except KeyError:
        raise ParameterError(f"unknown payload preset {name!r}; presets are {preset_names()}") from None
    return Payload.from_polygon(p.vertices, p.thickness, p.mass, name=name, source=f"preset:{name}"), p.modules
