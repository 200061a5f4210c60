r"""``ipopt-closed-form``: the reduced epigraph as CasADi functions in generated C, no Python in the loop.

The reduced epigraph of :mod:`.ipopt_epigraph` (maximize ``t`` over the layout θ and
``t``) is written as CasADi functions of ``x = [θ; t]`` (objective, constraints and the
constraint Jacobian, with the signatures ``nlpsol`` loads), generated as one C file,
compiled, cached by the problem's shape (:func:`casadi_codesign.cost.codegen.numbers.shape_hash`,
the numbers are its parameter ``p``) plus this module's format, and loaded back with ``nlpsol("ipopt", <library>)``.  Without a C
compiler (or with ``backend="casadi"``) the same functions run on CasADi's virtual
machine.  The callback formulation ``ipopt-closed-form-callback`` solves the same NLP
with the scipy pipeline and is its independent cross-check.

Constraints
    For every rotor ``k`` and side ``a`` with thrust slack :math:`s_{k,a}(\theta)`
    (:math:`\bar u_k - u_l` or :math:`u_h - \bar u_k`), form ``"sqrt"`` (default, 8N
    rows) :math:`s_{k,a} - t\,\sigma_k \ge 0`, or form ``"squared"`` (16N rows, no root)
    :math:`s_{k,a} \ge 0,\; s_{k,a}^2 - t^2\sigma_k^2 \ge 0,\; t \ge 0`, with
    :math:`\sigma_k^2 = b_k^T S_1 S_2 S_1 b_k / r^4`; either says
    :math:`t \le \min_{k,a} s_{k,a}/\sigma_k`, the closed-form margin.  The keep-out
    rows are those of the callback formulation, in the same graph: module spacing and
    the payload clearance of every (disk, outline edge) pair
    (:func:`.ipopt_nlp.spacing_constraints`,
    :func:`casadi_codesign.vehicle.keepout.keepout_constraints`); the multi-start driver
    screens random starts by margin among
    buildable candidates, as for the callback formulations.  ``"sqrt"`` is the default: half
    the rows, and IPOPT's per-iteration work dominates (panel-a, 16 starts: 340 IPOPT
    iterations in 0.30 s against 534 in 0.73 s for ``"squared"``, same optimum).

Derivatives
    Values come from the structure-preserving doubling and Cayley + Smith series of
    :mod:`casadi_codesign.cost.codegen`.  The constraint Jacobian is written out (class
    :class:`SymbolicNLP`) from the implicit-function theorem on the CARE and the Lyapunov
    equation: per direction θ_i two linear Smith series with the Cayley factors already
    formed, so no derivative is taken through a doubling step; it is exact to the
    doubling's truncation error (the same as the values', checked by residuals).  From
    :data:`.closed_form_adjoint.ADJOINT_FROM` modules on (``jacobian="auto"``) the same
    Jacobian is formed in adjoint form (:mod:`.closed_form_adjoint`: per-module kernels and
    10 adjoint Lyapunov pairs, a graph that grows like N instead of N²; 64 modules on the
    24-gon platform: 3.6 MB of C compiled in about 13 s).  The
    Hessian of the Lagrangian is IPOPT's L-BFGS approximation (default) or, with
    ``hessian="exact"``, exact second derivatives (:mod:`.symbolic_nlp`: two adjoint
    Lyapunov solves instead of N(N+1)/2 second-order pairs), generated into the library
    as ``nlp_hess_l``.  Measured on panel-a, 16 starts, every start run: 140 IPOPT
    iterations against 202 (32 against 41 with the default stop), the same optimizer time
    within 10 % (each iteration evaluates the Hessian),
    and a library twice the size that takes about 2.5× longer to compile (81 s against 34 s
    on a loaded 2-core machine); so L-BFGS is the default.

Multi-start
    As the callback formulations (:mod:`.ipopt_starts`), with two differences: no free
    phase (each start is solved boxed in its smooth cell, then moved
    across kinks; a free L-BFGS solve cycles at panel-a's corner optimum until ``max_iter``),
    and every start runs unless ``agree=k`` asks to stop once k converged starts reached the
    best margin (:data:`AGREE`; the status names a stop).  Candidates are screened
    with the NLP's own check function mapped over all of them in one call, and a kink move
    is skipped when the NLP's Lagrangian gradient (``nlp_grad``, the solve's multipliers)
    certifies that the point stays first-order optimal in the neighbouring cell
    (``extras["kink_moves_certified"]``).  Panel-a, 16 starts: 41 IPOPT iterations with the
    default stop, 202 with every start run (1,600 with the earlier capped free phase).

Fixed iterations, checked
    The doubling iteration counts come from the evenly spaced layout
    (:class:`~casadi_codesign.cost.codegen.CodegenOptions`).  Margins seen by the search
    come from the NLP's own graph with its residuals checked (scipy fallback beyond the
    tolerance).  At every start's optimum the margin is recomputed on the scipy path and
    compared with the graph's, whose CARE and Lyapunov residuals are checked too; if any
    start disagrees beyond :data:`CHECK_TOLERANCE`, the whole run is repeated with
    ``ipopt-closed-form-callback`` and that design returned, the failed check recorded in
    ``Design.extras["fixed_iteration_check"]`` and ``Design.status``.
"""

