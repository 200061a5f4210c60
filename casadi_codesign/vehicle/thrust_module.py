"""The thrust module: one quadcopter bolted to the payload.

Defaults follow Table I of the paper (Bosio et al., "Automated layout and control
co-design of robust multi-UAV transportation systems"); numbers the paper does not
give are estimates, and each attribute says which is which.

Module frame: origin at the module centre, ``x``/``y`` in the payload mid-plane,
``z`` up.  Rotors sit in an X at ``yaw + 45° + j·90°`` (j = 0..3), ``arm_length``
from the centre.  Rotor ``j`` has yaw reaction sign ``spin[j]``: a rotor with
spin ``+1`` produces a body torque ``+yaw_drag * thrust`` about ``+z`` (it turns
clockwise seen from above).  Alternating signs around the X are what a quadcopter
needs to control yaw.

Orientation relative to the payload (``orientation``):

``"aligned"`` (default)
    Module axes parallel to the payload axes, rotated by ``yaw_offset``.  Bolting
    the frames square to a panel is how the paper's modules are mounted.
``"radial"``
    Module ``x`` axis along the attachment ray, plus ``yaw_offset``: the module
    turns with :math:`\\theta_i` (continuous in :math:`\\theta_i`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import ParameterError

__all__ = ["ThrustModule", "GRAVITY", "ORIENTATIONS"]

#: Standard gravity, m/s² (the paper's g = [0, 0, -9.81]).
GRAVITY = 9.81

#: Orientations of a module frame relative to the payload (see ``ThrustModule.orientation``).
ORIENTATIONS = ("aligned", "radial")


@dataclass(frozen=True)
class ThrustModule:
    """Parameters of one quadcopter thrust module (SI units).

    Attributes
    ----------
    frame_mass : float
        0.525 kg: quadcopter frame with motors, ESCs and electronics (paper, Table I).
    battery_mass : float
        0.437 kg: 5300 mAh battery (paper, Table I and Sec. IV).
    arm_length : float
        0.165 m: motor-to-centre distance, half the 330 mm motor-to-motor size
        (paper, Table I).
    propeller_diameter : float
        0.203 m: 8-inch propellers (paper, Table I).  Used for drawing and, in
        spacing checks, for the rotor footprint.
    thrust_min : float
        0.0 N: lower thrust limit :math:`u_l` per rotor.  Estimate: fixed-pitch
        rotors cannot push down; idle thrust is neglected.
    thrust_max : float
        4.32 N: upper thrust limit :math:`u_h` per rotor.  Derived from the paper's
        "about 0.8 kg external payload per quadcopter" (Sec. IV): four rotors at full
        thrust lift the module plus 0.8 kg, ``(0.962 + 0.8) kg * 9.81 m/s² / 4``.
    yaw_drag : float
        0.016 m: rotor torque-to-thrust ratio :math:`\\kappa` (reaction torque =
        ``kappa * thrust``).  Estimate: typical ratio of torque to thrust
        coefficients of 8-inch propellers (the paper gives none).
    inertia : tuple of 3 floats
        (0.0065, 0.0065, 0.012) kg·m²: principal inertia of the module about its
        centre, module axes.  Estimate: four 60 g motors at 0.165 m on the X plus
        battery and frame.
    orientation : {"aligned", "radial"}
        How the module frame is turned relative to the payload (module docstring).
    yaw_offset : float
        0.0 rad: extra yaw of the module frame.
    spin : tuple of 4 ints
        (+1, -1, +1, -1): yaw reaction signs of rotors at 45°, 135°, 225°, 315°.
    mount_height : float
        0.0 m: height of the module centre above the payload mid-plane.
    rod_length : float
        0.20 m: length of the rigid rod from the attachment point on the payload
        outline to the module centre, along the attachment ray (away from ``O``).
        Estimate from the paper's overall system size of about 1.5 m with a
        0.45 m panel.
    """

    frame_mass: float = 0.525
    battery_mass: float = 0.437
    arm_length: float = 0.165
    propeller_diameter: float = 0.203
    thrust_min: float = 0.0
    thrust_max: float = 4.32
    yaw_drag: float = 0.016
    inertia: tuple[float, float, float] = (0.0065, 0.0065, 0.012)
    orientation: str = "aligned"
    yaw_offset: float = 0.0
    spin: tuple[int, int, int, int] = (1, -1, 1, -1)
    mount_height: float = 0.0
    rod_length: float = 0.20

    def __post_init__(self) -> None:
        for name, unit in (
            ("frame_mass", "kg"),
            ("arm_length", "m"),
            ("propeller_diameter", "m"),
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ParameterError(f"ThrustModule.{name} must be positive ({unit}), got {value!r}")
        for name, unit in (("battery_mass", "kg"), ("rod_length", "m"), ("yaw_drag", "m")):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ParameterError(f"ThrustModule.{name} must be non-negative ({unit}), got {value!r}")
        for name in ("thrust_min", "thrust_max", "yaw_offset", "mount_height"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ParameterError(f"ThrustModule.{name} must be a finite number, got {value!r}")
        if self.thrust_min >= self.thrust_max:
            raise ParameterError(
                f"thrust limits must satisfy thrust_min < thrust_max; got u_l={self.thrust_min} N "
                f">= u_h={self.thrust_max} N: raise thrust_max or lower thrust_min"
            )
        if self.thrust_min < 0:
            raise ParameterError(
                f"thrust_min must be >= 0 N (rotors cannot push down), got {self.thrust_min}"
            )
        inertia = tuple(float(v) for v in self.inertia)
        if len(inertia) != 3 or min(inertia) <= 0 or not all(map(math.isfinite, inertia)):
            raise ParameterError(
                f"ThrustModule.inertia must be three positive principal inertias (kg·m²), got {self.inertia!r}"
            )
        object.__setattr__(self, "inertia", inertia)
        if self.orientation not in ORIENTATIONS:
            raise ParameterError(
                f"ThrustModule.orientation must be one of {ORIENTATIONS}, got {self.orientation!r}"
            )
        spin = tuple(int(s) for s in self.spin)
        if len(spin) != 4 or any(s not in (-1, 1) for s in spin) or sum(spin) != 0:
            raise ParameterError(
                f"ThrustModule.spin must be four signs (+1/-1), two of each, got {self.spin!r}"
            )
        object.__setattr__(self, "spin", spin)

    @property
    def mass(self) -> float:
        """Module mass (frame plus battery), kg."""
        return self.frame_mass + self.battery_mass

    @property
    def rotor_angles(self) -> np.ndarray:
        """Rotor angles in the module frame, rad: 45°, 135°, 225°, 315°."""
        return np.pi / 4 + np.arange(4) * np.pi / 2

    @property
    def footprint_radius(self) -> float:
        """Radius of the circle covering the rotor disks, m (arm + propeller radius)."""
        return self.arm_length + self.propeller_diameter / 2

    def describe(self) -> dict:
        d = asdict(self)
        d["mass"] = self.mass
        return d
