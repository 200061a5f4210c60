"""The NLPs of the IPOPT formulations: options, spacing constraints and one builder per formulation.

See :mod:`.ipopt_epigraph` for the two formulations (reduced epigraph, embedded facet
KKT) and why they are exact.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from casadi_codesign.cost.derivatives import SensitivityCallback
from casadi_codesign.cost.problem import Problem
from casadi_codesign.errors import ParameterError
from casadi_codesign.vehicle.keepout import keepout_constraints

from .kkt_facets import dual_bound, dual_scale, facet_bounds, facet_matrix, hyperplane_start
from .nlp_builder import CallbackNlpBuilder, DualBound, NlpBounds, StartRejected, SymbolicNlp

__all__ = [
    "BUILDERS",
    "DUAL_BOX",
    "IPOPT_OPTIONS",
    "SUCCESS_STATUSES",
    "check_agree",
    "check_options",
    "nlp_options",
    "spacing_constraints",
]

SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: IPOPT return statuses that mean a start ran out of its budget (iterations or time).
BUDGET_STATUSES = ("Maximum_Iterations_Exceeded", "Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded")

#: Default IPOPT options (first derivatives exact, Hessian by L-BFGS).
IPOPT_OPTIONS = {
    "hessian_approximation": "limited-memory",
    "tol": 1e-10,
    "constr_viol_tol": 1e-10,
    # L-BFGS stalls near 1e-8 on the KKT formulation's degenerate dual directions; five
    # consecutive iterates at 1e-6 with constraints met to 1e-8 are accepted (and reported
    # as Solved_To_Acceptable_Level).
    "acceptable_tol": 1e-6,
    "acceptable_constr_viol_tol": 1e-8,
    "acceptable_iter": 5,
    "max_iter": 500,
    "print_level": 0,
    "sb": "yes",
    "mu_strategy": "adaptive",
    # Module angles are boxed to one smooth cell (between two outline vertices); the
    # pipeline is never evaluated outside it.
    "bound_relax_factor": 0.0,
}

#: Box on the facet duals of the ``ipopt-kkt`` formulations, in units of the hyperplane dual
#: ``2 (u_h - u_l) / σ_min²`` of the evenly spaced layout.
DUAL_BOX = 100.0


def spacing_constraints(problem: Problem, theta):
    """Keep-out rows (all must be >= 0), MX: module spacing, then payload clearance.

    Squared centre distances minus clearance² for every pair, and squared distances
    from every module disk centre to every outline edge minus (radius + gap)²
    (:func:`casadi_codesign.vehicle.keepout.keepout_constraints`; together equivalent
    to payload clearance >= 0).
    """
    n = problem.n_modules
    geom = problem.model.geometry(theta)
    centres, rotors = geom[0][:2, :], geom[1][:2, :]
    rows = []
    if n >= 2 and problem.clearance > 0:
        for i in range(n):
            for j in range(i + 1, n):
                dc = centres[:, i] - centres[:, j]
                rows.append(ca.dot(dc, dc) - problem.clearance**2)
    rows.append(keepout_constraints(problem.payload.outline, centres, rotors, problem.module))
    return ca.vertcat(*rows)


def check_options(starts, max_iter, ipopt_options):
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 1:
        raise ParameterError(f"starts must be a positive integer, got {starts!r}")
    if max_iter is not None and (isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1):
        raise ParameterError(f"max_iter must be a positive integer, got {max_iter!r}")
    if ipopt_options is not None and not isinstance(ipopt_options, dict):
        raise ParameterError(f"ipopt_options must be a dict of IPOPT options, got {type(ipopt_options).__name__}")


def check_agree(agree) -> None:
    """Refuse an ``agree`` that is not a positive integer or None."""
    if agree is not None and (isinstance(agree, bool) or not isinstance(agree, int) or agree < 1):
        raise ParameterError(
            f"agree must be a positive integer (starts that reach the best margin) or None, got {agree!r}"
        )


def nlp_options(max_iter, ipopt_options, defaults=None):
    ipopt = dict(IPOPT_OPTIONS)
    ipopt.update(defaults or {})
    if max_iter is not None:
        ipopt["max_iter"] = max_iter
    ipopt.update(ipopt_options or {})
    return {"ipopt": ipopt, "print_time": False, "error_on_fail": False}


class _ClosedForm(CallbackNlpBuilder):
    """``ipopt-closed-form-callback``: the reduced epigraph on the scipy pipeline's callbacks."""

    name = "ipopt-closed-form-callback"

    def build(self, second_order=None):
        n = self.problem.n_modules
        theta = ca.MX.sym("theta", n)
        t = ca.MX.sym("t")
        self.cb = SensitivityCallback(self.problem, ("slack", "sigma"), engine=self.engine, name="slack_sigma")
        slack, sigma = self.cb(theta)
        sig2 = ca.reshape(ca.repmat(sigma.T, 2, 1), 8 * n, 1)  # [σ0, σ0, σ1, σ1, ...]
        margin_rows = slack - t * sig2
        spacing = spacing_constraints(self.problem, theta)
        g = ca.vertcat(margin_rows, spacing)
        w = ca.vertcat(theta, t)
        ng = g.shape[0]
        bounds = NlpBounds(np.zeros(ng), np.full(ng, np.inf), np.full(n + 1, -np.inf), np.full(n + 1, np.inf))
        return SymbolicNlp(w, -t, g, bounds)

    def initial(self, theta0):
        s = self.engine(theta0)
        return np.concatenate([theta0, [s.margin - 1e-3 * abs(s.margin)]])


