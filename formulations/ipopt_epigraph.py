r"""Gradient-based formulations: IPOPT on the epigraph of the saturation margin.

Both maximize ``t`` over the layout θ and ``t`` with exact first derivatives of the
pipeline (:class:`casadi_codesign.cost.derivatives.SensitivityCallback`: CasADi AD through
the model, implicit differentiation through the Riccati and Lyapunov equations);
``ipopt-closed-form-callback`` approximates the Hessian by L-BFGS, ``ipopt-kkt`` as below.
(``ipopt-closed-form`` is the same reduced epigraph as one CasADi graph with generated C,
:mod:`formulations.ipopt_symbolic`, cross-checked by this callback version.)  Both keep
modules apart with the
smooth constraints :math:`\|c_i(\theta) - c_j(\theta)\|^2 \ge \text{clearance}^2`
for every pair (module centres ``c`` from ``problem.model.geometry``), and keep every
module disk off the payload with one continuously differentiable constraint per
(disk, outline edge) pair, squared point-to-segment distance ≥ (radius + gap)²
(:func:`casadi_codesign.vehicle.keepout.keepout_constraints`; together they are
equivalent to payload clearance ≥ 0).  They are ordinary constraints of every local
search: with the normal mount one module's allowed angles are the whole circle on a
convex outline and one arc on a concave one (the circle less the angles near a
notch), so no angle is boxed in a keep-out window.

``ipopt-closed-form-callback`` (reduced epigraph)
    :math:`\max t` s.t. :math:`t\,\sigma_k(\theta) \le \bar u_k(\theta) - u_l` and
    :math:`t\,\sigma_k(\theta) \le u_h - \bar u_k(\theta)` for every rotor ``k``: 8N
    smooth constraints whose minimum over ``j`` is the closed-form margin
    (:mod:`casadi_codesign.cost.margin`).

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
    Start 0 is the evenly spaced layout (or ``theta0``); every further start is the
    best of ``screen`` (24) seeded uniform draws carried onto the angles where each
    module clears the payload and the modules already placed, scored by the margin.  Every start's IPOPT
    ``return_status`` is recorded; only ``Solve_Succeeded`` /
    ``Solved_To_Acceptable_Level`` starts count.  When none converges, the best
    buildable point is returned with a ``RuntimeWarning`` and ``Design.message`` naming
    the statuses; when no start reached a buildable point, the best one is returned
    with status ``infeasible`` (:func:`casadi_codesign.cost.design.buildable_status`);
    when not even one can hover, :class:`~casadi_codesign.errors.SolverError` is raised.
    A start that ends with ``Maximum_Iterations_Exceeded`` (or a time limit) is
    ``budget_stopped``, and the status is then ``budget-stopped``.
"""

from __future__ import annotations

from collections.abc import Callable

from casadi_codesign.cost.design import Design
from casadi_codesign.cost.problem import Problem
from casadi_codesign.threads import single_threaded_blas

from .ipopt_nlp import DUAL_BOX, IPOPT_OPTIONS, SUCCESS_STATUSES
from .ipopt_starts import solve_starts
from .spec import INT, Budget, FormulationSpec, Option, ScalingRow

__all__ = ["solve_closed_form", "solve_kkt", "SUCCESS_STATUSES", "IPOPT_OPTIONS", "DUAL_BOX"]


def _solve(kind: str, problem: Problem, **options) -> Design:
    with single_threaded_blas():
        return solve_starts(kind, problem, **options)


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
    return _solve("ipopt-kkt-callback", problem, **options)


# --------------------------------------------------------------------------- declared records
#: Options of both callback formulations (:func:`.ipopt_starts.solve_starts`) besides the common ones.
_OPTIONS = (
    Option("max_iter", INT, None, "IPOPT iterations of each local search (default 500)"),
    Option("ipopt_options", (dict,), None, "IPOPT options merged over IPOPT_OPTIONS"),
    Option("screen", INT, 24, "random candidates screened by margin per start"),
    Option("agree", INT, None, "stop once this many converged starts reach the best margin (None: every start)"),
    Option("builder_factory", (Callable,), None, "builder_factory(problem) -> NLP builder instead of the registered"),
)
#: Every cost backend is accepted and recorded; the NLP always evaluates the scipy pipeline.
_PATHS = {b: "python callback" for b in ("python", "c", "casadi", "qp")}

SPEC_CLOSED_FORM = FormulationSpec(
    name="ipopt-closed-form-callback",
    solve=solve_closed_form,
    summary="multi-start IPOPT on the closed-form epigraph, scipy pipeline in Python callbacks",
    paths=_PATHS,
    options=_OPTIONS,
    budget=Budget("max_iter", "IPOPT iterations", "500"),
    bench_backends=("python",),
    supports_robust=True,
    twin="ipopt-closed-form",
    scaling=ScalingRow(
        backend="python",
        cap=8,
        cap_reason="a 144 x 144 Kronecker LU in Python per layout plus N sensitivities: "
        "36 s at N = 4 with 2 starts on a loaded machine, growing faster than N",
    ),
    plot_style=("#7d5ba6", "^"),
    default_backend="python",
)
SPEC_KKT = FormulationSpec(
    name="ipopt-kkt-callback",
    solve=solve_kkt,
    summary="multi-start IPOPT with the facet QPs embedded by stationarity and weak duality, Python callbacks",
    paths=_PATHS,
    options=_OPTIONS,
    budget=Budget("max_iter", "IPOPT iterations", "500"),
    bench_backends=("python",),
    twin="ipopt-kkt",
    slow_in_bench=True,
    default_backend="python",
)
