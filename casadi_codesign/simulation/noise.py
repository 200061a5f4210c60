"""White-noise disturbances of a run: intensity, its factor, exact (Van Loan) discretisation, distance to saturation."""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from ..errors import ParameterError

__all__ = [
    "NOMINAL_INTENSITY",
    "NOMINAL_INTENSITY_UNIT",
    "intensity_matrix",
    "mahalanobis_to_saturation",
    "noise_factor",
    "nominal_intensity",
    "van_loan",
]

#: Nominal noise intensity ``W = s I`` of the default ``"physical"`` disturbance model:
#: ``s = 0.004`` N²·s for the force channels and (N·m)²·s for the torque channels.  A
#: modelling choice, not a fit to flight data, derived so that the presets' optimal
#: layouts sit about three standard deviations from saturation: the margin scales with
#: ``1/√s``, so ``s = (m̃/3)²`` with ``m̃`` = 0.18, the median of the presets' optimal
#: buildable margins at unit intensity (panel-a 0.265, panel-b 0.184, panel-c 0.180),
#: gives 0.0036, rounded to 0.004 (the optima then sit 4.2, 2.9 and 2.8 standard
#: deviations from saturation).
NOMINAL_INTENSITY = 0.004
#: Nominal intensity of the ``"unit"`` model, ``0.01`` ((m/s²)²·s and (rad/s²)²·s), by the
#: same rule from that model's optimal margins (0.30–0.35 without keep-out constraints).
NOMINAL_INTENSITY_UNIT = 0.01


def nominal_intensity(disturbance: str) -> float:
    """Nominal noise intensity ``s`` (``W = s I``) for a disturbance model (see :data:`NOMINAL_INTENSITY`)."""
    return NOMINAL_INTENSITY_UNIT if disturbance == "unit" else NOMINAL_INTENSITY


def intensity_matrix(value) -> np.ndarray:
    """``W`` as a symmetric positive semidefinite 6×6 array (a number ``s`` means ``s I``)."""
    try:
        W = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"noise intensity must be a number or a 6x6 matrix, got {value!r}") from None
    if W.ndim == 0:
        if not math.isfinite(float(W)) or W < 0:
            raise ParameterError(f"noise intensity must be a finite number >= 0, got {float(W)!r}")
        return float(W) * np.eye(6)
    if W.shape != (6, 6) or not np.all(np.isfinite(W)):
        raise ParameterError(f"noise intensity must be a number or a finite 6x6 matrix; got shape {W.shape}")
    if np.linalg.norm(W - W.T) > 1e-12 * max(1.0, np.linalg.norm(W)):
        raise ParameterError("noise intensity matrix must be symmetric")
    if np.linalg.eigvalsh(W).min() < -1e-12 * max(1.0, np.linalg.norm(W)):
        raise ParameterError("noise intensity matrix must be positive semidefinite")
    return 0.5 * (W + W.T)


def noise_factor(W: np.ndarray) -> np.ndarray:
    """A factor ``L`` with ``L Lᵀ = W``: Cholesky (unique, so scaling ``W`` scales the noise
    exactly), or a symmetric eigenvalue factor when ``W`` is singular."""
    try:
        return np.linalg.cholesky(W)
    except np.linalg.LinAlgError:
        pass
    w, V = np.linalg.eigh(W)
    return V * np.sqrt(np.clip(w, 0.0, None))


def van_loan(Af: np.ndarray, BdWBdT: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Exact discretisation of :math:`\dot x = A_f x + B_d w`: ``(Φ, Q_h)``.

    :math:`\Phi = e^{A_f h}`, :math:`Q_h = \int_0^h e^{A_f s} B_d W B_d^T e^{A_f^T s} ds`,
    from :math:`\exp\left(h\begin{bmatrix}-A_f & B_dWB_d^T\\ 0 & A_f^T\end{bmatrix}\right) =
    \begin{bmatrix}\cdot & F_{12}\\ 0 & F_{22}\end{bmatrix}`: :math:`\Phi = F_{22}^T`,
    :math:`Q_h = \Phi F_{12}` (Van Loan, IEEE TAC 1978).
    """
    n = Af.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -Af
    M[:n, n:] = BdWBdT
    M[n:, n:] = Af.T
    F = scipy.linalg.expm(M * h)
    Phi = F[n:, n:].T
    Qh = Phi @ F[:n, n:]
    return Phi, 0.5 * (Qh + Qh.T)


def mahalanobis_to_saturation(thrust: np.ndarray, sigma: np.ndarray, u_min: float, u_max: float) -> np.ndarray:
    r"""Least Mahalanobis distance from thrust vectors to the saturation facets.

    The closed form of :mod:`casadi_codesign.cost.margin` with the current thrust in place of :math:`\bar u`:
    :math:`\min_k \min(u_k - u_l, u_h - u_k)/\sigma_k` (negative when a rotor is outside
    its limits).  ``thrust`` has shape (n, 4N), ``sigma`` (4N,); returns shape (n,).
    Rotors with ``sigma_k = 0`` never reach a facet and are skipped.
    """
    thrust = np.atleast_2d(thrust)
    slack = np.minimum(thrust - u_min, u_max - thrust)
    live = sigma > 1e-14
    if not np.any(live):
        return np.full(thrust.shape[0], np.inf)
    return np.min(slack[:, live] / sigma[live], axis=1)
