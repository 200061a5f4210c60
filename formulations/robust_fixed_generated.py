r"""The robust epigraph of ``ipopt-closed-form`` with the fixed gain, generated: one library per shape.

With the fixed gain (:mod:`casadi_codesign.cost.robust`) a scenario is flown by the gain
designed at the nominal payload, so its margin rows depend on two number vectors
(:func:`casadi_codesign.cost.codegen.numbers.number_vector`): the nominal numbers
:math:`p_0` and the scenario's :math:`p_s`.  :class:`FixedGainRows` writes them as one
CasADi graph of ``x = [θ; t]`` and ``p = [p_0; p_s]`` (``2 × N_NUMBERS``), generated as C
and compiled once per shape (:func:`.nlp_library.nlp_library`, formulation
:data:`FORMULATION`, its own cache key); every scenario of every round is a parameter
vector of it.  The graph (the model's commanded ``A, B, B_d`` at the least-norm hover
thrust, :func:`.implicit_care.front_with_jacobians`, so every actuation mode: ``M P``,
``B P``; 12 × 12 everywhere except the 4N columns of ``B``):

* nominal (at :math:`p_0`): hover :math:`\bar u`, Riccati :math:`X` by the doubling of
  :func:`~casadi_codesign.cost.codegen.symbolic.riccati_mx` (shift and iteration count of
  the nominal library), :math:`K = B_0^T X / r^2`;
* scenario (at :math:`p_s`): :math:`A_s, B_s, B_{d,s}` at its least-norm hover
  :math:`\bar u_s`, :math:`A_f = A_s - B_s K`,
  :math:`x_{ss} = -A_f^{-1} B_s (\bar u - \bar u_s)` (:math:`A_f^{-1}` by a QR kernel:
  :math:`A_f` may have zero diagonal entries), :math:`u_{ss} = \bar u - K x_{ss}`,
  :math:`S_2` of :math:`A_f S_2 + S_2 A_f^T + B_{d,s} B_{d,s}^T = 0` by Cayley + Smith
  doubling (shift of :math:`p_s`, the nominal library's iteration count), and
  :math:`\sigma_k^2 = (K S_2 K^T)_{kk} = b_{0,k}^T X S_2 X b_{0,k} / r^4`;
* rows (``"sqrt"`` form, 8N, facet order of :attr:`.MarginResult.facet_distances`):
  :math:`(u_{ss,k} - u_l) - t\sigma_k` and :math:`(u_h - u_{ss,k}) - t\sigma_k`.

Their Jacobian in ``x`` is written out by the implicit-function theorem, one direction
θ_i at a time, with the Cayley factors already formed (no derivative through a doubling
step, as :mod:`.implicit_care` for the nominal NLP): :math:`dX` from the nominal CARE,
:math:`dK = (dB_0^T X + B_0^T dX)/r^2`, :math:`dA_f = dA_s - dB_s K - B_s dK`,
:math:`dx_{ss} = -A_f^{-1}(dB_s(\bar u - \bar u_s) + B_s(d\bar u - d\bar u_s) + dA_f x_{ss})`,
:math:`du_{ss} = d\bar u - dK x_{ss} - K dx_{ss}`, :math:`dS_2` from the scenario's Lyapunov
equation, then :math:`d\sigma_k^2`; the ``t`` column is :math:`-\sigma`.  (CasADi's forward
AD through the doubling gives the same Jacobian, but its C was four times the size, 5.5 MB
against 1.3 MB for panel-b, compiled in 31 s against 9 s at ``-O1``, and ran 2.7 times slower.)

The library holds the graph in two parts: the nominal part ``fixed_gain_nominal`` of
``(θ, p_0)`` (``X``, ``K``, ``ū``, ``B_0``, the CARE and hover residuals, and with them ``dX``,
``dK``, ``dū``, ``dB_0``; ``fixed_gain_nominal_values`` without the derivatives) and the
scenario part ``fixed_gain_scenario_*`` of ``(x, p, nominal part)``; a round's epigraph
evaluates the nominal part once per call and the scenario part per scenario (panel-b, five
scenarios: the nominal part was about 70 % of one scenario's rows and Jacobian).
``fixed_gain_g``, ``fixed_gain_jac_g``, ``fixed_gain_check`` and ``fixed_gain_values`` of
``(x, p)`` compose the two for one scenario.

The check function outputs the scenario margin (min over facets of slack/σ), the nominal
CARE residual, the scenario's Lyapunov residual and stability defect (the norm of the last
Smith factor, which tends to 0 if and only if :math:`A_f` is Hurwitz) and the worse of the
two hover residuals.  A scenario whose stability defect is 1 or more (the nominal gain
does not stabilise it, or too slowly for the fixed iterations: the closed loop is not
certified) has ``NaN`` rows, Jacobian and margin, which IPOPT treats as an evaluation error
and steps back from; margins seen by the search are residual-checked, with the scipy path
(:meth:`~casadi_codesign.cost.robust.ScenarioEvaluator.evaluate`, the
:func:`~casadi_codesign.cost.robust.fixed_gain_scenario` margin, ``-inf`` when unstable)
as fallback.

:func:`solve_fixed_gain_round` runs one exchange round on these rows (keep-out rows as
:mod:`.robust_generated`'s, :func:`.robust_generated.keepout_block`), recomputes every scenario's margin at the
optimum on the scipy path, and repeats the round on the callback epigraph
(:func:`.robust_ipopt.solve_round`) when they disagree beyond :data:`.generated_nlp.CHECK_TOLERANCE`.
From :data:`GENERATED_BELOW` modules on the rounds stay on the callback epigraph.
When the library is not compiled yet, the same functions run interpreted (``path``
"interpreted CasADi") and, in background mode (``optimize``'s default), the library is
built in a detached process for the next command; without a C compiler they run
interpreted too.
"""

