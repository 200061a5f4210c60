"""Simulation plots name the rotor that saturates and the conditions of the run."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from casadi_codesign.plots.simulation import run_conditions, saturating_rotor
from casadi_codesign.simulation import AddedMass, SimulationOptions, Wind


def _fake(u, u_min=0.0, u_max=4.0):
    return SimpleNamespace(thrust_command=np.asarray(u, dtype=float), u_min=u_min, u_max=u_max)


def test_saturating_rotor_is_the_one_outside_its_limits_most_often():
    t = np.linspace(0, 1, 101)
    u = np.full((t.size, 8), 2.0)
    u[:, 5] = 3.0 + 2.0 * np.sin(2 * np.pi * t)  # above 4 N for a third of the steps
    u[:10, 2] = -0.5  # below 0 N for 10 steps
    k, frac, _ = saturating_rotor(_fake(u))
    assert k == 5 and frac == np.mean(u[:, 5] > 4.0)
    # no rotor leaves the box: the one closest to a limit, with its least distance
    u = np.full((5, 4), 2.0)
    u[3, 1] = 3.9
    u[2, 3] = 0.3
    assert saturating_rotor(_fake(u)) == (1, 0.0, 4.0 - 3.9)


def test_run_conditions_name_wind_noise_and_added_mass():
    opts = SimulationOptions(
        noise_intensity=0.02 * np.eye(6),
        wind=Wind(speed=1.5, direction=math.pi / 2),
        added_mass=AddedMass(mass=0.4, time=3.0),
    )
    text = run_conditions(SimpleNamespace(options=opts))
    assert "wind 1.5 m/s toward 90°" in text and "W = 0.02·I" in text and "0.4 kg added at t = 3 s" in text
    assert run_conditions(SimpleNamespace(options=SimulationOptions(noise_intensity=0.0))) == "no wind, no noise"
