"""The robust IPOPT epigraph: scenario derivatives, zero-width region, worst case against the nominal optimum."""

import json
import math

import numpy as np
import pytest

from casadi_codesign.cli.main import main
from casadi_codesign.cost.robust import ScenarioEvaluator
from casadi_codesign.payload.uncertainty import Scenario, Uncertainty
from casadi_codesign.threads import single_threaded_blas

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
    with single_threaded_blas():
        _check_scenario_derivatives(evaluator, engine, sc, theta)


def _check_scenario_derivatives(evaluator, engine, sc, theta):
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


def test_fixed_gain_derivatives_refuse_an_unstable_scenario(panel_problems):
    """A scenario the nominal gain cannot stabilize has no derivative engine value: a package error."""
    from casadi_codesign.errors import RiccatiError

    prob = panel_problems["panel-b"]
    evaluator = ScenarioEvaluator(prob, Uncertainty(inertia_scale=(1.0, 100.0)), "fixed")
    sc = Scenario(prob.payload.mass, (0.0, 0.0), 100.0)
    assert evaluator.evaluate(prob.evenly_spaced(), sc).margin == -math.inf
    with pytest.raises(RiccatiError, match="does not stabilize"):
        evaluator.sensitivity(sc)(prob.evenly_spaced())


def _strict_json(path):
    def bad(token):
        raise ValueError(f"non-JSON number {token}")

    return json.loads(path.read_text(), parse_constant=bad)


def test_optimize_robust_ipopt_cli_beats_nominal_and_is_locally_optimal(panel_problems, tmp_path):
    """Quick variant: panel C, ±20 % mass, 5 cm, one start; checked from the JSON with a fresh evaluator."""
    from casadi_codesign.formulations import nelder_mead

    prob = panel_problems["panel-c"]
    out = tmp_path / "robust.json"
    args = ["optimize", "--payload", "panel-c", "--robust", "--formulation", "ipopt-closed-form-callback"]
    args += ["--starts", "1", "--mass-range", "0.608,0.912", "--com-radius", "0.05", "--no-plot", "--quiet"]
    args += ["--robust-rounds", "8"]  # the exchange takes 7 rounds here
    assert main([*args, "--json", str(out)]) == 0
    d = _strict_json(out)
    rob, nom = d["robust"], d["nominal_optimum"]["robust"]
    assert d["formulation"] == "ipopt-closed-form-callback" and d["exchange"]["converged"]
    theta, theta_nom = np.array(d["theta"]), np.array(d["nominal_optimum"]["theta"])
    unc = _region(prob.payload)
    fresh = ScenarioEvaluator(prob, unc, "fixed")
    found = [Scenario(s["mass"], tuple(s["com_offset"]), s["inertia_scale"]) for s in rob["scenarios"]]
    robust_wc = min(r.margin for r in fresh.evaluate_all(theta, found))
    assert abs(robust_wc - rob["worst_margin"]) <= 1e-9 * abs(robust_wc)
    # The robust layout's worst case is at least the nominal optimum's, over the nominal optimum's own scenarios.
    nominal_found = [Scenario(s["mass"], tuple(s["com_offset"]), s["inertia_scale"]) for s in nom["scenarios"]]
    assert min(r.margin for r in fresh.evaluate_all(theta_nom, nominal_found)) == pytest.approx(nom["worst_margin"])
    assert rob["worst_margin"] >= nom["worst_margin"]
    assert rob["worst_margin"] <= rob["nominal_margin"] and prob.buildable(theta)
    # Independent check of local optimality: Nelder–Mead from the IPOPT layout on the worst scenarios found,
    # then the corners and every found scenario at its result, does not beat the robust layout.
    worst_few = found[:8]
    nm = nelder_mead.solve(
        prob, starts=1, theta0=theta, max_evaluations=60, margin_function=lambda th: fresh.min_margin(th, worst_few)
    )
    assert fresh.worst_case(nm.theta, refine=False, extra=found).worst_margin <= robust_wc + 1e-6 * abs(robust_wc)


