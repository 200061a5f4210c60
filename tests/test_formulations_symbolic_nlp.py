"""The interpreted closed-form graph (MX products) against the graph that is generated as C (SX kernels)."""

import numpy as np
import pytest

from casadi_codesign import Problem, load_payload
from casadi_codesign.formulations.symbolic_nlp import SymbolicNLP


@pytest.mark.parametrize(
    ("name", "options"),
    [
        ("panel-a", {}),
        ("panel-b", {"form": "squared"}),
        ("panel-a", {"jacobian": "adjoint"}),
        ("panel-b", {"hessian": "exact"}),
    ],
)
def test_interpreted_graph_has_the_generated_graphs_values(name, options):
    """Every NLP function, at layouts and parameter draws away from the problem's own, to the bit."""
    payload, n = load_payload(name)
    problem = Problem(payload, n)
    generated = SymbolicNLP(problem, **options)
    interpreted = SymbolicNLP(problem, interpreted=True, **options)
    rng = np.random.default_rng(3)
    p0 = generated.parameter
    for _ in range(2):
        x = np.r_[problem.evenly_spaced() + rng.uniform(-0.3, 0.3, n), rng.uniform(0.05, 0.3)]
        # Parameter draws (mass, centre of mass, inertia, module numbers) within ±10 %.
        p = p0 * (1 + rng.uniform(-0.1, 0.1, p0.size)) if p0.size else p0
        lam = rng.uniform(0.0, 1.0, generated.lbg.size)
        for fname, f in generated.functions.items():
            g = interpreted.functions[fname]
            args = [x, p, 1.0, lam][: f.n_in()]
            for a, b in zip(f(*args) if f.n_out() > 1 else [f(*args)], g(*args) if g.n_out() > 1 else [g(*args)]):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=fname)
        margin = generated.check(x, p)[0]
        assert np.isfinite(float(margin))
