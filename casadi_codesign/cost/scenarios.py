r"""Scenario plants, the light nominal pass and the scenario margins' derivative engines.

The pieces of :mod:`casadi_codesign.cost.robust` that do not depend on the uncertainty
region: :class:`ScenarioPlants` (every perturbed payload's plant from one parametric
model), :func:`nominal_pass` (the nominal pipeline's values a scenario margin needs) and
the exact θ-derivatives of a scenario's thrust slacks and thrust deviations,
:class:`FixedGainSensitivityEngine` (nominal gain on the perturbed plant) and
:class:`RescheduledSensitivityEngine` (the scenario as its own nominal problem), which the
robust IPOPT epigraph (:mod:`formulations.robust_ipopt`) uses as constraint rows.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

from ..control.lqr import closed_loop_covariance, lqr
from ..errors import CodesignError, RiccatiError
from ..payload.uncertainty import Scenario, perturbed_payload
from ..vehicle.rigid_body import RigidBodyModel
from .derivatives import SensitivityEngine
from .margin import SIGMA_FLOOR, closed_form_margin
from .problem import Problem

__all__ = [
    "ScenarioPlants",
    "NominalPass",
    "nominal_pass",
    "ScenarioSensitivity",
    "FixedGainSensitivityEngine",
    "RescheduledSensitivityEngine",
]


class ScenarioPlants:
    """Every scenario's plant from one parametric model (:meth:`RigidBodyModel.payload_parametric`).

    The payload's mass, centre of mass and inertia are parameters of one CasADi graph
    built once per problem, so a new scenario costs a parameter vector, not a model build.

    Attributes
    ----------
    wrench : Function ``(theta, p) -> (M, b)``
    linear : Function ``(theta, u, p) -> (A, B, Bd)``
    """

    def __init__(self, problem: Problem):
        self.problem = problem
        e = problem.model.payload_parametric()
        th, u, p = e["theta"], e["u"], e["p"]
        self.wrench = ca.Function("scenario_wrench", [th, p], [e["M"], e["b"]])
        self.linear = ca.Function("scenario_linearization", [th, u, p], [e["A"], e["B"], e["Bd"]])
        self._e = e
        self._sensitivity = None

    def parameters(self, scenario: Scenario) -> np.ndarray:
        return RigidBodyModel.payload_parameters(perturbed_payload(self.problem.payload, scenario))

    def sensitivity_function(self) -> ca.Function:
        """``(theta, p) -> (ū_s, A_s, B_s, B_d,s, and their Jacobians in θ)`` at the min-norm hover thrust.

        The same outputs as the linear part of :class:`~casadi_codesign.cost.derivatives.SensitivityEngine`.
        """
        if self._sensitivity is None:
            e = self._e
            th, u, p = e["theta"], e["u"], e["p"]
            M, b = e["M"], e["b"]
            ubar = ca.mtimes(M.T, ca.solve(ca.mtimes(M, M.T), b))
            A, B, Bd = (ca.substitute(e[k], u, ubar) for k in ("A", "B", "Bd"))
            outs = [ubar, A, B, Bd]
            jacs = [ca.jacobian(ca.vec(z), th) for z in outs]
            self._sensitivity = ca.Function("scenario_linear_sensitivity", [th, p], outs + jacs)
        return self._sensitivity

    def hover_capacity_error(self, scenario: Scenario) -> str | None:
        """Why no layout can hover the scenario's payload (the check of :class:`Problem`), or None."""
        prob = self.problem
        mass = scenario.mass + prob.n_modules * prob.module.mass
        weight = mass * prob.model.gravity
        n_u = prob.n_inputs
        if weight > n_u * prob.u_max:
            return (
                f"no layout can hover: the total weight {weight:.2f} N ({mass:.3f} kg) exceeds the thrust "
                f"of {n_u} rotors at u_h={prob.u_max} N ({n_u * prob.u_max:.2f} N)"
            )
        if weight < n_u * prob.u_min:
            return (
                f"no layout can hover: the total weight {weight:.2f} N is below the minimum thrust of "
                f"{n_u} rotors at u_l={prob.u_min} N ({n_u * prob.u_min:.2f} N)"
            )
        return None


@dataclass(frozen=True)
class NominalPass:
    """What the scenario margins need of the nominal pipeline at one layout (a light :class:`Evaluation`).

    The same steps and functions as :meth:`Problem.evaluate` (so the same numbers), without its
    clearance report, geometry and backend cross-check.
    """

    problem: Problem
    theta: np.ndarray
    ubar: np.ndarray
    K: np.ndarray
    covariance: object
    closed_form: object


