"""Exact derivatives of the pipeline (implicit differentiation) against central finite differences."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from casadi_codesign import ParameterError, Problem, load_payload
from casadi_codesign.cost.derivatives import SensitivityCallback, SensitivityEngine

from _polygons import away_from_vertices, random_polygon

RTOL = 1e-6
STEP = 1e-5


def _cases():
    rng = np.random.default_rng(20261213)
    out = []
    for name, n, dist in (("panel-a", 4, "unit"), ("panel-c", 3, "physical"), ("pallet", 6, "unit")):
        payload, _ = load_payload(name)
        out.append((payload, n, dist))
    for k in range(2):
        out.append((random_polygon(rng), 3 + k, "unit"))
    return out


def _layout(problem: Problem, rng: np.random.Generator) -> np.ndarray:
    while True:
        th = np.sort(rng.uniform(0, 2 * np.pi, problem.n_modules))
        if away_from_vertices(problem.payload, th) and problem.evaluate(th).hover_feasible:
            return th


def _rel_rows(J, J_fd):
    """Row-wise relative error; rows far below the largest are compared at its scale."""
    scale = np.maximum(np.linalg.norm(J_fd, axis=1), 1e-3 * np.linalg.norm(J_fd, axis=1).max())
    return np.max(np.linalg.norm(J - J_fd, axis=1) / scale)


@pytest.mark.parametrize("case", range(5))
def test_facet_terms_and_h2_gradient_match_central_differences(case):
    payload, n, dist = _cases()[case]
    problem = Problem(payload, n, disturbance=dist, clearance=0.0)
    rng = np.random.default_rng(case)
    engine = SensitivityEngine(problem)
    for _ in range(2):
        th = _layout(problem, rng)
        s = engine(th)
        ev = problem.evaluate(th)
        # Values agree with the core pipeline (lstsq hover thrust, scipy CARE) to rounding.
        np.testing.assert_allclose(s.facets, ev.closed_form.facet_distances, rtol=1e-10)
        np.testing.assert_allclose(s.h2_cost, ev.h2_cost, rtol=1e-10)
        # Central differences of the core pipeline (an independent code path).
        fd_f = np.zeros((2 * problem.n_inputs, n))
        fd_h2 = np.zeros(n)
        fd_K = np.zeros(s.dK.shape)
        fd_S2 = np.zeros(s.dS2.shape)
        for i in range(n):
            e = np.zeros(n)
            e[i] = STEP
            p, m = problem.evaluate(th + e), problem.evaluate(th - e)
            fd_f[:, i] = (p.closed_form.facet_distances - m.closed_form.facet_distances) / (2 * STEP)
            fd_h2[i] = (p.h2_cost - m.h2_cost) / (2 * STEP)
            fd_K[..., i] = (p.K - m.K) / (2 * STEP)
            fd_S2[..., i] = (p.S2 - m.S2) / (2 * STEP)
        assert _rel_rows(s.dfacets, fd_f) <= RTOL
        assert np.linalg.norm(s.dh2_cost - fd_h2) <= RTOL * np.linalg.norm(fd_h2)
        assert np.linalg.norm(s.dK - fd_K) <= RTOL * np.linalg.norm(fd_K)
        assert np.linalg.norm(s.dS2 - fd_S2) <= RTOL * np.linalg.norm(fd_S2)
        # The margin's gradient is the attaining term's where the min is unique.
        j = int(np.argmin(s.facets))
        assert np.allclose(s.margin_gradient, fd_f[j], rtol=RTOL, atol=RTOL * np.abs(fd_f[j]).max())


def test_callback_jacobian_inside_casadi_matches_differences():
    payload, _ = load_payload("panel-b")
    problem = Problem(payload, 3)
    cb = SensitivityCallback(problem, ("sigma", "P", "h2_cost"))
    th_sym = ca.MX.sym("theta", 3)
    sigma, P, h2 = cb(th_sym)
    jac = ca.Function(
        "jacobians", [th_sym], [ca.jacobian(sigma, th_sym), ca.jacobian(ca.vec(P), th_sym), ca.jacobian(h2, th_sym)]
    )
    th = np.array([0.4, 2.5, 4.4])
    Js, JP, Jh = (z.full() for z in jac(th))
    vals = ca.Function("vals", [th_sym], [sigma, ca.vec(P), h2])
    fd = [np.zeros_like(Js), np.zeros_like(JP), np.zeros_like(Jh)]
    for i in range(3):
        e = np.zeros(3)
        e[i] = STEP
        vp, vm = vals(th + e), vals(th - e)
        for k in range(3):
            fd[k][:, i] = ((vp[k] - vm[k]).full().ravel()) / (2 * STEP)
    for J, F in zip((Js, JP, Jh), fd):
        assert np.linalg.norm(J - F) <= RTOL * np.linalg.norm(F)
    # The callback's values are the pipeline's.
    ev = problem.evaluate(th)
    np.testing.assert_allclose(vals(th)[0].full().ravel(), np.sqrt(np.diag(ev.Sigma_u)), rtol=1e-10)
    np.testing.assert_allclose(vals(th)[1].full().ravel(), (ev.S2 @ ev.K.T).ravel(order="F"), rtol=1e-9, atol=1e-12)


def test_unknown_sensitivity_output_is_refused():
    payload, _ = load_payload("panel-a")
    with pytest.raises(ParameterError, match="valid"):
        SensitivityCallback(Problem(payload, 4), ("margin", "bogus"))
