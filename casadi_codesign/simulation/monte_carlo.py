r"""Checks of the linear-Gaussian prediction against simulation.

* :func:`covariance_check` — empirical stationary state covariance of many
  independent hover runs against the Lyapunov solution ``S_2`` (scaled to the
  intensity used), with the linearised exact-discretisation simulator
  (:func:`.simulators.simulate_linear`) or the nonlinear one (CasADi RK4, zero-order
  hold control, rotor clipping).  Runs start at hover and a burn-in of several
  closed-loop time constants is discarded, so the estimate does not use ``S_2``.
  Its standard error comes from the spread of the per-run estimates (runs are
  independent), so a reported error can be judged against it.  The nonlinear check
  also counts the controller steps in which any rotor command leaves its limits
  (per run, so the fraction has a standard error too).
* :func:`predicted_saturation` — what the Gaussian prediction
  :math:`u \sim \mathcal N(\bar u, \Sigma_u)` says about the fraction of time any
  rotor saturates: the per-facet lower bound :math:`\max_{k,a} \Phi(-\delta_{k,a})`
  (the margin's facet gives :math:`\Phi(-\text{margin})`), the union (Bonferroni)
  upper bound :math:`\sum_{k,a}\Phi(-\delta_{k,a})`, and a seeded Monte Carlo
  estimate from the Gaussian.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from ..checks import check_seed
from ..cost.margin import input_covariance_factor
from ..errors import ParameterError
from ..vehicle.rigid_body import NX
from .noise import intensity_matrix, noise_factor
from .simulators import ClosedLoop, simulate_linear

__all__ = ["CovarianceCheck", "covariance_check", "SaturationPrediction", "predicted_saturation"]


@dataclass(frozen=True)
class CovarianceCheck:
    """Empirical vs predicted stationary covariance (12×12, state order of :mod:`casadi_codesign.vehicle.rigid_body`).

    Attributes
    ----------
    empirical, predicted : ndarray (12, 12)
    relative_frobenius : float
        ``‖empirical - predicted‖_F / ‖predicted‖_F``.
    relative_diagonal : ndarray (12,)
        ``|empirical_ii - predicted_ii| / predicted_ii``.
    diagonal_standard_error : ndarray (12,)
        Standard error of ``empirical_ii / predicted_ii`` from the spread across runs.
    samples : int
        Samples pooled (runs × instants after burn-in).
    simulator : str
        ``"linear"`` or ``"nonlinear"``.
    """

    empirical: np.ndarray
    predicted: np.ndarray
    relative_frobenius: float
    relative_diagonal: np.ndarray
    diagonal_standard_error: np.ndarray
    samples: int
    simulator: str
    runs: int
    duration: float
    saturation_fraction: float | None = None
    saturation_standard_error: float | None = None

    @property
    def max_relative_diagonal(self) -> float:
        return float(np.max(self.relative_diagonal))

    def to_dict(self) -> dict:
        return {
            "simulator": self.simulator,
            "runs": self.runs,
            "duration_per_run": self.duration,
            "samples": self.samples,
            "relative_frobenius": self.relative_frobenius,
            "max_relative_diagonal": self.max_relative_diagonal,
            "relative_diagonal": self.relative_diagonal.tolist(),
            "diagonal_standard_error": self.diagonal_standard_error.tolist(),
            "saturation_fraction": self.saturation_fraction,
            "saturation_standard_error": self.saturation_standard_error,
            "empirical_covariance": self.empirical.tolist(),
            "predicted_covariance": self.predicted.tolist(),
        }


def _compare(
    per_run: np.ndarray,
    predicted: np.ndarray,
    samples: int,
    simulator: str,
    runs: int,
    duration: float,
    saturation: np.ndarray | None = None,
) -> CovarianceCheck:
    empirical = per_run.mean(axis=0)
    empirical = 0.5 * (empirical + empirical.T)
    d = np.diag(predicted)
    ratios = np.einsum("rii->ri", per_run) / d
    se = ratios.std(axis=0, ddof=1) / math.sqrt(runs) if runs > 1 else np.full(NX, np.nan)
    return CovarianceCheck(
        empirical=empirical,
        predicted=predicted,
        relative_frobenius=float(np.linalg.norm(empirical - predicted) / np.linalg.norm(predicted)),
        relative_diagonal=np.abs(np.diag(empirical) - d) / d,
        diagonal_standard_error=se,
        samples=samples,
        simulator=simulator,
        runs=runs,
        duration=duration,
        saturation_fraction=None if saturation is None else float(saturation.mean()),
        saturation_standard_error=(
            None if saturation is None or runs < 2 else float(saturation.std(ddof=1) / math.sqrt(runs))
        ),
    )


def covariance_check(
    evaluation,
    simulator: str = "linear",
    intensity=1.0,
    runs: int = 200,
    duration: float = 200.0,
    burn_in: float = 15.0,
    step: float | None = None,
    seed: int = 0,
    gain: np.ndarray | None = None,
    chunk: int = 500,
    progress: bool = False,
) -> CovarianceCheck:
    """Empirical stationary covariance of ``runs`` hover runs vs the Lyapunov prediction.

    Parameters
    ----------
    evaluation : Evaluation
    simulator : {"linear", "nonlinear"}
        ``"linear"``: exact discretisation (sample ``step`` default 0.05 s).  ``"nonlinear"``:
        the CasADi plant with RK4 and zero-order-hold control at period ``step``
        (default 0.01 s), one RK4 step per period, noise held over the step.
    intensity : float or (6, 6) array
        Noise intensity ``W``; the prediction is the Lyapunov solution for ``W``.  For
        the nonlinear check keep it small so saturation and nonlinearity are negligible.
    runs, duration, burn_in : int, float, float
        Independent runs, seconds simulated per run, seconds discarded at the start.
    seed : int
        Seed of the noise.
    """
    if simulator not in ("linear", "nonlinear"):
        raise ParameterError(f"simulator must be 'linear' or 'nonlinear', got {simulator!r}")
    if not (0 <= burn_in < duration):
        raise ParameterError(f"burn_in must be in [0, duration); got burn_in={burn_in}, duration={duration}")
    W = intensity_matrix(intensity)
    loop = ClosedLoop(evaluation, gain)
    predicted = loop.predicted_covariance(W)
    if simulator == "linear":
        h = 0.05 if step is None else step
        sim = simulate_linear(evaluation, duration, h, W, runs, seed, gain)
        keep = sim.time >= burn_in - 1e-12
        x = sim.state[:, keep, :]
        per_run = np.einsum("rti,rtj->rij", x, x) / x.shape[1]
        return _compare(per_run, predicted, x.shape[0] * x.shape[1], "linear", runs, duration)

    h = 0.01 if step is None else step
    n = int(round(duration / h))
    n_burn = int(round(burn_in / h))
    step_fn = loop.step_function(h, 1, None, None)
    m = min(chunk, n)
    batch = step_fn.mapaccum(m).map(runs)
    rng = np.random.default_rng(check_seed(seed))
    L = noise_factor(W) / math.sqrt(h)
    x = np.zeros((NX, runs))
    zeros_ref = np.zeros((NX, m * runs))
    zeros_wind = np.zeros((3, m * runs))
    sums = np.zeros((runs, NX))
    outer = np.zeros((runs, NX, NX))
    count = 0
    saturated = np.zeros(runs)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc="covariance check", unit="step", leave=False, disable=None, mininterval=0.5)
    k = 0
    while k < n:
        noise = L @ rng.standard_normal((6, m * runs))
        X, Uc, _ = batch(x, zeros_ref, noise, zeros_wind)
        X = np.asarray(X).reshape(NX, runs, m)  # run r, step j at column r*m + j
        Uc = np.asarray(Uc).reshape(-1, runs, m)
        if not np.all(np.isfinite(X)):
            raise ParameterError("a nonlinear run diverged during the covariance check; lower the noise intensity")
        # Samples at instants k+1 .. k+m; keep those after the burn-in.
        idx = np.arange(k + 1, k + m + 1)
        sel = idx >= n_burn
        Xs = X[:, :, sel]
        sums += Xs.sum(axis=2).T
        outer += np.einsum("irt,jrt->rij", Xs, Xs)
        count += int(sel.sum())
        out = (Uc < evaluation.problem.u_min) | (Uc > evaluation.problem.u_max)
        saturated += np.any(out, axis=0).sum(axis=1)
        x = X[:, :, -1]
        k += m
        if bar is not None:
            bar.update(m)
    if bar is not None:
        bar.close()
    mean = sums / count
    per_run = outer / count - np.einsum("ri,rj->rij", mean, mean)
    return _compare(per_run, predicted, count * runs, "nonlinear", runs, duration, saturation=saturated / k)


@dataclass(frozen=True)
class SaturationPrediction:
    """Probability that at least one rotor command is outside ``[u_l, u_h]`` for ``u ~ N(ū, Σ_u)``."""

    lower_bound: float
    union_bound: float
    monte_carlo: float
    monte_carlo_standard_error: float
    samples: int
    facet_probabilities: np.ndarray

    def to_dict(self) -> dict:
        return {
            "lower_bound": self.lower_bound,
            "union_bound": self.union_bound,
            "monte_carlo": self.monte_carlo,
            "monte_carlo_standard_error": self.monte_carlo_standard_error,
            "samples": self.samples,
        }


def predicted_saturation(
    ubar: np.ndarray, K: np.ndarray, S2: np.ndarray, u_min: float, u_max: float, samples: int = 200_000, seed: int = 0
) -> SaturationPrediction:
    r"""Predicted saturation probability of the Gaussian input :math:`\mathcal N(\bar u, K S_2 K^T)`.

    ``S2`` is the state covariance at the intensity of interest.  The facet
    probabilities are :math:`\Phi(-(\bar u_k - u_l)/\sigma_k)` and
    :math:`\Phi(-(u_h - \bar u_k)/\sigma_k)`; their maximum is a lower bound on
    P(any saturates), their sum an upper bound.  The Monte Carlo draws
    :math:`\bar u + L z`, :math:`\Sigma_u = L L^T`, :math:`z \sim \mathcal N(0, I)`.
    """
    ubar = np.asarray(ubar, dtype=float)
    L = input_covariance_factor(K, S2)
    sigma = np.linalg.norm(L, axis=1)
    live = sigma > 1e-14
    p_low = np.zeros_like(ubar)
    p_high = np.zeros_like(ubar)
    p_low[live] = ndtr(-(ubar[live] - u_min) / sigma[live])
    p_high[live] = ndtr(-(u_max - ubar[live]) / sigma[live])
    facets = np.column_stack([p_low, p_high]).ravel()
    rng = np.random.default_rng(check_seed(seed))
    hits = 0
    done = 0
    while done < samples:
        b = min(50_000, samples - done)
        u = ubar + rng.standard_normal((b, L.shape[1])) @ L.T
        hits += int(np.any((u < u_min) | (u > u_max), axis=1).sum())
        done += b
    p = hits / samples
    return SaturationPrediction(
        lower_bound=float(facets.max()),
        union_bound=float(min(1.0, facets.sum())),
        monte_carlo=p,
        monte_carlo_standard_error=math.sqrt(p * (1 - p) / samples),
        samples=samples,
        facet_probabilities=facets,
    )
