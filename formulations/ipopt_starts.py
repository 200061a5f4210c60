"""The multi-start search shared by the IPOPT formulations: free solve, smooth-cell solve, moves across kinks.

Per start (:class:`MultiStartSearch`): a free IPOPT solve; unless it lands on a smooth
KKT point, the same NLP boxed in the result's smooth cell (each module's angle between
two breakpoints of its mount, :func:`.smooth_cells.breakpoints`) and moves into
neighbouring cells while they improve the margin.  Infeasible starts of the ``ipopt-kkt``
formulations are first repaired to a nearby hover-feasible layout.  The keep-out is
enforced by the NLP's own constraint rows, not by boxing angles (with the normal mount
one module's allowed angles are the whole circle on a convex outline, and one arc less
the angles near a notch on a concave one); random starts are drawn where the layout is
buildable and screened by margin (:func:`.starts.screened_starts`).  A builder may skip the free phase
(``free_max_iter = 0``) or cap it; a start whose boxed solve lands where an earlier
start's did reuses that start's kink moves (the same deterministic computation), and a
kink move is skipped when the point stays first-order optimal across the kink (the
one-sided Lagrangian derivative, with the multipliers of the solve, points out of the
neighbouring cell; builders with a Lagrangian gradient); with
``agree`` the search stops once that many converged starts reached the best margin.
:func:`solve_starts` runs every start and returns the best converged, buildable layout
as a :class:`~casadi_codesign.cost.Design`.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

from casadi_codesign.angles import check_radians
from casadi_codesign.cost.derivatives import SensitivityEngine
from casadi_codesign.cost.design import Design, StartResult
from casadi_codesign.cost.problem import Problem, canonical_theta
from casadi_codesign.errors import CodesignError, ParameterError, SolverError
from casadi_codesign.search_status import Status, budget_message, join_messages

from .ipopt_nlp import BUDGET_STATUSES, BUILDERS, SUCCESS_STATUSES, check_options, nlp_options, spacing_constraints
from .nlp_builder import NlpBuilder, StartRejected
from .smooth_cells import Cells
from .starts import buildable_candidates, draw_starts, screened_starts, spread_layouts

__all__ = ["KinkMoves", "LocalResult", "MultiStartSearch", "Solve", "solve_starts"]


#: Candidate layouts screened per random start (:func:`.starts.screened_starts`).
SCREEN = 24

#: Relative margin difference within which two starts "agree" (the ``agree`` stopping rule).
AGREE_RTOL = 1e-9

#: A module angle within this distance (rad) of a cell bound is "at the kink".
_AT_BOUND = 1e-7
#: Least one-sided Lagrangian derivative (objective units per rad) that certifies a kink
#: move cannot improve to first order (:meth:`MultiStartSearch._stays_kkt`).
_KKT_MARGIN = 1e-7
#: Relative improvement that accepts a move into a neighbouring cell.
_MOVE_GAIN = 1e-10


@dataclass(frozen=True)
class Solve:
    """One IPOPT solve: its return status, iterations and solution ``w`` (None when it failed)."""

    status: str
    iterations: int
    w: np.ndarray | None


@dataclass(frozen=True)
class LocalResult:
    """One start's local search (or one free phase of it): the best solve, all iterations, kink moves tried."""

    status: str
    iterations: int
    w: np.ndarray | None
    moves: int = 0


@dataclass(frozen=True)
class KinkMoves:
    """The improving solves found by moving across kinks, the moves tried and the iterations spent."""

    found: tuple[Solve, ...]
    moves: int
    iterations: int


