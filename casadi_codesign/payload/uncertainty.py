r"""Payload uncertainty: a region of payload masses, centres of mass and inertia scales.

A user about to bolt modules to a real object rarely knows its mass and centre of mass
exactly.  An :class:`Uncertainty` describes what is known: the payload mass lies in
``[lo, hi]`` kg, its centre of mass lies in a box or a disk (plan view, metres, about
the nominal centre of mass) and its inertia about its own centre of mass is the
nominal one times a factor in ``[lo, hi]``.  One point of that region is a
:class:`Scenario`; :func:`perturbed_payload` turns it into a :class:`~casadi_codesign.payload.geometry.Payload`.

Conventions
-----------
* A mass change keeps the shape and the density distribution: the inertia scales with
  the mass (as :meth:`.Payload.with_mass`, so a scenario with mass ``M`` is the payload
  of ``--mass M``), then with ``inertia_scale``.
* A centre-of-mass offset moves the payload's centre of mass in the mid-plane; its
  inertia about its own centre of mass is unchanged (mass redistributed inside the
  outline, e.g. an off-centre load).
* The region must contain the nominal payload (mass range around the nominal mass,
  inertia range around 1, offset region around 0): a gain is designed at the nominal
  payload, and the nominal is one of the scenarios.

In a payload TOML file the region is an ``[uncertainty]`` table next to ``[payload]``::

    [uncertainty]
    mass = [0.8, 1.2]            # kg
    com_radius = 0.05            # m (or com_box = [[-0.05, 0.05], [-0.02, 0.02]])
    inertia_scale = [0.9, 1.1]
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomllib

from ..errors import ParameterError, PayloadFileError
from .geometry import Payload

__all__ = [
    "Uncertainty",
    "Scenario",
    "perturbed_payload",
    "load_uncertainty_table",
    "parse_number_list",
    "UNCERTAINTY_KEYS",
]

#: Keys of the ``[uncertainty]`` table.
UNCERTAINTY_KEYS = ("mass", "com_box", "com_radius", "inertia_scale")

#: Points on the circle of a disk-shaped centre-of-mass region used as its "corners".
DISK_DIRECTIONS = 8


def _finite_number(value, what: str) -> float:
    if isinstance(value, bool):
        raise ParameterError(f"{what} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ParameterError(f"{what} must be finite, got {value!r}")
    return v


def _interval(value, what: str, unit: str, positive: bool = False) -> tuple[float, float]:
    if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 2:
        raise ParameterError(f"{what} must be two numbers [lo, hi] ({unit}), got {value!r}")
    lo, hi = (_finite_number(v, f"{what} bound") for v in value)
    if lo > hi:
        raise ParameterError(f"{what} is inverted: lo {lo:g} > hi {hi:g} ({unit}); give [lo, hi] with lo <= hi")
    if positive and lo <= 0:
        raise ParameterError(f"{what} must be positive ({unit}), got lower bound {lo:g}")
    return lo, hi


@dataclass(frozen=True)
class Scenario:
    """One payload of an uncertainty region.

    Attributes
    ----------
    mass : float
        Payload mass, kg.
    com_offset : tuple of float
        Centre-of-mass offset ``(dx, dy)`` from the nominal centre of mass, m (plan view).
    inertia_scale : float
        Factor on the payload inertia about its own centre of mass (after the mass scaling).
    """

    mass: float
    com_offset: tuple[float, float] = (0.0, 0.0)
    inertia_scale: float = 1.0

    def __post_init__(self) -> None:
        m = _finite_number(self.mass, "scenario mass")
        if m <= 0:
            raise ParameterError(f"scenario mass must be positive (kg), got {self.mass!r}")
        off = tuple(_finite_number(v, "scenario com_offset") for v in np.ravel(self.com_offset))
        if len(off) != 2:
            raise ParameterError(f"scenario com_offset must be (dx, dy) in metres, got {self.com_offset!r}")
        s = _finite_number(self.inertia_scale, "scenario inertia_scale")
        if s <= 0:
            raise ParameterError(f"scenario inertia_scale must be positive, got {self.inertia_scale!r}")
        object.__setattr__(self, "mass", m)
        object.__setattr__(self, "com_offset", off)
        object.__setattr__(self, "inertia_scale", s)

    def is_nominal(self, payload: Payload) -> bool:
        """True when this scenario is exactly the payload ``payload``."""
        return self.mass == payload.mass and self.com_offset == (0.0, 0.0) and self.inertia_scale == 1.0

    def key(self) -> tuple:
        return (self.mass, *self.com_offset, self.inertia_scale)

    def to_dict(self) -> dict:
        return {"mass": self.mass, "com_offset": list(self.com_offset), "inertia_scale": self.inertia_scale}


def perturbed_payload(nominal: Payload, scenario: Scenario) -> Payload:
    """The payload of ``scenario``: ``nominal`` with its mass, centre of mass and inertia changed.

    The inertia about the centre of mass is ``nominal.inertia * (mass / nominal.mass) *
    inertia_scale`` and the centre of mass ``nominal.com + (dx, dy, 0)``.  The nominal
    scenario returns ``nominal`` itself.
    """
    if scenario.is_nominal(nominal):
        return nominal
    base = nominal if scenario.mass == nominal.mass else nominal.with_mass(scenario.mass)
    inertia = base.inertia * scenario.inertia_scale if scenario.inertia_scale != 1.0 else base.inertia.copy()
    com = base.com + np.array([scenario.com_offset[0], scenario.com_offset[1], 0.0])
    return Payload(
        base.name, base.outline.copy(), base.mass, com, inertia, base.thickness, base.origin.copy(), base.source
    )


@dataclass(frozen=True)
class Uncertainty:
    """A region of payloads around a nominal one (SI units).

    Attributes
    ----------
    mass : tuple (lo, hi), optional
        Payload mass range, kg; must contain the nominal mass.  ``None``: mass known.
    com_box : tuple ((xlo, xhi), (ylo, yhi)), optional
        Centre-of-mass offset box about the nominal centre of mass, m; must contain 0.
    com_radius : float, optional
        Centre-of-mass offset disk radius about the nominal centre of mass, m (>= 0).
        At most one of ``com_box`` and ``com_radius``.
    inertia_scale : tuple (lo, hi), optional
        Range of the factor on the payload inertia; must contain 1.
    """

    mass: tuple[float, float] | None = None
    com_box: tuple[tuple[float, float], tuple[float, float]] | None = None
    com_radius: float | None = None
    inertia_scale: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.mass is not None:
            object.__setattr__(self, "mass", _interval(self.mass, "uncertainty mass", "kg", positive=True))
        if self.com_box is not None and self.com_radius is not None:
            raise ParameterError("give the centre-of-mass region as com_box or com_radius, not both")
        if self.com_box is not None:
            box = self.com_box
            if not isinstance(box, (list, tuple, np.ndarray)) or len(box) != 2:
                raise ParameterError(f"uncertainty com_box must be [[xlo, xhi], [ylo, yhi]] in metres, got {box!r}")
            bx = _interval(box[0], "uncertainty com_box x", "m")
            by = _interval(box[1], "uncertainty com_box y", "m")
            for (lo, hi), axis in ((bx, "x"), (by, "y")):
                if not lo <= 0.0 <= hi:
                    raise ParameterError(
                        f"uncertainty com_box {axis} range [{lo:g}, {hi:g}] m must contain 0 "
                        "(the offset is about the nominal centre of mass)"
                    )
            object.__setattr__(self, "com_box", (bx, by))
        if self.com_radius is not None:
            r = _finite_number(self.com_radius, "uncertainty com_radius")
            if r < 0:
                raise ParameterError(f"uncertainty com_radius must be >= 0 (m), got {self.com_radius!r}")
            object.__setattr__(self, "com_radius", r)
        if self.inertia_scale is not None:
            lo, hi = _interval(self.inertia_scale, "uncertainty inertia_scale", "factor", positive=True)
            if not lo <= 1.0 <= hi:
                raise ParameterError(f"uncertainty inertia_scale [{lo:g}, {hi:g}] must contain 1 (the nominal inertia)")
            object.__setattr__(self, "inertia_scale", (lo, hi))

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_table(cls, table: dict, source: str = "[uncertainty]") -> Uncertainty:
        """From a TOML-style table (keys :data:`UNCERTAINTY_KEYS`); unknown keys are errors."""
        if not isinstance(table, dict):
            raise PayloadFileError(f"{source} must be a table with keys {list(UNCERTAINTY_KEYS)}")
        unknown = set(table) - set(UNCERTAINTY_KEYS)
        if unknown:
            raise PayloadFileError(
                f"{source}: unknown key(s) {sorted(unknown)}; valid keys are {list(UNCERTAINTY_KEYS)}"
            )
        return cls(**{k: table[k] for k in UNCERTAINTY_KEYS if k in table})

    def check_nominal(self, payload: Payload) -> Uncertainty:
        """Raise :class:`ParameterError` unless the mass range contains ``payload.mass``; return self."""
        if self.mass is not None and not self.mass[0] <= payload.mass <= self.mass[1]:
            raise ParameterError(
                f"the uncertainty mass range [{self.mass[0]:g}, {self.mass[1]:g}] kg does not contain the "
                f"nominal payload mass {payload.mass:g} kg; set the nominal with --mass or widen the range"
            )
        return self

    def scaled(self, factor: float) -> Uncertainty:
        """The same region with the mass range scaled by ``factor`` (relative mass uncertainty kept)."""
        if self.mass is None:
            return self
        return Uncertainty(
            (self.mass[0] * factor, self.mass[1] * factor), self.com_box, self.com_radius, self.inertia_scale
        )

    # ------------------------------------------------------------------ geometry of the region
    def mass_range(self, payload: Payload) -> tuple[float, float]:
        return self.mass if self.mass is not None else (payload.mass, payload.mass)

    def inertia_range(self) -> tuple[float, float]:
        return self.inertia_scale if self.inertia_scale is not None else (1.0, 1.0)

    @property
    def is_point(self) -> bool:
        """True when the region is the nominal payload alone (every range of zero width)."""
        zero_mass = self.mass is None or self.mass[0] == self.mass[1]
        zero_com = (self.com_radius in (None, 0.0)) and (
            self.com_box is None or all(lo == hi for lo, hi in self.com_box)
        )
        zero_inertia = self.inertia_scale is None or self.inertia_scale[0] == self.inertia_scale[1]
        return zero_mass and zero_com and zero_inertia

    def com_points(self) -> list[tuple[float, float]]:
        """The "corners" of the centre-of-mass region: box corners, or points on the disk's circle."""
        if self.com_box is not None:
            (xl, xh), (yl, yh) = self.com_box
            return sorted({(x, y) for x in (xl, xh) for y in (yl, yh)})
        if self.com_radius:
            r = self.com_radius
            angles = 2 * np.pi * np.arange(DISK_DIRECTIONS) / DISK_DIRECTIONS
            return [(float(r * np.cos(a)), float(r * np.sin(a))) for a in angles]
        return [(0.0, 0.0)]

    def corners(self, payload: Payload) -> list[Scenario]:
        """Every combination of the extreme values: mass ends × com corners × inertia ends (distinct)."""
        masses = sorted(set(self.mass_range(payload)))
        scales = sorted(set(self.inertia_range()))
        out = [Scenario(m, c, s) for m in masses for c in self.com_points() for s in scales]
        return list({sc.key(): sc for sc in out}.values())

    def sample(self, payload: Payload, count: int, rng: np.random.Generator) -> list[Scenario]:
        """``count`` scenarios drawn uniformly from the region (disk: uniform in area)."""
        lo_m, hi_m = self.mass_range(payload)
        lo_s, hi_s = self.inertia_range()
        out = []
        for _ in range(int(count)):
            m = float(rng.uniform(lo_m, hi_m)) if hi_m > lo_m else lo_m
            if self.com_box is not None:
                (xl, xh), (yl, yh) = self.com_box
                c = (float(rng.uniform(xl, xh)), float(rng.uniform(yl, yh)))
            elif self.com_radius:
                rho, phi = self.com_radius * math.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
                c = (rho * math.cos(phi), rho * math.sin(phi))
            else:
                c = (0.0, 0.0)
            s = float(rng.uniform(lo_s, hi_s)) if hi_s > lo_s else lo_s
            out.append(Scenario(m, c, s))
        return out

    # Continuous coordinates of the region, for a local search over it.
    def bounds(self, payload: Payload) -> list[tuple[float, float]]:
        """Box of the search coordinates ``z = (mass, dx, dy, inertia_scale)`` (zero-width where fixed)."""
        lo_m, hi_m = self.mass_range(payload)
        if self.com_box is not None:
            (xl, xh), (yl, yh) = self.com_box
        else:
            r = self.com_radius or 0.0
            xl, xh, yl, yh = -r, r, -r, r
        return [(lo_m, hi_m), (xl, xh), (yl, yh), self.inertia_range()]

    def from_coordinates(self, z, payload: Payload) -> Scenario:
        """The scenario at search coordinates ``z`` (clipped to the box; the disk by radial projection)."""
        z = np.asarray(z, dtype=float)
        b = self.bounds(payload)
        z = np.clip(z, [lo for lo, _ in b], [hi for _, hi in b])
        dx, dy = float(z[1]), float(z[2])
        if self.com_box is None and self.com_radius:
            rho = math.hypot(dx, dy)
            if rho > self.com_radius:
                dx, dy = dx * self.com_radius / rho, dy * self.com_radius / rho
        return Scenario(float(z[0]), (dx, dy), float(z[3]))

    def to_dict(self) -> dict:
        return {
            "mass": None if self.mass is None else list(self.mass),
            "com_box": None if self.com_box is None else [list(r) for r in self.com_box],
            "com_radius": self.com_radius,
            "inertia_scale": None if self.inertia_scale is None else list(self.inertia_scale),
        }


def parse_number_list(text: str, count: int, flag: str, example: str) -> list[float]:
    """``"0.8,1.2"`` -> ``[0.8, 1.2]`` with exactly ``count`` finite numbers, else :class:`ParameterError`."""
    try:
        values = [float(v) for v in str(text).replace(" ", "").split(",") if v != ""]
    except ValueError:
        raise ParameterError(f"{flag} must be {count} comma-separated numbers like {example}; got {text!r}") from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise ParameterError(f"{flag} must be {count} finite comma-separated numbers like {example}; got {text!r}")
    return values


def load_uncertainty_table(path: str | Path) -> dict | None:
    """The ``[uncertainty]`` table of a payload TOML file (``None`` if it has none or is not TOML)."""
    path = Path(path)
    if path.suffix.lower() != ".toml" or not path.is_file():
        return None
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise PayloadFileError(f"payload file {str(path)!r} is not valid TOML: {exc}") from None
    table = data.get("uncertainty")
    if table is not None and not isinstance(table, dict):
        raise PayloadFileError(f"payload file {str(path)!r}: uncertainty must be a table [uncertainty]")
    return table
