"""Simulation of a designed closed loop: disturbance models, references, simulators, metrics, Monte Carlo checks.

:mod:`.simulators` runs the nonlinear rigid-body model (RK4, optional wind and added
mass) and the linear model (exact discretisation of the noise), both under the
LQR (or any) gain; scenarios and their metrics are those of the paper's experiments.
:mod:`.monte_carlo` checks the predicted covariance and saturation probability of a
design against many seeded runs.
"""

from .monte_carlo import CovarianceCheck, SaturationPrediction, covariance_check, predicted_saturation
from .simulators import (
    NOMINAL_INTENSITY,
    SCENARIOS,
    STATE_NAMES,
    AddedMass,
    Circle,
    ClosedLoop,
    Hover,
    LinearSimulation,
    SimulationOptions,
    SimulationResult,
    Step,
    Wind,
    added_mass_metrics,
    default_added_mass_position,
    intensity_matrix,
    mahalanobis_to_saturation,
    noise_factor,
    scenario_options,
    simulate,
    simulate_linear,
    step_metrics,
    tracking_metrics,
    van_loan,
)

__all__ = [
    "NOMINAL_INTENSITY",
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
    "step_metrics",
    "tracking_metrics",
    "van_loan",
]
