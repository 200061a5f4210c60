r"""Adjoint first derivatives of the closed-form rows, and keep-out rows as mapped per-module kernels.

For :class:`.symbolic_nlp.SymbolicNLP` at large N.  The forward Jacobian of the margin
rows takes N directions, each through two Smith series and products with the full
``B`` (12 × 4N) and its Jacobian (48N × N, dense: every entry depends on every angle
through the centre of mass and the inertia), an O(N²) graph.  Here the rows are
written as functions of one module's angle and 14 globals, and the globals' Jacobian
is formed by 10 adjoint solves, so the graph grows like N and the generated C stays
nearly the same size for every N.

Structure
    The rotor thrusts enter the dynamics only through the wrench ``M(θ) u``
    (:func:`casadi_codesign.cost.codegen.symbolic.wrench_front_sx`): ``B = B_w M`` with
    ``B_w`` 12 × 4, and rotor ``k``'s column ``m_k`` of ``M`` depends only on its own
    module's angle ``θ_i`` and pose: reach ``ρ_i`` (the centre's distance from ``O``; torques
    are about ``O``) and rod direction ``ψ_i`` (:mod:`casadi_codesign.vehicle.mount`).  With :math:`P = X S_2 X / r^4` (CARE solution ``X``, closed-loop
    Lyapunov solution ``S_2``), :math:`H = B_w^T P B_w` (4 × 4) and
    :math:`v = (M M^T)^{-1} b` (4),

    .. math:: \sigma_k^2 = m_k^T H m_k, \qquad \bar u_k = m_k^T v,

    so every margin row is a function of ``θ_i``, ``ρ_i`` and the globals
    ``g = [h; v]`` (``h`` the 10 entries of ``H`` on and above the diagonal):
    ``rows(θ_i, ρ_i, ψ_i, g, t)``, one SX kernel mapped over the modules.  The pose
    ``(ρ_i, ψ_i)(θ_i)`` (a piecewise expression over the mount curve's pieces) is a second
    mapped kernel, and the model is written in ``(θ, ρ, ψ)``
    (:meth:`.RigidBodyModel.reach_parametric`), a small expression.

Jacobian
    :math:`J = \partial\mathrm{rows}/\partial\theta + (\partial\mathrm{rows}/\partial g)\,
    dg/d\theta` with ``dg/dθ`` 14 × N: ``dv/dθ`` by CasADi's AD of the front, and for each
    entry :math:`h_{ab} = \langle E_{ab}, H\rangle` (``E_ab`` the symmetric basis,
    :math:`W = B_w E_{ab} B_w^T`) two adjoint Lyapunov equations with the closed loop
    :math:`A_f`,

    .. math:: A_f^T\Lambda + \Lambda A_f + X W X / r^4 = 0, \qquad
              A_f\Gamma + \Gamma A_f^T + V_X = 0,\quad
              V_X = (W X S_2 + S_2 X W)/r^4 - (G\Lambda S_2 + S_2\Lambda G),

    solved by the Smith series with the Cayley factors already formed (the same as
    the exact Hessian's, :func:`.symbolic_nlp._exact_lagrangian_hessian`), give

    .. math:: dh_{ab} = \langle W_A, dA\rangle + \langle W_G, dG\rangle
              + \langle \Lambda, dC\rangle + 2\langle P B_w E_{ab}, dB_w\rangle,

    :math:`W_A = 2\Lambda S_2 + 2X\Gamma`,
    :math:`W_G = -(\Lambda S_2 X + X S_2\Lambda) - X\Gamma X`, :math:`C = B_d B_d^T`:
    one reverse-mode SX gradient of the front, mapped over the 10 weight sets.  Each
    series is the adjoint of the truncated forward series it replaces (Riccati count
    for ``Γ``, Lyapunov count for ``Λ``), so both Jacobians agree to rounding.

Keep-out rows
    :func:`keepout_rows`: the rows of :func:`.ipopt_nlp.spacing_constraints` (module
    spacing of every pair, then every (disk, outline edge) pair of every module) in the
    same order, from one per-module kernel (centre, its derivative, the module's
    ``5 × edges`` rows and their derivatives) mapped over the modules, the pair rows
    formed from the mapped centres, and the sparse Jacobian assembled from the kernels'
    outputs; written out instead, the 7,680 keep-out rows of 64 modules on a 24-gon were
    most of the generated C.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from casadi_codesign.cost.codegen import symbolic as cg_sym
from casadi_codesign.cost.codegen.numbers import Numbers, graph_numbers, number_vector
from casadi_codesign.vehicle.keepout import keepout_constraints
from casadi_codesign.vehicle.rigid_body import NX

__all__ = ["ADJOINT_FROM", "COUPLED_ACTUATIONS", "JACOBIANS", "H_ENTRIES", "ReachFront", "adjoint_rows", "keepout_rows"]

#: Forms of the constraint Jacobian of :class:`.symbolic_nlp.SymbolicNLP`: ``"forward"`` (N
#: directions), ``"adjoint"`` (10 adjoint solves, this module), or ``"auto"``.
JACOBIANS = ("auto", "forward", "adjoint")

#: ``"auto"`` picks the adjoint Jacobian from this many modules on (L-BFGS Hessian and a model
#: with the wrench structure): 10 adjoint pairs of Smith series replace N forward pairs.
ADJOINT_FROM = 11
#: Actuation modes whose commanded wrench map ``M P`` couples the modules (a shared torque
#: command, :mod:`casadi_codesign.vehicle.actuation`): the forward Jacobian serves them.
COUPLED_ACTUATIONS = ("module-thrust", "module-collective")

#: The 10 entries ``(a, b)``, ``a ≤ b``, of the symmetric 4 × 4 ``H = B_wᵀ P B_w``, in the order of ``h``.
H_ENTRIES = tuple((a, a) for a in range(4)) + tuple((a, b) for a in range(4) for b in range(a + 1, 4))


def _basis(a: int, b: int) -> np.ndarray:
    """Symmetric ``E`` with ``⟨E, H⟩ = H[a, b]`` for symmetric ``H``."""
    E = np.zeros((4, 4))
    E[a, b] += 0.5
    E[b, a] += 0.5
    return E


def _sym_from_entries(h):
    """The symmetric 4 × 4 matrix of the 10 entries ``h`` (:data:`H_ENTRIES`), SX."""
    H = ca.SX(4, 4)
    for k, (a, b) in enumerate(H_ENTRIES):
        H[a, b] = h[k]
        H[b, a] = h[k]
    return H


class ReachFront:
    r"""The model of ``problem`` as SX functions of ``(θ, ρ, ψ)`` and one-module kernels (module docstring).

    Attributes
    ----------
    reach : casadi.Function
        ``angle (rad) → (ρ (m), dρ/dangle (m/rad), ψ (rad), dψ/dangle)``: one module's pose.
    front : casadi.Function
        ``(θ (N), ρ (N), ψ (N)) → (A, G, B_d, B_w (12 × 4), M (4 × 4N), v (4), hover residual)``.
    front_gradient : casadi.Function
        ``(θ, ρ, ψ, W_A, W_G, W_C, W_Bw) → (∂φ/∂θ, ∂φ/∂ρ, ∂φ/∂ψ)`` (N each) of
        :math:`\phi = \langle W_A, A\rangle + \langle W_G, G\rangle + \langle W_C, B_dB_d^T\rangle
        + \langle W_{B_w}, B_w\rangle`, weights held fixed (reverse mode).
    b_jacobian : casadi.Function
        ``(θ, ρ, ψ) → (∂b/∂θ, ∂b/∂ρ, ∂b/∂ψ)`` (4 × N each) of the hover wrench; with the rows
        kernel's ``d(M_i M_iᵀ) v``, :math:`dv = (M M^T)^{-1}(db - d(MM^T)\,v)`.
    solve4 : casadi.Function
        ``(S (4 × 4, positive definite), R (4 × N)) → S⁻¹ R`` (Gaussian elimination in SX).
    rows : casadi.Function
        ``(angle, ρ_i, dρ_i, ψ_i, dψ_i, h (10), v (4), t) → (rows, d rows/d angle, (d rows/d g)ᵀ (14 × r),
        d rows/dt, d(M_i M_iᵀ v)/d angle (4))`` of one module, ``M_i`` its 4 columns of ``M``
        and ``v`` held fixed in the last output: ``r = 8`` rows ``s − tσ``, rotor by rotor,
        lower facet then upper, or ``r = 16`` for ``form="squared"`` (``s² − t²σ²`` for the 8
        facets, then ``s``); angle derivatives are total ones, through ``ρ_i`` and ``ψ_i`` too.

    Use :meth:`build`, which returns ``None`` for a model without this structure.
    """

    def __init__(self, problem, form: str = "sqrt"):
        n = problem.n_modules
        model = problem.model
        # The problem's numbers are the parameters p of every function but the pose kernel (shape only).
        num = Numbers.symbols()
        pn = num.p
        ex = model.numbers_parametric(num.model)["reach"]
        theta, rho, psi, u = ex["theta"], ex["reach"], ex["rod_yaw"], ex["u"]
        angle = ca.SX.sym("angle")
        r_expr, y_expr = model.pose(angle)
        self.reach = ca.Function(
            "k_reach",
            [angle],
            [r_expr, ca.densify(ca.jacobian(r_expr, angle)), y_expr, ca.densify(ca.jacobian(y_expr, angle))],
            ["angle"],
            ["reach", "d_reach", "rod_yaw", "d_rod_yaw"],
        )

        M, b = ex["M"], ex["b"]
        M1_inv = ca.inv(M[:, :4])
        u_star = ca.vertcat(ca.mtimes(M1_inv, b), ca.SX.zeros(4 * n - 4))
        A = ca.substitute(ex["A"], u, u_star)
        Bd = ca.substitute(ex["Bd"], u, u_star)
        Bw = ca.mtimes(ca.substitute(ex["B"][:, :4], u, u_star), M1_inv)
        MMt = cg_sym.symmetrized(ca.mtimes(M, M.T))
        v = ca.solve(MMt, b)
        hover = cg_sym.frobenius(ca.mtimes(MMt, v) - b) / cg_sym.frobenius(b)
        r2 = num.r**2
        G = cg_sym.symmetrized(ca.mtimes([Bw, MMt, Bw.T]) / r2)
        names = ["A", "G", "Bd", "Bw", "M", "v", "hover"]
        self.front = ca.Function(
            "front_reach",
            [theta, rho, psi, pn],
            [A, G, Bd, Bw, ca.densify(M), v, hover],
            ["theta", "reach", "rod_yaw", "p"],
            names,
        )
        WA, WG, WC = (ca.SX.sym(f"w{c}", NX, NX) for c in "AGC")
        WBw = ca.SX.sym("wBw", NX, 4)
        phi = ca.dot(WA, A) + ca.dot(WG, G) + ca.dot(WC, ca.mtimes(Bd, Bd.T)) + ca.dot(WBw, Bw)
        self.front_gradient = ca.Function(
            "front_reach_grad",
            [theta, rho, psi, WA, WG, WC, WBw, pn],
            [ca.gradient(phi, theta), ca.gradient(phi, rho), ca.gradient(phi, psi)],
            ["theta", "reach", "rod_yaw", "w_A", "w_G", "w_C", "w_Bw", "p"],
            ["d_theta", "d_reach", "d_rod_yaw"],
        )
        # dv = (M Mᵀ)⁻¹ (db − d(M Mᵀ) v): db here, d(M Mᵀ) v module by module (rows kernel), the solve in MX.
        self.b_jacobian = ca.Function(
            "b_jac",
            [theta, rho, psi, pn],
            [ca.jacobian(b, theta), ca.jacobian(b, rho), ca.jacobian(b, psi)],
            ["theta", "reach", "rod_yaw", "p"],
            ["d_theta", "d_reach", "d_rod_yaw"],
        )
        S4, R4 = ca.SX.sym("S", 4, 4), ca.SX.sym("R", 4, n)
        self.solve4 = ca.Function("k_solve4", [S4, R4], [cg_sym.solve_sx(S4, R4)])

        # One module's rows: module 0's columns of M at (angle, ρ); every module has the same expression.
        rho_i, drho_i = ca.SX.sym("reach_i"), ca.SX.sym("d_reach_i")
        psi_i, dpsi_i = ca.SX.sym("rod_yaw_i"), ca.SX.sym("d_rod_yaw_i")
        h, vv, t = ca.SX.sym("h", 10), ca.SX.sym("v", 4), ca.SX.sym("t")
        m_cols = ca.Function("m_cols", [theta, rho, psi, pn], [M[:, :4]])(
            ca.vertcat(angle, ca.SX.zeros(n - 1)),
            ca.vertcat(rho_i, ca.SX.zeros(n - 1)),
            ca.vertcat(psi_i, ca.SX.zeros(n - 1)),
            pn,
        )
        Hs = _sym_from_entries(h)
        ubar = ca.mtimes(m_cols.T, vv)
        sig2 = ca.sum1(m_cols * ca.mtimes(Hs, m_cols)).T
        lower, upper = ubar - num.u_min, num.u_max - ubar
        slack = ca.vec(ca.horzcat(lower, upper).T)
        sig2_rows = ca.vec(ca.horzcat(sig2, sig2).T)
        if form == "squared":
            rows = ca.vertcat(slack**2 - t**2 * sig2_rows, slack)
        else:
            rows = slack - t * ca.sqrt(sig2_rows)
        d_angle = ca.jacobian(rows, angle) + ca.jacobian(rows, rho_i) * drho_i + ca.jacobian(rows, psi_i) * dpsi_i
        mmv = ca.mtimes(m_cols, ca.mtimes(m_cols.T, vv))
        d_mmv = ca.jacobian(mmv, angle) + ca.jacobian(mmv, rho_i) * drho_i + ca.jacobian(mmv, psi_i) * dpsi_i
        outs = (d_angle, ca.jacobian(rows, ca.vertcat(h, vv)).T, ca.jacobian(rows, t), d_mmv)
        self.rows = ca.Function(
            "k_module_rows",
            [angle, rho_i, drho_i, psi_i, dpsi_i, h, vv, t, pn],
            [rows, *(ca.densify(z) for z in outs)],
            ["angle", "reach", "d_reach", "rod_yaw", "d_rod_yaw", "h", "v", "t", "p"],
            ["rows", "d_angle", "d_globals_T", "d_t", "d_mmv"],
        )
        self.n_rows = rows.shape[0]
        self.form = form

    @staticmethod
    def build(problem, form: str = "sqrt") -> ReachFront | None:
        """The front of ``problem``, or ``None`` when its model does not have the wrench structure.

        Checked numerically against the written-out front (:func:`.problem_sx`) at two
        layouts, relative 1e-9: ``A``, ``G``, ``B_d``, ``B = B_w M`` and ``ū = Mᵀ v``.  ``None``
        also under an actuation whose commands couple the modules (:data:`COUPLED_ACTUATIONS`).
        """
        n = problem.n_modules
        if problem.actuation in COUPLED_ACTUATIONS:
            # M P couples the modules (a shared torque command): module i's columns are not one
            # expression of its own angle, which the per-module rows kernel assumes.
            return None
        rf = ReachFront(problem, form)  # a singular first mixer gives non-finite values: refused below
        ref = cg_sym.problem_sx(problem)
        p = number_vector(problem, 1.0)  # the shift does not enter the front
        rng = np.random.default_rng(1)
        for th in (problem.evenly_spaced(), problem.evenly_spaced() + rng.uniform(-0.3, 0.3, n)):
            poses = [rf.reach(a) for a in th]
            rho = np.array([float(p[0]) for p in poses])
            psi = np.array([float(p[2]) for p in poses])
            got = dict(zip(rf.front.name_out(), (o.full() for o in rf.front(th, rho, psi, p))))
            want = dict(zip(ref.name_out(), (o.full() for o in ref(th))))
            pairs = [
                (got["A"], want["A"]),
                (got["G"], want["G"]),
                (got["Bd"], want["Bd"]),
                (got["Bw"] @ got["M"], want["B"]),
                (got["M"].T @ got["v"], want["ubar"]),
            ]
            for x, y in pairs:
                if not np.allclose(x, y, rtol=1e-9, atol=1e-9 * max(1.0, float(np.abs(y).max()))):
                    return None
        return rf


def adjoint_rows(problem, rf: ReachFront, k, theta, t, opts, doubling_core, smith, numbers=None):
    r"""Margin rows, their Jacobian in ``[θ; t]`` and the check outputs, with the adjoint Jacobian (MX).

    ``k`` are the SX kernels of the generated cost, ``doubling_core`` and ``smith`` the
    doubling solves and the Smith series of :mod:`.symbolic_nlp`; ``numbers`` (MX
    :class:`~casadi_codesign.cost.codegen.numbers.Numbers`) the problem's numbers as
    parameters (default: its values).  Returns ``(rows, jacobian, margin, care, lyap,
    stability, hover)``.
    """
    n = problem.n_modules
    if numbers is None:
        numbers = Numbers(ca.DM(number_vector(problem, opts.shift)))
    Q, r, u_min, u_max, gamma = graph_numbers(problem, opts.shift, numbers)
    pn = numbers.p
    r4 = r**4
    rho, drho, psi, dpsi = rf.reach.map(n, "serial")(theta.T)  # (1, N) each
    rho_c, psi_c = rho.T, psi.T
    A, G, Bd, Bw, M, v, hover = rf.front(theta, rho_c, psi_c, pn)
    C = ca.mtimes(Bd, Bd.T)
    X, care, Af, Mg, phis, stability, ric_phis, lyap_phis, S2, lyap, S2X = doubling_core(k, A, G, Q, C, opts, gamma)
    P = k["sym_mtm"](X, S2X) / r4
    PBw = ca.mtimes(P, Bw)
    H = ca.mtimes(Bw.T, PBw)
    H = (H + H.T) / 2
    h = ca.vertcat(*[H[a, b] for a, b in H_ENTRIES])
    rows, d_angle, d_gT, d_t, d_mmv = rf.rows.map(n, "serial")(theta.T, rho, drho, psi, dpsi, h, v, t, pn)
    r = rf.n_rows
    # Adjoint solves, one per entry of H (module docstring).
    weights = {"A": [], "G": [], "C": [], "Bw": []}
    for a, b in H_ENTRIES:
        E = ca.DM(_basis(a, b))
        W = ca.mtimes([Bw, E, Bw.T])
        Lam = smith(k, Mg, lyap_phis, ca.mtimes([X, W, X]) / r4, gamma, transpose=True)
        S2XW = ca.mtimes(S2X, W)
        S2LG = ca.mtimes(S2, ca.mtimes(Lam, G))
        V_X = (S2XW + S2XW.T) / r4 - (S2LG + S2LG.T)
        Gam = smith(k, Mg, ric_phis, V_X, gamma, transpose=False)
        LS2X = ca.mtimes(Lam, S2X)
        weights["A"].append(2 * ca.mtimes(Lam, S2) + 2 * ca.mtimes(X, Gam))
        weights["G"].append(-(LS2X + LS2X.T) - ca.mtimes([X, Gam, X]))
        weights["C"].append(Lam)
        weights["Bw"].append(2 * ca.mtimes(PBw, E))
    n_h = len(H_ENTRIES)
    g_theta, g_rho, g_psi = rf.front_gradient.map(n_h, "serial")(
        theta, rho_c, psi_c, *(ca.horzcat(*weights[c]) for c in ("A", "G", "C", "Bw")), pn
    )
    Dh = (g_theta + g_rho * ca.repmat(drho.T, 1, n_h) + g_psi * ca.repmat(dpsi.T, 1, n_h)).T  # (10, N)
    b_theta, b_rho, b_psi = rf.b_jacobian(theta, rho_c, psi_c, pn)
    MMt = ca.mtimes(M, M.T)
    db = b_theta + b_rho * ca.repmat(drho, 4, 1) + b_psi * ca.repmat(dpsi, 4, 1)
    Dv = rf.solve4((MMt + MMt.T) / 2, db - d_mmv)  # (4, N)
    block = ca.Sparsity(r * n, n, list(range(0, r * n + 1, r)), list(range(r * n)))
    J_theta = ca.MX(block, ca.vec(d_angle)) + ca.mtimes(d_gT.T, ca.vertcat(Dh, Dv))
    J = ca.horzcat(J_theta, ca.vec(d_t))
    g = ca.vec(rows)
    if rf.form == "squared":
        # Module-major (module i: its 8 squared rows, then its 8 slacks) to [all squared rows; all slacks].
        perm = np.arange(r * n).reshape(n, 2, 8).transpose(1, 0, 2).ravel().tolist()
        g, J = g[perm], J[perm, :]
    ubar = ca.mtimes(M.T, v)
    sigma = ca.sqrt(ca.fmax(ca.sum1(M * ca.mtimes(H, M)).T, 0))
    lower, upper = ubar - u_min, u_max - ubar
    dist = ca.vec(ca.horzcat(lower / sigma, upper / sigma).T)
    return g, J, ca.mmin(dist), care, lyap, stability, hover


def keepout_rows(problem, theta):
    """Rows of :func:`.ipopt_nlp.spacing_constraints` at ``theta`` (MX) and their sparse Jacobian, compactly.

    Module spacing ``|c_i − c_j|² − clearance²`` of every pair ``i < j``, then the
    ``5 × edges`` (disk, edge) rows of every module (:func:`.keepout.keepout_constraints`),
    in that function's order, all ``≥ 0``; the module kernel is mapped (module
    docstring).  Returns ``(rows, jacobian)`` (``jacobian``: rows × N, sparse).
    """
    n = problem.n_modules
    angle = ca.SX.sym("angle")
    centres, rotors = problem.model.geometry(ca.vertcat(angle, ca.SX.zeros(n - 1)))[:2]
    c, rot = centres[:2, 0], rotors[:2, :4]
    ko = keepout_constraints(problem.payload.outline, c, rot, problem.module)
    outs = [ca.densify(z) for z in (c, ca.jacobian(c, angle), ko, ca.jacobian(ko, angle))]
    kernel = ca.Function("k_module_keepout", [angle], outs, ["angle"], ["centre", "d_centre", "keepout", "d_keepout"])
    C, dC, K, dK = kernel.map(n, "serial")(theta.T)
    n_ko = ko.shape[0]
    rows, values, row_idx, col_idx = [], [], [], []
    n_pairs = 0
    if n >= 2 and problem.clearance > 0:
        first, second = (x.tolist() for x in np.triu_indices(n, 1))
        n_pairs = len(first)
        D = C[:, first] - C[:, second]
        rows.append(ca.sum1(D * D).T - problem.clearance**2)
        values += [2 * ca.sum1(D * dC[:, first]).T, -2 * ca.sum1(D * dC[:, second]).T]
        row_idx += [np.arange(n_pairs), np.arange(n_pairs)]
        col_idx += [np.array(first), np.array(second)]
    rows.append(ca.vec(K))
    values.append(ca.vec(dK))
    row_idx.append(n_pairs + np.arange(n * n_ko))
    col_idx.append(np.repeat(np.arange(n), n_ko))
    ri, ci = np.concatenate(row_idx), np.concatenate(col_idx)
    order = np.lexsort((ri, ci))  # column-major: the nonzero order of a CasADi sparsity
    sp = ca.Sparsity.triplet(n_pairs + n * n_ko, n, ri[order].tolist(), ci[order].tolist())
    nz = ca.vertcat(*values)[order.tolist()]
    return ca.vertcat(*rows), ca.MX(sp, nz)
