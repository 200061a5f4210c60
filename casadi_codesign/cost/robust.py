r"""Saturation margins of a layout over an uncertain payload, and their worst case.

Two controller assumptions (``gain``):

``"fixed"`` (default)
    One LQR gain ``K`` designed at the nominal payload flies every scenario.  The
    perturbed plant, linearised at level attitude, is
    :math:`\dot x = A_s x + B_s (u - \bar u_s) + B_{d,s} d` (:math:`\bar u_s` any thrust
    that holds the perturbed payload; ``A_s`` depends on the thrust only through the
    total, which is the weight).  Under :math:`u = \bar u - K x` the linear closed loop

    .. math:: \dot x = (A_s - B_s K)\,x + B_s(\bar u - \bar u_s) + B_{d,s}\,d

    settles at :math:`x_{ss} = -(A_s - B_s K)^{-1} B_s (\bar u - \bar u_s)`: a position
    and yaw offset (roll, pitch and rates are zero there), and the rotors settle at
    :math:`u_{ss} = \bar u - K x_{ss}`, which produces exactly the true weight and the
    moment of the moved centre of mass, :math:`M u_{ss} = b_s` (reported as the
    ``equilibrium`` residual).  The input covariance is :math:`K S_{2,s} K^T` with
    :math:`S_{2,s}` from the Lyapunov equation of :math:`A_s - B_s K` and
    :math:`B_{d,s}`, and the margin is the closed form at :math:`u_{ss}`.  When
    :math:`A_s - B_s K` is not Hurwitz the scenario has no margin at all: ``-inf``,
    ``stable = False``.
``"rescheduled"``
    The payload was identified before flight: gain and hover thrust are recomputed for
    each scenario, i.e. the scenario is evaluated as the nominal problem of its payload
    (``evaluate --mass M --com-offset DX,DY``).  A scenario no layout can hover is
    ``-inf`` with status ``"cannot hover"``.

Worst case over the region
--------------------------
:meth:`ScenarioEvaluator.worst_case` evaluates the region's corners (mass ends ×
centre-of-mass box corners or 8 points on the disk's circle × inertia ends) and
optional random samples, then runs a bounded Nelder–Mead search of the margin over the
region's continuous coordinates ``(mass, dx, dy, inertia_scale)`` from the worst of
them (the margin need not be worst at a corner: the binding rotor changes inside the
region).  The result is an upper bound on the true worst case that the search tries
to make tight; ``dense_check`` compares it with the worst of a dense random sample.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np
import scipy.linalg
import scipy.optimize

from ..control.lqr import closed_loop_covariance, lqr
from ..errors import CodesignError, InfeasibleHover, ParameterError, RiccatiError
from ..payload.uncertainty import Scenario, Uncertainty, perturbed_payload
from ..threads import single_threaded_blas
from ..vehicle.rigid_body import RigidBodyModel
from .derivatives import SensitivityEngine
from .margin import SIGMA_FLOOR, closed_form_margin
from .problem import Evaluation, Problem
from .tolerances import HOVER_TOLERANCE

__all__ = [
    "GAINS",
    "ScenarioResult",
    "RobustEvaluation",
    "ScenarioEvaluator",
    "fixed_gain_scenario",
    "ScenarioPlants",
    "NominalPass",
    "nominal_pass",
    "ScenarioSensitivity",
    "FixedGainSensitivityEngine",
    "RescheduledSensitivityEngine",
    "scenario_problem",
]

#: Controller assumptions.
GAINS = ("fixed", "rescheduled")

#: Evaluations of the local search over the region, per search coordinate.
REFINE_EVALUATIONS_PER_DIM = 12


def _json_margin(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


@dataclass(frozen=True)
class ScenarioResult:
    """Margin of one layout under one scenario.

    Attributes
    ----------
    scenario : Scenario
    margin : float
        Closed-form margin (standard deviations at unit intensity); ``-inf`` when the
        closed loop is unstable (fixed gain) or no hover exists (rescheduled).
    stable : bool
        ``False`` when ``A_s - B_s K`` has an eigenvalue with non-negative real part or
        the scenario cannot hover.
    status : str
        ``"ok"``, ``"unstable"`` or ``"cannot hover: ..."``.
    thrust : ndarray (4N,) or None
        Steady-state thrust ``u_ss`` (fixed) or hover thrust (rescheduled), N.
    binding_rotor : int or None
    equilibrium_residual : float
        ``|M u_ss - b_s| / |b_s|`` (fixed gain; 0 for rescheduled).
    lyapunov_residual : float
        Relative residual of the scenario's Lyapunov equation.
    """

    scenario: Scenario
    margin: float
    stable: bool
    status: str
    thrust: np.ndarray | None = None
    binding_rotor: int | None = None
    equilibrium_residual: float = 0.0
    lyapunov_residual: float = 0.0

    def to_dict(self) -> dict:
        d = self.scenario.to_dict()
        d.update(
            {
                "margin": _json_margin(self.margin),
                "stable": self.stable,
                "status": self.status,
                "binding_rotor": self.binding_rotor,
            }
        )
        return d


def scenario_problem(problem: Problem, scenario: Scenario) -> Problem:
    """``problem`` with the payload of ``scenario`` (the problem itself for the nominal scenario).

    Raises :class:`InfeasibleHover` when no layout can hover the scenario's payload.
    """
    if scenario.is_nominal(problem.payload):
        return problem
    return replace(problem, payload=perturbed_payload(problem.payload, scenario))


def fixed_gain_scenario(nominal: Evaluation, model: RigidBodyModel, scenario: Scenario) -> ScenarioResult:
    r"""Margin of the nominal design ``nominal`` (gain ``K``, thrust ``ū``) flying the plant ``model``.

    Parameters
    ----------
    nominal : Evaluation
        ``Problem.evaluate(theta)`` at the nominal payload.
    model : RigidBodyModel
        Model of the perturbed assembly (same modules and layout family).
    scenario : Scenario
        Recorded in the result.

    Notes
    -----
    See the module docstring: :math:`u_{ss} = \bar u - K x_{ss}`,
    :math:`x_{ss} = -(A_s - B_s K)^{-1} B_s(\bar u - \bar u_s)`,
    :math:`\Sigma_u = K S_{2,s} K^T`.
    """
    M, b = (z.full() for z in model.wrench_map(nominal.theta))
    return _fixed_gain(nominal, M, b.ravel(), lambda u: model.linearization(nominal.theta, u), scenario)


def _fixed_gain(nominal: Evaluation, M: np.ndarray, b: np.ndarray, linearize, scenario: Scenario) -> ScenarioResult:
    """:func:`fixed_gain_scenario` given the scenario's wrench map ``M, b`` and ``linearize(u) -> (A, B, Bd)``."""
    prob = nominal.problem
    K, ubar = nominal.K, nominal.ubar
    ubar_s, *_ = np.linalg.lstsq(M, b, rcond=None)
    A, B, Bd = (z.full() for z in linearize(ubar_s))
    Af = A - B @ K
    if np.max(np.linalg.eigvals(Af).real) >= 0:
        return ScenarioResult(scenario, -math.inf, False, "unstable")
    x_ss = -np.linalg.solve(Af, B @ (ubar - ubar_s))
    u_ss = ubar - K @ x_ss
    eq_res = float(np.linalg.norm(M @ u_ss - b) / np.linalg.norm(b))
    try:
        cov = closed_loop_covariance(Af, Bd)
    except RiccatiError:
        return ScenarioResult(scenario, -math.inf, False, "unstable")
    Sigma_u = K @ cov.S2 @ K.T
    Sigma_u = 0.5 * (Sigma_u + Sigma_u.T)
    cf = closed_form_margin(u_ss, Sigma_u, prob.u_min, prob.u_max)
    return ScenarioResult(scenario, cf.margin, True, "ok", u_ss, cf.rotor, eq_res, cov.residual())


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
        self._Q = problem._Q
        self._r2 = float(problem.weights.input) ** 2
        self._u_min, self._u_max = problem.u_min, problem.u_max


