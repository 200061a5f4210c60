"""The generated NLP of ``ipopt-closed-form`` takes the problem's numbers as parameters: one build per shape.

The parametric graph of one problem, called with the numbers of another of the same shape
(random payload mass, centre of mass, inertia, module mass and inertia, yaw drag, thrust
limits, weights), must give that problem's scipy margin and margin rows; the library is
keyed by the shape alone, so a second mass does not compile again.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from casadi_codesign import Problem, formulations, load_payload
from casadi_codesign.cost.codegen import CodegenOptions
from casadi_codesign.cost.codegen.numbers import N_NUMBERS, number_vector, shape_hash, shape_record
from casadi_codesign.formulations import nlp_library
from casadi_codesign.formulations.symbolic_nlp import SymbolicNLP

from conftest import draw_numbers


def _scipy_rows(problem: Problem, theta, t) -> np.ndarray:
    """The margin rows ``s − tσ`` (rotor k lower, rotor k upper) from the scipy pipeline."""
    ev = problem.evaluate(theta, backend="python")
    sigma = np.sqrt(np.diag(ev.Sigma_u))
    slack = np.column_stack([ev.ubar - problem.u_min, problem.u_max - ev.ubar]).ravel()
    return slack - t * np.repeat(sigma, 2)


@pytest.mark.parametrize(("preset", "jacobian"), [("panel-a", "forward"), ("panel-b", "adjoint")])
def test_parametric_nlp_equals_the_scipy_path_at_random_numbers(preset, jacobian):
    base = Problem(*load_payload(preset))
    nlp = SymbolicNLP(base, jacobian=jacobian)
    assert nlp.parameter.size == N_NUMBERS and nlp.jacobian == jacobian
    rng = np.random.default_rng(7)
    n = base.n_modules
    for _ in range(3):
        drawn = draw_numbers(base, rng)
        assert shape_hash(drawn, nlp.options) == shape_hash(base, nlp.options)
        p = number_vector(drawn, nlp.options.shift)
        assert not np.allclose(p, nlp.parameter)
        theta = base.evenly_spaced() + rng.uniform(-0.15, 0.15, n)
        out = nlp.functions["nlp_check"](np.r_[theta, 0.0], p)
        ref = drawn.evaluate(theta, backend="python").margin
        assert abs(float(out[0]) - ref) <= 1e-9 * abs(ref)
        assert float(out[1]) <= 1e-9 and float(out[2]) <= 1e-9
        t = 0.5 * ref
        g = nlp.functions["nlp_g"](np.r_[theta, t], p).full().ravel()
        rows = _scipy_rows(drawn, theta, t)
        assert np.allclose(g[: rows.size], rows, rtol=1e-9, atol=1e-9 * np.abs(rows).max())
        # The Jacobian is the one of the drawn problem's own graph (numbers as constants there).
        own = SymbolicNLP(drawn, nlp.options, jacobian=jacobian)
        x = np.r_[theta, t]
        J = nlp.functions["nlp_jac_g"](x, p)[1].full()
        J_own = own.functions["nlp_jac_g"](x, own.parameter)[1].full()
        assert np.allclose(J, J_own, rtol=1e-9, atol=1e-9 * np.abs(J_own).max())


def test_shape_record_leaves_out_numbers_and_keeps_geometry():
    base = Problem(*load_payload("panel-a"))
    opts = CodegenOptions().resolve(base)
    heavier = Problem(base.payload.with_mass(1.3), 4)
    assert shape_record(heavier) == shape_record(base)
    assert shape_hash(heavier, opts) == shape_hash(base, opts)
    other_count = Problem(base.payload, 5)
    longer_rod = Problem(base.payload, 4, replace(base.module, rod_length=0.3))
    other_flags = replace(opts, compiler_flags=("-O0",))
    keys = {shape_hash(p, o) for p, o in ((base, opts), (other_count, opts), (longer_rod, opts), (base, other_flags))}
    assert len(keys) == 4


def _two_masses(tmp_path, preset: str, formulation: str, factor: float, starts: int):
    """Solve ``preset`` at its mass and ``factor`` times it with -O0 libraries in ``tmp_path``.

    Checks one compile for both and each margin against the scipy path; returns the
    (problem, design) pairs and the compile count before.
    """
    base = Problem(*load_payload(preset))
    opts = CodegenOptions(compiler_flags=("-O0",))
    before = nlp_library.NLP_COMPILE_COUNT
    designs = []
    for mass in (base.payload.mass, base.payload.mass * factor):
        problem = Problem(base.payload.with_mass(mass), base.n_modules)
        d = formulations.solve(
            problem, formulation, starts=starts, codegen_options=opts, out_dir=tmp_path, check_backend="python"
        )
        designs.append((problem, d))
    assert nlp_library.NLP_COMPILE_COUNT == before + 1
    assert designs[1][1].extras["nlp_library"]["reused"]
    for problem, d in designs:
        ref = problem.evaluate(d.theta, backend="python").margin
        assert abs(d.margin - ref) <= 1e-9 * abs(ref)
    assert designs[0][1].margin != designs[1][1].margin
    return designs, opts, before


def test_one_compile_serves_every_mass(tmp_path):
    designs, _, _ = _two_masses(tmp_path, "panel-c", "ipopt-closed-form", 1.25, starts=2)
    assert all(d.extras["fixed_iteration_check"]["ok"] for _, d in designs)


def test_kkt_nlp_takes_the_numbers_too():
    """ipopt-kkt's NLP: p = [dual scale; numbers]; its front and rows are the drawn problem's own graph's."""
    from casadi_codesign.formulations.symbolic_kkt import KKTNLP

    base = Problem(*load_payload("panel-b"))
    nlp = KKTNLP(base)
    rng = np.random.default_rng(11)
    n = base.n_modules
    for _ in range(2):
        drawn = draw_numbers(base, rng)
        numbers = number_vector(drawn, nlp.options.shift)
        theta = base.evenly_spaced() + rng.uniform(-0.15, 0.15, n)
        ev = drawn.evaluate(theta, backend="python")
        front = dict(zip(nlp.functions["kkt_front"].name_out(), nlp.functions["kkt_front"](theta, numbers)))
        assert abs(float(front["margin"]) - ev.margin) <= 1e-9 * abs(ev.margin)
        assert np.allclose(front["ubar"].full().ravel(), ev.ubar, rtol=1e-10)
        assert np.allclose(front["K"].full(), ev.K, rtol=1e-8, atol=1e-8 * np.abs(ev.K).max())
        check = nlp.functions["nlp_check"](np.r_[theta, 0.0], numbers)
        assert abs(float(check[0]) - ev.margin) <= 1e-9 * abs(ev.margin)
        # every row and the Jacobian at a random w equal those of the drawn problem's own graph
        own = KKTNLP(drawn, nlp.options)
        w = np.r_[theta, 0.5 * ev.margin, rng.normal(size=nlp.n_w - n - 1)]
        p = np.r_[3.7, numbers]
        g, g_own = (f.functions["nlp_g"](w, p).full().ravel() for f in (nlp, own))
        assert np.allclose(g, g_own, rtol=1e-10, atol=1e-10 * np.abs(g_own).max())
        J, J_own = (f.functions["nlp_jac_g"](w, p)[1].full() for f in (nlp, own))
        assert np.allclose(J, J_own, rtol=1e-9, atol=1e-9 * np.abs(J_own).max())


