r"""Gradient-based formulations: IPOPT on the epigraph of the saturation margin.

Both maximize ``t`` over the layout θ and ``t`` with exact first derivatives of the
pipeline (:class:`casadi_codesign.derivatives.SensitivityCallback`: CasADi AD through
the model, implicit differentiation through the Riccati and Lyapunov equations);
``ipopt-closed-form-callback`` approximates the Hessian by L-BFGS, ``ipopt-kkt`` as below.
(``ipopt-closed-form`` is the same reduced epigraph as one CasADi graph with generated C,
:mod:`formulations.ipopt_symbolic`, cross-checked by this callback version.)  Both keep
modules apart with the
smooth constraints :math:`\|c_i(\theta) - c_j(\theta)\|^2 \ge \text{clearance}^2`
for every pair (module centres ``c`` from ``problem.model.geometry``).

``ipopt-closed-form-callback`` (reduced epigraph)
    :math:`\max t` s.t. :math:`t\,\sigma_k(\theta) \le \bar u_k(\theta) - u_l` and
    :math:`t\,\sigma_k(\theta) \le u_h - \bar u_k(\theta)` for every rotor ``k``: 8N
    smooth constraints whose minimum over ``j`` is the closed-form margin
    (:mod:`casadi_codesign.margin`).

``ipopt-kkt`` (facet QPs embedded)
    Each facet ``j = (k, a)`` keeps its QP (state coordinates, no factor, no inverse
    written out):

    .. math:: d_j^2 = \min_x\; x^T S_2^{-1} x \;\;\text{s.t.}\;\; u_l \le \bar u - K x \le u_h,
              \;\; (\bar u - K x)_k = u_a ,

    which is the paper's facet QP in input space (``u = ū − K x`` with ``x ~ N(0, S_2)``).
    Its Lagrangian with multipliers :math:`\mu^{lo}, \mu^{hi} \ge 0` and free :math:`\nu`
    is minimized in ``x`` at the **stationarity** condition

    .. math:: 2 x + S_2 K^T \lambda = 0, \qquad \lambda = \mu^{lo} - \mu^{hi} + \nu e_k

    (the KKT stationarity multiplied by :math:`S_2`: linear in :math:`P = S_2 K^T`), and
    its value there is the **dual function**

    .. math:: q_j(\mu, \nu) = \tfrac12 \lambda^T K x + \mu^{hi\,T} (\bar u - u_h)
              + \mu^{lo\,T} (u_l - \bar u) + \nu (u_a - \bar u_k) .

    The NLP variables are θ, ``t`` and, per facet, the primal ``x_j`` (12) and the
    duals :math:`\mu^{lo}_j, \mu^{hi}_j` (4N each, bounded below by 0) and
    :math:`\nu_j`; the constraints are stationarity (12 per facet), dual feasibility
    (the bounds), :math:`t^2 \le q_j` with ``t ≥ 0``, and the hover thrust inside the
    box, :math:`u_l \le \bar u(\theta) \le u_h` (the facet distances are a margin only
    from inside).

    *Complementarity is handled by weak duality, not imposed.*  For any θ and any
    :math:`\mu \ge 0, \nu`, weak duality gives :math:`q_j \le d_j^2` (when the facet is
    unreachable, :math:`d_j = +\infty` and the bound holds trivially), so every
    feasible point of the NLP has :math:`t \le \min_j d_j(\theta)`: ``t`` is a
    certified lower bound on the margin at θ.  Conversely, the facet QP is a convex
    QP with linear constraints, so strong duality holds whenever it is feasible: at
    the dual optimum :math:`q_j = d_j^2`, and the choice (θ, QP duals,
    ``t = min_j d_j``) is feasible.  Hence the NLP's optimal value is exactly
    :math:`\max_\theta \min_j d_j(\theta)`, the complementarity products
    :math:`\mu_i \cdot \text{slack}_i` vanish at the binding facets' solutions without
    being constrained (the duality gap equals their sum), and no bilinear
    complementarity constraint (and its failure of constraint qualifications) enters
    the NLP.  After the solve, the bound is recomputed from the returned duals with
    the exact :math:`\Sigma_u = K S_2 K^T` (:math:`q_j = -\frac14 \lambda^T \Sigma_u
    \lambda + \dots`, valid whatever IPOPT's feasibility tolerance) and reported as
    ``kkt_dual_bound`` next to the closed-form margin at θ*, so the two are a
    sandwich: ``kkt_dual_bound ≤ margin``.

    The duals are boxed, :math:`0 \le \mu \le \Lambda`, :math:`|\nu| \le \Lambda`
    (``DUAL_BOX`` times the hyperplane dual scale): weak duality holds for every
    dual point, so the box keeps ``t`` a certified lower bound, and it stops Newton
    steps running off along the unbounded dual rays of unreachable facets.  It is
    tight (optimal value unchanged) whenever the binding facets' optimal duals are
    inside it; the returned sandwich ``kkt_dual_bound ≤ margin`` checks that.

    Duals start at the hyperplane values :math:`\mu = 0`,
    :math:`\nu_j = 2 (u_a - \bar u_k)/\sigma_k^2`, for which :math:`q_j = h_j^2`, and ``t``
    starts just below the closed-form margin, so the start is feasible.  The KKT
    formulation needs a start whose hover thrust is inside the rotor limits (the
    facet QPs measure distances from inside the box) and whose modules do not overlap: a
    start outside is first moved
    (IPOPT on the least-slack epigraph, capped at a slack of 2 % of the thrust range,
    with a small proximal term) to a nearby layout inside; if that fails the start is
    reported as skipped.  IPOPT takes Newton steps (L-BFGS stalls on the many flat
    dual directions): the Lagrangian is bilinear in the facet variables, so its facet
    block and facet–θ cross block are exact.  The θθ block (curvature of ``K(θ)``,
    ``S_2(θ)``, ``ū(θ)``) is omitted in the free phase (below; capped at 60
    iterations, it only has to reach the right cell, and differencing across kinks
    is meaningless) and formed by forward differences of the exact Jacobians in the
    boxed phase.  Neither free phase reaches the best cell reliably on its own (the
    Newton one missed panel-b's optimum from two starts, L-BFGS a random polygon's),
    so each start runs both, an L-BFGS free phase capped at 200 iterations too, each
    followed by the boxed phase, and keeps the better (N extra pipeline passes per Hessian; without it Newton stalls at
    optima fixed by curvature rather than by N+1 active constraints).  Convergence is IPOPT's first-order test with exact
    gradients, so a converged point is a KKT point of the NLP.

Kinks
    The module centre moves along the outline pushed out by the rod, so the pipeline
    is smooth in each θ_i except where the attachment ray passes an outline vertex
    (a kink at a convex corner, a jump at a concave one); optima often sit at a
    corner.  Each local search is therefore: (1) IPOPT on the free NLP; if it
    converges with no module within 1e-6 rad of a vertex direction, done; otherwise
    (2) the same NLP with every θ_i boxed in its smooth cell (between the two vertex
    directions around it), where a corner optimum is an active bound, then (3) for a
    module on a cell bound, a re-solve in the neighbouring cell, kept if the margin
    improves, repeated until none does.  The best converged point of the three wins.

Multi-start and status
    Starts are those of :mod:`formulations.nelder_mead` (evenly spaced, then seeded
    uniform draws, canonical and distinct).  Every start's IPOPT ``return_status`` is
    recorded; only ``Solve_Succeeded`` / ``Solved_To_Acceptable_Level`` starts count.
    When none converges, the best spacing-feasible point is returned with a
    ``RuntimeWarning`` and ``Design.status`` naming the statuses; when there is not
    even a feasible point, :class:`~casadi_codesign.errors.SolverError` is raised.
"""

