r"""Derivative-free formulation: multi-start Nelder–Mead on the saturation margin (paper, Alg. 1).

The objective is :math:`-\text{margin}(\theta)` evaluated through the
:class:`~casadi_codesign.cost.CostCallback` (by default on the closed-form
backend; the best layout is re-evaluated with the paper's literal QP backend as a
check).  Angles are unconstrained reals; the cost is :math:`2\pi`-periodic in each.

Keep-out: overlapping modules (centres closer than ``problem.clearance``) and module
disks over the payload (payload clearance < 0, :mod:`casadi_codesign.vehicle.keepout`) are
penalized by ``SPACING_PENALTY * problem.keepout_penalty(theta, KEEPOUT_BUFFER)`` (an
exact L1 penalty in metres), so the search returns buildable layouts.  The buffer of
20 nm puts the penalized optimum that far inside the constraints, so the simplex's
final spread (``xatol`` 1e-7 rad moves a rotor by about 3e-8 m) cannot leave it
outside the 10 nm tolerance of the exact check; it costs about 1e-8 in margin (the
margin changes by under 1 per metre of clearance on the presets).  The returned layout
is re-checked exactly (:class:`~casadi_codesign.cost.Design` reports ``infeasible``
when no start found a buildable layout).

Active keep-out: the simplex stalls where a module sits on the end of its keep-out
window (the penalty's kink), short of the optimum by up to 1e-4 in margin.  A module's
payload clearance depends on its own angle only, so after each search the modules on a
window end are pinned there exactly (root of the clearance, ``scipy.optimize.brentq``)
and the others are searched again by Nelder–Mead; the result is kept when the
objective does not get worse.  Derivative-free throughout.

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

from casadi_codesign.cost.backends import DEFAULT_BACKEND, get_backend, prepare_backend
from casadi_codesign.cost.callbacks import CostCallback
from casadi_codesign.cost.design import Design, StartResult
from casadi_codesign.cost.problem import Problem, canonical_theta
from casadi_codesign.errors import InfeasibleHover, ParameterError
from casadi_codesign.search_status import budget_status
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
#: Margin (m) by which the penalized search keeps inside the keep-out constraints.
KEEPOUT_BUFFER = 2e-8


def _pin_active_keepout(problem: Problem, theta: np.ndarray):
    """Modules whose payload keep-out is active at ``theta``, and their exact boundary angles.

    A module's payload clearance depends on its own angle only, so an active keep-out
    pins that angle to a window end: found by bracketing a sign change of
    ``clearance - KEEPOUT_BUFFER`` within 1e-4 rad and ``scipy.optimize.brentq``.
    ``None`` when no module is on a boundary.
    """

    def g(phi):
        return float(problem.single_module_clearance([phi])[1][0]) - KEEPOUT_BUFFER

    idx, values = [], []
    for i, a in enumerate(theta):
        g0 = g(a)
        if abs(g0) > 1e-6:
            continue
        for h in (1e-4, -1e-4):
            gh = g(a + h)
            if (gh < 0) != (g0 < 0):
                idx.append(i)
                values.append(scipy.optimize.brentq(g, a, a + h, xtol=1e-14, rtol=1e-15))
                break
    if not idx:
        return None
    return np.array(idx), np.array(values)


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
        Evaluation budget of each local search (each restart of a start gets it anew;
        default ``400 N``).  A search that runs out of it is marked ``budget_stopped``
        and the design's status then starts with ``"budget reached"``.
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
    # Build the backend's generated code first, so that the search time is the search's own.
    compile_time = prepare_backend(problem, backend)
    with single_threaded_blas():
        design = _search(problem, cb, rng, starts=starts, seed=seed, n=n, budget=budget, backend=backend,
                         initial_step=initial_step, xatol=xatol, fatol=fatol, restarts=restarts,
                         progress=progress, check_backend=check_backend, objective_wrapper=objective_wrapper)
    design.compile_time = compile_time
    return design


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
                margin = terms[0]
            else:
                margin = float(cb(theta)[0])
        except InfeasibleHover:
            return _HOVER_PENALTY
        if objective_wrapper is not None:
            return float(objective_wrapper(theta, margin))
        return -margin + SPACING_PENALTY * problem.keepout_penalty(theta, KEEPOUT_BUFFER)

    results: list[StartResult] = []
    iterator = draw_starts(n, starts, rng, problem.evenly_spaced())
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc="nelder-mead", unit="start", leave=False)
    def descend(fun, x0):
        """Nelder–Mead from ``x0`` with fresh simplices while it improves: (x, f, iterations, last result)."""
        x, best_fun, nit, dim = np.asarray(x0, dtype=float), math.inf, 0, len(x0)
        for _ in range(1 + restarts):
            simplex = np.vstack([x, x + initial_step * np.eye(dim)])
            res = scipy.optimize.minimize(
                fun,
                x,
                method="Nelder-Mead",
                options={
                    "initial_simplex": simplex,
                    "xatol": xatol,
                    "fatol": fatol,
                    "maxfev": budget,
                    "adaptive": dim >= 4,
                },
            )
            nit += int(res.nit)
            improved = res.fun < best_fun - fatol
            if res.fun < best_fun:
                x, best_fun = res.x, float(res.fun)
            if not improved:
                break
        return x, best_fun, nit, res

    for theta0 in iterator:
        before = n_evaluations()
        x, best_fun, nit, res = descend(objective, theta0)
        pinned = _pin_active_keepout(problem, x)
        if pinned is not None and len(pinned[0]) == n:
            th = np.empty(n)
            th[pinned[0]] = pinned[1]
            fun_p = objective(th)
            if fun_p <= best_fun:
                x, best_fun = th, fun_p
        elif pinned is not None:
            # Modules on a keep-out boundary are pinned there exactly; the others are searched again.
            idx, values = pinned
            free = np.setdiff1d(np.arange(n), idx)

            def reduced(z, idx=idx, values=values, free=free):
                th = np.empty(n)
                th[idx], th[free] = values, z
                return objective(th)

            z, fun_z, nit_z, res_z = descend(reduced, x[free])
            nit += nit_z
            if fun_z <= best_fun:
                x = np.empty(n)
                x[idx], x[free] = values, z
                best_fun, res = fun_z, res_z
        res.x, res.nit = x, nit
        # scipy's status 1: the evaluation budget (maxfev) of the last search ran out before xatol/fatol were met.
        stopped = int(res.status) == 1
        results.append(
            StartResult(
                theta0=theta0,
                theta=canonical_theta(res.x),
                margin=float(problem.cost(res.x, backend)[0]),
                evaluations=n_evaluations() - before,
                iterations=int(res.nit),
                success=bool(res.success) and not stopped,
                message=str(res.message),
                budget_stopped=stopped,
            )
        )
    feasible = [r for r in results if problem.buildable(r.theta)] or results
    best = max(feasible, key=lambda r: r.margin)
    wall = time.perf_counter() - t0
    evaluation = problem.evaluate(best.theta, backend=check_backend or backend)
    status = budget_status(results, best, f"max_evaluations={budget}") or (
        "ok" if any(r.success for r in results) else "not converged")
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