from __future__ import annotations

import sys
import time

import casadi as ca
import numpy as np

from casadi_codesign.cost.codegen import background as cg_background
from casadi_codesign.cost.codegen import symbolic as cg_sym
from casadi_codesign.cost.codegen.numbers import N_NUMBERS, Numbers, graph_numbers, number_vector
from casadi_codesign.cost.codegen.symbolic import CodegenOptions
from casadi_codesign.cost.robust import scenario_problem
from casadi_codesign.errors import CodesignError
from casadi_codesign.vehicle.rigid_body import NX

from .closed_form_adjoint import ADJOINT_FROM
from .generated_nlp import GraphEngine
from .implicit_care import front_with_jacobians, smith_series
from .kkt_facets import facet_matrix
from .nlp_library import nlp_key, nlp_library
from .robust_generated import LeastGraphMargin, RobustEpigraphBuilder, callback_round, run_round
from .symbolic_nlp import interpreted_kernels

__all__ = [
    "FIXED_GAIN_FORMAT",
    "FORMULATION",
    "FixedGainEngine",
    "FixedGainRobustEpigraph",
    "FixedGainRows",
    "GENERATED_BELOW",
    "fixed_gain_key",
    "fixed_gain_library",
    "solve_fixed_gain_round",
]

#: The formulation name of the fixed-gain scenario library (its cache key and file stem).
FORMULATION = "ipopt-closed-form-fixed-gain"
#: Format of the library's functions (part of its cache key: bump when they change meaning).
FIXED_GAIN_FORMAT = 3  # 3: the nominal part its own function, shared by the scenarios of a round
#: The module whose ``__main__`` builds the library in the background.
_BACKGROUND_MODULE = "casadi_codesign.formulations.robust_fixed_generated"
#: Below this many modules the rounds run on the generated rows (:data:`.closed_form_adjoint.ADJOINT_FROM`,
#: where the nominal NLP turns to its adjoint form); from it on, on the callback epigraph.  The rows'
#: front writes ``B`` and its θ-Jacobian out, so their C grows quickly with N on many-edged outlines
#: (the 24-gon platform: 3.3 MB at 8 modules, 15.7 MB at 16, 37.8 MB at 32; panel-b's 3: 1.3 MB).
GENERATED_BELOW = ADJOINT_FROM
#: Names of the check function's outputs (those of :class:`.generated_nlp.GraphEngine`).
CHECK_OUTPUTS = ("margin", "care_residual", "lyapunov_residual", "stability_defect", "hover_residual")


def _qr_solve_kernel() -> ca.Function:
    """``(A, B) → A⁻¹ B`` for 12 × 12 ``A`` and ``B`` (SX, CasADi's QR: ``A_f`` may have zero diagonal entries)."""
    a = ca.SX.sym("a", NX, NX)
    b = ca.SX.sym("b", NX, NX)
    return ca.Function("k_solve_qr", [a, b], [ca.solve(a, b)])


