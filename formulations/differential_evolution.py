r"""Global baseline: differential evolution over the batched generated cost, polished by the default formulation.

The multi-start formulations are local searches from screened starts: on a payload whose
margin has many basins they can all miss the best one.  This formulation searches the
whole box :math:`\theta \in [0, 2\pi)^N` with ``scipy.optimize.differential_evolution``
(``vectorized=True``: one call scores the whole population) on

.. math:: f(\theta) = -\text{margin}(\theta) + P \cdot \text{keepout\_penalty}(\theta)

with the margins of a population from one :meth:`.Problem.cost_batch` call (on ``"c"``:
the generated C library's batch entry point) and keep-out and spacing as the problem's own
exact L1 penalty in metres (:meth:`.Problem.keepout_penalty`, weight :data:`PENALTY`, the
weight Nelder–Mead uses: above the margin's sensitivity to module positions, so the
penalized optimum is the constrained one).  A layout that cannot hover scores
:data:`HOVER_OBJECTIVE`.  The first member of the initial population is the evenly spaced
layout (or ``theta0``); the rest are a Latin hypercube drawn from ``seed``.

Polish: scipy's own polish (L-BFGS-B on the penalized, nonsmooth objective) is off.
Instead the ``starts`` best distinct members of the final population (more than
:data:`DISTINCT` rad apart in some angle, after sorting) are each the start of one
``ipopt-closed-form`` search (the default formulation, :mod:`.ipopt_symbolic`: exact
derivatives, keep-out and spacing as constraints).  The returned layout is the best
buildable of the polished layouts and the evolution's own best, so it is never worse than
what the evolution found (a polished one wins ties within :data:`SAME`).

Evaluations count the population's rows plus the polishing searches' evaluations;
``Design.extras["differential_evolution"]`` records the generations, the evolution's best
margin and message, and each polished start.
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.optimize

from casadi_codesign.cost.backends import prepare_backend
from casadi_codesign.cost.design import Design, StartResult
from casadi_codesign.cost.problem import Problem, canonical_theta
from casadi_codesign.errors import ParameterError, SolverError
from casadi_codesign.search_status import Status, join_messages
from casadi_codesign.threads import single_threaded_blas

from .ipopt_symbolic import SPEC as LOCAL
from .spec import INT, REAL, Budget, FormulationSpec, Option

__all__ = ["DISTINCT", "HOVER_OBJECTIVE", "PENALTY", "SPEC", "solve"]

#: Weight of the keep-out and spacing penalty (margin units per metre of violation).
PENALTY = 100.0
#: Objective of a layout that cannot hover (or whose cost has no value).
HOVER_OBJECTIVE = 1e6
#: Polished starts differ by more than this (rad) in at least one sorted angle.
DISTINCT = 1e-2
#: Relative margin difference below which a polished layout counts as good as the evolution's best.
SAME = 1e-12
#: Backend of the polishing searches for each backend of the evolution.
_POLISH_BACKEND = {"casadi": "casadi"}


def _objective(problem: Problem, backend: str, counter: list):
    """``f(X)`` for scipy's vectorized call: ``X`` of shape (N, S), one penalized objective per column."""

    def f(x: np.ndarray) -> np.ndarray:
        thetas = np.atleast_2d(np.asarray(x, dtype=float).T)
        counter[0] += thetas.shape[0]
        batch = problem.cost_batch(thetas, backend=backend, wrap=True)
        margins = np.where(np.isfinite(batch.margins), batch.margins, -HOVER_OBJECTIVE)
        penalty = np.array([problem.keepout_penalty(th) for th in thetas])
        return -margins + PENALTY * penalty

    return f


def _distinct_best(population: np.ndarray, energies: np.ndarray, count: int) -> list[np.ndarray]:
    """Up to ``count`` members of lowest objective, pairwise more than :data:`DISTINCT` apart (sorted angles)."""
    chosen: list[np.ndarray] = []
    for i in np.argsort(energies):
        th = canonical_theta(population[i])
        if all(np.max(np.abs(th - c)) > DISTINCT for c in chosen):
            chosen.append(th)
            if len(chosen) == count:
                break
    return chosen


def _check(popsize, maxiter, tol, mutation, recombination) -> None:
    for name, value in (("popsize", popsize), ("maxiter", maxiter)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ParameterError(f"{name} must be a positive integer, got {value!r}")
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol >= 0):
        raise ParameterError(f"tol must be a finite number >= 0, got {tol!r}")
    if not (isinstance(recombination, (int, float)) and 0 <= recombination <= 1):
        raise ParameterError(f"recombination must be a number in [0, 1], got {recombination!r}")
    bounds = mutation if isinstance(mutation, tuple) else (mutation, mutation)
    if len(bounds) != 2 or not all(isinstance(m, (int, float)) and 0 <= m <= 2 for m in bounds):
        raise ParameterError(f"mutation must be a number or a (low, high) pair in [0, 2], got {mutation!r}")


