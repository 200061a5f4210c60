"""The symbolic ``ipopt-closed-form``: derivatives against finite differences, agreement with the callback version."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from test_vehicle_keepout import as_json, assert_buildable_from_json

from casadi_codesign import Problem, formulations, load_payload
from casadi_codesign.cost import SPACING_TOLERANCE as SPACING_TOL
from casadi_codesign.cost.codegen import CodegenOptions
from casadi_codesign.errors import ParameterError
from casadi_codesign.formulations import ipopt_symbolic, nlp_library
from casadi_codesign.formulations.comparison import MARGIN_RTOL, rel_diff
from casadi_codesign.vehicle.keepout import disk_centres, disk_radii, edge_distances

from _polygons import away_from_vertices, random_polygon


def _fd_jacobian(fn, x, p, h=1e-6):
    cols = []
    for e in np.eye(x.size):
        cols.append((fn(x + h * e, p).full() - fn(x - h * e, p).full()).ravel() / (2 * h))
    return np.column_stack(cols)


@pytest.mark.parametrize("form", ipopt_symbolic.ROW_FORMS)
def test_constraint_jacobian_matches_finite_differences(form):
    payload, n = load_payload("panel-c")
    problem = Problem(payload, n)
    nlp = ipopt_symbolic.SymbolicNLP(problem, form=form)
    theta = problem.evenly_spaced() + np.array([0.05, -0.1, 0.2])
    assert away_from_vertices(payload, theta, gap=1e-2)
    x = np.r_[theta, 0.2]
    g, jac = (z.full() for z in nlp.functions["nlp_jac_g"](x, nlp.parameter))
    assert np.allclose(g.ravel(), nlp.functions["nlp_g"](x, nlp.parameter).full().ravel(), rtol=0, atol=1e-13)
    fd = _fd_jacobian(nlp.functions["nlp_g"], x, nlp.parameter)
    scale = np.abs(jac).max()
    assert np.abs(jac - fd).max() <= 1e-6 * scale
    # The Lagrangian gradient (used by nlpsol for the final multipliers) is Jᵀλ - e_t.
    lam = np.random.default_rng(0).normal(size=g.size)
    grad = nlp.functions["nlp_grad"](x, nlp.parameter, 1.0, lam)[2].full().ravel()
    assert np.allclose(grad, jac.T @ lam + np.r_[np.zeros(n), -1.0], rtol=1e-12, atol=1e-12)


def test_exact_lagrangian_hessian_matches_finite_differences_of_the_exact_gradient():
    """``nlp_hess_l`` (implicit second derivatives, adjoint Lyapunov solves) against central
    differences of ``nlp_grad``, whose Jacobian is itself checked against differences of ``g``."""
    payload, n = load_payload("panel-a")
    problem = Problem(payload, n)  # panel-a: spacing and payload keep-out rows in the Lagrangian too
    nlp = ipopt_symbolic.SymbolicNLP(problem, hessian="exact")
    rng = np.random.default_rng(3)
    theta = problem.evenly_spaced() + rng.normal(0.0, 0.05, n)
    assert away_from_vertices(payload, theta, gap=1e-2)
    x = np.r_[theta, 0.2]
    lam = rng.uniform(0.1, 1.0, nlp.lbg.size)
    upper = nlp.functions["nlp_hess_l"](x, nlp.parameter, 1.0, lam).full()
    assert np.array_equal(upper, np.triu(upper))
    hess = upper + np.triu(upper, 1).T

    def grad(z):
        return nlp.functions["nlp_grad"](z, nlp.parameter, 1.0, lam)[2].full().ravel()

    h = 1e-5
    fd = np.column_stack([(grad(x + h * e) - grad(x - h * e)) / (2 * h) for e in np.eye(x.size)])
    assert np.abs(hess - fd).max() <= 1e-6 * np.abs(fd).max()
    assert np.abs(fd).max() > 1.0  # the check is not on a vanishing Hessian


def test_exact_hessian_reaches_the_lbfgs_optimum_and_agree_stops_the_starts():
    payload, n = load_payload("panel-c")
    problem = Problem(payload, n)
    kw = {"starts": 1, "seed": 0, "backend": "casadi", "check_backend": "python"}
    exact = formulations.solve(problem, "ipopt-closed-form", hessian="exact", **kw)
    lbfgs = formulations.solve(problem, "ipopt-closed-form", **kw)
    assert exact.extras["hessian"].startswith("exact") and lbfgs.extras["hessian"].startswith("L-BFGS")
    assert exact.status == "ok" and exact.extras["fixed_iteration_check"]["ok"]
    assert rel_diff([exact.margin, lbfgs.margin]) <= MARGIN_RTOL
    with pytest.raises(ParameterError, match="hessian must be one of"):
        formulations.solve(problem, "ipopt-closed-form", hessian="newton", **kw)
    # The agree stopping rule: with agree=1 the search ends after its first converged start,
    # which is the evenly spaced one, as in the single-start run above.
    stopped = formulations.solve(problem, "ipopt-closed-form", agree=1, **{**kw, "starts": 3})
    assert stopped.extras["starts_run"] == 1 and len(stopped.starts) == 1
    assert "stopped after 1 of 3 starts" in stopped.message and stopped.status == "ok"
    assert np.array_equal(stopped.theta, lbfgs.theta) and stopped.margin == lbfgs.margin
    with pytest.raises(ParameterError, match="agree must be a positive integer"):
        formulations.solve(problem, "ipopt-closed-form", agree=0, **kw)


def test_keepout_rows_are_in_the_nlp_and_match_an_independent_distance():
    """The NLP's last rows are the payload keep-out: min over edges equals numpy's disk-to-outline distance."""
    payload, n = load_payload("panel-c")
    problem = Problem(payload, n)
    nlp = ipopt_symbolic.SymbolicNLP(problem)
    theta = problem.evenly_spaced() + np.array([0.05, -0.1, 0.2])
    g = nlp.functions["nlp_g"](np.r_[theta, 0.2], nlp.parameter).full().ravel()
    n_edges = payload.outline.shape[0]
    n_pairs = n * (n - 1) // 2
    assert g.size == 8 * n + n_pairs + 5 * n * n_edges
    keepout = g[8 * n + n_pairs :].reshape(n, 5, n_edges)
    ev = problem.evaluate(theta)
    centres = disk_centres(ev.module_centres[:2].T, ev.rotor_positions[:2].T)
    dist = edge_distances(centres, payload.outline)
    need = disk_radii(problem.module) + problem.module.rotor_gap
    assert np.allclose(keepout.min(axis=2), dist**2 - need[None, :] ** 2, rtol=0, atol=1e-12)
    # Sign agrees with the exact (shapely) clearance of the same layout.
    assert (keepout.min() >= 0) == ev.buildable


def test_graph_margin_and_residuals_match_the_scipy_pipeline():
    payload = random_polygon(np.random.default_rng(3))
    problem = Problem(payload, 3)
    nlp = ipopt_symbolic.SymbolicNLP(problem)
    theta = np.array([0.3, 2.4, 4.4])
    vals = nlp.check_at(theta)
    ref = problem.evaluate(theta).margin
    assert abs(vals["margin"] - ref) <= 1e-9 * abs(ref)
    assert vals["care_residual"] <= 1e-9 and vals["lyapunov_residual"] <= 1e-9


def _agree(problem, starts, seed):
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        sym = formulations.solve(
            problem, "ipopt-closed-form", starts=starts, seed=seed, backend="casadi", check_backend="python"
        )
        cb = formulations.solve(problem, "ipopt-closed-form-callback", starts=starts, seed=seed, check_backend="python")
    assert sym.status.startswith("ok") and cb.status.startswith("ok")
    assert sym.extras["path"] == "interpreted CasADi"
    assert formulations.path_of(cb) == "python callback"
    check = sym.extras["fixed_iteration_check"]
    assert check["ok"] and check["resolved_with"] is None
    assert check["margin_relative_difference"] <= ipopt_symbolic.CHECK_TOLERANCE
    assert problem.spacing_violation(sym.theta) <= SPACING_TOL
    # Status ok implies buildable, checked from the JSON alone (shapely disks and arms).
    assert problem.buildable(sym.theta)
    assert_buildable_from_json(as_json(sym))
    # The returned margin is the scipy pipeline's at θ*, independent of the NLP graph.
    assert rel_diff([sym.margin, cb.margin]) <= MARGIN_RTOL, (sym.margin, cb.margin)
    return sym


@pytest.mark.parametrize("name", ["panel-a", "panel-b", "panel-c"])
def test_symbolic_and_callback_agree_on_presets(name):
    payload, n = load_payload(name)
    _agree(Problem(payload, n), starts=2, seed=0)


def test_symbolic_and_callback_agree_on_a_random_polygon():
    payload = random_polygon(np.random.default_rng(7))
    _agree(Problem(payload, 3), starts=3, seed=1)


def test_non_converged_doubling_is_caught():
    """One doubling step is far from converged: the check at the optimum must catch it and re-solve."""
    payload, n = load_payload("panel-c")
    problem = Problem(payload, n)
    crude = CodegenOptions(riccati_iterations=1, lyapunov_iterations=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the engine's scipy fallback warns
        d = formulations.solve(
            problem, "ipopt-closed-form", starts=1, backend="casadi", codegen_options=crude, check_backend="python"
        )
    check = d.extras["fixed_iteration_check"]
    assert not check["ok"]
    assert check["resolved_with"] == "ipopt-closed-form-callback"
    assert check["care_residual"] > crude.tolerance
    assert "fixed-iteration check failed" in d.message
    ref = formulations.solve(problem, "ipopt-closed-form-callback", starts=1, check_backend="python")
    assert rel_diff([d.margin, ref.margin]) <= MARGIN_RTOL


def test_generated_c_nlp_is_cached_and_agrees(tmp_path, capsys):
    payload, n = load_payload("panel-c")
    problem = Problem(payload, n)
    opts = CodegenOptions(compiler_flags=("-O0",))
    before = nlp_library.NLP_COMPILE_COUNT
    d1 = formulations.solve(
        problem, "ipopt-closed-form", starts=1, codegen_options=opts, out_dir=tmp_path, check_backend="python"
    )
    # The first use says it is compiling; its build time is reported apart from the search.
    assert "compiling the generated NLP of ipopt-closed-form for panel-c" in capsys.readouterr().err
    assert d1.compile_time >= d1.extras["nlp_library"]["compile_seconds"] > 0
    d2 = formulations.solve(
        problem, "ipopt-closed-form", starts=1, codegen_options=opts, out_dir=tmp_path, check_backend="python"
    )
    assert "compiling" not in capsys.readouterr().err
    assert nlp_library.NLP_COMPILE_COUNT == before + 1
    assert d1.extras["path"] == "generated C" and not d1.extras["nlp_library"]["reused"]
    assert d2.extras["nlp_library"]["reused"]
    # A corrupted cached library is never loaded: it is detected by its SHA-256 and rebuilt once.
    library = Path(d2.extras["nlp_library"]["library"])
    with open(library, "r+b") as fh:
        fh.truncate(library.stat().st_size // 2)
    with pytest.warns(RuntimeWarning, match="does not match its recorded SHA-256|has .* bytes"):
        d3 = formulations.solve(
            problem, "ipopt-closed-form", starts=1, codegen_options=opts, out_dir=tmp_path, check_backend="python"
        )
    assert nlp_library.NLP_COMPILE_COUNT == before + 2 and not d3.extras["nlp_library"]["reused"]
    assert np.array_equal(d3.theta, d1.theta) and d3.margin == d1.margin
    interp = formulations.solve(problem, "ipopt-closed-form", starts=1, backend="casadi", check_backend="python")
    assert np.allclose(d1.theta, interp.theta, atol=1e-7)
    assert rel_diff([d1.margin, interp.margin]) <= 1e-9


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc to find the compiler")
def test_kill_9_during_the_nlp_compile_kills_the_compiler_group_and_removes_the_stage(tmp_path):
    """The NLP compile runs under the cost compiler's watchdog (a stand-in compiler given by ``CC``)."""
    import stat
    import textwrap

    from test_cost_codegen_faults import _kill_parent_during_compile

    stub = tmp_path / "stub-cc"
    stub.write_text('#!/bin/sh\necho tmp > "$TMPDIR/cc1.s"; sleep 60 & sleep 60; wait\n')
    stub.chmod(stub.stat().st_mode | stat.S_IXUSR)
    folder = tmp_path / "nlp"
    script = textwrap.dedent(f"""
        import os
        os.environ["CC"] = {str(stub)!r}
        from casadi_codesign import Problem, load_payload
        from casadi_codesign.formulations.nlp_library import nlp_library
        nlp_library(Problem(load_payload("panel-a")[0], 2, clearance=0.0), out_dir={str(folder)!r})
    """)
    _kill_parent_during_compile(script, folder)
    assert not list(folder.glob("libcodesign_nlp_*")) and not list(folder.glob("*.json"))


def test_cli_hessian_option_is_refused_for_other_formulations(capsys):
    from casadi_codesign.cli import main

    assert main(["optimize", "--formulation", "nelder-mead", "--hessian", "exact", "--no-plot", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--hessian applies to ipopt-closed-form only" in err and "Traceback" not in err
    assert main(["optimize", "--robust", "--hessian", "exact", "--no-plot", "--quiet"]) == 2
    assert "Traceback" not in capsys.readouterr().err