#: Names of the nominal part's outputs (:func:`_nominal_part`), inputs of the scenario part.
NOMINAL_VALUES = ("X", "K", "ubar", "B0", "care", "hover")
NOMINAL_DERIVATIVES = ("dX", "dK", "dubar", "dB0")


def _nominal_part(problem, opts, k, fj, theta, p0):
    """The nominal payload's part of the rows (MX), shared by every scenario: values and θ-derivatives.

    ``fj`` is the model's front with its θ-Jacobians (:func:`.implicit_care.front_with_jacobians`),
    one function for both parts, so the generated C holds it once.

    Values: the Riccati solution ``X``, the gain ``K = B0ᵀX/r²``, the hover thrust ``ū``,
    ``B0``, the CARE residual and the hover residual.  Derivatives, one θ direction per block:
    ``dX`` (12 × 12N), ``dK`` (4N × 12N), ``dū`` (4N × N) and ``dB0`` (12·4N × N, column-major).
    """
    n = problem.n_modules
    m = 4 * n
    eye = ca.DM.eye(NX)
    Q, r, _u_min, _u_max, gamma0 = graph_numbers(problem, opts.shift, Numbers(p0))
    r2 = r**2
    A0, G0, B0, ubar, _C0, hover0, JA0, JB0, Ju0, _JC0 = fj(theta, p0)
    # Nominal CARE and gain K = B0ᵀ X / r²; the Cayley factors of its closed loop for dX.
    X, care = cg_sym.riccati_mx(k, A0, G0, Q, gamma0, opts.riccati_iterations)
    Af0 = A0 - k["mm"](G0, X)
    Mg0 = k["solve"](Af0 - gamma0 * eye, eye)
    phis0 = [eye + 2 * gamma0 * Mg0]
    for _ in range(opts.riccati_iterations - 1):
        phis0.append(k["mm"](phis0[-1], phis0[-1]))
    K = ca.mtimes(B0.T, X) / r2  # 4N × 12
    dXs, dKs = [], []
    for i in range(n):
        dA0 = ca.reshape(JA0[:, i], NX, NX)
        dB0 = ca.reshape(JB0[:, i], NX, m)
        dBBt = ca.mtimes(dB0, B0.T)
        dG0 = (dBBt + dBBt.T) / r2
        dAtX = k["mtm"](dA0, X)
        dX = smith_series(k, Mg0, phis0, dAtX + dAtX.T - k["sym_mtm"](X, k["mm"](dG0, X)), gamma0, transpose=True)
        dXs.append(dX)
        dKs.append((ca.mtimes(dB0.T, X) + ca.mtimes(B0.T, dX)) / r2)
    values = {"X": X, "K": K, "ubar": ubar, "B0": B0, "care": care, "hover": hover0}
    derivatives = {"dX": ca.horzcat(*dXs), "dK": ca.horzcat(*dKs), "dubar": Ju0, "dB0": JB0}
    return values, derivatives


