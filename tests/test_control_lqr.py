"""Riccati and Lyapunov solves: analytic references and residuals."""

import numpy as np
import pytest

from casadi_codesign import RiccatiError
from casadi_codesign.control.lqr import closed_loop_covariance, controllability_defect, lqr


def test_scalar_lqr_is_sqrt_qr():
    # A = 0, B = 1: S = sqrt(Q R), K = sqrt(Q / R) (python-control's reference case).
    sol = lqr(np.zeros((1, 1)), np.ones((1, 1)), np.array([[4.0]]), np.array([[9.0]]))
    assert sol.S1[0, 0] == pytest.approx(6.0, rel=1e-14)
    assert sol.K[0, 0] == pytest.approx(2.0 / 3.0, rel=1e-14)


def test_double_integrator_closed_form():
    # x'' = u, Q = diag(q, 0), R = 1: S = [[sqrt(2) q^(3/4), sqrt(q)], [sqrt(q), sqrt(2) q^(1/4)]].
    q = 5.0
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    sol = lqr(A, B, np.diag([q, 0.0]), np.eye(1))
    expected = np.array([[np.sqrt(2) * q**0.75, np.sqrt(q)], [np.sqrt(q), np.sqrt(2) * q**0.25]])
    assert np.allclose(sol.S1, expected, rtol=1e-12)
    # Lyapunov with unit noise on the velocity: compare with the integral of e^{At} W e^{A^T t}.
    cov = closed_loop_covariance(A - B @ sol.K, B)
    k1, k2 = sol.K.ravel()
    # For x'' + k2 x' + k1 x = w: var(x) = 1/(2 k1 k2), var(x') = 1/(2 k2), cov = 0.
    assert np.allclose(cov.S2, np.diag([1 / (2 * k1 * k2), 1 / (2 * k2)]), rtol=1e-12, atol=1e-15)


def test_pipeline_residuals_near_machine_precision(panel_problems):
    rng = np.random.default_rng(1)
    for prob in panel_problems.values():
        for _ in range(5):
            ev = prob.evaluate(rng.uniform(0, 2 * np.pi, prob.n_modules))
            res = ev.residuals()
            assert res["care"] < 1e-12
            assert res["lyapunov"] < 1e-12
            assert res["hover"] < 1e-12
            assert ev.lqr.stability_margin > 0


def test_uncontrollable_pair_is_detected():
    A = np.zeros((2, 2))
    B = np.array([[1.0], [0.0]])
    assert controllability_defect(A, B).size > 0
    with pytest.raises(RiccatiError):
        lqr(np.array([[1.0, 0.0], [0.0, 1.0]]), B, np.eye(2), np.eye(1))
