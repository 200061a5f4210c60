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
from casadi_codesign.cost.codegen.numbers import number_vector
from casadi_codesign.cost.codegen.symbolic import CodegenOptions
from casadi_codesign.cost.derivatives import SensitivityEngine
from casadi_codesign.errors import CodesignError, ParameterError
from casadi_codesign.vehicle.rigid_body import NX

from .generated_nlp import GeneratedNlpBuilder, GraphEngine, search_and_check
from .ipopt_nlp import BUILDERS, DUAL_BOX
from .kkt_facets import FacetBound, dual_bound, dual_scale, facet_matrix, hyperplane_start
from .nlp_builder import DualBound, NlpBounds, StartRejected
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


class _KKTSymbolicBuilder(GeneratedNlpBuilder):
    """Builder of :func:`.ipopt_starts.solve_starts` for the generated KKT NLP (options as ``ipopt-kkt-callback``)."""

    name = "ipopt-kkt"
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
        self.nlp = None
        self._load(path, lambda: kkt_library(problem, self.options, out_dir=out_dir))
        if self.path == "c":
            self.functions = self.external(
                ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l", "nlp_hess_l_zero", "nlp_check", "kkt_front")
            )
            n_g = self.functions["nlp_g"].size1_out(0)
        else:
            self.nlp = KKTNLP(problem, self.options)
            self.functions = self.nlp.functions
            n_g = self.nlp.lbg.size
        self.lbg, self.ubg = row_bounds(self.sizes, n_g)
        #: The problem's numbers (the parametric library's p after the dual scale; one library per shape).
        self.numbers = number_vector(problem, self.options.shift)
        self.engine = GraphEngine(problem, self.functions["nlp_check"], self.options.tolerance, self.numbers)
        # The scipy pipeline: hover repair of infeasible starts, dual bound and facet values at optima.
        self.sensitivity_engine = SensitivityEngine(problem)
        # Duals are NLP variables in units of the hyperplane dual 2 (u_h − u_l) / σ_min² (as the callback's).
        self.dual_scale = dual_scale(problem, self.sensitivity_engine)
        self.parameter = np.r_[self.dual_scale, self.numbers]
        self._slack_fn = None
        self.setup_seconds = time.perf_counter() - t0

    def bounds(self) -> NlpBounds:
        n, m, nf = self.sizes
        lbw = np.full(self.n_w, -np.inf)
        ubw = np.full(self.n_w, np.inf)
        lbw[n] = 0.0  # t >= 0
        lo, hi = lbw[n + 1 :].reshape(nf, -1), ubw[n + 1 :].reshape(nf, -1)  # one row per facet
        lo[:, NX : NX + 2 * m] = 0.0  # mu_lo, mu_hi >= 0
        hi[:, NX:] = DUAL_BOX  # dual box (ipopt_epigraph docstring)
        lo[:, NX + 2 * m] = -DUAL_BOX
        return NlpBounds(self.lbg, self.ubg, lbw, ubw)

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
        return self.counted(solver)

    def hover_slack(self, theta: ca.MX) -> ca.MX:
        """Thrust slacks ``[ū_0 − u_l, u_h − ū_0, …]`` (8N) of the minimum-norm hover thrust, in SX (hover repair)."""
        if self._slack_fn is None:
            model = self.problem.model
            th = model.symbols["theta"]
            M, b = model.expressions["M"], model.expressions["b"]
            ubar = ca.mtimes(M.T, ca.solve(ca.mtimes(M, M.T), b))
            slack = ca.vec(ca.horzcat(ubar - self.problem.u_min, self.problem.u_max - ubar).T)
            self._slack_fn = ca.Function("hover_slack", [th], [slack])
        return self._slack_fn(theta)

    def hover_slack_values(self, theta) -> np.ndarray:
        """The thrust slacks at ``theta`` on the scipy pipeline (start of the hover repair)."""
        return self.sensitivity_engine(theta).slack

    def _front(self, theta):
        """ū, K, P, σ at θ from the graph, or the scipy pipeline when its residuals fail."""
        out = self.functions["kkt_front"](np.asarray(theta, dtype=float), self.numbers)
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
            raise StartRejected(f"start rejected: {exc}") from exc
        if not margin > 0:
            raise StartRejected(
                f"start infeasible for hover: hover thrust outside the rotor limits "
                f"(closed-form margin {margin:.3g} <= 0)"
            )
        X, nu = hyperplane_start(self.problem, ubar, P, sigma)
        V = np.vstack([X, np.zeros((2 * m, nf)), nu[None, :] / self.dual_scale])
        return np.concatenate([theta0, [0.999 * margin], V.ravel(order="F")])

    def dual_bound(self, w: np.ndarray) -> DualBound:
        """Certified lower bound ``min_j sqrt(q_j)`` on the scipy pipeline's exact Σ_u, and the duality gap there."""
        fb = self.facet_bound(w)
        return DualBound(fb.bound, fb.gap)

    def facet_bound(self, w: np.ndarray) -> FacetBound:
        """:func:`.kkt_facets.dual_bound` of the facet duals in ``w`` on the scipy pipeline at its layout."""
        fac = facet_solution(w, self.sizes, self.dual_scale)
        s = self.sensitivity_engine(self.theta_of(w))
        return dual_bound(self.problem, s, fac["mu_lo"], fac["mu_hi"], fac["nu"])


def _facet_report(problem, builder: _KKTSymbolicBuilder, w: np.ndarray) -> dict:
    """Facet primals and duals of one optimum, with their QP residuals on the scipy pipeline (JSON-ready)."""
    fac = facet_solution(w, builder.sizes, builder.dual_scale)
    s = builder.sensitivity_engine(builder.theta_of(w))
    fb = builder.facet_bound(w)
    bound_value, gap, q = fb.bound, fb.gap, fb.q
    t = builder.t_of(w)
    Lam = fac["mu_lo"] - fac["mu_hi"] + facet_matrix(problem.n_inputs) * fac["nu"]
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
        problem,
        builder,
        name="ipopt-kkt",
        fallback_name="ipopt-kkt-callback",
        fallback_solve=lambda: solve_kkt(problem, backend=backend, **options),
        backend=backend,
        agree=agree,
        options=options,
        info={"hessian": hessian},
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
