"""The robust IPOPT epigraph: scenario derivatives, zero-width region, worst case against the nominal optimum."""

import math

import numpy as np
import pytest

from casadi_codesign.cost.robust import ScenarioEvaluator
from casadi_codesign.payload.uncertainty import Scenario, Uncertainty

MASS_20 = 0.2  # ±20 % mass
COM_R = 0.05  # 5 cm centre-of-mass radius


def _region(payload, width=MASS_20, radius=COM_R, **kw):
    return Uncertainty(mass=((1 - width) * payload.mass, (1 + width) * payload.mass), com_radius=radius, **kw)


@pytest.mark.parametrize("gain", ["fixed", "rescheduled"])
def test_scenario_margin_gradients_match_finite_differences(panel_problems, gain):
    """The epigraph's rows (slack, σ per scenario) and the margin: exact Jacobians against central differences."""
    prob = panel_problems["panel-b"]
    unc = _region(prob.payload, inertia_scale=(0.8, 1.3))
    evaluator = ScenarioEvaluator(prob, unc, gain)
    sc = Scenario(1.15 * prob.payload.mass, (0.03, -0.04), 1.2)
    theta = prob.evenly_spaced() + 0.3
    engine = evaluator.sensitivity(sc)
    s = engine(theta)
    # The engine's value is the evaluator's (independent path: lstsq hover, scipy Lyapunov) to round-off.
    values = evaluator.evaluate(theta, sc)
    assert abs(s.margin - values.margin) <= 1e-11 * abs(values.margin)
    h = 1e-6
    fd_slack, fd_sigma, fd_margin = np.zeros_like(s.dslack), np.zeros_like(s.dsigma), np.zeros(theta.size)
    for i in range(theta.size):
        e = np.zeros(theta.size)
        e[i] = h
        plus, minus = engine(theta + e), engine(theta - e)
        fd_slack[:, i] = (plus.slack - minus.slack) / (2 * h)
        fd_sigma[:, i] = (plus.sigma - minus.sigma) / (2 * h)
        fd_margin[i] = (evaluator.evaluate(theta + e, sc).margin - evaluator.evaluate(theta - e, sc).margin) / (2 * h)
    np.testing.assert_allclose(s.dslack, fd_slack, atol=1e-7 * np.max(np.abs(s.dslack)))
    np.testing.assert_allclose(s.dsigma, fd_sigma, atol=1e-6 * np.max(np.abs(s.dsigma)))
    # The margin's gradient (one binding facet here) against differences of the values path.
    np.testing.assert_allclose(s.margin_gradient, fd_margin, atol=1e-6 * np.max(np.abs(fd_margin)))


def test_fixed_gain_scenario_rows_are_zero_at_an_unstable_scenario(panel_problems):
    """A scenario the nominal gain cannot stabilize has no derivative engine value: a package error."""
    from casadi_codesign.errors import RiccatiError

    prob = panel_problems["panel-b"]
    evaluator = ScenarioEvaluator(prob, Uncertainty(inertia_scale=(1.0, 100.0)), "fixed")
    sc = Scenario(prob.payload.mass, (0.0, 0.0), 100.0)
    assert evaluator.evaluate(prob.evenly_spaced(), sc).margin == -math.inf
    with pytest.raises(RiccatiError, match="does not stabilize"):
        evaluator.sensitivity(sc)(prob.evenly_spaced())
