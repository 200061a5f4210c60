r"""The robust epigraph of ``ipopt-closed-form`` with the fixed gain, generated: one library per shape.

With the fixed gain (:mod:`casadi_codesign.cost.robust`) a scenario is flown by the gain
designed at the nominal payload, so its margin rows depend on two number vectors
(:func:`casadi_codesign.cost.codegen.numbers.number_vector`): the nominal numbers
:math:`p_0` and the scenario's :math:`p_s`.  :class:`FixedGainRows` writes them as one
CasADi graph of ``x = [θ; t]`` and ``p = [p_0; p_s]`` (``2 × N_NUMBERS``), generated as C
and compiled once per shape (:func:`.nlp_library.nlp_library`, formulation
:data:`FORMULATION`, its own cache key); every scenario of every round is a parameter
vector of it.  The graph (wrench front :func:`~casadi_codesign.cost.codegen.symbolic.wrench_front_sx`,
``B = B_w M``, 12 × 12 everywhere except the 4N columns of ``M``):

* nominal: hover :math:`\bar u = M_0^T (M_0 M_0^T)^{-1} b_0`, Riccati :math:`X` by the
  doubling of :func:`~casadi_codesign.cost.codegen.symbolic.riccati_mx` (shift and
  iteration count of the nominal library), :math:`K = M_0^T B_{w,0}^T X / r^2`;
* scenario: :math:`A_s, B_{w,s}, M_s, B_{d,s}` at its least-norm hover
  :math:`\bar u_s`, :math:`A_f = A_s - B_{w,s} (M_s M_0^T) B_{w,0}^T X / r^2`,
  :math:`x_{ss} = -A_f^{-1} B_{w,s} M_s (\bar u - \bar u_s)` (a pivoted 12 × 12 solve),
  :math:`u_{ss} = \bar u - K x_{ss}`, :math:`S_2` of
  :math:`A_f S_2 + S_2 A_f^T + B_{d,s} B_{d,s}^T = 0` by Cayley + Smith doubling
  (:func:`~casadi_codesign.cost.codegen.symbolic._lyapunov_mx`), and
  :math:`\sigma_k^2 = (K S_2 K^T)_{kk} = m_{0,k}^T B_{w,0}^T X S_2 X B_{w,0} m_{0,k} / r^4`;
* rows (``"sqrt"`` form, 8N, facet order of :attr:`.MarginResult.facet_distances`):
  :math:`(u_{ss,k} - u_l) - t\sigma_k` and :math:`(u_h - u_{ss,k}) - t\sigma_k`.

Their Jacobian in ``x`` is CasADi's forward AD through the graph (N + 1 directions).  The
check function outputs the scenario margin (min over facets of slack/σ), the nominal CARE
residual, the scenario's Lyapunov residual and stability defect (the Smith factor's
norm, which tends to 0 if and only if :math:`A_f` is Hurwitz) and the worse of the two
hover residuals; a scenario whose stability defect is 1 or more (the nominal gain does not
stabilise it: the closed loop is not certified) has ``NaN`` rows and margin, which IPOPT
treats as an evaluation error and steps back from, and margins seen by the search are residual-checked,
with the scipy path (:func:`casadi_codesign.cost.robust.fixed_gain_scenario`, ``-inf`` when
unstable) as fallback.

:func:`solve_fixed_gain_round` runs one exchange round on these rows (keep-out rows from the
nominal library, as :mod:`.robust_generated`), recomputes every scenario's margin at the
optimum on the scipy path, and repeats the round on the callback epigraph
(:func:`.robust_ipopt.solve_round`) when they disagree beyond :data:`.generated_nlp.CHECK_TOLERANCE`.
When the library is not compiled yet (a background build under way, or no compiler), the
same functions run interpreted (``path`` "interpreted CasADi").  The model must have the
wrench structure (:func:`~casadi_codesign.cost.codegen.symbolic.wrench_front_sx`); one that
does not keeps the callback round.
"""

from __future__ import annotations

import sys
import time

import casadi as ca
import numpy as np

from casadi_codesign.cost.codegen import background as cg_background
from casadi_codesign.cost.codegen import runtime as cg_runtime
from casadi_codesign.cost.codegen import symbolic as cg_sym
from casadi_codesign.cost.codegen.numbers import N_NUMBERS, Numbers, graph_numbers, number_vector, shape_hash
from casadi_codesign.cost.codegen.symbolic import CodegenOptions
from casadi_codesign.cost.robust import scenario_problem
from casadi_codesign.errors import CodesignError
from casadi_codesign.threads import single_threaded_blas

