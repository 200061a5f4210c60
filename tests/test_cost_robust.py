"""Uncertain payloads: region, scenario margins (fixed and rescheduled gain), worst case, robust search."""

import json
import math

import numpy as np
import pytest

from casadi_codesign import Problem, load_payload
from casadi_codesign.cli.main import main
from casadi_codesign.cost.robust import ScenarioEvaluator, fixed_gain_scenario
from casadi_codesign.errors import ParameterError, PayloadFileError
from casadi_codesign.payload.uncertainty import Scenario, Uncertainty, perturbed_payload
from casadi_codesign.simulation import SimulationOptions
from casadi_codesign.simulation.robust_check import PerturbedClosedLoop, fly_scenarios

from _polygons import random_polygon

MASS_20 = 0.2  # ±20 % mass
COM_R = 0.05  # 5 cm centre-of-mass radius


def _region(payload, width=MASS_20, radius=COM_R, **kw):
    return Uncertainty(mass=((1 - width) * payload.mass, (1 + width) * payload.mass), com_radius=radius, **kw)


def _strict_json(path):
    def bad(token):
        raise ValueError(f"non-JSON number {token}")

    return json.loads(path.read_text(), parse_constant=bad)


# ---------------------------------------------------------------------- the region
@pytest.mark.parametrize(
    "table, match",
    [
        ({"mass": [1.2, 0.9]}, "inverted"),
        ({"mass": []}, r"two numbers"),
        ({"mass": [float("nan"), 1.0]}, "finite"),
        ({"com_radius": -0.1}, ">= 0"),
        ({"com_box": [[0.1, 0.2], [-0.1, 0.1]]}, "must contain 0"),
        ({"com_box": [[-0.1, 0.1]], "mass": [0.5, 1.5]}, r"\[\[xlo, xhi\], \[ylo, yhi\]\]"),
        ({"com_radius": 0.05, "com_box": [[-0.1, 0.1], [-0.1, 0.1]]}, "not both"),
        ({"inertia_scale": [1.1, 1.3]}, "contain 1"),
        ({"inertia_scale": [0.0, 1.3]}, "positive"),
        ({"mass_range": [0.5, 1.5]}, "unknown key"),
    ],
)
def test_bad_regions_raise_package_errors(table, match):
    with pytest.raises((ParameterError, PayloadFileError), match=match):
        Uncertainty.from_table(table)


def test_mass_range_must_contain_the_nominal_mass():
    payload, _ = load_payload("panel-a")
    with pytest.raises(ParameterError, match="does not contain the nominal payload mass 1.02"):
        Uncertainty(mass=(1.1, 1.5)).check_nominal(payload)


def test_perturbed_payload_is_the_payload_of_mass_and_offset():
    payload, _ = load_payload("panel-c")
    p = perturbed_payload(payload, Scenario(0.9, (0.02, -0.01), 1.5))
    ref = payload.with_mass(0.9)
    np.testing.assert_array_equal(p.com, ref.com + [0.02, -0.01, 0.0])
    np.testing.assert_allclose(p.inertia, 1.5 * ref.inertia, rtol=1e-15)
    assert perturbed_payload(payload, Scenario(payload.mass)) is payload


