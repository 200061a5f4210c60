"""Multi-start Nelder–Mead: beats random search, reproducible, canonical, spacing respected."""

import numpy as np

from casadi_codesign import canonical_theta, formulations

from conftest import random_feasible_theta


def test_best_beats_500_random_layouts(panel_problems):
    prob = panel_problems["panel-b"]
    design = formulations.solve(prob, "nelder-mead", starts=4, seed=0)
    rng = np.random.default_rng(7)
    random_best = max(prob.evaluate(random_feasible_theta(prob, rng)).margin for _ in range(500))
    assert design.margin > random_best
    assert design.problem.spacing_violation(design.theta) <= 1e-6
    # The check backend (literal QPs) agrees with the closed form at the optimum.
    assert abs(design.evaluation.margin_qp - design.margin) <= 1e-7 * abs(design.margin)


def test_seeded_runs_are_reproducible_and_canonical(panel_problems):
    prob = panel_problems["panel-c"]
    a = formulations.solve(prob, "nelder-mead", starts=3, seed=11, max_evaluations=300)
    b = formulations.solve(prob, "nelder-mead", starts=3, seed=11, max_evaluations=300)
    c = formulations.solve(prob, "nelder-mead", starts=3, seed=12, max_evaluations=300)
    assert np.array_equal(a.theta, b.theta) and a.margin == b.margin and a.evaluations == b.evaluations
    assert [s.theta0.tolist() for s in a.starts] != [s.theta0.tolist() for s in c.starts]
    assert np.array_equal(a.theta, canonical_theta(a.theta))
    assert len(a.starts) == 3 and a.evaluations == sum(s.evaluations for s in a.starts)
    # Every intermediate of the best layout is on the result.
    ev = a.evaluation
    assert ev.K.shape == (12, 12) and ev.Sigma_u.shape == (12, 12) and ev.S1.shape == (12, 12)