def nominal_pass(problem: Problem, theta) -> NominalPass:
    """:class:`NominalPass` of ``theta``; raises as :meth:`Problem.evaluate` does (InfeasibleHover, RiccatiError)."""
    th = problem.model.check_theta(theta)
    ubar, _ = problem.hover_thrust(th)
    A, B, Bd = (z.full() for z in problem.model.linearization(th, ubar))
    sol = lqr(A, B, problem.Q, problem.R)
    cov = closed_loop_covariance(A - B @ sol.K, Bd)
    Sigma_u = sol.K @ cov.S2 @ sol.K.T
    Sigma_u = 0.5 * (Sigma_u + Sigma_u.T)
    return NominalPass(problem, th, ubar, sol.K, cov, closed_form_margin(ubar, Sigma_u, problem.u_min, problem.u_max))


@dataclass(frozen=True)
class ScenarioSensitivity:
    """Steady thrust and thrust deviations of one layout under one scenario (fixed gain) and their θ-derivatives.

    Derivative arrays have the θ index last, as in
    :class:`~casadi_codesign.cost.derivatives.Sensitivity`, whose ``slack``/``sigma`` fields
    these mirror (so a :class:`~casadi_codesign.cost.derivatives.SensitivityCallback` can
    expose them to an NLP).

    Attributes
    ----------
    theta : ndarray (N,)
    thrust, dthrust : ndarray (4N,), (4N, N)
        Steady-state thrust ``u_ss`` (N) and its Jacobian.
    sigma, dsigma : ndarray (4N,), (4N, N)
        Rotor thrust standard deviations of ``K S2_s Kᵀ`` and their Jacobian.
    slack, dslack : ndarray (8N,), (8N, N)
        ``[u_ss,0 - u_l, u_h - u_ss,0, ...]`` and Jacobian.
    """

    theta: np.ndarray
    thrust: np.ndarray
    dthrust: np.ndarray
    sigma: np.ndarray
    dsigma: np.ndarray
    slack: np.ndarray
    dslack: np.ndarray

    @property
    def facets(self) -> np.ndarray:
        return self.slack / np.repeat(self.sigma, 2)

    @property
    def dfacets(self) -> np.ndarray:
        sig2 = np.repeat(self.sigma, 2)
        return self.dslack / sig2[:, None] - (self.slack / sig2**2)[:, None] * np.repeat(self.dsigma, 2, axis=0)

    @property
    def margin(self) -> float:
        """Closed-form margin at ``u_ss`` (equal to :func:`fixed_gain_scenario`'s to round-off)."""
        return float(np.min(self.facets))

    @property
    def margin_gradient(self) -> np.ndarray:
        return self.dfacets[int(np.argmin(self.facets))]


class _LRUCache:
    def __init__(self, size: int = 8):
        self.size, self.data = size, OrderedDict()

    def get(self, key):
        hit = self.data.get(key)
        if hit is not None:
            self.data.move_to_end(key)
        return hit

    def put(self, key, value):
        self.data[key] = value
        if len(self.data) > self.size:
            self.data.popitem(last=False)