class MultiStartSearch:
    """The IPOPT solvers of formulation ``kind`` on ``problem`` and the local search of one start.

    The builder is used only through the hooks of :class:`.nlp_builder.NlpBuilder`.
    """

    def __init__(
        self, kind: str, problem: Problem, max_iter: int | None, ipopt_options: dict | None, builder_factory=None
    ):
        self.kind = kind
        self.problem = problem
        self.max_iter = max_iter
        self.n = problem.n_modules
        if builder_factory is None:
            self.builder: NlpBuilder = BUILDERS[kind](problem, SensitivityEngine(problem))
        else:
            # A builder with its own engine and solver (formulations.ipopt_symbolic).
            self.builder = builder_factory(problem)
        self.engine = self.builder.engine
        bounds = self.builder.bounds()
        self.lbg, self.ubg, self.lbw, self.ubw = bounds.lbg, bounds.ubg, bounds.lbw, bounds.ubw
        base = kind.replace("-", "_")
        defaults = self.builder.ipopt_defaults
        try:
            opts = nlp_options(max_iter, ipopt_options, defaults)
            self.solver = self.builder.make_solver(base, opts)
            self.free_solvers = [self.solver]
            free_cap = self.builder.free_max_iter
            if free_cap == 0:
                self.free_solvers = [None]  # no free phase: the boxed phase from the start (descend)
            elif free_cap is not None and free_cap < opts["ipopt"]["max_iter"]:
                # A free phase that has not converged within the cap is usually cycling at a kink
                # (L-BFGS on a nonsmooth max); the boxed phase that follows finishes it.
                capped = nlp_options(free_cap, ipopt_options, defaults)
                capped["ipopt"]["max_iter"] = free_cap
                self.free_solvers = [self.builder.make_solver(base + "_free", capped)]
            if self.builder.free_phases:
                self.free_solvers = []
                for k, (second_order, iters, phase_opts) in enumerate(self.builder.free_phases):
                    opts_k = nlp_options(min(max_iter or 10**9, iters), ipopt_options, {**defaults, **phase_opts})
                    self.free_solvers.append(self.builder.make_solver(f"{base}_free{k}", opts_k, second_order))
        except RuntimeError as exc:
            raise ParameterError(f"cannot build the IPOPT solver ({exc}); check ipopt_options") from exc
        self.cells = Cells(problem)
        self.unboxed = np.column_stack([np.full(self.n, -np.inf), np.full(self.n, np.inf)])
        self.repair = None
        self.repaired_starts: list[bool] = []
        #: Per start: whether its kink moves were reused from an earlier start (:meth:`descend`).
        self.polish_reused: list[bool] = []
        self._polished: dict[tuple, tuple[Solve, ...]] = {}
        self._margins: dict[bytes, float] = {}
        self._multipliers = None  # (w bytes, lam_g) of the last solve
        #: Kink moves skipped because the point stays first-order optimal across the kink.
        self.moves_certified = 0
        self._buildable: dict[bytes, bool] = {}

    def run(self, theta_start, cell_bounds, w_init=None, use=None) -> Solve:
        """One IPOPT solve from ``theta_start`` inside ``cell_bounds`` (:class:`.nlp_builder.StartRejected`
        when ``w_init`` is None and the builder has no start there)."""
        use = self.solver if use is None else use
        if w_init is None:
            w0 = self.builder.initial(np.asarray(theta_start, dtype=float))
        else:
            w0 = w_init.copy()
            w0[: self.n] = theta_start
        lo, hi = self.lbw.copy(), self.ubw.copy()
        lo[: self.n], hi[: self.n] = cell_bounds[:, 0], cell_bounds[:, 1]
        try:
            sol = use(x0=w0, lbx=lo, ubx=hi, lbg=self.lbg, ubg=self.ubg)
        except RuntimeError as exc:  # an evaluation error IPOPT could not recover from
            return Solve(f"error: {str(exc).splitlines()[0][:200]}", 0, None)
        stats = use.stats()
        status, iters = str(stats.get("return_status", "unknown")), int(stats.get("iter_count", 0))
        w_opt = sol["x"].full().ravel()
        if np.all(np.isfinite(w_opt)):
            self._multipliers = (w_opt.tobytes(), sol["lam_g"].full().ravel())
        return Solve(status, iters, w_opt if np.all(np.isfinite(w_opt)) else None)

    def _stays_kkt(self, w_opt, i: int, side: int, trial_theta) -> bool:
        """Whether ``w_opt`` with module ``i`` moved across its kink is still a KKT point there.

        In the neighbouring cell module ``i`` sits on the new cell's bound (lower for
        ``side=+1``); the other angles' derivatives do not change across module ``i``'s
        kink, so with the multipliers of the solve that found ``w_opt`` the point stays
        first-order optimal iff the Lagrangian's one-sided derivative in θ_i, taken in the
        neighbouring cell, does not point into it (``side · ∂L/∂θ_i > 0``, beyond
        :data:`_KKT_MARGIN`).  Builders without a Lagrangian gradient always re-solve.
        """
        if self._multipliers is None or self._multipliers[0] != w_opt.tobytes():
            return False
        w = w_opt.copy()
        w[: self.n] = trial_theta
        grad = self.builder.lagrangian_gradient(w, self._multipliers[1])
        return grad is not None and bool(side * grad[i] > _KKT_MARGIN)

    def margin_at(self, theta):
        key = np.asarray(theta, dtype=float).tobytes()
        if key not in self._margins:  # the same point is asked for by several checks of a start
            try:
                self._margins[key] = self.engine(theta).margin
            except CodesignError:
                self._margins[key] = float("nan")
            if len(self._margins) > 256:
                self._margins.pop(next(iter(self._margins)))
        return self._margins[key]

    def buildable(self, theta) -> bool:
        key = np.asarray(theta, dtype=float).tobytes()
        if key not in self._buildable:
            self._buildable[key] = self.problem.buildable(theta, wrap=True)
            if len(self._buildable) > 256:
                self._buildable.pop(next(iter(self._buildable)))
        return self._buildable[key]

    def acceptable(self, status: str, w_opt) -> bool:
        """Whether a solve converged to a buildable layout with a finite margin."""
        return (
            w_opt is not None
            and status in SUCCESS_STATUSES
            and self.buildable(self.builder.theta_of(w_opt))
            and np.isfinite(self.margin_at(self.builder.theta_of(w_opt)))
        )

    def off_kinks(self, theta):
        th = np.array(theta, dtype=float)
        near = np.array([min(abs(t - b) for b in self.cells.bounds(t)) for t in th]) < _AT_BOUND
        th[near] += 2 * _AT_BOUND
        return th

    def repaired(self, th0):
        """A nearby layout whose hover thrust keeps 2 % of the thrust range from every limit.

        IPOPT on ``max s - 1e-3 |θ - θ0|²`` s.t. every thrust slack ``>= s``, ``s <= δ``,
        spacing: the least-slack epigraph, capped at δ so it stops near the start.
        :class:`.nlp_builder.StartRejected` when the repair does not reach such a layout.
        """
        delta = 0.02 * (self.problem.u_max - self.problem.u_min)
        if self.repair is None:
            th = ca.MX.sym("theta", self.n)
            sl = ca.MX.sym("s")
            th_ref = ca.MX.sym("theta_ref", self.n)
            slack = self.builder.hover_slack(th)  # the builder keeps any callback alive
            g_r = ca.vertcat(slack - sl, spacing_constraints(self.problem, th))
            self.repair = ca.nlpsol(
                "hover_repair",
                "ipopt",
                {"x": ca.vertcat(th, sl), "p": th_ref, "f": -sl + 1e-3 * ca.sumsqr(th - th_ref), "g": g_r},
                nlp_options(self.max_iter, None),
            )
            self.repair.ng = g_r.shape[0]
        s0 = float(np.min(self.builder.hover_slack_values(th0)))
        sol = self.repair(
            x0=np.append(th0, s0),
            p=th0,
            lbx=np.append(np.full(self.n, -np.inf), -np.inf),
            ubx=np.append(np.full(self.n, np.inf), delta),
            lbg=np.zeros(self.repair.ng),
            ubg=np.full(self.repair.ng, np.inf),
        )
        status = str(self.repair.stats().get("return_status"))
        th1 = sol["x"].full().ravel()[: self.n]
        if not self.margin_at(th1) > 0 or not self.problem.buildable(th1, wrap=True):
            raise StartRejected(f"start infeasible (hover or keep-out) and its repair failed (IPOPT: {status})")
        return th1

    def local_search(self, th0) -> LocalResult:
        """Free IPOPT solve, then the same NLP boxed in the result's smooth cell, then moves across kinks.

        Raises :class:`.nlp_builder.StartRejected` when the start cannot be used.
        """
        th0 = np.asarray(th0, dtype=float)
        self.repaired_starts.append(False)
        self.polish_reused.append(False)
        if self.builder.needs_hover_feasible_start and (
            not self.margin_at(th0) > 0 or not self.problem.buildable(th0, wrap=True)
        ):
            th0 = self.repaired(th0)
            self.repaired_starts[-1] = True
        outcomes = [self.descend(th0, fs) for fs in self.free_solvers]
        good = [o for o in outcomes if self.acceptable(o.status, o.w)]
        best = max(good, key=lambda o: self.margin_at(self.builder.theta_of(o.w))) if good else outcomes[0]
        return LocalResult(best.status, sum(o.iterations for o in outcomes), best.w, sum(o.moves for o in outcomes))

    def _polish_key(self, theta, cb) -> tuple:
        rows = np.column_stack([theta, cb])
        rows = rows[np.argsort(rows[:, 0], kind="stable")]
        return tuple(np.round(rows, 7).ravel().tolist())

    def _kink_moves(self, w_cell, cb) -> KinkMoves:
        """Moves of modules on a cell bound into the neighbouring cell while the margin improves."""
        found, moves, total_iters = [], 0, 0
        best_m, w_opt, improved = self.margin_at(self.builder.theta_of(w_cell)), w_cell, True
        while improved and moves < 4 * self.n:
            improved = False
            theta = self.builder.theta_of(w_opt)
            for i in range(self.n):
                for side, edge in ((-1, cb[i, 0]), (1, cb[i, 1])):
                    if abs(theta[i] - edge) > _AT_BOUND:
                        continue
                    trial_theta = theta.copy()
                    trial_theta[i] = edge + side * 2 * _AT_BOUND
                    trial_cb = cb.copy()
                    trial_cb[i] = self.cells.bounds(trial_theta[i])
                    if self._stays_kkt(w_opt, i, side, trial_theta):
                        self.moves_certified += 1
                        continue  # first-order optimal in the neighbouring cell too: no move
                    lam_here = self._multipliers
                    trial = self.run(trial_theta, trial_cb, w_opt)
                    lam_try, self._multipliers = self._multipliers, lam_here  # next trials start from w_opt
                    total_iters += trial.iterations
                    moves += 1
                    if not self.acceptable(trial.status, trial.w):
                        continue
                    m_try = self.margin_at(self.builder.theta_of(trial.w))
                    if m_try > best_m + _MOVE_GAIN * abs(best_m):
                        w_opt, cb, best_m, improved = trial.w, trial_cb, m_try, True
                        self._multipliers = lam_try
                        found.append(trial)
                        break
                if improved:
                    break
        return KinkMoves(tuple(found), moves, total_iters)

    def descend(self, th0, free_solver) -> LocalResult:
        """One free phase, then the boxed phase and kink moves (module docstring).

        ``free_solver=None``: no free phase, the boxed phase starts at ``th0`` (the kink
        moves still cross cells where that improves the margin).
        """
        if free_solver is None:
            free = Solve("start (no free phase)", 0, self.builder.initial(np.asarray(th0, dtype=float)))
        else:
            free = self.run(th0, self.unboxed, use=free_solver)
        if free.w is None:
            return LocalResult(free.status, free.iterations, None)
        theta = self.builder.theta_of(free.w)
        kink_gap = min(abs(t - b) for t in theta for b in self.cells.bounds(t))
        if self.acceptable(free.status, free.w) and kink_gap > 1e-6:
            return LocalResult(free.status, free.iterations, free.w)  # a smooth KKT point: nothing to polish
        theta = self.off_kinks(theta)
        cb = np.array([self.cells.bounds(t) for t in theta])
        cell = self.run(theta, cb, free.w)
        total_iters = free.iterations + cell.iterations
        # Without a free phase the boxed solve's outcome is the start's (its status when it fails).
        candidates = [free] if free_solver is not None else [cell]
        moves = 0
        if self.acceptable(cell.status, cell.w):
            candidates.append(cell)
            # The kink moves are a deterministic function of the boxed optimum and its cells:
            # a start whose boxed phase lands where an earlier one did (every angle
            # within 1e-7 rad, up to the order of the modules) reuses that start's moves.
            key = self._polish_key(self.builder.theta_of(cell.w), cb)
            known = self._polished.get(key)
            if known is not None:
                self.polish_reused[-1] = True
                candidates.extend(known)
            else:
                kinks = self._kink_moves(cell.w, cb)
                moves = kinks.moves
                total_iters += kinks.iterations
                self._polished[key] = kinks.found
                candidates.extend(kinks.found)
        good = [c for c in candidates if self.acceptable(c.status, c.w)]
        best = max(good, key=lambda c: self.margin_at(self.builder.theta_of(c.w))) if good else candidates[0]
        return LocalResult(best.status, total_iters, best.w, moves)

    def search(
        self, starts: int, seed: int, theta0, progress: bool, screen: int = SCREEN, agree: int | None = None
    ) -> tuple[list[StartResult], list]:
        """Every start's local search: its :class:`StartResult` and IPOPT details (None when it failed).

        With ``agree``, the starts stop once that many converged starts reached the best
        margin so far (:data:`AGREE_RTOL`); :attr:`stopped_after` is then the number run.
        """
        self.stopped_after = None
        if theta0 is not None:
            # a user-given start: refuse values that look like degrees (any |θ| > 2π)
            check_radians(theta0, "theta0", hint="convert degrees with numpy.radians")
        first = self.problem.evenly_spaced() if theta0 is None else self.problem.model.check_theta(theta0)
        rng = np.random.default_rng(seed)
        draws = draw_starts(self.n, starts, rng, first)
        candidates = (
            buildable_candidates(self.problem, (starts - 1) * screen, rng) if starts > 1 else np.zeros((0, self.n))
        )
        # The builder scores candidates (its own, faster margin or the scipy path's); from a child
        # generator, spread layouts where too few candidates are buildable (the draws above stay
        # those of every other problem).
        start_points = screened_starts(
            self.problem,
            starts,
            first,
            candidates,
            self.builder.screen_scores,
            fill=lambda: draws[1:],
            spread=lambda missing: spread_layouts(self.problem, screen * missing, rng.spawn(1)[0]),
        )
        if theta0 is not None:
            start_points[0] = np.asarray(first, dtype=float)  # keep the user's start as given
        iterator = start_points
        if progress:
            from ..progress import progress as progress_of

            iterator = progress_of(start_points, self.kind, "start")
        results: list[StartResult] = []
        extras_per_start = []
        for th0 in iterator:
            before = self.engine.n_evaluations
            try:
                local = self.local_search(th0)
            except StartRejected as exc:  # the builder's or the repair's reason is the start's status
                local = LocalResult(str(exc), 0, None)
            except CodesignError as exc:
                local = LocalResult(f"start rejected: {exc}", 0, None)
            status, iters, w_opt, moves = local.status, local.iterations, local.w, local.moves
            if w_opt is None:
                results.append(
                    StartResult(
                        np.asarray(th0),
                        np.asarray(th0),
                        float("nan"),
                        self.engine.n_evaluations - before,
                        iters,
                        False,
                        status,
                    )
                )
                extras_per_start.append(None)
                continue
            theta = self.builder.theta_of(w_opt)
            margin = self.margin_at(theta)
            info = {
                "t": self.builder.t_of(w_opt),
                "return_status": status,
                "iterations": iters,
                "cell_moves": moves,
                "start_repaired": self.repaired_starts[-1],
                "kink_moves_reused": self.polish_reused[-1],
            }
            dual = self.builder.dual_bound(w_opt) if np.isfinite(margin) else None
            if dual is not None:
                info["kkt_dual_bound"], info["kkt_duality_gap"] = dual.bound, dual.gap
            if self.builder.keep_solution:
                info["w"] = w_opt
            results.append(
                StartResult(
                    np.asarray(th0),
                    canonical_theta(theta),
                    float(margin),
                    self.engine.n_evaluations - before,
                    iters,
                    status in SUCCESS_STATUSES,
                    status,
                    budget_stopped=status in BUDGET_STATUSES,
                )
            )
            extras_per_start.append(info)
            if agree is not None and len(results) < len(start_points) and self._agreed(results, agree):
                self.stopped_after = len(results)
                break
        return results, extras_per_start

    @staticmethod
    def _agreed(results: list[StartResult], agree: int) -> bool:
        """Whether ``agree`` converged, buildable starts reached the best margin so far (1e-9 relative)."""
        good = [r.margin for r in results if r.success and np.isfinite(r.margin)]
        if len(good) < agree:
            return False
        best = max(good)
        return sum(abs(m - best) <= AGREE_RTOL * abs(best) for m in good) >= agree


