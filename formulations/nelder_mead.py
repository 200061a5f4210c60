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
cost is invariant; so it is under the payload's rotations and reflections that map
the outline onto itself and leave the cost unchanged
(:class:`.starts.LayoutSymmetry`, checked numerically on the backend's cost).  Every
returned layout is canonical (sorted, wrapped to :math:`[0, 2\pi)`).

Starts: start 0 is the evenly spaced layout (or ``theta0``).  The others are screened
(``screen`` > 1, the default): ``(starts - 1) * screen`` seeded uniform draws carried
onto buildable angles (:func:`.starts.buildable_candidates`), those with zero
keep-out penalty scored by margin in one
:meth:`.Problem.cost_batch` call (2 threads on the generated backends), and the best
ones that are buildable and more than ``2 * merge_radius`` apart up to symmetry and
permutation become the starts (:func:`.starts.screened_starts`); too few: plain
uniform draws fill in.  With a custom
``margin_function`` or ``objective_wrapper`` (whose symmetry is not known) the starts
are plain uniform draws and only permutations count.  All draws use
``numpy.random.default_rng(seed)``, so a run is reproducible.

Known basins: a search whose best point comes within ``merge_radius`` (rad, every
angle, up to symmetry and permutation) of the optimum of an earlier start without
being better than it is stopped there (scipy's callback); such a start is reported
with ``success=False``, a message naming that start, its own layout and margin, and
in ``Design.extras["nelder_mead"]["merged_starts"]``; it is never the returned
design while a start that converged on its own is buildable.  ``merge_radius=0``
searches every start to the end.
"""

from __future__ import annotations

import math
import time
import weakref
from collections.abc import Callable

import numpy as np
import scipy.optimize

from casadi_codesign.cost.backends import DEFAULT_BACKEND, get_backend, prepare_backend
from casadi_codesign.cost.callbacks import CostCallback
from casadi_codesign.cost.design import Design, StartResult
from casadi_codesign.cost.problem import Problem, canonical_theta
from casadi_codesign.errors import InfeasibleHover, ParameterError
from casadi_codesign.search_status import Status, budget_message
from casadi_codesign.threads import single_threaded_blas

from .spec import INT, REAL, Budget, FormulationSpec, Option, ScalingRow
from .starts import LayoutSymmetry, PlanGeometry, batch_margins, buildable_candidates, draw_starts, screened_starts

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
#: Candidates screened per random start (:func:`.starts.screened_starts`).
SCREEN = 8
#: A search whose best point comes this close (rad, every angle, up to the payload's
#: symmetries and permutations) to an optimum found by an earlier start, without being
#: better, is stopped and reported as not converged on its own.
MERGE_RADIUS = 2e-2


_KEEPOUT: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _keepout_function(problem: Problem):
    """``(PlanGeometry, penalty function)`` of ``problem`` with :data:`KEEPOUT_BUFFER`, built once per problem."""
    hit = _KEEPOUT.get(problem)
    if hit is None:
        geometry = PlanGeometry(problem)
        hit = _KEEPOUT[problem] = (geometry, geometry.penalty_function(KEEPOUT_BUFFER))
    return hit


def _pin_active_keepout(geometry: PlanGeometry, theta: np.ndarray):
    """Modules whose payload keep-out is active at ``theta``, and their exact boundary angles.

    A module's payload clearance depends on its own angle only, so an active keep-out
    pins that angle to a window end: found by bracketing a sign change of
    ``clearance - KEEPOUT_BUFFER`` (:meth:`.PlanGeometry.module_clearance`, the
    clearance the search's penalty uses) within 1e-4 rad and ``scipy.optimize.brentq``.
    ``None`` when no module is on a boundary.
    """

    def g(phi):
        return float(geometry.module_clearance(phi)[0]) - KEEPOUT_BUFFER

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
    theta0=None,
    margin_function=None,
    screen: int = SCREEN,
    merge_radius: float = MERGE_RADIUS,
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
        and the design's status is then ``budget-stopped`` (the message says how many).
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
    theta0 : array (N,), optional
        First start (default: evenly spaced).
    margin_function : callable, optional
        ``f(theta) -> margin`` searched instead of the problem's margin (e.g. the least
        margin over payload scenarios); the keep-out penalty is unchanged.  ``-inf``
        counts as a layout that cannot hover.
    screen : int
        Buildable candidates scored per random start (module docstring; 1: plain
        uniform starts).
    merge_radius : float
        Distance (rad) to an earlier start's optimum at which a search stops (module
        docstring; 0: never).

    The design's ``extras["nelder_mead"]`` lists the symmetries used, the merged starts
    (``{start: start it joined}``), ``merge_radius_rad``, ``screen`` and the number of
    screened candidates (evaluated by ``cost_batch``, not counted in ``evaluations``,
    which counts the search's own objective evaluations).
    """
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 1:
        raise ParameterError(f"starts must be a positive integer, got {starts!r}")
    if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
        raise ParameterError(f"restarts must be a non-negative integer, got {restarts!r}")
    if isinstance(screen, bool) or not isinstance(screen, int) or screen < 1:
        raise ParameterError(f"screen must be a positive integer (candidates per start), got {screen!r}")
    if not (
        isinstance(merge_radius, (int, float))
        and not isinstance(merge_radius, bool)
        and math.isfinite(merge_radius)
        and merge_radius >= 0
    ):
        raise ParameterError(f"merge_radius must be a finite number >= 0 (rad; 0 disables), got {merge_radius!r}")
    n = problem.n_modules
    budget = max_evaluations or 400 * n
    rng = np.random.default_rng(seed)
    cb = CostCallback(problem, backend=backend)
    first = problem.evenly_spaced() if theta0 is None else problem.model.check_theta(theta0)
    # Build the backend's generated code and the keep-out penalty's SX function first (once
    # per problem), so that the search time is the search's own; both count as compile time.
    compile_time = prepare_backend(problem, backend)
    t_build = time.perf_counter()
    geometry, keepout = _keepout_function(problem)
    compile_time += time.perf_counter() - t_build
    with single_threaded_blas():
        design = _search(
            problem,
            cb,
            rng,
            starts=starts,
            seed=seed,
            n=n,
            budget=budget,
            backend=backend,
            initial_step=initial_step,
            xatol=xatol,
            fatol=fatol,
            restarts=restarts,
            progress=progress,
            check_backend=check_backend,
            objective_wrapper=objective_wrapper,
            first=first,
            margin_function=margin_function,
            screen=screen,
            merge_radius=merge_radius,
            geometry=geometry,
            keepout=keepout,
        )
    design.compile_time = compile_time
    return design


def _search(
    problem,
    cb,
    rng,
    *,
    starts,
    seed,
    n,
    budget,
    backend,
    initial_step,
    xatol,
    fatol,
    restarts,
    progress,
    check_backend,
    objective_wrapper,
    first,
    margin_function,
    screen,
    merge_radius,
    geometry,
    keepout,
) -> Design:
    # Generated-cost backends: the residual-checked margin in one direct call (no Callback).
    impl = get_backend(backend)
    fast = impl.compiled(problem) if hasattr(impl, "compiled") else None
    fast_calls = [0]
    t0 = time.perf_counter()

    def n_evaluations() -> int:
        return cb.n_evaluations + fast_calls[0]

    def objective(theta: np.ndarray) -> float:
        try:
            if margin_function is not None:
                fast_calls[0] += 1
                margin = float(margin_function(theta))
                if not math.isfinite(margin):
                    return _HOVER_PENALTY
            elif fast is not None:
                fast_calls[0] += 1
                margin = fast.margin(theta)
            else:
                margin = float(cb(theta)[0])
        except InfeasibleHover:
            return _HOVER_PENALTY
        if objective_wrapper is not None:
            return float(objective_wrapper(theta, margin))
        return -margin + SPACING_PENALTY * keepout(theta)

    # A custom objective (e.g. over payload scenarios) need not share the payload's symmetry.
    custom = margin_function is not None or objective_wrapper is not None
    symmetry = LayoutSymmetry() if custom else LayoutSymmetry.detect(problem, backend, geometry)
    screened = screen > 1 and not custom
    if screened:
        cands = buildable_candidates(problem, (starts - 1) * screen, rng)
        start_points = screened_starts(
            problem,
            starts,
            first,
            cands,
            batch_margins(problem, backend, threads=2 if backend in ("c", "casadi") else 1),
            fill=lambda: draw_starts(n, starts, rng, first)[1:],
            symmetry=symmetry,
            distinct=max(2 * merge_radius, 1e-2),
        )
    else:
        start_points = draw_starts(n, starts, rng, first)
    # Local optima found so far: their images (rows), objective and start index per row.
    found_images = np.empty((0, n))
    found_fun = np.empty(0)
    found_start = np.empty(0, dtype=int)
    results: list[StartResult] = []
    iterator = list(enumerate(start_points))
    if progress:
        from ..progress import progress as progress_of

        iterator = progress_of(iterator, "nelder-mead", "start")

    def merge_check(merged):
        """Callback stopping a search whose best point is within ``merge_radius`` of a known optimum."""
        if merge_radius <= 0:
            return None

        def callback(intermediate_result):
            if not found_fun.size:
                return
            near = (LayoutSymmetry.distance(intermediate_result.x, found_images) <= merge_radius) & (
                float(intermediate_result.fun) >= found_fun - fatol
            )
            if near.any():
                merged.append(int(found_start[np.argmax(near)]))
                raise StopIteration

        return callback

    def descend(fun, x0, callback=None):
        """Nelder–Mead from ``x0`` with fresh simplices while it improves: (x, f, iterations, last result)."""
        x, best_fun, nit, dim = np.asarray(x0, dtype=float), math.inf, 0, len(x0)
        for _ in range(1 + restarts):
            simplex = np.vstack([x, x + initial_step * np.eye(dim)])
            res = scipy.optimize.minimize(
                fun,
                x,
                method="Nelder-Mead",
                callback=callback,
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
            if not improved or int(res.status) == 99:
                break
        return x, best_fun, nit, res

    merged_into: dict[int, int] = {}
    for index, theta0 in iterator:
        before = n_evaluations()
        merged: list[int] = []
        check = merge_check(merged)
        res = None
        if check is not None and found_fun.size:
            try:  # a start already inside a known optimum's ball is not searched again
                check(scipy.optimize.OptimizeResult(x=theta0, fun=objective(theta0)))
            except StopIteration:
                x, nit = np.asarray(theta0, dtype=float), 0
        if not merged:
            x, best_fun, nit, res = descend(objective, theta0, check)
        if not merged:
            x, best_fun, res, nit = _pin_stage(problem, geometry, objective, descend, x, best_fun, res, nit)
            images = symmetry.orbit(x)
            found_images = np.vstack([found_images, images])
            found_fun = np.append(found_fun, np.full(len(images), best_fun))
            found_start = np.append(found_start, np.full(len(images), index))
        # scipy's status 1: the evaluation budget (maxfev) of the last search ran out before xatol/fatol were met.
        stopped = not merged and int(res.status) == 1
        if merged:
            merged_into[index] = merged[0]
            success, message = (
                False,
                (
                    f"stopped early: within {merge_radius:g} rad (up to symmetry and permutation) of the optimum of "
                    f"start {merged[0]} and no better; not converged on its own"
                ),
            )
        else:
            success, message = bool(res.success) and not stopped, str(res.message)
        results.append(
            StartResult(
                theta0=theta0,
                theta=canonical_theta(x),
                margin=float(
                    margin_function(x) if margin_function is not None else problem.cost(x, backend, wrap=True)[0]
                ),
                evaluations=n_evaluations() - before,
                iterations=nit,
                success=success,
                message=message,
                budget_stopped=stopped,
            )
        )
    own = [r for i, r in enumerate(results) if i not in merged_into]
    feasible = [r for r in own if problem.buildable(r.theta, wrap=True)] or own
    best = max(feasible, key=lambda r: r.margin)
    wall = time.perf_counter() - t0
    evaluation = problem.evaluate(best.theta, backend=check_backend or backend, wrap=True)
    stopped = budget_message(results, best, f"max_evaluations={budget}")
    if not math.isfinite(best.margin):
        status, message = Status.FAILED, "no start reached a layout that can hover"
    elif stopped:
        status, message = Status.BUDGET_STOPPED, stopped
    elif any(r.success for r in results):
        status, message = Status.OK, ""
    else:
        status, message = Status.FAILED, "not converged"
    design = Design(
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
        message=message,
    )
    design.extras["nelder_mead"] = {
        "symmetries": [{"sign": s, "offset_rad": o} for s, o in symmetry.transforms],
        "merged_starts": {str(k): v for k, v in merged_into.items()},
        "merge_radius_rad": merge_radius,
        "screen": screen if screened else 1,
        "screened_candidates": int(len(cands)) if screened else 0,
    }
    return design


def _pin_stage(problem, geometry, objective, descend, x, best_fun, res, nit):
    """Pin the modules on a keep-out window end and search the others again (module docstring)."""
    n = problem.n_modules
    pinned = _pin_active_keepout(geometry, x)
    if pinned is not None and len(pinned[0]) == n:
        th = np.empty(n)
        th[pinned[0]] = pinned[1]
        fun_p = objective(th)
        if fun_p <= best_fun:
            x, best_fun = th, fun_p
    elif pinned is not None:
        idx, values = pinned
        free = np.setdiff1d(np.arange(n), idx)

        def reduced(z):
            th = np.empty(n)
            th[idx], th[free] = values, z
            return objective(th)

        z, fun_z, nit_z, res_z = descend(reduced, x[free])
        nit += nit_z
        if fun_z <= best_fun:
            x = np.empty(n)
            x[idx], x[free] = values, z
            best_fun, res = fun_z, res_z
    return x, best_fun, res, nit


# --------------------------------------------------------------------------- declared record
SPEC = FormulationSpec(
    name="nelder-mead",
    solve=solve,
    summary="the paper's derivative-free multi-start Nelder–Mead with an exact keep-out penalty",
    paths={
        "python": "python (scipy)",
        "qp": "python (scipy + QPs)",
        "casadi": "interpreted CasADi",
        "c": "generated C",
    },
    options=(
        Option("max_evaluations", INT, None, "cost evaluations of each local search (default 400 x modules)"),
        Option("initial_step", REAL, 0.4, "edge of the initial simplex, rad"),
        Option("xatol", REAL, 1e-7, "simplex size (rad) at which a search stops"),
        Option("fatol", REAL, 1e-10, "objective spread at which a search stops"),
        Option("restarts", INT, 4, "fresh simplices from a search's best point while it improves"),
        Option("screen", INT, SCREEN, "buildable candidates scored per random start (1: plain uniform starts)"),
        Option("merge_radius", REAL, MERGE_RADIUS, "distance (rad) to an earlier optimum that stops a search"),
        Option("objective_wrapper", (Callable,), None, "f(theta, margin) -> objective instead of the penalized one"),
        Option("margin_function", (Callable,), None, "f(theta) -> margin searched instead of the problem's"),
    ),
    budget=Budget("max_evaluations", "cost evaluations", "400 x modules"),
    bench_backends=("c", "casadi", "python"),
    supports_robust=True,
    scaling=ScalingRow(backend="c"),
    plot_style=("#1f5f8b", "o"),
    default_backend=DEFAULT_BACKEND,
)
