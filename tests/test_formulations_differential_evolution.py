"""Differential evolution, the global baseline: agreement with the default formulation and its own checks.

On panel-a and panel-b the polished evolution reaches the margin of ``ipopt-closed-form``
(8 starts) within 1e-6 relative, and is never better by more than that (else the default
missed an optimum); its layout is re-checked by a fresh scipy evaluation and the exact
keep-out report.  The default run uses a small population and few generations; the full
run (the formulation's defaults) is under ``-m slow``.
"""

from __future__ import annotations

import numpy as np
import pytest

from casadi_codesign import ParameterError, formulations
from casadi_codesign.cost import SPACING_TOLERANCE
from casadi_codesign.formulations import differential_evolution
from casadi_codesign.search_status import Status

from conftest import rel_close

#: A small evolution: about 0.3 s of cost_batch on panel-a.
FAST = {"popsize": 6, "maxiter": 25}


@pytest.fixture(scope="module")
def defaults(panel_problems):
    """The default formulation's designs (8 starts), the reference the evolution must reach."""
    return {
        name: formulations.solve(panel_problems[name], formulations.DEFAULT, starts=8, seed=0)
        for name in ("panel-a", "panel-b")
    }


def _check_design(problem, design):
    fresh = problem.evaluate(design.theta, backend="qp")  # independent of the batch and of the NLP
    assert rel_close(design.margin, fresh.margin_closed_form, 1e-12)
    assert rel_close(fresh.margin_qp, fresh.margin_closed_form, 1e-9)
    report = problem.clearance_report(design.theta)
    assert report.buildable and problem.spacing_violation(design.theta) <= SPACING_TOLERANCE
    assert np.all((design.theta >= 0) & (design.theta < 2 * np.pi))


def _agree(de, ref):
    # equal to 1e-6, and the global search not better than the default by more than that
    assert de.margin <= ref.margin * (1 + 1e-6), f"default missed an optimum: {de.margin} > {ref.margin}"
    assert de.margin >= ref.margin * (1 - 1e-6), f"evolution fell short: {de.margin} < {ref.margin}"


@pytest.mark.parametrize("name", ["panel-a", "panel-b"])
def test_polished_evolution_agrees_with_the_default_formulation(panel_problems, defaults, name):
    problem = panel_problems[name]
    de = formulations.solve(problem, "differential-evolution", starts=2, seed=0, **FAST)
    assert de.formulation == "differential-evolution" and de.status is Status.OK, (de.status, de.message)
    _check_design(problem, de)
    _agree(de, defaults[name])
    info = de.extras["differential_evolution"]
    population = FAST["popsize"] * problem.n_modules
    assert info["population"] == population and 1 <= info["generations"] <= FAST["maxiter"]
    # every population row scored once per generation plus the initial population, in batches
    assert info["population_evaluations"] == population * (info["generations"] + 1)
    assert de.evaluations >= info["population_evaluations"] and de.info.starts_run == len(de.starts) == 2
    assert info["evolved_margin"] is None or de.margin >= info["evolved_margin"] * (1 - 1e-12)
    assert formulations.path_of(de).startswith("cost_batch on generated C")


def test_same_seed_same_evolution_and_unpolished_result(panel_problems):
    problem = panel_problems["panel-b"]
    runs = [
        formulations.solve(problem, "differential-evolution", seed=3, polish=False, check_backend=None, **FAST)
        for _ in range(2)
    ]
    assert np.array_equal(runs[0].theta, runs[1].theta) and runs[0].margin == runs[1].margin
    other = formulations.solve(problem, "differential-evolution", seed=4, polish=False, check_backend=None, **FAST)
    a, b = (r.extras["differential_evolution"]["evolved_theta"] for r in (runs[0], other))
    assert a != b  # another seed, another evolution
    unpolished = runs[0]
    assert unpolished.starts == [] and unpolished.extras["differential_evolution"]["polished_with"] is None
    # without polish the result is the evolution's best: its margin is the batch's for that layout
    batch = problem.cost_batch(unpolished.theta[None, :], backend="c")
    assert rel_close(unpolished.margin, float(batch.margins[0]), 1e-9)
    # the generation budget: a cut evolution says it stopped at its budget
    cut = formulations.solve(problem, "differential-evolution", seed=3, polish=False, popsize=6, maxiter=2, tol=0.0)
    assert cut.status in (Status.BUDGET_STOPPED, Status.INFEASIBLE)
    if cut.status is Status.BUDGET_STOPPED:
        assert cut.budget_stopped and "maxiter=2 generations" in cut.message


def test_distinct_best_members_are_apart_and_best_first():
    pop = np.array([[0.1, 1.0], [0.1001, 1.0], [3.0, 4.0], [5.0, 6.0]])
    energies = np.array([-1.0, -0.9, -0.5, -0.8])
    chosen = differential_evolution._distinct_best(pop, energies, 3)
    assert [c.tolist() for c in chosen] == [[0.1, 1.0], [5.0, 6.0], [3.0, 4.0]]


@pytest.mark.parametrize(
    "options,message",
    [
        ({"popsize": 0}, "popsize must be a positive integer"),
        ({"maxiter": 2.5}, "option maxiter of formulation 'differential-evolution' must be int"),
        ({"recombination": 1.5}, r"recombination must be a number in \[0, 1\]"),
        ({"mutation": (0.5, 3.0)}, "mutation must be a number or a"),
    ],
)
def test_bad_options_are_package_errors(panel_problems, options, message):
    with pytest.raises(ParameterError, match=message):
        formulations.solve(panel_problems["panel-b"], "differential-evolution", **options)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["panel-a", "panel-b"])
def test_full_evolution_agrees_with_the_default_formulation(panel_problems, defaults, name):
    problem = panel_problems[name]
    de = formulations.solve(problem, "differential-evolution", seed=0)  # the formulation's defaults
    _check_design(problem, de)
    _agree(de, defaults[name])