def test_toml_uncertainty_table_and_cli_errors(tmp_path, capsys):
    toml = tmp_path / "plate.toml"
    toml.write_text(
        '[payload]\nname = "plate"\nvertices = [[0, 0], [0.5, 0], [0.5, 0.4], [0, 0.4]]\nthickness = 0.01\n'
        "mass = 1.0\nmodules = 4\n\n[uncertainty]\nmass = [0.9, 1.1]\ncom_radius = 0.03\n"
    )
    out = tmp_path / "ev.json"
    theta = ",".join(str(a) for a in np.pi / 4 + np.pi / 2 * np.arange(4))
    assert (
        main(
            [
                "evaluate",
                "--payload",
                str(toml),
                "--theta",
                theta,
                "--no-refine",
                "--dense-check",
                "0",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    rob = _strict_json(out)["robust"]
    assert rob["uncertainty"]["mass"] == [0.9, 1.1] and rob["uncertainty"]["com_radius"] == 0.03
    assert {"gain", "worst_margin", "nominal_margin", "binding_scenario", "scenarios"} <= set(rob)
    assert set(rob["binding_scenario"]) == {"mass", "com_offset", "inertia_scale"}
    toml.write_text(toml.read_text().replace("com_radius", "com_radius_m"))
    capsys.readouterr()
    assert main(["evaluate", "--payload", str(toml), "--theta", theta]) == 2
    err = capsys.readouterr().err
    assert "unknown key(s) ['com_radius_m']" in err and "Traceback" not in err and len(err.splitlines()) <= 2
    assert main(["evaluate", "--payload", "panel-a", "--theta", theta, "--mass-range", "1.2,1.1"]) == 2
    assert "inverted" in capsys.readouterr().err


# ---------------------------------------------------------------------- scenario margins
def test_fixed_gain_equilibrium_matches_the_nonlinear_simulator(panel_problems):
    """u_ss (linear closed-loop equilibrium) is where the nonlinear plant's rotors settle without noise."""
    prob = panel_problems["panel-b"]
    theta = prob.evenly_spaced()
    ev = prob.evaluate(theta)
    sc = Scenario(1.25 * prob.payload.mass, (0.04, -0.03), 1.2)
    evaluator = ScenarioEvaluator(prob, _region(prob.payload, 0.3, 0.06, inertia_scale=(0.8, 1.3)), "fixed")
    res = evaluator.evaluate(theta, sc, ev)
    assert res.stable and res.equilibrium_residual < 1e-12
    run = PerturbedClosedLoop(ev, perturbed_payload(prob.payload, sc)).run(
        SimulationOptions(duration=40.0, noise_intensity=0.0)
    )
    assert run.status == "ok"
    settled = run.thrust_applied[-1]
    assert np.max(np.abs(settled - res.thrust)) <= 1e-4 * np.max(np.abs(res.thrust))
    # The steady state differs from the rescheduled (min-norm) hover of the same payload: the gain shapes it.
    assert np.all(np.isfinite(settled))


def test_fixed_gain_is_continuous_at_the_nominal(panel_problems):
    prob = panel_problems["panel-a"]
    theta = prob.evenly_spaced() + 0.1
    ev = prob.evaluate(theta)
    tiny = Scenario(prob.payload.mass * (1 + 1e-9), (1e-9, -1e-9), 1 + 1e-9)
    res = fixed_gain_scenario(ev, prob.model, Scenario(prob.payload.mass))  # the formula on the nominal plant
    assert abs(res.margin - ev.margin_closed_form) <= 1e-9 * abs(ev.margin_closed_form)
    near = ScenarioEvaluator(prob, Uncertainty(mass=(prob.payload.mass, 2 * prob.payload.mass))).evaluate(theta, tiny)
    assert abs(near.margin - ev.margin_closed_form) <= 1e-6 * abs(ev.margin_closed_form)


def test_unstable_scenario_is_minus_inf_and_null_in_json(panel_problems):
    prob = panel_problems["panel-b"]
    unc = Uncertainty(inertia_scale=(1.0, 100.0))
    rob = ScenarioEvaluator(prob, unc, "fixed").worst_case(prob.evenly_spaced(), refine=False)
    assert rob.worst_margin == -math.inf and not rob.worst.stable and rob.worst.status == "unstable"
    d = rob.to_dict()
    assert d["worst_margin"] is None and d["worst_stable"] is False
    json.dumps(d, allow_nan=False)


@pytest.mark.parametrize("gain", ["fixed", "rescheduled"])
def test_worst_case_below_nominal_and_dense_sample(panel_problems, gain):
    prob = panel_problems["panel-c"]
    theta = prob.evenly_spaced() + 0.3
    unc = Uncertainty(mass=(0.85 * prob.payload.mass, 1.2 * prob.payload.mass), com_box=((-0.04, 0.05), (-0.03, 0.02)))
    rob = ScenarioEvaluator(prob, unc, gain).worst_case(theta, dense_check=40, seed=3)
    assert rob.worst_margin <= rob.nominal_margin
    assert rob.worst_margin <= rob.corner_worst
    # The search is at least as bad as an independent dense sample, up to 1 %.
    assert rob.worst_margin <= rob.dense_worst + 0.01 * abs(rob.dense_worst)


def test_zero_width_region_equals_nominal_exactly(panel_problems):
    prob = panel_problems["panel-a"]
    theta = prob.evenly_spaced() + 0.2
    unc = Uncertainty(mass=(prob.payload.mass, prob.payload.mass), com_radius=0.0, inertia_scale=(1.0, 1.0))
    assert unc.is_point
    for gain in ("fixed", "rescheduled"):
        rob = ScenarioEvaluator(prob, unc, gain).worst_case(theta)
        assert rob.worst_margin == rob.nominal_margin == prob.evaluate(theta).margin_closed_form


def test_rescheduled_scenario_equals_evaluate_mass_and_com_offset(panel_problems, tmp_path):
    prob = panel_problems["panel-b"]
    theta = prob.evenly_spaced() + 0.05
    sc = Scenario(0.8, (0.03, -0.02))
    res = ScenarioEvaluator(prob, Uncertainty(mass=(0.7, 0.9), com_radius=0.05), "rescheduled").evaluate(theta, sc)
    out = tmp_path / "ev.json"
    assert (
        main(
            [
                "evaluate",
                "--payload",
                "panel-b",
                "--theta",
                ",".join(repr(float(a)) for a in theta),
                "--mass",
                "0.8",
                "--com-offset",
                "0.03,-0.02",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    rec = _strict_json(out)
    # Equal to round-off: the scenario path evaluates one parametric graph, evaluate builds the payload's model.
    assert abs(rec["margin_closed_form"] - res.margin) <= 1e-12 * abs(res.margin)
    np.testing.assert_allclose(rec["hover_thrust"], res.thrust, rtol=1e-12, atol=0)


# ---------------------------------------------------------------------- robust search
def _robust_cheap(problem, unc, **kw):
    from casadi_codesign.formulations.robust import solve_robust

    return solve_robust(problem, unc, **{"starts": 1, "rounds": 2, "refine": False, "max_evaluations": 80, **kw})


def test_robust_search_zero_width_equals_nominal(panel_problems):
    from casadi_codesign import formulations

    prob = panel_problems["panel-b"]
    unc = Uncertainty(mass=(prob.payload.mass, prob.payload.mass))
    # Budgets at which the nominal search converges (a budget-stopped nominal optimum would be improved
    # by the robust rounds that start from it, region or not).
    rd = _robust_cheap(prob, unc, max_evaluations=400)
    nominal = formulations.solve(prob, "nelder-mead", starts=1, max_evaluations=400)
    assert nominal.status == "ok"
    np.testing.assert_array_equal(rd.robust.theta, nominal.theta)
    assert rd.robust_evaluation.worst_margin == rd.robust_evaluation.nominal_margin == nominal.margin


def _check_robust_beats_nominal(problem, unc):
    rd = _robust_cheap(problem, unc)
    # Recompute both worst cases with a fresh evaluator (not the search's cache).
    fresh = ScenarioEvaluator(problem, unc, "fixed")
    robust_wc = fresh.worst_case(rd.robust.theta, refine=False).worst_margin
    nominal_wc = fresh.worst_case(rd.nominal.theta, refine=False).worst_margin
    assert robust_wc == rd.robust_evaluation.worst_margin
    assert robust_wc >= nominal_wc
    assert rd.robust_evaluation.worst_margin <= rd.robust_evaluation.nominal_margin
    assert problem.spacing_violation(rd.robust.theta) <= 1e-6
    return rd


def test_robust_optimum_worst_case_at_least_nominal_random_polygon():
    payload = random_polygon(np.random.default_rng(7), vertices=5, mass=0.8)
    prob = Problem(payload, 3)
    _check_robust_beats_nominal(prob, _region(payload))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["panel-a", "panel-b", "panel-c"])
def test_robust_optimum_worst_case_at_least_nominal_presets(panel_problems, name):
    prob = panel_problems[name]
    _check_robust_beats_nominal(prob, _region(prob.payload))


def test_optimize_robust_cli_json(tmp_path):
    out = tmp_path / "robust.json"
    assert (
        main(
            [
                "optimize",
                "--payload",
                "panel-c",
                "--robust",
                "--starts",
                "1",
                "--robust-rounds",
                "1",
                "--mass-range",
                "0.7,0.8",
                "--com-radius",
                "0.03",
                "--no-refine",
                "--no-plot",
                "--quiet",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    d = _strict_json(out)
    rob, nom = d["robust"], d["nominal_optimum"]["robust"]
    assert rob["worst_margin"] >= nom["worst_margin"]
    assert min(s["margin"] for s in rob["scenarios"]) == rob["worst_margin"]
    assert d["spacing_violation"] <= 1e-6


def test_robust_requires_a_region(capsys):
    assert main(["optimize", "--payload", "panel-c", "--robust", "--starts", "1", "--no-plot"]) == 2
    assert "--robust needs an uncertainty" in capsys.readouterr().err


# ---------------------------------------------------------------------- simulation check
def test_fly_scenarios_counts_saturation_and_divergence(panel_problems):
    prob = panel_problems["panel-c"]
    ev = prob.evaluate(prob.evenly_spaced())
    light = Scenario(prob.payload.mass)
    # Far beyond the thrust limits: the rotors saturate and the assembly falls.
    heavy = Scenario(prob.payload.mass * 6.0)
    report = fly_scenarios(ev, [light, heavy], SimulationOptions(duration=1.5, noise_intensity=0.0))
    runs = report["runs"]
    assert runs[0]["status"] == "ok" and runs[0]["saturation_fraction"] == 0.0
    assert runs[1]["saturation_fraction"] > 0.5
    assert report["runs_saturated"] == 1 and report["diverged"] == int(runs[1]["status"] == "diverged")


def test_robust_simulation_check_reports_both_layouts(panel_problems):
    from casadi_codesign.simulation.robust_check import check_lines, robust_simulation_check

    prob = panel_problems["panel-c"]
    unc = _region(prob.payload)
    rd = _robust_cheap(prob, unc)
    check = robust_simulation_check(prob, unc, payloads=3, duration=0.5, robust_design=rd)
    d = check.to_dict()
    json.dumps(d, allow_nan=False)
    assert set(d["layouts"]) == {"robust", "nominal"}
    # The first flown payload is the robust layout's binding scenario, predicted at its worst margin / sqrt(W).
    first = d["layouts"]["robust"]["runs"][0]
    assert first["mass"] == rd.robust_evaluation.worst.scenario.mass
    assert abs(
        first["predicted_margin"] - rd.robust_evaluation.worst_margin / math.sqrt(check.noise_intensity)
    ) <= 1e-9 * abs(first["predicted_margin"])
    assert all(0.0 <= r["saturation_fraction"] <= 1.0 for r in d["layouts"]["nominal"]["runs"])
    assert len(check_lines(check)) == 5


def test_fixed_gain_steady_thrust_is_the_min_norm_hover_of_the_perturbed_payload(panel_problems):
    """With R = r² I the gain's columns lie in the range of Mᵀ, so u_ss - ū is the min-norm correction."""
    prob = panel_problems["panel-c"]
    theta = prob.evenly_spaced() + 0.4
    sc = Scenario(0.9, (-0.03, 0.04), 1.1)
    unc = Uncertainty(mass=(0.7, 0.95), com_radius=0.05, inertia_scale=(1.0, 1.2))
    fixed = ScenarioEvaluator(prob, unc, "fixed").evaluate(theta, sc)
    hover, _ = Problem(perturbed_payload(prob.payload, sc), prob.n_modules).hover_thrust(theta)
    np.testing.assert_allclose(fixed.thrust, hover, rtol=1e-9, atol=1e-12)
