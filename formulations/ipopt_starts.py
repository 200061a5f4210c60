"""The multi-start search shared by the IPOPT formulations: free solve, smooth-cell solve, moves across kinks.

Per start (:class:`MultiStartSearch`): a free IPOPT solve; unless it lands on a smooth
KKT point, the same NLP boxed in the result's smooth cell (each module's angle between
two outline vertices seen from ``O``) and moves into neighbouring cells while they
improve the margin.  Infeasible starts of ``ipopt-kkt`` are first repaired to a nearby
hover-feasible layout.  Every angle stays in the keep-out window of its start
(:class:`_Windows`), and random starts are screened by margin (:func:`_screened_starts`).
:func:`solve_starts` runs every start and returns the best converged, buildable layout
as a :class:`~casadi_codesign.cost.Design`.
"""

from __future__ import annotations

import time
import warnings

import casadi as ca
import numpy as np

from casadi_codesign.angles import check_radians
from casadi_codesign.cost.derivatives import SensitivityCallback, SensitivityEngine
from casadi_codesign.cost.design import Design, StartResult
from casadi_codesign.cost.problem import Problem, canonical_theta
from casadi_codesign.errors import CodesignError, ParameterError, SolverError
from casadi_codesign.search_status import budget_status

from .ipopt_nlp import BUDGET_STATUSES, BUILDERS, SUCCESS_STATUSES, check_options, nlp_options, spacing_constraints
from .starts import draw_starts, screened_starts

__all__ = ["MultiStartSearch", "solve_starts"]


def _breakpoints(problem: Problem) -> np.ndarray:
    """Angles (rad, sorted in [0, 2π)) of the outline's vertices seen from ``O``.

    Between two consecutive breakpoints the outermost crossing of the attachment ray
    stays on one edge, so the module centre (and the whole pipeline) is smooth in
    that module's angle; at a breakpoint it has a kink (convex corner) or a jump (a
    ray grazing a concave vertex).
    """
    v = problem.payload.outline
    return np.unique(np.mod(np.arctan2(v[:, 1], v[:, 0]), 2 * np.pi))


class _Cells:
    """Smooth cells of the layout space: each module's angle confined between two breakpoints."""

    def __init__(self, problem: Problem):
        self.breaks = _breakpoints(problem)

    def bounds(self, angle: float, side: int = 0) -> tuple[float, float]:
        """Cell ``[lo, hi]`` containing ``angle`` (same 2π branch); ``side=±1`` picks the neighbour cell."""
        b = self.breaks
        base = angle - np.mod(angle, 2 * np.pi)
        a = np.mod(angle, 2 * np.pi)
        ext = np.concatenate([b - 2 * np.pi, b, b + 2 * np.pi])
        k = int(np.searchsorted(ext, a, side="right")) + side
        return base + ext[k - 1], base + ext[k]


class _Windows:
    """Angle windows where one module clears the payload, sampled every ``2π / samples``.

    The payload clearance of a layout is the least of its modules', and a module's
    depends on its own angle only, so the keep-out splits each θ_i's circle into
    windows.  IPOPT does not keep general constraints feasible along its path, and
    between windows it would jump to whichever it lands in (or report the problem
    infeasible); so every local search keeps each θ_i boxed in the window its start
    lies in (a start outside every window is moved to the nearest sampled angle in
    one).  The box ends at the first *infeasible* sample on each side, so the exact
    smooth keep-out constraints, not the sampling, decide where the window ends.
    """

    def __init__(self, problem: Problem, samples: int = 3600):
        self.step = 2 * np.pi / samples
        phi = np.arange(samples) * self.step
        self.ok = problem.single_module_clearance(phi)[1] >= 0
        self.samples = samples

    def _index(self, angle: float) -> int:
        return int(np.round(np.mod(angle, 2 * np.pi) / self.step)) % self.samples

    def project(self, theta: np.ndarray) -> np.ndarray:
        """Each angle, or the nearest sampled angle inside a window when its sample is outside."""
        th = np.array(theta, dtype=float)
        if self.ok.all() or not self.ok.any():
            return th
        for i, a in enumerate(th):
            k = self._index(a)
            if self.ok[k]:
                continue
            for d in range(1, self.samples):
                for off in (d, -d):
                    if self.ok[(k + off) % self.samples]:
                        th[i] = a - (np.mod(a, 2 * np.pi) - k * self.step) + off * self.step
                        break
                else:
                    continue
                break
        return th

    def boxes(self, theta: np.ndarray) -> np.ndarray:
        """``[lo, hi]`` per angle (same 2π branch): the window around it, ends at infeasible samples."""
        out = np.column_stack([np.full(len(theta), -np.inf), np.full(len(theta), np.inf)])
        if self.ok.all() or not self.ok.any():
            return out
        for i, a in enumerate(theta):
            k = self._index(a)
            base = a - (np.mod(a, 2 * np.pi) - k * self.step)  # the sample's angle on a's branch
            lo = 1
            while self.ok[(k - lo) % self.samples]:
                lo += 1
            hi = 1
            while self.ok[(k + hi) % self.samples]:
                hi += 1
            out[i] = base - lo * self.step, base + hi * self.step
        return out