@dataclass(eq=False)
class RobustEvaluation:
    """Nominal and worst-case margin of one layout over an uncertainty region.

    Attributes
    ----------
    theta : ndarray (N,)
    gain : str
    nominal_margin : float
    worst : ScenarioResult
        The scenario attaining the least margin found.
    scenarios : list of ScenarioResult
        Every scenario evaluated (corners, samples, the refined one), worst first.
    corner_worst : float
        Least margin over the corners alone.
    dense_worst : float or None
        Least margin over an independent dense random sample (``dense_check``), if run.
    dense_samples : int
    """

    theta: np.ndarray
    gain: str
    uncertainty: Uncertainty
    nominal_margin: float
    worst: ScenarioResult
    scenarios: list[ScenarioResult]
    corner_worst: float
    refine_evaluations: int = 0
    dense_worst: float | None = None
    dense_samples: int = 0
    extras: dict = field(default_factory=dict)

    @property
    def worst_margin(self) -> float:
        return self.worst.margin

    def to_dict(self) -> dict:
        """The ``robust`` JSON block; margins of ``-inf`` are ``null`` with ``stable: false``."""
        d = {
            "gain": self.gain,
            "worst_margin": _json_margin(self.worst_margin),
            "worst_stable": self.worst.stable,
            "nominal_margin": _json_margin(self.nominal_margin),
            "binding_scenario": self.worst.scenario.to_dict(),
            "scenarios": [s.to_dict() for s in self.scenarios],
            "uncertainty": self.uncertainty.to_dict(),
            "corner_worst_margin": _json_margin(self.corner_worst),
            "refine_evaluations": self.refine_evaluations,
            "note": "margins are standard deviations at unit noise intensity; null means -inf "
            "(closed loop unstable or no hover: see stable and status)",
        }
        if self.dense_worst is not None:
            d["dense_check"] = {"samples": self.dense_samples, "worst_margin": _json_margin(self.dense_worst)}
        d.update(self.extras)
        return d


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
    sol = lqr(A, B, problem._Q, problem._R)
    cov = closed_loop_covariance(A - B @ sol.K, Bd)
    Sigma_u = sol.K @ cov.S2 @ sol.K.T
    Sigma_u = 0.5 * (Sigma_u + Sigma_u.T)
    return NominalPass(problem, th, ubar, sol.K, cov, closed_form_margin(ubar, Sigma_u, problem.u_min, problem.u_max))


