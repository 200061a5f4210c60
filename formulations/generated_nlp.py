"""What the generated-NLP formulations share: the graph's margin engine, the builder base and the checked search.

``ipopt-closed-form`` (:mod:`.ipopt_symbolic`) and ``ipopt-kkt`` (:mod:`.ipopt_kkt`) run
:class:`.ipopt_starts.MultiStartSearch` on an NLP generated as C (or interpreted by
CasADi when no compiler is found).  :class:`GraphEngine` gives the search margins from
the NLP's own check function, residual-checked, with the scipy path as fallback;
:class:`GeneratedNlpBuilder` is their builder base (library or interpreted functions,
the Lagrangian gradient of the kink certificate, screening in one mapped call);
:func:`search_and_check` runs the search, checks every start's optimum on the scipy
path (:func:`fixed_iteration_check`) and falls back to the callback twin when that
check fails (:func:`checked_result`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from types import SimpleNamespace

import casadi as ca
import numpy as np

from casadi_codesign.cost.problem import canonical_theta
from casadi_codesign.errors import BackendError, CodesignError
from casadi_codesign.search_status import join_messages

from .nlp_builder import NlpBuilder

__all__ = [
    "CHECK_TOLERANCE",
    "PATHS",
    "CountedSolver",
    "GeneratedNlpBuilder",
    "GraphEngine",
    "checked_result",
    "fixed_iteration_check",
    "search_and_check",
]

#: Largest relative disagreement between the NLP's margin and the scipy path's at an optimum.
CHECK_TOLERANCE = 1e-6

#: How each ``path`` value is described in results.
PATHS = {"c": "generated C", "casadi": "interpreted CasADi"}


class GraphEngine:
    """Margins for the multi-start driver from the NLP's own graph, residual-checked.

    A layout whose doubling residuals exceed the tolerance is re-evaluated on the scipy
    path (counted in :attr:`fallbacks`).
    """

    def __init__(self, problem, check, tolerance: float, parameter: np.ndarray | None = None):
        self.problem = problem
        self._check = check
        #: The value of the check function's parameter ``p`` (the problem's numbers; empty: none).
        self.parameter = np.zeros(0) if parameter is None else np.asarray(parameter, dtype=float)
        self._tol = tolerance
        self.n_evaluations = 0
        self.fallbacks = 0
        self._mapped = None

    def raw(self, theta) -> dict:
        out = self._check(np.r_[np.asarray(theta, dtype=float), 0.0], self.parameter)
        return dict(
            zip(
                ("margin", "care_residual", "lyapunov_residual", "stability_defect", "hover_residual"),
                (float(v) for v in out),
            )
        )

    def converged(self, vals: dict) -> bool:
        tol = self._tol
        return bool(
            vals["care_residual"] <= tol
            and vals["lyapunov_residual"] <= tol
            and vals["stability_defect"] <= tol**0.5
            and vals["hover_residual"] <= 1e-8
            and np.isfinite(vals["margin"])
        )

    def margins(self, thetas) -> np.ndarray:
        """:meth:`__call__`'s margins of many layouts (K × N): the graph mapped over them, one call."""
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        k = thetas.shape[0]
        if k == 0:
            return np.zeros(0)
        if self._mapped is None or self._mapped[0] != k:
            self._mapped = (k, self._check.map(k))
        out = self._mapped[1](np.column_stack([thetas, np.zeros(k)]).T, np.tile(self.parameter[:, None], (1, k)))
        cols = [np.asarray(v.full()).ravel() for v in out]
        names = ("margin", "care_residual", "lyapunov_residual", "stability_defect", "hover_residual")
        margins = cols[0].copy()
        self.n_evaluations += k
        for c in range(k):
            if not self.converged({nm: float(col[c]) for nm, col in zip(names, cols)}):
                self.fallbacks += 1
                try:
                    margins[c] = self.reference_margin(thetas[c])
                except CodesignError:
                    margins[c] = np.nan
        return margins

    def reference_margin(self, theta) -> float:
        """The scipy path's margin at ``theta``: what a layout whose residuals fail the check gets."""
        return self.problem.evaluate(theta, backend="python", wrap=True).margin

    def __call__(self, theta):
        self.n_evaluations += 1
        vals = self.raw(theta)
        if self.converged(vals):
            return SimpleNamespace(margin=vals["margin"])
        self.fallbacks += 1
        return SimpleNamespace(margin=self.reference_margin(theta))


