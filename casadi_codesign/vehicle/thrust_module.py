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

``"radial"`` (default)
    Module ``x`` axis along its rod (:mod:`.mount`: square to the edge with the default
    ``"normal"`` mount, along the attachment ray with the ``"ray"`` mount), plus
    ``yaw_offset``: the module turns with its rod (continuous in :math:`\\theta_i`), so
    two rotors always point away from the payload and two back towards it at ±45° from
    the rod.
``"aligned"``
    Module axes parallel to the payload axes, rotated by ``yaw_offset``.  The paper
    does not say how its modules are mounted; without keep-out constraints the two
    orientations give optima within 0.1° of each other on the presets.  With them
    they differ: at a convex corner an aligned X points one rotor straight back at
    the corner, which then needs a rod of at least arm + propeller radius + gap
    (0.2865 m) along the diagonal, while a radial X clears the same corner with the
    straight-edge rod (see ``rod_length``).  ``"radial"`` is the default because with
    it, and the default ``"normal"`` mount, every angle is buildable for one module on
    a convex outline (:mod:`.mount`).

Mount (``mount``): where the module centre goes for an angle :math:`\\theta_i`
(:mod:`.mount`).  ``"normal"`` (default): on the payload's outer parallel curve at the
rod length, the rod square to the edge (or, at a convex corner, from the vertex);
``"ray"``: the rod along the ray from ``O``, ``rod_length`` beyond the outline.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import ParameterError
from .mount import MOUNTS

__all__ = ["ThrustModule", "GRAVITY", "ORIENTATIONS", "rotor_label"]


def rotor_label(k: int) -> str:
    """``"module 3 rotor 2"`` for the 0-based rotor index ``k`` (rotor ``k`` is rotor ``k % 4`` of module ``k // 4``).

    People see modules and rotors numbered from 1 (text, plots, legends); JSON keeps
    0-based indices in keys named ``*_index``.
    """
    k = int(k)
    return f"module {k // 4 + 1} rotor {k % 4 + 1}"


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
        0.203 m: 8-inch propellers (paper, Table I).  The rotor disks of the keep-out
        geometry (:mod:`.keepout`) have this diameter.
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
    orientation : {"radial", "aligned"}
        ``"radial"``: how the module frame is turned relative to the payload (module
        docstring says why radial is the default).
    yaw_offset : float
        0.0 rad: extra yaw of the module frame.
    spin : tuple of 4 ints
        (+1, -1, +1, -1): yaw reaction signs of rotors at 45°, 135°, 225°, 315°.
    mount_height : float
        0.0 m: height of the module centre above the payload mid-plane.
    rod_length : float
        0.25 m: length of the rigid rod from the attachment point on the payload
        outline to the module centre (square to the edge with the ``"normal"`` mount,
        along the attachment ray with ``"ray"``).  Derived from the module geometry: a
        module mounted square to a straight edge has its two inner rotor axes
        ``arm_length·cos 45°`` = 0.1167 m nearer the edge than its centre, so its rotor
        disks clear the edge by ``rotor_gap`` when the rod is at least
        ``arm_length·cos 45° + propeller radius + rotor_gap`` = 0.1167 + 0.1015 + 0.02
        = 0.2382 m (:meth:`straight_edge_rod`); rounded up to 0.25 m (with the ``"ray"``
        mount a module a few degrees off the edge normal is only ``rod·cos φ`` from the
        edge and still clears: about ±5° on the presets' 0.45 m edges).  The paper's
        overall system size (about 1.5 m with a 0.45 m panel) is consistent with it.
    mount : {"normal", "ray"}
        ``"normal"``: where the module centre goes for an angle (module docstring,
        :mod:`.mount`).
    rotor_gap : float
        0.02 m: least plan-view distance kept between a propeller disk (or the hub)
        and the payload outline, and added to the distance between module footprints.
        Estimate (the paper gives none): room for blade flex and mounting tolerance,
        about 20 % of the propeller radius; keeps the downwash off the payload's edge.
    """

    frame_mass: float = 0.525
    battery_mass: float = 0.437
    arm_length: float = 0.165
    propeller_diameter: float = 0.203
    thrust_min: float = 0.0
    thrust_max: float = 4.32
    yaw_drag: float = 0.016
    inertia: tuple[float, float, float] = (0.0065, 0.0065, 0.012)
    orientation: str = "radial"
    yaw_offset: float = 0.0
    spin: tuple[int, int, int, int] = (1, -1, 1, -1)
    mount_height: float = 0.0
    rod_length: float = 0.25
    rotor_gap: float = 0.02
    mount: str = "normal"

    def __post_init__(self) -> None:
        for name, unit in (
            ("frame_mass", "kg"),
            ("arm_length", "m"),
            ("propeller_diameter", "m"),
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ParameterError(f"ThrustModule.{name} must be positive ({unit}), got {value!r}")
        for name, unit in (("battery_mass", "kg"), ("rod_length", "m"), ("yaw_drag", "m"), ("rotor_gap", "m")):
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
            raise ParameterError(f"thrust_min must be >= 0 N (rotors cannot push down), got {self.thrust_min}")
        inertia = tuple(float(v) for v in self.inertia)
        if len(inertia) != 3 or min(inertia) <= 0 or not all(map(math.isfinite, inertia)):
            raise ParameterError(
                f"ThrustModule.inertia must be three positive principal inertias (kg·m²), got {self.inertia!r}"
            )
        object.__setattr__(self, "inertia", inertia)
        if self.orientation not in ORIENTATIONS:
            raise ParameterError(f"ThrustModule.orientation must be one of {ORIENTATIONS}, got {self.orientation!r}")
        if self.mount not in MOUNTS:
            raise ParameterError(
                f"ThrustModule.mount must be one of {MOUNTS}, got {self.mount!r}: normal (rod square to the "
                "payload's edge) or ray (rod along the ray from the payload's centroid)"
            )
        spin = tuple(int(s) for s in self.spin)
        if len(spin) != 4 or any(s not in (-1, 1) for s in spin) or sum(spin) != 0:
            raise ParameterError(f"ThrustModule.spin must be four signs (+1/-1), two of each, got {self.spin!r}")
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
    def propeller_radius(self) -> float:
        """Propeller (rotor disk) radius, m."""
        return self.propeller_diameter / 2

    @property
    def footprint_radius(self) -> float:
        """Radius of the circle covering the rotor disks, m (arm + propeller radius)."""
        return self.arm_length + self.propeller_diameter / 2

    @property
    def hub_radius(self) -> float:
        """Radius of the frame body in the keep-out geometry, m: ``max(0, arm − propeller radius)``.

        Chosen so that the hub and each rotor disk together cover that arm (:mod:`.keepout`).
        """
        return max(0.0, self.arm_length - self.propeller_diameter / 2)

    def straight_edge_rod(self) -> float:
        """Least rod (m) with which a module square to a straight edge keeps ``rotor_gap`` from it.

        ``arm_length·cos 45° + propeller radius + rotor_gap`` for the X rotor pattern
        (``yaw_offset`` 0): the nearest rotor axes are ``arm_length·cos 45°`` closer to
        the edge than the module centre.
        """
        inner = self.arm_length * max(abs(math.cos(a + self.yaw_offset)) for a in self.rotor_angles)
        return max(inner + self.propeller_radius, self.hub_radius) + self.rotor_gap

    def describe(self) -> dict:
        d = asdict(self)
        d["mass"] = self.mass
        return d