from __future__ import annotations

import time
import warnings

import casadi as ca
import numpy as np

from casadi_codesign.derivatives import SensitivityCallback, SensitivityEngine
from casadi_codesign.errors import CodesignError, ParameterError, SolverError
from casadi_codesign.pipeline import Design, Problem, StartResult, canonical_theta
from casadi_codesign.threads import single_threaded_blas

from .nelder_mead import _draw_starts

__all__ = ["solve_closed_form", "solve_kkt", "SUCCESS_STATUSES"]

SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

#: Default IPOPT options (first derivatives exact, Hessian by L-BFGS).
IPOPT_OPTIONS = {
    "hessian_approximation": "limited-memory",
    "tol": 1e-10,
    "constr_viol_tol": 1e-10,
    # L-BFGS stalls near 1e-8 on the KKT formulation's degenerate dual directions; five
    # consecutive iterates at 1e-6 with constraints met to 1e-8 are accepted (and reported
    # as Solved_To_Acceptable_Level).
    "acceptable_tol": 1e-6,
    "acceptable_constr_viol_tol": 1e-8,
    "acceptable_iter": 5,
    "max_iter": 500,
    "print_level": 0,
    "sb": "yes",
    "mu_strategy": "adaptive",
    # Module angles are boxed to one smooth cell (between two outline vertices); the
    # pipeline is never evaluated outside it.
    "bound_relax_factor": 0.0,
}

