"""``casadi_codesign.simulation.actuators``: motor lag, command delay and estimate noise in the nonlinear loop.

The lag is checked against the analytic first-order response, the delay by the onset of the response, and the
default (no lags) against the lagged path with every lag at zero, which must give the same states bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from casadi_codesign import Problem, load_payload
from casadi_codesign.control.lqr import lqi_design_gain
from casadi_codesign.errors import ParameterError
from casadi_codesign.simulation import ActuatorDynamics, ClosedLoop, scenario_options
from casadi_codesign.simulation.actuators import motor_thrust


@pytest.fixture(scope="module")
def panel_a():
    payload, n = load_payload("panel-a")
    return Problem(payload, n).evaluate(np.radians([45.0, 135.0, 225.0, 315.0]))


def _onset(run, ubar, tol=1e-9) -> float:
    """First instant at which a rotor's applied thrust leaves the hover thrust."""
    moved = np.any(np.abs(run.thrust_applied - ubar) > tol, axis=1)
    assert moved.any()
    return float(run.time[np.argmax(moved)])


def test_held_setpoint_through_the_lag_is_the_first_order_step_response():
    tau, dt, T0, sp = 0.035, 0.005, 2.0, 5.0
    T, got = T0, []
    for _ in range(40):
        T = motor_thrust(T, sp, dt, tau)
        got.append(T)
    t = dt * np.arange(1, 41)
    assert np.allclose(got, sp + (T0 - sp) * np.exp(-t / tau), rtol=1e-12, atol=0)
    # Time constant: 63.2 % of the step after τ.
    assert motor_thrust(T0, sp, tau, tau) == pytest.approx(T0 + (1 - math.exp(-1)) * (sp - T0), rel=1e-12)


@pytest.mark.parametrize("delay", [0.0, 0.01])
def test_simulated_rotor_thrusts_follow_the_first_order_response_to_their_commands(panel_a, delay):
    """Every recorded thrust is the analytic first-order response, over one period, to the clipped command the
    motors received (the command of ``delay`` earlier; hover thrust before the first arrives)."""
    tau, dt = 0.03, 0.005
    loop = ClosedLoop(panel_a, actuators=ActuatorDynamics(tau, delay))
    run = loop.run(scenario_options("step", panel_a, duration=2.5, noise_intensity=0.0))
    assert run.status == "ok"
    prob = panel_a.problem
    setpoint = np.clip(run.thrust_command, prob.u_min, prob.u_max)
    d = round(delay / dt)
    setpoint = np.vstack([np.tile(panel_a.ubar, (d, 1)), setpoint])[: len(setpoint)]
    T = run.thrust_applied
    expected = setpoint[:-1] + (T[:-1] - setpoint[:-1]) * math.exp(-dt / tau)
    assert np.allclose(T[1:], expected, rtol=1e-12, atol=1e-12)
    # The step of the x reference (t = 1 s) does move the rotors: the check above is not vacuous.
    assert np.ptp(T[run.time > 1.0], axis=0).max() > 0.1


@pytest.mark.parametrize("delay", [0.01, 0.02])
def test_a_delayed_loop_responds_the_set_time_later(panel_a, delay):
    opts = scenario_options("step", panel_a, duration=2.0, noise_intensity=0.0)
    prompt = ClosedLoop(panel_a).run(opts)
    late = ClosedLoop(panel_a, actuators=ActuatorDynamics(0.0, delay)).run(opts)
    assert _onset(prompt, panel_a.ubar) == pytest.approx(1.0, abs=1e-9)
    assert _onset(late, panel_a.ubar) - _onset(prompt, panel_a.ubar) == pytest.approx(delay, abs=1e-9)
    # The body starts moving the same time later: its x velocity leaves zero one delay after the prompt loop's.
    first = lambda r: float(r.time[np.argmax(np.abs(r.state[:, 3]) > 1e-12)])  # noqa: E731
    assert first(late) - first(prompt) == pytest.approx(delay, abs=1e-9)


@pytest.mark.parametrize("scenario", ["hover", "wind", "added-mass"])
@pytest.mark.parametrize("controller", ["lqr", "lqi"])
def test_no_lags_is_the_undelayed_loop_bit_for_bit(panel_a, scenario, controller):
    """Zero lag, zero delay and no estimate noise through the lagged path give the default loop's states and
    records exactly: the lags add nothing else, and the default path is the simulator without them."""
    integral = lqi_design_gain(panel_a) if controller == "lqi" else None
    opts = scenario_options(scenario, panel_a, duration=1.5, seed=4)
    plain = ClosedLoop(panel_a, integral=integral).run(opts)
    zero = ClosedLoop(panel_a, integral=integral, actuators=ActuatorDynamics(0.0, 0.0)).run(opts)
    assert np.array_equal(plain.state, zero.state)
    assert np.array_equal(plain.thrust_command, zero.thrust_command)
    assert np.array_equal(plain.thrust_applied, zero.thrust_applied)
    lagged = ClosedLoop(panel_a, integral=integral, actuators=ActuatorDynamics()).run(opts)
    assert not np.array_equal(plain.state, lagged.state)


def test_estimate_noise_moves_a_noise_free_hover_and_only_with_noise(panel_a):
    opts = scenario_options("hover", panel_a, duration=2.0, noise_intensity=0.0, seed=1)
    still = ClosedLoop(panel_a, actuators=ActuatorDynamics(0.03, 0.015)).run(opts)
    assert np.max(np.abs(still.state)) < 1e-12  # hover, to the rounding of the hover thrust
    noisy = ClosedLoop(panel_a, actuators=ActuatorDynamics(0.03, 0.015, (0.001, 0.0, 0.0, 0.0))).run(opts)
    assert 1e-5 < noisy.rmse()["x"] < 1e-2
    other = ClosedLoop(panel_a, actuators=ActuatorDynamics(0.03, 0.015, (0.001, 0.0, 0.0, 0.0))).run(
        scenario_options("hover", panel_a, duration=2.0, noise_intensity=0.0, seed=2)
    )
    assert other.rmse()["x"] != noisy.rmse()["x"]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"motor_time_constant": -0.01},
        {"delay": math.nan},
        {"estimate_noise": (0.1, 0.1, 0.1)},
        {"estimate_noise": (0.1, -0.1, 0.1, 0.1)},
    ],
)
def test_bad_actuator_parameters_are_refused(kwargs):
    with pytest.raises(ParameterError):
        ActuatorDynamics(**kwargs)


def test_a_delay_that_is_not_a_whole_number_of_periods_is_refused(panel_a):
    loop = ClosedLoop(panel_a, actuators=ActuatorDynamics(0.03, 0.012))
    with pytest.raises(ParameterError, match="whole number of controller periods"):
        loop.run(scenario_options("hover", panel_a, duration=0.1))
    with pytest.raises(ParameterError, match="ActuatorDynamics"):
        ClosedLoop(panel_a, actuators=0.03)
