"""The adjoint Jacobian of the symbolic closed-form NLP: against the forward one, finite differences and scipy."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from casadi_codesign import Problem, formulations, load_payload
from casadi_codesign.errors import ParameterError
from casadi_codesign.formulations import ipopt_symbolic
from casadi_codesign.formulations.closed_form_adjoint import ADJOINT_FROM, keepout_rows
from casadi_codesign.formulations.comparison import MARGIN_RTOL, rel_diff
from casadi_codesign.formulations.ipopt_nlp import spacing_constraints
from casadi_codesign.formulations.starts import buildable_candidates, draw_starts, screened_starts, spread_layouts
from casadi_codesign.formulations.symbolic_nlp import SymbolicNLP, resolve_jacobian
from casadi_codesign.scaling_study import random_buildable_layouts, scaling_payload

from _polygons import away_from_vertices, random_polygon


def _problem(case: str) -> Problem:
    if case.startswith("platform"):
        n = int(case.removeprefix("platform"))
        return Problem(scaling_payload(n), n)
    if case == "random-polygon":
        return Problem(random_polygon(np.random.default_rng(5), vertices=7), 4)
    payload, n = load_payload(case)
    return Problem(payload, n)


def _layout(problem: Problem, rng: np.random.Generator) -> np.ndarray:
    """A perturbed evenly spaced layout whose angles are away from the outline's vertices (no kink)."""
    while True:
        theta = problem.evenly_spaced() + rng.uniform(-0.08, 0.08, problem.n_modules)
        if away_from_vertices(problem.payload, theta, gap=2e-3):
            return theta


@pytest.mark.parametrize(
    ("case", "form"),
    [("platform12", "sqrt"), ("platform12", "squared"), ("panel-c", "sqrt"), ("random-polygon", "sqrt")],
)
def test_adjoint_and_forward_jacobians_agree_and_match_finite_differences(case, form):
    problem = _problem(case)
    n = problem.n_modules
    forward = SymbolicNLP(problem, form=form, jacobian="forward")
    adjoint = SymbolicNLP(problem, form=form, jacobian="adjoint")
    assert (forward.jacobian, adjoint.jacobian) == ("forward", "adjoint")
    rng = np.random.default_rng(11)
    for _ in range(2):
        theta = _layout(problem, rng)
        x = np.r_[theta, 0.3 * problem.evaluate(theta).margin]
        g_f, J_f = (z.full() for z in forward.functions["nlp_jac_g"](x, forward.parameter))
        g_a, J_a = (z.full() for z in adjoint.functions["nlp_jac_g"](x, adjoint.parameter))
        assert np.abs(g_a - g_f).max() <= 1e-12 * np.abs(g_f).max()
        assert np.abs(J_a - J_f).max() <= 1e-9 * np.abs(J_f).max()
        # Central differences of the adjoint NLP's own rows.
        h = 1e-6
        g = adjoint.functions["nlp_g"]
        fd = np.column_stack(
            [
                (g(x + h * e, adjoint.parameter).full() - g(x - h * e, adjoint.parameter).full()).ravel() / (2 * h)
                for e in np.eye(n + 1)
            ]
        )
        rows = 8 * n if form == "sqrt" else 16 * n
        assert np.abs(J_a[:rows] - fd[:rows]).max() <= 1e-6 * np.abs(J_a[:rows]).max()
        assert np.abs(J_a[:rows, :n]).max() > 1e-2  # the angle columns are not vanishing
        # Margin and residuals of both graphs against the scipy pipeline.
        ref = problem.evaluate(theta, backend="python", wrap=True).margin
        for nlp in (forward, adjoint):
            vals = nlp.check_at(theta)
            assert abs(vals["margin"] - ref) <= 1e-9 * abs(ref)
            assert vals["care_residual"] <= 1e-9 and vals["lyapunov_residual"] <= 1e-9
    # The Lagrangian gradient of the adjoint NLP is Jᵀλ − e_t.
    lam = rng.normal(size=g_a.size)
    grad = adjoint.functions["nlp_grad"](x, adjoint.parameter, 1.0, lam)[2].full().ravel()
    assert np.allclose(grad, J_a.T @ lam + np.r_[np.zeros(n), -1.0], rtol=1e-12, atol=1e-10)


@pytest.mark.slow
def test_adjoint_jacobian_on_32_modules():
    problem = _problem("platform32")
    forward, adjoint = (SymbolicNLP(problem, jacobian=j) for j in ("forward", "adjoint"))
    theta = _layout(problem, np.random.default_rng(2))
    x = np.r_[theta, 1.0]
    J_f, J_a = (nlp.functions["nlp_jac_g"](x, nlp.parameter)[1].full() for nlp in (forward, adjoint))
    assert np.abs(J_a - J_f).max() <= 1e-9 * np.abs(J_f).max()