from __future__ import annotations

import time
from os import PathLike
from pathlib import Path

import casadi as ca
import numpy as np

from casadi_codesign.cost.codegen import background as cg_background
from casadi_codesign.cost.codegen import runtime as cg_runtime
from casadi_codesign.cost.codegen.numbers import number_vector
from casadi_codesign.cost.codegen.symbolic import CodegenOptions
from casadi_codesign.errors import ParameterError

from .generated_nlp import CHECK_TOLERANCE, PATHS, GeneratedNlpBuilder, GraphEngine, search_and_check
from .nlp_builder import NlpBounds
from .nlp_library import NLP_FORMAT, nlp_compiler_flags, nlp_library
from .spec import INT, Budget, FormulationSpec, Option, ScalingRow
from .symbolic_nlp import HESSIANS, JACOBIANS, ROW_FORMS, SymbolicNLP, build_closed_form_nlp

__all__ = [
    "AGREE",
    "CHECK_TOLERANCE",
    "HESSIANS",
    "JACOBIANS",
    "JACOBIAN_TEXT",
    "NLP_FORMAT",
    "PATHS",
    "ROW_FORMS",
    "SymbolicBuilder",
    "SymbolicNLP",
    "build_closed_form_nlp",
    "nlp_compiler_flags",
    "nlp_library",
    "solve",
]

#: Default of ``agree`` (:func:`solve`): every start runs.  A search stopped once 4 converged
#: starts reached the best margin (the earlier default; ``agree=4``) is several times faster on
#: the presets, but the first agreeing starts can share a poorer local optimum: pallet, unit
#: disturbances, 8 starts: stopped after 4 at 0.096967, every start 0.097105 (Nelder–Mead, 8
#: starts: 0.097039); panel-c on the ray mount: 0.222103 against 0.227384.
AGREE = None


#: How each Jacobian form (:func:`.symbolic_nlp.resolve_jacobian`) is described in results.
JACOBIAN_TEXT = {
    "forward": "forward: N directions, two Smith series each",
    "adjoint": "adjoint: 10 adjoint Lyapunov pairs and per-module kernels",
}


