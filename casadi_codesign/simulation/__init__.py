"""Simulation of a designed closed loop: disturbance models, references, simulators, metrics, Monte Carlo checks.

:mod:`.disturbances` models wind (through drag) and a mass added in flight; :mod:`.actuators` the motor
lag, command delay and state-estimate noise of real vehicles (off by default);
:mod:`.references` the tracked references and the options of a run; :mod:`.noise` the
white-noise intensity and its exact discretisation; :mod:`.simulators` runs the
nonlinear rigid-body model (RK4) and the linear model under the LQR (or any) gain;
:mod:`.scenarios` and :mod:`.metrics` are the paper's experiments and their numbers;
:mod:`.monte_carlo` checks the predicted covariance and saturation probability of a
design against many seeded runs.
"""

from .actuators import TYPICAL_ESTIMATE_NOISE, ActuatorDynamics
from .disturbances import AIR_DENSITY, AddedMass, Wind
from .metrics import added_mass_metrics, steady_offset, step_metrics, tracking_metrics
from .monte_carlo import CovarianceCheck, SaturationPrediction, covariance_check, predicted_saturation
from .noise import (
    NOMINAL_INTENSITY,
    NOMINAL_INTENSITY_UNIT,
    intensity_matrix,
    mahalanobis_to_saturation,
    noise_factor,
    nominal_intensity,
    van_loan,
)
from .references import Circle, Hover, SimulationOptions, Step
from .scenarios import SCENARIOS, default_added_mass_position, scenario_options
from .simulators import RMSE_CHANNELS, ClosedLoop, LinearSimulation, SimulationResult, simulate, simulate_linear

__all__ = [
    "AIR_DENSITY",
    "TYPICAL_ESTIMATE_NOISE",
    "ActuatorDynamics",
    "NOMINAL_INTENSITY",
    "NOMINAL_INTENSITY_UNIT",
    "nominal_intensity",
    "RMSE_CHANNELS",
    "SCENARIOS",
    "STATE_NAMES",
    "AddedMass",
    "Circle",
    "ClosedLoop",
    "CovarianceCheck",
    "Hover",
    "LinearSimulation",
    "SaturationPrediction",
    "SimulationOptions",
    "SimulationResult",
    "Step",
    "Wind",
    "added_mass_metrics",
    "covariance_check",
    "default_added_mass_position",
    "intensity_matrix",
    "mahalanobis_to_saturation",
    "noise_factor",
    "predicted_saturation",
    "scenario_options",
    "simulate",
    "simulate_linear",
    "steady_offset",
    "step_metrics",
    "tracking_metrics",
    "van_loan",
]
