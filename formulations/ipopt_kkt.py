r"""``ipopt-kkt``: multi-start IPOPT on the embedded facet-KKT NLP of :mod:`.symbolic_kkt` (generated C).

The NLP (variables, rows, derivatives) is :class:`.symbolic_kkt.KKTNLP`; its maths and
why it is exact are in :mod:`.ipopt_epigraph` (``ipopt-kkt-callback``, the same NLP
on the scipy pipeline in Python callbacks, its independent cross-check).

Search
    The multi-start search of ``ipopt-kkt-callback`` (:class:`.ipopt_starts.MultiStartSearch`:
    smooth cells, moves across kinks, hover repair of infeasible starts)
    run as ``ipopt-closed-form`` runs it: no free phase (:data:`FREE_PHASES`; each start is
    solved boxed in its smooth cell, then moved across kinks), start
    candidates screened and search margins taken from the graph's residual-checked closed
    form in generated C, and a kink move skipped when the NLP's Lagrangian gradient
    (``nlp_grad``, with the solve's multipliers) certifies the point stays first-order
    optimal in the neighbouring cell.  IPOPT runs the exact-Hessian Newton steps of the
    callback version with the monotone barrier update (:data:`IPOPT_DEFAULTS`).  With
    ``agree`` the starts stop once that many converged starts reached the best margin
    (default: every start runs).  At every start's optimum the margin is recomputed on the
    scipy path and the CARE and Lyapunov residuals checked; on a failure the run is
    repeated with ``ipopt-kkt-callback`` (as :mod:`.ipopt_symbolic` does).  The certified
    dual bound ``kkt_dual_bound`` and the facet primals and duals of the best start
    (``Design.extras["kkt_facets"]``) are recomputed from the scipy pipeline's exact ``K``,
    ``S_2``.

Measured (panel-a, 16 starts, every start run, seed 0, a shared 2-core machine)
    505 IPOPT iterations and 3.0 s of optimizer time at load 1.3–2 (``ipopt-kkt-callback``
    190 s in the same run: 63×), against 2,442 iterations and 15.5 s with the earlier
    Newton free phase and adaptive barrier update (1,025 without the free phase,
    adaptive); every start reaches the best margin.  Per iteration about 6 ms, two thirds
    of it in MUMPS (about two factorizations of the 1,979-row KKT system per iteration,
    most with an inertia correction for the flat dual directions of the non-binding
    facets), a quarter in the generated functions (Hessian 1.2 ms with its
    forward-differenced θθ block).
"""

from __future__ import annotations

import time
from os import PathLike
from pathlib import Path

import casadi as ca
import numpy as np

from casadi_codesign.cost.codegen import runtime as cg_runtime
from casadi_codesign.cost.codegen.symbolic import CodegenOptions
from casadi_codesign.cost.derivatives import SensitivityEngine
from casadi_codesign.errors import BackendError, CodesignError, ParameterError
from casadi_codesign.vehicle.rigid_body import NX

from .ipopt_nlp import BUILDERS, DUAL_BOX
from .spec import INT, Budget, FormulationSpec, Option, ScalingRow
from .symbolic_kkt import KKTNLP, facet_solution, kkt_library, make_nlpsol, row_bounds

__all__ = ["FREE_PHASES", "IPOPT_DEFAULTS", "THETA_BLOCKS", "solve"]

#: Free phases of each start ``(second_order, max_iter, IPOPT options)``: none.  Each start is
#: solved boxed in its smooth cell and then moved across kinks, as
#: ``ipopt-closed-form`` does.  Measured on panel-a, 16 starts (every start reaching the same
#: optimum): the Newton free phase with the θθ block omitted (60 iterations, as the callback
#: version's first free phase) ran to its cap from every start, wandering far from the start
#: (its steps need an inertia correction at nearly every iteration), and cost 1,090 of 2,442
#: IPOPT iterations; without it the same optimum is reached from every start.
FREE_PHASES = ()

#: IPOPT options over the callback version's (exact Hessian, duals pushed off their bounds by
#: 1e-6): the monotone barrier update from ``mu_init = 1e-5``.  The start is already feasible
#: and close (duals at the hyperplane values, ``t`` just below the margin); IPOPT's adaptive
#: update raises μ to about 1 at the second iteration from every start and then walks the
#: duals of the non-binding facets (flat directions of the NLP, held only by the dual box's
#: barrier) far out and back.  Measured with seed 1 (16 starts on panel-a, 8 on panel-b and
#: -c, 6 on three random polygons; every result within 2e-9 of ``ipopt-closed-form``'s
#: margin): 2,188 IPOPT iterations against 4,268 adaptive; monotone from 1e-4: 3,577, from
#: 1e-6: 2,758 (seed 2: one panel-a start ran to ``max_iter``), from 3e-5: 2,476 but one
#: random polygon 1.8 % short of its optimum (a start failed).
IPOPT_DEFAULTS = {"mu_strategy": "monotone", "mu_init": 1e-5}