@pytest.mark.parametrize("case", ["panel-a", "panel-b", "panel-c", "random-polygon"])
def test_keepout_rows_equal_the_written_out_rows(case):
    problem = _problem(case)
    n = problem.n_modules
    th = ca.MX.sym("theta", n)
    rows, jac = keepout_rows(problem, th)
    ref = spacing_constraints(problem, th)
    f = ca.Function("f", [th], [rows, jac, ref, ca.jacobian(ref, th)])
    got_rows, got_jac, want_rows, want_jac = (z.full() for z in f(_layout(problem, np.random.default_rng(4))))
    assert got_rows.shape == want_rows.shape and got_jac.shape == want_jac.shape
    assert np.abs(got_rows - want_rows).max() <= 1e-12 * np.abs(want_rows).max()
    assert np.abs(got_jac - want_jac).max() <= 1e-12 * np.abs(want_jac).max()
    assert np.abs(want_jac).max() > 0.1


def test_jacobian_choice_and_refusals():
    large = _problem(f"platform{ADJOINT_FROM}")
    assert resolve_jacobian(large)[0] == "adjoint"
    assert resolve_jacobian(large, hessian="exact")[0] == "forward"
    assert resolve_jacobian(large, jacobian="forward") == ("forward", None)
    assert resolve_jacobian(_problem("panel-c"))[0] == "forward"
    with pytest.raises(ParameterError, match="L-BFGS Hessian only"):
        resolve_jacobian(large, hessian="exact", jacobian="adjoint")
    with pytest.raises(ParameterError, match="jacobian must be one of"):
        resolve_jacobian(large, jacobian="reverse")


def test_adjoint_solve_matches_the_forward_solve():
    """Same NLP, Jacobians equal to rounding: the two forms reach the same optimum, checked on scipy."""
    problem = _problem("platform12")
    kw = {"starts": 1, "seed": 0, "backend": "casadi", "check_backend": "python", "agree": None}
    adjoint = formulations.solve(problem, "ipopt-closed-form", **kw)
    forward = formulations.solve(problem, "ipopt-closed-form", jacobian="forward", **kw)
    assert adjoint.extras["jacobian"] == ipopt_symbolic.JACOBIAN_TEXT["adjoint"]
    assert forward.extras["jacobian"] == ipopt_symbolic.JACOBIAN_TEXT["forward"]
    for d in (adjoint, forward):
        assert d.status.startswith("ok") and d.extras["fixed_iteration_check"]["ok"]
        assert problem.buildable(d.theta)
    assert rel_diff([adjoint.margin, forward.margin]) <= MARGIN_RTOL
    assert rel_diff([adjoint.margin, problem.evaluate(adjoint.theta, backend="python").margin]) <= 1e-12


def test_starts_are_buildable_when_modules_nearly_fill_the_curve():
    """64 modules on the platform: module-by-module draws run out of room, the spread layouts fill in."""
    problem = _problem("platform64")
    rng = np.random.default_rng(0)
    first = problem.evenly_spaced()
    starts = screened_starts(
        problem,
        3,
        first,
        buildable_candidates(problem, 2 * 4, rng),
        lambda thetas: -np.arange(len(thetas), dtype=float),
        fill=lambda: draw_starts(problem.n_modules, 3, rng, first)[1:],
        spread=lambda missing: spread_layouts(problem, 4 * missing, rng.spawn(1)[0]),
    )
    assert len(starts) == 3
    n = problem.n_modules
    for theta in starts[1:]:
        centres, _ = problem.plan_view(theta)
        d = np.linalg.norm(centres[:, None] - centres[None], axis=-1)[np.triu_indices(n, 1)]
        assert d.min() >= problem.clearance  # spacing, from the plan view alone
        assert problem.clearance_report(theta).payload_clearance >= 0


@pytest.mark.slow
def test_64_modules_beat_the_random_baseline(tmp_path):
    """The N = 64 goal's quality half: generated C, adjoint Jacobian, buildable, above 64 random layouts."""
    problem = _problem("platform64")
    d = formulations.solve(problem, "ipopt-closed-form", starts=2, seed=0, out_dir=tmp_path, check_backend="python")
    assert d.extras["jacobian"] == ipopt_symbolic.JACOBIAN_TEXT["adjoint"] and d.extras["path"] == "generated C"
    assert d.status.startswith("ok") and d.extras["fixed_iteration_check"]["ok"]
    assert problem.clearance_report(d.theta).buildable
    layouts = random_buildable_layouts(problem, 64, np.random.default_rng(0))
    best = np.nanmax(problem.cost_batch(layouts, backend="python").margins)
    assert d.margin >= best
