r"""The closed-form epigraph NLP of ``ipopt-closed-form`` as CasADi functions (values, exact Jacobian and Hessian).

See :mod:`.ipopt_symbolic` for the formulation; :class:`SymbolicNLP` for the maths.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from casadi_codesign.cost.codegen import runtime as cg_runtime
from casadi_codesign.cost.codegen import symbolic as cg_sym
from casadi_codesign.cost.codegen.numbers import Numbers, graph_numbers, number_vector
from casadi_codesign.cost.codegen.symbolic import CodegenOptions
from casadi_codesign.errors import ParameterError
from casadi_codesign.vehicle.rigid_body import NX

from .closed_form_adjoint import ADJOINT_FROM, JACOBIANS, ReachFront, adjoint_rows, keepout_rows
from .implicit_care import care_direction, doubling_core, front_with_jacobians, smith_series
from .ipopt_nlp import spacing_constraints
from .kkt_facets import facet_matrix

__all__ = [
    "HESSIANS",
    "JACOBIANS",
    "ROW_FORMS",
    "SymbolicNLP",
    "build_closed_form_nlp",
    "interpreted_kernels",
    "resolve_jacobian",
]

#: Hessians of the Lagrangian: IPOPT's L-BFGS approximation, or exact second derivatives
#: (:func:`_exact_lagrangian_hessian`, ``nlp_hess_l`` in the generated NLP).
HESSIANS = ("lbfgs", "exact")

#: Forms of the margin rows: ``"sqrt"`` ``s − tσ ≥ 0`` (8N rows; σ > 0 whenever the
#: disturbance reaches every rotor), ``"squared"`` ``s ≥ 0, s² − t²σ² ≥ 0`` (16N rows, no root).
ROW_FORMS = ("sqrt", "squared")


def _front_hessian(problem) -> ca.Function:
    """``(θ, W_A, W_G, W_C, W_B, ν, p)`` → ``∇²_θ [⟨W_A, A⟩ + ⟨W_G, G⟩ + ⟨W_C, C⟩ + ⟨W_B, B⟩ + νᵀū]`` (SX).

    The second derivatives of the model contracted with weight matrices, so that no
    N × N array of 12 × 12 matrices is formed; ``p`` the problem's numbers
    (:mod:`casadi_codesign.cost.codegen.numbers`).
    """
    n = problem.n_modules
    theta = ca.SX.sym("theta", n)
    numbers = Numbers.symbols(ca.SX)
    A, G, Bd, B, ubar, _ = cg_sym.problem_sx(problem, numbers)(theta, numbers.p)
    C = ca.mtimes(Bd, Bd.T)
    WA, WG, WC = (ca.SX.sym(f"w{c}", NX, NX) for c in "AGC")
    WB = ca.SX.sym("wB", NX, 4 * n)
    nu = ca.SX.sym("nu", 4 * n)
    phi = ca.dot(WA, A) + ca.dot(WG, G) + ca.dot(WC, C) + ca.dot(WB, B) + ca.dot(nu, ubar)
    return ca.Function("front_hess", [theta, WA, WG, WC, WB, nu, numbers.p], [ca.hessian(phi, theta)[0]])


def _exact_lagrangian_hessian(problem, k, th_sx, sp_sx, theta, t, lam_g, z, p) -> ca.MX:
    r"""Exact Hessian of ``λᵀ g`` in ``x = [θ; t]`` for the ``"sqrt"`` rows (class docstring).

    With :math:`\mu_k` the sum and :math:`\nu_k` the difference of rotor k's two facet
    multipliers and :math:`w_k = -t\mu_k / (2\sigma_k)`, the θθ block is
    :math:`\sum\nu_k \bar u_{k,ij} + \sum w_k (\sigma_k^2)_{ij} + t\sum\mu_k(\sigma^2_k)_i
    (\sigma^2_k)_j/(4\sigma_k^3)` plus the spacing rows'.  In
    :math:`\sum_k w_k(\sigma_k^2)_{ij}` the second derivatives :math:`X_{ij}, S_{2,ij}` enter
    linearly through :math:`\operatorname{tr}(W P_{ij})` (:math:`W = B\,\mathrm{diag}(w)B^T`), so
    two adjoint Lyapunov equations (Smith series with the Cayley factors of the values),
    :math:`A_f^T\Lambda + \Lambda A_f + XWX/r^4 = 0` and
    :math:`A_f\Gamma + \Gamma A_f^T + V_X = 0`, replace the N(N+1)/2 pairs of second-order
    solves; what remains are traces of first-order terms and the model's second derivatives
    contracted with weights (:func:`_front_hessian`).  The θt entries are
    :math:`-\sum_k\mu_k(\sigma_k^2)_i/(2\sigma_k)`, the tt entry zero.
    """
    n, m = problem.n_modules, z["m"]
    X, S2, P, B, G, r4 = z["X"], z["S2"], z["P"], z["B"], z["G"], z["r4"]
    E = facet_matrix(m).T  # facet j -> rotor j // 2
    sign = np.tile([1.0, -1.0], m)[:, None]
    lam_rows, lam_sp = lam_g[: 2 * m], lam_g[2 * m :]
    mu = ca.mtimes(ca.DM(E).T, lam_rows)  # (4N) λ_lo + λ_hi
    nu = ca.mtimes(ca.DM(E * sign).T, lam_rows)  # λ_lo − λ_hi
    sigma = ca.sqrt(z["sigma2"])
    w = -t * mu / (2 * sigma)
    Bw = B * ca.repmat(w.T, NX, 1)
    W = ca.mtimes(Bw, B.T)

    def tr(a, b):  # tr(a b)
        return ca.dot(a, b.T)

    V_S = ca.mtimes(X, ca.mtimes(W, X)) / r4
    Lam = smith_series(k, z["Mg"], z["phis"], V_S, z["gamma"], transpose=True)
    S2XW = ca.mtimes(S2, ca.mtimes(X, W))
    S2LG = ca.mtimes(S2, ca.mtimes(Lam, G))
    V_X = (S2XW + S2XW.T) / r4 - (S2LG + S2LG.T)
    Gam = smith_series(k, z["Mg"], z["phis"], V_X, z["gamma"], transpose=False)
    LS2X = ca.mtimes(Lam, ca.mtimes(S2, X))
    W_A = 2 * ca.mtimes(X, Gam) + 2 * ca.mtimes(Lam, S2)
    W_G = -ca.mtimes(X, ca.mtimes(Gam, X)) - (LS2X + LS2X.T)
    W_B = 2 * ca.mtimes(P, Bw)
    H = _front_hessian(problem)(theta, W_A, W_G, Lam, W_B, nu, p)
    if sp_sx.shape[0]:
        lam_sx = ca.SX.sym("lam_sp", sp_sx.shape[0])
        sp_h = ca.Function("spacing_hess", [th_sx, lam_sx], [ca.hessian(ca.dot(lam_sx, sp_sx), th_sx)[0]])
        H = H + sp_h(theta, lam_sp)
    first = z["first"]
    dsig2 = z["dsig2"]  # (4N, N)
    M = [dA - ca.mtimes(dG, X) for dA, _, dG, *_ in first]
    GamX = [ca.mtimes(Gam, f[3]) for f in first]
    LamAf = [ca.mtimes(Lam, f[4]) for f in first]
    LamG = [ca.mtimes(Lam, f[2]) for f in first]
    S2X = [ca.mtimes(S2, f[3]) for f in first]
    WX = [ca.mtimes(W, f[3]) for f in first]
    XS = [ca.mtimes(X, f[5]) for f in first]
    WXS2 = [ca.mtimes(WX[i], S2) for i in range(n)]
    PBw = [ca.mtimes(P, first[i][1]) for i in range(n)]
    rows = []
    for i in range(n):
        dA_i, dB_i, dG_i, dX_i, dAf_i, dS_i, dP_i = first[i]
        row = []
        for j in range(n):
            dA_j, dB_j, dG_j, dX_j, dAf_j, dS_j, dP_j = first[j]
            t_r2 = 2 * tr(GamX[j], M[i]) + 2 * tr(GamX[i], M[j]) - 2 * tr(ca.mtimes(GamX[i], G), dX_j)
            t_e = 2 * tr(LamAf[j], dS_i) + 2 * tr(LamAf[i], dS_j) - 2 * (tr(LamG[i], S2X[j].T) + tr(LamG[j], S2X[i].T))
            t_p = 2 * (tr(WX[i], XS[j].T) + tr(WX[j], XS[i].T) + tr(WXS2[i], dX_j)) / r4
            t_b = 2 * ca.dot(
                w,
                ca.sum1(dB_j * PBw[i]).T + ca.sum1(B * ca.mtimes(dP_j, dB_i)).T + ca.sum1(dB_j * ca.mtimes(dP_i, B)).T,
            )
            t_c = t * ca.dot(mu, dsig2[:, i] * dsig2[:, j] / (4 * sigma**3))
            row.append(t_r2 + t_e + t_p + t_b + t_c)
        rows.append(ca.horzcat(*row))
    H = H + ca.vertcat(*rows)
    H = (H + H.T) / 2
    h_t = -ca.mtimes(dsig2.T, mu / (2 * sigma))  # (N)
    return ca.vertcat(ca.horzcat(H, h_t), ca.horzcat(h_t.T, ca.MX(1, 1)))


def interpreted_kernels() -> dict:
    """The kernels of :func:`.codegen.symbolic.kernels` for the graph on CasADi's virtual machine.

    The products (``mm``, ``mtm``, ``sym_mmt``, ``sym_mtm``) become MX matrix products,
    which the virtual machine runs as one compiled loop each instead of some 3,500 SX
    instructions; they sum in the same order as the SX kernels (the mirrored ones take
    the upper triangle, as :func:`.codegen.symbolic.kernels` does), so the values are the
    same.  The solves stay the SX kernels (elimination without pivoting).  The generated C
    keeps the SX kernels: small loop-free functions compile fastest.
    """

    def mirrored(P):
        return ca.triu(P) + ca.triu(P, False).T

    k = dict(cg_sym.kernels())
    k.update(
        {
            "mm": lambda a, b: ca.mtimes(a, b),
            "mtm": lambda a, b: ca.mtimes(a.T, b),
            "sym_mmt": lambda a, b: mirrored(ca.mtimes(a, b.T)),
            "sym_mtm": lambda a, b: mirrored(ca.mtimes(a.T, b)),
        }
    )
    return k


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
        ``nlp_f``, ``nlp_g``, ``nlp_grad_f``, ``nlp_jac_g``, ``nlp_grad`` (and with
        ``hessian="exact"`` ``nlp_hess_l``, the upper triangle of the Hessian of the
        Lagrangian, :func:`_exact_lagrangian_hessian`) with the signatures ``nlpsol``
        loads from a generated library; ``x = [θ (N, rad); t]``.
    check : casadi.Function
        ``(x, p)`` → margin, care_residual, lyapunov_residual, stability_defect, hover_residual.
    lbg, ubg : numpy.ndarray
        Constraint bounds: margin rows (``s − tσ``, 8N; or ``[s² − t²σ²; s]``, 16N), then
        module spacing and payload keep-out (:func:`.ipopt_nlp.spacing_constraints`), all ``≥ 0``.
    options : CodegenOptions
        The resolved doubling options (shift, iteration counts).

    ``interpreted=True`` builds the graph for CasADi's virtual machine
    (:func:`interpreted_kernels`: the same values, several times faster there); the default
    is the graph that is generated as C.
    """

    def __init__(
        self,
        problem,
        options: CodegenOptions | None = None,
        form: str = "sqrt",
        hessian: str = "lbfgs",
        jacobian: str = "auto",
        interpreted: bool = False,
    ):
        if form not in ROW_FORMS:
            raise ParameterError(f"row form must be one of {ROW_FORMS}, got {form!r}")
        if hessian not in HESSIANS:
            raise ParameterError(f"hessian must be one of {HESSIANS}, got {hessian!r}")
        if hessian == "exact" and form != "sqrt":
            raise ParameterError('the exact Hessian is built for the row form "sqrt" only; use form="sqrt"')
        self.form = form
        self.hessian = hessian

        t0 = time.perf_counter()
        self.options = (options or cg_runtime.DEFAULT_OPTIONS).resolve(problem)
        opts = self.options
        self.jacobian, reach_front = resolve_jacobian(problem, hessian, jacobian, form)
        n = problem.n_modules
        k = interpreted_kernels() if interpreted else cg_sym.kernels()
        x = ca.MX.sym("x", n + 1)
        # The NLP takes the problem's numbers as its parameter p (compiled once per shape,
        # casadi_codesign.cost.codegen.numbers), with either Hessian.
        numbers = Numbers.symbols(ca.MX)
        p = numbers.p
        #: The value of ``p`` for this problem.
        self.parameter = number_vector(problem, opts.shift)
        theta, t = x[:n], x[n]
        lam_f = ca.MX.sym("lam_f")
        if self.jacobian == "adjoint":
            margin_rows, J_rows, margin, care, lyap, stability, hover = adjoint_rows(
                problem, reach_front, k, theta, t, opts, doubling_core, smith_series, numbers
            )
        else:
            margin_rows, J_rows, margin, care, lyap, stability, hover, hess_data = self._forward_rows(
                problem, k, theta, t, opts, form, numbers
            )
        if hessian == "lbfgs":
            # One per-module kernel mapped over the modules (closed_form_adjoint.keepout_rows).
            spacing, spacing_jac = keepout_rows(problem, theta)
        else:
            # Written out in SX: the exact Hessian differentiates these rows twice.
            th_sx = ca.SX.sym("theta", n)
            sp_sx = spacing_constraints(problem, th_sx)
            if sp_sx.shape[0] == 0:
                sp_sx = ca.SX(0, 1)
            spacing, spacing_jac = ca.Function("spacing_jac", [th_sx], [sp_sx, ca.jacobian(sp_sx, th_sx)])(theta)
        g = ca.vertcat(margin_rows, spacing)
        J_spacing = ca.horzcat(spacing_jac, ca.MX(spacing.shape[0], 1))
        jac = ca.vertcat(J_rows, J_spacing)
        lam_g = ca.MX.sym("lam_g", g.shape[0])
        f = -t
        grad_f = ca.DM(np.r_[np.zeros(n), -1.0])
        self.functions = {
            "nlp_f": ca.Function("nlp_f", [x, p], [f], ["x", "p"], ["f"]),
            "nlp_g": ca.Function("nlp_g", [x, p], [g], ["x", "p"], ["g"]),
            "nlp_grad_f": ca.Function("nlp_grad_f", [x, p], [f, grad_f], ["x", "p"], ["f", "grad_f_x"]),
            "nlp_jac_g": ca.Function("nlp_jac_g", [x, p], [g, jac], ["x", "p"], ["g", "jac_g_x"]),
            "nlp_grad": ca.Function(
                "nlp_grad",
                [x, p, lam_f, lam_g],
                [f, g, lam_f * grad_f + ca.mtimes(jac.T, lam_g), ca.MX(p.shape[0], 1)],
                ["x", "p", "lam_f", "lam_g"],
                ["f", "g", "grad_gamma_x", "grad_gamma_p"],
            ),
        }
        self.functions["nlp"] = ca.Function("nlp", [x, p], [f, g], ["x", "p"], ["f", "g"])
        if hessian == "exact":
            H = _exact_lagrangian_hessian(problem, k, th_sx, sp_sx, theta, t, lam_g, hess_data, p)
            self.functions["nlp_hess_l"] = ca.Function(
                "nlp_hess_l", [x, p, lam_f, lam_g], [ca.triu(H)], ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]
            )
        self.check = ca.Function(
            "nlp_check",
            [x, p],
            [margin, care, lyap, stability, hover],
            ["x", "p"],
            ["margin", "care_residual", "lyapunov_residual", "stability_defect", "hover_residual"],
        )
        self.functions["nlp_check"] = self.check
        self.lbg = np.zeros(g.shape[0])
        self.ubg = np.full(g.shape[0], np.inf)
        self.n_modules = n
        self.build_seconds = time.perf_counter() - t0

    @staticmethod
    def _forward_rows(problem, k, theta, t, opts, form, numbers=None):
        """Margin rows, their Jacobian by N forward directions (class docstring) and the check outputs.

        Returns ``(rows, jacobian, margin, care, lyap, stability, hover, hessian_data)``, the
        last the first-order pieces the exact Hessian reuses.  ``numbers`` (MX
        :class:`~casadi_codesign.cost.codegen.numbers.Numbers`): the problem's numbers as parameters.
        """
        Q, r, u_min, u_max, gamma = graph_numbers(problem, opts.shift, numbers)
        n = problem.n_modules
        m = 4 * n
        fj = front_with_jacobians(problem, parametric=numbers is not None)
        r4 = r**4
        A, G, B, ubar, C, hover, JA, JB, Ju, JC = fj(theta) if numbers is None else fj(theta, numbers.p)
        r2 = r**2
        X, care, Af, Mg, phis, stability, ric_phis, lyap_phis, S2, lyap, S2X = doubling_core(k, A, G, Q, C, opts, gamma)
        P = k["sym_mtm"](X, S2X) / r4
        PB = ca.mtimes(P, B)
        sigma2 = ca.sum1(B * PB).T  # (4N)
        lower, upper = ubar - u_min, u_max - ubar
        # Facet order of MarginResult.facet_distances: rotor k lower, rotor k upper.
        slack = ca.vec(ca.horzcat(lower, upper).T)
        sig2_rows = ca.vec(ca.horzcat(sigma2, sigma2).T)
        sigma_rows = ca.sqrt(sig2_rows)
        if form == "squared":
            margin_rows = ca.vertcat(slack**2 - t**2 * sig2_rows, slack)
        else:
            margin_rows = slack - t * sigma_rows
        # Implicit first derivatives, one θ direction at a time (class docstring).
        dsig2 = []
        first = []  # per direction: (dA, dB, dG, dX, dAf, dS2, dP) for the exact Hessian
        for i in range(n):
            d = care_direction(k, i, (JA, JB, JC), B, G, X, S2, Mg, ric_phis, lyap_phis, gamma, r2)
            dA, dB, dG, dX, dAf, dS2 = d.dA, d.dB, d.dG, d.dX, d.dAf, d.dS2
            T1 = k["mtm"](dX, S2X)
            dP = (T1 + T1.T + k["sym_mtm"](X, k["mm"](dS2, X))) / r4
            dsig2.append(2 * ca.sum1(B * ca.mtimes(P, dB)).T + ca.sum1(B * ca.mtimes(dP, B)).T)
            first.append((dA, dB, dG, dX, dAf, dS2, dP))
        dsig2 = ca.horzcat(*dsig2)  # (4N, N)
        E = facet_matrix(m).T  # facet j -> rotor j // 2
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
        sigma = ca.sqrt(ca.fmax(sigma2, 0))
        dist = ca.vec(ca.horzcat(lower / sigma, upper / sigma).T)
        hess_data = dict(
            X=X,
            S2=S2,
            Af=Af,
            Mg=Mg,
            P=P,
            B=B,
            G=G,
            sigma2=sigma2,
            dsig2=dsig2,
            first=first,
            phis=phis[: max(opts.riccati_iterations, opts.lyapunov_iterations)],
            gamma=gamma,
            r4=r4,
            m=m,
        )
        return margin_rows, J_rows, ca.mmin(dist), care, lyap, stability, hover, hess_data

    def check_at(self, theta) -> dict:
        """This graph's margin and residuals at the layout ``theta`` (rad)."""
        out = self.check(np.r_[np.asarray(theta, dtype=float), 0.0], self.parameter)
        return dict(zip(self.check.name_out(), (float(v) for v in out)))

    def solver(self, name: str, options: dict) -> ca.Function:
        """``nlpsol`` on CasADi's virtual machine (no compiler needed); its parameter ``p`` is :attr:`parameter`'s."""
        fns = self.functions
        x = ca.MX.sym("x", self.n_modules + 1)
        p = ca.MX.sym("p", self.parameter.size)
        nlp = {"x": x, "p": p, "f": fns["nlp_f"](x, p), "g": fns["nlp_g"](x, p)}
        opts = dict(options)
        opts.update({"jac_g": fns["nlp_jac_g"], "grad_f": fns["nlp_grad_f"]})
        if "nlp_hess_l" in fns:
            opts["hess_lag"] = fns["nlp_hess_l"]
        return ca.nlpsol(name, "ipopt", nlp, opts)