def test_robust_ipopt_zero_width_region_equals_the_nominal_ipopt_result(panel_problems):
    from casadi_codesign import formulations
    from casadi_codesign.formulations.robust import solve_robust

    prob = panel_problems["panel-c"]
    unc = Uncertainty(mass=(prob.payload.mass, prob.payload.mass))
    rd = solve_robust(prob, unc, formulation="ipopt-closed-form-callback", starts=1, rounds=2)
    nominal = formulations.solve(prob, "ipopt-closed-form-callback", starts=1)
    np.testing.assert_allclose(rd.robust.theta, nominal.theta, atol=1e-7)
    assert rd.robust_evaluation.worst_margin == rd.robust_evaluation.nominal_margin
    assert abs(rd.robust_evaluation.worst_margin - nominal.evaluation.margin_closed_form) <= 1e-9


def test_robust_rejects_formulations_without_a_robust_epigraph(capsys):
    args = ["optimize", "--payload", "panel-c", "--robust", "--formulation", "ipopt-kkt", "--mass-range", "0.7,0.8"]
    assert main([*args, "--no-plot", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "ipopt-closed-form-callback" in err and "Traceback" not in err and len(err.splitlines()) <= 2


def test_robust_ipopt_with_a_scenario_no_layout_near_can_stabilize(panel_problems):
    """Inertia ×100 on panel B: the nominal gain is unstable there; the exchange stops and says so."""
    from casadi_codesign.formulations.robust import solve_robust

    prob = panel_problems["panel-b"]
    unc = Uncertainty(inertia_scale=(1.0, 100.0))
    from casadi_codesign import formulations

    start = formulations.solve(prob, "nelder-mead", starts=1, max_evaluations=40)  # any layout: every one is unstable
    rd = solve_robust(
        prob, unc, formulation="ipopt-closed-form-callback", starts=1, rounds=2, refine=False, nominal=start
    )
    assert rd.robust_evaluation.worst_margin == -math.inf and not rd.robust_evaluation.worst.stable
    assert not rd.converged and rd.rounds[-1]["status"].startswith("no round result")
    d = rd.to_dict()
    assert d["robust"]["worst_margin"] is None
    json.dumps(d, allow_nan=False)


@pytest.mark.slow
@pytest.mark.parametrize("gain", ["fixed", "rescheduled"])
@pytest.mark.parametrize("name", ["panel-a", "panel-b", "panel-c"])
def test_robust_ipopt_agrees_with_nelder_mead_on_the_presets(panel_problems, name, gain):
    """±20 % mass, 5 cm: the IPOPT robust optimum beats the nominal optimum and matches Nelder–Mead's to 1 %."""
    from casadi_codesign.formulations.robust import solve_robust

    prob = panel_problems[name]
    unc = _region(prob.payload)
    ip = solve_robust(prob, unc, gain, formulation="ipopt-closed-form-callback", starts=4)
    nm = solve_robust(prob, unc, gain, formulation="nelder-mead", starts=4)
    assert ip.converged and prob.buildable(ip.robust.theta)
    # Both layouts and the IPOPT nominal optimum over the same scenarios, with a fresh evaluator.
    found = [r.scenario for rd in (ip, nm) for r in (rd.robust_evaluation.worst, rd.nominal_evaluation.worst)]
    fresh = ScenarioEvaluator(prob, unc, gain)
    ip_wc, nm_wc, nominal_wc = (
        fresh.worst_case(th, extra=found).worst_margin for th in (ip.robust.theta, nm.robust.theta, ip.nominal.theta)
    )
    assert ip_wc >= nominal_wc - 1e-6 * abs(nominal_wc)
    assert abs(ip_wc - nm_wc) <= 0.01 * abs(nm_wc)