from .generated_nlp import CHECK_TOLERANCE, PATHS, CountedSolver, GeneratedNlpBuilder, GraphEngine
from .nlp_builder import NlpBounds, epigraph_start
from .nlp_library import nlp_key, nlp_library
from .robust_generated import _LeastGraphMargin, _RobustRows
from .symbolic_nlp import interpreted_kernels

__all__ = [
    "FIXED_GAIN_FORMAT",
    "FORMULATION",
    "FixedGainEngine",
    "FixedGainRobustEpigraph",
    "FixedGainRows",
    "fixed_gain_key",
    "fixed_gain_library",
    "has_wrench_structure",
    "solve_fixed_gain_round",
]

#: The formulation name of the fixed-gain scenario library (its cache key and file stem).
FORMULATION = "ipopt-closed-form-fixed-gain"
#: Format of the library's functions (part of its cache key: bump when they change meaning).
FIXED_GAIN_FORMAT = 1
#: The module whose ``__main__`` builds the library in the background.
_BACKGROUND_MODULE = "casadi_codesign.formulations.robust_fixed_generated"
#: Names of the check function's outputs (those of :class:`.generated_nlp.GraphEngine`).
CHECK_OUTPUTS = ("margin", "care_residual", "lyapunov_residual", "stability_defect", "hover_residual")


def _solve_kernel() -> ca.Function:
    """``(A, v) → A⁻¹ v`` for a 12 × 12 ``A`` and a vector (SX, CasADi's QR: ``A_f`` may have zero diagonal entries)."""
    a = ca.SX.sym("a", cg_sym.NX, cg_sym.NX)
    v = ca.SX.sym("v", cg_sym.NX)
    return ca.Function("k_solve_vec", [a, v], [ca.solve(a, v)])


class FixedGainRows:
    """The fixed-gain scenario rows of one shape as CasADi functions (module docstring).

    Attributes
    ----------
    functions : dict of casadi.Function
        ``fixed_gain_g`` ``(x, p) → g`` (8N), ``fixed_gain_jac_g`` ``(x, p) → (g, jac_g_x)``,
        ``fixed_gain_check`` ``(x, p) →`` :data:`CHECK_OUTPUTS` and ``fixed_gain_values``
        ``(x, p) → (u_ss, sigma, x_ss, facet_distances, equilibrium_residual)``, with
        ``x = [θ (rad); t]`` and ``p = [p_0; p_s]``.
    options : CodegenOptions
        The resolved doubling options (those of the nominal library).

    ``None`` from :meth:`build` when the model has no wrench structure.
    """

    def __init__(self, problem, options: CodegenOptions, interpreted: bool = False, front=None):
        t0 = time.perf_counter()
        self.options = opts = options.resolve(problem)
        n = problem.n_modules
        k = interpreted_kernels() if interpreted else cg_sym.kernels()
        if front is None:
            front = cg_sym.wrench_front_sx(problem, numbers=Numbers.symbols(ca.SX))
        if front is None:
            raise CodesignError("the model has no wrench structure (B = B_w M): no generated fixed-gain rows")
        solve_vec = _solve_kernel()
        x = ca.MX.sym("x", n + 1)
        p = ca.MX.sym("p", 2 * N_NUMBERS)
        theta, t = x[:n], x[n]
        p0, ps = p[:N_NUMBERS], p[N_NUMBERS:]
        Q, r, u_min, u_max, gamma0 = graph_numbers(problem, opts.shift, Numbers(p0))
        gamma_s = Numbers(ps).shift
        A0, G0, _Bd0, Bw0, M0, ubar, hover0 = front(theta, p0)
        X, care = cg_sym.riccati_mx(k, A0, G0, Q, gamma0, opts.riccati_iterations)
        As, _Gs, Bds, Bws, Ms, ubar_s, hover_s = front(theta, ps)
        L = ca.mtimes(Bw0.T, X) / r**2  # 4 × 12: K = M0ᵀ L
        Af = As - ca.mtimes([Bws, ca.mtimes(Ms, M0.T), L])
        w = ca.mtimes(Ms, ubar - ubar_s)  # 4: M_s (ū − ū_s)
        x_ss = -solve_vec(Af, ca.mtimes(Bws, w))
        u_ss = ubar - ca.mtimes(M0.T, ca.mtimes(L, x_ss))
        C = ca.mtimes(Bds, Bds.T)
        S2, lyap, stability = cg_sym._lyapunov_mx(k, Af, C, gamma_s, opts.lyapunov_iterations)
        P = k["sym_mtm"](X, k["mm"](S2, X)) / r**4
        P_columns = cg_sym.symmetrized(ca.mtimes([Bw0.T, P, Bw0]))
        dist, margin, _, sigma = cg_sym._margin_mx(problem, P_columns, X, Bds, M0, u_ss, u_min, u_max)
        slack = ca.vec(ca.horzcat(u_ss - u_min, u_max - u_ss).T)
        sigma_rows = ca.vec(ca.horzcat(sigma, sigma).T)
        # Not certified stable (‖Φ‖ ≥ 1: the nominal gain does not stabilise the scenario, or too
        # slowly for the fixed iterations): NaN rows, an evaluation error for IPOPT.
        guard = ca.if_else(stability < 1, 0, np.nan)
        g = slack - t * sigma_rows + guard
        margin, dist = margin + guard, dist + guard
        J = ca.jacobian(g, x)
        hover = ca.fmax(hover0, hover_s)
        eq = cg_sym.frobenius(ca.mtimes(Ms, u_ss - ubar_s)) / cg_sym.frobenius(ca.mtimes(Ms, ubar_s))
        xp, xpn = [x, p], ["x", "p"]
        self.functions = {
            "fixed_gain_g": ca.Function("fixed_gain_g", xp, [g], xpn, ["g"]),
            "fixed_gain_jac_g": ca.Function("fixed_gain_jac_g", xp, [g, J], xpn, ["g", "jac_g_x"]),
            "fixed_gain_check": ca.Function(
                "fixed_gain_check", xp, [margin, care, lyap, stability, hover], xpn, list(CHECK_OUTPUTS)
            ),
            "fixed_gain_values": ca.Function(
                "fixed_gain_values",
                xp,
                [u_ss, sigma, x_ss, dist, eq],
                xpn,
                ["u_ss", "sigma", "x_ss", "facet_distances", "equilibrium_residual"],
            ),
        }
        self.n_modules = n
        self.build_seconds = time.perf_counter() - t0

    @staticmethod
    def build(problem, options: CodegenOptions, interpreted: bool = False) -> FixedGainRows | None:
        """:class:`FixedGainRows` of ``problem``'s shape, or ``None`` when its model has no wrench structure."""
        front = cg_sym.wrench_front_sx(problem, numbers=Numbers.symbols(ca.SX))
        if front is None:
            return None
        return FixedGainRows(problem, options, interpreted=interpreted, front=front)