#: Box on the facet duals of ``ipopt-kkt``, in units of the hyperplane dual
#: ``2 (u_h - u_l) / σ_min²`` of the evenly spaced layout.
DUAL_BOX = 100.0

#: Spacing violation (m, summed over pairs) above which a returned layout counts as overlapping.
SPACING_TOL = 1e-6


def _spacing(problem: Problem, theta):
    """Squared centre distances minus clearance² for every pair (must be >= 0), MX."""
    n = problem.n_modules
    if n < 2 or problem.clearance == 0:
        return ca.MX(0, 1)
    centres = problem.model.geometry(theta)[0][:2, :]
    rows = []
    for i in range(n):
        for j in range(i + 1, n):
            dc = centres[:, i] - centres[:, j]
            rows.append(ca.dot(dc, dc) - problem.clearance**2)
    return ca.vertcat(*rows)


def _check_options(starts, max_iter, ipopt_options):
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 1:
        raise ParameterError(f"starts must be a positive integer, got {starts!r}")
    if max_iter is not None and (isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1):
        raise ParameterError(f"max_iter must be a positive integer, got {max_iter!r}")
    if ipopt_options is not None and not isinstance(ipopt_options, dict):
        raise ParameterError(f"ipopt_options must be a dict of IPOPT options, got {type(ipopt_options).__name__}")


def _nlp_options(max_iter, ipopt_options, defaults=None):
    ipopt = dict(IPOPT_OPTIONS)
    ipopt.update(defaults or {})
    if max_iter is not None:
        ipopt["max_iter"] = max_iter
    ipopt.update(ipopt_options or {})
    return {"ipopt": ipopt, "print_time": False, "error_on_fail": False}


class _Builder:
    """Builds one formulation's NLP and its start points."""

    name = ""
    ipopt_defaults: dict = {}
    needs_hover_feasible_start = False
    #: Free phases ``(second_order, max_iter, ipopt options)``; empty: one free phase with the main solver.
    free_phases: tuple = ()

    def __init__(self, problem: Problem, engine: SensitivityEngine):
        self.problem = problem
        self.engine = engine

    def build(self, second_order=None):  # -> (w MX, f, g, lbg, ubg, lbw, ubw)
        raise NotImplementedError

    def initial(self, theta0: np.ndarray):  # -> w0 or str (reason the start is skipped)
        raise NotImplementedError

    def theta_of(self, w: np.ndarray) -> np.ndarray:
        return w[: self.problem.n_modules]

    def t_of(self, w: np.ndarray) -> float:
        return float(w[self.problem.n_modules])


