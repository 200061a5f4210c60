r"""Derivative-free formulation: multi-start Nelder–Mead on the saturation margin (paper, Alg. 1).

The objective is :math:`-\text{margin}(\theta)` evaluated through the
:class:`~casadi_codesign.cost.CostCallback` (by default on the closed-form
backend; the best layout is re-evaluated with the paper's literal QP backend as a
check).  Angles are unconstrained reals; the cost is :math:`2\pi`-periodic in each.

Module spacing: overlapping modules (centres closer than ``problem.clearance``) are
penalized by ``SPACING_PENALTY * problem.spacing_violation(theta)`` (an exact L1
penalty), so the search returns layouts that respect the clearance.

Permutation symmetry: permuting :math:`\theta` permutes identical modules, so the
cost is invariant.  Starts are drawn in canonical form (sorted, wrapped to
:math:`[0, 2\pi)`), starts equal up to permutation are skipped, and every returned
layout is canonical.  Start 0 is the evenly spaced layout, the others are drawn
uniformly with ``numpy.random.default_rng(seed)``, so a run is reproducible.
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.optimize

from casadi_codesign.cost.backends import DEFAULT_BACKEND, get_backend
from casadi_codesign.cost.callbacks import CostCallback
from casadi_codesign.cost.design import Design, StartResult
from casadi_codesign.cost.problem import Problem, canonical_theta
from casadi_codesign.cost.tolerances import SPACING_TOLERANCE
from casadi_codesign.errors import InfeasibleHover, ParameterError
from casadi_codesign.threads import single_threaded_blas

from .starts import draw_starts

__all__ = ["solve"]

#: Objective value for a layout where the rotors cannot hold hover at all.
_HOVER_PENALTY = 1e6
#: Exact (L1) penalty on module overlap, margin units per metre of violation.  It
#: exceeds the margin's sensitivity to module positions (well below 10 per metre for
#: the presets), so constrained optima of the penalized cost are those of the
#: constrained problem.
SPACING_PENALTY = 100.0


def solve(
    problem: Problem,
    starts: int = 8,
    seed: int = 0,
    backend: str = DEFAULT_BACKEND,
    initial_step: float = 0.4,
    xatol: float = 1e-7,
    fatol: float = 1e-10,
    max_evaluations: int | None = None,
    progress: bool = False,
    check_backend: str | None = "qp",
    objective_wrapper=None,
    restarts: int = 4,
) -> Design:
    """Multi-start Nelder–Mead.

    Parameters
    ----------
    problem : Problem
    starts : int
        Number of local searches (>= 1).
    seed : int
        Seed of ``numpy.random.default_rng`` for the random starts.
    backend : str
        Cost backend used during the search (``"python"``: closed form).
    initial_step : float
        Edge of the initial simplex, rad.
    xatol, fatol : float
        Simplex size (rad) and objective spread at which a search stops.
    max_evaluations : int, optional
        Per-start evaluation budget (default ``400 N``).
    progress : bool
        Show a progress bar over starts on stderr.

    Notes
    -----
    BLAS runs on one thread during the search (``threadpoolctl``): the matrices are
    small and threading only adds overhead.
    check_backend : str or None
        Backend used to re-evaluate the best layout (``"qp"`` by default).
    objective_wrapper : callable, optional
        ``f(theta, margin) -> objective`` to add penalties (used by the spacing
        constraints); defaults to ``-margin``.
    restarts : int
        After a search stops, restart it from its best point with a fresh simplex of
        edge ``initial_step``, up to ``restarts`` times, while the objective improves
        by more than ``fatol``.  Nelder–Mead can stall at non-stationary points of a
        nonsmooth max–min (the margin is a minimum of 8N smooth terms, with kinks at
        the outline's corners); fresh simplices restore progress (e.g. panel-a: a
        start that stalled at 0.2933 reaches the optimum 0.29696).
    """
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 1:
        raise ParameterError(f"starts must be a positive integer, got {starts!r}")
    if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
        raise ParameterError(f"restarts must be a non-negative integer, got {restarts!r}")
    n = problem.n_modules
    budget = max_evaluations or 400 * n
    rng = np.random.default_rng(seed)
    cb = CostCallback(problem, backend=backend)
    with single_threaded_blas():
        return _search(problem, cb, rng, starts=starts, seed=seed, n=n, budget=budget, backend=backend,
                       initial_step=initial_step, xatol=xatol, fatol=fatol, restarts=restarts,
                       progress=progress, check_backend=check_backend, objective_wrapper=objective_wrapper)


def _search(problem, cb, rng, *, starts, seed, n, budget, backend, initial_step, xatol, fatol, restarts,
            progress, check_backend, objective_wrapper) -> Design:
    # Generated-cost backends give margin and spacing violation in one call (no Callback).
    backend_impl = get_backend(backend)
    fast_calls = [0]
    t0 = time.perf_counter()

    def n_evaluations() -> int:
        return cb.n_evaluations + fast_calls[0]

    def objective(theta: np.ndarray) -> float:
        try:
            terms = backend_impl.objective_terms(problem, theta)
            if terms is not None:
                fast_calls[0] += 1
                margin, spacing = terms
            else:
                margin, spacing = float(cb(theta)[0]), None
        except InfeasibleHover:
            return _HOVER_PENALTY
        if objective_wrapper is not None:
            return float(objective_wrapper(theta, margin))
        if spacing is None:
            spacing = problem.spacing_violation(theta)
        return -margin + SPACING_PENALTY * spacing

    results: list[StartResult] = []
    iterator = draw_starts(n, starts, rng, problem.evenly_spaced())
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc="nelder-mead", unit="start", leave=False)
    for theta0 in iterator:
        before = n_evaluations()
        x, best_fun, nit = theta0, math.inf, 0
        for _ in range(1 + restarts):
            simplex = np.vstack([x, x + initial_step * np.eye(n)])
            res = scipy.optimize.minimize(
                objective,
                x,
                method="Nelder-Mead",
                options={
                    "initial_simplex": simplex,
                    "xatol": xatol,
                    "fatol": fatol,
                    "maxfev": budget,
                    "adaptive": n >= 4,
                },
            )
            nit += int(res.nit)
            improved = res.fun < best_fun - fatol
            if res.fun < best_fun:
                x, best_fun = res.x, float(res.fun)
            if not improved:
                break
        res.x, res.nit = x, nit
        results.append(
            StartResult(
                theta0=theta0,
                theta=canonical_theta(res.x),
                margin=float(problem.cost(res.x, backend)[0]),
                evaluations=n_evaluations() - before,
                iterations=int(res.nit),
                success=bool(res.success),
                message=str(res.message),
            )
        )
    feasible = [r for r in results if problem.spacing_violation(r.theta) <= SPACING_TOLERANCE] or results
    best = max(feasible, key=lambda r: r.margin)
    wall = time.perf_counter() - t0
    evaluation = problem.evaluate(best.theta, backend=check_backend or backend)
    status = "ok" if any(r.success for r in results) else "max evaluations reached"
    if not math.isfinite(best.margin):
        status = "failed"
    return Design(
        problem=problem,
        theta=best.theta,
        evaluation=evaluation,
        formulation="nelder-mead",
        backend=backend,
        evaluations=n_evaluations(),
        wall_time=wall,
        seed=seed,
        starts=results,
        status=status,
    )
