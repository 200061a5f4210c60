"""Robust design with the fixed gain on generated rows: nominal and scenario numbers as the parameter of one library."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from casadi_codesign.cli.main import main
from casadi_codesign.control.lqr import closed_loop_covariance
from casadi_codesign.cost.codegen import background as cg_background
from casadi_codesign.cost.codegen import runtime
from casadi_codesign.cost.codegen.numbers import number_vector
from casadi_codesign.cost.codegen.symbolic import CodegenOptions
from casadi_codesign.cost.robust import ScenarioEvaluator, fixed_gain_scenario, scenario_problem
from casadi_codesign.formulations import nlp_library
from casadi_codesign.formulations import robust_fixed_generated as rfg
from casadi_codesign.payload.uncertainty import Scenario, Uncertainty

from conftest import central_differences

FAST = CodegenOptions(compiler_flags=("-O0",))


def _region(payload):
    return Uncertainty(mass=(0.8 * payload.mass, 1.2 * payload.mass), com_radius=0.05, inertia_scale=(0.8, 1.25))


def _scipy_sigma(problem, evaluator, theta, scenario):
    """σ_k = sqrt(diag(K S2 Kᵀ)) of the fixed gain on the scenario's plant, written out with scipy."""
    nominal = problem.evaluate(theta, backend="python")
    plant = evaluator.plants.parameters(scenario)
    M, b = (z.full() for z in evaluator.plants.wrench(theta, plant))
    ubar_s = np.linalg.lstsq(M, b.ravel(), rcond=None)[0]
    A, B, Bd = (z.full() for z in evaluator.plants.linear(theta, ubar_s, plant))
    S2 = closed_loop_covariance(A - B @ nominal.K, Bd).S2
    return np.sqrt(np.diag(nominal.K @ S2 @ nominal.K.T))


@pytest.mark.parametrize("name", ["panel-a", "panel-b"])
def test_fixed_gain_rows_are_the_scipy_fixed_gain_scenario(panel_problems, name):
    """Random layouts and scenarios (mass, com offset, inertia): margin, u_ss, σ as scipy's, Jacobian as differences."""
    problem = panel_problems[name]
    opts = runtime.DEFAULT_OPTIONS.resolve(problem)
    rows = rfg.FixedGainRows(problem, opts, interpreted=True)
    fns = rows.functions
    evaluator = ScenarioEvaluator(problem, _region(problem.payload), "fixed")
    rng = np.random.default_rng(7)
    p0 = number_vector(problem, opts.shift)
    n = problem.n_modules
    for _ in range(3):
        theta = problem.evenly_spaced() + rng.uniform(-0.3, 0.3, n)
        sc = Scenario(
            problem.payload.mass * rng.uniform(0.8, 1.2), tuple(rng.uniform(-0.035, 0.035, 2)), rng.uniform(0.8, 1.25)
        )
        sp = scenario_problem(problem, sc)
        ref = fixed_gain_scenario(problem.evaluate(theta, backend="python"), sp.model, sc)
        assert ref.stable and ref.margin == pytest.approx(evaluator.evaluate(theta, sc).margin, rel=1e-12)
        p = np.r_[p0, number_vector(sp, opts.shift)]
        t = 0.5 * ref.margin
        x = np.r_[theta, t]
        check = dict(zip(rfg.CHECK_OUTPUTS, (float(v) for v in fns["fixed_gain_check"](x, p))))
        assert abs(check["margin"] - ref.margin) <= 1e-9 * abs(ref.margin)
        assert check["stability_defect"] < 1e-4 and check["lyapunov_residual"] < 1e-9
        u_ss, sigma, *_ = (v.full().ravel() for v in fns["fixed_gain_values"](x, p))
        np.testing.assert_allclose(u_ss, ref.thrust, rtol=1e-9)
        np.testing.assert_allclose(sigma, _scipy_sigma(problem, evaluator, theta, sc), rtol=1e-9)
        # The rows and the margin they encode: min over rows of slack/σ is the scenario margin.
        g = fns["fixed_gain_g"](x, p).full().ravel()
        slack = np.column_stack([u_ss - problem.u_min, problem.u_max - u_ss]).ravel()
        np.testing.assert_allclose(g, slack - t * np.repeat(sigma, 2), rtol=1e-9, atol=1e-12)
        assert abs(np.min(slack / np.repeat(sigma, 2)) - ref.margin) <= 1e-9 * abs(ref.margin)
        J = fns["fixed_gain_jac_g"](x, p)[1].full()
        fd = central_differences(lambda y, p=p: fns["fixed_gain_g"](y, p).full(), x)
        assert np.abs(J - fd).max() <= 1e-6 * np.abs(J).max()


