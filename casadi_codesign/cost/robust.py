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
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.optimize

from ..control.lqr import closed_loop_covariance, lqr
from ..errors import InfeasibleHover, ParameterError, RiccatiError
from ..payload.uncertainty import Scenario, Uncertainty, perturbed_payload
from ..threads import single_threaded_blas
from ..vehicle.rigid_body import RigidBodyModel
from ..vehicle.thrust_module import rotor_label
from .derivatives import SensitivityEngine
from .margin import closed_form_margin
from .problem import Evaluation, Problem
from .scenarios import (
    FixedGainSensitivityEngine,
    NominalPass,
    RescheduledSensitivityEngine,
    ScenarioPlants,
    ScenarioSensitivity,
    nominal_pass,
)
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
        0-based index of the binding rotor (JSON ``binding_rotor_index``; ``binding_rotor``
        too, for one version).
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
                "binding_rotor_index": self.binding_rotor,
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
        sol = lqr(A, B, prob.Q, prob.R)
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
        + (f", {rotor_label(rob.worst.binding_rotor)}" if rob.worst.binding_rotor is not None else "")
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