def solve(
    problem: Problem,
    starts: int = 8,
    seed: int = 0,
    backend: str = "c",
    theta0=None,
    progress: bool = False,
    check_backend: str | None = "qp",
    popsize: int = 15,
    maxiter: int = 200,
    tol: float = 0.01,
    mutation: float | tuple = (0.5, 1.0),
    recombination: float = 0.7,
    polish: bool = True,
) -> Design:
    """Differential evolution on the penalized margin, then ``starts`` polishing searches (module docstring).

    Parameters
    ----------
    starts : int
        Distinct best members of the final population polished by ``ipopt-closed-form``.
    seed : int
        Seed of the evolution (``numpy.random.default_rng``) and of the polishing searches.
    backend : str
        Cost backend of :meth:`.Problem.cost_batch` (``"c"``: generated C; ``"casadi"`` also
        polishes on interpreted CasADi).
    popsize, maxiter, tol, mutation, recombination :
        As ``scipy.optimize.differential_evolution`` (population ``popsize * N``;
        ``maxiter`` generations is the budget).
    polish : bool
        Polish the best members (``False``: the evolution's best, as found).
    """
    _check(popsize, maxiter, tol, mutation, recombination)
    n = problem.n_modules
    first = canonical_theta(problem.evenly_spaced() if theta0 is None else problem.model.check_theta(theta0))
    compile_time = prepare_backend(problem, backend)
    counter = [0]
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    with single_threaded_blas():
        res = scipy.optimize.differential_evolution(
            _objective(problem, backend, counter),
            [(0.0, 2 * np.pi)] * n,
            maxiter=maxiter,
            popsize=popsize,
            tol=tol,
            mutation=mutation,
            recombination=recombination,
            rng=rng,
            polish=False,
            init="latinhypercube",
            x0=np.minimum(first, np.nextafter(2 * np.pi, 0)),
            updating="deferred",
            vectorized=True,
            disp=progress,
        )
    evolved = canonical_theta(res.x)
    evolved_margin = -float(res.fun) if problem.buildable(evolved, wrap=True) else -math.inf
    seeds = _distinct_best(res.population, res.population_energies, starts) if polish else []
    polished = [_polish(problem, th, seed, backend, check_backend) for th in seeds]
    evaluations = counter[0] + sum(d.evaluations for d in polished if d is not None)
    candidates = [d for d in polished if d is not None and d.evaluation.buildable and math.isfinite(d.margin)]
    best = max(candidates, key=lambda d: d.margin, default=None)
    # The polished layout when it is as good (to rounding): a converged KKT point of the default formulation.
    if best is not None and best.margin >= evolved_margin - SAME * abs(evolved_margin):
        theta, evaluation, status, message = best.theta, best.evaluation, best.status, best.message
        path = f"{_batch_path(backend)}, then {LOCAL.name} on {LOCAL.path(_polish_backend(backend))}"
    elif math.isfinite(evolved_margin) or np.isfinite(res.fun):
        theta = evolved
        evaluation = problem.evaluate(theta, backend=check_backend or backend, wrap=True)
        status = Status.OK if res.success else Status.BUDGET_STOPPED
        message = "" if res.success else f"evolution stopped at maxiter={maxiter} generations: {res.message}"
        if polish:
            message = join_messages(message, "no polished start improved on the evolution's best layout")
        path = _batch_path(backend)
    else:
        raise SolverError(
            "differential-evolution: no member of the population can hover; check the problem with `evaluate`"
        )
    design = Design(
        problem=problem,
        theta=theta,
        evaluation=evaluation,
        formulation=SPEC.name,
        backend=backend,
        evaluations=evaluations,
        wall_time=time.perf_counter() - t0,
        seed=seed,
        starts=[_start_result(th, d) for th, d in zip(seeds, polished)],
        status=status,
        message=message,
        compile_time=compile_time + sum(d.compile_time for d in polished if d is not None),
    )
    design.extras.update(
        {
            "path": path,
            "starts_run": len(polished),
            "differential_evolution": {
                "generations": int(res.nit),
                "population": int(res.population.shape[0]),
                "population_evaluations": counter[0],
                "converged": bool(res.success),
                "message": str(res.message),
                "evolved_margin": evolved_margin if math.isfinite(evolved_margin) else None,
                "evolved_theta": evolved.tolist(),
                "polished_with": LOCAL.name if polish else None,
            },
        }
    )
    return design


def _batch_path(backend: str) -> str:
    return f"cost_batch on {SPEC.paths.get(backend, backend)}"


def _polish_backend(backend: str) -> str:
    return _POLISH_BACKEND.get(backend, "c")


def _polish(problem: Problem, theta: np.ndarray, seed: int, backend: str, check_backend) -> Design | None:
    """One ``ipopt-closed-form`` search from ``theta``; ``None`` when it finds no layout that can hover."""
    try:
        return LOCAL.solve(
            problem,
            starts=1,
            seed=seed,
            theta0=theta,
            backend=_polish_backend(backend),
            progress=False,
            check_backend=check_backend,
        )
    except SolverError:
        return None


def _start_result(theta0: np.ndarray, design: Design | None) -> StartResult:
    if design is None:
        return StartResult(theta0, theta0, -math.inf, 0, 0, False, "polishing search found no layout that can hover")
    return StartResult(
        theta0,
        design.theta,
        design.margin,
        design.evaluations,
        sum(s.iterations for s in design.starts),
        design.ok,
        design.message or design.status.value,
        budget_stopped=design.budget_stopped,
    )


# --------------------------------------------------------------------------- declared record
SPEC = FormulationSpec(
    name="differential-evolution",
    solve=solve,
    summary="global baseline: scipy's differential evolution on cost_batch, polished by ipopt-closed-form",
    paths={"c": "generated C", "casadi": "interpreted CasADi", "python": "python (scipy)"},
    options=(
        Option("popsize", INT, 15, "population per module (population popsize x N)"),
        Option("maxiter", INT, 200, "generations of the evolution (its budget)"),
        Option("tol", REAL, 0.01, "relative spread of the population's objectives at which it stops"),
        Option("mutation", (float, int, tuple), (0.5, 1.0), "differential weight, or a (low, high) dithering pair"),
        Option("recombination", REAL, 0.7, "crossover probability"),
        Option("polish", (bool,), True, "polish the best distinct members with ipopt-closed-form"),
    ),
    budget=Budget("maxiter", "generations", "200"),
    bench_backends=("c",),
    plot_style=("#c27c0e", "v"),
)
