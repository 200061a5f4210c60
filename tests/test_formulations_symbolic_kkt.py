"""The symbolic ``ipopt-kkt``: rows and derivatives of its NLP, agreement with the closed form and the callback KKT."""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest
from test_vehicle_keepout import as_json, assert_buildable_from_json

from casadi_codesign import Problem, ThrustModule, formulations, load_payload
from casadi_codesign.cost.codegen.numbers import number_vector
from casadi_codesign.cost.codegen.symbolic import CodegenOptions
from casadi_codesign.cost.derivatives import SensitivityEngine
from casadi_codesign.formulations import symbolic_kkt
from casadi_codesign.formulations.comparison import MARGIN_RTOL, rel_diff
from casadi_codesign.formulations.ipopt_nlp import BUILDERS

from _polygons import away_from_vertices, random_polygon


@pytest.fixture(scope="module")
def panel_c():
    payload, n = load_payload("panel-c")
    return Problem(payload, n)


@pytest.fixture(scope="module")
def panel_c_nlp(panel_c):
    return symbolic_kkt.KKTNLP(panel_c)


def _test_point(problem, nlp, rng):
    """A layout off the outline's vertices and a perturbed dual-feasible facet point (symbolic layout of w)."""
    theta = problem.evenly_spaced() + np.array([0.05, -0.1, 0.2])
    assert away_from_vertices(problem.payload, theta, gap=1e-2)
    n, m, nf = nlp.sizes
    V = rng.normal(size=(12 + 2 * m + 1, nf))
    V[12 : 12 + 2 * m] = np.abs(V[12 : 12 + 2 * m])
    return theta, np.r_[theta, 0.2, V.ravel(order="F")]


def _p(problem, nlp, dual_scale):
    """The NLP parameter: the dual scale, then the problem's numbers."""
    return np.r_[dual_scale, number_vector(problem, nlp.options.shift)]


def test_rows_equal_the_callback_formulation(panel_c, panel_c_nlp):
    """Same NLP rows as the independently written callback version (facet-major vs variable-major layout)."""
    nlp = panel_c_nlp
    n, m, nf = nlp.sizes
    theta, w = _test_point(panel_c, nlp, np.random.default_rng(0))
    cb = BUILDERS["ipopt-kkt-callback"](panel_c, SensitivityEngine(panel_c))
    built = cb.build()
    wx, g_cb = built.x, built.g
    fac = symbolic_kkt.facet_solution(w, nlp.sizes, 1.0)  # scaled duals, as the NLP variables
    w_cb = np.r_[
        w[: n + 1], fac["x"].ravel(order="F"), fac["mu_lo"].ravel(order="F"), fac["mu_hi"].ravel(order="F"), fac["nu"]
    ]
    ref = ca.Function("g", [wx], [g_cb])(w_cb).full().ravel()
    g = nlp.functions["nlp_g"](w, _p(panel_c, nlp, cb.dual_scale)).full().ravel()
    facet = g[: 13 * nf].reshape(nf, 13)
    assert np.allclose(facet[:, :12].T, ref[: 12 * nf].reshape(12, nf, order="F"), rtol=0, atol=1e-10)
    assert np.allclose(facet[:, 12], ref[12 * nf : 13 * nf], rtol=1e-10, atol=1e-10)
    assert np.allclose(g[13 * nf :], ref[13 * nf :], rtol=0, atol=1e-12)
    # Stationarity rows are equalities, every other row an inequality >= 0.
    assert np.all(nlp.ubg[: 13 * nf].reshape(nf, 13)[:, :12] == 0)
    assert np.all(np.isinf(nlp.ubg[: 13 * nf].reshape(nf, 13)[:, 12])) and np.all(np.isinf(nlp.ubg[13 * nf :]))