#: Values of ``solve(theta_block=...)``: the θθ block of the Lagrangian's Hessian formed by
#: forward differences of the exact Jacobian (default), or omitted (the facet and cross
#: blocks stay exact; cheaper iterations, 1.2 ms against 0.55 ms per Hessian).  Measured with
#: the default options otherwise: panel-a, 16 starts, seed 0: 505 iterations and 2.9 s
#: differenced against 391 and 1.9 s omitted; over the six-problem sets of
#: :data:`IPOPT_DEFAULTS` (seeds 1 and 2) 2,188 and 1,966 iterations differenced against
#: 2,037 and 2,071 omitted, the same optima; L-BFGS instead of either ran to ``max_iter``
#: (500) from all 16 panel-a starts.
THETA_BLOCKS = ("differenced", "omitted")


class _ParamSolver:
    """An ``nlpsol`` called with the NLP parameter ``p`` fixed, its evaluations counted on the engine."""

    def __init__(self, solver: ca.Function, p: np.ndarray, engine):
        self._solver = solver
        self._p = p
        self._engine = engine

    def __call__(self, **kwargs):
        out = self._solver(p=self._p, **kwargs)
        st = self._solver.stats()
        self._engine.n_evaluations += int(st.get("n_call_nlp_g", 0)) + int(st.get("n_call_nlp_jac_g", 0))
        return out

    def stats(self):
        return self._solver.stats()


