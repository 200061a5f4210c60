r"""Saturation margin: least Mahalanobis distance from the hover thrust to the thrust box.

Given the hover thrust :math:`\bar u \in \mathbb{R}^m` (m = 4N), the input covariance
:math:`\Sigma_u = K S_2 K^T` and the box :math:`u_l \le u \le u_h`, the paper (eq. 10,
Algorithm 1) solves one QP per facet :math:`\{u_k = u_a\}`, :math:`u_a \in \{u_l, u_h\}`:

.. math:: d_{k,a} = \min_u\; d_M(u; \bar u, \Sigma_u) \quad \text{s.t.}\quad u_l \le u \le u_h,\; u_k = u_a,

and the margin is :math:`\min_{k,a} d_{k,a}`.

Singular covariance
-------------------
:math:`\Sigma_u` has rank at most 12 (it is :math:`K S_2 K^T` with ``K`` of size
``m × 12``), so for N ≥ 4 it is singular and :math:`\Sigma_u^{-1}` does not exist.
Both backends work with a factor :math:`\Sigma_u = L L^T` (``L = K G`` with
:math:`S_2 = G G^T`).  Points the distribution can reach are :math:`u = \bar u + L z`
and :math:`d_M = \|z\|` (minimum-norm ``z``); points off that affine subspace are at
infinite distance.  The QP is posed in ``z`` (``P = 2I``, always well-posed).

Closed form
-----------
For one unconstrained hyperplane :math:`u_k = a`, Cauchy–Schwarz on :math:`L_k z = a -
\bar u_k` gives :math:`\min \|z\| = |a - \bar u_k| / \sigma_k`, :math:`\sigma_k =
\|L_k\| = \sqrt{\Sigma_u[k,k]}`, attained at :math:`z^* = (a-\bar u_k) L_k^T/\sigma_k^2`.
*Claim:* when :math:`\bar u` is inside the box, the least facet distance equals the
least hyperplane distance :math:`\delta^* = \min_k \min(\bar u_k - u_l, u_h - \bar
u_k)/\sigma_k`.  *Proof:* each facet QP has more constraints than its hyperplane, so
:math:`d_{k,a} \ge |a-\bar u_k|/\sigma_k \ge \delta^*`.  Conversely let :math:`(k^*,
a^*)` attain :math:`\delta^*` and :math:`u^* = \bar u + L z^*`.  For every ``j``,
:math:`|u^*_j - \bar u_j| = |L_j z^*| \le \sigma_j \|z^*\| = \sigma_j \delta^* \le`
(slack of ``j``), so :math:`u^*` lies in the box and is feasible for facet
:math:`(k^*, a^*)`; hence :math:`d_{k^*,a^*} \le \delta^*`. ∎

Sign
----
The closed form is signed: when :math:`\bar u` leaves the box some slack is negative
and so is the margin ("infeasible by this many standard deviations").  The facet QPs
measure distances to a box that does not contain :math:`\bar u`, which is meaningless
as a margin, so the QP backend reports the signed closed form in that case.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import SolverError

__all__ = ["MarginResult", "closed_form_margin", "qp_margin", "input_covariance_factor"]

#: A rotor whose thrust standard deviation is below this (N) never reaches a facet.
SIGMA_FLOOR = 1e-14

#: Tight tolerances so the QP distances agree with the closed form to ~1e-9.
_SOLVER_TOLERANCES = {
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
}


@dataclass(frozen=True)
class MarginResult:
    """Saturation margin and where it is attained.

    Attributes
    ----------
    margin : float
        Least Mahalanobis distance (dimensionless, standard deviations); negative
        when the hover thrust leaves the box.
    rotor : int
        Index ``k`` of the binding rotor.
    bound : str
        ``"lower"`` or ``"upper"``: which facet binds.
    facet_distances : ndarray, shape (2m,)
        Distance of each facet, ordered ``[lower_0, upper_0, lower_1, ...]``.
    method : str
        ``"closed-form"`` or ``"qp"``.
    statuses : list of str
        Per-QP solver status (QP method only).
    max_primal_residual : float
        Largest QP primal residual (QP method only), newtons.
    """

    margin: float
    rotor: int
    bound: str
    facet_distances: np.ndarray
    method: str
    statuses: list = field(default_factory=list)
    max_primal_residual: float = 0.0

    def to_dict(self) -> dict:
        return {
            "margin": self.margin,
            "rotor": self.rotor,
            "bound": self.bound,
            "method": self.method,
            "facet_distances": self.facet_distances.tolist(),
            "statuses": sorted(set(self.statuses)),
            "max_primal_residual": self.max_primal_residual,
        }


def input_covariance_factor(K: np.ndarray, S2: np.ndarray) -> np.ndarray:
    """Factor ``L`` (m × 12) with ``Σ_u = K S2 Kᵀ = L Lᵀ``, from a Cholesky factor of ``S2``.

    ``S2`` is positive definite whenever the disturbance excites every state; if it is
    only semidefinite, a symmetric eigenvalue factor is used instead.
    """
    try:
        G = np.linalg.cholesky(S2)
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(S2)
        G = V * np.sqrt(np.clip(w, 0.0, None))
    return K @ G


def _hyperplane_distances(ubar, sigma, u_min, u_max) -> np.ndarray:
    lower = ubar - u_min
    upper = u_max - ubar
    slack = np.column_stack([lower, upper]).ravel()
    sig = np.repeat(sigma, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = np.where(sig > SIGMA_FLOOR, slack / sig, np.where(slack >= 0, np.inf, -np.inf))
    return dist


def closed_form_margin(ubar: np.ndarray, Sigma_u: np.ndarray, u_min: float, u_max: float) -> MarginResult:
    r"""Signed closed-form margin :math:`\min_k \min(\bar u_k - u_l, u_h - \bar u_k)/\sqrt{\Sigma_u[k,k]}`."""
    sigma = np.sqrt(np.clip(np.diag(Sigma_u), 0.0, None))
    dist = _hyperplane_distances(ubar, sigma, u_min, u_max)
    j = int(np.argmin(dist))
    return MarginResult(float(dist[j]), j // 2, ("lower", "upper")[j % 2], dist, "closed-form")


def _solve_facet(qpsolvers, problem, solver):
    """Solve one facet QP with tight tolerances, falling back to the solver defaults."""
    for settings in (_SOLVER_TOLERANCES.get(solver, {}), {}):
        with warnings.catch_warnings():
            # Clarabel warns on every infeasible facet; the status is handled by the caller.
            warnings.simplefilter("ignore", UserWarning)
            sol = qpsolvers.solve_problem(problem, solver=solver, **settings)
        status = str(sol.extras.get("status", "Solved" if sol.found else "not found"))
        if sol.found or "Infeasible" in status:
            break
    return sol, status


def qp_margin(ubar: np.ndarray, L: np.ndarray, u_min: float, u_max: float, solver: str = "clarabel") -> MarginResult:
    r"""The paper's literal method: one QP per facet (2m QPs), solved with qpsolvers.

    Each QP is posed in the coordinates of the factor (:math:`u = \bar u + L z`):

    .. math:: \min_z \|z\|^2 \;\; \text{s.t.}\;\; u_l - \bar u \le L z \le u_h - \bar u,\;\; L_k z = u_a - \bar u_k

    and :math:`d_{k,a} = \|z^*\|`.  A QP that is primal infeasible (the distribution
    cannot reach that facet) has distance ``+inf``.  When :math:`\bar u` is outside the
    box the signed closed form is returned instead (module docstring).

    Raises
    ------
    SolverError
        When a QP solver returns neither a solution nor a certificate of infeasibility.
    """
    import qpsolvers
    import scipy.sparse as sp

    m, r = L.shape
    if np.any(ubar < u_min) or np.any(ubar > u_max):
        closed = closed_form_margin(ubar, L @ L.T, u_min, u_max)
        return MarginResult(
            closed.margin,
            closed.rotor,
            closed.bound,
            closed.facet_distances,
            "qp",
            ["hover outside box: signed closed form"],
        )
    P = sp.csc_matrix(2.0 * np.eye(r))
    q = np.zeros(r)
    G = sp.csc_matrix(np.vstack([L, -L]))
    h = np.concatenate([u_max - ubar, ubar - u_min])
    dist = np.empty(2 * m)
    statuses: list[str] = []
    worst_res = 0.0
    for k in range(m):
        for a_idx, bound in enumerate((u_min, u_max)):
            problem = qpsolvers.Problem(P, q, G, h, sp.csc_matrix(L[k : k + 1]), np.array([bound - ubar[k]]))
            sol, status = _solve_facet(qpsolvers, problem, solver)
            j = 2 * k + a_idx
            almost = status == "AlmostSolved" and sol.x is not None
            if (sol.found or almost) and sol.x is not None:
                z = sol.x
                residual = float(sol.primal_residual())
                if almost and residual > 1e-7:
                    raise SolverError(f"facet QP (rotor {k}) stopped at {status!r} with primal residual {residual:.2g}")
                dist[j] = float(np.linalg.norm(z))
                worst_res = max(worst_res, residual)
                statuses.append("optimal" if sol.found else "almost solved")
            else:
                if "Infeasible" in status:
                    dist[j] = np.inf
                    statuses.append("primal infeasible")
                else:
                    raise SolverError(
                        f"facet QP (rotor {k}, {'lower' if a_idx == 0 else 'upper'}) failed with "
                        f"{solver} status {status!r}"
                    )
    j = int(np.argmin(dist))
    return MarginResult(float(dist[j]), j // 2, ("lower", "upper")[j % 2], dist, "qp", statuses, worst_res)
