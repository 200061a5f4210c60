"""The formulation registry: one lookup, every registered formulation on one problem.

Every formulation in the registry is run on the same small problem and checked against
independent computations: the design's margin is that of a fresh scipy evaluation of
its θ, the literal facet QPs agree, modules do not overlap, and the search did not end
below the evenly spaced layout it starts from.
"""

from __future__ import annotations

import numpy as np
import pytest

from casadi_codesign import ParameterError, Problem, formulations, load_payload
from casadi_codesign.cost import SPACING_TOLERANCE

#: Formulations whose single start takes a minute or more (the callback KKT), or that compile a
#: generated NLP of about a minute for this problem (the symbolic KKT): here only under ``-m slow``
#: (the default run still solves them in test_formulations_ipopt_epigraph's comparisons and
#: test_formulations_symbolic_kkt).
SLOW = {"ipopt-kkt", "ipopt-kkt-callback"}


@pytest.fixture(scope="module")
def problem():
    payload, n = load_payload("panel-b")
    return Problem(payload, n)


@pytest.mark.wheel
def test_registry_lists_the_three_formulations():
    assert formulations.names()[:3] == ["nelder-mead", "ipopt-closed-form", "ipopt-kkt"]
    assert formulations.DEFAULT in formulations.FORMULATIONS


@pytest.mark.wheel
def test_unknown_formulation_is_one_parameter_error(problem):
    for call in (lambda: formulations.get("simplex"), lambda: formulations.solve(problem, "simplex")):
        with pytest.raises(ParameterError, match="unknown formulation 'simplex'; valid formulations: nelder-mead"):
            call()


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=[pytest.mark.slow] if n in SLOW else []) for n in formulations.names()]
)
def test_every_formulation_returns_a_checked_design(problem, name):
    design = formulations.solve(problem, name, starts=1, seed=0)
    assert design.formulation == name and design.status.startswith("ok"), design.status
    fresh = problem.evaluate(design.theta, backend="qp")
    assert abs(design.margin - fresh.margin_closed_form) <= 1e-12 * abs(fresh.margin_closed_form)
    assert abs(fresh.margin_qp - fresh.margin_closed_form) <= 1e-9 * abs(fresh.margin_closed_form)
    assert problem.spacing_violation(design.theta) <= SPACING_TOLERANCE
    reference = problem.evenly_spaced()
    if problem.spacing_violation(reference) == 0.0:
        assert design.margin >= problem.evaluate(reference).margin_closed_form * (1 - 1e-9)
    assert np.all((design.theta >= 0) & (design.theta < 2 * np.pi))