#: Whether a shape's model has the wrench structure, by :func:`~casadi_codesign.cost.codegen.numbers.shape_hash`.
_STRUCTURED: dict[str, bool] = {}


def has_wrench_structure(problem, options: CodegenOptions) -> bool:
    """Whether ``problem``'s model has the wrench front the rows are built on (checked once per shape)."""
    key = shape_hash(problem, options.resolve(problem))
    if key not in _STRUCTURED:
        _STRUCTURED[key] = cg_sym.wrench_front_sx(problem, numbers=Numbers.symbols(ca.SX)) is not None
    return _STRUCTURED[key]


def _build_for_library(problem, options):
    rows = FixedGainRows.build(problem, options)
    if rows is None:
        raise CodesignError("the model has no wrench structure (B = B_w M): no generated fixed-gain rows")
    return rows


def fixed_gain_key(problem, options: CodegenOptions) -> str:
    """The cache key of the fixed-gain library of ``problem``'s shape (:func:`.nlp_library.nlp_key`)."""
    return nlp_key(problem, options.resolve(problem), FORMULATION, "sqrt", build_format=FIXED_GAIN_FORMAT)


def fixed_gain_library(problem, options: CodegenOptions, background: bool = False, force: bool = False) -> dict:
    """The compiled fixed-gain rows of ``problem``'s shape (:func:`.nlp_library.nlp_library`'s metadata).

    Keyed by the shape and :data:`FORMULATION`; ``background``: when nothing is cached, start
    the build in a detached process and return ``{"pending": True, ...}`` at once.
    """
    return nlp_library(
        problem,
        formulation=FORMULATION,
        options=options,
        build=_build_for_library,
        background=background,
        background_module=_BACKGROUND_MODULE,
        build_format=FIXED_GAIN_FORMAT,
        force=force,
    )


def build_request(request: dict) -> dict:
    """Build the library of a background build request (:func:`fixed_gain_library` with ``background=True``)."""
    from casadi_codesign.design_file import rebuild_problem

    problem = rebuild_problem(request["problem"], where="background build request")
    opts = dict(request["options"])
    options = CodegenOptions(**{**opts, "compiler_flags": tuple(opts["compiler_flags"])})
    return fixed_gain_library(problem, options)


