"""Multi-start Nelder–Mead: beats random search, reproducible, canonical, spacing respected."""

import numpy as np

from casadi_codesign import canonical_theta, formulations


def test_best_beats_500_random_layouts(panel_problems):
    prob = panel_problems["panel-b"]
    design = formulations.solve(prob, "nelder-mead", starts=4, seed=0)
    rng = np.random.default_rng(7)
    # Buildable random layouts only (rotors clear of the payload and of each other), as the search's:
    # each angle drawn among the 0.1° samples where one module clears the payload, then checked whole.
    phi = np.radians(np.arange(0.0, 360.0, 0.1))
    clear = phi[prob.single_module_clearance(phi)[1] >= 0]
    buildable = []
    for _ in range(20_000):
        th = rng.choice(clear, prob.n_modules) + rng.uniform(-0.05, 0.05, prob.n_modules) * np.radians(1.0)
        if prob.buildable(th):
            buildable.append(th)
            if len(buildable) == 500:
                break
    assert len(buildable) == 500
    random_best = max(prob.evaluate(th).margin for th in buildable)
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