class CountedSolver:
    """An ``nlpsol`` (with its NLP parameter ``p`` fixed, when given) whose evaluations count on the engine."""

    def __init__(self, solver: ca.Function, engine: GraphEngine, p: np.ndarray | None = None):
        self._solver = solver
        self._engine = engine
        self._p = p

    def __call__(self, **kwargs):
        out = self._solver(**kwargs) if self._p is None else self._solver(p=self._p, **kwargs)
        st = self._solver.stats()
        self._engine.n_evaluations += int(st.get("n_call_nlp_g", 0)) + int(st.get("n_call_nlp_jac_g", 0))
        return out

    def stats(self):
        return self._solver.stats()


class GeneratedNlpBuilder(NlpBuilder, abstract=True):
    """A builder whose NLP functions are generated: a compiled library, or the same graph interpreted.

    Subclasses call :meth:`_load` with the function generating the library, load its
    functions (:meth:`external`) or build the interpreted NLP as ``nlp`` (with its
    ``functions``), and set ``engine`` (a :class:`GraphEngine` on the NLP's
    ``nlp_check``) and :attr:`setup_seconds`.
    """

    #: The NLP's parameter ``p`` (empty: none).
    parameter: np.ndarray = np.zeros(0)
    #: Why no C compiler was used (the interpreted graph ran instead), or None.
    no_compiler: str | None = None
    #: Seconds to build or load the NLP (reported apart from the search).
    setup_seconds: float = 0.0

    def _load(self, path: str, generate: Callable[[], dict]) -> None:
        """``path`` ``"c"``: :attr:`library_info` from ``generate()``, or ``path = "casadi"`` without a compiler."""
        self.library_info = None
        self.path = path
        self._grad = None
        if path == "c":
            try:
                self.library_info = generate()
            except BackendError as exc:
                if "no C compiler" not in str(exc):
                    raise
                self.path = "casadi"  # no compiler: the same graph on CasADi's virtual machine
                self.no_compiler = str(exc)

    def external(self, names) -> dict:
        """The library's functions ``names`` (:class:`~casadi_codesign.errors.BackendError` when it does not load)."""
        lib = self.library_info["library"]
        try:
            return {name: ca.external(name, lib) for name in names}
        except RuntimeError as exc:
            raise BackendError(f"cannot load the generated NLP {lib}: {exc}; delete its directory to rebuild") from exc

    def lagrangian_gradient(self, w, lam_g) -> np.ndarray:
        """``∇f + Jᵀλ_g`` at ``w`` (the NLP's ``nlp_grad``; CasADi's sign convention of ``lam_g``)."""
        if self._grad is None:
            if self.path == "c":
                self._grad = ca.external("nlp_grad", self.library_info["library"])
            else:
                self._grad = self.nlp.functions["nlp_grad"]
        self.engine.n_evaluations += 1
        return self._grad(w, self.parameter, 1.0, lam_g)[2].full().ravel()

    def screen_scores(self, thetas) -> np.ndarray:
        """Margins of start candidates (K × N, rad) from the NLP's residual-checked graph, in one mapped call."""
        return self.engine.margins(thetas)

    def counted(self, solver: ca.Function) -> CountedSolver:
        """``solver`` with :attr:`parameter` fixed and its evaluations counted on the engine."""
        return CountedSolver(solver, self.engine, self.parameter if self.parameter.size else None)