class SymbolicBuilder(GeneratedNlpBuilder):
    """Builder of :func:`.ipopt_starts.solve_starts` for the symbolic NLP."""

    name = "ipopt-closed-form"
    # Same IPOPT options as the callback formulation (the monotone barrier update is ~15 % faster
    # on panel-a but reaches a worse local optimum on panel-b).
    ipopt_defaults = {"hessian_approximation": "limited-memory"}
    #: No free phase (:class:`.ipopt_starts.MultiStartSearch`): each start is solved boxed in
    #: its smooth cell, then moved across kinks while that improves the
    #: margin.  Panel-a's optimum sits on the outline's corners, where a free L-BFGS solve
    #: cycles until ``max_iter`` (16 starts: 1,600 iterations with a 60-iteration cap,
    #: 330 without a free phase, both before the kink-move certificate; same optimum on
    #: panel-a, -b, -c).
    free_max_iter = 0

    def __init__(
        self,
        problem,
        path: str,
        options: CodegenOptions | None,
        form: str,
        out_dir: str | Path | None = None,
        hessian: str = "lbfgs",
        jacobian: str = "auto",
    ):
        t0 = time.perf_counter()
        if hessian not in HESSIANS:
            raise ParameterError(f"hessian must be one of {HESSIANS}, got {hessian!r}")
        if hessian == "exact" and form != "sqrt":
            raise ParameterError('the exact Hessian is built for the row form "sqrt" only; use form="sqrt"')
        self.problem = problem
        self.form = form
        self.hessian = hessian
        if hessian == "exact":
            self.ipopt_defaults = {"hessian_approximation": "exact"}
        self.options = (options or cg_runtime.DEFAULT_OPTIONS).resolve(problem)
        # Background mode (the command line's optimize): with nothing cached for this shape, the same NLP
        # runs interpreted now and its library is compiled in a detached process for the next run.
        background = out_dir is None and cg_background.compile_mode() == "background"
        self._load(
            path,
            lambda: nlp_library(
                problem,
                options=self.options,
                form=form,
                out_dir=out_dir,
                hessian=hessian,
                jacobian=jacobian,
                background=background,
            ),
        )
        #: The background build started (or found running) for this shape, or None.
        self.background = None
        if self.path == "c" and self.library_info.get("pending"):
            self.background = self.library_info["background"]
            self.library_info, self.path = None, "casadi"
        if self.path == "c":
            self.jacobian = self.library_info.get("jacobian", "forward")
            loaded = self.external(("nlp_check", "nlp_g"))
            check, n_g = loaded["nlp_check"], loaded["nlp_g"].size1_out(0)
            self.nlp = None
        else:
            self.nlp = SymbolicNLP(
                problem, self.options, form=form, hessian=hessian, jacobian=jacobian, interpreted=True
            )
            check, n_g = self.nlp.check, self.nlp.lbg.size
            self.jacobian = self.nlp.jacobian
        self.n_g = n_g
        # The problem's numbers, passed at every call of the (parametric) NLP: one library per shape.
        self.parameter = number_vector(problem, self.options.shift)
        self.engine = GraphEngine(problem, check, self.options.tolerance, self.parameter)
        self.setup_seconds = time.perf_counter() - t0

    def bounds(self) -> NlpBounds:
        n = self.problem.n_modules
        lbw = np.full(n + 1, -np.inf)
        if self.form == "squared":
            lbw[n] = 0.0
        return NlpBounds(np.zeros(self.n_g), np.full(self.n_g, np.inf), lbw, np.full(n + 1, np.inf))

    def make_solver(self, name: str, options: dict, second_order: str | None = None):
        if self.path == "c":
            solver = ca.nlpsol(name, "ipopt", self.library_info["library"], options)
        else:
            solver = self.nlp.solver(name, options)
        return self.counted(solver)

    def initial(self, theta0):
        m = self.engine(theta0).margin
        t0 = m - 1e-3 * abs(m)
        if self.form == "squared":
            t0 = max(t0, 0.0)
        return np.concatenate([theta0, [t0]])


