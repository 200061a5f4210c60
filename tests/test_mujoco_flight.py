"""The design flown in MuJoCo (``simulate --engine mujoco``): an independent engine against the package's simulator.

MuJoCo integrates the exported MJCF (its own rigid-body dynamics, quaternion attitude, actuator
gears) under the package's controller; the package's simulator integrates its CasADi model.
On panel-a's optimum:

* a noise-free hover stays at rest to 1e-6 m;
* a 1 m step flies the package's trajectory within 1 % of the step (measured: 1e-15 m on panel-a,
  whose step is a pure pitch motion; an x-y-z step on panel-b, centre of mass off ``O`` and
  rotations about several axes, within 1e-6 m);
* a noisy hover with the same noise sequence stays on the package's trajectory, and both
  engines' empirical covariances and saturation fractions agree;
* a long noisy hover's covariance matches the Lyapunov prediction S2 within the 10 % of the
  package's own nonlinear Monte-Carlo check (``-m slow``; the default run checks MuJoCo against the
  package's simulator on the same noise, whose own S2 check is in test_simulation_simulators).
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from casadi_codesign import Problem, load_payload
from casadi_codesign.errors import BackendError
from casadi_codesign.simulation import ClosedLoop, SimulationOptions, Step, scenario_options

mujoco = pytest.importorskip("mujoco")

from casadi_codesign.simulation.mujoco_engine import (  # noqa: E402
    MujocoClosedLoop,
    quaternion_to_rpy,
    rpy_to_quaternion,
)

PANEL_A_OPT = np.array([0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi])


@pytest.fixture(scope="module")
def panel_a():
    payload, n = load_payload("panel-a")
    return Problem(payload, n).evaluate(PANEL_A_OPT)


@pytest.fixture(scope="module")
def panel_b():
    payload, n = load_payload("panel-b")
    return Problem(payload, n).evaluate(np.radians([90.0, 194.8, 345.2]))


@pytest.fixture(scope="module")
def loops(panel_a):
    return ClosedLoop(panel_a), MujocoClosedLoop(panel_a)


def _both(loops, opts):
    package, engine = loops
    a, b = package.run(opts), engine.run(opts)
    assert a.status == b.status == "ok"
    return a, b


def test_quaternion_and_euler_angles_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        rpy = rng.uniform([-1.5, -1.5, -3.1], [1.5, 1.5, 3.1])
        np.testing.assert_allclose(quaternion_to_rpy(rpy_to_quaternion(rpy)), rpy, atol=1e-12)
        q = rpy_to_quaternion(rpy)
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, q)
        from casadi_codesign.vehicle.rigid_body import rotation_matrix

        np.testing.assert_allclose(R.reshape(3, 3), np.array(rotation_matrix(rpy)), atol=1e-12)


def test_noise_free_hover_stays_at_rest(loops):
    _, engine = loops
    r = engine.run(SimulationOptions(duration=10.0, noise_intensity=0.0))
    assert r.status == "ok" and r.time.size == 2000
    assert np.max(np.abs(r.state[:, 0:3])) <= 1e-6
    assert np.max(np.abs(r.state[:, 6:9])) <= 1e-6


def test_step_matches_the_package_simulator_within_1_percent(loops, panel_a):
    opts = scenario_options("step", panel_a, duration=10.0, noise_intensity=0.0, step_offset=(1.0, 0.0, 0.0))
    a, b = _both(loops, opts)
    assert np.max(np.abs(a.state[:, 0] - a.reference[:, 0])) > 0.5  # the step is flown, not skipped
    assert np.max(np.abs(a.state[:, 0:3] - b.state[:, 0:3])) <= 0.01 * 1.0
    np.testing.assert_allclose(b.state, a.state, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.thrust_command, a.thrust_command, rtol=0, atol=1e-6)


def test_coupled_step_on_an_offset_centre_of_mass(panel_b):
    """panel-b: centre of mass off O, a step in x, y and z: roll, pitch and yaw all move."""
    opts = SimulationOptions(duration=6.0, noise_intensity=0.0, reference=Step(offset=(0.6, -0.5, 0.4), time=0.5))
    a, b = ClosedLoop(panel_b).run(opts), MujocoClosedLoop(panel_b).run(opts)
    assert a.status == b.status == "ok"
    assert min(np.ptp(a.state[:, k]) for k in (6, 7, 8)) > 1e-3
    assert np.max(np.abs(a.state[:, 0:3] - b.state[:, 0:3])) <= 0.01
    np.testing.assert_allclose(b.state, a.state, rtol=0, atol=1e-6)


def test_added_mass_swaps_the_plant(panel_a, loops):
    opts = scenario_options("added-mass", panel_a, duration=6.0, noise_intensity=0.0)
    a, b = _both(loops, opts)
    assert np.max(np.abs(a.state[:, 2])) > 1e-3  # the added mass pulls the assembly down
    np.testing.assert_allclose(b.state, a.state, rtol=0, atol=1e-6)


def test_noisy_hover_same_noise_same_flight(loops):
    """Nominal noise, the package's sequence for the seed: trajectories and covariances agree."""
    opts = SimulationOptions(duration=60.0, seed=5)
    a, b = _both(loops, opts)
    spread = np.std(a.state[:, 0:3], axis=0)
    assert np.min(spread) > 1e-3
    assert np.max(np.abs(a.state[:, 0:3] - b.state[:, 0:3])) <= 0.1 * np.min(spread)
    Ca, Cb = a.empirical_covariance(5.0), b.empirical_covariance(5.0)
    assert np.linalg.norm(Ca - Cb) <= 0.01 * np.linalg.norm(Ca)


