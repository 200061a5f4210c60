"""The search behind each sizing row: the best buildable layout of one module count.

:func:`best_margin` runs one formulation (or the robust search with an uncertainty);
:func:`seeded_search` keeps the best buildable layout of three searches (the
formulation, Nelder–Mead from insertions into the previous row's layout, Nelder–Mead
from screened random buildable layouts), as described in :mod:`.sizing`.
"""

from __future__ import annotations

import math

import numpy as np

from ..cost.problem import Problem
from ..errors import InfeasibleHover, RiccatiError, SolverError
from ..payload.uncertainty import Uncertainty

__all__ = [
    "CHECK_BACKEND",
    "LOCAL_DEFAULT",
    "SCREENED",
    "SEEDS",
    "SEED_EVALUATIONS",
    "best_margin",
    "is_kept",
    "local_formulation",
    "local_search",
    "quiet",
    "screen_score",
    "seeded_search",
]

#: Formulation of the local searches from seeds and of the mass bisection, and of the fallback when an
#: IPOPT formulation finds no feasible start: derivative-free, with the options ``max_evaluations`` and
#: ``restarts`` these searches set.
LOCAL_DEFAULT = "nelder-mead"

#: Backend re-evaluating each search's layout: the scipy path's closed form (the table's margins); the
#: formulations' default, the QP backend, adds the paper's 8N QPs, which no row or bisection step reads.
CHECK_BACKEND = "python"

#: Random buildable layouts screened for the fresh starts of each row (on the formulation's own generated graph
#: when its record declares a ``screen``, else by ``cost_batch`` on the scipy path).
SCREENED = 48
#: Seeds kept from each screening (insertions into the previous row's layout, random layouts).
SEEDS = 2
#: Nelder-Mead evaluations per module of the search from each seed (one restart).
SEED_EVALUATIONS = 200


def best_margin(
    problem: Problem,
    formulation: str = "ipopt-closed-form",
    starts: int = 4,
    seed: int = 0,
    uncertainty: Uncertainty | None = None,
    gain: str = "fixed",
    theta0=None,
    robust_options: dict | None = None,
    options: dict | None = None,
) -> tuple[float, np.ndarray | None, int]:
    """Best (worst-case, with ``uncertainty``) unit-intensity margin of ``problem``: ``(margin, theta, evaluations)``.

    ``-inf`` with ``theta = None`` when no layout can hover.  ``options`` go to the
    formulation (nominal) and ``robust_options`` to :func:`formulations.robust.solve_robust`.
    """
    from .. import formulations
    from ..formulations.robust import solve_robust

    try:
        if uncertainty is None:
            opts = {"starts": starts, "seed": seed, "check_backend": CHECK_BACKEND, **(options or {})}
            if theta0 is not None:
                opts["theta0"] = theta0
            with quiet():
                try:
                    design = formulations.solve(problem, formulation, **opts)
                except SolverError:
                    if formulation == LOCAL_DEFAULT:
                        raise
                    # IPOPT found no feasible start (tight spacing): the derivative-free search instead.
                    design = formulations.solve(
                        problem, LOCAL_DEFAULT, starts=starts, seed=seed, check_backend=CHECK_BACKEND
                    )
            if not design.evaluation.buildable:  # a layout that breaks keep-out or spacing meets no level
                return -math.inf, None, design.evaluations
            return design.margin, design.theta, design.evaluations
        ropts = dict(robust_options or {})
        if theta0 is not None:
            ropts["nominal"] = formulations.solve(
                problem, LOCAL_DEFAULT, starts=starts, seed=seed, theta0=theta0, **(options or {})
            )
        rd = solve_robust(problem, uncertainty, gain, starts=starts, seed=seed, **ropts)
        if not rd.robust.evaluation.buildable:
            return -math.inf, None, rd.robust.evaluations
        return rd.robust_evaluation.worst_margin, rd.robust.theta, rd.robust.evaluations
    except (InfeasibleHover, RiccatiError, SolverError):
        # SolverError: no start reached a feasible layout (counted as not meeting the level).
        return -math.inf, None, 0


