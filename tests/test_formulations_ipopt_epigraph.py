"""Formulations checking one another: Nelder–Mead, IPOPT closed-form epigraph, IPOPT with embedded facet KKT (symbolic and callback)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from casadi_codesign import ParameterError, Problem, ThrustModule, formulations, load_payload
from casadi_codesign.cost import SPACING_TOLERANCE
from casadi_codesign.formulations.comparison import BACKEND_RTOL, MARGIN_RTOL, compare_formulations, rel_diff
from casadi_codesign.threads import single_threaded_blas

from _polygons import random_polygon

#: Every registered formulation: a formulation added to the registry joins these checks.
ALL = tuple(formulations.names())
#: The default-run comparisons: all but the symbolic ``ipopt-kkt``, whose agreement with the
#: closed form and the callback KKT is checked in test_formulations_symbolic_kkt (and here under
#: ``-m slow``).
DEFAULT_SET = tuple(n for n in ALL if n != "ipopt-kkt")
#: The symbolic NLPs on CasADi's virtual machine: no compilation per test problem
#: (the generated-C paths are covered in test_formulations_ipopt_symbolic and _symbolic_kkt).
INTERPRETED = {"ipopt-closed-form": {"backend": "casadi"}, "ipopt-kkt": {"backend": "casadi"}}


def _check_comparison(comp, names=DEFAULT_SET):
    assert [r.formulation for r in comp.runs] == list(names)
    for r in comp.runs:
        assert r.design is not None, r.error
        assert r.design.status.startswith("ok"), (r.formulation, r.design.status)
        # No returned layout lets modules overlap.
        assert comp.problem.spacing_violation(r.design.theta) <= SPACING_TOLERANCE
        assert r.backend_spread <= BACKEND_RTOL, (r.formulation, r.backend_margins)
        # The re-check of the design with the literal facet QPs.
        qp = r.design.evaluation.margin_qp
        assert abs(qp - r.margin) <= BACKEND_RTOL * abs(r.margin)
    margins = [r.margin for r in comp.runs]
    assert rel_diff(margins) <= MARGIN_RTOL, margins
    assert comp.agree, comp.reasons()
    kkts = [r.design for r in comp.runs if r.formulation.startswith("ipopt-kkt")]
    assert kkts
    for kkt in kkts:
        # Weak duality: the KKT formulations' certified bound never exceeds the margin, and is tight.
        bound = kkt.extras["kkt_dual_bound"]
        assert bound <= kkt.margin * (1 + 1e-9)
        assert bound >= kkt.margin * (1 - MARGIN_RTOL)


# panel-c needs four starts: the keep-out windows leave it a local optimum (0.16982) that IPOPT's
# second start lands in, while the third reaches the optimum (0.179663).
@pytest.mark.parametrize("name, starts", [("panel-a", 2), ("panel-b", 2), ("panel-c", 4)])
def test_formulations_agree_on_presets(name, starts):
    payload, n = load_payload(name)
    comp = compare_formulations(
        Problem(payload, n), formulations=DEFAULT_SET, starts=starts, seed=0, options=INTERPRETED
    )
    _check_comparison(comp)


def test_formulations_agree_on_a_random_polygon():
    payload = random_polygon(np.random.default_rng(7))
    comp = compare_formulations(Problem(payload, 3), formulations=DEFAULT_SET, starts=4, seed=1, options=INTERPRETED)
    _check_comparison(comp)


@pytest.mark.slow
@pytest.mark.parametrize("name, starts", [("panel-a", 2), ("panel-c", 4)])
def test_every_formulation_agrees_on_presets(name, starts):
    payload, n = load_payload(name)
    comp = compare_formulations(Problem(payload, n), starts=starts, seed=0, options=INTERPRETED)
    _check_comparison(comp, ALL)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [11, 12, 13])
def test_formulations_agree_on_more_random_polygons(seed):
    rng = np.random.default_rng(seed)
    payload = random_polygon(rng, vertices=int(rng.integers(5, 8)))
    comp = compare_formulations(Problem(payload, int(rng.integers(3, 5))), starts=3, seed=seed, options=INTERPRETED)
    _check_comparison(comp, ALL)


def test_spacing_constraint_binds_and_is_respected():
    # Square panel, 4 modules on 0.4 m rods (so the payload keep-out does not bind), unit model: the
    # unconstrained optimum (edge midpoints) has neighbours 0.884 m apart; ask for 0.95 m.  (Under the
    # force/torque model the optimum is the corners, already the most spread-out layout.)
    # On the ray mount, as measured when this case was chosen (with the normal mount and 0.4 m rods a
    # single start from the evenly spaced layout ends at the corners, where no larger clearance binds).
    payload, _ = load_payload("panel-a")
    module = ThrustModule(rod_length=0.4, mount="ray")
    problem = Problem(payload, 4, module=module, clearance=0.95, disturbance="unit")
    with single_threaded_blas():
        free = formulations.solve(
            Problem(payload, 4, module=module, clearance=0.0, disturbance="unit"),
            "ipopt-closed-form",
            starts=1,
            backend="casadi",
        )
        d = formulations.solve(problem, "ipopt-closed-form", starts=2, seed=2, backend="casadi")
        nm = formulations.solve(problem, "nelder-mead", starts=2, seed=2)
    assert problem.spacing_violation(free.theta) > 1e-3  # the constraint is active at the free optimum
    for design in (d, nm):
        dist = problem.module_distances(design.theta)
        assert dist.min() >= problem.clearance - 1e-6
        assert abs(dist.min() - problem.clearance) <= 1e-4  # and binds at the constrained one
        assert design.margin < free.margin
    assert rel_diff([d.margin, nm.margin]) <= MARGIN_RTOL


def test_ipopt_not_converging_is_reported_with_a_warning():
    payload, n = load_payload("panel-a")
    problem = Problem(payload, n)
    with pytest.warns(RuntimeWarning, match="did not converge"):
        d = formulations.solve(problem, "ipopt-closed-form", starts=2, max_iter=2, backend="casadi")
    assert d.status == "budget-stopped" and d.message.startswith("2 of 2 starts stopped at max_iter=2")
    assert d.budget_stopped
    assert "not converged" in d.message and "Maximum_Iterations_Exceeded" in d.message
    assert not any(s.success for s in d.starts)
    assert problem.spacing_violation(d.theta) <= SPACING_TOLERANCE


def test_kkt_repairs_a_start_infeasible_for_hover():
    payload, n = load_payload("panel-c")
    problem = Problem(payload, n)
    theta0 = np.array([3.3, 3.9, 4.5])  # all modules on one side: hover thrust leaves the box
    assert problem.evaluate(theta0).margin < 0
    with single_threaded_blas(), warnings.catch_warnings():
        warnings.simplefilter("error")
        d = formulations.solve(problem, "ipopt-kkt-callback", starts=1, theta0=theta0, max_iter=150)
    assert d.extras["ipopt"]["start_repaired"] is True
    assert d.starts[0].success
    assert d.margin > 0 and d.evaluation.feasible
    assert problem.spacing_violation(d.theta) <= SPACING_TOLERANCE


def test_bad_options_are_refused():
    payload, n = load_payload("panel-a")
    problem = Problem(payload, n)
    for name in ("ipopt-closed-form", "ipopt-kkt", "ipopt-closed-form-callback", "ipopt-kkt-callback"):
        with pytest.raises(ParameterError, match="starts"):
            formulations.solve(problem, name, starts=0)
        with pytest.raises(ParameterError, match="max_iter"):
            formulations.solve(problem, name, max_iter=-1)
    with pytest.raises(ParameterError, match="valid formulations: nelder-mead, ipopt-closed-form, ipopt-kkt"):
        formulations.solve(problem, "simplex")
    with pytest.raises(ParameterError, match="clearance"):
        Problem(payload, n, clearance=-0.1)