class _KKTSymbolicBuilder:
    """Builder of :func:`.ipopt_starts.solve_starts` for the generated KKT NLP (options as ``ipopt-kkt-callback``)."""

    name = "ipopt-kkt"
    has_dual_bound = True
    needs_hover_feasible_start = True
    #: The search keeps each start's optimum ``w`` in its IPOPT details (facet values of the best start).
    keep_solution = True
    #: No free phase (:data:`FREE_PHASES`): the boxed phase starts at each start.
    free_max_iter = 0

    def __init__(
        self,
        problem,
        path: str,
        options: CodegenOptions | None,
        out_dir: str | Path | None = None,
        theta_block: str = "differenced",
    ):
        from .ipopt_symbolic import GraphEngine

        callback = BUILDERS["ipopt-kkt-callback"]

        t0 = time.perf_counter()
        self.problem = problem
        self.theta_block = theta_block
        self.options = (options or cg_runtime.DEFAULT_OPTIONS).resolve(problem)
        # The callback formulation's IPOPT settings with the monotone barrier update; no free phase.
        self.ipopt_defaults = {**callback.ipopt_defaults, **IPOPT_DEFAULTS}
        self.free_phases = FREE_PHASES
        n = problem.n_modules
        m = 4 * n
        nf = 2 * m
        self.sizes = (n, m, nf)
        self.n_w = n + 1 + (NX + 2 * m + 1) * nf
        self.library_info = None
        self.path = path
        self.nlp = None
        if path == "c":
            try:
                self.library_info = kkt_library(problem, self.options, out_dir=out_dir)
            except BackendError as exc:
                if "no C compiler" not in str(exc):
                    raise
                self.path = "casadi"
                self.no_compiler = str(exc)
        if self.path == "c":
            lib = self.library_info["library"]
            try:
                self.functions = {
                    name: ca.external(name, lib)
                    for name in (
                        "nlp_f",
                        "nlp_g",
                        "nlp_grad_f",
                        "nlp_jac_g",
                        "nlp_hess_l",
                        "nlp_hess_l_zero",
                        "nlp_check",
                        "kkt_front",
                    )
                }
            except RuntimeError as exc:
                raise BackendError(
                    f"cannot load the generated NLP {lib}: {exc}; delete its directory to rebuild"
                ) from exc
            n_g = self.functions["nlp_g"].size1_out(0)
        else:
            self.nlp = KKTNLP(problem, self.options)
            self.functions = self.nlp.functions
            n_g = self.nlp.lbg.size
        self.lbg, self.ubg = row_bounds(self.sizes, n_g)
        self.engine = GraphEngine(problem, self.functions["nlp_check"], self.options.tolerance)
        self._grad = None
        # The scipy pipeline: hover repair of infeasible starts, dual bound and facet values at optima.
        self.sensitivity_engine = SensitivityEngine(problem)
        try:
            sigma_ref = float(np.min(self.sensitivity_engine(problem.evenly_spaced()).sigma))
        except CodesignError:
            sigma_ref = 1.0
        # Duals are NLP variables in units of the hyperplane dual 2 (u_h − u_l) / σ_min² (as the callback's).
        self.dual_scale = 2.0 * (problem.u_max - problem.u_min) / sigma_ref**2
        E = np.zeros((m, nf))
        E[np.repeat(np.arange(m), 2), np.arange(nf)] = 1.0
        self._E, self._bound = E, np.tile([problem.u_min, problem.u_max], m)
        self.setup_seconds = time.perf_counter() - t0

    def build(self, second_order=None):
        n, m, nf = self.sizes
        lbw = np.full(self.n_w, -np.inf)
        ubw = np.full(self.n_w, np.inf)
        lbw[n] = 0.0  # t >= 0
        lo, hi = lbw[n + 1 :].reshape(nf, -1), ubw[n + 1 :].reshape(nf, -1)  # one row per facet
        lo[:, NX : NX + 2 * m] = 0.0  # mu_lo, mu_hi >= 0
        hi[:, NX:] = DUAL_BOX  # dual box (ipopt_epigraph docstring)
        lo[:, NX + 2 * m] = -DUAL_BOX
        return None, None, None, self.lbg, self.ubg, lbw, ubw

    def make_solver(self, name: str, options: dict, second_order: str | None = None):
        lbfgs = options.get("ipopt", {}).get("hessian_approximation") == "limited-memory"
        omitted = second_order == "zero" or self.theta_block == "omitted"
        hessian = None if lbfgs else ("nlp_hess_l_zero" if omitted else "nlp_hess_l")
        if self.path == "c":
            # nlpsol loads nlp_f, nlp_g, nlp_grad_f, nlp_jac_g, nlp_grad, nlp_hess_l from the library.
            opts = dict(options)
            if hessian is not None:
                opts["hess_lag"] = self.functions[hessian]
            solver = ca.nlpsol(name, "ipopt", self.library_info["library"], opts)
        else:
            solver = make_nlpsol(self.functions, self.n_w, name, options, hessian)
        return _ParamSolver(solver, np.array([self.dual_scale]), self.engine)

    def lagrangian_gradient(self, w, lam_g) -> np.ndarray:
        """``∇f + Jᵀλ_g`` at ``w`` (the NLP's ``nlp_grad``): certifies kink moves (:mod:`.ipopt_starts`)."""
        if self._grad is None:
            lib = self.library_info["library"] if self.path == "c" else None
            self._grad = ca.external("nlp_grad", lib) if lib else self.functions["nlp_grad"]
        self.engine.n_evaluations += 1
        return self._grad(w, self.dual_scale, 1.0, lam_g)[2].full().ravel()

    def screen_scores(self, thetas) -> np.ndarray:
        """Margins of start candidates (K × N, rad) from the residual-checked graph, in one mapped call."""
        return self.engine.margins(thetas)

    def hover_slack(self, theta: ca.MX) -> ca.MX:
        """Thrust slacks ``[ū_0 − u_l, u_h − ū_0, …]`` (8N) of the minimum-norm hover thrust, in SX (hover repair)."""
        if getattr(self, "_slack_fn", None) is None:
            model = self.problem.model
            th = model.symbols["theta"]
            M, b = model.expressions["M"], model.expressions["b"]
            ubar = ca.mtimes(M.T, ca.solve(ca.mtimes(M, M.T), b))
            slack = ca.vec(ca.horzcat(ubar - self.problem.u_min, self.problem.u_max - ubar).T)
            self._slack_fn = ca.Function("hover_slack", [th], [slack])
        return self._slack_fn(theta)

    def _front(self, theta):
        """ū, K, P, σ at θ from the graph, or the scipy pipeline when its residuals fail."""
        out = self.functions["kkt_front"](np.asarray(theta, dtype=float))
        vals = dict(
            zip(
                ("margin", "care_residual", "lyapunov_residual", "stability_defect", "hover_residual"),
                (float(v) for v in out[4:]),
            )
        )
        if self.engine.converged(vals):
            return out[0].full().ravel(), out[1].full(), out[2].full(), out[3].full().ravel(), vals["margin"]
        s = self.sensitivity_engine(theta)
        return s.ubar, s.K, s.P, s.sigma, s.margin

    def initial(self, theta0):
        n, m, nf = self.sizes
        try:
            ubar, _K, P, sigma, margin = self._front(theta0)
        except CodesignError as exc:
            return f"start rejected: {exc}"
        if not margin > 0:
            return (
                f"start infeasible for hover: hover thrust outside the rotor limits "
                f"(closed-form margin {margin:.3g} <= 0)"
            )
        nu = 2.0 * (self._bound - self._E.T @ ubar) / np.repeat(sigma, 2) ** 2
        X = -0.5 * P @ (self._E * nu)
        V = np.vstack([X, np.zeros((2 * m, nf)), nu[None, :] / self.dual_scale])
        return np.concatenate([theta0, [0.999 * margin], V.ravel(order="F")])

    def dual_bound(self, w: np.ndarray) -> tuple[float, float]:
        """Certified lower bound ``min_j sqrt(q_j)`` on the scipy pipeline's exact Σ_u, and the duality gap there."""
        fac = facet_solution(w, self.sizes, self.dual_scale)
        return _dual_bound(self.problem, self.sensitivity_engine(self.theta_of(w)), fac, self._E, self._bound)[:2]

    def theta_of(self, w):
        return w[: self.problem.n_modules]

    def t_of(self, w):
        return float(w[self.problem.n_modules])


