"""The literal facet QPs and the closed form are two backends that must agree."""

import numpy as np
import pytest

from casadi_codesign import Problem, load_payload
from casadi_codesign.cost.margin import closed_form_margin, input_covariance_factor, qp_margin

from conftest import rel_close


def test_two_rotor_analytic_case():
    # Sigma = diag(s1², s2²): the nearest facet of [0, 4]² from (1, 3) is u2 = 4 at (4-3)/s2.
    ubar = np.array([1.0, 3.0])
    L = np.diag([0.5, 0.8])
    closed = closed_form_margin(ubar, L @ L.T, 0.0, 4.0)
    qp = qp_margin(ubar, L, 0.0, 4.0)
    assert closed.margin == pytest.approx(1.0 / 0.8, rel=1e-15)
    assert (closed.rotor, closed.bound) == (1, "upper")
    assert qp.margin == pytest.approx(1.0 / 0.8, rel=1e-8)


def test_correlated_covariance_against_brute_force():
    # With correlation, compare the QP with a dense search over each facet.
    rng = np.random.default_rng(0)
    L = rng.normal(size=(2, 2))
    Sinv = np.linalg.inv(L @ L.T)
    ubar = np.array([1.2, 2.5])
    qp = qp_margin(ubar, L, 0.0, 3.0)
    grid = np.linspace(0.0, 3.0, 300_001)
    best = np.inf
    for k in range(2):
        for a in (0.0, 3.0):
            pts = np.empty((grid.size, 2))
            pts[:, k] = a
            pts[:, 1 - k] = grid
            diff = pts - ubar
            best = min(best, np.sqrt(np.einsum("ij,jk,ik->i", diff, Sinv, diff).min()))
    assert rel_close(qp.margin, best, 1e-6)


def test_qp_equals_closed_form_on_random_layouts():
    """>= 100 random feasible layouts, N = 2..6 (singular covariance for N >= 4), 1e-7 relative."""
    rng = np.random.default_rng(2024)
    payload, _ = load_payload("pallet")
    checked = 0
    for n in range(2, 7):
        prob = Problem(payload.with_mass(0.8), n, clearance=0.0)
        feasible = 0
        while feasible < 20:
            ev = prob.evaluate(rng.uniform(0, 2 * np.pi, n), backend="qp")
            if not ev.hover_feasible:
                continue
            feasible += 1
            if n >= 4:
                assert np.linalg.matrix_rank(ev.Sigma_u) <= 12 < 4 * n
            assert rel_close(ev.margin_qp, ev.margin_closed_form, 1e-7), (n, ev.margin_qp, ev.margin_closed_form)
            checked += 1
    assert checked >= 100


def test_margin_is_signed_when_hover_leaves_the_box():
    payload, _ = load_payload("panel-a")
    prob = Problem(payload.with_mass(2.6), 4)
    # All modules on one side: the far rotors must push harder than u_h to balance gravity.
    ev = prob.evaluate([0.0, 0.9, 5.4, 4.6], backend="qp")
    assert not ev.hover_feasible and not ev.feasible
    assert ev.margin_closed_form < 0
    assert rel_close(ev.margin_qp, ev.margin_closed_form, 1e-12)  # signed closed form, from the factor
    worst = np.max(ev.ubar) - prob.u_max
    k = int(np.argmax(ev.ubar))
    assert worst > 0
    assert ev.margin_closed_form <= -worst / np.sqrt(ev.Sigma_u[k, k]) * (1 - 1e-12)


def test_factor_reproduces_input_covariance(panel_problems):
    ev = panel_problems["panel-a"].evaluate([0.3, 1.9, 3.0, 5.1])
    L = input_covariance_factor(ev.K, ev.S2)
    assert np.allclose(L @ L.T, ev.Sigma_u, rtol=1e-10, atol=1e-12 * np.abs(ev.Sigma_u).max())