def resolve_jacobian(problem, hessian: str = "lbfgs", jacobian: str = "auto", form: str = "sqrt"):
    """``(choice, front)``: the Jacobian form :class:`SymbolicNLP` builds and, for ``"adjoint"``, its front.

    ``"auto"`` is ``"adjoint"`` from :data:`.closed_form_adjoint.ADJOINT_FROM` modules on when
    the Hessian is L-BFGS and the model has the wrench structure, else ``"forward"``.  The
    exact Hessian reuses the forward directions: ``"adjoint"`` with it is refused.
    """
    if jacobian not in JACOBIANS:
        raise ParameterError(f"jacobian must be one of {JACOBIANS}, got {jacobian!r}")
    if jacobian == "forward" or (jacobian == "auto" and (hessian != "lbfgs" or problem.n_modules < ADJOINT_FROM)):
        return "forward", None
    if hessian != "lbfgs":
        raise ParameterError(
            "the adjoint Jacobian is built for the L-BFGS Hessian only (the exact Hessian reuses the forward "
            'directions); use jacobian="forward" or "auto" with hessian="exact"'
        )
    front = ReachFront.build(problem, form)
    if front is None:
        if jacobian == "adjoint":
            raise ParameterError(
                "the adjoint Jacobian needs a model whose thrusts enter through the 4-row wrench map "
                '(B = B_w M); this one does not: use jacobian="forward" or "auto"'
            )
        return "forward", None
    return "adjoint", front


def build_closed_form_nlp(problem, options: CodegenOptions | None = None) -> SymbolicNLP:
    """The symbolic closed-form epigraph NLP of ``problem`` (see :class:`SymbolicNLP`)."""
    return SymbolicNLP(problem, options)