class FixedGainSensitivityEngine:
    r"""Exact θ-derivatives of a fixed-gain scenario's steady thrust and thrust deviations.

    With the nominal gain :math:`K(\theta)` and hover thrust :math:`\bar u(\theta)` (and
    their derivatives from the nominal CARE, :class:`SensitivityEngine`), and the
    scenario's plant :math:`A_s, B_s, B_{d,s}` at its min-norm hover thrust
    :math:`\bar u_s(\theta)` (CasADi AD of the parametric model), with
    :math:`A_f = A_s - B_s K`:

    .. math::

        y = A_f^{-1} B_s (\bar u - \bar u_s), \quad u_{ss} = \bar u + K y, \quad
        \dot y = A_f^{-1}\big(\dot B_s (\bar u - \bar u_s) + B_s(\dot{\bar u} - \dot{\bar u}_s)
        - \dot A_f y\big), \quad \dot u_{ss} = \dot{\bar u} + \dot K y + K \dot y,

    :math:`\dot A_f = \dot A_s - \dot B_s K - B_s \dot K`, and the scenario Lyapunov
    equation :math:`A_f S_2 + S_2 A_f^T + B_d B_d^T = 0` differentiated:
    :math:`A_f \dot S_2 + \dot S_2 A_f^T = -(\dot A_f S_2 + S_2 \dot A_f^T + \dot B_d
    B_d^T + B_d \dot B_d^T)`; then :math:`\sigma_k^2 = (K S_2 K^T)_{kk}`.  A closed loop
    that is not Hurwitz raises :class:`RiccatiError` (the scenario has no margin).
    """

    def __init__(self, nominal: SensitivityEngine, plants: ScenarioPlants, parameters: np.ndarray):
        self.nominal = nominal
        self.problem = nominal.problem
        self._fn = plants.sensitivity_function()
        self._p = np.asarray(parameters, dtype=float)
        self._cache = _LRUCache()
        self.n_evaluations = 0

    def __call__(self, theta) -> ScenarioSensitivity:
        th = self.problem.model.check_theta(theta)
        hit = self._cache.get(th.tobytes())
        if hit is None:
            hit = self._compute(th)
            self._cache.put(th.tobytes(), hit)
        return hit

    def _compute(self, th: np.ndarray) -> ScenarioSensitivity:
        self.n_evaluations += 1
        s0 = self.nominal(th)
        N, m, n = th.size, 4 * th.size, 12
        res = self._fn(th, self._p)
        ubar_s = res[0].full().ravel()
        A, B, Bd = res[1].full(), res[2].full(), res[3].full()
        dubar_s = res[4].full()
        dA = res[5].full().reshape(n, n, N, order="F")
        dB = res[6].full().reshape(n, m, N, order="F")
        dBd = res[7].full().reshape(n, Bd.shape[1], N, order="F")
        K, dK = s0.K, s0.dK
        Af = A - B @ K
        if np.max(np.linalg.eigvals(Af).real) >= 0:
            raise RiccatiError(f"the nominal gain does not stabilize the scenario's plant at theta={th.tolist()}")
        dAf = dA - np.einsum("aki,kb->abi", dB, K) - np.einsum("ak,kbi->abi", B, dK)
        du0 = s0.ubar - ubar_s
        lu_f = scipy.linalg.lu_factor(Af)
        y = scipy.linalg.lu_solve(lu_f, B @ du0)
        dr = np.einsum("aki,k->ai", dB, du0) + B @ (s0.dubar - dubar_s) - np.einsum("abi,b->ai", dAf, y)
        dy = scipy.linalg.lu_solve(lu_f, dr)
        u_ss = s0.ubar + K @ y
        du = s0.dubar + np.einsum("kbi,b->ki", dK, y) + K @ dy
        S2 = closed_loop_covariance(Af, Bd).S2
        eye = np.eye(n)
        lu = scipy.linalg.lu_factor(np.kron(eye, Af.T) + np.kron(Af.T, eye))
        dAfS2 = np.einsum("abi,bc->aci", dAf, S2)
        dBdBd = np.einsum("aki,bk->abi", dBd, Bd)
        rhs = -(dAfS2 + dAfS2.transpose(1, 0, 2) + dBdBd + dBdBd.transpose(1, 0, 2))
        vec = rhs.transpose(1, 0, 2).reshape(n * n, N)
        dS2 = scipy.linalg.lu_solve(lu, vec, trans=1).reshape(n, n, N).transpose(1, 0, 2)
        dS2 = 0.5 * (dS2 + dS2.transpose(1, 0, 2))
        KS2 = K @ S2
        var = np.einsum("kb,kb->k", KS2, K)
        dvar = 2.0 * np.einsum("kbi,kb->ki", dK, KS2) + np.einsum("ka,abi,kb->ki", K, dS2, K)
        sigma = np.sqrt(np.clip(var, 0.0, None))
        if np.any(sigma <= SIGMA_FLOOR):
            raise CodesignError(f"rotor thrust standard deviation vanishes at theta={th.tolist()}")
        dsigma = dvar / (2.0 * sigma[:, None])
        lo, hi = self.problem.u_min, self.problem.u_max
        slack = np.column_stack([u_ss - lo, hi - u_ss]).ravel()
        dslack = np.stack([du, -du], axis=1).reshape(2 * m, N)
        return ScenarioSensitivity(th, u_ss, du, sigma, dsigma, slack, dslack)


class RescheduledSensitivityEngine(SensitivityEngine):
    """:class:`SensitivityEngine` of a scenario's own nominal problem, on the parametric model.

    The gain and hover thrust are recomputed for the scenario's payload, so its
    derivatives are the nominal ones (implicit differentiation of its CARE and
    Lyapunov equations) with the scenario's plant.
    """

    def __init__(self, problem: Problem, plants: ScenarioPlants, parameters: np.ndarray, cache_size: int = 8):
        # The linear part comes from the parametric model; everything else is SensitivityEngine's.
        self.problem = problem
        self.n_evaluations = 0
        self._cache = OrderedDict()
        self._cache_size = cache_size
        fn, p = plants.sensitivity_function(), np.asarray(parameters, dtype=float)
        self._linear = lambda th: fn(th, p)
        self._Q = problem.Q
        self._r2 = float(problem.weights.input) ** 2
        self._u_min, self._u_max = problem.u_min, problem.u_max