def solve_starts(
    kind: str,
    problem: Problem,
    starts: int = 8,
    seed: int = 0,
    backend: str = "python",
    theta0=None,
    max_iter: int | None = None,
    ipopt_options: dict | None = None,
    progress: bool = False,
    check_backend: str | None = "qp",
    builder_factory=None,
    screen: int = SCREEN,
    agree: int | None = None,
) -> Design:
    """Multi-start IPOPT of formulation ``kind``; the options are those of the ``solve_*`` functions.

    ``builder_factory(problem)``, when given, returns the NLP builder (an
    :class:`.nlp_builder.NlpBuilder`) instead of the registered one.
    """
    check_options(starts, max_iter, ipopt_options)
    if isinstance(screen, bool) or not isinstance(screen, int) or screen < 1:
        raise ParameterError(f"screen must be a positive integer (candidates per start), got {screen!r}")
    t_start = time.perf_counter()
    search = MultiStartSearch(kind, problem, max_iter, ipopt_options, builder_factory)
    engine = search.engine
    if agree is not None and (isinstance(agree, bool) or not isinstance(agree, int) or agree < 1):
        raise ParameterError(
            f"agree must be a positive integer (starts that reach the best margin) or None, got {agree!r}"
        )
    results, extras_per_start = search.search(starts, seed, theta0, progress, screen, agree)

    def feasible(r):
        return np.isfinite(r.margin) and problem.buildable(r.theta, wrap=True)

    converged = [i for i, r in enumerate(results) if r.success and feasible(r)]
    status, notes = Status.OK, []
    if converged:
        pool = converged
    else:
        pool = [i for i, r in enumerate(results) if feasible(r)]
        statuses = sorted({r.message for r in results})
        status, notes = Status.FAILED, [f"not converged (IPOPT: {', '.join(statuses)})"]
        if not pool:
            # No buildable point: return the best finite one; Design reports it as infeasible.
            pool = [i for i, r in enumerate(results) if np.isfinite(r.margin)]
            if not pool:
                raise SolverError(
                    f"{kind}: no start reached a layout that can hover; IPOPT statuses: {'; '.join(statuses)}. "
                    f"Try more starts (--starts), a larger max_iter, or check the problem with `evaluate`"
                )
        else:
            warnings.warn(
                f"{kind}: IPOPT did not converge from any start ({', '.join(statuses)}); "
                f"returning the best feasible point",
                RuntimeWarning,
                stacklevel=4,
            )
    best_i = max(pool, key=lambda i: results[i].margin)
    best = results[best_i]
    if status is Status.OK and best.message != "Solve_Succeeded":
        notes.append(best.message)
    if search.stopped_after is not None and status is Status.OK:
        notes.append(f"stopped after {search.stopped_after} of {starts} starts: {agree} reached the best margin")
    ipopt_max_iter = nlp_options(max_iter, ipopt_options, search.builder.ipopt_defaults)["ipopt"]["max_iter"]
    budget = budget_message(results, best, f"max_iter={ipopt_max_iter}")
    if budget:
        # Budget-stopped whether or not the other starts converged; a non-convergence stays in the message.
        status, notes = Status.BUDGET_STOPPED, [budget, *notes]
    wall = time.perf_counter() - t_start
    evaluation = problem.evaluate(best.theta, backend=check_backend or backend, wrap=True)
    extras = {"ipopt": extras_per_start[best_i], "ipopt_statuses": [r.message for r in results]}
    extras["starts_run"] = len(results)
    extras["kink_moves_certified"] = search.moves_certified
    if search.stopped_after is not None:
        extras["stopping"] = (
            f"stopped after {search.stopped_after} of {starts} starts: {agree} converged starts reached the "
            f"best margin (agree={agree}; agree=None runs every start)"
        )
    if extras_per_start[best_i] and "kkt_dual_bound" in extras_per_start[best_i]:
        extras["kkt_dual_bound"] = extras_per_start[best_i]["kkt_dual_bound"]
    return Design(
        problem=problem,
        theta=best.theta,
        evaluation=evaluation,
        formulation=kind,
        backend=backend,
        evaluations=engine.n_evaluations,
        wall_time=wall,
        seed=seed,
        starts=results,
        status=status,
        message=join_messages(*notes),
        extras=extras,
    )
