r"""The closed-form epigraph NLP of ``ipopt-closed-form`` as CasADi functions (values and exact Jacobian).

See :mod:`.ipopt_symbolic` for the formulation; :class:`SymbolicNLP` for the maths.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from casadi_codesign.cost.codegen import runtime as cg_runtime
from casadi_codesign.cost.codegen import symbolic as cg_sym
from casadi_codesign.cost.codegen.symbolic import CodegenOptions
from casadi_codesign.errors import ParameterError
from casadi_codesign.vehicle.rigid_body import NX

__all__ = ["ROW_FORMS", "SymbolicNLP", "build_closed_form_nlp"]

#: Forms of the margin rows: ``"sqrt"`` ``s − tσ ≥ 0`` (8N rows; σ > 0 whenever the
#: disturbance reaches every rotor), ``"squared"`` ``s ≥ 0, s² − t²σ² ≥ 0`` (16N rows, no root).
ROW_FORMS = ("sqrt", "squared")


def _smith(k, Mg, phis, W, gamma: float, transpose: bool):
    """``Y`` with ``Aᵀ Y + Y A + W = 0`` (``transpose=True``) or ``A Y + Y Aᵀ + W = 0``: Cayley + Smith.

    ``Mg = (A − γI)⁻¹`` and ``phis = [Φ, Φ², Φ⁴, …]`` (``Φ = I + 2γ Mg``) are given; the
    series is linear in ``W`` (symmetric).
    """
    if transpose:
        Y = 2 * gamma * k["sym_mtm"](Mg, k["mm"](W, Mg))
        for P in phis:
            Y = Y + k["sym_mtm"](P, k["mm"](Y, P))
    else:
        Y = 2 * gamma * k["sym_mmt"](k["mm"](Mg, W), Mg)
        for P in phis:
            Y = Y + k["sym_mmt"](k["mm"](P, Y), P)
    return Y


def _front_with_jacobians(problem) -> ca.Function:
    """θ → A, G, B, ū, C = B_d B_dᵀ, hover residual and the Jacobians of A, B, ū, C in θ (SX).

    The Jacobian of ``G = B Bᵀ / r²`` is formed from that of ``B`` by the caller (a third of
    the generated code otherwise).
    """
    theta = ca.SX.sym("theta", problem.n_modules)
    A, G, Bd, B, ubar, hover = cg_sym._problem_sx(problem)(theta)
    C = ca.mtimes(Bd, Bd.T)
    jacs = [ca.jacobian(ca.vec(z), theta) for z in (A, B, ubar, C)]
    return ca.Function("front_jac", [theta], [A, G, B, ubar, C, hover, *jacs])


class SymbolicNLP:
    r"""The closed-form epigraph NLP of one problem as CasADi functions (module docstring).

    Values: the doubling of :mod:`casadi_codesign.cost.codegen`.  First derivatives: the
    implicit-function theorem on the CARE and Lyapunov equations, in direction
    :math:`\theta_i` (:math:`dA, dG, dC` from CasADi's AD of the model):

    .. math:: A_f^T dX + dX A_f + dA^TX + X dA - X\,dG\,X = 0, \qquad
              A_f dS_2 + dS_2 A_f^T + dA_f S_2 + S_2 dA_f^T + dC = 0,

    with :math:`dA_f = dA - dG X - G dX`, both solved by the Cayley + Smith series of
    :math:`A_f` already formed for :math:`S_2` (N pairs of linear series, no
    differentiation through a doubling step), then
    :math:`d\sigma_k^2 = 2 b_k^T P\,db_k + b_k^T dP\,b_k` with
    :math:`dP = (dX S_2 X + X dS_2 X + X S_2 dX)/r^4`.

    Attributes
    ----------
    functions : dict of casadi.Function
        ``nlp_f``, ``nlp_g``, ``nlp_grad_f``, ``nlp_jac_g``, ``nlp_grad`` with the
        signatures ``nlpsol`` loads from a generated library; ``x = [θ (N, rad); t]``.
    check : casadi.Function
        ``(x, p)`` → margin, care_residual, lyapunov_residual, stability_defect, hover_residual.
    lbg, ubg : numpy.ndarray
        Constraint bounds: margin rows (``s − tσ``, 8N; or ``[s² − t²σ²; s]``, 16N), then
        module spacing and payload keep-out (:func:`.ipopt_nlp.spacing_constraints`), all ``≥ 0``.
    options : CodegenOptions
        The resolved doubling options (shift, iteration counts).
    """

    def __init__(self, problem, options: CodegenOptions | None = None, form: str = "sqrt"):
        from .ipopt_nlp import spacing_constraints as _spacing

        if form not in ROW_FORMS:
            raise ParameterError(f"row form must be one of {ROW_FORMS}, got {form!r}")
        self.form = form

        t0 = time.perf_counter()
        self.options = (options or cg_runtime.DEFAULT_OPTIONS).resolve(problem)
        opts = self.options
        gamma = opts.shift
        n = problem.n_modules
        m = 4 * n
        nx = NX
        eye = ca.DM.eye(nx)
        k = cg_sym._kernels()
        fj = _front_with_jacobians(problem)
        Q = ca.DM(problem._Q)
        r4 = problem.weights.input**4
        x = ca.MX.sym("x", n + 1)
        p = ca.MX.sym("p", 0, 1)
        theta, t = x[:n], x[n]
        A, G, B, ubar, C, hover, JA, JB, Ju, JC = fj(theta)
        r2 = problem.weights.input**2
        X, care = cg_sym._riccati_mx(k, A, G, Q, gamma, opts.riccati_iterations)
        Af = A - k["mm"](G, X)
        Mg = k["solve"](Af - gamma * eye, eye)
        phis = [eye + 2 * gamma * Mg]
        for _ in range(max(opts.riccati_iterations, opts.lyapunov_iterations)):
            phis.append(k["mm"](phis[-1], phis[-1]))
        stability = cg_sym._fro(phis[opts.lyapunov_iterations])
        ric_phis, lyap_phis = phis[: opts.riccati_iterations], phis[: opts.lyapunov_iterations]
        S2 = _smith(k, Mg, lyap_phis, C, gamma, transpose=False)
        AS = k["mm"](Af, S2)
        lyap = cg_sym._fro(AS + AS.T + C) / (2 * cg_sym._fro(AS) + cg_sym._fro(C))
        S2X = k["mm"](S2, X)
        P = k["sym_mtm"](X, S2X) / r4
        PB = ca.mtimes(P, B)
        sigma2 = ca.sum1(B * PB).T  # (4N)
        lower, upper = ubar - problem.u_min, problem.u_max - ubar
        # Facet order of MarginResult.facet_distances: rotor k lower, rotor k upper.
        slack = ca.vec(ca.horzcat(lower, upper).T)
        sig2_rows = ca.vec(ca.horzcat(sigma2, sigma2).T)
        sigma_rows = ca.sqrt(sig2_rows)
        if form == "squared":
            margin_rows = ca.vertcat(slack**2 - t**2 * sig2_rows, slack)
        else:
            margin_rows = slack - t * sigma_rows
        th_sx = ca.SX.sym("theta", n)
        sp_sx = _spacing(problem, th_sx)
        if sp_sx.shape[0] == 0:
            sp_sx = ca.SX(0, 1)
        spacing, spacing_jac = ca.Function("spacing_jac", [th_sx], [sp_sx, ca.jacobian(sp_sx, th_sx)])(theta)
        g = ca.vertcat(margin_rows, spacing)
        # Implicit first derivatives, one θ direction at a time (class docstring).
        dsig2 = []
        for i in range(n):
            dA = ca.reshape(JA[:, i], nx, nx)
            dB = ca.reshape(JB[:, i], nx, m)
            dBBt = ca.mtimes(dB, B.T)
            dG = (dBBt + dBBt.T) / r2
            dC = ca.reshape(JC[:, i], nx, nx)
            dAtX = k["mtm"](dA, X)
            dR1 = dAtX + dAtX.T - k["sym_mtm"](X, k["mm"](dG, X))
            dX = _smith(k, Mg, ric_phis, dR1, gamma, transpose=True)
            dAf = dA - k["mm"](dG, X) - k["mm"](G, dX)
            dAS = k["mm"](dAf, S2)
            dS2 = _smith(k, Mg, lyap_phis, dAS + dAS.T + dC, gamma, transpose=False)
            T1 = k["mtm"](dX, S2X)
            dP = (T1 + T1.T + k["sym_mtm"](X, k["mm"](dS2, X))) / r4
            dsig2.append(2 * ca.sum1(B * ca.mtimes(P, dB)).T + ca.sum1(B * ca.mtimes(dP, B)).T)
        dsig2 = ca.horzcat(*dsig2)  # (4N, N)
        E = np.zeros((2 * m, m))  # facet j -> rotor j // 2
        E[np.arange(2 * m), np.repeat(np.arange(m), 2)] = 1.0
        sign = np.tile([1.0, -1.0], m)[:, None]
        dslack = ca.mtimes(ca.DM(E * sign), Ju)  # (8N, N)
        dsig2_rows = ca.mtimes(ca.DM(E), dsig2)
        if form == "squared":
            J_rows = ca.vertcat(
                ca.horzcat(2 * slack * dslack - t**2 * dsig2_rows, -2 * t * sig2_rows),
                ca.horzcat(dslack, ca.MX(2 * m, 1)),
            )
        else:
            J_rows = ca.horzcat(dslack - t * dsig2_rows / (2 * sigma_rows), -sigma_rows)
        J_spacing = ca.horzcat(spacing_jac, ca.MX(spacing.shape[0], 1))
        jac = ca.vertcat(J_rows, J_spacing)
        f = -t
        grad_f = ca.DM(np.r_[np.zeros(n), -1.0])
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", g.shape[0])
        self.functions = {
            "nlp_f": ca.Function("nlp_f", [x, p], [f], ["x", "p"], ["f"]),
            "nlp_g": ca.Function("nlp_g", [x, p], [g], ["x", "p"], ["g"]),
            "nlp_grad_f": ca.Function("nlp_grad_f", [x, p], [f, grad_f], ["x", "p"], ["f", "grad_f_x"]),
            "nlp_jac_g": ca.Function("nlp_jac_g", [x, p], [g, jac], ["x", "p"], ["g", "jac_g_x"]),
            "nlp_grad": ca.Function(
                "nlp_grad",
                [x, p, lam_f, lam_g],
                [f, g, lam_f * grad_f + ca.mtimes(jac.T, lam_g), ca.MX(0, 1)],
                ["x", "p", "lam_f", "lam_g"],
                ["f", "g", "grad_gamma_x", "grad_gamma_p"],
            ),
        }
        self.functions["nlp"] = ca.Function("nlp", [x, p], [f, g], ["x", "p"], ["f", "g"])
        sigma = ca.sqrt(ca.fmax(sigma2, 0))
        dist = ca.vec(ca.horzcat(lower / sigma, upper / sigma).T)
        self.check = ca.Function(
            "nlp_check",
            [x, p],
            [ca.mmin(dist), care, lyap, stability, hover],
            ["x", "p"],
            ["margin", "care_residual", "lyapunov_residual", "stability_defect", "hover_residual"],
        )
        self.functions["nlp_check"] = self.check
        self.lbg = np.zeros(g.shape[0])
        self.ubg = np.full(g.shape[0], np.inf)
        self.n_modules = n
        self.build_seconds = time.perf_counter() - t0

    def check_at(self, theta) -> dict:
        """This graph's margin and residuals at the layout ``theta`` (rad)."""
        out = self.check(np.r_[np.asarray(theta, dtype=float), 0.0], np.zeros(0))
        return dict(zip(self.check.name_out(), (float(v) for v in out)))

    def solver(self, name: str, options: dict) -> ca.Function:
        """``nlpsol`` on CasADi's virtual machine (no compiler needed)."""
        fns = self.functions
        x = ca.MX.sym("x", self.n_modules + 1)
        nlp = {"x": x, "f": fns["nlp_f"](x, ca.DM(0, 1)), "g": fns["nlp_g"](x, ca.DM(0, 1))}
        opts = dict(options)
        opts.update({"jac_g": fns["nlp_jac_g"], "grad_f": fns["nlp_grad_f"]})
        return ca.nlpsol(name, "ipopt", nlp, opts)


def build_closed_form_nlp(problem, options: CodegenOptions | None = None) -> SymbolicNLP:
    """The symbolic closed-form epigraph NLP of ``problem`` (see :class:`SymbolicNLP`)."""
    return SymbolicNLP(problem, options)


#: Public names of the graph pieces the embedded-KKT NLP (:mod:`.symbolic_kkt`) builds on.
smith_series = _smith
front_with_jacobians = _front_with_jacobians