class _ClosedForm(_Builder):
    name = "ipopt-closed-form-callback"

    def build(self, second_order=None):
        n = self.problem.n_modules
        theta = ca.MX.sym("theta", n)
        t = ca.MX.sym("t")
        self.cb = SensitivityCallback(self.problem, ("slack", "sigma"), engine=self.engine, name="slack_sigma")
        slack, sigma = self.cb(theta)
        sig2 = ca.reshape(ca.repmat(sigma.T, 2, 1), 8 * n, 1)  # [σ0, σ0, σ1, σ1, ...]
        margin_rows = slack - t * sig2
        spacing = _spacing(self.problem, theta)
        g = ca.vertcat(margin_rows, spacing)
        w = ca.vertcat(theta, t)
        ng = g.shape[0]
        return w, -t, g, np.zeros(ng), np.full(ng, np.inf), np.full(n + 1, -np.inf), np.full(n + 1, np.inf)

    def initial(self, theta0):
        s = self.engine(theta0)
        return np.concatenate([theta0, [s.margin - 1e-3 * abs(s.margin)]])


class _KKT(_Builder):
    name = "ipopt-kkt"
    # Newton steps: exact Hessian of the bilinear facet part, θθ block by forward
    # differences of the exact Jacobians (module docstring).  L-BFGS stalls here.
    # Duals start at 0 (hyperplane values): push them off their bounds only slightly.
    ipopt_defaults = {"hessian_approximation": "exact", "bound_push": 1e-6, "bound_frac": 1e-6, "mu_init": 1e-4}
    needs_hover_feasible_start = True
    second_order = "fd"
    # Two free phases per start (across kinks, where a differenced Hessian is meaningless;
    # they only have to reach the right cell): Newton steps without the θθ block, and
    # L-BFGS; each is followed by the boxed phase with the differenced θθ block.
    free_phases = (("zero", 60, {}), (None, 200, {"hessian_approximation": "limited-memory"}))

    def build(self, second_order=None):
        n = self.problem.n_modules
        m = 4 * n
        nf = 2 * m
        self.sizes = (n, m, nf)
        theta = ca.MX.sym("theta", n)
        t = ca.MX.sym("t")
        X = ca.MX.sym("x", 12, nf)  # facet primals, one column per facet
        mu_lo = ca.MX.sym("mu_lo", m, nf)
        mu_hi = ca.MX.sym("mu_hi", m, nf)
        nu = ca.MX.sym("nu", 1, nf)
        # Duals are NLP variables in units of the hyperplane dual 2 (u_h - u_l) / σ_min² of the
        # evenly spaced layout, so they are O(1) whatever the payload.
        try:
            sigma_ref = float(np.min(self.engine(self.problem.evenly_spaced()).sigma))
        except CodesignError:
            sigma_ref = 1.0
        self.dual_scale = 2.0 * (self.problem.u_max - self.problem.u_min) / sigma_ref**2
        mu_lo_s, mu_hi_s, nu_s = mu_lo, mu_hi, nu
        mu_lo, mu_hi, nu = self.dual_scale * mu_lo_s, self.dual_scale * mu_hi_s, self.dual_scale * nu_s
        self.cb = SensitivityCallback(self.problem, ("ubar", "K", "P"), engine=self.engine, name="ubar_K_P",
                                      second_order=second_order or self.second_order)
        self._callbacks = [*getattr(self, "_callbacks", []), self.cb]  # keep every NLP's Callback alive
        ubar, K, P = self.cb(theta)
        # E[:, j] = e_k(j); facet j = 2k + a, a = 0 lower, 1 upper.
        E = np.zeros((m, nf))
        E[np.repeat(np.arange(m), 2), np.arange(nf)] = 1.0
        bound = np.tile([self.problem.u_min, self.problem.u_max], m)
        Lam = mu_lo - mu_hi + ca.repmat(nu, m, 1) * E
        stationarity = 2 * X + ca.mtimes(P, Lam)
        ubar_k = ca.mtimes(E.T, ubar)  # ū_k(j) per facet
        q = (
            0.5 * ca.sum1(Lam * ca.mtimes(K, X))
            + ca.mtimes((ubar - self.problem.u_max).T, mu_hi)
            + ca.mtimes((self.problem.u_min - ubar).T, mu_lo)
            + nu * (ca.DM(bound).T - ubar_k.T)
        )
        bound_rows = q.T - t**2
        # Hover thrust inside the box: the facet QPs measure a margin only from inside.
        hover_rows = ca.vertcat(ubar - self.problem.u_min, self.problem.u_max - ubar)
        spacing = _spacing(self.problem, theta)
        g = ca.vertcat(ca.vec(stationarity), bound_rows, hover_rows, spacing)
        w = ca.vertcat(theta, t, ca.vec(X), ca.vec(mu_lo_s), ca.vec(mu_hi_s), nu_s.T)
        nw = w.shape[0]
        lbw = np.full(nw, -np.inf)
        ubw = np.full(nw, np.inf)
        lbw[n] = 0.0  # t >= 0
        off = n + 1 + 12 * nf
        lbw[off : off + 2 * m * nf] = 0.0  # mu_lo, mu_hi >= 0
        # Dual box (see module docstring): any box keeps q_j a valid lower bound.
        ubw[off:] = DUAL_BOX
        lbw[off + 2 * m * nf :] = -DUAL_BOX
        n_eq = 12 * nf
        n_ineq = nf + 2 * m + spacing.shape[0]
        lbg = np.zeros(n_eq + n_ineq)
        ubg = np.concatenate([np.zeros(n_eq), np.full(n_ineq, np.inf)])
        self._E, self._bound = E, bound
        return w, -t, g, lbg, ubg, lbw, ubw

    def initial(self, theta0):
        n, m, nf = self.sizes
        s = self.engine(theta0)
        if s.margin <= 0:
            return (f"start infeasible for hover: hover thrust outside the rotor limits "
                    f"(closed-form margin {s.margin:.3g} <= 0)")
        nu = 2.0 * (self._bound - self._E.T @ s.ubar) / np.repeat(s.sigma, 2) ** 2
        X = -0.5 * s.P @ (self._E * nu)
        zeros = np.zeros(m * nf)
        return np.concatenate([theta0, [0.999 * s.margin], X.ravel(order="F"), zeros, zeros, nu / self.dual_scale])

    def dual_bound(self, w: np.ndarray) -> tuple[float, float]:
        """Certified lower bound ``min_j sqrt(q_j)`` recomputed exactly at θ, and the duality gap at the binding facet."""
        n, m, nf = self.sizes
        off = n + 1 + 12 * nf
        ds = self.dual_scale
        mu_lo = ds * np.clip(w[off : off + m * nf].reshape(m, nf, order="F"), 0.0, None)
        mu_hi = ds * np.clip(w[off + m * nf : off + 2 * m * nf].reshape(m, nf, order="F"), 0.0, None)
        nu = ds * w[off + 2 * m * nf :]
        s = self.engine(self.theta_of(w))
        Sigma = s.K @ s.P
        Lam = mu_lo - mu_hi + self._E * nu
        quad = np.einsum("aj,ab,bj->j", Lam, Sigma, Lam)
        linear = (s.ubar - self.problem.u_max) @ mu_hi + (self.problem.u_min - s.ubar) @ mu_lo \
            + nu * (self._bound - self._E.T @ s.ubar)
        q = -0.25 * quad + linear
        j = int(np.argmin(q))
        # Primal objective of the stationarity point x = -½ S2 Kᵀ λ is ¼ λᵀ Σ_u λ; gap = primal - dual.
        gap = float(0.25 * quad[j] - q[j])
        return float(np.sqrt(max(q[j], 0.0))), gap