def fixed_iteration_check(problem, builder: GeneratedNlpBuilder, design, tolerance: float = CHECK_TOLERANCE) -> dict:
    """Recompute every start's optimum on the scipy path and check the graph's residuals there (module docstring)."""
    rows, seen = [], {}
    worst = {"margin_relative_difference": 0.0, "care_residual": 0.0, "lyapunov_residual": 0.0}
    failed = []
    for i, r in enumerate(design.starts):
        if not np.isfinite(r.margin):
            continue
        key = tuple(np.round(canonical_theta(r.theta), 9))
        if key in seen:
            ok = seen[key]
        else:
            vals = builder.engine.raw(r.theta)
            try:
                ev = problem.evaluate(r.theta, backend="python", wrap=True)
                ref = ev.margin
                rel = abs(vals["margin"] - ref) / max(abs(ref), 1e-12)
            except CodesignError:
                ref, rel = float("nan"), float("inf")
            ok = bool(rel <= tolerance and builder.engine.converged(vals))
            worst["margin_relative_difference"] = max(worst["margin_relative_difference"], rel)
            worst["care_residual"] = max(worst["care_residual"], vals["care_residual"])
            worst["lyapunov_residual"] = max(worst["lyapunov_residual"], vals["lyapunov_residual"])
            seen[key] = ok
            rows.append(
                {
                    "start": i,
                    "margin_nlp": vals["margin"],
                    "margin_scipy": ref,
                    "relative_difference": rel,
                    **{k: vals[k] for k in ("care_residual", "lyapunov_residual", "stability_defect")},
                    "ok": ok,
                }
            )
        if not ok:
            failed.append(i)
    report = {
        "tolerance": tolerance,
        "checked_layouts": len(rows),
        **worst,
        "ok": not failed,
        "resolved_with": None,
        "failed_starts": failed,
        "layouts": rows,
    }
    return report


def search_and_check(
    problem,
    builder: GeneratedNlpBuilder,
    *,
    name: str,
    fallback_name: str,
    fallback_solve: Callable[[], object],
    backend: str,
    agree: int | None,
    options: dict,
    info: dict,
    finish: Callable[[object, dict], None] | None = None,
):
    """The multi-start search of formulation ``name`` on ``builder``, its fixed-iteration check and checked result.

    Runs :func:`.ipopt_starts.solve_starts` on ``builder`` under single-threaded BLAS
    (``options``: the ``solve_starts`` options of the formulation's ``solve``),
    checks the returned optimum (:func:`fixed_iteration_check`), records the path,
    derivatives, build and library in the extras (``info`` adds the formulation's own
    entries; ``finish(design, info)`` may add more) and returns :func:`checked_result`.
    The optimizer time starts after the build (reported apart, ``setup_seconds``).
    """
    from casadi_codesign.threads import single_threaded_blas

    from .ipopt_starts import solve_starts

    t0 = time.perf_counter()
    with single_threaded_blas():
        design = solve_starts(
            name, problem, backend=backend, builder_factory=lambda _p: builder, agree=agree, **options
        )
    t_check = time.perf_counter()
    check = fixed_iteration_check(problem, builder, design)
    check["seconds"] = time.perf_counter() - t_check
    lib = builder.library_info
    info = {
        "path": PATHS[builder.path],
        "derivatives": "implicit-function first derivatives in the graph",
        **info,
        "setup_seconds": builder.setup_seconds,
        "engine_fallbacks": builder.engine.fallbacks,
        "nlp_library": None
        if lib is None
        else {k: lib.get(k) for k in ("hash", "reused", "generate_seconds", "compile_seconds", "library")},
        "fixed_iteration_check": check,
    }
    if finish is not None:
        finish(design, info)
    return checked_result(
        design,
        builder,
        info=info,
        check=check,
        t0=t0,
        name=name,
        fallback_name=fallback_name,
        fallback_solve=fallback_solve,
    )


def checked_result(
    design,
    builder: GeneratedNlpBuilder,
    *,
    info: dict,
    check: dict,
    t0: float,
    name: str,
    fallback_name: str,
    fallback_solve: Callable[[], object],
):
    """``design`` of formulation ``name`` with its ``info`` extras, build time and check time (started at ``t0``).

    When the fixed-iteration ``check`` failed, the design of ``fallback_solve()`` (the
    callback formulation ``fallback_name``) instead, saying so in its message and path.
    """
    if builder.no_compiler:
        info["no_compiler"] = builder.no_compiler
    design.extras.update(info)
    # Building (or loading) the generated NLP is reported apart from the search, as for the cost.
    design.compile_time = builder.setup_seconds
    # Optimizer time as the other formulations count it (the multi-start search, without the
    # final re-evaluation of θ* on the check backend), plus the fixed-iteration check.
    design.wall_time = design.wall_time + check["seconds"]
    if check["ok"]:
        return design
    fallback = fallback_solve()
    check["resolved_with"] = fallback_name
    fallback.extras.update({**info, "path": "python callback (after a failed fixed-iteration check)"})
    fallback.formulation = name
    fallback.message = join_messages(fallback.message, f"fixed-iteration check failed: re-solved with {fallback_name}")
    fallback.wall_time = time.perf_counter() - t0
    fallback.compile_time = builder.setup_seconds
    return fallback
