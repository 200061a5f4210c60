r"""``ipopt-kkt``: the facet QPs embedded by their KKT conditions, as CasADi functions in generated C.

The NLP is that of :mod:`.ipopt_epigraph` (``ipopt-kkt-callback``, where the maths is):
variables ``w = [θ (N); t; v_0; …; v_{8N−1}]`` with, per facet ``j``,
``v_j = [x_j (12); μ^lo_j, μ^hi_j (4N each, ≥ 0); ν_j]`` (duals in units of the
hyperplane dual scale, the first entry of the NLP parameter ``p``; the rest of ``p`` are the
problem's numbers, so the library is compiled once per shape), constraints stationarity :math:`2 x_j + S_2 K^T \lambda_j = 0`,
the dual-function bound :math:`t^2 \le q_j`, the hover thrust inside the rotor limits,
module spacing and the payload keep-out rows, objective ``max t``.  Here it is written
as CasADi functions of ``w`` with ``S_2`` and ``K`` symbolic, generated as one C file,
compiled, cached (:func:`.nlp_library.nlp_library`) and handed to ``nlpsol("ipopt")``;
no Python runs in the solver loop.  Without a C compiler (or with ``backend="casadi"``)
the same functions run on CasADi's virtual machine.

Values and derivatives
    ``z(θ) = [ū; K; P = S_2 K^T]`` comes from the doubling solvers of
    :mod:`casadi_codesign.cost.codegen` (the same graph as ``ipopt-closed-form``), its
    Jacobian ``dz/dθ`` from the implicit-function theorem on the CARE and the Lyapunov
    equation (two linear Smith series per angle; :class:`.symbolic_nlp.SymbolicNLP`).
    The facet rows ``g(z, v)`` (``v`` the facet variables and ``t``) are affine in ``z``
    and bilinear in ``v``, written in SX, so CasADi's AD gives exactly
    :math:`\partial g/\partial v`, :math:`\partial g/\partial z\; dz/d\theta`, the facet
    block :math:`\nabla^2_{vv}` and the cross block :math:`\nabla^2_{v\theta}` of the
    Lagrangian's Hessian.  Its θθ block is :math:`\sum_k c_k\, \partial^2 z_k/\partial\theta^2`
    (:math:`c = \partial(\lambda^T g)/\partial z`, since :math:`\partial^2 g/\partial z^2 = 0`)
    plus the keep-out rows' exact Hessian; the first term is formed by forward
    differences of the exact ``dz/dθ`` (step :data:`FD_STEP`) in the graph, as the
    callback formulation does with its exact Jacobians, or omitted (``nlp_hess_l_zero``,
    the free Newton phase).

The multi-start formulation on these functions is :mod:`.ipopt_kkt`.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from casadi_codesign.cost.codegen import runtime as cg_runtime
from casadi_codesign.cost.codegen import symbolic as cg_sym
from casadi_codesign.cost.codegen.numbers import N_NUMBERS, Numbers, graph_numbers
from casadi_codesign.cost.codegen.symbolic import CodegenOptions
from casadi_codesign.vehicle.rigid_body import NX

from .implicit_care import care_direction, doubling_core, front_with_jacobians
from .kkt_facets import facet_matrix

__all__ = ["FD_STEP", "KKT_FORMAT", "KKTNLP", "facet_solution", "kkt_library", "make_nlpsol", "row_bounds"]

#: Forward-difference step (rad) of the θθ Hessian block (module docstring).
FD_STEP = 1e-7
#: Version of the generated KKT NLP (part of its cache key through the library's form name).
KKT_FORMAT = 4


def _kkt_front(problem, opts: CodegenOptions) -> tuple[ca.Function, ca.Function]:
    """``kkt_front``: (θ, p) → ū, K, P, σ, margin, residuals; ``kkt_front_jac``: (θ, p) → z, dz/dθ (MX on SX kernels).

    ``p`` are the problem's numbers (:mod:`casadi_codesign.cost.codegen.numbers`): the graph is
    one per shape.
    """
    n = problem.n_modules
    k = cg_sym.kernels()
    fj = front_with_jacobians(problem, parametric=True)
    numbers = Numbers.symbols(ca.MX)
    Q, r, u_min, u_max, gamma = graph_numbers(problem, opts.shift, numbers)
    r2 = r**2
    theta = ca.MX.sym("theta", n)
    A, G, B, ubar, C, hover, JA, JB, Ju, JC = fj(theta, numbers.p)
    X, care, Af, Mg, phis, stability, ric_phis, lyap_phis, S2, lyap, S2X = doubling_core(k, A, G, Q, C, opts, gamma)
    K = ca.mtimes(B.T, X) / r2  # (4N, 12): K = R⁻¹ Bᵀ S1
    P = ca.mtimes(S2X, B) / r2  # (12, 4N): P = S2 Kᵀ
    sigma2 = ca.sum1(K.T * P).T
    sigma = ca.sqrt(ca.fmax(sigma2, 0))
    lower, upper = ubar - u_min, u_max - ubar
    margin = ca.mmin(ca.vertcat(lower / sigma, upper / sigma))
    front = ca.Function(
        "kkt_front",
        [theta, numbers.p],
        [ubar, K, P, sigma, margin, care, lyap, stability, hover],
        ["theta", "p"],
        [
            "ubar",
            "K",
            "P",
            "sigma",
            "margin",
            "care_residual",
            "lyapunov_residual",
            "stability_defect",
            "hover_residual",
        ],
    )
    dK, dP = [], []
    for i in range(n):
        d = care_direction(k, i, (JA, JB, JC), B, G, X, S2, Mg, ric_phis, lyap_phis, gamma, r2)
        dB, dX, dS2 = d.dB, d.dX, d.dS2
        dK.append(ca.vec((ca.mtimes(dB.T, X) + ca.mtimes(B.T, dX)) / r2))
        dXB = ca.mtimes(X, B)
        dP.append(ca.vec((ca.mtimes(dS2, dXB) + ca.mtimes(S2, ca.mtimes(dX, B)) + ca.mtimes(S2X, dB)) / r2))
    z = ca.vertcat(ubar, ca.vec(K), ca.vec(P))
    dz = ca.vertcat(Ju, ca.horzcat(*dK), ca.horzcat(*dP))
    front_jac = ca.Function("kkt_front_jac", [theta, numbers.p], [z, dz], ["theta", "p"], ["z", "dz"])
    return front, front_jac


class KKTNLP:
    r"""The embedded-KKT NLP of one problem as CasADi functions (module docstring).

    Attributes
    ----------
    functions : dict of casadi.Function
        ``nlp_f``, ``nlp_g``, ``nlp_grad_f``, ``nlp_jac_g``, ``nlp_hess_l`` (θθ block by
        forward differences), ``nlp_hess_l_zero`` (θθ block of the pipeline omitted),
        with ``nlpsol``'s signatures, ``x = w`` and ``p = [dual scale; numbers]`` (the
        problem's numbers, :mod:`casadi_codesign.cost.codegen.numbers`: compiled once per shape);
        ``nlp_check`` ``([θ; t], numbers)`` → margin and residuals, as ``ipopt-closed-form``'s;
        ``kkt_front`` (θ, numbers) → ū, K, P, σ, margin, residuals.
    lbg, ubg : numpy.ndarray
        Stationarity rows (``= 0``, 12 per facet), then ``q_j − t² ≥ 0`` (8N), hover
        thrust inside the limits (8N), spacing and keep-out rows (``≥ 0``).
    sizes : tuple
        ``(N, 4N, 8N)``.
    """

    def __init__(self, problem, options: CodegenOptions | None = None):
        from .ipopt_nlp import spacing_constraints

        t0 = time.perf_counter()
        self.options = (options or cg_runtime.DEFAULT_OPTIONS).resolve(problem)
        n = problem.n_modules
        m = 4 * n
        nf = 2 * m
        self.sizes = (n, m, nf)
        front, front_jac = _kkt_front(problem, self.options)

        # ---- one facet's rows in SX, mapped over the 8N facets (a loop in the generated C).
        # Affine in z = [ū; vec K; vec P] and bilinear in the facet's variables
        # v_j = [x_j (12); μ^lo_j (4N); μ^hi_j (4N); ν_j] (scaled duals).
        nvj = NX + 2 * m + 1
        ubar_s = ca.SX.sym("ubar", m)
        K_s = ca.SX.sym("K", m, NX)
        P_s = ca.SX.sym("P", NX, m)
        z_s = ca.vertcat(ubar_s, ca.vec(K_s), ca.vec(P_s))
        t_s = ca.SX.sym("t")
        v_s = ca.SX.sym("v", nvj)
        x_s, mlo_s, mhi_s, nu_s = v_s[:NX], v_s[NX : NX + m], v_s[NX + m : NX + 2 * m], v_s[NX + 2 * m]
        e_s = ca.SX.sym("e", m)  # e_k of the facet's rotor
        b_s = ca.SX.sym("b")  # the facet's thrust limit u_a
        ds = ca.SX.sym("dual_scale")
        lo_s, hi_s = ca.SX.sym("u_min"), ca.SX.sym("u_max")  # the thrust limits (numbers of the shape)
        lam = ds * (mlo_s - mhi_s + nu_s * e_s)
        stationarity = 2 * x_s + ca.mtimes(P_s, lam)
        q = (
            0.5 * ca.dot(lam, ca.mtimes(K_s, x_s))
            + ds * ca.dot(ubar_s - hi_s, mhi_s)
            + ds * ca.dot(lo_s - ubar_s, mlo_s)
            + ds * nu_s * (b_s - ca.dot(e_s, ubar_s))
        )
        rows = ca.vertcat(stationarity, q - t_s**2)
        n_fr = rows.shape[0]  # 13 rows per facet
        dz_s = ca.SX.sym("dz", z_s.shape[0], n)
        lam_s = ca.SX.sym("lam", n_fr)
        phi = ca.dot(lam_s, rows)
        args = [z_s, v_s, t_s, e_s, b_s, ds, lo_s, hi_s]
        J_v_block = ca.jacobian(rows, v_s)
        H_vv_block = ca.triu(ca.hessian(phi, v_s)[0])
        facet_rows = ca.Function("kkt_facet_rows", args, [rows]).map(nf)
        facet_jac = ca.Function(
            "kkt_facet_jac",
            [*args, dz_s],
            [rows, ca.horzcat(ca.jtimes(rows, z_s, dz_s), ca.jacobian(rows, t_s)).T, J_v_block],
        ).map(nf)
        facet_hess = ca.Function(
            "kkt_facet_hess",
            [*args, lam_s, dz_s],
            [H_vv_block, ca.jtimes(ca.gradient(phi, v_s), z_s, dz_s).T, ca.gradient(phi, z_s), ca.hessian(phi, t_s)[0]],
        ).map(nf)
        facet_dp = ca.Function("kkt_facet_dp", [*args, lam_s], [ca.gradient(phi, ds)]).map(nf)
        # Block-diagonal facet blocks: the mapped output's nonzeros are already in their CCS order.
        sp_jv = ca.diagcat(*[ca.DM(J_v_block.sparsity(), 1.0)] * nf).sparsity()
        sp_hvv = ca.diagcat(*[ca.DM(H_vv_block.sparsity(), 1.0)] * nf).sparsity()
        # E[:, j] = e_k(j); facet j = 2k + a, a = 0 lower, 1 upper (facet_bounds' order)
        # ---- spacing and payload keep-out (θ only, exact to second order)
        th_s = ca.SX.sym("theta", n)
        sp = spacing_constraints(problem, th_s)
        if sp.shape[0] == 0:
            sp = ca.SX(0, 1)
        lam_sp = ca.SX.sym("lam_sp", sp.shape[0])
        spacing_fn = ca.Function("kkt_spacing", [th_s], [sp, ca.jacobian(sp, th_s)])
        spacing_hess = ca.Function("kkt_spacing_hess", [th_s, lam_sp], [ca.hessian(ca.dot(lam_sp, sp), th_s)[0]])

        # ---- the NLP functions (MX): x = [θ; t; v_0; …; v_{8N-1}]
        nv = nvj * nf
        nw = n + 1 + nv
        x = ca.MX.sym("x", nw)
        # p = [dual scale; the problem's numbers]: one graph (and one library) per shape.
        p = ca.MX.sym("p", 1 + N_NUMBERS)
        numbers = Numbers(p[1:])
        pn = numbers.p
        u_min, u_max = numbers.u_min, numbers.u_max
        ds_p = p[0]
        E_dm = ca.DM(facet_matrix(m))
        b_dm = ca.repmat(ca.vertcat(u_min, u_max), m, 1).T
        theta, t = x[:n], x[n]
        V = ca.reshape(x[n + 1 :], nvj, nf)
        n_sp = sp.shape[0]
        n_rows = n_fr * nf
        vals = front(theta, pn)
        ubar_v = vals[0]
        z_val = ca.vertcat(ubar_v, ca.vec(vals[1]), ca.vec(vals[2]))
        spacing, spacing_jac = spacing_fn(theta)

        def hover_rows(ub):
            return ca.vertcat(ub - u_min, u_max - ub)

        fargs = (E_dm, b_dm, ds_p, u_min, u_max)
        g = ca.vertcat(ca.vec(facet_rows(z_val, V, t, *fargs)), hover_rows(ubar_v), spacing)
        z, dz = front_jac(theta, pn)
        rows_j, J_tt, J_v = facet_jac(z, V, t, *fargs, dz)
        dubar = dz[:m, :]
        jac = ca.vertcat(
            ca.horzcat(J_tt.T, ca.sparsity_cast(J_v, sp_jv)),
            ca.horzcat(ca.vertcat(dubar, -dubar), ca.MX(2 * m, 1 + nv)),
            ca.horzcat(spacing_jac, ca.MX(n_sp, 1 + nv)),
        )
        g_j = ca.vertcat(ca.vec(rows_j), hover_rows(z[:m]), spacing)
        f = -t
        grad_f = ca.DM.zeros(nw)
        grad_f[n] = -1.0
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", n_rows + 2 * m + n_sp)
        lam_rows = ca.reshape(lam_g[:n_rows], n_fr, nf)
        lam_hover = lam_g[n_rows : n_rows + 2 * m]
        lam_spacing = lam_g[n_rows + 2 * m :]

        def hessian(fd: bool) -> ca.MX:
            Hvv, Htv, C, htt = facet_hess(z, V, t, *fargs, lam_rows, dz)
            c = ca.sum2(C)  # ∂(λᵀg)/∂z of the facet rows, plus the hover rows' (affine in ū)
            c = c + ca.vertcat(lam_hover[:m] - lam_hover[m:], ca.DM.zeros(z.shape[0] - m))
            Hthth = spacing_hess(theta, lam_spacing)
            if fd:
                base = ca.mtimes(dz.T, c)
                cols = []
                for i in range(n):
                    e = np.zeros(n)
                    e[i] = FD_STEP
                    cols.append((ca.mtimes(front_jac(theta + e, pn)[1].T, c) - base) / FD_STEP)
                D = ca.horzcat(*cols)
                Hthth = Hthth + 0.5 * (D + D.T)
            return ca.blockcat(
                [
                    [ca.triu(Hthth), ca.MX(n, 1), Htv],
                    [ca.MX(1, n), ca.sum2(htt), ca.MX(1, nv)],
                    [ca.MX(nv, n), ca.MX(nv, 1), ca.sparsity_cast(Hvv, sp_hvv)],
                ]
            )

        # Gradient of the Lagrangian (nlpsol's final multipliers), from the Jacobian.  In p: the
        # dual scale's entry; the numbers' entries are not formed (zero; the package reads no lam_p).
        grad_p = ca.vertcat(ca.sum2(facet_dp(z, V, t, *fargs, lam_rows)), ca.MX(N_NUMBERS, 1))
        nlp_grad = ca.Function(
            "nlp_grad",
            [x, p, lam_f, lam_g],
            [f, g_j, lam_f * grad_f + ca.mtimes(jac.T, lam_g), grad_p],
            ["x", "p", "lam_f", "lam_g"],
            ["f", "g", "grad_gamma_x", "grad_gamma_p"],
        )
        names_h = ["x", "p", "lam_f", "lam_g"]
        self.functions = {
            "nlp_f": ca.Function("nlp_f", [x, p], [f], ["x", "p"], ["f"]),
            "nlp_g": ca.Function("nlp_g", [x, p], [g], ["x", "p"], ["g"]),
            "nlp_grad_f": ca.Function("nlp_grad_f", [x, p], [f, grad_f], ["x", "p"], ["f", "grad_f_x"]),
            "nlp_jac_g": ca.Function("nlp_jac_g", [x, p], [g_j, jac], ["x", "p"], ["g", "jac_g_x"]),
            "nlp_hess_l": ca.Function(
                "nlp_hess_l", [x, p, lam_f, lam_g], [hessian(True)], names_h, ["triu_hess_gamma_x_x"]
            ),
            "nlp_hess_l_zero": ca.Function(
                "nlp_hess_l_zero", [x, p, lam_f, lam_g], [hessian(False)], names_h, ["triu_hess_gamma_x_x"]
            ),
        }
        self.functions["nlp_grad"] = nlp_grad
        self.functions["nlp"] = ca.Function("nlp", [x, p], [f, g], ["x", "p"], ["f", "g"])
        xc = ca.MX.sym("x", n + 1)
        pc = ca.MX.sym("p", N_NUMBERS)
        outs = front(xc[:n], pc)
        self.functions["nlp_check"] = ca.Function(
            "nlp_check",
            [xc, pc],
            list(outs[4:]),
            ["x", "p"],
            ["margin", "care_residual", "lyapunov_residual", "stability_defect", "hover_residual"],
        )
        self.functions["kkt_front"] = front
        self.lbg, self.ubg = row_bounds(self.sizes, n_rows + 2 * m + n_sp)
        self.n_w = nw
        self.build_seconds = time.perf_counter() - t0

    def solver(self, name: str, options: dict, hessian: str | None) -> ca.Function:
        """``nlpsol`` on CasADi's virtual machine (see :func:`make_nlpsol`)."""
        return make_nlpsol(self.functions, self.n_w, name, options, hessian)