def test_kkt_library_key_is_the_shape():
    """Two payload masses share the ipopt-kkt library's key; another module count does not (no compile here)."""
    from casadi_codesign.formulations.symbolic_kkt import KKT_FORMAT

    base = Problem(*load_payload("panel-b"))
    opts = CodegenOptions(compiler_flags=("-O0",)).resolve(base)
    form = f"v{KKT_FORMAT}"
    heavier = Problem(base.payload.with_mass(base.payload.mass * 1.2), base.n_modules)
    more = Problem(base.payload, base.n_modules + 1)
    key = nlp_library.nlp_key(base, opts, "ipopt-kkt", form)
    assert nlp_library.nlp_key(heavier, opts, "ipopt-kkt", form) == key
    assert nlp_library.nlp_key(more, opts, "ipopt-kkt", form) != key
    assert nlp_library.nlp_key(base, opts, "ipopt-closed-form", form) != key


@pytest.mark.slow
def test_one_kkt_compile_serves_two_masses(tmp_path):
    from casadi_codesign.formulations.symbolic_kkt import kkt_library

    designs, opts, before = _two_masses(tmp_path, "panel-b", "ipopt-kkt", 1.2, starts=1)
    meta = kkt_library(designs[1][0], opts, out_dir=tmp_path)
    assert meta["reused"] and meta["parametric"] and nlp_library.NLP_COMPILE_COUNT == before + 1


def test_exact_hessian_nlp_takes_the_numbers():
    """The exact-Hessian NLP is parametric too: at another problem's numbers, its Hessian is that problem's."""
    base = Problem(*load_payload("panel-c"))
    nlp = SymbolicNLP(base, hessian="exact")
    rng = np.random.default_rng(5)
    drawn = draw_numbers(base, rng)
    own = SymbolicNLP(drawn, nlp.options, hessian="exact")
    p = number_vector(drawn, nlp.options.shift)
    theta = base.evenly_spaced() + rng.uniform(-0.15, 0.15, base.n_modules)
    ref = drawn.evaluate(theta, backend="python").margin
    x = np.r_[theta, 0.5 * ref]
    assert abs(float(nlp.functions["nlp_check"](x, p)[0]) - ref) <= 1e-9 * abs(ref)
    lam = rng.uniform(0.0, 1.0, nlp.lbg.size)
    H, H_own = (f.functions["nlp_hess_l"](x, p, 1.0, lam).full() for f in (nlp, own))
    assert np.abs(H).max() > 0
    assert np.allclose(H, H_own, rtol=1e-9, atol=1e-9 * np.abs(H_own).max())
    # and it differs from the Hessian at the base problem's own numbers (the numbers matter)
    H_base = nlp.functions["nlp_hess_l"](x, nlp.parameter, 1.0, lam).full()
    assert not np.allclose(H, H_base, rtol=1e-6, atol=0)