def local_formulation(formulation: str, options: dict) -> tuple[str, dict]:
    """The formulation and options of a local search from one layout (seeds, mass bisection).

    ``formulation`` itself, one start and its own defaults, when its record says its generated
    code is compiled once per shape (:attr:`.FormulationSpec.compiled_per_shape`: every mass of
    the bisection reuses the build); else :data:`LOCAL_DEFAULT` with ``options`` (its budget).
    """
    from .. import formulations

    if formulations.get(formulation).compiled_per_shape:
        return formulation, {}
    return LOCAL_DEFAULT, options


def local_search(problem: Problem, theta0, seed: int, options: dict | None = None, formulation: str = LOCAL_DEFAULT):
    """One local search from ``theta0`` (:func:`local_formulation`): the design, or ``None`` when no layout can hover."""
    from .. import formulations

    name, opts = local_formulation(formulation, options or {})
    try:
        return formulations.solve(
            problem, name, starts=1, seed=seed, theta0=theta0, **{"check_backend": CHECK_BACKEND, **opts}
        )
    except (InfeasibleHover, RiccatiError, SolverError):
        return None


def screen_score(problem: Problem, formulation: str):
    """Scores of screened layouts on ``formulation``'s own code (its record's ``screen``), or ``None``: scipy."""
    from .. import formulations

    screen = formulations.get(formulation).screen
    return None if screen is None else screen(problem)


def is_kept(design) -> bool:
    return design is not None and bool(design.evaluation.buildable) and math.isfinite(design.margin)


def seeded_search(
    problem: Problem,
    formulation: str,
    starts: int,
    seed: int,
    previous_theta=None,
    screened: int = SCREENED,
    seeds: int = SEEDS,
    options: dict | None = None,
) -> tuple[float, np.ndarray | None, int, dict]:
    """Best buildable layout of ``problem`` over the three searches of the module docstring.

    Returns ``(margin, theta, evaluations, search)`` with ``search`` the unit-intensity
    margin each search reached (``None``: nothing buildable) and ``"kept"``, the search
    the layout comes from.  ``-inf`` and ``None`` when no search found a buildable
    layout that can hover.
    """
    from .layouts import insertion_layouts, random_buildable_layouts, screen_layouts

    found: dict[str, tuple[float, np.ndarray]] = {}
    evaluations = 0
    m, theta, ev = best_margin(problem, formulation, starts, seed, options=options)
    evaluations += ev
    if theta is not None and math.isfinite(m) and problem.buildable(theta):
        found["formulation"] = (m, np.asarray(theta))
    info: dict = {}
    groups = {}
    if previous_theta is not None and len(previous_theta) == problem.n_modules - 1:
        groups["insertion"] = insertion_layouts(problem, previous_theta)
    if screened:
        layouts = random_buildable_layouts(problem, screened, seed)
        if len(layouts) < seeds:
            # Many modules: random draws rarely fit them all; the greedy placement along the outline does.
            fits, greedy = problem.greedy_fit()
            if fits >= problem.n_modules:
                layouts = np.vstack([layouts, np.sort(greedy[: problem.n_modules])])
        groups["screened"] = layouts
    score = screen_score(problem, formulation) if groups else None
    for name, layouts in groups.items():
        best_seeds, batch = screen_layouts(problem, layouts, seeds, score=score)
        info[f"{name}_layouts"] = int(len(layouts))
        if batch is not None:
            info[f"{name}_statuses"] = {
                k: sum(st.split(":")[0] == k for st in batch.statuses)
                for k in {st.split(":")[0] for st in batch.statuses}
            }
            if np.any(np.isfinite(batch.margins)):
                info[f"{name}_best_layout_margin"] = float(np.nanmax(batch.margins))
        local = {"max_evaluations": SEED_EVALUATIONS * problem.n_modules, "restarts": 1, **(options or {})}
        for th in best_seeds:
            with quiet():
                d = local_search(problem, th, seed, local, formulation)
            if d is None:
                continue
            evaluations += d.evaluations
            if is_kept(d) and (name not in found or d.margin > found[name][0]):
                found[name] = (float(d.margin), np.asarray(d.theta))
    for name in ("formulation", "insertion", "screened"):
        info[name] = found[name][0] if name in found else None
    if not found:
        info["kept"] = None
        return -math.inf, None, evaluations, info
    kept = max(found, key=lambda k: found[k][0])
    info["kept"] = kept
    return found[kept][0], found[kept][1], evaluations, info


class quiet:
    """Silence the "did not converge" RuntimeWarning of IPOPT formulations inside a bisection."""

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)