def _dual_bound(problem, s, fac: dict, E: np.ndarray, bound: np.ndarray):
    """``(sqrt(min_j q_j), duality gap at the binding facet, q (8N))`` with the duals clipped to their bounds."""
    mu_lo, mu_hi = np.clip(fac["mu_lo"], 0.0, None), np.clip(fac["mu_hi"], 0.0, None)
    nu = fac["nu"]
    Sigma = s.K @ s.P
    Lam = mu_lo - mu_hi + E * nu
    quad = np.einsum("aj,ab,bj->j", Lam, Sigma, Lam)
    linear = (s.ubar - problem.u_max) @ mu_hi + (problem.u_min - s.ubar) @ mu_lo + nu * (bound - E.T @ s.ubar)
    q = -0.25 * quad + linear
    j = int(np.argmin(q))
    # Primal objective of the stationarity point x = -½ S2 Kᵀ λ is ¼ λᵀ Σ_u λ; gap = primal − dual.
    return float(np.sqrt(max(q[j], 0.0))), float(0.25 * quad[j] - q[j]), q


def _facet_report(problem, builder: _KKTSymbolicBuilder, w: np.ndarray) -> dict:
    """Facet primals and duals of one optimum, with their QP residuals on the scipy pipeline (JSON-ready)."""
    fac = facet_solution(w, builder.sizes, builder.dual_scale)
    s = builder.sensitivity_engine(builder.theta_of(w))
    bound_value, gap, q = _dual_bound(problem, s, fac, builder._E, builder._bound)
    t = builder.t_of(w)
    Lam = fac["mu_lo"] - fac["mu_hi"] + builder._E * fac["nu"]
    stationarity = 2 * fac["x"] + s.P @ Lam
    return {
        "x": fac["x"].T.tolist(),
        "mu_lo": fac["mu_lo"].T.tolist(),
        "mu_hi": fac["mu_hi"].T.tolist(),
        "nu": fac["nu"].tolist(),
        "q": q.tolist(),
        "t": t,
        "binding_facet": int(np.argmin(q)),
        "dual_bound": bound_value,
        "duality_gap": gap,
        "stationarity_residual": float(np.abs(stationarity).max()),
        "layout": "x[j] (12 states), mu_lo[j], mu_hi[j] (4N rotors) and nu[j] per facet j = 2k + a "
        "(rotor k, a = 0 lower, 1 upper limit); duals unscaled",
    }


