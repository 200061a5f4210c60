r"""The facet quantities of the embedded-KKT NLPs, written once for the callback and generated twins.

A facet ``j = 2k + a`` of the thrust box is rotor ``k``'s lower (``a = 0``) or upper
(``a = 1``) limit.  :func:`facet_matrix` is ``E`` with ``E[:, j] = e_k(j)`` and
:func:`facet_bounds` the limits ``u_a`` per facet; the duals of the NLP variables are in
units of the hyperplane dual :func:`dual_scale`; every start puts them at the
hyperplane values (:func:`hyperplane_start`), and :func:`dual_bound` recomputes the
certified lower bound ``min_j sqrt(q_j)`` from returned duals (the maths is in
:mod:`.ipopt_epigraph`).  Used by ``ipopt-kkt-callback`` (:mod:`.ipopt_nlp`),
``ipopt-kkt`` (:mod:`.ipopt_kkt`, :mod:`.symbolic_kkt`) and the exact Hessian of
``ipopt-closed-form`` (:mod:`.symbolic_nlp`, facet rows to rotors).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from casadi_codesign.cost.problem import Problem
from casadi_codesign.errors import CodesignError

__all__ = ["FacetBound", "dual_bound", "dual_scale", "facet_bounds", "facet_matrix", "hyperplane_start"]


def facet_matrix(m: int) -> np.ndarray:
    """``E`` (m × 2m): ``E[:, j] = e_k`` for facet ``j = 2k + a`` of ``m`` rotors."""
    E = np.zeros((m, 2 * m))
    E[np.repeat(np.arange(m), 2), np.arange(2 * m)] = 1.0
    return E


def facet_bounds(problem: Problem) -> np.ndarray:
    """The thrust limit ``u_a`` of every facet ``j = 2k + a``: ``[u_l, u_h, u_l, u_h, …]`` (8N)."""
    return np.tile([problem.u_min, problem.u_max], problem.n_inputs)


def dual_scale(problem: Problem, engine) -> float:
    """The hyperplane dual ``2 (u_h − u_l) / σ_min²`` of the evenly spaced layout (σ_min = 1 where it fails).

    ``engine(θ).sigma`` are the rotor thrust standard deviations (the scipy pipeline).
    """
    try:
        sigma_ref = float(np.min(engine(problem.evenly_spaced()).sigma))
    except CodesignError:
        sigma_ref = 1.0
    return 2.0 * (problem.u_max - problem.u_min) / sigma_ref**2


def hyperplane_start(problem: Problem, ubar, P, sigma) -> tuple[np.ndarray, np.ndarray]:
    """Facet primals ``X`` (12 × 8N) and duals ``ν`` (8N, unscaled) at the hyperplane values, where ``q_j = h_j²``.

    ``μ = 0``, ``ν_j = 2 (u_a − ū_k) / σ_k²`` and the stationarity point ``X = −½ P E diag(ν)``.
    """
    E = facet_matrix(problem.n_inputs)
    nu = 2.0 * (facet_bounds(problem) - E.T @ ubar) / np.repeat(sigma, 2) ** 2
    X = -0.5 * P @ (E * nu)
    return X, nu


@dataclass(frozen=True)
class FacetBound:
    """:func:`dual_bound`'s result: the bound ``sqrt(min_j q_j)``, the duality gap at the binding facet, ``q``."""

    bound: float
    gap: float
    q: np.ndarray


def dual_bound(problem: Problem, s, mu_lo, mu_hi, nu) -> FacetBound:
    """The certified lower bound of the margin from facet duals (unscaled), with the exact ``Σ_u = K S_2 Kᵀ``.

    ``s`` has ``K``, ``P = S_2 Kᵀ`` and ``ubar`` at the layout; the duals ``μ`` are clipped
    to ``≥ 0`` (weak duality holds for any such point).
    """
    E = facet_matrix(problem.n_inputs)
    mu_lo, mu_hi = np.clip(mu_lo, 0.0, None), np.clip(mu_hi, 0.0, None)
    Sigma = s.K @ s.P
    Lam = mu_lo - mu_hi + E * nu
    quad = np.einsum("aj,ab,bj->j", Lam, Sigma, Lam)
    linear = (
        (s.ubar - problem.u_max) @ mu_hi
        + (problem.u_min - s.ubar) @ mu_lo
        + nu * (facet_bounds(problem) - E.T @ s.ubar)
    )
    q = -0.25 * quad + linear
    j = int(np.argmin(q))
    # Primal objective of the stationarity point x = -½ S2 Kᵀ λ is ¼ λᵀ Σ_u λ; gap = primal − dual.
    return FacetBound(float(np.sqrt(max(q[j], 0.0))), float(0.25 * quad[j] - q[j]), q)