class ScenarioEvaluator:
    """Margins of layouts of ``problem`` under scenarios of ``uncertainty``.

    Scenario plants come from one parametric model of the problem (:class:`ScenarioPlants`):
    a scenario costs a parameter vector (cached per scenario), not a model build, so
    evaluating many layouts under many scenarios costs one pipeline pass per scenario.

    Parameters
    ----------
    problem : Problem
        The nominal problem.
    uncertainty : Uncertainty
        Must contain the nominal payload (:meth:`Uncertainty.check_nominal`).
    gain : str
        ``"fixed"`` or ``"rescheduled"`` (module docstring).
    """

    def __init__(self, problem: Problem, uncertainty: Uncertainty, gain: str = "fixed"):
        if gain not in GAINS:
            raise ParameterError(f"gain must be one of {GAINS}, got {gain!r}")
        if not isinstance(uncertainty, Uncertainty):
            raise ParameterError(f"uncertainty must be an Uncertainty, got {type(uncertainty).__name__}")
        self.problem = problem
        self.uncertainty = uncertainty.check_nominal(problem.payload)
        self.gain = gain
        self._plants: dict = {}
        self.plants = ScenarioPlants(problem)
        self.nominal_engine: SensitivityEngine | None = None
        self._engines: dict = {}
        self.nominal_scenario = Scenario(problem.payload.mass)

    def _plant(self, scenario: Scenario):
        """Parameter vector of ``scenario`` (or the reason no layout can hover it), cached."""
        key = scenario.key()
        if key not in self._plants:
            reason = self.plants.hover_capacity_error(scenario) if self.gain == "rescheduled" else None
            self._plants[key] = InfeasibleHover(reason) if reason else self.plants.parameters(scenario)
        return self._plants[key]

    def evaluate(self, theta, scenario: Scenario, nominal: Evaluation | NominalPass | None = None) -> ScenarioResult:
        """Margin of layout ``theta`` under ``scenario`` (``nominal``: the nominal evaluation or pass at ``theta``)."""
        if scenario.is_nominal(self.problem.payload):
            ev = nominal if nominal is not None else nominal_pass(self.problem, theta)
            cf = ev.closed_form
            return ScenarioResult(scenario, cf.margin, True, "ok", ev.ubar, cf.rotor, 0.0, ev.covariance.residual())
        plant = self._plant(scenario)
        if isinstance(plant, InfeasibleHover):
            return ScenarioResult(scenario, -math.inf, False, f"cannot hover: {plant}")
        if self.gain == "fixed":
            ev = nominal if nominal is not None else nominal_pass(self.problem, theta)
            M, b = (z.full() for z in self.plants.wrench(ev.theta, plant))
            return _fixed_gain(ev, M, b.ravel(), lambda u: self.plants.linear(ev.theta, u, plant), scenario)
        th = self.problem.model.check_theta(theta)
        try:
            return self._rescheduled(th, plant, scenario)
        except (InfeasibleHover, RiccatiError) as exc:
            return ScenarioResult(scenario, -math.inf, False, f"cannot hover: {exc}")

    def _rescheduled(self, th: np.ndarray, p: np.ndarray, scenario: Scenario) -> ScenarioResult:
        """The scenario as its own nominal problem: the steps of :meth:`Problem.evaluate` with its payload."""
        prob = self.problem
        M, b = (z.full() for z in self.plants.wrench(th, p))
        b = b.ravel()
        ubar, *_ = np.linalg.lstsq(M, b, rcond=None)
        res = float(np.linalg.norm(M @ ubar - b) / np.linalg.norm(b))
        if res > HOVER_TOLERANCE:
            raise InfeasibleHover(
                f"the rotors cannot balance gravity about the centre of mass (wrench residual {res:.2g})"
            )
        A, B, Bd = (z.full() for z in self.plants.linear(th, ubar, p))
        sol = lqr(A, B, prob._Q, prob._R)
        cov = closed_loop_covariance(A - B @ sol.K, Bd)
        Sigma_u = sol.K @ cov.S2 @ sol.K.T
        Sigma_u = 0.5 * (Sigma_u + Sigma_u.T)
        cf = closed_form_margin(ubar, Sigma_u, prob.u_min, prob.u_max)
        return ScenarioResult(scenario, cf.margin, True, "ok", ubar, cf.rotor, 0.0, cov.residual())

    def sensitivity(self, scenario: Scenario):
        """Derivative engine of ``scenario``'s margin terms: ``engine(theta)`` has ``slack``, ``sigma``,
        their Jacobians and ``margin`` (:class:`SensitivityEngine` for the nominal scenario and
        rescheduled gains, :class:`FixedGainSensitivityEngine` for fixed-gain scenarios); cached.

        Raises :class:`InfeasibleHover` when no layout can hover the scenario's payload.
        """
        if self.nominal_engine is None:
            self.nominal_engine = SensitivityEngine(self.problem)
        if scenario.is_nominal(self.problem.payload):
            return self.nominal_engine
        key = scenario.key()
        if key not in self._engines:
            plant = self._plant(scenario)
            if isinstance(plant, InfeasibleHover):
                raise plant
            if self.gain == "fixed":
                self._engines[key] = FixedGainSensitivityEngine(self.nominal_engine, self.plants, plant)
            else:
                self._engines[key] = RescheduledSensitivityEngine(self.problem, self.plants, plant)
        return self._engines[key]

    def evaluate_all(self, theta, scenarios: list[Scenario]) -> list[ScenarioResult]:
        nominal = nominal_pass(self.problem, theta)
        return [self.evaluate(theta, sc, nominal) for sc in scenarios]

    def min_margin(self, theta, scenarios: list[Scenario]) -> float:
        """Least margin of ``theta`` over ``scenarios`` (the robust objective over a finite set)."""
        nominal = nominal_pass(self.problem, theta)
        best = math.inf
        for sc in scenarios:
            best = min(best, self.evaluate(theta, sc, nominal).margin)
            if best == -math.inf:
                break
        return best

    def worst_case(
        self,
        theta,
        refine: bool = True,
        samples: int = 0,
        seed: int = 0,
        dense_check: int = 0,
        extra: list[Scenario] | None = None,
    ) -> RobustEvaluation:
        """Worst-case margin of ``theta`` over the region (module docstring).

        Parameters
        ----------
        theta : array (N,)
            Layout, rad.
        refine : bool
            Run the local search over the region from the worst corner/sample.
        samples : int
            Random scenarios added to the corners before the search.
        seed : int
            Seed of the samples (``numpy.random.default_rng``).
        dense_check : int
            Size of an independent random sample (seed ``seed + 1``) whose worst margin
            is reported next to the result, to show how close the search comes.
        extra : list of Scenario, optional
            Scenarios evaluated with the corners (e.g. those a robust search has found binding
            elsewhere); the local search starts from the worst of all.
        """
        with single_threaded_blas():
            return self._worst_case(theta, refine, samples, seed, dense_check, extra)

    def _worst_case(self, theta, refine, samples, seed, dense_check, extra) -> RobustEvaluation:
        theta = self.problem.model.check_theta(theta)
        nominal = nominal_pass(self.problem, theta)
        unc, pay = self.uncertainty, self.problem.payload
        rng = np.random.default_rng(seed)
        results = {self.nominal_scenario.key(): self.evaluate(theta, self.nominal_scenario, nominal)}
        corners = unc.corners(pay)
        for sc in corners:
            results.setdefault(sc.key(), self.evaluate(theta, sc, nominal))
        corner_worst = min(results[sc.key()].margin for sc in corners)
        for sc in [*unc.sample(pay, samples, rng), *(extra or [])]:
            results.setdefault(sc.key(), self.evaluate(theta, sc, nominal))
        worst = min(results.values(), key=lambda r: r.margin)
        n_refine = 0
        bounds = unc.bounds(pay)
        active = [i for i, (lo, hi) in enumerate(bounds) if hi > lo]
        if refine and active and math.isfinite(worst.margin):
            z0 = np.array([worst.scenario.mass, *worst.scenario.com_offset, worst.scenario.inertia_scale])

            def scenario_at(y):
                z = z0.copy()
                z[active] = y
                return unc.from_coordinates(z, pay)

            def objective(y):
                sc = scenario_at(y)
                if sc.key() not in results:
                    results[sc.key()] = self.evaluate(theta, sc, nominal)
                m = results[sc.key()].margin
                return m if math.isfinite(m) else -1e6

            y0 = z0[active]
            widths = np.array([bounds[i][1] - bounds[i][0] for i in active])
            simplex = [y0]
            for k in range(len(active)):
                y = y0.copy()
                # Step a quarter of the range into the region.
                lo, hi = bounds[active[k]]
                y[k] = y0[k] - 0.25 * widths[k] if y0[k] - 0.25 * widths[k] >= lo else y0[k] + 0.25 * widths[k]
                y[k] = min(max(y[k], lo), hi)
                simplex.append(y)
            before = len(results)
            res = scipy.optimize.minimize(
                objective,
                y0,
                method="Nelder-Mead",
                bounds=[bounds[i] for i in active],
                options={
                    "initial_simplex": np.array(simplex),
                    "maxfev": REFINE_EVALUATIONS_PER_DIM * len(active) + 8,
                    "xatol": 1e-6 * float(np.max(widths)),
                    "fatol": 1e-9,
                },
            )
            n_refine = len(results) - before
            refined = results.get(scenario_at(res.x).key())
            if refined is not None and refined.margin < worst.margin:
                worst = refined
            worst = min(results.values(), key=lambda r: r.margin)
        ordered = sorted(results.values(), key=lambda r: r.margin)
        out = RobustEvaluation(
            theta, self.gain, unc, nominal.closed_form.margin, worst, ordered, corner_worst, n_refine
        )
        if dense_check:
            dense = [
                self.evaluate(theta, sc, nominal)
                for sc in unc.sample(pay, dense_check, np.random.default_rng(seed + 1))
            ]
            out.dense_worst = min(r.margin for r in dense)
            out.dense_samples = int(dense_check)
        return out