def test_constraint_jacobian_and_hessian_match_finite_differences(panel_c, panel_c_nlp):
    nlp = panel_c_nlp
    fns = nlp.functions
    n = panel_c.n_modules
    rng = np.random.default_rng(1)
    _theta, w = _test_point(panel_c, nlp, rng)
    scale = 3.0
    p = _p(panel_c, nlp, scale)

    def g(x):
        return fns["nlp_g"](x, p).full().ravel()

    g0, jac = (z.full() for z in fns["nlp_jac_g"](w, p))
    assert np.allclose(g0.ravel(), g(w), rtol=0, atol=1e-12)
    cols = [*range(n + 1), *rng.choice(np.arange(n + 1, w.size), 16, replace=False)]
    h = 1e-6
    for c in cols:
        e = np.zeros(w.size)
        e[c] = h
        fd = (g(w + e) - g(w - e)) / (2 * h)
        assert np.abs(fd - jac[:, c]).max() <= 1e-6 * np.abs(jac).max(), c
    lam = rng.normal(size=g0.size)

    def grad_lagrangian(x):
        return fns["nlp_jac_g"](x, p)[1].full().T @ lam

    # nlpsol's Lagrangian gradient is Jᵀλ − e_t; its parameter part is ∂(λᵀg)/∂p.
    out = fns["nlp_grad"](w, p, 1.0, lam)
    e_t = np.zeros(w.size)
    e_t[n] = -1.0
    assert np.allclose(out[2].full().ravel(), jac.T @ lam + e_t, rtol=1e-12, atol=1e-12)
    dp = (lam @ g(w) - lam @ fns["nlp_g"](w, _p(panel_c, nlp, scale * (1 - 1e-6))).full().ravel()) / (scale * 1e-6)
    assert abs(float(out[3][0]) - dp) <= 1e-5 * abs(dp)
    # Hessian of the Lagrangian (upper triangle): exact facet and cross blocks, θθ by differences.
    h = 1e-5
    fd_cols = {}
    for c in cols:
        e = np.zeros(w.size)
        e[c] = h
        fd_cols[c] = (grad_lagrangian(w + e) - grad_lagrangian(w - e)) / (2 * h)
    for name, theta_tol in (("nlp_hess_l", 1e-4), ("nlp_hess_l_zero", None)):
        H = fns[name](w, p, 1.0, lam)
        assert H.sparsity().is_triu()
        H = H.full()
        H = H + np.triu(H, 1).T
        for c, fd in fd_cols.items():
            rows = np.arange(w.size) >= n if c < n else slice(None)
            assert np.abs(fd[rows] - H[rows, c]).max() <= 1e-6 * np.abs(H).max(), (name, c)
            if c < n and theta_tol is not None:
                assert np.abs(fd[:n] - H[:n, c]).max() <= theta_tol * np.abs(H[:n, :n]).max(), (name, c)


def test_graph_values_match_the_scipy_pipeline(panel_c, panel_c_nlp):
    theta = panel_c.evenly_spaced() + np.array([0.05, -0.1, 0.2])
    out = panel_c_nlp.functions["kkt_front"](theta, number_vector(panel_c, panel_c_nlp.options.shift))
    s = SensitivityEngine(panel_c)(theta)
    assert np.allclose(out[0].full().ravel(), s.ubar, rtol=1e-12, atol=1e-12)
    assert np.allclose(out[1].full(), s.K, rtol=0, atol=1e-9 * np.abs(s.K).max())
    assert np.allclose(out[2].full(), s.P, rtol=0, atol=1e-9 * np.abs(s.P).max())
    assert abs(float(out[4]) - s.margin) <= 1e-9 * abs(s.margin)


def _check_facets(problem, design):
    """The returned facet values solve the binding facet's QP: KKT conditions on the scipy pipeline's K, S2."""
    fac = design.extras["kkt_facets"]
    s = SensitivityEngine(problem)(design.theta)
    X, mu_lo, mu_hi, nu = (np.asarray(fac[k], dtype=float) for k in ("x", "mu_lo", "mu_hi", "nu"))
    m = 4 * problem.n_modules
    j = fac["binding_facet"]
    k, a = divmod(j, 2)
    u_a = (problem.u_min, problem.u_max)[a]
    e = np.zeros(m)
    e[k] = 1.0
    lam = mu_lo[j] - mu_hi[j] + nu[j] * e
    x = X[j]
    # Stationarity (S2 times the gradient of the QP Lagrangian): 2x + S2 Kᵀ λ = 0.
    assert np.abs(2 * x + s.P @ lam).max() <= 1e-6 * max(1.0, np.abs(x).max())
    u = s.ubar - s.K @ x  # the QP's input point
    span = problem.u_max - problem.u_min
    # Primal feasibility: on the facet's hyperplane, inside the box.
    assert abs(u[k] - u_a) <= 1e-6 * span
    assert np.all(u >= problem.u_min - 1e-6 * span) and np.all(u <= problem.u_max + 1e-6 * span)
    # Dual feasibility and complementarity.
    scale = max(1.0, np.abs(lam).max())
    assert mu_lo[j].min() >= -1e-9 * scale and mu_hi[j].min() >= -1e-9 * scale
    assert np.abs(mu_lo[j] * (u - problem.u_min)).max() <= 1e-6 * scale * span
    assert np.abs(mu_hi[j] * (problem.u_max - u)).max() <= 1e-6 * scale * span
    # Its distance (x at the stationarity point: ¼ λᵀ Σ_u λ) is the closed-form margin, and so is t.
    dist = np.sqrt(0.25 * lam @ (s.K @ s.P) @ lam)
    assert rel_diff([dist, design.margin]) <= MARGIN_RTOL
    assert rel_diff([fac["t"], design.margin]) <= MARGIN_RTOL
    # The certified dual bound is below the margin and tight.
    assert design.extras["kkt_dual_bound"] <= design.margin * (1 + 1e-12)
    assert rel_diff([design.extras["kkt_dual_bound"], design.margin]) <= MARGIN_RTOL


