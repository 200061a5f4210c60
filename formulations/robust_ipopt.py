r"""The robust IPOPT epigraph: the worst-case margin over a finite scenario set, with exact derivatives.

.. math:: \max_{\theta, t}\; t \quad\text{s.t.}\quad t\,\sigma_{s,k}(\theta) \le \text{slack}_{s,j}(\theta)
          \;\;\text{for every facet } j = (k, a) \text{ of every scenario } s \in \mathcal S_k,

plus the spacing and payload keep-out rows of the nominal IPOPT formulations
(:func:`formulations.ipopt_nlp.spacing_constraints`).  ``slack_{s,j}`` are the
distances of scenario ``s``'s thrust (hover thrust for the rescheduled gain, the steady
thrust ``u_ss`` of the nominal gain for the fixed one) to the rotor limits and
``σ_{s,k}`` its rotor thrust standard deviations; the min over ``j`` of
``slack_{s,j} / σ_{s,k(j)}`` is scenario ``s``'s closed-form margin, so the optimal ``t``
is :math:`\max_\theta \min_{s \in \mathcal S_k} \text{margin}_s(\theta)` (8N smooth rows
per scenario, as :mod:`formulations.ipopt_epigraph`'s reduced epigraph has for one).

Each scenario's rows are a :class:`~casadi_codesign.cost.derivatives.SensitivityCallback`
over the scenario's derivative engine (:meth:`ScenarioEvaluator.sensitivity`):
rescheduled gain — the scenario's own nominal pipeline (implicit derivatives of its
CARE and Lyapunov equations); fixed gain — the nominal gain's CARE derivatives and the
scenario's steady-state and Lyapunov equations
(:class:`~casadi_codesign.cost.robust.FixedGainSensitivityEngine`, checked against
finite differences in the tests).  The multi-start search, smooth-cell
solves and moves across kinks are :mod:`formulations.ipopt_starts`' with the least
scenario margin as the score.  The scenario set is grown by the exchange of
:func:`formulations.robust.solve_robust`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from casadi_codesign.cost.derivatives import SensitivityCallback
from casadi_codesign.cost.design import Design
from casadi_codesign.cost.problem import Problem
from casadi_codesign.cost.robust import ScenarioEvaluator
from casadi_codesign.payload.uncertainty import Scenario
from casadi_codesign.threads import single_threaded_blas

from .ipopt_nlp import spacing_constraints
from .ipopt_starts import solve_starts
from .nlp_builder import CallbackNlpBuilder, NlpBounds, SymbolicNlp, epigraph_start

__all__ = ["ROBUST_IPOPT", "RobustEpigraph", "search_round", "solve_round"]

#: The IPOPT formulation whose robust epigraph is built (scenario rows are callbacks).
ROBUST_IPOPT = "ipopt-closed-form-callback"


class _LeastMargin:
    margin: float

    def __init__(self, margin: float):
        self.margin = margin


class _MinEngine:
    """``engine(theta).margin``: the least closed-form margin over the scenario set (the search's score)."""

    def __init__(self, engines):
        self.engines = engines

    @property
    def n_evaluations(self) -> int:
        return sum(e.n_evaluations for e in {id(e): e for e in self.engines}.values())

    def __call__(self, theta):
        return _LeastMargin(min(e(theta).margin for e in self.engines))


class RobustEpigraph(CallbackNlpBuilder):
    """NLP builder of the robust epigraph over ``scenarios`` (:class:`.nlp_builder.NlpBuilder`)."""

    name = ROBUST_IPOPT

    def __init__(self, problem: Problem, evaluator: ScenarioEvaluator, scenarios: list[Scenario]):
        self.scenarios = list(scenarios)
        self.engines = [evaluator.sensitivity(sc) for sc in self.scenarios]
        super().__init__(problem, _MinEngine(self.engines))
        self._callbacks: list = []

    def build(self, second_order=None):
        n = self.problem.n_modules
        theta = ca.MX.sym("theta", n)
        t = ca.MX.sym("t")
        rows = []
        for k, eng in enumerate(self.engines):
            cb = SensitivityCallback(self.problem, ("slack", "sigma"), engine=eng, name=f"scenario{k}_slack_sigma")
            self._callbacks.append(cb)  # keep every Callback alive as long as the solver
            slack, sigma = cb(theta)
            rows.append(slack - t * ca.reshape(ca.repmat(sigma.T, 2, 1), 8 * n, 1))
        g = ca.vertcat(*rows, spacing_constraints(self.problem, theta))
        ng = g.shape[0]
        w = ca.vertcat(theta, t)
        bounds = NlpBounds(np.zeros(ng), np.full(ng, np.inf), np.full(n + 1, -np.inf), np.full(n + 1, np.inf))
        return SymbolicNlp(w, -t, g, bounds)

    def initial(self, theta0):
        return epigraph_start(self.engine, theta0)


def search_round(name: str, builder, problem, starts, seed, theta0, max_iter, progress) -> Design:
    """The multi-start search of one exchange round on ``builder``'s epigraph (:func:`.ipopt_starts.solve_starts`)."""
    with single_threaded_blas():
        return solve_starts(
            name,
            problem,
            starts=starts,
            seed=seed,
            theta0=theta0,
            max_iter=max_iter,
            progress=progress,
            builder_factory=lambda _problem: builder,
        )


def solve_round(
    problem: Problem,
    evaluator: ScenarioEvaluator,
    scenarios: list[Scenario],
    starts: int = 4,
    seed: int = 0,
    theta0=None,
    max_iter: int | None = None,
    progress: bool = False,
) -> Design:
    """Multi-start IPOPT on the robust epigraph over ``scenarios``; the Design's score is the least scenario margin.

    ``Design.evaluation`` is the nominal evaluation of the result (as for every formulation);
    ``Design.extras["scenario_set_margin"]`` the least margin over ``scenarios``.
    """
    builder = RobustEpigraph(problem, evaluator, scenarios)
    design = search_round(ROBUST_IPOPT, builder, problem, starts, seed, theta0, max_iter, progress)
    design.extras["scenario_set_margin"] = builder.engine(design.theta).margin
    design.extras["scenario_set_size"] = len(scenarios)
    return design
