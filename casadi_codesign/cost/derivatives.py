r"""Exact derivatives of the pipeline with respect to the layout θ (implicit differentiation).

The pipeline (paper Alg. 1) is

.. math::
    \theta \;\to\; \bar u = M^T (M M^T)^{-1} b,\; A, B, B_d \;\to\; S_1 \text{ (CARE)},\;
    K = R^{-1} B^T S_1 \;\to\; S_2 \text{ (Lyapunov of } A_f = A - BK) \;\to\;
    \sigma_k^2 = (K S_2 K^T)_{kk} \;\to\; h_j = \text{slack}_j / \sigma_k .

``A``, ``B``, ``B_d`` and the minimum-norm hover thrust :math:`\bar u` are CasADi
``SX`` expressions of θ (:mod:`casadi_codesign.vehicle.rigid_body`), so their Jacobians come from CasADi's AD.
The two matrix equations are differentiated implicitly.  For a direction
:math:`\dot\theta = e_i`, with :math:`G = B R^{-1} B^T`:

* CARE :math:`A^T S_1 + S_1 A - S_1 G S_1 + Q = 0` gives the Lyapunov equation

  .. math:: A_f^T \dot S_1 + \dot S_1 A_f = -(\dot A^T S_1 + S_1 \dot A - S_1 \dot G S_1),
            \qquad \dot G = (\dot B B^T + B \dot B^T)/r^2 ;

* :math:`\dot K = (\dot B^T S_1 + B^T \dot S_1)/r^2`,
  :math:`\dot A_f = \dot A - \dot B K - B \dot K`;
* :math:`A_f S_2 + S_2 A_f^T + B_d B_d^T = 0` gives

  .. math:: A_f \dot S_2 + \dot S_2 A_f^T = -(\dot A_f S_2 + S_2 \dot A_f^T + \dot B_d B_d^T + B_d \dot B_d^T);

* :math:`\dot\Sigma_{kk} = 2 (\dot K S_2 K^T)_{kk} + (K \dot S_2 K^T)_{kk}`,
  :math:`\dot\sigma_k = \dot\Sigma_{kk} / (2\sigma_k)`,
  :math:`\dot h_j = \dot{\text{slack}}_j/\sigma_k - \text{slack}_j \dot\sigma_k/\sigma_k^2`;
* :math:`\dot J^* = 2\,\mathrm{tr}(\dot B_d^T S_1 B_d) + \mathrm{tr}(B_d^T \dot S_1 B_d)`.

Each direction costs two Lyapunov solves with :math:`A_f` (one transposed).  Both
use the same 144 × 144 Kronecker operator :math:`I \otimes A_f^T + A_f^T \otimes I`
(the second is its transpose), so it is LU-factored once per layout and the 2N
solves are back-substitutions.  The operator is invertible because :math:`A_f` is
Hurwitz (no two eigenvalues sum to zero).

The saturation margin is :math:`\min_j h_j`, a minimum of 8N smooth terms: it is
differentiable only where one term attains the minimum.  :attr:`Sensitivity.margin_gradient`
is the gradient of the attaining term (a Clarke subgradient); gradient-based
formulations use the smooth terms themselves (:mod:`formulations.ipopt_epigraph`).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

from .. import interrupts
from ..control.lqr import closed_loop_covariance, controllability_defect, lqr
from ..errors import CodesignError, RiccatiError
from .callbacks import ErrorForwardingCallback
from .margin import SIGMA_FLOOR

__all__ = ["Sensitivity", "SensitivityEngine", "SensitivityCallback", "OUTPUTS"]


@dataclass(frozen=True)
class Sensitivity:
    """Values of the pipeline at one layout and their derivatives with respect to θ.

    Derivative arrays have the θ index **last**: ``dK[:, :, i] = ∂K/∂θ_i``.

    Attributes
    ----------
    theta : ndarray, shape (N,)
    ubar, dubar : ndarray, shapes (4N,), (4N, N)
        Minimum-norm hover thrust (N) and its Jacobian.
    A, B, Bd : ndarray
        Linear model at hover, shapes (12, 12), (12, 4N), (12, 6).
    S1, dS1 : ndarray, shapes (12, 12), (12, 12, N)
        Riccati solution and derivative.
    K, dK : ndarray, shapes (4N, 12), (4N, 12, N)
        LQR gain and derivative.
    S2, dS2 : ndarray, shapes (12, 12), (12, 12, N)
        Closed-loop state covariance and derivative.
    sigma, dsigma : ndarray, shapes (4N,), (4N, N)
        Rotor thrust standard deviations :math:`\\sqrt{\\Sigma_u[k,k]}` (N) and Jacobian.
    slack, dslack : ndarray, shapes (8N,), (8N, N)
        Facet slacks ``[ū_0 - u_l, u_h - ū_0, ū_1 - u_l, ...]`` (N) and Jacobian.
    facets, dfacets : ndarray, shapes (8N,), (8N, N)
        The closed form's smooth terms :math:`h_j = \\text{slack}_j/\\sigma_{k(j)}` and Jacobian.
    h2_cost, dh2_cost : float, ndarray shape (N,)
        :math:`J^*` and gradient.
    """

    theta: np.ndarray
    ubar: np.ndarray
    dubar: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Bd: np.ndarray
    S1: np.ndarray
    dS1: np.ndarray
    K: np.ndarray
    dK: np.ndarray
    S2: np.ndarray
    dS2: np.ndarray
    sigma: np.ndarray
    dsigma: np.ndarray
    slack: np.ndarray
    dslack: np.ndarray
    facets: np.ndarray
    dfacets: np.ndarray
    h2_cost: float
    dh2_cost: np.ndarray

    @property
    def margin(self) -> float:
        """Closed-form margin :math:`\\min_j h_j` (equal to ``Problem.evaluate(...).margin_closed_form``)."""
        return float(np.min(self.facets))

    @property
    def margin_gradient(self) -> np.ndarray:
        """Gradient of the attaining smooth term (the margin's gradient where the min is unique)."""
        return self.dfacets[int(np.argmin(self.facets))]

    @property
    def P(self) -> np.ndarray:
        """:math:`S_2 K^T` (12 × 4N): the factor-free form of the input covariance, ``Σ_u = K P``."""
        return self.S2 @ self.K.T

    @property
    def dP(self) -> np.ndarray:
        return np.einsum("abi,cb->aci", self.dS2, self.K) + np.einsum("ab,cbi->aci", self.S2, self.dK)


class SensitivityEngine:
    """Evaluates :class:`Sensitivity` for layouts of one :class:`~casadi_codesign.cost.Problem`.

    The last few layouts are cached (an NLP solver asks for values and Jacobians at the
    same point); :attr:`n_evaluations` counts the pipeline passes actually computed.
    """

    def __init__(self, problem, cache_size: int = 8):
        self.problem = problem
        self.n_evaluations = 0
        self._cache: OrderedDict[bytes, Sensitivity] = OrderedDict()
        self._cache_size = cache_size
        model = problem.model
        theta, u = model.symbols["theta"], model.symbols["u"]
        ex = model.expressions
        M, b = ex["M"], ex["b"]
        # Minimum-norm hover thrust (M has full row rank 4 for every layout that can hover).
        ubar = ca.mtimes(M.T, ca.solve(ca.mtimes(M, M.T), b))
        A, B, Bd = (ca.substitute(ex[k], u, ubar) for k in ("A", "B", "Bd"))
        outs = [ubar, A, B, Bd]
        jacs = [ca.jacobian(ca.vec(z), theta) for z in outs]
        self._linear = ca.Function("linear_model_sensitivity", [theta], outs + jacs)
        self._Q = problem.Q
        self._r2 = float(problem.weights.input) ** 2
        self._u_min, self._u_max = problem.u_min, problem.u_max

    def __call__(self, theta) -> Sensitivity:
        interrupts.check()  # a search on the engine stops at its next point after a stop signal
        th = self.problem.model.check_theta(theta)
        key = th.tobytes()
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        sens = self._compute(th)
        self._cache[key] = sens
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return sens

    def _compute(self, th: np.ndarray) -> Sensitivity:
        self.n_evaluations += 1
        N = th.size
        m = 4 * N
        res = self._linear(th)
        ubar = res[0].full().ravel()
        A, B, Bd = res[1].full(), res[2].full(), res[3].full()
        dubar = res[4].full()
        dA = res[5].full().reshape(12, 12, N, order="F")
        dB = res[6].full().reshape(12, m, N, order="F")
        dBd = res[7].full().reshape(12, Bd.shape[1], N, order="F")
        if controllability_defect(A, B).size:
            raise RiccatiError(
                f"the control Riccati equation has no stabilizing solution at theta={th.tolist()}: "
                f"{self.problem.diagnose_uncontrollable(th)}"
            )
        sol = lqr(A, B, self._Q, self._r2 * np.eye(m))
        S1, K = sol.S1, sol.K
        Af = A - B @ K
        S2 = closed_loop_covariance(Af, Bd).S2
        n = 12
        eye = np.eye(n)
        lyap = np.kron(eye, Af.T) + np.kron(Af.T, eye)  # vec(Afᵀ X + X Af), column-major vec
        try:
            lu = scipy.linalg.lu_factor(lyap, check_finite=True)
        except (ValueError, np.linalg.LinAlgError) as exc:  # pragma: no cover - Af is Hurwitz
            raise RiccatiError(f"closed-loop Lyapunov operator is singular ({exc})") from exc

        def vec(X):  # (n, n, N) -> (n*n, N), column-major per slice
            return X.reshape(n * n, -1, order="F") if X.ndim == 2 else X.transpose(1, 0, 2).reshape(n * n, -1)

        def unvec(v):
            return v.reshape(n, n, -1).transpose(1, 0, 2)

        # CARE: Afᵀ dS1 + dS1 Af = -(dAᵀ S1 + S1 dA - S1 dG S1)
        S1dA = np.einsum("ab,bci->aci", S1, dA)
        S1dB = np.einsum("ab,bci->aci", S1, dB)  # (12, m, N)
        S1B = S1 @ B
        S1dGS1 = (np.einsum("aki,bk->abi", S1dB, S1B) + np.einsum("ak,bki->abi", S1B, S1dB)) / self._r2
        rhs1 = -(S1dA.transpose(1, 0, 2) + S1dA - S1dGS1)
        dS1 = unvec(scipy.linalg.lu_solve(lu, vec(rhs1)))
        dS1 = 0.5 * (dS1 + dS1.transpose(1, 0, 2))
        dK = (np.einsum("aki,ab->kbi", dB, S1) + np.einsum("ak,abi->kbi", B, dS1)) / self._r2
        dAf = dA - np.einsum("aki,kb->abi", dB, K) - np.einsum("ak,kbi->abi", B, dK)
        # Lyapunov: Af dS2 + dS2 Afᵀ = -(dAf S2 + S2 dAfᵀ + dBd Bdᵀ + Bd dBdᵀ); operator = lyapᵀ.
        dAfS2 = np.einsum("abi,bc->aci", dAf, S2)
        dBdBd = np.einsum("aki,bk->abi", dBd, Bd)
        rhs2 = -(dAfS2 + dAfS2.transpose(1, 0, 2) + dBdBd + dBdBd.transpose(1, 0, 2))
        dS2 = unvec(scipy.linalg.lu_solve(lu, vec(rhs2), trans=1))
        dS2 = 0.5 * (dS2 + dS2.transpose(1, 0, 2))

        KS2 = K @ S2
        var = np.einsum("kb,kb->k", KS2, K)
        dvar = 2.0 * np.einsum("kbi,kb->ki", dK, KS2) + np.einsum("ka,abi,kb->ki", K, dS2, K)
        sigma = np.sqrt(np.clip(var, 0.0, None))
        if np.any(sigma <= SIGMA_FLOOR):
            raise CodesignError(
                f"rotor thrust standard deviation vanishes at theta={th.tolist()}: the margin is not differentiable"
            )
        dsigma = dvar / (2.0 * sigma[:, None])
        slack = np.column_stack([ubar - self._u_min, self._u_max - ubar]).ravel()
        dslack = np.stack([dubar, -dubar], axis=1).reshape(2 * m, N)
        sig2 = np.repeat(sigma, 2)
        dsig2 = np.repeat(dsigma, 2, axis=0)
        facets = slack / sig2
        dfacets = dslack / sig2[:, None] - (slack / sig2**2)[:, None] * dsig2
        S1Bd = S1 @ Bd
        h2 = float(np.trace(Bd.T @ S1Bd))
        dh2 = 2.0 * np.einsum("aki,ak->i", dBd, S1Bd) + np.einsum("ak,abi,bk->i", Bd, dS1, Bd)
        return Sensitivity(
            theta=th,
            ubar=ubar,
            dubar=dubar,
            A=A,
            B=B,
            Bd=Bd,
            S1=S1,
            dS1=dS1,
            K=K,
            dK=dK,
            S2=S2,
            dS2=dS2,
            sigma=sigma,
            dsigma=dsigma,
            slack=slack,
            dslack=dslack,
            facets=facets,
            dfacets=dfacets,
            h2_cost=h2,
            dh2_cost=dh2,
        )


def _col(x):
    return np.asarray(x).reshape(-1, order="F")


def _jcol(d):
    return d.reshape(-1, d.shape[-1], order="F")


#: Outputs a :class:`SensitivityCallback` can expose: name -> (shape(N), value, Jacobian (numel, N)).
#: Matrices are vectorized column-major, as CasADi does.
OUTPUTS = {
    "ubar": (lambda n: (4 * n, 1), lambda s: s.ubar, lambda s: s.dubar),
    "sigma": (lambda n: (4 * n, 1), lambda s: s.sigma, lambda s: s.dsigma),
    "slack": (lambda n: (8 * n, 1), lambda s: s.slack, lambda s: s.dslack),
    "facets": (lambda n: (8 * n, 1), lambda s: s.facets, lambda s: s.dfacets),
    "margin": (lambda n: (1, 1), lambda s: s.margin, lambda s: s.margin_gradient[None, :]),
    "h2_cost": (lambda n: (1, 1), lambda s: s.h2_cost, lambda s: s.dh2_cost[None, :]),
    "K": (lambda n: (4 * n, 12), lambda s: _col(s.K), lambda s: _jcol(s.dK)),
    "S2": (lambda n: (12, 12), lambda s: _col(s.S2), lambda s: _jcol(s.dS2)),
    "P": (lambda n: (12, 4 * n), lambda s: _col(s.P), lambda s: _jcol(s.dP)),
}


class _JacobianCallback(ca.Callback):
    def __init__(self, parent: SensitivityCallback, name: str, inames, onames, opts):
        ca.Callback.__init__(self)
        self.parent = parent
        self._inames, self._onames = list(inames), list(onames)
        self.construct(name, dict(opts))

    def get_n_in(self):
        return 1 + len(self.parent.outputs)

    def get_n_out(self):
        return len(self.parent.outputs)

    def get_name_in(self, i):
        return self._inames[i]

    def get_name_out(self, i):
        return self._onames[i]

    def get_sparsity_in(self, i):
        if i == 0:
            return ca.Sparsity.dense(self.parent.n_theta, 1)
        return ca.Sparsity(*self.parent.get_sparsity_out(i - 1).shape)  # nominal outputs are not needed

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.parent.get_sparsity_out(i).numel(), self.parent.n_theta)

    def eval(self, arg):
        s = self.parent._sens(arg[0])
        return [OUTPUTS[o][2](s) for o in self.parent.outputs]

    def has_jacobian(self):
        return self.parent.second_order == "zero"

    def get_jacobian(self, name, inames, onames, opts):
        # Structurally zero second derivatives (Gauss-Newton-like θθ block).
        ins = [ca.MX.sym(f"i{i}", self.get_sparsity_in(i)) for i in range(self.get_n_in())]
        ins += [ca.MX.sym(f"o{i}", self.get_sparsity_out(i)) for i in range(self.get_n_out())]
        outs = [
            ca.MX(ca.Sparsity(self.get_sparsity_out(o).numel(), self.get_sparsity_in(i).numel()))
            for o in range(self.get_n_out())
            for i in range(self.get_n_in())
        ]
        return ca.Function(name, ins, outs, inames, onames)