class _KKT(CallbackNlpBuilder):
    """``ipopt-kkt-callback``: the embedded facet-KKT NLP on the scipy pipeline's callbacks."""

    name = "ipopt-kkt-callback"
    _callbacks: tuple = ()
    # Newton steps: exact Hessian of the bilinear facet part, θθ block by forward
    # differences of the exact Jacobians (module docstring).  L-BFGS stalls here.
    # Duals start at 0 (hyperplane values): push them off their bounds only slightly.
    ipopt_defaults = {"hessian_approximation": "exact", "bound_push": 1e-6, "bound_frac": 1e-6, "mu_init": 1e-4}
    needs_hover_feasible_start = True
    second_order = "fd"
    # Two free phases per start (across kinks, where a differenced Hessian is meaningless;
    # they only have to reach the right cell): Newton steps without the θθ block, and
    # L-BFGS; each is followed by the boxed phase with the differenced θθ block.
    free_phases = (("zero", 60, {}), (None, 200, {"hessian_approximation": "limited-memory"}))

    def build(self, second_order=None):
        n = self.problem.n_modules
        m = 4 * n
        nf = 2 * m
        self.sizes = (n, m, nf)
        theta = ca.MX.sym("theta", n)
        t = ca.MX.sym("t")
        X = ca.MX.sym("x", 12, nf)  # facet primals, one column per facet
        mu_lo = ca.MX.sym("mu_lo", m, nf)
        mu_hi = ca.MX.sym("mu_hi", m, nf)
        nu = ca.MX.sym("nu", 1, nf)
        # Duals are NLP variables in units of the hyperplane dual 2 (u_h - u_l) / σ_min² of the
        # evenly spaced layout, so they are O(1) whatever the payload.
        self.dual_scale = dual_scale(self.problem, self.engine)
        mu_lo_s, mu_hi_s, nu_s = mu_lo, mu_hi, nu
        mu_lo, mu_hi, nu = self.dual_scale * mu_lo_s, self.dual_scale * mu_hi_s, self.dual_scale * nu_s
        self.cb = SensitivityCallback(
            self.problem,
            ("ubar", "K", "P"),
            engine=self.engine,
            name="ubar_K_P",
            second_order=second_order or self.second_order,
        )
        self._callbacks = (*self._callbacks, self.cb)  # keep every NLP's Callback alive
        ubar, K, P = self.cb(theta)
        E, bound = facet_matrix(m), facet_bounds(self.problem)
        Lam = mu_lo - mu_hi + ca.repmat(nu, m, 1) * E
        stationarity = 2 * X + ca.mtimes(P, Lam)
        ubar_k = ca.mtimes(E.T, ubar)  # ū_k(j) per facet
        q = (
            0.5 * ca.sum1(Lam * ca.mtimes(K, X))
            + ca.mtimes((ubar - self.problem.u_max).T, mu_hi)
            + ca.mtimes((self.problem.u_min - ubar).T, mu_lo)
            + nu * (ca.DM(bound).T - ubar_k.T)
        )
        bound_rows = q.T - t**2
        # Hover thrust inside the box: the facet QPs measure a margin only from inside.
        hover_rows = ca.vertcat(ubar - self.problem.u_min, self.problem.u_max - ubar)
        spacing = spacing_constraints(self.problem, theta)
        g = ca.vertcat(ca.vec(stationarity), bound_rows, hover_rows, spacing)
        w = ca.vertcat(theta, t, ca.vec(X), ca.vec(mu_lo_s), ca.vec(mu_hi_s), nu_s.T)
        nw = w.shape[0]
        lbw = np.full(nw, -np.inf)
        ubw = np.full(nw, np.inf)
        lbw[n] = 0.0  # t >= 0
        off = n + 1 + 12 * nf
        lbw[off : off + 2 * m * nf] = 0.0  # mu_lo, mu_hi >= 0
        # Dual box (see module docstring): any box keeps q_j a valid lower bound.
        ubw[off:] = DUAL_BOX
        lbw[off + 2 * m * nf :] = -DUAL_BOX
        n_eq = 12 * nf
        n_ineq = nf + 2 * m + spacing.shape[0]
        lbg = np.zeros(n_eq + n_ineq)
        ubg = np.concatenate([np.zeros(n_eq), np.full(n_ineq, np.inf)])
        return SymbolicNlp(w, -t, g, NlpBounds(lbg, ubg, lbw, ubw))

    def initial(self, theta0):
        n, m, nf = self.sizes
        s = self.engine(theta0)
        if s.margin <= 0:
            raise StartRejected(
                f"start infeasible for hover: hover thrust outside the rotor limits "
                f"(closed-form margin {s.margin:.3g} <= 0)"
            )
        X, nu = hyperplane_start(self.problem, s.ubar, s.P, s.sigma)
        zeros = np.zeros(m * nf)
        return np.concatenate([theta0, [0.999 * s.margin], X.ravel(order="F"), zeros, zeros, nu / self.dual_scale])

    def dual_bound(self, w: np.ndarray) -> DualBound:
        """Certified lower bound ``min_j sqrt(q_j)`` recomputed exactly at θ, and the duality gap at the binding facet."""
        n, m, nf = self.sizes
        off = n + 1 + 12 * nf
        ds = self.dual_scale
        mu_lo = ds * w[off : off + m * nf].reshape(m, nf, order="F")
        mu_hi = ds * w[off + m * nf : off + 2 * m * nf].reshape(m, nf, order="F")
        nu = ds * w[off + 2 * m * nf :]
        fb = dual_bound(self.problem, self.engine(self.theta_of(w)), mu_lo, mu_hi, nu)
        return DualBound(fb.bound, fb.gap)


#: NLP builders by formulation name.
BUILDERS = {"ipopt-closed-form-callback": _ClosedForm, "ipopt-kkt-callback": _KKT}
