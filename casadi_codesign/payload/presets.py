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

The platform's numbers are assumptions, chosen for the default module and rod
(0.25 m along the attachment ray, 0.02 m rotor gap, 0.553 m between module centres):

* **Shape.**  The rod runs along the ray from the centroid, so a module clears a
  straight edge only within about ±5.5° of the edge normal; a long rectangle (10 m × 8 m,
  say) fits a dozen modules.  A regular 24-gon keeps every ray within 7.5° of its edge's
  normal and fits modules all round: the package's greedy placement
  (:meth:`.Problem.greedy_fit`) fits 65 buildable modules on its 36.6 m module-centre
  curve (64 need at least 35.4 m).  With fewer sides, or a 5.5 m circumradius, it fits 60.
* **Mass 30 kg** (areal density 0.31 kg/m²): a light deck, e.g. a thin fabric or foam
  sheet on a carbon-tube frame.  64 default modules lift it: at hover each rotor carries
  (30 + 64 × 0.962) kg × 9.81 m/s² / 256 = 3.51 N of its 4.32 N (81 %).
* **Thickness 0.05 m** (frame depth); it only enters the small ``m t²/12`` inertia
  terms.  The inertia is that of a uniform plate of this outline and mass
  (:meth:`.Payload.from_polygon`): about 235 kg·m² about the in-plane axes and 470 kg·m²
  about the vertical.

Thickness 0.008 m for the panels is an estimate (plywood of about 630 kg/m³ at
1.02 kg for the square); it only enters the small ``m t²/12`` inertia terms.
"""

from __future__ import annotations

import math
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
        0.008,
        0.71,
        3,
        "concave square with a 0.25 m notch (paper, panel B)",
    ),
    "panel-c": _Preset(
        ((0, 0), (_S, 0), (_S, 0.225), (0.225, 0.225), (0.225, _S), (0, _S)),
        0.008,
        0.76,
        3,
        "L-shaped panel (paper, panel C)",
    ),
    "pallet": _Preset(((0, 0), (1.2, 0), (1.2, 0.8), (0, 0.8)), 0.02, 3.0, 8, "1.2 m x 0.8 m light pallet"),
    "platform": _Preset(
        tuple((5.6 * math.cos(2 * math.pi * k / 24), 5.6 * math.sin(2 * math.pi * k / 24)) for k in range(24)),
        0.05,
        30.0,
        64,
        "light 24-gon platform, 11.2 m across, 30 kg, for 64 modules",
    ),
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