def solve(
    problem,
    backend: str = "c",
    codegen_options: CodegenOptions | None = None,
    out_dir: str | Path | None = None,
    agree: int | None = None,
    theta_block: str = "differenced",
    **options,
):
    """Multi-start IPOPT on the symbolic embedded-KKT NLP (module docstring).

    Parameters
    ----------
    backend : str
        ``"casadi"``: the graph on CasADi's virtual machine; any other cost backend:
        generated C, compiled on first use and cached, or interpreted CasADi when no C
        compiler is found.  ``Design.extras["path"]`` says which ran.
    codegen_options : CodegenOptions, optional
        Doubling shift and iteration counts (default: from the evenly spaced layout).
    out_dir : path, optional
        Directory of the generated NLP (default: the cache).
    agree : int or None
        Stop the multi-start search once this many converged starts reached the best
        margin so far (1e-9 relative); ``None`` (default) runs every start.  The starts
        run are in ``extras["starts_run"]`` and a stop is named in ``message``.
    theta_block : {"differenced", "omitted"}
        The θθ block of the Lagrangian's Hessian: forward differences of the exact
        Jacobian (default) or omitted (:data:`THETA_BLOCKS`); ``extras["hessian"]`` says which.
    **options
        As :func:`formulations.ipopt_epigraph.solve_kkt` (``starts``, ``seed``, ``theta0``,
        ``max_iter``, ``ipopt_options``, ``progress``, ``check_backend``).

    Returns
    -------
    Design
        ``extras["path"]``, ``extras["nlp_library"]``, ``extras["fixed_iteration_check"]``,
        ``extras["kkt_dual_bound"]`` and ``extras["kkt_facets"]`` (facet primals, duals,
        dual-function values and residuals of the best start).  When the fixed-iteration
        check fails, the run is repeated with ``ipopt-kkt-callback`` and that design returned.
    """
    from .ipopt_epigraph import solve_kkt
    from .ipopt_nlp import check_agree, check_options
    from .ipopt_symbolic import search_and_check

    # Refuse bad options before generating and compiling anything.
    check_options(options.get("starts", 8), options.get("max_iter"), options.get("ipopt_options"))
    check_agree(agree)
    if theta_block not in THETA_BLOCKS:
        raise ParameterError(f"theta_block must be one of {THETA_BLOCKS}, got {theta_block!r}")
    path = "casadi" if backend == "casadi" else "c"
    builder = _KKTSymbolicBuilder(problem, path, codegen_options, out_dir=out_dir, theta_block=theta_block)

    def facets(design, info):
        w_best = (design.extras.get("ipopt") or {}).pop("w", None)
        if w_best is not None:
            info["kkt_facets"] = _facet_report(problem, builder, w_best)

    hessian = "exact facet and cross blocks; θθ block " + (
        "by forward differences of the exact Jacobian" if theta_block == "differenced" else "omitted"
    )
    return search_and_check(
        "ipopt-kkt",
        "ipopt-kkt-callback",
        problem,
        builder,
        backend,
        agree,
        options,
        {"hessian": hessian},
        lambda: solve_kkt(problem, backend=backend, **options),
        finish=facets,
    )


# --------------------------------------------------------------------------- declared record
def _codegen(problem, options, out_dir, force) -> dict:
    """Generate and compile this formulation's NLP next to the cost (``codegen --formulation``)."""
    return kkt_library(problem, options, out_dir=out_dir, force=force)


SPEC = FormulationSpec(
    name="ipopt-kkt",
    solve=solve,
    summary="multi-start IPOPT with the facet QPs embedded by their KKT conditions, generated C",
    paths={"c": "generated C", "casadi": "interpreted CasADi", "python": "generated C", "qp": "generated C"},
    options=(
        Option("max_iter", INT, None, "IPOPT iterations of each local search (default 500)"),
        Option("ipopt_options", (dict,), None, "IPOPT options merged over the package's"),
        Option("screen", INT, 24, "random candidates screened by margin per start"),
        Option("codegen_options", (CodegenOptions,), None, "doubling shift and iteration counts of the NLP"),
        Option("out_dir", (str, PathLike), None, "directory of the generated NLP (default: the cache)"),
        Option("agree", INT, None, "stop once this many converged starts reach the best margin (None: every start)"),
        Option("theta_block", (str,), "differenced", f"θθ block of the Hessian: {', '.join(THETA_BLOCKS)}"),
    ),
    budget=Budget("max_iter", "IPOPT iterations", "500"),
    bench_backends=("c", "casadi"),
    codegen=_codegen,
    twin="ipopt-kkt-callback",
    bench_variants=({"agree": 4}, {"theta_block": "omitted"}),
    scaling=ScalingRow(
        backend="python",
        cap=16,
        cap_reason="the embedded-KKT NLP grows with the 8N facets' primals and duals: its generated C "
        "built in 26 s at N = 4, 95 s at N = 8 and 450 s at N = 16 (search 129 s) on 2 cores at load 1",
        quick_cap=8,
        quick_cap_reason="bench --quick: its N = 16 row takes about 10 minutes (450 s NLP build, 129 s search "
        "on 2 cores)",
    ),
    plot_style=("#5a8f29", "D"),
)