def make_nlpsol(functions: dict, n_w: int, name: str, options: dict, hessian: str | None) -> ca.Function:
    """``nlpsol("ipopt")`` on ``functions`` (CasADi functions or externals of the generated library).

    ``hessian``: ``"nlp_hess_l"``, ``"nlp_hess_l_zero"`` or ``None`` (IPOPT's L-BFGS).
    """
    x = ca.MX.sym("x", n_w)
    p = ca.MX.sym("p", 1 + N_NUMBERS)
    nlp = {"x": x, "p": p, "f": functions["nlp_f"](x, p), "g": functions["nlp_g"](x, p)}
    opts = dict(options)
    opts.update({"jac_g": functions["nlp_jac_g"], "grad_f": functions["nlp_grad_f"]})
    if hessian is not None:
        opts["hess_lag"] = functions[hessian]
    return ca.nlpsol(name, "ipopt", nlp, opts)


def row_bounds(sizes: tuple, n_g: int) -> tuple[np.ndarray, np.ndarray]:
    """Row bounds: per facet 12 stationarity rows ``= 0`` and ``q_j − t² ≥ 0``; every later row ``≥ 0``."""
    n, m, nf = sizes
    lbg = np.zeros(n_g)
    ubg = np.full(n_g, np.inf)
    ubg[: (NX + 1) * nf].reshape(nf, NX + 1)[:, :NX] = 0.0
    return lbg, ubg