def _agree(problem, starts, seed, backend, callback_starts):
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        sym = formulations.solve(
            problem, "ipopt-kkt", starts=starts, seed=seed, backend=backend, check_backend="python"
        )
        cf = formulations.solve(problem, "ipopt-closed-form-callback", starts=starts, seed=seed, check_backend="python")
        cb = formulations.solve(
            problem, "ipopt-kkt-callback", starts=callback_starts, seed=seed, check_backend="python"
        )
    assert sym.status.startswith("ok") and cf.status.startswith("ok") and cb.status.startswith("ok")
    assert formulations.path_of(sym) == {"casadi": "interpreted CasADi", "c": "generated C"}[backend]
    assert formulations.path_of(cb) == "python callback" and cb.formulation == "ipopt-kkt-callback"
    check = sym.extras["fixed_iteration_check"]
    assert check["ok"] and check["resolved_with"] is None
    assert problem.buildable(sym.theta)
    assert_buildable_from_json(as_json(sym))
    assert rel_diff([sym.margin, cf.margin]) <= MARGIN_RTOL, (sym.margin, cf.margin)
    assert rel_diff([sym.margin, cb.margin]) <= MARGIN_RTOL, (sym.margin, cb.margin)
    _check_facets(problem, sym)
    return sym


def test_symbolic_kkt_agrees_with_closed_form_and_callback_kkt_on_panel_c(panel_c):
    """Default-run variant: one start, interpreted CasADi (no compile)."""
    _agree(panel_c, starts=1, seed=0, backend="casadi", callback_starts=1)


@pytest.mark.slow
def test_symbolic_kkt_agrees_on_panel_a_in_generated_c():
    payload, n = load_payload("panel-a")
    _agree(Problem(payload, n), starts=4, seed=0, backend="c", callback_starts=1)


@pytest.mark.slow
def test_symbolic_kkt_agrees_on_a_random_polygon_in_generated_c():
    payload = random_polygon(np.random.default_rng(7))
    _agree(Problem(payload, 3), starts=3, seed=1, backend="c", callback_starts=3)


def test_theta_block_omitted_reaches_the_callback_optimum():
    """The Hessian without its θθ block (exact facet and cross blocks) converges to the same KKT point.

    On the ray mount, where it was measured.  On the normal mount the rod direction turns with
    θ on the corner arcs, the θθ block matters more, and the omitted-block Newton steps need
    more than 500 iterations from a start 3° off panel C's optimum (docs/formulations.md).
    """
    payload, n = load_payload("panel-c")
    panel_c = Problem(payload, n, module=ThrustModule(mount="ray"))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        d = formulations.solve(
            panel_c, "ipopt-kkt", starts=1, backend="casadi", theta_block="omitted", check_backend="python"
        )
        ref = formulations.solve(panel_c, "ipopt-closed-form-callback", starts=1, check_backend="python")
    assert d.status.startswith("ok") and d.extras["hessian"].endswith("θθ block omitted")
    assert d.extras["fixed_iteration_check"]["ok"]
    assert rel_diff([d.margin, ref.margin]) <= MARGIN_RTOL, (d.margin, ref.margin)
    _check_facets(panel_c, d)


def test_symbolic_kkt_repairs_a_start_infeasible_for_hover(panel_c):
    theta0 = np.array([3.3, 3.9, 4.5])  # all modules on one side: hover thrust leaves the box
    assert panel_c.evaluate(theta0).margin < 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = formulations.solve(panel_c, "ipopt-kkt", starts=1, theta0=theta0, max_iter=150, backend="casadi")
    assert d.extras["ipopt"]["start_repaired"] is True
    assert d.starts[0].success and d.margin > 0 and d.evaluation.feasible
    assert panel_c.buildable(d.theta)


def test_non_converged_doubling_is_caught(panel_c):
    """One doubling step is far from converged: the check at the optimum catches it and re-solves."""
    crude = CodegenOptions(riccati_iterations=1, lyapunov_iterations=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the engine's scipy fallback warns
        d = formulations.solve(
            panel_c, "ipopt-kkt", starts=1, backend="casadi", codegen_options=crude, check_backend="python"
        )
    check = d.extras["fixed_iteration_check"]
    assert not check["ok"] and check["failed_starts"] == [0]
    assert check["resolved_with"] == "ipopt-kkt-callback"
    assert check["care_residual"] > crude.tolerance
    assert "fixed-iteration check failed" in d.message
    assert formulations.path_of(d) == "python callback (after a failed fixed-iteration check)"
    # The design returned is the callback formulation's: its margin is the scipy pipeline's at θ*.
    assert d.starts[0].success and d.evaluation.feasible
    assert rel_diff([d.margin, SensitivityEngine(panel_c)(d.theta).margin]) <= 1e-12


def test_bad_options_are_refused_before_anything_is_compiled(panel_c, tmp_path):
    from casadi_codesign import ParameterError

    for bad in ({"max_iter": 0}, {"ipopt_options": "tol=1"}, {"agree": 0}, {"agree": True}, {"theta_block": "exact"}):
        with pytest.raises(ParameterError):
            formulations.solve(panel_c, "ipopt-kkt", out_dir=tmp_path, **bad)
    assert not any(tmp_path.iterdir())