def solve(
    problem,
    backend: str = "c",
    form: str = "sqrt",
    codegen_options: CodegenOptions | None = None,
    out_dir: str | Path | None = None,
    hessian: str = "lbfgs",
    agree: int | None = AGREE,
    jacobian: str = "auto",
    **options,
):
    """Multi-start IPOPT on the symbolic closed-form epigraph (module docstring).

    Parameters
    ----------
    backend : str
        ``"casadi"``: the graph on CasADi's virtual machine, nothing compiled; any other
        cost backend (``"c"``, ``"python"``, ``"qp"``): generated C, compiled on first use
        (about 10 s) and cached, or interpreted CasADi when no C compiler is found.
        ``Design.extras["path"]`` says which ran.
    form : {"sqrt", "squared"}
        Form of the margin rows (:data:`ROW_FORMS`).
    codegen_options : CodegenOptions, optional
        Doubling shift and iteration counts (default: from the evenly spaced layout).
    out_dir : path, optional
        Directory of the generated NLP (default: the cache).
    hessian : {"lbfgs", "exact"}
        Hessian of the Lagrangian: IPOPT's L-BFGS approximation (default), or exact second
        derivatives (implicit second-order sensitivities with two adjoint Lyapunov solves,
        :mod:`.symbolic_nlp`; ``"sqrt"`` rows only), generated into the same library.
    agree : int or None
        Stop the multi-start search once this many converged starts reached the best
        margin so far (1e-9 relative); ``None`` (default, :data:`AGREE`) runs every start.
        The starts run are in ``extras["starts_run"]`` and a stop is named in ``message``.
    jacobian : {"auto", "forward", "adjoint"}
        Form of the constraint Jacobian (:data:`JACOBIANS`): N forward directions, or 10
        adjoint solves with per-module kernels (:mod:`.closed_form_adjoint`; L-BFGS only),
        whose graph and generated C grow like N; ``"auto"`` (default) takes the adjoint from
        :data:`.closed_form_adjoint.ADJOINT_FROM` modules on.  ``extras["jacobian"]`` says which.
    **options
        As :func:`formulations.ipopt_epigraph.solve_closed_form` (``starts``, ``seed``,
        ``theta0``, ``max_iter``, ``ipopt_options``, ``progress``, ``check_backend``).

    Returns
    -------
    Design
        ``extras["path"]`` (generated C / interpreted CasADi), ``extras["nlp_library"]``
        (hash, reused, generate and compile seconds), ``extras["fixed_iteration_check"]``.
        When the check fails at some start's optimum, the run is repeated with
        ``ipopt-closed-form-callback`` (scipy pipeline, exact derivatives) and that
        design is returned, with the failed check kept in its extras.
    """
    from .ipopt_epigraph import solve_closed_form
    from .ipopt_nlp import check_agree

    check_agree(agree)
    path = "casadi" if backend == "casadi" else "c"
    builder = SymbolicBuilder(problem, path, codegen_options, form, out_dir=out_dir, hessian=hessian, jacobian=jacobian)
    return search_and_check(
        problem,
        builder,
        name="ipopt-closed-form",
        fallback_name="ipopt-closed-form-callback",
        fallback_solve=lambda: solve_closed_form(problem, backend=backend, **options),
        backend=backend,
        agree=agree,
        options=options,
        info={
            **({} if builder.background is None else {"background_compile": builder.background}),
            "hessian": "exact (implicit second derivatives)" if hessian == "exact" else "L-BFGS (limited-memory)",
            "jacobian": JACOBIAN_TEXT[builder.jacobian],
            "row_form": form,
        },
    )


# --------------------------------------------------------------------------- declared record
def _codegen(problem, options, out_dir, force) -> dict:
    """Generate and compile this formulation's NLP next to the cost (``codegen --formulation``)."""
    return nlp_library(problem, formulation="ipopt-closed-form", options=options, out_dir=out_dir, force=force)


def _screen(problem):
    """Margins of many layouts on this formulation's NLP graph (the library its search loads)."""
    return SymbolicBuilder(problem, "c", None, "sqrt").screen_scores


def _build_ahead(problem) -> dict:
    """Start the detached build of the NLP library this formulation's default search loads (nothing when cached)."""
    return nlp_library(problem, formulation="ipopt-closed-form", form="sqrt", background=True)


SPEC = FormulationSpec(
    name="ipopt-closed-form",
    solve=solve,
    summary="multi-start IPOPT on the symbolic closed-form epigraph, generated C (the default)",
    paths={"c": PATHS["c"], "casadi": PATHS["casadi"], "python": PATHS["c"], "qp": PATHS["c"]},
    options=(
        Option("max_iter", INT, None, "IPOPT iterations of each local search (default 500)"),
        Option("ipopt_options", (dict,), None, "IPOPT options merged over the package's"),
        Option("screen", INT, 24, "random candidates screened by margin per start"),
        Option("form", (str,), "sqrt", f"form of the margin rows: {', '.join(ROW_FORMS)}"),
        Option("codegen_options", (CodegenOptions,), None, "doubling shift and iteration counts of the NLP"),
        Option("out_dir", (str, PathLike), None, "directory of the generated NLP (default: the cache)"),
        Option("hessian", (str,), "lbfgs", "Hessian of the Lagrangian: lbfgs (IPOPT's L-BFGS) or exact"),
        Option("agree", INT, AGREE, "stop once this many converged starts reach the best margin (None: every start)"),
        Option("jacobian", (str,), "auto", f"constraint Jacobian: {', '.join(JACOBIANS)}"),
    ),
    budget=Budget("max_iter", "IPOPT iterations", "500"),
    bench_backends=("c", "casadi"),
    supports_hessian=True,
    supports_robust=True,
    compiled_per_shape=True,
    screen=_screen,
    build_ahead=_build_ahead,
    codegen=_codegen,
    twin="ipopt-closed-form-callback",
    bench_variants=({"hessian": "exact"}, {"agree": 4}),
    scaling=ScalingRow(backend="c"),
    plot_style=("#b03a2e", "s"),
)