def test_an_unstable_scenario_is_minus_inf_as_on_the_scipy_path(panel_problems):
    """Inertia ×50 on panel B: the nominal gain does not stabilise it; the rows say so (NaN), the margin is -inf."""
    problem = panel_problems["panel-b"]
    m = problem.payload.mass
    evaluator = ScenarioEvaluator(problem, Uncertainty(mass=(0.8 * m, 1.2 * m)), "fixed")
    scenarios = [Scenario(m), Scenario(m, (0.0, 0.0), 50.0)]
    builder = rfg.FixedGainRobustEpigraph(problem, evaluator, scenarios, path="casadi")
    theta = problem.evenly_spaced()
    ref = evaluator.evaluate(theta, scenarios[1])
    assert ref.margin == -math.inf and ref.status == "unstable"
    stable, unstable = builder.engine.engines
    raw = unstable.raw(theta)
    assert raw["stability_defect"] >= 1 and not np.isfinite(raw["margin"]) and not unstable.converged(raw)
    assert unstable(theta).margin == -math.inf and unstable.margins(np.array([theta]))[0] == -math.inf
    assert builder.engine(theta).margin == -math.inf
    assert stable(theta).margin == pytest.approx(problem.evaluate(theta, backend="python").margin, rel=1e-9)
    g = builder._g(np.r_[theta, 0.1], builder.parameter).full().ravel()
    n8 = 8 * problem.n_modules
    assert np.all(np.isfinite(g[:n8])) and np.all(np.isnan(g[n8 : 2 * n8]))
    check = builder.scenario_check(theta)
    assert check["ok"]  # the graph certifies no margin where scipy finds none


def test_robust_fixed_gain_generated_matches_the_callback_epigraph(tmp_path, monkeypatch, capsys):
    """``optimize --robust`` (fixed gain) on the generated rows: the callback epigraph's worst case, rounds on C;
    a second payload mass of the same shape compiles nothing."""
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path))
    monkeypatch.setenv("CASADI_CODESIGN_COMPILE", "wait")
    monkeypatch.setattr(runtime, "DEFAULT_OPTIONS", FAST)
    args = ["optimize", "--payload", "panel-b", "--robust", "--mass-range", "0.568,0.852", "--com-radius", "0.05"]
    args += ["--starts", "1", "--no-plot", "--quiet"]
    before = nlp_library.NLP_COMPILE_COUNT
    out = {}
    for f in ("ipopt-closed-form", "ipopt-closed-form-callback"):
        main([*args, "--formulation", f, "--json", str(tmp_path / f"{f}.json")])
        out[f] = json.loads((tmp_path / f"{f}.json").read_text())
    capsys.readouterr()
    assert nlp_library.NLP_COMPILE_COUNT == before + 2  # the nominal NLP and the fixed-gain rows
    gen, ref = out["ipopt-closed-form"], out["ipopt-closed-form-callback"]
    assert gen["robust"]["gain"] == "fixed"
    a, b = gen["robust"]["worst_margin"], ref["robust"]["worst_margin"]
    assert abs(a - b) <= 1e-6 * abs(b)
    rounds = gen["exchange"]["rounds"]
    assert rounds and all(r["path"].startswith("generated C") for r in rounds)
    # The first round solves the same epigraph (same scenario set, same start) on both paths: same optimum.
    first, first_ref = rounds[0], ref["exchange"]["rounds"][0]
    assert first["scenarios"] == first_ref["scenarios"]
    assert abs(first["set_value"] - first_ref["set_value"]) <= 1e-6 * abs(first_ref["set_value"])
    assert all(r["path"] == "python callback" for r in ref["exchange"]["rounds"])
    # Another payload mass, the same shape: the same key, the cached library, no compile.
    from casadi_codesign import Problem, load_payload

    problem = Problem(*load_payload("panel-b"))
    heavier = replace(problem, payload=replace(problem.payload, mass=1.1 * problem.payload.mass))
    assert rfg.fixed_gain_key(heavier, FAST) == rfg.fixed_gain_key(problem, FAST)
    evaluator = ScenarioEvaluator(heavier, _region(heavier.payload), "fixed")
    builder = rfg.FixedGainRobustEpigraph(heavier, evaluator, [Scenario(1.2 * heavier.payload.mass, (0.02, 0.0))])
    assert builder.path == "c" and builder.library_info["reused"]
    assert nlp_library.NLP_COMPILE_COUNT == before + 2
    theta = heavier.evenly_spaced() + 0.1
    assert builder.scenario_check(theta)["ok"]


