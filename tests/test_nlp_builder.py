"""The NLP builder contract of the multi-start IPOPT search, and the maths written once for its builders."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from casadi_codesign import Problem, load_payload
from casadi_codesign.cost.codegen import symbolic as cg_sym
from casadi_codesign.cost.codegen.symbolic import CodegenOptions
from casadi_codesign.cost.derivatives import SensitivityEngine
from casadi_codesign.errors import CodesignError
from casadi_codesign.formulations import ipopt_kkt, ipopt_nlp, ipopt_symbolic, robust_ipopt
from casadi_codesign.formulations.implicit_care import care_direction, doubling_core, front_with_jacobians
from casadi_codesign.formulations.ipopt_starts import MultiStartSearch, solve_starts
from casadi_codesign.formulations.kkt_facets import dual_bound, facet_bounds, facet_matrix, hyperplane_start
from casadi_codesign.formulations.nlp_builder import CallbackNlpBuilder, NlpBounds, NlpBuilder, StartRejected


@pytest.fixture(scope="module")
def panel_a():
    payload, n = load_payload("panel-a")
    return Problem(payload, n)


def test_every_builder_follows_the_contract():
    builders = [
        *ipopt_nlp.BUILDERS.values(),
        ipopt_symbolic.SymbolicBuilder,
        ipopt_kkt._KKTSymbolicBuilder,
        robust_ipopt.RobustEpigraph,
    ]
    assert all(issubclass(b, NlpBuilder) and b.name for b in builders)


def test_a_builder_missing_a_hook_fails_when_it_is_defined():
    with pytest.raises(TypeError, match="does not define bounds, initial"):

        class Incomplete(NlpBuilder):  # noqa: F841 - defining it is the test
            name = "incomplete"

            def make_solver(self, name, options, second_order=None):
                return None

    with pytest.raises(TypeError, match="does not define build"):

        class NoGraph(CallbackNlpBuilder):  # noqa: F841
            name = "no-graph"

            def initial(self, theta0):
                return theta0

    with pytest.raises(TypeError, match="must set the class attribute name"):

        class Nameless(NlpBuilder):  # noqa: F841
            def bounds(self):
                return NlpBounds(*(np.zeros(0),) * 4)

            def make_solver(self, name, options, second_order=None):
                return None

            def initial(self, theta0):
                return theta0


def test_start_rejected_is_a_package_error():
    assert issubclass(StartRejected, CodesignError)


class _RejectsSecond(ipopt_nlp.BUILDERS["ipopt-closed-form-callback"]):
    """The callback epigraph, refusing every start but the first (by exception)."""

    name = "rejects-second"

    def initial(self, theta0):
        if not np.allclose(theta0, self.problem.evenly_spaced()):
            raise StartRejected("start refused by the builder")
        return super().initial(theta0)


def test_the_search_records_a_rejected_start_with_its_reason(panel_a):
    def factory(problem):
        return _RejectsSecond(problem, SensitivityEngine(problem))

    design = solve_starts("ipopt-closed-form-callback", panel_a, starts=2, builder_factory=factory, max_iter=50)
    assert [r.message for r in design.starts][1] == "start refused by the builder"
    assert not design.starts[1].success and np.isnan(design.starts[1].margin)
    assert design.starts[0].success


def test_the_search_uses_only_the_contract(panel_a):
    """The search writes nothing into the builder: the builder's attributes are the same after a search."""
    builder = _RejectsSecond(panel_a, SensitivityEngine(panel_a))
    search = MultiStartSearch("ipopt-closed-form-callback", panel_a, 30, None, lambda _p: builder)
    before = set(vars(builder))
    search.search(1, 0, None, False)
    assert set(vars(builder)) == before


def test_hyperplane_start_gives_the_hyperplane_distances(panel_a):
    """At μ = 0 and the hyperplane ν the dual function is h_j² (the squared closed-form facet distance)."""
    s = SensitivityEngine(panel_a)(panel_a.evenly_spaced())
    X, nu = hyperplane_start(panel_a, s.ubar, s.P, s.sigma)
    m = panel_a.n_inputs
    E = facet_matrix(m)
    assert E.shape == (m, 2 * m) and np.all(E.sum(axis=0) == 1) and E[3, 7] == 1 and E[3, 6] == 1
    assert np.all(facet_bounds(panel_a)[::2] == panel_a.u_min) and np.all(facet_bounds(panel_a)[1::2] == panel_a.u_max)
    zeros = np.zeros((m, 2 * m))
    fb = dual_bound(panel_a, s, zeros, zeros, nu)
    h = np.abs(facet_bounds(panel_a) - E.T @ s.ubar) / np.repeat(s.sigma, 2)
    assert np.allclose(fb.q, h**2, rtol=1e-10)
    assert fb.bound == pytest.approx(h.min(), rel=1e-10) and abs(fb.gap) <= 1e-10 * h.min() ** 2
    # The stationarity point of those duals: 2 x + P λ = 0.
    assert np.allclose(2 * X + s.P @ (E * nu), 0.0, atol=1e-12)


def test_implicit_care_direction_matches_finite_differences(panel_a):
    """dX and dS2 of :func:`care_direction` against central differences of the doubling values."""
    opts = CodegenOptions().resolve(panel_a)
    k = cg_sym.kernels()
    fj = front_with_jacobians(panel_a)
    Q = ca.DM(panel_a.Q)
    r2 = panel_a.weights.input**2
    theta = ca.MX.sym("theta", panel_a.n_modules)
    A, G, B, _ubar, C, _hover, JA, JB, _Ju, JC = fj(theta)
    X, _care, _Af, Mg, _phis, _st, ric_phis, lyap_phis, S2, _lyap, _S2X = doubling_core(k, A, G, Q, C, opts)
    d = care_direction(k, 1, (JA, JB, JC), B, G, X, S2, Mg, ric_phis, lyap_phis, opts.shift, r2)
    values = ca.Function("values", [theta], [X, S2])
    derivative = ca.Function("derivative", [theta], [d.dX, d.dS2])
    th = panel_a.evenly_spaced() + np.array([0.1, -0.12, 0.2, 0.15])  # off the corners (kinks)
    h = 1e-6
    e = np.zeros(th.size)
    e[1] = h
    (Xp, Sp), (Xm, Sm) = values(th + e), values(th - e)
    dX, dS2 = (m.full() for m in derivative(th))
    fd_X, fd_S = (Xp - Xm).full() / (2 * h), (Sp - Sm).full() / (2 * h)
    assert np.abs(dX - fd_X).max() <= 1e-5 * np.abs(fd_X).max()
    assert np.abs(dS2 - fd_S).max() <= 1e-5 * np.abs(fd_S).max()
