r"""The robust epigraph of ``ipopt-closed-form`` on its generated NLP: every scenario a parameter vector of one library.

This module is the rescheduled gain's; the fixed gain's rounds (the nominal gain flying each
scenario's plant, a graph of the nominal and the scenario's numbers) run on a library of their
own, :mod:`.robust_fixed_generated`, built the same way and checked the same way.

With the rescheduled gain a scenario is the nominal problem of its payload
(:func:`casadi_codesign.cost.robust.scenario_problem`), so its margin rows are the rows
of the parametric closed-form NLP (:class:`.symbolic_nlp.SymbolicNLP`) called with that
payload's numbers (:func:`casadi_codesign.cost.codegen.numbers.number_vector`).  One
exchange round solves

.. math:: \max_{\theta, t}\; t \quad\text{s.t.}\quad s_{s,j}(\theta) - t\,\sigma_{s,k(j)}(\theta) \ge 0
          \;\text{for every facet } j \text{ of every scenario } s, \quad \text{keep-out rows},

whose rows and Jacobian are the library's ``nlp_g`` and ``nlp_jac_g`` evaluated once per
scenario's margin rows (the keep-out rows, which do not depend on the numbers, once, from the
NLP's own per-module kernel: :func:`keepout_block`): the library is
compiled once per shape, and the scenario set of every round reuses it.  Margins seen by
the search are each scenario's residual-checked ``nlp_check`` (:class:`.generated_nlp.GraphEngine`).
At the round's optimum every scenario's margin is recomputed on the scipy path; a
disagreement beyond :data:`.generated_nlp.CHECK_TOLERANCE` repeats the round on the
callback epigraph (:func:`.robust_ipopt.solve_round`).
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import casadi as ca
import numpy as np

from casadi_codesign.cost.codegen.numbers import N_NUMBERS, number_vector
from casadi_codesign.cost.robust import scenario_problem
from casadi_codesign.errors import CodesignError

from .generated_nlp import CHECK_TOLERANCE, PATHS, CountedSolver, GeneratedNlpBuilder, GraphEngine
from .nlp_builder import NlpBounds, epigraph_start

__all__ = [
    "GeneratedRobustEpigraph",
    "LeastGraphMargin",
    "RobustEpigraphBuilder",
    "RobustRows",
    "callback_round",
    "keepout_block",
    "run_round",
    "solve_generated_round",
]


def keepout_block(problem, x):
    """The keep-out rows of the robust epigraph at ``x = [θ; t]`` and their Jacobian in ``x`` (MX).

    The nominal NLP's own rows (:func:`.closed_form_adjoint.keepout_rows`: module spacing and
    payload keep-out, one per-module kernel mapped over the modules; they do not depend on the
    problem's numbers), formed once per call instead of through a whole evaluation of the
    nominal NLP's Jacobian (panel-b: 48 µs against 316 µs).
    """
    from .closed_form_adjoint import keepout_rows

    n = problem.n_modules
    g, J = keepout_rows(problem, x[:n])
    return g, ca.horzcat(J, ca.MX(J.shape[0], 1))


class LeastGraphMargin:
    """``engine(θ).margin`` and ``engine.margins(θs)``: the least scenario margin of the graphs."""

    def __init__(self, engines: list[GraphEngine]):
        self.engines = engines
        self.n_evaluations = 0

    @property
    def fallbacks(self) -> int:
        return sum(e.fallbacks for e in self.engines)

    def __call__(self, theta):
        self.n_evaluations += 1
        return SimpleNamespace(margin=min(e(theta).margin for e in self.engines))

    def margins(self, thetas) -> np.ndarray:
        self.n_evaluations += len(thetas)
        return np.min(np.vstack([e.margins(thetas) for e in self.engines]), axis=0)


class RobustRows(ca.Callback):
    """``x → g`` of the robust epigraph at fixed scenario numbers, its Jacobian the library's ``nlp_jac_g`` per scenario.

    The library's functions carry no derivatives of their own; as a callback with a Jacobian,
    the rows can be differentiated by IPOPT's interface (``nlp_jac_g``, ``nlp_grad``).
    """

    def __init__(self, g: ca.Function, jac: ca.Function, parameter: np.ndarray, n_x: int):
        ca.Callback.__init__(self)
        self._gf, self._jf, self._p, self._n_x = g, jac, ca.DM(parameter), n_x
        self.construct("robust_rows", {})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self._n_x, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self._gf.size1_out(0), 1)

    def eval(self, arg):
        return [self._gf(arg[0], self._p)]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        x = ca.MX.sym("x", self._n_x)
        out = ca.MX.sym("g", ca.Sparsity(self._gf.size1_out(0), 1))
        return ca.Function(name, [x, out], [ca.densify(self._jf(x, self._p)[1])], inames, onames, opts)


class RobustEpigraphBuilder(GeneratedNlpBuilder, abstract=True):
    """What the generated robust epigraphs share: every scenario's rows, then the keep-out rows, as one IPOPT NLP.

    A subclass sets ``problem``, ``parameter`` (every scenario's column of numbers), ``engine``
    (a :class:`LeastGraphMargin`) and ``path``, calls :meth:`_assemble` with the scenario rows,
    and says in :meth:`_compare` how one scenario's graph margin is checked against the scipy path.
    """

    name = "ipopt-closed-form"
    ipopt_defaults = {"hessian_approximation": "limited-memory"}
    free_max_iter = 0  # as the nominal formulation: boxed smooth-cell solves, then kink moves
    #: The build started (or found running) for a library not yet compiled, or None.
    background = None

    def _assemble(self, name: str, x, P, values, rows, jac_rows) -> None:
        """``_g``, ``_jac`` and the rows callback of the epigraph: the scenario rows, then :func:`keepout_block`."""
        g_keep, J_keep = keepout_block(self.problem, x)
        self._g = ca.Function(f"{name}_g", [x, P], [ca.vertcat(*values, g_keep)])
        self._jac = ca.Function(
            f"{name}_jac_g",
            [x, P],
            [ca.vertcat(*rows, g_keep), ca.vertcat(*jac_rows, J_keep)],
            ["x", "p"],
            ["g", "jac_g_x"],
        )
        self.n_g = self._g.size1_out(0)
        self._rows = RobustRows(self._g, self._jac, self.parameter, self.problem.n_modules + 1)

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

    def _compare(self, s: int, engine, vals: dict, theta) -> tuple[float, bool]:
        """``(relative difference, converged)`` of scenario ``s``'s graph values ``vals`` against the scipy path."""
        raise NotImplementedError

    def scenario_check(self, theta, tolerance: float = CHECK_TOLERANCE) -> dict:
        """Every scenario's graph margin at ``theta`` against its scipy margin (the round's check)."""
        worst, ok = 0.0, True
        for s, engine in enumerate(self.engine.engines):
            vals = engine.raw(theta)
            rel, good = self._compare(s, engine, vals, theta)
            worst = max(worst, rel)
            ok = ok and rel <= tolerance and good
        n = len(self.engine.engines)
        return {"tolerance": tolerance, "scenarios": n, "margin_relative_difference": worst, "ok": ok}


def run_round(builder: RobustEpigraphBuilder, problem, evaluator, scenarios, callback, **search) -> object:
    """One exchange round on ``builder``'s generated epigraph, checked; ``callback(why)`` when the check fails.

    ``search``: ``starts``, ``seed``, ``theta0``, ``max_iter``, ``progress``.  The design's extras
    get ``scenario_set_margin`` (scipy), ``scenario_set_size``, ``path``, ``scenario_check`` and, when
    a library's build was started or found running, ``background_compile``.
    """
    from .robust_ipopt import search_round

    design = search_round("ipopt-closed-form", builder, problem, **search)
    check = builder.scenario_check(design.theta)
    if not check["ok"]:
        fallback = callback("after a failed scenario check")
        fallback.extras["scenario_check"] = check
        return fallback
    design.extras["scenario_set_margin"] = evaluator.min_margin(design.theta, scenarios)
    design.extras["scenario_set_size"] = len(scenarios)
    design.extras["path"] = PATHS[builder.path] + " (one library, scenarios as parameter vectors)"
    design.extras["scenario_check"] = check
    if builder.background is not None:
        design.extras["background_compile"] = builder.background
    design.compile_time = builder.setup_seconds
    return design


def callback_round(problem, evaluator, scenarios, **search):
    """``why -> Design``: the round on the callback epigraph (:func:`.robust_ipopt.solve_round`), its path saying why."""
    from .robust_ipopt import solve_round

    def run(why: str):
        design = solve_round(problem, evaluator, scenarios, **search)
        design.extras["path"] = f"python callback ({why})"
        return design

    return run


class GeneratedRobustEpigraph(RobustEpigraphBuilder):
    """Builder of :func:`.ipopt_starts.solve_starts` for the robust epigraph over ``scenarios`` (module docstring)."""

    def __init__(self, problem, scenarios, path: str = "c", codegen_options=None):
        from .ipopt_symbolic import SymbolicBuilder

        t0 = time.perf_counter()
        self.problem = problem
        nominal = SymbolicBuilder(problem, path, codegen_options, "sqrt")  # compiled once per shape
        self.nominal = nominal
        self.options, self.path = nominal.options, nominal.path
        self.library_info, self.no_compiler = nominal.library_info, nominal.no_compiler
        self.scenarios = list(scenarios)
        self.problems = [scenario_problem(problem, sc) for sc in self.scenarios]
        columns = [number_vector(p, self.options.shift) for p in self.problems]
        self.parameter = np.concatenate(columns)
        if self.path == "c":
            fns = self.external(("nlp_g", "nlp_jac_g", "nlp_check"))
        else:
            fns = nominal.nlp.functions
        tol = self.options.tolerance
        self.engine = LeastGraphMargin(
            [GraphEngine(p, fns["nlp_check"], tol, c) for p, c in zip(self.problems, columns)]
        )
        n = problem.n_modules
        m = 8 * n  # margin rows of one scenario ("sqrt" form); the keep-out rows follow them
        x = ca.MX.sym("x", n + 1)
        P = ca.MX.sym("p", N_NUMBERS * len(columns))
        rows, jac_rows, values = [], [], []
        for s in range(len(columns)):
            p_s = P[s * N_NUMBERS : (s + 1) * N_NUMBERS]
            g_s, J_s = fns["nlp_jac_g"](x, p_s)
            rows.append(g_s[:m])
            jac_rows.append(J_s[:m, :])
            values.append(fns["nlp_g"](x, p_s)[:m])
        self._assemble("robust", x, P, values, rows, jac_rows)
        self.setup_seconds = time.perf_counter() - t0

    def _compare(self, s: int, engine, vals: dict, theta) -> tuple[float, bool]:
        try:
            ref = self.problems[s].evaluate(theta, backend="python").margin
        except CodesignError:
            return float("inf"), engine.converged(vals)
        return abs(vals["margin"] - ref) / max(abs(ref), 1e-12), engine.converged(vals)


def solve_generated_round(
    problem, evaluator, scenarios, starts: int = 4, seed: int = 0, theta0=None, max_iter=None, progress=False, path="c"
):
    """One exchange round on the generated robust epigraph (module docstring); the callback round when its check fails.

    Returns the round's Design, its score the least scenario margin, with
    ``extras["scenario_set_margin"]``, ``extras["path"]`` and ``extras["scenario_check"]``.
    """
    search = {"starts": starts, "seed": seed, "theta0": theta0, "max_iter": max_iter, "progress": progress}
    builder = GeneratedRobustEpigraph(problem, scenarios, path=path)
    return run_round(
        builder, problem, evaluator, scenarios, callback_round(problem, evaluator, scenarios, **search), **search
    )
