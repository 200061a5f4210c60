r"""LQR (H2) synthesis and closed-loop covariance: paper eqs. (5)–(8).

:func:`lqr` solves the continuous algebraic Riccati equation

.. math:: A^T S_1 + S_1 A - S_1 B R^{-1} B^T S_1 + Q = 0, \quad K = R^{-1}(B^T S_1 + N^T)

with :math:`Q = C^T C`, :math:`R = D^T D`, :math:`N = C^T D`; :func:`closed_loop_covariance`
solves the Lyapunov equation :math:`A_f S_2 + S_2 A_f^T + B_d W B_d^T = 0` with
:math:`A_f = A - B K`.  Both results carry their relative residuals, so a caller can
check them the way qpsolvers' ``Solution`` is checked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..errors import ParameterError, RiccatiError

__all__ = [
    "LQRSolution",
    "CovarianceSolution",
    "LQISolution",
    "lqr",
    "lqi",
    "lqi_design_gain",
    "integral_closed_loop",
    "closed_loop_covariance",
    "controllability_defect",
    "INTEGRATED_STATES",
    "INTEGRAL_WEIGHT",
]

#: States whose error the integral-action controller integrates: x, y, z and yaw
#: (indices in the state order of :mod:`.model`).
INTEGRATED_STATES = (0, 1, 2, 8)
#: 0.5 1/s: integral weight ``κ`` of :func:`lqi_design_gain`.  The integral of each
#: integrated error is weighted like the error itself, times ``κ``: the integrators then
#: act over a few seconds, slower than the LQR's position loop (its slowest poles are
#: near 0.5–1 1/s on the presets), so the noise response changes little while a
#: constant disturbance is removed within about ten seconds.  A design choice, not a
#: value from the paper (which uses no integral action).
INTEGRAL_WEIGHT = 0.5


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
    return float(
        np.linalg.norm(AS + AS.T - SGS + Q) / (2 * np.linalg.norm(AS) + np.linalg.norm(SGS) + np.linalg.norm(Q))
    )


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


@dataclass(frozen=True)
class LQISolution:
    r"""LQR with integral action (LQI) on selected states.

    The plant :math:`\dot x = A x + B u` is augmented with integrators
    :math:`\dot\xi = E x` (``E`` selects the integrated states), and the LQR of the
    augmented system :math:`A_a = [[A, 0], [E, 0]]`, :math:`B_a = [B; 0]` with
    :math:`Q_a = \mathrm{blkdiag}(Q, Q_i)` and the same ``R`` gives
    :math:`u = -K_x x - K_i \xi`.  With a Hurwitz :math:`A_a - B_a K_a`, any constant
    disturbance leaves :math:`E x = 0` at steady state (the integrators' derivative must
    vanish there).

    Attributes
    ----------
    augmented : LQRSolution
        The LQR of the augmented system (``K`` has shape (m, n + n_i)).
    integrated : tuple of int
        Indices of the integrated states.
    """

    augmented: LQRSolution
    integrated: tuple

    @property
    def K_state(self) -> np.ndarray:
        """State block ``K_x``, shape (m, n)."""
        return self.augmented.K[:, : self.augmented.A.shape[0] - len(self.integrated)]

    @property
    def K_integral(self) -> np.ndarray:
        """Integrator block ``K_i``, shape (m, n_i)."""
        return self.augmented.K[:, self.augmented.A.shape[0] - len(self.integrated) :]

    def residual(self) -> float:
        return self.augmented.residual()

    def steady_state(self, Bd: np.ndarray, disturbance: np.ndarray) -> np.ndarray:
        r"""Steady state :math:`[x; \xi]` of the linear closed loop under a constant disturbance.

        :math:`0 = (A_a - B_a K_a) x_a + [B_d; 0] d`, so
        :math:`x_a = -(A_a - B_a K_a)^{-1} [B_d; 0] d`.
        """
        sol = self.augmented
        n_a = sol.A.shape[0]
        Bda = np.vstack([Bd, np.zeros((len(self.integrated), Bd.shape[1]))])
        return -np.linalg.solve(sol.A - sol.B @ sol.K, Bda @ np.asarray(disturbance, dtype=float).reshape(-1))[:n_a]


def lqi(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, Qi: np.ndarray, integrated=INTEGRATED_STATES
) -> LQISolution:
    """LQR with integrators on the states ``integrated`` (see :class:`LQISolution`).

    ``Qi`` (n_i × n_i) weighs the integrator states.

    Raises
    ------
    RiccatiError
        When the augmented system has no stabilizing solution (e.g. an integrated
        state the inputs cannot move, or ``Qi`` not positive definite on it).
    """
    integrated = tuple(int(i) for i in integrated)
    n, n_i = A.shape[0], len(integrated)
    Qi = np.asarray(Qi, dtype=float)
    if Qi.shape != (n_i, n_i):
        raise RiccatiError(f"Qi must be {n_i}x{n_i} (one row per integrated state), got shape {Qi.shape}")
    E = np.zeros((n_i, n))
    E[np.arange(n_i), integrated] = 1.0
    Aa = np.block([[A, np.zeros((n, n_i))], [E, np.zeros((n_i, n_i))]])
    Ba = np.vstack([B, np.zeros((n_i, B.shape[1]))])
    Qa = np.block([[Q, np.zeros((n, n_i))], [np.zeros((n_i, n)), Qi]])
    return LQISolution(lqr(Aa, Ba, Qa, R), integrated)


def lqi_design_gain(evaluation, integral_weight: float = INTEGRAL_WEIGHT) -> LQISolution:
    r"""The integral-action controller of a design: the design's LQR weights plus integrators.

    Integrators on x, y, z and yaw (:data:`INTEGRATED_STATES`); their weights are the
    design's position and yaw weights times ``integral_weight`` ``κ`` (1/s):
    :math:`Q_i = \kappa^2\,\mathrm{diag}(c_{xy}^2, c_{xy}^2, c_z^2, c_\psi^2)` with the
    paper's :math:`c_{xy} = 0.5`, :math:`c_z = 10`, :math:`c_\psi = 50` by default (the
    diagonal of ``CᵀC`` on those states), and the same ``R = DᵀD``.
    """
    if not (isinstance(integral_weight, (int, float)) and math.isfinite(integral_weight) and integral_weight > 0):
        raise ParameterError(f"the integral weight must be a positive number (1/s), got {integral_weight!r}")
    prob = evaluation.problem
    n_u = prob.n_inputs
    C, D = prob.weights.C(n_u), prob.weights.D(n_u)
    Q, R = C.T @ C, D.T @ D
    q = np.diag(Q)[list(INTEGRATED_STATES)]
    return lqi(evaluation.A, evaluation.B, Q, R, integral_weight**2 * np.diag(q))


def integral_closed_loop(A, B, Bd, K, K_integral, integrated) -> tuple[np.ndarray, np.ndarray]:
    r"""Closed loop of :math:`u = -K x - K_i \xi`, :math:`\dot\xi = E x`: ``(A_f, B_d)`` of the state
    :math:`[x; \xi]`, (n + n_i) square and (n + n_i) × 6; without integrators (n_i = 0) the
    plain :math:`A - B K` and :math:`B_d`."""
    n, n_i = A.shape[0], len(integrated)
    E = np.zeros((n_i, n))
    E[np.arange(n_i), list(integrated)] = 1.0
    Af = np.block([[A - B @ K, -B @ K_integral], [E, np.zeros((n_i, n_i))]])
    return Af, np.vstack([Bd, np.zeros((n_i, Bd.shape[1]))])
