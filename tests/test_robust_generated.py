"""Robust design on the generated NLP: scenarios as parameter vectors of one library (rescheduled gain)."""

from __future__ import annotations

import numpy as np

from casadi_codesign import Problem, load_payload
from casadi_codesign.cost.robust import ScenarioEvaluator, scenario_problem
from casadi_codesign.formulations import nlp_library
from casadi_codesign.formulations.robust import solve_robust
from casadi_codesign.formulations.robust_generated import GeneratedRobustEpigraph
from casadi_codesign.payload.uncertainty import Scenario, Uncertainty

from conftest import central_differences


def _region(payload):
    return Uncertainty(mass=(0.8 * payload.mass, 1.2 * payload.mass), com_radius=0.05)


def test_robust_rows_are_each_scenarios_scipy_rows():
    """The epigraph's rows of every scenario (one library, scenario numbers as p) against the scipy pipeline."""
    problem = Problem(*load_payload("panel-b"))
    scenarios = [Scenario(problem.payload.mass), Scenario(1.15 * problem.payload.mass, (0.03, -0.04))]
    builder = GeneratedRobustEpigraph(problem, scenarios, path="casadi")
    n = problem.n_modules
    theta = problem.evenly_spaced() + np.array([0.1, -0.2, 0.05])
    t = 0.1
    g = builder._g(np.r_[theta, t], builder.parameter).full().ravel()
    for s, sc in enumerate(scenarios):
        ev = scenario_problem(problem, sc).evaluate(theta, backend="python")
        sigma = np.sqrt(np.diag(ev.Sigma_u))
        slack = np.column_stack([ev.ubar - problem.u_min, problem.u_max - ev.ubar]).ravel()
        rows = slack - t * np.repeat(sigma, 2)
        assert np.allclose(g[8 * n * s : 8 * n * (s + 1)], rows, rtol=1e-9, atol=1e-12)
    margins = [scenario_problem(problem, sc).evaluate(theta, backend="python").margin for sc in scenarios]
    assert abs(builder.engine(theta).margin - min(margins)) <= 1e-9 * abs(min(margins))
    # The keep-out rows after them: the nominal NLP's documented rows, written out here.
    import casadi as ca

    from casadi_codesign.formulations.ipopt_nlp import spacing_constraints

    th = ca.MX.sym("theta", n)
    keep = ca.Function("keep", [th], [spacing_constraints(problem, th)])(theta).full().ravel()
    assert keep.size > 0 and g.size == 8 * n * len(scenarios) + keep.size
    assert np.allclose(g[8 * n * len(scenarios) :], keep, rtol=1e-12, atol=1e-12)
    # The Jacobian is that of the rows (central differences).
    x = np.r_[theta, t]
    J = builder._jac(x, builder.parameter)[1].full()
    fd = central_differences(lambda y: builder._g(y, builder.parameter).full(), x)
    assert np.abs(J - fd).max() <= 1e-6 * np.abs(J).max()


def test_robust_ipopt_closed_form_matches_the_callback_epigraph(tmp_path, monkeypatch):
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path))
    problem = Problem(*load_payload("panel-b"))
    unc = _region(problem.payload)
    kw = dict(gain="rescheduled", starts=2, rounds=2)
    before = nlp_library.NLP_COMPILE_COUNT
    gen = solve_robust(problem, unc, formulation="ipopt-closed-form", **kw)
    assert nlp_library.NLP_COMPILE_COUNT <= before + 1  # one library for the nominal search and every round
    ref = solve_robust(problem, unc, formulation="ipopt-closed-form-callback", **kw)
    a, b = gen.robust_evaluation.worst_margin, ref.robust_evaluation.worst_margin
    assert abs(a - b) <= 1e-6 * abs(b)
    # The worst case recomputed on the scipy path from the region alone (the reported one also holds every
    # scenario found binding in the search, so it can only be lower): an independent check of the rounds.
    check = ScenarioEvaluator(problem, unc, "rescheduled").worst_case(gen.robust.theta)
    assert a <= check.worst_margin + 1e-12 and abs(check.worst_margin - a) <= 1e-6 * abs(a)
    assert gen.nominal.extras["path"] == "generated C"
    # Each round says what it ran on: the generated library here, the callbacks for the reference.
    assert gen.rounds and all(r["path"].startswith("generated C") for r in gen.rounds)
    assert all(r["path"] == "python callback" for r in ref.rounds)
    assert gen.to_dict()["exchange"]["nominal_path"] == "generated C"
