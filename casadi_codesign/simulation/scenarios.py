"""The paper's simulated scenarios by name: hover, wind, step, added mass, circle."""

from __future__ import annotations

import math

from ..errors import ParameterError
from ..payload.geometry import Payload
from .disturbances import AddedMass, Wind
from .noise import nominal_intensity
from .references import Circle, SimulationOptions, Step

__all__ = ["SCENARIOS", "default_added_mass_position", "scenario_options"]


#: Scenario names of :func:`scenario_options` (and of ``casadi-codesign simulate``).
SCENARIOS = ("hover", "wind", "step", "added-mass", "circle")
_DEFAULT_DURATION = {"hover": 60.0, "wind": 60.0, "step": 10.0, "added-mass": 12.0}


def default_added_mass_position(payload: Payload) -> tuple[float, float, float]:
    """Two thirds of the way from ``O`` to the outline along 45°, 2 cm under the panel (m)."""
    from ..payload.geometry import ray_exit_distance

    r = float(ray_exit_distance(math.pi / 4, payload.outline)[0]) * 2.0 / 3.0
    c = r / math.sqrt(2.0)
    return (c, c, -(payload.thickness / 2 + 0.02))


def scenario_options(
    name: str,
    evaluation,
    *,
    duration: float | None = None,
    seed: int = 0,
    noise_intensity=None,
    control_period: float = 0.005,
    wind: Wind | None = None,
    step_offset=(1.0, 0.0, 0.0),
    step_time: float = 1.0,
    added_mass: float | None = None,
    added_mass_fraction: float = 0.10,
    added_mass_position=None,
    added_mass_time: float = 2.0,
    circle: Circle | None = None,
) -> SimulationOptions:
    """Options of a named scenario: ``hover``, ``wind`` (1 m/s plus gusts), ``step`` (1 m in x),
    ``added-mass`` (``added_mass`` kg, default ``added_mass_fraction`` of the total mass) or
    ``circle`` (2 m diameter, 0.5 m/s, z = 2 m; default duration one lap plus the ramp).
    ``noise_intensity`` defaults to :func:`nominal_intensity` of the problem's disturbance model,
    which also sets the Mahalanobis scale of the records."""
    if name not in SCENARIOS:
        raise ParameterError(f"unknown scenario {name!r}; scenarios are {', '.join(SCENARIOS)}")
    nominal = nominal_intensity(evaluation.problem.disturbance)
    if noise_intensity is None:
        noise_intensity = nominal
    kw = dict(seed=seed, noise_intensity=noise_intensity, control_period=control_period, mahalanobis_intensity=nominal)
    if name == "wind":
        kw["wind"] = wind or Wind()
    elif wind is not None:
        kw["wind"] = wind
    if name == "step":
        kw["reference"] = Step(offset=step_offset, time=step_time)
    if name == "added-mass":
        mass = added_mass if added_mass is not None else added_mass_fraction * evaluation.mass
        pos = (
            added_mass_position
            if added_mass_position is not None
            else default_added_mass_position(evaluation.problem.payload)
        )
        kw["added_mass"] = AddedMass(mass=mass, position=pos, time=added_mass_time)
    if name == "circle":
        c = circle or Circle()
        kw["reference"] = c
        lap = math.pi * c.diameter / c.speed if c.speed > 0 else 10.0
        default = lap + c.ramp_time / 2 + 2.0
    else:
        default = _DEFAULT_DURATION[name]
    return SimulationOptions(duration=default if duration is None else duration, **kw)