def _intersect(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise intersection of interval arrays (n, 2)."""
    return np.column_stack([np.maximum(a[:, 0], b[:, 0]), np.minimum(a[:, 1], b[:, 1])])


#: Candidate layouts screened per random start (:func:`_screened_starts`).
SCREEN = 24


def _screened_starts(
    problem: Problem, windows: _Windows, starts: int, rng: np.random.Generator, first: np.ndarray, screen: int
) -> list[np.ndarray]:
    """Start 0 is ``first``; each further start is the best of ``screen`` buildable candidates.

    A local search stays in the keep-out windows of its start, so where the starts
    fall decides which window combinations are searched.  Candidates are the seeded
    uniform draws of :mod:`formulations.starts`, moved into windows; those that
    are buildable are scored by the closed-form margin (one pipeline pass each) and
    the best ones not already taken (up to permutation) become the starts.  Without
    buildable candidates the plain draws are used.
    """
    draws = draw_starts(problem.n_modules, 1 + (starts - 1) * screen, rng, first)
    out = [draws[0]]
    if starts == 1:
        return out
    scored = []
    for cand in draws[1:]:
        th = canonical_theta(windows.project(cand))
        if not problem.buildable(th):
            continue
        try:
            scored.append((problem.cost(th)[0], th))
        except CodesignError:
            continue
    scored.sort(key=lambda c: -c[0])
    for _, th in scored:
        if len(out) == starts:
            break
        if all(np.max(np.abs(np.angle(np.exp(1j * (th - o))))) > 1e-2 for o in out):
            out.append(th)
    for cand in draws[1:]:  # too few buildable candidates: fill with plain draws
        if len(out) == starts:
            break
        out.append(cand)
    return out


#: A module angle within this distance (rad) of a cell bound is "at the kink".
_AT_BOUND = 1e-7
#: Relative improvement that accepts a move into a neighbouring cell.
_MOVE_GAIN = 1e-10


class MultiStartSearch:
    """The IPOPT solvers of formulation ``kind`` on ``problem`` and the local search of one start."""

    def __init__(
        self, kind: str, problem: Problem, max_iter: int | None, ipopt_options: dict | None, builder_factory=None
    ):
        self.kind = kind
        self.problem = problem
        self.max_iter = max_iter
        self.n = problem.n_modules
        if builder_factory is None:
            self.engine = SensitivityEngine(problem)
            self.builder = BUILDERS[kind](problem, self.engine)
        else:
            # A builder with its own engine and solver (formulations.ipopt_symbolic).
            self.builder = builder_factory(problem)
            self.engine = self.builder.engine
        w, f, g, self.lbg, self.ubg, self.lbw, self.ubw = self.builder.build()
        try:
            opts = nlp_options(max_iter, ipopt_options, self.builder.ipopt_defaults)
            make_solver = getattr(self.builder, "make_solver", None)
            if make_solver is not None:
                self.solver = make_solver(kind.replace("-", "_"), opts)
            else:
                self.solver = ca.nlpsol(kind.replace("-", "_"), "ipopt", {"x": w, "f": f, "g": g}, opts)
        except RuntimeError as exc:
            raise ParameterError(f"cannot build the IPOPT solver ({exc}); check ipopt_options") from exc
        self.cells = _Cells(problem)
        self.windows = _Windows(problem)

        self.free_solvers = [self.solver]
        if self.builder.free_phases:
            self.free_solvers = []
            for k, (second_order, iters, phase_opts) in enumerate(self.builder.free_phases):
                wf, ff, gf = self.builder.build(second_order)[:3]
                self.free_solvers.append(
                    ca.nlpsol(
                        f"{kind.replace('-', '_')}_free{k}",
                        "ipopt",
                        {"x": wf, "f": ff, "g": gf},
                        nlp_options(
                            min(max_iter or 10**9, iters), ipopt_options, {**self.builder.ipopt_defaults, **phase_opts}
                        ),
                    )
                )
        self.repair = None
        self.repaired_starts: list[bool] = []

    def run(self, theta_start, cell_bounds, w_init=None, use=None):
        """One IPOPT solve from ``theta_start`` inside ``cell_bounds``: (status, iterations, w or None)."""
        use = self.solver if use is None else use
        if w_init is None:
            w0 = self.builder.initial(np.asarray(theta_start, dtype=float))
            if isinstance(w0, str):
                return w0, 0, None
        else:
            w0 = w_init.copy()
            w0[: self.n] = theta_start
        lo, hi = self.lbw.copy(), self.ubw.copy()
        lo[: self.n], hi[: self.n] = cell_bounds[:, 0], cell_bounds[:, 1]
        try:
            sol = use(x0=w0, lbx=lo, ubx=hi, lbg=self.lbg, ubg=self.ubg)
        except RuntimeError as exc:  # an evaluation error IPOPT could not recover from
            return f"error: {str(exc).splitlines()[0][:200]}", 0, None
        stats = use.stats()
        status, iters = str(stats.get("return_status", "unknown")), int(stats.get("iter_count", 0))
        w_opt = sol["x"].full().ravel()
        return status, iters, (w_opt if np.all(np.isfinite(w_opt)) else None)

    def margin_at(self, theta):
        try:
            return self.engine(theta).margin
        except CodesignError:
            return float("nan")

    def acceptable(self, status, w_opt):
        return (
            w_opt is not None
            and status in SUCCESS_STATUSES
            and self.problem.buildable(self.builder.theta_of(w_opt))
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
        """
        delta = 0.02 * (self.problem.u_max - self.problem.u_min)
        if self.repair is None:
            th = ca.MX.sym("theta", self.n)
            sl = ca.MX.sym("s")
            th_ref = ca.MX.sym("theta_ref", self.n)
            rcb = SensitivityCallback(self.problem, ("slack",), engine=self.engine, name="hover_slack")
            self.builder._repair_cb = rcb  # keep the Callback alive as long as the solver
            g_r = ca.vertcat(rcb(th) - sl, spacing_constraints(self.problem, th))
            self.repair = ca.nlpsol(
                "hover_repair",
                "ipopt",
                {"x": ca.vertcat(th, sl), "p": th_ref, "f": -sl + 1e-3 * ca.sumsqr(th - th_ref), "g": g_r},
                nlp_options(self.max_iter, None),
            )
            self.repair.ng = g_r.shape[0]
        s0 = float(np.min(self.engine(th0).slack))
        # Not boxed in keep-out windows: a repair may have to move modules into other windows (the
        # local search that follows is boxed in the windows of the repaired start).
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
        if not self.margin_at(th1) > 0 or not self.problem.buildable(th1):
            return None, status
        return th1, status

    def local_search(self, th0):
        """Free IPOPT solve, then the same NLP boxed in the result's smooth cell, then moves across kinks."""
        th0 = self.windows.project(np.asarray(th0, dtype=float))
        self.repaired_starts.append(False)
        if self.builder.needs_hover_feasible_start and (not self.margin_at(th0) > 0 or not self.problem.buildable(th0)):
            th0, st = self.repaired(th0)
            self.repaired_starts[-1] = th0 is not None
            if th0 is None:
                return f"start infeasible (hover or keep-out) and its repair failed (IPOPT: {st})", 0, None, 0
        outcomes = [self.descend(th0, fs) for fs in self.free_solvers]
        good = [o for o in outcomes if self.acceptable(o[0], o[2])]
        best = max(good, key=lambda o: self.margin_at(self.builder.theta_of(o[2]))) if good else outcomes[0]
        return best[0], sum(o[1] for o in outcomes), best[2], sum(o[3] for o in outcomes)

    def descend(self, th0, free_solver):
        """One free phase, then the boxed phase and kink moves (module docstring)."""
        window = self.windows.boxes(th0)
        status, total_iters, w_free = self.run(th0, window, use=free_solver)
        if w_free is None:
            return status, total_iters, None, 0
        theta = self.builder.theta_of(w_free)
        kink_gap = min(abs(t - b) for t in theta for b in self.cells.bounds(t))
        if self.acceptable(status, w_free) and kink_gap > 1e-6:
            return status, total_iters, w_free, 0  # a smooth KKT point: nothing to polish
        theta = np.clip(self.off_kinks(theta), window[:, 0], window[:, 1])
        cb = _intersect(np.array([self.cells.bounds(t) for t in theta]), window)
        st, it, w_cell = self.run(theta, cb, w_free)
        total_iters += it
        candidates = [(status, w_free)]
        moves = 0
        if self.acceptable(st, w_cell):
            candidates.append((st, w_cell))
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
                        trial_cb[i] = _intersect(np.array([self.cells.bounds(trial_theta[i])]), window[i : i + 1])[0]
                        if not trial_cb[i, 0] < trial_theta[i] < trial_cb[i, 1]:
                            continue  # the neighbouring cell is outside this module's keep-out window
                        st, it, w_try = self.run(trial_theta, trial_cb, w_opt)
                        total_iters += it
                        moves += 1
                        if not self.acceptable(st, w_try):
                            continue
                        m_try = self.margin_at(self.builder.theta_of(w_try))
                        if m_try > best_m + _MOVE_GAIN * abs(best_m):
                            w_opt, cb, best_m, improved = w_try, trial_cb, m_try, True
                            candidates.append((st, w_try))
                            break
                    if improved:
                        break
        good = [c for c in candidates if self.acceptable(*c)]
        status, w_opt = max(good, key=lambda c: self.margin_at(self.builder.theta_of(c[1]))) if good else candidates[0]
        return status, total_iters, w_opt, moves

    def search(
        self, starts: int, seed: int, theta0, progress: bool, screen: int = SCREEN
    ) -> tuple[list[StartResult], list]:
        """Every start's local search: its :class:`StartResult` and IPOPT details (None when it failed)."""
        if theta0 is not None:
            # a user-given start: refuse values that look like degrees (any |θ| > 2π)
            check_radians(theta0, "theta0", hint="convert degrees with numpy.radians")
        first = self.problem.evenly_spaced() if theta0 is None else self.problem.model.check_theta(theta0)
        rng = np.random.default_rng(seed)
        start_points = screened_starts(self.problem, starts, rng, first, screen, project=self.windows.project)
        if theta0 is not None:
            start_points[0] = np.asarray(first, dtype=float)  # keep the user's start as given
        iterator = start_points
        if progress:
            from tqdm import tqdm

            iterator = tqdm(start_points, desc=self.kind, unit="start", leave=False)
        results: list[StartResult] = []
        extras_per_start = []
        for th0 in iterator:
            before = self.engine.n_evaluations
            try:
                status, iters, w_opt, moves = self.local_search(th0)
            except CodesignError as exc:
                status, iters, w_opt, moves = f"start rejected: {exc}", 0, None, 0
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
            }
            if self.builder.has_dual_bound and np.isfinite(margin):
                info["kkt_dual_bound"], info["kkt_duality_gap"] = self.builder.dual_bound(w_opt)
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
        return results, extras_per_start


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
) -> Design:
    """Multi-start IPOPT of formulation ``kind``; the options are those of the ``solve_*`` functions.

    ``builder_factory(problem)``, when given, returns the NLP builder (with its ``engine``
    and optionally ``make_solver(name, options)``) instead of the registered one.
    """
    check_options(starts, max_iter, ipopt_options)
    if isinstance(screen, bool) or not isinstance(screen, int) or screen < 1:
        raise ParameterError(f"screen must be a positive integer (candidates per start), got {screen!r}")
    t_start = time.perf_counter()
    search = MultiStartSearch(kind, problem, max_iter, ipopt_options, builder_factory)
    engine = search.engine
    results, extras_per_start = search.search(starts, seed, theta0, progress, screen)

    def feasible(r):
        return np.isfinite(r.margin) and problem.buildable(r.theta)

    converged = [i for i, r in enumerate(results) if r.success and feasible(r)]
    status = "ok"
    if converged:
        pool = converged
    else:
        pool = [i for i, r in enumerate(results) if feasible(r)]
        statuses = sorted({r.message for r in results})
        status = f"not converged (IPOPT: {', '.join(statuses)})"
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
    if status == "ok" and best.message != "Solve_Succeeded":
        status = f"ok ({best.message})"
    ipopt_max_iter = nlp_options(max_iter, ipopt_options, search.builder.ipopt_defaults)["ipopt"]["max_iter"]
    budget = budget_status(results, best, f"max_iter={ipopt_max_iter}")
    if budget:
        status = budget if status.startswith("ok") else f"{budget}; {status}"
    wall = time.perf_counter() - t_start
    evaluation = problem.evaluate(best.theta, backend=check_backend or backend)
    extras = {"ipopt": extras_per_start[best_i], "ipopt_statuses": [r.message for r in results]}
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
        extras=extras,
    )
