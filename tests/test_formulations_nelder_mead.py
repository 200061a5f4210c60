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


def test_plan_geometry_matches_the_model_and_the_keepout_penalty(panel_problems):
    from casadi_codesign.formulations.starts import PlanGeometry

    rng = np.random.default_rng(3)
    for prob in panel_problems.values():
        geo = PlanGeometry(prob)
        thetas = rng.uniform(0, 2 * np.pi, (20, prob.n_modules))
        disks, pen = geo.disks(thetas), geo.penalty(thetas, 2e-8)
        assert geo.penalty(np.zeros((0, prob.n_modules))).shape == (0,)  # no candidate left: no error
        fast = geo.penalty_function(2e-8)  # the SX version the search calls
        assert max(abs(fast(th) - p) for th, p in zip(thetas, pen)) <= 1e-14
        for th, d, p in zip(thetas, disks, pen):
            centres, rotors = prob.plan_view(th)  # the CasADi rigid-body model
            assert np.allclose(d[:, 4], centres, atol=1e-14) and np.allclose(
                d[:, :4].reshape(-1, 2), rotors, atol=1e-14
            )
            assert abs(p - prob.keepout_penalty(th, 2e-8)) <= 1e-14
        # Where the modules sit clear of the outline, the unsigned clearance is the exact (shapely) one.
        phi = np.linspace(0, 2 * np.pi, 90, endpoint=False)
        exact = prob.single_module_clearance(phi)[1]
        clear = exact > 0
        assert np.allclose(geo.module_clearance(phi)[clear], exact[clear], atol=1e-12)


def test_symmetries_found_leave_the_scipy_cost_unchanged(panel_problems):
    from casadi_codesign.formulations.starts import LayoutSymmetry

    rng = np.random.default_rng(8)
    square = LayoutSymmetry.detect(panel_problems["panel-a"], "python")
    assert len(square.transforms) == 8  # the square panel's dihedral group
    for name in ("panel-a", "panel-b"):
        prob = panel_problems[name]
        sym = square if name == "panel-a" else LayoutSymmetry.detect(prob, "python")
        th = rng.uniform(0, 2 * np.pi, prob.n_modules)
        ref = prob.evaluate(th, backend="python")
        for s, o in sym.transforms:
            ev = prob.evaluate(s * th + o, backend="python", wrap=True)
            assert abs(ev.margin - ref.margin) <= 1e-9 * abs(ref.margin)
            assert abs(ev.h2_cost - ref.h2_cost) <= 1e-9 * ref.h2_cost
    # panel-b is not symmetric under a quarter turn: that transform must not be accepted.
    prob = panel_problems["panel-b"]
    assert (1, np.pi / 2) not in [(s, round(o, 12)) for s, o in LayoutSymmetry.detect(prob, "python").transforms]
    th = rng.uniform(0, 2 * np.pi, prob.n_modules)
    assert abs(prob.cost(th + np.pi / 2, "python")[0] - prob.cost(th, "python")[0]) > 1e-6


def test_screened_starts_are_buildable_distinct_and_best_first(panel_problems):
    from casadi_codesign.formulations.starts import (
        LayoutSymmetry,
        batch_margins,
        buildable_candidates,
        draw_starts,
        screened_starts,
    )

    prob = panel_problems["panel-c"]
    rng = np.random.default_rng(1)
    cands = buildable_candidates(prob, 40, rng)
    first = prob.evenly_spaced()
    starts = screened_starts(
        prob,
        6,
        first,
        cands,
        batch_margins(prob, "casadi"),
        fill=lambda: draw_starts(prob.n_modules, 6, rng, first)[1:],
        symmetry=LayoutSymmetry(),
    )
    assert len(starts) == 6 and np.array_equal(starts[0], canonical_theta(prob.evenly_spaced()))
    margins = [prob.evaluate(th, backend="python").margin for th in starts[1:]]
    assert all(prob.buildable(th) for th in starts[1:]) and margins == sorted(margins, reverse=True)
    best = max(prob.evaluate(th, backend="python").margin for th in cands)
    assert abs(margins[0] - best) <= 1e-9 * abs(best)
    for i, a in enumerate(starts):
        for b in starts[:i]:
            assert LayoutSymmetry.distance(a, LayoutSymmetry().orbit(b)).min() > 1e-2


def test_merged_starts_are_reported_as_not_converged(panel_problems):
    prob = panel_problems["panel-a"]
    design = formulations.solve(prob, "nelder-mead", starts=6, seed=0, backend="casadi", check_backend=None)
    info = design.extras["nelder_mead"]
    # The optimum of the square panel: one module on each diagonal (checked on the scipy path).
    corner = prob.evaluate(np.radians([45.0, 135.0, 225.0, 315.0]), backend="python").margin
    assert abs(design.margin - corner) <= 1e-7 * corner and prob.buildable(design.theta)
    assert design.evaluations == sum(s.evaluations for s in design.starts)
    assert info["merged_starts"], "the screened starts of panel-a lie in the optimum's basin"
    from casadi_codesign.formulations.starts import LayoutSymmetry

    sym = LayoutSymmetry([(d["sign"], d["offset_rad"]) for d in info["symmetries"]])
    for k, target in info["merged_starts"].items():
        s, t = design.starts[int(k)], design.starts[target]
        assert not s.success and not s.budget_stopped and "not converged" in s.message and t.success
        assert LayoutSymmetry.distance(s.theta, sym.orbit(t.theta)).min() <= info["merge_radius_rad"] + 1e-12
        assert s.margin <= t.margin + 1e-9
    assert design.status == "ok"