class SensitivityCallback(ErrorForwardingCallback):
    """The pipeline as a CasADi function of θ with exact Jacobians (implicit differentiation).

    ``SensitivityCallback(problem, ("ubar", "sigma"))`` is a Function ``theta (N×1) ->
    (ubar (4N×1), sigma (4N×1))`` whose Jacobian is supplied by :class:`SensitivityEngine`
    (``has_jacobian``/``get_jacobian``), so it can sit inside an ``MX`` NLP solved by
    IPOPT with ``hessian_approximation = limited-memory``.  ``("margin", "h2_cost")``
    gives the outputs of :class:`~casadi_codesign.cost.CostCallback` with a
    (sub)gradient.  Output names: see :data:`OUTPUTS`.

    Package errors raised inside are kept in :attr:`last_error`.
    """

    def __init__(
        self,
        problem,
        outputs=("margin", "h2_cost"),
        engine: SensitivityEngine | None = None,
        name: str = "codesign_sensitivity",
        opts=None,
        second_order: str | None = None,
    ):
        ca.Callback.__init__(self)
        unknown = [o for o in outputs if o not in OUTPUTS]
        if unknown or not outputs:
            from ..errors import ParameterError

            raise ParameterError(f"unknown sensitivity output(s) {unknown or outputs!r}; valid: {sorted(OUTPUTS)}")
        self.problem = problem
        self.outputs = tuple(outputs)
        self.n_theta = problem.n_modules
        self.engine = engine or SensitivityEngine(problem)
        self.last_error: CodesignError | None = None
        self._jac = None
        if second_order not in (None, "fd", "zero"):
            from ..errors import ParameterError

            raise ParameterError(f"second_order must be None, 'fd' or 'zero', got {second_order!r}")
        self.second_order = second_order
        self.construct(name, dict(opts or {}))

    @property
    def n_evaluations(self) -> int:
        return self.engine.n_evaluations

    def _sens(self, theta_dm) -> Sensitivity:
        try:
            return self.engine(np.asarray(theta_dm).ravel())
        except CodesignError as exc:
            self.last_error = exc
            raise

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return len(self.outputs)

    def get_name_in(self, i):
        return "theta"

    def get_name_out(self, i):
        return self.outputs[i]

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.n_theta, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(*OUTPUTS[self.outputs[i]][0](self.n_theta))

    def eval(self, arg):
        s = self._sens(arg[0])
        out = []
        for o in self.outputs:
            shape = OUTPUTS[o][0](self.n_theta)
            out.append(np.reshape(np.atleast_1d(OUTPUTS[o][1](s)), shape, order="F"))
        return out

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        opts = dict(opts)
        if self.second_order == "fd":
            # Second derivatives (for an exact-Hessian NLP) by central differences of the exact Jacobian.
            opts.update({"enable_fd": True, "fd_method": "central"})
        self._jac = _JacobianCallback(self, name, inames, onames, opts)
        return self._jac