class FixedGainEngine(GraphEngine):
    """:class:`.generated_nlp.GraphEngine` of one fixed-gain scenario: its fallback is the scipy fixed-gain margin."""

    def __init__(self, evaluator, scenario, check, tolerance, parameter):
        super().__init__(evaluator.problem, check, tolerance, parameter)
        self.evaluator, self.scenario = evaluator, scenario

    def reference_margin(self, theta) -> float:
        try:
            return float(self.evaluator.evaluate(theta, self.scenario).margin)
        except CodesignError:
            return -np.inf


class FixedGainRobustEpigraph(GeneratedNlpBuilder):
    """Builder of :func:`.ipopt_starts.solve_starts` for the fixed-gain robust epigraph over ``scenarios``.

    ``path`` ``"c"``: the compiled library, or the same functions interpreted while it is built
    in the background (or without a compiler); ``"casadi"``: interpreted.  Raises :class:`~casadi_codesign.errors.CodesignError`
    when the model has no wrench structure.
    """

    name = "ipopt-closed-form"
    ipopt_defaults = {"hessian_approximation": "limited-memory"}
    free_max_iter = 0  # as the nominal formulation: boxed smooth-cell solves, then kink moves

    def __init__(self, problem, evaluator, scenarios, path: str = "c", codegen_options=None):
        from .ipopt_symbolic import SymbolicBuilder

        t0 = time.perf_counter()
        self.problem = problem
        self.evaluator = evaluator
        if not has_wrench_structure(problem, codegen_options or cg_runtime.DEFAULT_OPTIONS):
            raise CodesignError("the model has no wrench structure (B = B_w M): no generated fixed-gain rows")
        nominal = SymbolicBuilder(problem, path, codegen_options, "sqrt")  # keep-out rows; compiled once per shape
        self.nominal = nominal
        self.options = nominal.options
        self.scenarios = list(scenarios)
        self.background = None
        self.library_info = None
        self.path = path
        self.no_compiler = nominal.no_compiler
        if nominal.no_compiler:
            self.path = "casadi"
        if self.path == "c":
            # Its own library (keyed by the shape and FORMULATION), built in the background like the
            # nominal one in background mode: meanwhile the same functions run interpreted.
            background = cg_background.compile_mode() == "background"
            self._load("c", lambda: fixed_gain_library(problem, self.options, background=background))
            if self.path == "c" and self.library_info.get("pending"):
                self.background = self.library_info["background"]
                self.library_info, self.path = None, "casadi"
        if self.path == "c":
            fns = self.external(("fixed_gain_g", "fixed_gain_jac_g", "fixed_gain_check"))
            self.rows = None
        else:
            self.rows = FixedGainRows.build(problem, self.options, interpreted=True)
            if self.rows is None:
                raise CodesignError("the model has no wrench structure (B = B_w M): no generated fixed-gain rows")
            fns = self.rows.functions
        self.values = None if self.rows is None else self.rows.functions["fixed_gain_values"]
        if nominal.path == "c":
            keep = nominal.external(("nlp_g", "nlp_jac_g"))
        else:
            keep = nominal.nlp.functions
        p0 = number_vector(problem, self.options.shift)
        columns = [
            np.concatenate([p0, number_vector(scenario_problem(problem, sc), self.options.shift)])
            for sc in self.scenarios
        ]
        self.columns = columns
        tol = self.options.tolerance
        self.engine = _LeastGraphMargin(
            [FixedGainEngine(evaluator, sc, fns["fixed_gain_check"], tol, c) for sc, c in zip(self.scenarios, columns)]
        )
        n = problem.n_modules
        m = 8 * n
        x = ca.MX.sym("x", n + 1)
        P = ca.MX.sym("p", 2 * N_NUMBERS * len(columns))
        rows, jac_rows, values = [], [], []
        for s in range(len(columns)):
            p_s = P[s * 2 * N_NUMBERS : (s + 1) * 2 * N_NUMBERS]
            g_s, J_s = fns["fixed_gain_jac_g"](x, p_s)
            rows.append(g_s)
            jac_rows.append(J_s)
            values.append(fns["fixed_gain_g"](x, p_s))
        P0 = P[:N_NUMBERS]
        keep_g = keep["nlp_g"](x, P0)[m:]
        g_keep, J_keep = keep["nlp_jac_g"](x, P0)
        self._g = ca.Function("robust_fixed_g", [x, P], [ca.vertcat(*values, keep_g)])
        self._jac = ca.Function(
            "robust_fixed_jac_g",
            [x, P],
            [ca.vertcat(*rows, g_keep[m:]), ca.vertcat(*jac_rows, J_keep[m:, :])],
            ["x", "p"],
            ["g", "jac_g_x"],
        )
        self.parameter = np.concatenate(columns)
        self.n_g = self._g.size1_out(0)
        self._rows = _RobustRows(self._g, self._jac, self.parameter, n + 1)
        self.setup_seconds = time.perf_counter() - t0

    def bounds(self) -> NlpBounds:
        n = self.problem.n_modules
        return NlpBounds(np.zeros(self.n_g), np.full(self.n_g, np.inf), np.full(n + 1, -np.inf), np.full(n + 1, np.inf))

    def make_solver(self, name: str, options: dict, second_order: str | None = None):
        n = self.problem.n_modules
        x = ca.MX.sym("x", n + 1)
        solver = ca.nlpsol(name, "ipopt", {"x": x, "f": -x[n], "g": self._rows(x)}, options)
        return CountedSolver(solver, self.engine)

    def initial(self, theta0):
        return epigraph_start(self.engine, theta0)

    def lagrangian_gradient(self, w, lam_g) -> np.ndarray:
        """``∇f + Jᵀλ_g`` of the robust epigraph at ``w``."""
        J = self._jac(w, self.parameter)[1].full()
        self.engine.n_evaluations += 1
        return np.r_[np.zeros(self.problem.n_modules), -1.0] + J.T @ np.asarray(lam_g, dtype=float)

    def scenario_check(self, theta, tolerance: float = CHECK_TOLERANCE) -> dict:
        """Every scenario's graph margin at ``theta`` against its scipy fixed-gain margin (the round's check)."""
        worst, ok = 0.0, True
        for engine in self.engine.engines:
            vals = engine.raw(theta)
            ref = engine.reference_margin(theta)
            if np.isfinite(ref):
                rel = abs(vals["margin"] - ref) / max(abs(ref), 1e-12)
                good = engine.converged(vals)
            else:
                # The scipy path finds no margin (unstable): the graph must not certify one.
                rel, good = (0.0, True) if not engine.converged(vals) else (float("inf"), False)
            worst = max(worst, rel)
            ok = ok and rel <= tolerance and good
        return {"tolerance": tolerance, "scenarios": len(self.scenarios), "margin_relative_difference": worst, "ok": ok}


