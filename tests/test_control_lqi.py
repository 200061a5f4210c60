"""Integral action (LQI): analytic gains, zero steady offset under constant disturbances."""

import numpy as np
import pytest

from casadi_codesign import Problem, RiccatiError, load_payload
from casadi_codesign.control import INTEGRATED_STATES, lqi, lqi_design_gain
from casadi_codesign.errors import ParameterError
from casadi_codesign.simulation import ClosedLoop, added_mass_metrics, scenario_options, steady_offset


def test_scalar_lqi_matches_the_double_integrator_closed_form():
    # x' = u with xi' = x is the double integrator (position xi, velocity x): with
    # Q = diag(q, qi), R = 1 the LQR gain is [sqrt(q + 2 sqrt(qi)), sqrt(qi)].
    q, qi = 3.0, 4.0
    sol = lqi(np.zeros((1, 1)), np.ones((1, 1)), np.array([[q]]), np.eye(1), np.array([[qi]]), integrated=(0,))
    assert sol.K_state[0, 0] == pytest.approx(np.sqrt(q + 2 * np.sqrt(qi)), rel=1e-12)
    assert sol.K_integral[0, 0] == pytest.approx(np.sqrt(qi), rel=1e-12)
    assert sol.residual() < 1e-12


def test_lqi_rejects_a_wrong_integral_weight_shape():
    with pytest.raises(RiccatiError, match="Qi must be 1x1"):
        lqi(np.zeros((1, 1)), np.ones((1, 1)), np.eye(1), np.eye(1), np.eye(2), integrated=(0,))


@pytest.fixture(scope="module")
def panel_a():
    payload, n = load_payload("panel-a")
    problem = Problem(payload, n, disturbance="physical")
    return problem.evaluate(np.radians([45.0, 135.0, 225.0, 315.0]))


def test_linear_steady_state_under_a_constant_wrench(panel_a):
    ev = panel_a
    d = np.array([0.3, -0.2, 0.5, 0.01, -0.02, 0.03])
    # LQR: x_ss = -(A - B K)^-1 B_d d, a non-zero position and yaw offset.
    x_lqr = -np.linalg.solve(ev.A - ev.B @ ev.K, ev.Bd @ d)
    assert np.min(np.abs(x_lqr[list(INTEGRATED_STATES)])) > 1e-3
    sol = lqi_design_gain(ev)
    xa = sol.steady_state(ev.Bd, d)
    # The residual of the augmented steady-state equation is zero, and the integrated
    # states are zero: the integrators' derivative E x must vanish at steady state.
    aug = sol.augmented
    Bda = np.vstack([ev.Bd, np.zeros((4, 6))])
    assert np.linalg.norm((aug.A - aug.B @ aug.K) @ xa + Bda @ d) < 1e-10 * np.linalg.norm(Bda @ d)
    assert np.max(np.abs(xa[list(INTEGRATED_STATES)])) < 1e-10 * np.max(np.abs(x_lqr))


def test_lqi_removes_the_offset_of_an_added_weight(panel_a):
    # A mass attached at O on the symmetric panel adds a constant downward force
    # dm g without a torque.  The LQR settles where the rotors carry it,
    # sum_k K[k, z] * z_ss = -dm g: exact in the nonlinear model because nothing depends
    # on z.  The LQI must bring z back to the set point.
    ev = panel_a
    opts = scenario_options("added-mass", ev, duration=25.0, noise_intensity=0.0, added_mass_position=(0, 0, 0))
    dm = opts.added_mass.mass
    expected = -dm * 9.81 / ev.K[:, 2].sum()
    lqr_run = ClosedLoop(ev).run(opts)
    z_lqr = steady_offset(lqr_run)["steady_offset_xyz"][2]
    assert z_lqr == pytest.approx(expected, rel=1e-6)
    lqi_run = ClosedLoop(ev, integral=lqi_design_gain(ev)).run(opts)
    assert lqi_run.controller == "lqi"
    m = added_mass_metrics(lqi_run)
    assert m["steady_offset"] < 1e-3 * abs(expected)
    assert m["peak_position_deviation"] < abs(expected)


def test_lqi_design_gain_rejects_a_bad_weight(panel_a):
    with pytest.raises(ParameterError, match="integral weight"):
        lqi_design_gain(panel_a, 0.0)


def test_rmse_without_the_mean_offset(panel_a):
    opts = scenario_options("wind", panel_a, duration=6.0, seed=3)
    r = ClosedLoop(panel_a).run(opts)
    full, about = r.rmse(), r.rmse(remove_mean=True)
    e = r.error
    for name, i in (("x", 0), ("yaw", 8)):
        # RMSE² = variance + mean² (population moments).
        assert full[name] ** 2 == pytest.approx(about[name] ** 2 + e[:, i].mean() ** 2, rel=1e-9)