def _scenario_part(problem, opts, k, fj, theta, t, p0, ps, nom, dnom=None):
    """Rows, their Jacobian (when ``dnom``), check outputs and values of one scenario (MX), given the nominal part."""
    n = problem.n_modules
    m = 4 * n
    eye = ca.DM.eye(NX)
    _Q, r, u_min, u_max, _gamma0 = graph_numbers(problem, opts.shift, Numbers(p0))
    gamma_s = Numbers(ps).shift
    r4 = r**4
    X, K, ubar, B0 = nom["X"], nom["K"], nom["ubar"], nom["B0"]
    As, _Gs, Bs, ubar_s, Cs, hover_s, JAs, JBs, Jus, JCs = fj(theta, ps)
    # Scenario closed loop, steady state, Lyapunov equation.
    Af = As - ca.mtimes(Bs, K)
    Af_inv = _qr_solve_kernel()(Af, eye)
    du = ubar - ubar_s
    v = ca.mtimes(Bs, du)
    x_ss = -ca.mtimes(Af_inv, v)
    u_ss = ubar - ca.mtimes(K, x_ss)
    Mg = k["solve"](Af - gamma_s * eye, eye)
    phis = [eye + 2 * gamma_s * Mg]
    for _ in range(opts.lyapunov_iterations):
        phis.append(k["mm"](phis[-1], phis[-1]))
    stability = cg_sym.frobenius(phis[opts.lyapunov_iterations])
    lyap_phis = phis[: opts.lyapunov_iterations]
    S2 = smith_series(k, Mg, lyap_phis, Cs, gamma_s, transpose=False)
    AS = k["mm"](Af, S2)
    lyap = cg_sym.frobenius(AS + AS.T + Cs) / (2 * cg_sym.frobenius(AS) + cg_sym.frobenius(Cs))
    S2X = k["mm"](S2, X)
    P = k["sym_mtm"](X, S2X) / r4  # X S2 X / r⁴: Σ_u = B0ᵀ P B0
    sigma2 = ca.sum1(B0 * ca.mtimes(P, B0)).T  # (4N)
    lower, upper = u_ss - u_min, u_max - u_ss
    slack = ca.vec(ca.horzcat(lower, upper).T)
    sigma_rows = ca.sqrt(ca.vec(ca.horzcat(sigma2, sigma2).T))
    rows = slack - t * sigma_rows
    J = None
    if dnom is not None:
        # Implicit first derivatives, one θ direction at a time.
        du_ss, dsig2 = [], []
        for i in range(n):
            dX = dnom["dX"][:, i * NX : (i + 1) * NX]
            dK = dnom["dK"][:, i * NX : (i + 1) * NX]
            dub = dnom["dubar"][:, i]
            dB0 = ca.reshape(dnom["dB0"][:, i], NX, m)
            dAs = ca.reshape(JAs[:, i], NX, NX)
            dBs = ca.reshape(JBs[:, i], NX, m)
            dAf = dAs - ca.mtimes(dBs, K) - ca.mtimes(Bs, dK)
            dv = ca.mtimes(dBs, du) + ca.mtimes(Bs, dub - Jus[:, i])
            dx_ss = -ca.mtimes(Af_inv, dv + ca.mtimes(dAf, x_ss))
            du_ss.append(dub - ca.mtimes(dK, x_ss) - ca.mtimes(K, dx_ss))
            dAS = k["mm"](dAf, S2)
            dS2 = smith_series(k, Mg, lyap_phis, dAS + dAS.T + ca.reshape(JCs[:, i], NX, NX), gamma_s, transpose=False)
            T1 = k["mtm"](dX, S2X)
            dP = (T1 + T1.T + k["sym_mtm"](X, k["mm"](dS2, X))) / r4
            dsig2.append(2 * ca.sum1(B0 * ca.mtimes(P, dB0)).T + ca.sum1(B0 * ca.mtimes(dP, B0)).T)
        du_ss, dsig2 = ca.horzcat(*du_ss), ca.horzcat(*dsig2)  # (4N, N)
        E = facet_matrix(m).T  # facet j -> rotor j // 2
        sign = np.tile([1.0, -1.0], m)[:, None]
        dslack = ca.mtimes(ca.DM(E * sign), du_ss)
        dsig2_rows = ca.mtimes(ca.DM(E), dsig2)
        J = ca.horzcat(dslack - t * dsig2_rows / (2 * sigma_rows), -sigma_rows)
    sigma = ca.sqrt(ca.fmax(sigma2, 0))
    dist = ca.vec(ca.horzcat(lower / sigma, upper / sigma).T)
    hover = ca.fmax(nom["hover"], hover_s)
    return rows, J, ca.mmin(dist), nom["care"], lyap, stability, hover, u_ss, sigma, x_ss, dist


