r"""H∞ state feedback by γ-iteration on the H∞ Riccati equation (numpy/scipy only).

For :math:`\dot x = A x + B u + B_d d`, :math:`z = [C x; D u]` with :math:`Q = C^TC`,
:math:`R = D^TD`, :math:`C^TD = 0`, the state-feedback controller
:math:`u = -K x` with :math:`\|T_{zd}\|_\infty < \gamma` exists iff the Riccati equation

.. math:: A^T X + X A + X(\gamma^{-2} B_d B_d^T - B R^{-1} B^T) X + Q = 0

has a stabilizing solution :math:`X \succeq 0` (Doyle, Glover, Khargonekar, Francis,
IEEE TAC 1989; Zhou, Doyle, Glover, *Robust and Optimal Control*, ch. 16); then
:math:`K = R^{-1} B^T X`.  The solution is built from the stable invariant subspace
of the Hamiltonian

.. math:: H(\gamma) = \begin{bmatrix} A & \gamma^{-2} B_d B_d^T - B R^{-1} B^T \\ -Q & -A^T \end{bmatrix}

by an ordered real Schur form (``scipy.linalg.schur(sort="lhp")``): with the first
``n`` Schur vectors :math:`[U_1; U_2]`, :math:`X = U_2 U_1^{-1}`.  A value of γ is
**accepted** when ``H`` has no eigenvalue on the imaginary axis, :math:`U_1` is
invertible, ``X`` is symmetric and positive semidefinite, and
:math:`A + (\gamma^{-2} B_d B_d^T - B R^{-1} B^T) X` and :math:`A - BK` are Hurwitz.
Feasibility is monotone in γ, so the least feasible γ is found by bisection (in
log γ) between an infeasible and a feasible value; as γ → ∞ the equation becomes the
LQR (H2) Riccati equation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..errors import ParameterError, RiccatiError

__all__ = ["HinfSolution", "hinf_riccati", "hinf_state_feedback", "hinf_norm", "hinf_design_gain"]


@dataclass(frozen=True)
class HinfSolution:
    """Stabilizing solution of the H∞ Riccati equation at ``gamma``.

    Attributes
    ----------
    gamma : float
        Attenuation level used (feasible).
    gamma_infeasible : float
        Largest value found infeasible (0 when none was tried); the least feasible γ
        lies in ``(gamma_infeasible, gamma]``.
    X : ndarray (n, n)
    K : ndarray (m, n)
        ``R⁻¹ Bᵀ X``, ``u = -K x``.
    iterations : int
        Riccati solves used by the γ-iteration.
    """

    A: np.ndarray
    B: np.ndarray
    Bd: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    gamma: float
    X: np.ndarray
    K: np.ndarray
    gamma_infeasible: float = 0.0
    iterations: int = 1

    def residual(self) -> float:
        r"""Relative residual ``‖AᵀX + XA + X(γ⁻²BdBdᵀ - BR⁻¹Bᵀ)X + Q‖_F`` over the sum of the term norms."""
        A, X, Q = self.A, self.X, self.Q
        G = self.Bd @ self.Bd.T / self.gamma**2 - self.B @ np.linalg.solve(self.R, self.B.T)
        AX = A.T @ X
        XGX = X @ G @ X
        res = AX + AX.T + XGX + Q
        return float(np.linalg.norm(res) / (2 * np.linalg.norm(AX) + np.linalg.norm(XGX) + np.linalg.norm(Q)))

    @property
    def closed_loop_eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.A - self.B @ self.K)


def _check(A, B, Bd, Q, R):
    A, B, Bd, Q, R = (np.asarray(M, dtype=float) for M in (A, B, Bd, Q, R))
    n = A.shape[0]
    if A.shape != (n, n) or B.shape[0] != n or Bd.shape[0] != n or Q.shape != (n, n):
        raise ParameterError(
            f"incompatible shapes: A {A.shape}, B {B.shape}, Bd {Bd.shape}, Q {Q.shape}; expected A (n, n), "
            "B (n, m), Bd (n, q), Q (n, n)"
        )
    if R.shape != (B.shape[1], B.shape[1]):
        raise ParameterError(f"R must be {B.shape[1]}x{B.shape[1]}, got {R.shape}")
    return A, B, Bd, Q, R


def hinf_riccati(A, B, Bd, Q, R, gamma: float, imag_tol: float = 1e-9, psd_tol: float = 1e-9):
    """Stabilizing PSD solution ``X`` of the H∞ Riccati equation at ``gamma``, or ``(None, reason)``.

    Returns ``(X, "")`` when ``gamma`` is accepted (module docstring), else ``(None, why)``.
    """
    A, B, Bd, Q, R = _check(A, B, Bd, Q, R)
    if not (math.isfinite(gamma) and gamma > 0):
        raise ParameterError(f"gamma must be a positive finite number, got {gamma!r}")
    n = A.shape[0]
    G = Bd @ Bd.T / gamma**2 - B @ np.linalg.solve(R, B.T)
    H = np.block([[A, G], [-Q, -A.T]])
    scale = max(1.0, np.linalg.norm(H, 1))
    eig = np.linalg.eigvals(H)
    if np.min(np.abs(eig.real)) <= imag_tol * scale:
        return None, "the Hamiltonian has eigenvalues on the imaginary axis"
    T, Z, sdim = scipy.linalg.schur(H, output="real", sort="lhp")
    if sdim != n:
        return None, f"the Hamiltonian has {sdim} stable eigenvalues, expected {n}"
    U1, U2 = Z[:n, :n], Z[n:, :n]
    if np.linalg.cond(U1) > 1e12:
        return None, "the stable subspace is not a graph (U1 singular): no stabilizing solution"
    X = np.linalg.solve(U1.T, U2.T).T
    asym = np.linalg.norm(X - X.T) / max(np.linalg.norm(X), 1e-300)
    if asym > 1e-6:
        return None, f"the solution is not symmetric (relative asymmetry {asym:.1e})"
    X = 0.5 * (X + X.T)
    w = np.linalg.eigvalsh(X)
    if w.min() < -psd_tol * max(1.0, abs(w.max())):
        return None, f"the solution is not positive semidefinite (min eigenvalue {w.min():.3g})"
    K = np.linalg.solve(R, B.T @ X)
    if np.max(np.linalg.eigvals(A + G @ X).real) >= 0 or np.max(np.linalg.eigvals(A - B @ K).real) >= 0:
        return None, "the solution is not stabilizing"
    return X, ""


def hinf_state_feedback(
    A, B, Bd, Q, R, gamma: float | None = None, rtol: float = 1e-4, max_iterations: int = 200
) -> HinfSolution:
    r"""H∞ state-feedback gain.

    Parameters
    ----------
    A, B, Bd, Q, R : ndarray
        Plant ``(n×n, n×m, n×q)``, ``Q = CᵀC`` (n×n), ``R = DᵀD`` (m×m).
    gamma : float, optional
        Attenuation level.  When omitted, the least feasible γ is found by γ-iteration:
        doubling from 1 until feasible (halving while feasible to find an infeasible
        lower value), then bisection in log γ until
        ``(γ_feasible - γ_infeasible) <= rtol · γ_feasible``.
    rtol : float
        Relative width of the final bracket.

    Raises
    ------
    RiccatiError
        When ``gamma`` is given and infeasible, or no feasible γ is found.
    """
    A, B, Bd, Q, R = _check(A, B, Bd, Q, R)
    if gamma is not None:
        X, why = hinf_riccati(A, B, Bd, Q, R, gamma)
        if X is None:
            raise RiccatiError(f"gamma={gamma:.6g} is infeasible: {why}; use a larger gamma")
        return HinfSolution(A, B, Bd, Q, R, float(gamma), X, np.linalg.solve(R, B.T @ X))
    if not (0 < rtol < 1):
        raise ParameterError(f"rtol must be in (0, 1), got {rtol!r}")
    iterations = 0
    hi, X_hi = 1.0, None
    lo = 0.0
    while iterations < max_iterations:
        iterations += 1
        X, _ = hinf_riccati(A, B, Bd, Q, R, hi)
        if X is not None:
            X_hi = X
            break
        lo, hi = hi, 2.0 * hi
    if X_hi is None:
        raise RiccatiError(f"no feasible gamma up to {hi:.3g}: is (A, B) stabilizable?")
    if lo == 0.0:
        probe = hi
        while iterations < max_iterations:
            probe /= 2.0
            iterations += 1
            X, _ = hinf_riccati(A, B, Bd, Q, R, probe)
            if X is None:
                lo = probe
                break
            hi, X_hi = probe, X
            if probe < 1e-12:
                break
    while hi - lo > rtol * hi and iterations < max_iterations:
        mid = math.sqrt(lo * hi) if lo > 0 else hi / 2
        iterations += 1
        X, _ = hinf_riccati(A, B, Bd, Q, R, mid)
        if X is None:
            lo = mid
        else:
            hi, X_hi = mid, X
    return HinfSolution(A, B, Bd, Q, R, hi, X_hi, np.linalg.solve(R, B.T @ X_hi), lo, iterations)


def hinf_norm(A: np.ndarray, Bw: np.ndarray, Cz: np.ndarray, Dz: np.ndarray | None = None, rtol: float = 1e-6) -> float:
    r"""H∞ norm of :math:`C_z (sI - A)^{-1} B_w + D_z` for Hurwitz ``A`` (Boyd–Balakrishnan–Bruinsma bisection).

    With ``D_z = 0``: :math:`\gamma > \|G\|_\infty` iff the Hamiltonian
    :math:`\begin{bmatrix} A & \gamma^{-2} B_w B_w^T \\ -C_z^T C_z & -A^T\end{bmatrix}`
    has no imaginary-axis eigenvalue.  Used to check the synthesized γ independently.
    """
    if Dz is not None and np.linalg.norm(Dz) > 0:
        raise ParameterError("hinf_norm supports D_z = 0 only")
    if np.max(np.linalg.eigvals(A).real) >= 0:
        raise ParameterError("hinf_norm needs a Hurwitz A")

    def crosses(g):
        H = np.block([[A, Bw @ Bw.T / g**2], [-Cz.T @ Cz, -A.T]])
        ev = np.linalg.eigvals(H)
        # Computed eigenvalues carry errors of order eps·‖H‖; this absolute-relative
        # threshold flags imaginary-axis eigenvalues without flagging slow stable modes.
        return bool(np.any(np.abs(ev.real) <= 1e-6 * np.maximum(1.0, np.abs(ev))))

    # Lower bound from the DC gain; an upper bound by doubling.
    lo = float(np.linalg.norm(Cz @ np.linalg.solve(-A, Bw), 2))
    hi = max(2.0 * lo, 1e-12)
    for _ in range(200):
        if not crosses(hi):
            break
        lo, hi = hi, 2.0 * hi
    else:
        raise ParameterError("hinf_norm found no upper bound below 2^200 times the DC gain")
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if crosses(mid):
            lo = mid
        else:
            hi = mid
    return hi


def hinf_design_gain(evaluation, gamma_factor: float = 1.1, rtol: float = 1e-4) -> tuple[HinfSolution, HinfSolution]:
    """H∞ gain for a design: ``(optimal, used)`` solutions, ``used.gamma = gamma_factor · optimal.gamma``.

    Same plant and weights as the design's LQR (``Q = CᵀC``, ``R = DᵀD`` of the
    problem's :class:`~casadi_codesign.cost.Weights`, disturbance input ``B_d``).
    Gains at the least γ grow without bound, so a controller is normally taken a
    little above it; ``gamma_factor`` says how far (>= 1).
    """
    if not (math.isfinite(gamma_factor) and gamma_factor >= 1.0):
        raise ParameterError(f"gamma_factor must be >= 1 (a multiple of the least gamma), got {gamma_factor!r}")
    prob = evaluation.problem
    C, D = prob.weights.C(prob.n_inputs), prob.weights.D(prob.n_inputs)
    Q, R = C.T @ C, D.T @ D
    best = hinf_state_feedback(evaluation.A, evaluation.B, evaluation.Bd, Q, R, rtol=rtol)
    if gamma_factor == 1.0:
        return best, best
    used = hinf_state_feedback(evaluation.A, evaluation.B, evaluation.Bd, Q, R, gamma=gamma_factor * best.gamma)
    return best, used
