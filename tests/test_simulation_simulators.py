"""Closed-loop simulation: covariance against the Lyapunov prediction, saturation, divergence, scenarios."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

from casadi_codesign import Problem, load_payload
from casadi_codesign.errors import ParameterError
from casadi_codesign.simulation import (
    AddedMass,
    Circle,
    ClosedLoop,
    Hover,
    SimulationOptions,
    SimulationResult,
    Step,
    Wind,
    scenario_options,
    simulate,
    simulate_linear,
    step_metrics,
    van_loan,
)
from casadi_codesign.simulation.monte_carlo import covariance_check, predicted_saturation
from casadi_codesign.simulation.simulators import drag_wrench

PANEL_A_OPT = np.array([0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi])


@pytest.fixture(scope="module")
def panel_a():
    payload, n = load_payload("panel-a")
    problem = Problem(payload, n)
    return problem.evaluate(PANEL_A_OPT)


@pytest.fixture(scope="module")
def panel_b():
    payload, n = load_payload("panel-b")
    problem = Problem(payload, n)
    return problem.evaluate(np.radians([90.0, 194.8, 345.2]))


def rel_close(a, b, rtol):
    return abs(a - b) <= rtol * max(abs(a), abs(b))


# ---------------------------------------------------------------------- covariance
def test_van_loan_matches_the_stationary_identity(panel_a):
    """Q_h from the matrix exponential equals S2 - Φ S2 Φᵀ (exact for the stationary covariance)."""
    Af = panel_a.A - panel_a.B @ panel_a.K
    BB = panel_a.Bd @ panel_a.Bd.T
    for h in (0.01, 0.3):
        Phi, Qh = van_loan(Af, BB, h)
        S2 = panel_a.S2
        ref = S2 - Phi @ S2 @ Phi.T
        assert np.linalg.norm(Qh - ref) <= 1e-8 * np.linalg.norm(ref)
        assert np.linalg.norm(Phi - scipy.linalg.expm(Af * h)) <= 1e-10 * np.linalg.norm(Phi)


def test_linear_simulation_covariance_within_5_percent(panel_a):
    """200 exact-discretisation runs of 200 s (fixed seed): empirical covariance within 5 % of S2."""
    check = covariance_check(panel_a, "linear", intensity=1.0, runs=200, duration=200.0, burn_in=15.0, seed=1)
    # The estimate is precise enough for the 5 % test to mean something: 5 % is > 4 standard errors.
    assert np.all(check.diagonal_standard_error < 0.0125)
    assert check.max_relative_diagonal <= 0.05
    assert check.relative_frobenius <= 0.05
    # ... and it discriminates: the prediction for a 10 % larger intensity is rejected.
    wrong = 1.1 * check.predicted
    assert np.linalg.norm(check.empirical - wrong) > 0.05 * np.linalg.norm(wrong)


def test_linear_covariance_scales_with_intensity(panel_a):
    a = covariance_check(panel_a, "linear", intensity=1.0, runs=20, duration=60.0, burn_in=10.0, seed=3)
    b = covariance_check(panel_a, "linear", intensity=0.04, runs=20, duration=60.0, burn_in=10.0, seed=3)
    # Same seed: the runs are the same up to the factor sqrt(0.04), so the estimates scale exactly.
    assert np.linalg.norm(b.empirical - 0.04 * a.empirical) <= 1e-9 * np.linalg.norm(b.empirical)
    assert np.linalg.norm(b.predicted - 0.04 * a.predicted) <= 1e-9 * np.linalg.norm(b.predicted)


def test_nonlinear_simulation_covariance_within_10_percent_at_small_noise(panel_a):
    """CasADi RK4 plant, ZOH control at 100 Hz, W = 1e-4 I: within 10 % of the Lyapunov prediction."""
    check = covariance_check(
        panel_a, "nonlinear", intensity=1e-4, runs=40, duration=100.0, burn_in=10.0, step=0.01, seed=2
    )
    assert check.saturation_fraction == 0.0
    assert np.all(check.diagonal_standard_error < 0.03)
    assert check.max_relative_diagonal <= 0.10
    assert check.relative_frobenius <= 0.10


# ---------------------------------------------------------------------- saturation
def test_predicted_saturation_exact_for_independent_rotors():
    """Diagonal Σ_u: P(any rotor out) = 1 - Π(1 - p_k), the Monte Carlo must agree within 4 SE."""
    from scipy.special import ndtr

    ubar = np.array([1.0, 2.0, 2.5])
    sig = np.array([0.5, 0.9, 1.2])
    K = np.diag(sig)
    S2 = np.eye(3)
    pred = predicted_saturation(ubar, K, S2, 0.0, 4.0, samples=400_000, seed=5)
    p_k = ndtr(-ubar / sig) + ndtr(-(4.0 - ubar) / sig)
    exact = 1 - np.prod(1 - p_k)
    assert abs(pred.monte_carlo - exact) <= 4 * pred.monte_carlo_standard_error
    assert pred.lower_bound <= exact <= pred.union_bound
    assert rel_close(pred.union_bound, p_k.sum(), 1e-12)


def test_linear_thrust_saturation_matches_gaussian_prediction(panel_a):
    """Sampled commands of the linear loop are N(ū, Σ_u): their saturation frequency matches the prediction."""
    W = 0.02
    sim = simulate_linear(panel_a, duration=400.0, step=0.1, intensity=W, runs=100, seed=4, record_thrust=True)
    u = sim.thrust_command[:, sim.time >= 10.0, :]
    prob = panel_a.problem
    per_run = np.any((u < prob.u_min) | (u > prob.u_max), axis=2).mean(axis=1)
    observed, se = per_run.mean(), per_run.std(ddof=1) / math.sqrt(per_run.size)
    pred = predicted_saturation(panel_a.ubar, panel_a.K, W * panel_a.S2, prob.u_min, prob.u_max, seed=0)
    assert 0.005 < pred.monte_carlo < 0.2  # a regime where the comparison is informative
    assert abs(observed - pred.monte_carlo) <= 4 * math.hypot(se, pred.monte_carlo_standard_error)


def test_rotor_saturation_clips_each_command(panel_b):
    opts = SimulationOptions(duration=5.0, noise_intensity=0.05, seed=0)
    r = simulate(panel_b, opts)
    prob = panel_b.problem
    assert r.status == "ok"
    assert r.saturation_fraction > 0.01
    assert np.all(r.thrust_applied >= prob.u_min) and np.all(r.thrust_applied <= prob.u_max)
    assert np.array_equal(r.thrust_applied, np.clip(r.thrust_command, prob.u_min, prob.u_max))
    # The command is the LQR law on the recorded state (yaw error wrapped).
    e = r.error
    np.testing.assert_allclose(r.thrust_command, panel_b.ubar - e @ panel_b.K.T, rtol=0, atol=1e-9)
    # Mahalanobis distance at the recorded command, from the closed form.
    sigma = np.sqrt(np.diag(panel_b.Sigma_u) * opts.mahalanobis_intensity)
    ref = np.min(np.minimum(r.thrust_command - prob.u_min, prob.u_max - r.thrust_command) / sigma, axis=1)
    np.testing.assert_allclose(r.mahalanobis, ref, rtol=1e-12)


# ---------------------------------------------------------------------- divergence
def _assert_clean(r: SimulationResult):
    for arr in (r.time, r.state, r.reference, r.thrust_command, r.thrust_applied, r.mahalanobis):
        assert np.all(np.isfinite(arr))
    assert r.time.shape[0] == r.state.shape[0] == r.thrust_command.shape[0] == r.mahalanobis.shape[0]


def test_too_heavy_added_mass_diverges_with_a_status(panel_b):
    """3 kg on a 3.6 kg system whose rotors lift at most 5.3 kg: it falls, the run stops cleanly."""
    opts = SimulationOptions(
        duration=20.0, noise_intensity=0.0, added_mass=AddedMass(3.0, (0.1, 0.0, -0.02), 1.0), max_position_error=5.0
    )
    r = simulate(panel_b, opts)
    assert r.status == "diverged"
    assert "position error" in r.message or "roll or pitch" in r.message
    assert 1.0 < r.diverged_at < 20.0
    assert r.time[-1] < r.diverged_at
    _assert_clean(r)
    assert r.saturation_fraction > 0.1
    summary = r.summary()
    assert summary["status"] == "diverged" and set(summary["rmse"].values()) == {None}
    before = summary["before_divergence"]  # what the run did before it fell, labelled so
    assert before["until"] == r.diverged_at and all(math.isfinite(v) for v in before["rmse"].values())


def test_huge_noise_diverges_in_attitude_without_nans(panel_b):
    r = simulate(panel_b, SimulationOptions(duration=20.0, noise_intensity=400.0, seed=1))
    assert r.status == "diverged"
    _assert_clean(r)
    assert np.max(np.abs(r.state[:, 6:8])) <= r.options.max_attitude


# ---------------------------------------------------------------------- reproducibility
def test_same_seed_same_run_and_wind_keeps_the_noise(panel_a):
    loop = ClosedLoop(panel_a)
    a = loop.run(SimulationOptions(duration=3.0, seed=7))
    b = loop.run(SimulationOptions(duration=3.0, seed=7))
    c = loop.run(SimulationOptions(duration=3.0, seed=8))
    assert np.array_equal(a.state, b.state) and np.array_equal(a.thrust_command, b.thrust_command)
    assert not np.allclose(a.state, c.state)
    w = loop.run(
        SimulationOptions(
            duration=3.0,
            seed=7,
            wind=Wind(
                speed=0.0, gust_std=0.0, rotor_drag=0.0, payload_drag_coefficient=0.0, module_drag_coefficient=0.0
            ),
        )
    )
    # A wind with zero drag changes nothing: the noise stream does not depend on the wind.
    np.testing.assert_allclose(w.state, a.state, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------- physics pieces
def testdrag_wrench_at_hover_matches_hand_computation(panel_a):
    prob = panel_a.problem
    wind = Wind()
    x = ca.DM.zeros(12)
    f, t = drag_wrench(prob.model, panel_a.theta, wind, x, ca.DM(panel_a.ubar), ca.DM([1.0, 0.0, 0.0]))
    f, t = np.asarray(ca.evalf(f)).ravel(), np.asarray(ca.evalf(t)).ravel()
    pay = prob.payload
    width_y = np.ptp(pay.outline[:, 1])
    bluff = (
        0.5
        * wind.air_density
        * (
            wind.payload_drag_coefficient * pay.thickness * width_y
            + prob.n_modules * wind.module_drag_coefficient * wind.module_side_area
        )
    )
    rotor = wind.rotor_drag * panel_a.ubar.sum()
    assert rel_close(f[0], bluff + rotor, 1e-12)
    assert abs(f[1]) <= 1e-12 and abs(f[2]) <= 1e-12
    # Torque: sum of r × F over the application points (the symmetric layout has zero net torque).
    centres, rotors = (z.full() for z in prob.model.geometry(panel_a.theta)[:2])
    fx_mod = 0.5 * wind.air_density * wind.module_drag_coefficient * wind.module_side_area
    ref = sum(np.cross(centres[:, i], [fx_mod, 0, 0]) for i in range(centres.shape[1]))
    ref = ref + sum(np.cross(rotors[:, k], [wind.rotor_drag * panel_a.ubar[k], 0, 0]) for k in range(rotors.shape[1]))
    np.testing.assert_allclose(t, ref, atol=1e-12)


def test_gusts_have_the_stated_statistics():
    """Stationary std ``gust_std`` and autocorrelation exp(-lag/τ) of the sampled gusts."""
    w = Wind(speed=1.0, direction=0.5, gust_std=0.3, gust_time_constant=0.5)
    v = w.sample(2_000_000, 0.005, np.random.default_rng(0))  # ~10 000 correlation times
    g = v - w.mean_velocity()
    np.testing.assert_allclose(v.mean(axis=0), w.mean_velocity(), atol=0.02)
    np.testing.assert_allclose(g.std(axis=0), 0.3, rtol=0.03)
    lag = 100  # 0.5 s
    rho = np.mean([np.corrcoef(g[:-lag, i], g[lag:, i])[0, 1] for i in range(3)])
    assert abs(rho - math.exp(-1.0)) <= 0.03
    assert np.array_equal(
        Wind(gust_std=0.0).sample(4, 0.01, np.random.default_rng(0)), np.tile([1.0, 0.0, 0.0], (4, 1))
    )


def test_added_mass_plant_properties_and_thrust_balance(panel_a):
    payload = panel_a.problem.payload
    am = AddedMass(0.5, (0.15, 0.1, -0.03), 1.0)
    new = am.payload_with_mass(payload)
    assert rel_close(new.mass, payload.mass + 0.5, 1e-14)

    # Inertia about O two ways: via the new centre of mass, and directly.
    def about_origin(I_c, m, c):
        return I_c + m * (c @ c * np.eye(3) - np.outer(c, c))

    r = np.array(am.position)
    direct = about_origin(payload.inertia, payload.mass, payload.com) + about_origin(np.zeros((3, 3)), 0.5, r)
    np.testing.assert_allclose(about_origin(new.inertia, new.mass, new.com), direct, rtol=1e-12, atol=1e-14)
    # In closed loop, after the transient the rotors carry the new weight (noise-free run).
    res = simulate(panel_a, SimulationOptions(duration=25.0, noise_intensity=0.0, added_mass=am))
    assert res.status == "ok"
    total = res.thrust_applied.sum(axis=1)
    g = panel_a.problem.model.gravity
    assert rel_close(total[res.time < 1.0].mean(), panel_a.mass * g, 1e-9)
    assert rel_close(total[-50:].mean(), (panel_a.mass + 0.5) * g, 2e-3)


def test_circle_reference_velocity_is_the_derivative_of_position():
    c = Circle(diameter=2.0, speed=0.5, height=2.0, ramp_time=2.0)
    t = np.linspace(0.0, 20.0, 20001)
    ref = c.states(t)
    dp = np.gradient(ref[:, 0:2], t, axis=0)
    smooth = (np.abs(t - c.ramp_time) > 0.01) & (t > 0.01) & (t < 19.99)  # away from the ramp's kink
    np.testing.assert_allclose(ref[smooth, 3:5], dp[smooth], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(ref[t > 2.0, 0:2], axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(ref[t > 2.0, 3:5], axis=1), 0.5, rtol=1e-12)
    assert np.all(ref[:, 2] == 2.0)


def test_step_metrics_on_a_second_order_response(panel_a):
    """Overshoot of y = 1 - e^{-ζωt}(cos ω_d t + ζ/√(1-ζ²) sin ω_d t) is exp(-πζ/√(1-ζ²))."""
    zeta, wn = 0.3, 2.0
    wd = wn * math.sqrt(1 - zeta**2)
    opts = SimulationOptions(duration=20.0, control_period=0.001, reference=Step((1.0, 0, 0), time=1.0))
    t = np.arange(opts.steps) * opts.control_period
    tau = np.clip(t - 1.0, 0.0, None)
    y = 1 - np.exp(-zeta * wn * tau) * (np.cos(wd * tau) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * tau))
    state = np.zeros((t.size, 12))
    state[:, 0] = y
    z = np.zeros((t.size, 4))
    r = SimulationResult(t, state, opts.reference.states(t), z, z, np.zeros(t.size), "ok", "", opts, "h2", 0.0, 4.0)
    m = step_metrics(r, band=0.05)
    assert rel_close(m["overshoot_percent"], 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), 1e-4)
    # The 5 % envelope e^{-ζωt}/√(1-ζ²) = 0.05 bounds the settling time from above.
    assert m["settling_time"] <= math.log(1 / (0.05 * math.sqrt(1 - zeta**2))) / (zeta * wn) + 1e-3


def test_options_validate_themselves(panel_a):
    with pytest.raises(ParameterError, match="duration"):
        SimulationOptions(duration=-1.0)
    with pytest.raises(ParameterError, match="6x6"):
        SimulationOptions(noise_intensity=np.eye(3))
    with pytest.raises(ParameterError, match="reference"):
        SimulationOptions(reference="circle")
    with pytest.raises(ParameterError, match="max_attitude"):
        SimulationOptions(max_attitude=2.0)
    with pytest.raises(ParameterError, match="unknown scenario"):
        scenario_options("loop", panel_a)
    with pytest.raises(ParameterError, match="gain"):
        ClosedLoop(panel_a, gain=np.zeros((3, 3)))
    assert isinstance(scenario_options("hover", panel_a).reference, Hover)