def facet_solution(w: np.ndarray, sizes: tuple, dual_scale: float) -> dict:
    """Facet primals and (unscaled) duals in ``w``: ``x`` (12, 8N), ``mu_lo``, ``mu_hi`` (4N, 8N), ``nu`` (8N).

    ``w = [θ (N); t; v_0; …; v_{8N−1}]`` with ``v_j = [x_j (12); μ^lo_j; μ^hi_j; ν_j]``
    (duals in units of ``dual_scale``).
    """
    n, m, nf = sizes
    V = np.asarray(w[n + 1 :], dtype=float).reshape(NX + 2 * m + 1, nf, order="F")
    return {
        "x": V[:NX].copy(),
        "mu_lo": dual_scale * V[NX : NX + m],
        "mu_hi": dual_scale * V[NX + m : NX + 2 * m],
        "nu": dual_scale * V[NX + 2 * m],
    }


def kkt_library(problem, options: CodegenOptions | None = None, out_dir=None, force: bool = False) -> dict:
    """Generate, compile and cache the C of the KKT NLP (:func:`.nlp_library.nlp_library`); its metadata."""
    from .nlp_library import nlp_library

    return nlp_library(
        problem,
        formulation="ipopt-kkt",
        options=options,
        form=f"v{KKT_FORMAT}",
        out_dir=out_dir,
        force=force,
        build=lambda prob, opts: KKTNLP(prob, opts),
    )