def robust_summary_lines(rob: RobustEvaluation, header: str = "uncertain payload") -> list[str]:
    """Human-readable lines for a :class:`RobustEvaluation`."""
    sc = rob.worst.scenario

    def fmt(m):
        return f"{m:.6f}" if math.isfinite(m) else "-inf (unstable or no hover)"

    lines = [f"{header} ({rob.gain} gain)"]
    lines.append(f"  nominal margin {fmt(rob.nominal_margin)}")
    lines.append(
        f"  worst margin   {fmt(rob.worst_margin)} ({rob.worst.status}); corners alone {fmt(rob.corner_worst)}, "
        f"{len(rob.scenarios)} scenarios, {rob.refine_evaluations} in the local search"
    )
    lines.append(
        f"  binding        mass {sc.mass:.4f} kg, com offset ({sc.com_offset[0]:+.4f}, "
        f"{sc.com_offset[1]:+.4f}) m, inertia x{sc.inertia_scale:.3f}"
        + (f", rotor {rob.worst.binding_rotor + 1}" if rob.worst.binding_rotor is not None else "")
    )
    if rob.dense_worst is not None:
        gap = (
            rob.dense_worst - rob.worst_margin
            if math.isfinite(rob.dense_worst) and math.isfinite(rob.worst_margin)
            else float("nan")
        )
        lines.append(
            f"  dense check    worst of {rob.dense_samples} random scenarios {fmt(rob.dense_worst)}"
            f" (search is {gap:+.2e} below it)"
        )
    unstable = sum(not r.stable for r in rob.scenarios)
    if unstable:
        lines.append(f"  WARNING        {unstable} scenario(s) unstable or unable to hover: margin -inf")
    return lines


def _check_positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ParameterError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


__all__ += ["robust_summary_lines"]
