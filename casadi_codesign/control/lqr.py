r"""LQR (H2) synthesis and closed-loop covariance: paper eqs. (5)–(8).

:func:`lqr` solves the continuous algebraic Riccati equation

.. math:: A^T S_1 + S_1 A - S_1 B R^{-1} B^T S_1 + Q = 0, \quad K = R^{-1}(B^T S_1 + N^T)

with :math:`Q = C^T C`, :math:`R = D^T D`, :math:`N = C^T D`; :func:`closed_loop_covariance`
solves the Lyapunov equation :math:`A_f S_2 + S_2 A_f^T + B_d W B_d^T = 0` with
:math:`A_f = A - B K`.  Both results carry their relative residuals, so a caller can
check them the way qpsolvers' ``Solution`` is checked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..errors import RiccatiError

__all__ = ["LQRSolution", "CovarianceSolution", "lqr", "closed_loop_covariance", "controllability_defect"]


@dataclass(frozen=True)
class LQRSolution:
    """Stabilizing solution of the control Riccati equation.

    Attributes
    ----------
    S1 : ndarray, shape (n, n)
        Riccati solution (symmetric positive semidefinite).
    K : ndarray, shape (m, n)
        Optimal gain, ``u' = -K x'``.
    closed_loop_eigenvalues : ndarray, shape (n,)
        Eigenvalues of ``A - B K``.
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    S1: np.ndarray
    K: np.ndarray
    closed_loop_eigenvalues: np.ndarray

    def residual(self) -> float:
        r"""Relative CARE residual :math:`\|A^TS+SA-SBR^{-1}B^TS+Q\|_F / (\|A^TS\|_F+\|SBR^{-1}B^TS\|_F+\|Q\|_F)`."""
        A, B, S, Q, R = self.A, self.B, self.S1, self.Q, self.R
        AS = A.T @ S
        SBRBS = S @ B @ np.linalg.solve(R, B.T @ S)
        res = AS + AS.T - SBRBS + Q
        return float(np.linalg.norm(res) / (2 * np.linalg.norm(AS) + np.linalg.norm(SBRBS) + np.linalg.norm(Q)))

    @property
    def stability_margin(self) -> float:
        """``-max Re(eig(A - B K))``: positive for a stabilizing gain, 1/s."""
        return float(-np.max(self.closed_loop_eigenvalues.real))


@dataclass(frozen=True)
class CovarianceSolution:
    """Stationary state covariance of ``dx = A_f x dt + B_d dw`` (unit-intensity white noise)."""

    Af: np.ndarray
    BdBdT: np.ndarray
    S2: np.ndarray

    def residual(self) -> float:
        r"""Relative Lyapunov residual :math:`\|A_fS_2+S_2A_f^T+B_dB_d^T\|_F/(2\|A_fS_2\|_F+\|B_dB_d^T\|_F)`."""
        AS = self.Af @ self.S2
        res = AS + AS.T + self.BdBdT
        return float(np.linalg.norm(res) / (2 * np.linalg.norm(AS) + np.linalg.norm(self.BdBdT)))


def _care_residual(A, G, Q, S) -> float:
    AS = A.T @ S
    SGS = S @ G @ S
    return float(np.linalg.norm(AS + AS.T - SGS + Q) / (2 * np.linalg.norm(AS) + np.linalg.norm(SGS) + np.linalg.norm(Q)))