def solve_fixed_gain_round(
    problem, evaluator, scenarios, starts: int = 4, seed: int = 0, theta0=None, max_iter=None, progress=False, path="c"
):
    """One exchange round on the generated fixed-gain robust epigraph (module docstring).

    The callback round (:func:`.robust_ipopt.solve_round`) when the model has no wrench
    structure or the round's scenario check fails.  Returns the round's Design, its score
    the least scenario margin, with ``extras["scenario_set_margin"]``, ``extras["path"]``
    and ``extras["scenario_check"]``.
    """
    from .ipopt_starts import solve_starts
    from .robust_ipopt import solve_round

    def callback(why: str | None, check=None):
        design = solve_round(
            problem, evaluator, scenarios, starts=starts, seed=seed, theta0=theta0, max_iter=max_iter, progress=progress
        )
        if why:
            design.extras["path"] = f"python callback ({why})"
        if check is not None:
            design.extras["scenario_check"] = check
        return design

    try:
        builder = FixedGainRobustEpigraph(problem, evaluator, scenarios, path=path)
    except CodesignError as exc:
        if "wrench structure" not in str(exc):
            raise
        return callback(None)
    with single_threaded_blas():
        design = solve_starts(
            "ipopt-closed-form",
            problem,
            starts=starts,
            seed=seed,
            theta0=theta0,
            max_iter=max_iter,
            progress=progress,
            builder_factory=lambda _problem: builder,
        )
    check = builder.scenario_check(design.theta)
    if not check["ok"]:
        return callback("after a failed scenario check", check)
    design.extras["scenario_set_margin"] = evaluator.min_margin(design.theta, scenarios)
    design.extras["scenario_set_size"] = len(scenarios)
    design.extras["path"] = PATHS[builder.path] + " (one library, scenarios as parameter vectors)"
    design.extras["scenario_check"] = check
    if builder.background is not None:
        design.extras["background_compile"] = builder.background
    design.compile_time = builder.setup_seconds
    return design


if __name__ == "__main__":  # the background build process (casadi_codesign.cost.codegen.background)
    sys.exit(cg_background.run_build(sys.argv[1:], build_request))