def test_background_mode_runs_the_rows_interpreted_and_starts_their_build(tmp_path, monkeypatch, panel_problems):
    """No library cached, background mode: the round's rows run interpreted and their build is requested."""
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path))
    monkeypatch.setenv("CASADI_CODESIGN_COMPILE", "background")
    started = []

    def start_build(digest, request, module):
        started.append((digest, request["formulation"], module))
        return {"started": True, "pid": None, "log": None, "reason": ""}

    monkeypatch.setattr(cg_background, "start_build", start_build)
    problem = panel_problems["panel-b"]
    m = problem.payload.mass
    evaluator = ScenarioEvaluator(problem, Uncertainty(mass=(0.8 * m, 1.2 * m)), "fixed")
    design = rfg.solve_fixed_gain_round(problem, evaluator, [Scenario(m), Scenario(1.2 * m)], starts=1)
    assert design.extras["path"].startswith("interpreted CasADi") and design.extras["scenario_check"]["ok"]
    assert design.extras["background_compile"]["started"]
    key = rfg.fixed_gain_key(problem, runtime.DEFAULT_OPTIONS)
    assert (key, rfg.FORMULATION, "casadi_codesign.formulations.robust_fixed_generated") in started
    assert len(started) == 2  # and the nominal NLP's


@pytest.mark.parametrize("actuation", ["module-thrust", "module-collective"])
def test_fixed_gain_rows_under_other_actuation_modes(actuation):
    """The commanded wrench map M P: the rows' margin is the scipy fixed-gain margin in every actuation mode."""
    from casadi_codesign import Problem, load_payload

    payload, n = load_payload("panel-b")
    problem = Problem(payload, n, actuation=actuation)
    opts = runtime.DEFAULT_OPTIONS.resolve(problem)
    check = rfg.FixedGainRows(problem, opts, interpreted=True).functions["fixed_gain_check"]
    evaluator = ScenarioEvaluator(problem, _region(payload), "fixed")
    theta = problem.evenly_spaced() + np.array([0.2, -0.1, 0.15])
    sc = Scenario(1.1 * payload.mass, (0.02, -0.03), 1.1)
    ref = evaluator.evaluate(theta, sc)
    p = np.r_[number_vector(problem, opts.shift), number_vector(scenario_problem(problem, sc), opts.shift)]
    margin = float(check(np.r_[theta, 0.0], p)[0])
    assert ref.stable and abs(margin - ref.margin) <= 1e-9 * abs(ref.margin)


@pytest.mark.filterwarnings("ignore:ipopt-closed-form.*IPOPT did not converge:RuntimeWarning")
def test_a_failed_scenario_check_repeats_the_round_on_the_callback_epigraph(monkeypatch, panel_problems):
    """A round whose optimum disagrees with the scipy path is solved again on the callback epigraph (short budget)."""
    problem = panel_problems["panel-b"]
    m = problem.payload.mass
    evaluator = ScenarioEvaluator(problem, Uncertainty(mass=(0.8 * m, 1.2 * m)), "fixed")
    failed = {"tolerance": 1e-6, "scenarios": 2, "margin_relative_difference": 1.0, "ok": False}
    monkeypatch.setattr(rfg.FixedGainRobustEpigraph, "scenario_check", lambda self, theta: failed)
    scenarios = [Scenario(m), Scenario(1.2 * m)]
    design = rfg.solve_fixed_gain_round(problem, evaluator, scenarios, starts=1, max_iter=10, path="casadi")
    assert design.extras["path"] == "python callback (after a failed scenario check)"
    assert design.extras["scenario_check"] is failed
    assert design.extras["scenario_set_margin"] == pytest.approx(evaluator.min_margin(design.theta, scenarios))