def test_saturation_fractions_agree(loops, panel_a):
    """At 5x the nominal intensity rotors saturate; both engines count the same fraction of steps."""
    s = 0.02
    opts = SimulationOptions(duration=60.0, noise_intensity=s, seed=2, control_period=0.01)
    a, b = _both(loops, opts)
    assert 0.005 < a.saturation_fraction < 0.5
    assert abs(a.saturation_fraction - b.saturation_fraction) <= 0.05 * a.saturation_fraction


def _covariance_vs_s2(evaluation, runs: int, duration: float, burn_in: float = 10.0, intensity: float = 1e-4):
    """The package's nonlinear Monte-Carlo check (monte_carlo.covariance_check) with MuJoCo as the plant."""
    loop = MujocoClosedLoop(evaluation)
    per_run, saturated = [], []
    for r in range(runs):
        res = loop.run(SimulationOptions(duration=duration, control_period=0.01, noise_intensity=intensity, seed=r))
        assert res.status == "ok"
        e = res.error[res.time >= burn_in]
        per_run.append(np.cov(e, rowvar=False, bias=True))
        saturated.append(res.saturation_fraction)
    per_run = np.array(per_run)
    emp = per_run.mean(axis=0)
    pred = loop.predicted_covariance(intensity)
    d = np.diag(pred)
    ratios = np.einsum("rii->ri", per_run) / d
    se = ratios.std(axis=0, ddof=1) / math.sqrt(runs)
    return emp, pred, se, float(np.mean(saturated))


@pytest.mark.slow
def test_long_noisy_hover_covariance_matches_s2(panel_a):
    """40 MuJoCo runs of 100 s at 100 Hz, W = 1e-4 I: within 10 % of S2, the package's nonlinear check."""
    emp, pred, se, sat = _covariance_vs_s2(panel_a, runs=40, duration=100.0)
    assert sat == 0.0
    assert np.all(se < 0.03)
    assert np.max(np.abs(np.diag(emp) - np.diag(pred)) / np.diag(pred)) <= 0.10
    assert np.linalg.norm(emp - pred) <= 0.10 * np.linalg.norm(pred)


def test_short_noisy_hover_covariance_near_s2(panel_a):
    """Reduced default variant: 4 runs of 60 s within 25 % of S2 (measured 14 %; the 10 % check is the slow one)."""
    emp, pred, se, _ = _covariance_vs_s2(panel_a, runs=4, duration=60.0)
    assert np.max(np.abs(np.diag(emp) - np.diag(pred)) / np.diag(pred)) <= 0.25
    assert np.linalg.norm(emp - pred) <= 0.25 * np.linalg.norm(pred)


@pytest.mark.parametrize("disturbance", ["physical", "unit"])
def test_disturbance_wrench_equals_the_package_model(disturbance):
    """MuJoCo's accelerations under the applied disturbance wrench equal the package's model with that d."""
    payload, n = load_payload("panel-b")
    ev = Problem(payload, n, disturbance=disturbance).evaluate(np.radians([90.0, 194.8, 345.2]))
    plant = MujocoClosedLoop(ev).plant(None, 0.005)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = np.concatenate([rng.normal(size=6), rng.uniform(-0.5, 0.5, 3), rng.normal(size=3)])
        u, d = rng.uniform(0.0, 4.0, ev.problem.n_inputs), rng.normal(size=6)
        plant.set_state(x)
        plant.data.ctrl[:] = u
        plant.apply_disturbance(d)
        mujoco.mj_forward(plant.model, plant.data)
        xdot = ev.problem.model.dynamics(x, u, d, ev.theta).full().ravel()
        np.testing.assert_allclose(plant.data.qacc[:3], xdot[3:6], rtol=0, atol=1e-9)
        np.testing.assert_allclose(plant.data.qacc[3:6], xdot[9:12], rtol=0, atol=1e-9)


def test_wind_matches_the_package_simulator(loops, panel_a):
    """The wind scenario (mean wind, gusts, nominal noise): the package's gusts and drag applied in MuJoCo."""
    opts = scenario_options("wind", panel_a, duration=20.0)
    a, b = _both(loops, opts)
    np.testing.assert_array_equal(a.wind_velocity, b.wind_velocity)
    reach = np.max(np.abs(a.state[:, 0:3]))
    assert reach > 0.2  # the wind blows the assembly off its station, it does not just jitter
    assert np.max(np.abs(a.state[:, 0:3] - b.state[:, 0:3])) <= 0.005 * reach
    late = a.time >= 10.0
    mean_a, mean_b = a.state[late, 0:3].mean(0), b.state[late, 0:3].mean(0)
    np.testing.assert_allclose(mean_b, mean_a, rtol=0, atol=0.005 * reach)


def test_missing_mujoco_is_a_backend_error(panel_a, monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)
    with pytest.raises(BackendError, match=r"casadi-codesign\[flight\]"):
        MujocoClosedLoop(panel_a)


def test_cli_simulate_engine_mujoco(tmp_path, capsys):
    import json

    from casadi_codesign.cli.main import main

    out = {}
    for engine in ("package", "mujoco"):
        path = tmp_path / f"{engine}.json"
        argv = ["simulate", "--payload", "panel-a", "--theta-deg", "0,90,180,270", "--scenario", "step"]
        assert (
            main(
                [*argv, "--engine", engine, "--duration", "4", "--noise-intensity", "0", "--quiet", "--json", str(path)]
            )
            == 0
        )
        out[engine] = json.loads(path.read_text())
    assert out["mujoco"]["engine"] == "mujoco" and out["package"]["engine"] == "package"
    for key in ("x", "y", "z", "pitch"):
        assert abs(out["mujoco"]["rmse"][key] - out["package"]["rmse"][key]) <= 1e-6