def controllability_defect(A: np.ndarray, B: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Eigenvalues ``λ`` with ``Re λ >= 0`` that fail the PBH test ``rank [A - λI, B] = n``.

    Returns an empty array when ``(A, B)`` is stabilizable.
    """
    n = A.shape[0]
    bad = []
    for lam in np.linalg.eigvals(A):
        if lam.real < -tol:
            continue
        s = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)
        if s[-1] <= tol * max(1.0, s[0]):
            bad.append(lam)
    return np.array(bad)


def hamiltonian_care(A: np.ndarray, G: np.ndarray, Q: np.ndarray) -> np.ndarray | None:
    r"""Stabilizing solution of :math:`A^TS + SA - SGS + Q = 0` from the Hamiltonian's stable subspace.

    The ordered real Schur form of :math:`H = [[A, -G], [-Q, -A^T]]` (2n × 2n, whatever
    the number of inputs) puts the n stable eigenvalues first; with
    :math:`[U_{11}; U_{21}]` the first n Schur vectors, :math:`S = U_{21} U_{11}^{-1}`
    (Laub's method).  Returns ``None`` when H does not have exactly n stable
    eigenvalues (no stabilizing solution) or :math:`U_{11}` is singular.
    """
    n = A.shape[0]
    H = np.block([[A, -G], [-Q, -A.T]])
    T, U, sdim = scipy.linalg.schur(H, output="real", sort="lhp")
    if sdim != n:
        return None
    U11, U21 = U[:n, :n], U[n:, :n]
    if np.linalg.cond(U11) > 1e12:
        return None
    S = np.linalg.solve(U11.T, U21.T).T
    S = 0.5 * (S + S.T)
    # One Newton–Kleinman step, (A - G S)ᵀ X + X (A - G S) + Q + S G S = 0, takes the
    # residual of Laub's method (~1e-12 relative) to near machine precision.
    Acl = A - G @ S
    X = scipy.linalg.solve_continuous_lyapunov(Acl.T, -(Q + S @ G @ S))
    return 0.5 * (X + X.T)


#: Relative CARE residual above which the Hamiltonian solution is replaced by scipy's.
_CARE_FALLBACK = 1e-13


def lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> LQRSolution:
    """Continuous-time LQR.

    The Riccati equation sees ``B`` only through :math:`G = B R^{-1} B^T` (12 × 12 here,
    whatever the number of rotors), so it is solved on the 2n × 2n Hamiltonian
    (:func:`hamiltonian_care`).  If that solution's relative residual exceeds
    ``1e-13`` the result of scipy's ``solve_continuous_are`` (balanced extended
    pencil, slower) is used instead.

    Raises
    ------
    RiccatiError
        When no stabilizing solution exists.
    """
    r_diag = np.diagonal(R)
    if np.array_equal(R, np.diag(r_diag)):
        # Diagonal R (the default R = DᵀD = input² I): no m × m solve, which would
        # dominate the cost for many rotors (m = 4N).
        def r_solve(X):
            return X / r_diag[:, None]
    else:
        def r_solve(X):
            return np.linalg.solve(R, X)
    G = B @ r_solve(B.T)
    S1 = hamiltonian_care(A, G, Q)
    if S1 is None or _care_residual(A, G, Q, S1) > _CARE_FALLBACK:
        try:
            S1 = scipy.linalg.solve_continuous_are(A, B, Q, R)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise RiccatiError(f"the control Riccati equation has no stabilizing solution ({exc})") from exc
    S1 = 0.5 * (S1 + S1.T)
    K = r_solve(B.T @ S1)
    eig = np.linalg.eigvals(A - B @ K)
    if not np.all(np.isfinite(S1)) or np.max(eig.real) >= 0:
        raise RiccatiError(
            f"the Riccati solution does not stabilize the system (max Re eig(A-BK) = {np.max(eig.real):.3g})"
        )
    return LQRSolution(A, B, Q, R, S1, K, eig)


def closed_loop_covariance(Af: np.ndarray, Bd: np.ndarray, intensity: np.ndarray | None = None) -> CovarianceSolution:
    """Solve ``Af S2 + S2 Afᵀ + Bd W Bdᵀ = 0`` (paper eq. 8); ``W`` defaults to the identity."""
    W = np.eye(Bd.shape[1]) if intensity is None else intensity
    BdBdT = Bd @ W @ Bd.T
    S2 = scipy.linalg.solve_continuous_lyapunov(Af, -BdBdT)
    S2 = 0.5 * (S2 + S2.T)
    if not np.all(np.isfinite(S2)):
        raise RiccatiError("the closed-loop Lyapunov equation returned non-finite values")
    return CovarianceSolution(Af, BdBdT, S2)