@pytest.mark.filterwarnings("ignore:ipopt-closed-form.*IPOPT did not converge:RuntimeWarning")
def test_many_modules_keep_the_callback_round(monkeypatch, panel_problems):
    """From GENERATED_BELOW modules on (the rows' C grows fast with N) the round is the callback epigraph's."""
    monkeypatch.setattr(rfg, "GENERATED_BELOW", 3)
    problem = panel_problems["panel-b"]
    m = problem.payload.mass
    evaluator = ScenarioEvaluator(problem, Uncertainty(mass=(0.8 * m, 1.2 * m)), "fixed")
    design = rfg.solve_fixed_gain_round(problem, evaluator, [Scenario(m)], starts=1, max_iter=5)
    assert design.extras["path"] == "python callback (the fixed-gain rows are generated below 3 modules)"


def test_robust_optimize_never_waits_for_a_compiler(tmp_path, monkeypatch, capsys):
    """``optimize --robust`` with nothing cached: interpreted now, both libraries' builds started, and the summary says so."""
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path))
    monkeypatch.delenv("CASADI_CODESIGN_COMPILE", raising=False)  # the command's own mode
    started = []

    def start_build(digest, request, module):
        started.append(request["formulation"])
        return {"started": True, "pid": 1, "log": f"{digest[:16]}.log", "reason": ""}

    monkeypatch.setattr(cg_background, "start_build", start_build)
    compiled = nlp_library.NLP_COMPILE_COUNT
    args = ["optimize", "--payload", "panel-b", "--robust", "--mass-range", "0.568,0.852", "--com-radius", "0.05"]
    args += ["--starts", "1", "--robust-rounds", "1", "--no-refine", "--quiet"]
    monkeypatch.chdir(tmp_path)  # the default layout plot goes to the working directory
    assert main([*args, "--formulation", "ipopt-closed-form", "--json", str(tmp_path / "r.json")]) == 0
    out = capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["panel-b-robust-layout.png"]
    assert nlp_library.NLP_COMPILE_COUNT == compiled  # nothing compiled in this process
    assert sorted(set(started)) == ["ipopt-closed-form", rfg.FORMULATION]
    assert "paths          nominal optimum: interpreted CasADi; exchange rounds: interpreted CasADi" in out
    assert out.count("a compiled version is being built in the background") == 2  # one line per library
    d = json.loads((tmp_path / "r.json").read_text())
    assert d["exchange"]["nominal_path"] == "interpreted CasADi"
    assert d["exchange"]["rounds"][0]["background_compile"]["started"]


def test_the_round_epigraph_shares_the_nominal_part_and_keeps_each_scenarios_rows(panel_problems):
    """A round's rows (nominal part once, then each scenario's) equal each scenario's own rows; Jacobian = differences."""
    problem = panel_problems["panel-b"]
    m = problem.payload.mass
    evaluator = ScenarioEvaluator(problem, _region(problem.payload), "fixed")
    scenarios = [Scenario(m), Scenario(1.15 * m, (0.03, -0.02)), Scenario(0.85 * m, (-0.01, 0.04), 1.1)]
    builder = rfg.FixedGainRobustEpigraph(problem, evaluator, scenarios, path="casadi")
    n = problem.n_modules
    x = np.r_[problem.evenly_spaced() + np.array([0.1, -0.2, 0.05]), 0.1]
    g = builder._g(x, builder.parameter).full().ravel()
    own = builder.rows.functions["fixed_gain_g"]
    for s, column in enumerate(builder.columns):
        assert np.allclose(g[8 * n * s : 8 * n * (s + 1)], own(x, column).full().ravel(), rtol=1e-12, atol=1e-14)
    # The least scenario margin the search sees is the scipy path's (fixed gain, each scenario).
    ref = min(evaluator.evaluate(x[:n], sc).margin for sc in scenarios)
    assert abs(builder.engine(x[:n]).margin - ref) <= 1e-9 * abs(ref)
    J = builder._jac(x, builder.parameter)[1].full()
    fd = central_differences(lambda y: builder._g(y, builder.parameter).full(), x)
    assert np.abs(J - fd).max() <= 1e-6 * np.abs(J).max()
