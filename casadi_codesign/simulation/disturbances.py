"""Disturbances of a simulated run besides the white noise: wind through drag, and a point mass added in flight."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..payload.geometry import Payload
from .arguments import finite_number, vector3

__all__ = ["AIR_DENSITY", "AddedMass", "Wind"]

#: Standard air density at sea level and 15 °C, kg/m³ (ISA).
AIR_DENSITY = 1.225


@dataclass(frozen=True)
class Wind:
    r"""Mean horizontal wind plus gusts, acting as drag on the payload, the modules and the rotors.

    Wind velocity (world frame): :math:`v_w(t) = s\,[\cos\psi_w, \sin\psi_w, 0] + g(t)`, with
    each gust component a Gauss–Markov process :math:`\dot g = -g/\tau + \sigma\sqrt{2/\tau}\,\xi`
    (stationary standard deviation ``gust_std``, correlation time ``gust_time_constant``),
    sampled exactly at the controller rate and held in between.

    Drag at a point ``r`` of the body (body frame, from ``O``) uses the relative air
    velocity :math:`v_r = R^T v_w - (R^T \dot p + \omega \times r)` in body axes:

    * **bluff-body drag** on the payload (at ``O``) and on each module frame (at its
      centre), per body axis: :math:`F_i = \tfrac12 \rho C_d A_i |v_{r,i}| v_{r,i}`;
    * **rotor drag** (blade flapping and induced drag) at each rotor ``k``, in the rotor
      plane: :math:`F_k = c_r\, u_k\, [v_{r,x}, v_{r,y}, 0]`, proportional to the rotor's
      applied thrust :math:`u_k`.

    The payload areas are its side areas (thickness × extent of the outline along the
    other horizontal axis) and its plan area.

    Attributes
    ----------
    speed : float
        Mean wind speed, m/s (the paper's experiment: 1 m/s).
    direction : float
        Direction the wind blows towards, rad from world ``x`` (0: along ``+x``).
    gust_std : float
        0.3 m/s: gust standard deviation per axis.  Estimate: a fan-driven indoor flow
        of 1 m/s has a turbulence intensity of tens of percent.
    gust_time_constant : float
        0.5 s: gust correlation time.  Estimate: a 0.5 m eddy advected at 1 m/s.
    air_density : float
        1.225 kg/m³ (ISA sea level).
    payload_drag_coefficient : float
        1.17: flat plate normal to the flow (Hoerner, *Fluid-Dynamic Drag*, 1965, ch. 3),
        used for every axis of the payload.
    module_drag_coefficient : float
        1.0: bluff body.  Estimate.
    module_side_area : float
        0.012 m²: side area of a module (330 mm frame of about 35 mm profile plus
        battery).  Estimate.
    module_top_area : float
        0.05 m²: plan area of a module frame (arms, body, battery, not the rotor
        disks).  Estimate.
    rotor_drag : float
        0.04 s/m: rotor drag per newton of thrust per m/s of airspeed.  Estimate from the
        lumped linear drag of small quadrotors, 0.3–0.5 m/s² per m/s at hover
        (Faessler, Franchi, Scaramuzza, RA-L 2018, "Differential flatness of quadrotor
        dynamics subject to rotor drag"): a coefficient ``d`` (1/s) at hover thrust
        ``m g`` is ``c_r = d/g``, 0.4/9.81 ≈ 0.04 s/m.
    """

    speed: float = 1.0
    direction: float = 0.0
    gust_std: float = 0.3
    gust_time_constant: float = 0.5
    air_density: float = AIR_DENSITY
    payload_drag_coefficient: float = 1.17
    module_drag_coefficient: float = 1.0
    module_side_area: float = 0.012
    module_top_area: float = 0.05
    rotor_drag: float = 0.04

    def __post_init__(self) -> None:
        finite_number("Wind.speed", self.speed, "m/s", 0.0)
        finite_number("Wind.direction", self.direction, "rad")
        finite_number("Wind.gust_std", self.gust_std, "m/s", 0.0)
        finite_number("Wind.gust_time_constant", self.gust_time_constant, "s", 0.0, strict=True)
        finite_number("Wind.air_density", self.air_density, "kg/m³", 0.0)
        for name in ("payload_drag_coefficient", "module_drag_coefficient"):
            finite_number(f"Wind.{name}", getattr(self, name), "dimensionless", 0.0)
        for name in ("module_side_area", "module_top_area"):
            finite_number(f"Wind.{name}", getattr(self, name), "m²", 0.0)
        finite_number("Wind.rotor_drag", self.rotor_drag, "s/m", 0.0)

    def mean_velocity(self) -> np.ndarray:
        """Mean wind velocity in the world frame, m/s."""
        return self.speed * np.array([math.cos(self.direction), math.sin(self.direction), 0.0])

    def sample(self, n: int, period: float, rng: np.random.Generator) -> np.ndarray:
        """Wind velocity at ``n`` controller instants ``period`` apart, shape (n, 3), m/s.

        The gust process starts in its stationary distribution and is sampled exactly:
        :math:`g_{k+1} = a g_k + \\sigma\\sqrt{1-a^2}\\,\\xi_k`, :math:`a = e^{-\\Delta/\\tau}`.
        """
        from scipy.signal import lfilter

        a = math.exp(-period / self.gust_time_constant)
        xi = rng.standard_normal((n, 3))
        b = self.gust_std * math.sqrt(1.0 - a * a)
        if b == 0.0:  # no gusts
            return np.tile(self.mean_velocity(), (n, 1))
        xi[0] *= self.gust_std / b  # so that g_0 = gust_std * xi_0 (stationary start)
        g = lfilter([b], [1.0, -a], xi, axis=0)
        return self.mean_velocity() + g


@dataclass(frozen=True)
class AddedMass:
    """A point mass attached to the payload during flight.

    Attributes
    ----------
    mass : float
        Added mass, kg (the paper: about 10 % of the total on panel A, 7 % on B).
    position : tuple of 3 floats
        Where it is attached, payload frame (origin ``O``), m; negative ``z`` is below
        the mid-plane.
    time : float
        Attachment instant, s (rounded up to the next controller instant).
    """

    mass: float
    position: tuple = (0.0, 0.0, 0.0)
    time: float = 2.0

    def __post_init__(self) -> None:
        finite_number("AddedMass.mass", self.mass, "kg", 0.0, strict=True)
        object.__setattr__(self, "position", vector3("AddedMass.position", self.position, "m"))
        finite_number("AddedMass.time", self.time, "s", 0.0)

    def payload_with_mass(self, payload: Payload) -> Payload:
        """The payload with the point mass: new mass, centre of mass, inertia (parallel axes)."""
        m0, m1 = payload.mass, self.mass
        r1 = np.asarray(self.position)
        mass = m0 + m1
        com = (m0 * payload.com + m1 * r1) / mass

        def parallel(m, d):
            return m * (d @ d * np.eye(3) - np.outer(d, d))

        inertia = payload.inertia + parallel(m0, payload.com - com) + parallel(m1, r1 - com)
        return Payload(
            f"{payload.name}+{m1:g}kg",
            payload.outline.copy(),
            mass,
            com,
            inertia,
            payload.thickness,
            payload.origin.copy(),
            payload.source,
            payload.cleaning,
        )
