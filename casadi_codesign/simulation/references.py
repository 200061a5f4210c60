"""References a simulated run tracks (hover, step, circle) and the options of a run."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ParameterError
from ..vehicle.rigid_body import NX
from .arguments import finite_number, vector3
from .disturbances import AddedMass, Wind
from .noise import NOMINAL_INTENSITY, intensity_matrix

__all__ = ["Circle", "Hover", "SimulationOptions", "Step"]


#: Most controller steps of one run (far beyond what fits in memory: the memory check refuses runs before).
MAX_STEPS = 1e12


@dataclass(frozen=True)
class Hover:
    """Hold a fixed position (world frame, m) with zero attitude."""

    position: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", vector3("Hover.position", self.position, "m"))

    def states(self, t: np.ndarray) -> np.ndarray:
        """Reference states at times ``t`` (s), shape (len(t), 12)."""
        ref = np.zeros((len(t), NX))
        ref[:, 0:3] = self.position
        return ref


@dataclass(frozen=True)
class Step:
    """Hover at ``start`` (m), then at ``time`` (s) the position reference jumps by ``offset`` (m)."""

    offset: tuple = (1.0, 0.0, 0.0)
    time: float = 1.0
    start: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "offset", vector3("Step.offset", self.offset, "m"))
        object.__setattr__(self, "start", vector3("Step.start", self.start, "m"))
        finite_number("Step.time", self.time, "s", 0.0)

    def states(self, t: np.ndarray) -> np.ndarray:
        ref = np.zeros((len(t), NX))
        ref[:, 0:3] = self.start
        ref[t >= self.time, 0:3] += self.offset
        return ref


@dataclass(frozen=True)
class Circle:
    r"""Horizontal circle of ``diameter`` (m) at ``height`` (m), flown at ``speed`` (m/s).

    The reference starts at :math:`(r, 0, z)` (where the vehicle starts hovering) and
    runs counter-clockwise about :math:`(0, 0, z)`; the speed ramps up linearly over
    ``ramp_time`` (s) so the reference velocity is continuous.  Reference position and
    velocity are fed to the LQR (no acceleration feedforward); yaw stays 0.
    """

    diameter: float = 2.0
    speed: float = 0.5
    height: float = 2.0
    ramp_time: float = 2.0

    def __post_init__(self) -> None:
        finite_number("Circle.diameter", self.diameter, "m", 0.0, strict=True)
        finite_number("Circle.speed", self.speed, "m/s", 0.0)
        finite_number("Circle.height", self.height, "m")
        finite_number("Circle.ramp_time", self.ramp_time, "s", 0.0)

    def states(self, t: np.ndarray) -> np.ndarray:
        r, v, tr = self.diameter / 2, self.speed, self.ramp_time
        t = np.asarray(t, dtype=float)
        if tr > 0:
            speed = v * np.clip(t / tr, 0.0, 1.0)
            arc = np.where(t < tr, v * t * t / (2 * tr), v * (tr / 2 + (t - tr)))
        else:
            speed = np.full_like(t, v)
            arc = v * t
        phi = arc / r
        ref = np.zeros((len(t), NX))
        ref[:, 0] = r * np.cos(phi)
        ref[:, 1] = r * np.sin(phi)
        ref[:, 2] = self.height
        ref[:, 3] = -speed * np.sin(phi)
        ref[:, 4] = speed * np.cos(phi)
        return ref


_REFERENCES = (Hover, Step, Circle)


@dataclass(frozen=True)
class SimulationOptions:
    """What to simulate and how (SI units).

    Attributes
    ----------
    duration : float
        Simulated time, s.
    control_period : float
        0.005 s: controller period Δ (200 Hz, zero-order hold).
    substeps : int
        RK4 steps per controller period.
    noise_intensity : float or array (6, 6)
        White-noise intensity ``W`` of the disturbance ``d``; a number ``s`` means
        ``s I``.  Units of the problem's disturbance model squared times seconds;
        default :data:`NOMINAL_INTENSITY` (the ``"physical"`` model's nominal value).
    seed : int
        Seed of ``numpy.random.default_rng`` streams (noise and gusts are independent
        streams spawned from it, so adding wind leaves the noise realisation unchanged).
    reference : Hover, Step or Circle
        Reference trajectory; the run starts at the reference state at ``t = 0``.
    wind : Wind, optional
    added_mass : AddedMass, optional
    max_attitude : float
        Roll or pitch beyond this ends the run as diverged, rad (80°).
    max_position_error : float
        Position error beyond this ends the run as diverged, m.
    chunk : int
        Controller periods integrated per CasADi call (``mapaccum``); divergence is
        detected sample by sample inside each chunk.
    mahalanobis_intensity : float
        Intensity ``s`` (``W = s I``) whose predicted rotor standard deviations measure
        the recorded distance to saturation (default :data:`NOMINAL_INTENSITY`, for
        every run, so runs with different noise are on one scale; at hover the distance
        is then the design margin divided by ``√s``).
    """

    duration: float = 15.0
    control_period: float = 0.005
    substeps: int = 1
    noise_intensity: object = NOMINAL_INTENSITY
    seed: int = 0
    reference: object = field(default_factory=Hover)
    wind: Wind | None = None
    added_mass: AddedMass | None = None
    max_attitude: float = math.radians(80.0)
    max_position_error: float = 10.0
    chunk: int = 400
    mahalanobis_intensity: float = NOMINAL_INTENSITY

    def __post_init__(self) -> None:
        finite_number("SimulationOptions.mahalanobis_intensity", self.mahalanobis_intensity, "", 0.0, strict=True)
        finite_number("SimulationOptions.duration", self.duration, "s", 0.0, strict=True)
        finite_number("SimulationOptions.control_period", self.control_period, "s", 0.0, strict=True)
        if self.duration / self.control_period > MAX_STEPS:
            raise ParameterError(
                f"a run of {self.duration:g} s at a control period of {self.control_period:g} s would take "
                f"{self.duration / self.control_period:.3g} controller steps, more than {MAX_STEPS:.0e}; "
                "shorten the duration or lengthen the control period"
            )
        if self.control_period > self.duration:
            raise ParameterError(
                f"control_period {self.control_period} s exceeds the duration {self.duration} s; "
                "shorten the period or lengthen the run"
            )
        for name in ("substeps", "chunk"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ParameterError(f"SimulationOptions.{name} must be a positive integer, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ParameterError(f"SimulationOptions.seed must be a non-negative integer, got {self.seed!r}")
        W = intensity_matrix(self.noise_intensity)
        object.__setattr__(self, "noise_intensity", W)
        if not isinstance(self.reference, _REFERENCES):
            raise ParameterError(
                f"SimulationOptions.reference must be Hover, Step or Circle, got {type(self.reference).__name__}"
            )
        if self.wind is not None and not isinstance(self.wind, Wind):
            raise ParameterError(f"SimulationOptions.wind must be a Wind or None, got {self.wind!r}")
        if self.added_mass is not None and not isinstance(self.added_mass, AddedMass):
            raise ParameterError(f"SimulationOptions.added_mass must be an AddedMass or None, got {self.added_mass!r}")
        finite_number("SimulationOptions.max_attitude", self.max_attitude, "rad", 0.0, strict=True)
        if self.max_attitude >= math.pi / 2:
            raise ParameterError(
                f"max_attitude must be below 90° (Euler angles are singular there), got {math.degrees(self.max_attitude):.1f}°"
            )
        finite_number("SimulationOptions.max_position_error", self.max_position_error, "m", 0.0, strict=True)

    @property
    def steps(self) -> int:
        """Number of controller periods."""
        return int(round(self.duration / self.control_period))

    def memory_estimate(self, n_inputs: int) -> int:
        """Bytes a run with ``n_inputs`` rotors holds at its peak (time series and noise, doubles).

        Per controller period: time, state, reference and wind samples, commanded and
        applied thrusts, the distance to saturation, and 6 noise samples per RK4 step
        (twice: the draw and its scaled copy).
        """
        per_step = 1 + 3 * NX + 3 + 3 * n_inputs + 2 + 2 * 6 * self.substeps
        return 8 * per_step * (self.steps + 1)