_BUILDERS = {"ipopt-closed-form-callback": _ClosedForm, "ipopt-kkt": _KKT}


def _solve(kind: str, problem: Problem, **options) -> Design:
    with single_threaded_blas():
        return _solve_starts(kind, problem, **options)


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


#: A module angle within this distance (rad) of a cell bound is "at the kink".
_AT_BOUND = 1e-7
#: Relative improvement that accepts a move into a neighbouring cell.
_MOVE_GAIN = 1e-10


def _solve_starts(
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
) -> Design:
    _check_options(starts, max_iter, ipopt_options)
    t_start = time.perf_counter()
    n = problem.n_modules
    if builder_factory is None:
        builder = _BUILDERS[kind](problem, SensitivityEngine(problem))
    else:
        builder = builder_factory(problem)  # brings its own engine and solver (ipopt_symbolic)
    engine = builder.engine
    w, f, g, lbg, ubg, lbw, ubw = builder.build()
    try:
        nlp_opts = _nlp_options(max_iter, ipopt_options, builder.ipopt_defaults)
        make_solver = getattr(builder, "make_solver", None)
        if make_solver is not None:
            solver = make_solver(kind.replace("-", "_"), nlp_opts)
        else:
            solver = ca.nlpsol(kind.replace("-", "_"), "ipopt", {"x": w, "f": f, "g": g}, nlp_opts)
    except RuntimeError as exc:
        raise ParameterError(f"cannot build the IPOPT solver ({exc}); check ipopt_options") from exc
    cells = _Cells(problem)

    free = np.column_stack([np.full(n, -np.inf), np.full(n, np.inf)])

    free_solvers = [solver]
    if builder.free_phases:
        free_solvers = []
        for k, (second_order, iters, phase_opts) in enumerate(builder.free_phases):
            wf, ff, gf = builder.build(second_order)[:3]
            free_solvers.append(ca.nlpsol(f"{kind.replace('-', '_')}_free{k}", "ipopt", {"x": wf, "f": ff, "g": gf},
                                          _nlp_options(min(max_iter or 10**9, iters), ipopt_options,
                                                       {**builder.ipopt_defaults, **phase_opts})))

    def run(theta_start, cell_bounds, w_init=None, use=solver):
        """One IPOPT solve from ``theta_start`` inside ``cell_bounds``: (status, iterations, w or None)."""
        if w_init is None:
            w0 = builder.initial(np.asarray(theta_start, dtype=float))
            if isinstance(w0, str):
                return w0, 0, None
        else:
            w0 = w_init.copy()
            w0[:n] = theta_start
        lo, hi = lbw.copy(), ubw.copy()
        lo[:n], hi[:n] = cell_bounds[:, 0], cell_bounds[:, 1]
        try:
            sol = use(x0=w0, lbx=lo, ubx=hi, lbg=lbg, ubg=ubg)
        except RuntimeError as exc:  # an evaluation error IPOPT could not recover from
            return f"error: {str(exc).splitlines()[0][:200]}", 0, None
        stats = use.stats()
        status, iters = str(stats.get("return_status", "unknown")), int(stats.get("iter_count", 0))
        w_opt = sol["x"].full().ravel()
        return status, iters, (w_opt if np.all(np.isfinite(w_opt)) else None)

    def margin_at(theta):
        try:
            return engine(theta).margin
        except CodesignError:
            return float("nan")

    def acceptable(status, w_opt):
        return (w_opt is not None and status in SUCCESS_STATUSES
                and problem.spacing_violation(builder.theta_of(w_opt)) <= SPACING_TOL
                and np.isfinite(margin_at(builder.theta_of(w_opt))))

    def off_kinks(theta):
        th = np.array(theta, dtype=float)
        near = np.array([min(abs(t - b) for b in cells.bounds(t)) for t in th]) < _AT_BOUND
        th[near] += 2 * _AT_BOUND
        return th

    repair = None
    repaired_starts: list[bool] = []

    def repaired(th0):
        """A nearby layout whose hover thrust keeps 2 % of the thrust range from every limit.

        IPOPT on ``max s - 1e-3 |θ - θ0|²`` s.t. every thrust slack ``>= s``, ``s <= δ``,
        spacing: the least-slack epigraph, capped at δ so it stops near the start.
        """
        nonlocal repair
        delta = 0.02 * (problem.u_max - problem.u_min)
        if repair is None:
            th = ca.MX.sym("theta", n)
            sl = ca.MX.sym("s")
            th_ref = ca.MX.sym("theta_ref", n)
            rcb = SensitivityCallback(problem, ("slack",), engine=engine, name="hover_slack")
            builder._repair_cb = rcb  # keep the Callback alive as long as the solver
            g_r = ca.vertcat(rcb(th) - sl, _spacing(problem, th))
            repair = ca.nlpsol("hover_repair", "ipopt",
                               {"x": ca.vertcat(th, sl), "p": th_ref, "f": -sl + 1e-3 * ca.sumsqr(th - th_ref),
                                "g": g_r}, _nlp_options(max_iter, None))
            repair.ng = g_r.shape[0]
        s0 = float(np.min(engine(th0).slack))
        sol = repair(x0=np.append(th0, s0), p=th0, lbx=np.append(np.full(n, -np.inf), -np.inf),
                     ubx=np.append(np.full(n, np.inf), delta), lbg=np.zeros(repair.ng),
                     ubg=np.full(repair.ng, np.inf))
        status = str(repair.stats().get("return_status"))
        th1 = sol["x"].full().ravel()[:n]
        if not margin_at(th1) > 0 or problem.spacing_violation(th1) > SPACING_TOL:
            return None, status
        return th1, status

    def local_search(th0):
        """Free IPOPT solve, then the same NLP boxed in the result's smooth cell, then moves across kinks."""
        th0 = np.asarray(th0, dtype=float)
        repaired_starts.append(False)
        if builder.needs_hover_feasible_start and (
                not margin_at(th0) > 0 or problem.spacing_violation(th0) > SPACING_TOL):
            th0, st = repaired(th0)
            repaired_starts[-1] = th0 is not None
            if th0 is None:
                return f"start infeasible (hover or spacing) and its repair failed (IPOPT: {st})", 0, None, 0
        outcomes = [descend(th0, fs) for fs in free_solvers]
        good = [o for o in outcomes if acceptable(o[0], o[2])]
        best = max(good, key=lambda o: margin_at(builder.theta_of(o[2]))) if good else outcomes[0]
        return best[0], sum(o[1] for o in outcomes), best[2], sum(o[3] for o in outcomes)

    def descend(th0, free_solver):
        """One free phase, then the boxed phase and kink moves (module docstring)."""
        status, total_iters, w_free = run(th0, free, use=free_solver)
        if w_free is None:
            return status, total_iters, None, 0
        theta = builder.theta_of(w_free)
        kink_gap = min(abs(t - b) for t in theta for b in cells.bounds(t))
        if acceptable(status, w_free) and kink_gap > 1e-6:
            return status, total_iters, w_free, 0  # a smooth KKT point: nothing to polish
        theta = off_kinks(theta)
        cb = np.array([cells.bounds(t) for t in theta])
        st, it, w_cell = run(theta, cb, w_free)
        total_iters += it
        candidates = [(status, w_free)]
        moves = 0
        if acceptable(st, w_cell):
            candidates.append((st, w_cell))
            best_m, w_opt, improved = margin_at(builder.theta_of(w_cell)), w_cell, True
            while improved and moves < 4 * n:
                improved = False
                theta = builder.theta_of(w_opt)
                for i in range(n):
                    for side, edge in ((-1, cb[i, 0]), (1, cb[i, 1])):
                        if abs(theta[i] - edge) > _AT_BOUND:
                            continue
                        trial_theta = theta.copy()
                        trial_theta[i] = edge + side * 2 * _AT_BOUND
                        trial_cb = cb.copy()
                        trial_cb[i] = cells.bounds(trial_theta[i])
                        st, it, w_try = run(trial_theta, trial_cb, w_opt)
                        total_iters += it
                        moves += 1
                        if not acceptable(st, w_try):
                            continue
                        m_try = margin_at(builder.theta_of(w_try))
                        if m_try > best_m + _MOVE_GAIN * abs(best_m):
                            w_opt, cb, best_m, improved = w_try, trial_cb, m_try, True
                            candidates.append((st, w_try))
                            break
                    if improved:
                        break
        good = [c for c in candidates if acceptable(*c)]
        status, w_opt = max(good, key=lambda c: margin_at(builder.theta_of(c[1]))) if good else candidates[0]
        return status, total_iters, w_opt, moves

    first = problem.evenly_spaced() if theta0 is None else problem.model.check_theta(theta0)
    rng = np.random.default_rng(seed)
    start_points = _draw_starts(n, starts, rng, first)
    if theta0 is not None:
        start_points[0] = np.asarray(first, dtype=float)  # keep the user's start as given
    iterator = start_points
    if progress:
        from tqdm import tqdm

        iterator = tqdm(start_points, desc=kind, unit="start", leave=False)
    results: list[StartResult] = []
    extras_per_start = []
    for th0 in iterator:
        before = engine.n_evaluations
        try:
            status, iters, w_opt, moves = local_search(th0)
        except CodesignError as exc:
            status, iters, w_opt, moves = f"start rejected: {exc}", 0, None, 0
        if w_opt is None:
            results.append(StartResult(np.asarray(th0), np.asarray(th0), float("nan"),
                                       engine.n_evaluations - before, iters, False, status))
            extras_per_start.append(None)
            continue
        theta = builder.theta_of(w_opt)
        margin = margin_at(theta)
        info = {"t": builder.t_of(w_opt), "return_status": status, "iterations": iters, "cell_moves": moves,
                "start_repaired": repaired_starts[-1]}
        if isinstance(builder, _KKT) and np.isfinite(margin):
            info["kkt_dual_bound"], info["kkt_duality_gap"] = builder.dual_bound(w_opt)
        results.append(StartResult(np.asarray(th0), canonical_theta(theta), float(margin),
                                   engine.n_evaluations - before, iters, status in SUCCESS_STATUSES, status))
        extras_per_start.append(info)

    def feasible(r):
        return np.isfinite(r.margin) and problem.spacing_violation(r.theta) <= SPACING_TOL

    converged = [i for i, r in enumerate(results) if r.success and feasible(r)]
    status = "ok"
    if converged:
        pool = converged
    else:
        pool = [i for i, r in enumerate(results) if feasible(r)]
        statuses = sorted({r.message for r in results})
        if not pool:
            raise SolverError(
                f"{kind}: no start reached a feasible layout; IPOPT statuses: {'; '.join(statuses)}. "
                f"Try more starts (--starts), a larger max_iter, or check the problem with `evaluate`"
            )
        status = f"not converged (IPOPT: {', '.join(statuses)})"
        warnings.warn(f"{kind}: IPOPT did not converge from any start ({', '.join(statuses)}); "
                      f"returning the best feasible point", RuntimeWarning, stacklevel=4)
    best_i = max(pool, key=lambda i: results[i].margin)
    best = results[best_i]
    if status == "ok" and best.message != "Solve_Succeeded":
        status = f"ok ({best.message})"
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


def solve_closed_form(problem: Problem, **options) -> Design:
    """Multi-start IPOPT on the reduced epigraph (8N smooth closed-form constraints).

    Options: ``starts`` (8), ``seed`` (0), ``theta0`` (first start, default evenly
    spaced), ``max_iter``, ``ipopt_options`` (dict merged over :data:`IPOPT_OPTIONS`),
    ``progress``, ``check_backend`` ("qp": backend re-evaluating the result),
    ``backend`` (recorded; the NLP always uses the exact derivative engine).
    """
    return _solve("ipopt-closed-form-callback", problem, **options)


def solve_kkt(problem: Problem, **options) -> Design:
    """Multi-start IPOPT with the facet QPs embedded by stationarity and weak duality (module docstring).

    Options as :func:`solve_closed_form`.
    """
    return _solve("ipopt-kkt", problem, **options)