class FixedGainRows:
    """The fixed-gain scenario rows of one shape as CasADi functions (module docstring).

    Attributes
    ----------
    functions : dict of casadi.Function
        ``fixed_gain_g`` ``(x, p) → g`` (8N), ``fixed_gain_jac_g`` ``(x, p) → (g, jac_g_x)``,
        ``fixed_gain_check`` ``(x, p) →`` :data:`CHECK_OUTPUTS` and ``fixed_gain_values``
        ``(x, p) → (u_ss, sigma, x_ss, facet_distances)``, with ``x = [θ (rad); t]`` and
        ``p = [p_0; p_s]``.
    options : CodegenOptions
        The resolved doubling options (those of the nominal library).

    ``interpreted=True`` builds the graph for CasADi's virtual machine
    (:func:`.symbolic_nlp.interpreted_kernels`, the same values).
    """

    def __init__(self, problem, options: CodegenOptions, interpreted: bool = False):
        t0 = time.perf_counter()
        self.options = opts = options.resolve(problem)
        n = problem.n_modules
        k = interpreted_kernels() if interpreted else cg_sym.kernels()
        # The nominal part, a function of (θ, p_0) shared by every scenario of a round.
        th, p0 = ca.MX.sym("theta", n), ca.MX.sym("p0", N_NUMBERS)
        # The model's front and its θ-Jacobians (one function, called at p_0 and at p_s).
        fj = front_with_jacobians(problem, parametric=True)
        nom, dnom = _nominal_part(problem, opts, k, fj, th, p0)
        nominal = ca.Function(
            "fixed_gain_nominal",
            [th, p0],
            [nom[v] for v in NOMINAL_VALUES] + [dnom[v] for v in NOMINAL_DERIVATIVES],
            ["theta", "p0"],
            [*NOMINAL_VALUES, *NOMINAL_DERIVATIVES],
        )
        nominal_values = ca.Function(
            "fixed_gain_nominal_values",
            [th, p0],
            [nom[v] for v in NOMINAL_VALUES],
            ["theta", "p0"],
            list(NOMINAL_VALUES),
        )
        # One scenario's part, the nominal part as inputs.
        x, p = ca.MX.sym("x", n + 1), ca.MX.sym("p", 2 * N_NUMBERS)
        nom_in = {v: ca.MX.sym(v, nominal.sparsity_out(v)) for v in NOMINAL_VALUES}
        dnom_in = {v: ca.MX.sym(v, nominal.sparsity_out(v)) for v in NOMINAL_DERIVATIVES}
        rows, J, margin, care, lyap, stability, hover, u_ss, sigma, x_ss, dist = _scenario_part(
            problem, opts, k, fj, x[:n], x[n], p[:N_NUMBERS], p[N_NUMBERS:], nom_in, dnom_in
        )
        # Not certified stable (‖Φ‖ ≥ 1: the nominal gain does not stabilise the scenario, or too
        # slowly for the fixed iterations): NaN rows and margin, an evaluation error for IPOPT.
        guard = ca.if_else(stability < 1, 0, np.nan)
        ins, names = [x, p, *nom_in.values()], ["x", "p", *NOMINAL_VALUES]
        d_ins, d_names = list(dnom_in.values()), list(NOMINAL_DERIVATIVES)
        value_names = ["u_ss", "sigma", "x_ss", "facet_distances"]
        scenario = {
            "fixed_gain_scenario_g": ca.Function("fixed_gain_scenario_g", ins, [rows + guard], names, ["g"]),
            "fixed_gain_scenario_jac_g": ca.Function(
                "fixed_gain_scenario_jac_g", ins + d_ins, [rows + guard, J + guard], names + d_names, ["g", "jac_g_x"]
            ),
            "fixed_gain_scenario_check": ca.Function(
                "fixed_gain_scenario_check",
                ins,
                [margin + guard, care, lyap, stability, hover],
                names,
                list(CHECK_OUTPUTS),
            ),
            "fixed_gain_scenario_values": ca.Function(
                "fixed_gain_scenario_values", ins, [u_ss, sigma, x_ss, dist + guard], names, value_names
            ),
        }
        # One scenario on its own: (x, p = [p_0; p_s]).
        xp, xpn = [x, p], ["x", "p"]
        nv = nominal_values(x[:n], p[:N_NUMBERS])
        full = nominal(x[:n], p[:N_NUMBERS])
        self.functions = {
            "fixed_gain_nominal": nominal,
            "fixed_gain_nominal_values": nominal_values,
            **scenario,
            "fixed_gain_g": ca.Function("fixed_gain_g", xp, [scenario["fixed_gain_scenario_g"](x, p, *nv)], xpn, ["g"]),
            "fixed_gain_jac_g": ca.Function(
                "fixed_gain_jac_g", xp, list(scenario["fixed_gain_scenario_jac_g"](x, p, *full)), xpn, ["g", "jac_g_x"]
            ),
            "fixed_gain_check": ca.Function(
                "fixed_gain_check", xp, list(scenario["fixed_gain_scenario_check"](x, p, *nv)), xpn, list(CHECK_OUTPUTS)
            ),
            "fixed_gain_values": ca.Function(
                "fixed_gain_values", xp, list(scenario["fixed_gain_scenario_values"](x, p, *nv)), xpn, value_names
            ),
        }
        self.n_modules = n
        self.build_seconds = time.perf_counter() - t0


def _build_for_library(problem, options):
    return FixedGainRows(problem, options)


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


class FixedGainRobustEpigraph(RobustEpigraphBuilder):
    """Builder of :func:`.ipopt_starts.solve_starts` for the fixed-gain robust epigraph over ``scenarios``.

    ``path`` ``"c"``: the compiled library, or the same functions interpreted while it is built
    in the background (or without a compiler); ``"casadi"``: interpreted.
    """

    def __init__(self, problem, evaluator, scenarios, path: str = "c", codegen_options=None):
        from .ipopt_symbolic import SymbolicBuilder

        t0 = time.perf_counter()
        self.problem = problem
        self.evaluator = evaluator
        nominal = SymbolicBuilder(
            problem, path, codegen_options, "sqrt"
        )  # its doubling options; compiled once per shape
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
            fns = self.external(
                (
                    "fixed_gain_check",
                    "fixed_gain_nominal",
                    "fixed_gain_nominal_values",
                    "fixed_gain_scenario_g",
                    "fixed_gain_scenario_jac_g",
                )
            )
            self.rows = None
        else:
            self.rows = FixedGainRows(problem, self.options, interpreted=True)
            fns = self.rows.functions
        self.values = None if self.rows is None else self.rows.functions["fixed_gain_values"]
        p0 = number_vector(problem, self.options.shift)
        columns = [
            np.concatenate([p0, number_vector(scenario_problem(problem, sc), self.options.shift)])
            for sc in self.scenarios
        ]
        self.columns = columns
        tol = self.options.tolerance
        self.engine = LeastGraphMargin(
            [FixedGainEngine(evaluator, sc, fns["fixed_gain_check"], tol, c) for sc, c in zip(self.scenarios, columns)]
        )
        n = problem.n_modules
        x = ca.MX.sym("x", n + 1)
        P = ca.MX.sym("p", 2 * N_NUMBERS * len(columns))
        rows, jac_rows, values = [], [], []
        # The nominal part once per call (the nominal numbers lead every scenario's column), then each scenario's.
        nominal = fns["fixed_gain_nominal"](x[:n], P[:N_NUMBERS])
        nominal_values = fns["fixed_gain_nominal_values"](x[:n], P[:N_NUMBERS])
        for s in range(len(columns)):
            p_s = P[s * 2 * N_NUMBERS : (s + 1) * 2 * N_NUMBERS]
            g_s, J_s = fns["fixed_gain_scenario_jac_g"](x, p_s, *nominal)
            rows.append(g_s)
            jac_rows.append(J_s)
            values.append(fns["fixed_gain_scenario_g"](x, p_s, *nominal_values))
        self.parameter = np.concatenate(columns)
        self._assemble("robust_fixed", x, P, values, rows, jac_rows)
        self.setup_seconds = time.perf_counter() - t0

    def _compare(self, s: int, engine, vals: dict, theta) -> tuple[float, bool]:
        ref = engine.reference_margin(theta)
        if np.isfinite(ref):
            return abs(vals["margin"] - ref) / max(abs(ref), 1e-12), engine.converged(vals)
        # The scipy path finds no margin (unstable): the graph must not certify one.
        return (0.0, True) if not engine.converged(vals) else (float("inf"), False)


def solve_fixed_gain_round(
    problem, evaluator, scenarios, starts: int = 4, seed: int = 0, theta0=None, max_iter=None, progress=False, path="c"
):
    """One exchange round on the generated fixed-gain robust epigraph (module docstring).

    The callback round (:func:`.robust_ipopt.solve_round`) when the round's scenario check
    fails, or from :data:`GENERATED_BELOW` modules on.  Returns the round's Design, its score the least scenario margin, with
    ``extras["scenario_set_margin"]``, ``extras["path"]`` and ``extras["scenario_check"]``
    (and ``extras["background_compile"]`` when the library's build was started or found running).
    """
    search = {"starts": starts, "seed": seed, "theta0": theta0, "max_iter": max_iter, "progress": progress}
    callback = callback_round(problem, evaluator, scenarios, **search)
    if problem.n_modules >= GENERATED_BELOW:
        return callback(f"the fixed-gain rows are generated below {GENERATED_BELOW} modules")
    builder = FixedGainRobustEpigraph(problem, evaluator, scenarios, path=path)
    return run_round(builder, problem, evaluator, scenarios, callback, **search)


if __name__ == "__main__":  # the background build process (casadi_codesign.cost.codegen.background)
    sys.exit(cg_background.run_build(sys.argv[1:], build_request))
