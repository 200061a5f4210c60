r"""Robust layouts: maximise the worst-case saturation margin over an uncertain payload.

.. math:: \max_\theta \; \min_{s \in \mathcal S} \text{margin}_s(\theta)
          \quad\text{s.t. spacing (and every constraint of the nominal problem)},

with :math:`\mathcal S` the uncertainty region and :math:`\text{margin}_s` the margin
of layout θ under scenario ``s`` with the fixed nominal gain or a rescheduled one
(:mod:`casadi_codesign.cost.robust`).

Exchange method (scenario set grown from the worst case)
    The region is infinite; the search works on a finite scenario set :math:`\mathcal
    S_k` and grows it.  Round ``k``: a multi-start search on
    :math:`\min_{s \in \mathcal S_k} \text{margin}_s(\theta)` — Nelder–Mead on the min
    over scenarios (through :func:`formulations.nelder_mead.solve`'s ``margin_function``,
    so spacing is handled by the nominal formulation's exact penalty), or IPOPT on its
    epigraph with one block of smooth rows per scenario and exact derivatives, spacing
    and keep-out as rows (:mod:`formulations.robust_ipopt`); then the worst case over the
    whole region at the result (corners, a local search over the region); if it is
    below the set's value by more than ``tol``, its scenario joins the set.  The set's
    optimal value is an upper bound on the robust optimum (a relaxation) and the
    worst case at the returned layout a lower bound; both are reported.  Round 0 starts
    from the nominal optimum and the set holds its binding scenario.

At the end every candidate (each round's layout, and the nominal optimum) is evaluated
over the same scenarios: the corners, every scenario found binding anywhere in the search,
and the local search from the worst of them.  The returned layout is the candidate with
the largest worst case, so the robust layout's worst case is never
below the nominal optimum's under the same uncertainty and the same search.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from casadi_codesign.cost.design import Design
from casadi_codesign.cost.problem import Problem
from casadi_codesign.cost.robust import RobustEvaluation, ScenarioEvaluator
from casadi_codesign.errors import InfeasibleHover, ParameterError, RiccatiError, SolverError
from casadi_codesign.payload.uncertainty import Uncertainty
from casadi_codesign.search_status import status_line
from casadi_codesign.threads import single_threaded_blas

from . import ipopt_symbolic, nelder_mead, path_of, specs

__all__ = ["RobustDesign", "solve_robust", "robust_names", "ROBUST_DEFAULT", "ROBUST_FORMULATIONS"]

#: The formulation of ``optimize --robust``, robust studies and robust sizing unless told otherwise.
ROBUST_DEFAULT = "nelder-mead"


def robust_names() -> tuple[str, ...]:
    """Formulations whose record says they solve the robust problem (:attr:`.FormulationSpec.supports_robust`):
    Nelder–Mead on the min over scenarios, and the IPOPT epigraph over scenarios (:mod:`formulations.robust_ipopt`)."""
    return tuple(s.name for s in specs() if s.supports_robust)


#: :func:`robust_names` of the registered formulations, at import.
ROBUST_FORMULATIONS = robust_names()


@dataclass(eq=False)
class RobustDesign:
    """Robust and nominal optimum of one problem under one uncertainty.

    Attributes
    ----------
    robust : Design
        Best layout by worst-case margin (``robust.extras["robust"]`` holds its block).
    robust_evaluation : RobustEvaluation
        Worst case of the robust layout over the region.
    nominal : Design
        Nominal optimum (same formulation, starts and seed).
    nominal_evaluation : RobustEvaluation
        Worst case of the nominal optimum over the same region.
    rounds : list of dict
        Per exchange round: scenario set size, set value (upper bound), worst case at
        the round's layout (lower bound), and the ``path`` its search ran on (generated C
        for ``ipopt-closed-form`` with either gain, interpreted CasADi while its library is
        compiled in the background, python callback for ``ipopt-closed-form-callback``, after a
        failed scenario check, or with the fixed gain from
        :data:`.robust_fixed_generated.GENERATED_BELOW` modules on; JSON ``exchange.rounds``,
        beside ``exchange.nominal_path``).
    upper_bound : float
        Least set value over the rounds: no layout the search can find has a worst case
        above it (for a converged local search).
    """

    robust: Design
    robust_evaluation: RobustEvaluation
    nominal: Design
    nominal_evaluation: RobustEvaluation
    rounds: list[dict] = field(default_factory=list)
    upper_bound: float = math.inf
    converged: bool = False
    wall_time: float = 0.0

    def to_dict(self, matrices: bool = False) -> dict:
        d = self.robust.to_dict(matrices=matrices)
        d["robust"] = self.robust_evaluation.to_dict()
        d["nominal_optimum"] = {
            "theta": self.nominal.theta.tolist(),
            "theta_deg": np.degrees(self.nominal.theta).tolist(),
            "robust": self.nominal_evaluation.to_dict(),
        }
        d["exchange"] = {
            "nominal_path": path_of(self.nominal),
            "rounds": self.rounds,
            "upper_bound": self.upper_bound if math.isfinite(self.upper_bound) else None,
            "converged": self.converged,
            "wall_time": self.wall_time,
        }
        return d


def _buildable(problem: Problem, theta) -> bool:
    """The nominal problem's own constraint check (spacing, and keep-out where the problem has one)."""
    check = getattr(problem, "buildable", None)
    if check is not None:
        return bool(check(theta))
    return problem.spacing_violation(theta) <= 1e-6


@single_threaded_blas()  # BLAS pools of one thread for the whole search
def solve_robust(
    problem: Problem,
    uncertainty: Uncertainty,
    gain: str = "fixed",
    formulation: str = ROBUST_DEFAULT,
    starts: int = 4,
    seed: int = 0,
    rounds: int = 4,
    tol: float = 1e-4,
    refine: bool = True,
    samples: int = 0,
    nominal: Design | None = None,
    max_evaluations: int | None = None,
    progress: bool = False,
    max_iter: int | None = None,
) -> RobustDesign:
    """Maximise the worst-case margin over ``uncertainty`` (module docstring).

    Parameters
    ----------
    problem : Problem
        The nominal problem (its spacing constraint applies).
    uncertainty : Uncertainty
    gain : str
        ``"fixed"`` or ``"rescheduled"``.
    formulation : str
        ``"nelder-mead"`` (min over scenarios, derivative-free),
        ``"ipopt-closed-form-callback"`` (epigraph over scenarios with exact derivatives,
        :mod:`formulations.robust_ipopt`) or ``"ipopt-closed-form"`` (the nominal optimum on
        the generated NLP; with ``gain="rescheduled"`` every round on it too, the scenarios
        as its parameter vectors, :mod:`formulations.robust_generated`; with the fixed gain the
        rounds are the callback epigraph's); the nominal optimum uses the same formulation.
    starts, seed : int
        Multi-start of every round's search (later rounds also start from the
        previous round's layout).
    rounds : int
        Largest number of exchange rounds (>= 1).
    tol : float
        A round's worst case within ``tol`` (relative, at least absolute ``tol``) of the
        set's value stops the exchange.
    refine, samples : bool, int
        Worst-case search options (:meth:`ScenarioEvaluator.worst_case`).
    nominal : Design, optional
        A nominal optimum already computed (else one is computed with ``formulation``).
    max_evaluations : int, optional
        Per-start budget of each Nelder–Mead search.
    max_iter : int, optional
        Per-solve IPOPT iteration budget (IPOPT formulation).
    """
    supported = robust_names()
    if formulation not in supported:
        raise ParameterError(
            f"--robust supports the formulations {', '.join(supported)}, got {formulation!r}: the "
            "robust epigraph is built from one derivative callback per scenario; use --formulation "
            f"{' or '.join(supported)}"
        )
    if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 1:
        raise ParameterError(f"rounds must be a positive integer, got {rounds!r}")
    t0 = time.perf_counter()
    evaluator = ScenarioEvaluator(problem, uncertainty, gain)
    nm = {"max_evaluations": max_evaluations, "progress": progress}
    ipopt = formulation != "nelder-mead"
    # ipopt-closed-form: the generated NLP (one library per shape); with the rescheduled gain every
    # scenario is a parameter vector of it (formulations.robust_generated), with the fixed gain of
    # the fixed-gain rows' library, nominal and scenario numbers (formulations.robust_fixed_generated).
    generated = formulation == ipopt_symbolic.SPEC.name
    if nominal is None:
        if generated:
            nominal = ipopt_symbolic.solve(problem, starts=starts, seed=seed, max_iter=max_iter, progress=progress)
        elif ipopt:
            from . import ipopt_epigraph

            nominal = ipopt_epigraph.solve_closed_form(
                problem, starts=starts, seed=seed, max_iter=max_iter, progress=progress
            )
        else:
            nominal = nelder_mead.solve(problem, starts=starts, seed=seed, **nm)

    def worst(theta, extra=None):
        return evaluator.worst_case(theta, refine=refine, samples=samples, seed=seed, extra=extra)

    nominal_wc = worst(nominal.theta)
    candidates = [(nominal, nominal_wc)]
    scenario_set = [nominal_wc.worst.scenario]
    if not nominal_wc.worst.scenario.is_nominal(problem.payload):
        scenario_set.insert(0, evaluator.nominal_scenario)
    theta_start = nominal.theta
    info, upper, converged = [], math.inf, False

    def margin_function(theta, scs):
        try:
            return evaluator.min_margin(theta, scs)
        except (InfeasibleHover, RiccatiError):
            return -math.inf

    for k in range(rounds):
        scs = list(scenario_set)
        if ipopt:
            design = _ipopt_round(
                problem,
                evaluator,
                scs,
                (gain if generated else None),
                info,
                k,
                starts,
                seed,
                theta_start,
                max_iter,
                progress,
            )
            if design is None:
                break
        else:
            design = nelder_mead.solve(
                problem,
                starts=starts,
                seed=seed + k,
                theta0=theta_start,
                margin_function=lambda th, scs=scs: margin_function(th, scs),
                **nm,
            )
        set_value = margin_function(design.theta, scs)
        wc = worst(design.theta, scs)
        candidates.append((design, wc))
        upper = min(upper, set_value)
        info.append(
            {
                "round": k,
                "scenarios": len(scs),
                "set_value": set_value if math.isfinite(set_value) else None,
                "worst_margin": wc.worst_margin if math.isfinite(wc.worst_margin) else None,
                "theta": design.theta.tolist(),
                "evaluations": design.evaluations,
                "status": status_line(design.status, design.message),
                "path": path_of(design),
                **(
                    {"background_compile": design.extras["background_compile"]}
                    if "background_compile" in design.extras
                    else {}
                ),
            }
        )
        if wc.worst_margin >= set_value - tol * max(1.0, abs(set_value)) or not math.isfinite(set_value):
            converged = math.isfinite(set_value)
            break
        scenario_set.append(wc.worst.scenario)
        theta_start = design.theta
    # Every candidate's worst case over the same scenarios: corners, the search from the worst, and
    # every scenario found binding anywhere (a local search over the region can miss one).
    found = list({sc.key(): sc for sc in [*scenario_set, *(c[1].worst.scenario for c in candidates)]}.values())
    candidates = [(d, worst(d.theta, found)) for d, _ in candidates]
    nominal_wc = candidates[0][1]
    buildable = [c for c in candidates if _buildable(problem, c[0].theta)] or candidates
    best_design, best_wc = max(buildable, key=lambda c: c[1].worst_margin)
    best_wc.extras["nominal_optimum_worst_margin"] = (
        nominal_wc.worst_margin if math.isfinite(nominal_wc.worst_margin) else None
    )
    best_design = replace(best_design, extras={**best_design.extras, "robust": best_wc.to_dict()})
    return RobustDesign(best_design, best_wc, nominal, nominal_wc, info, upper, converged, time.perf_counter() - t0)


def _ipopt_round(problem, evaluator, scs, generated, info, k, starts, seed, theta_start, max_iter, progress):
    """Exchange round ``k`` on the IPOPT epigraph over ``scs``: the generated rows of gain ``generated``
    (:mod:`.robust_generated` for ``"rescheduled"``, :mod:`.robust_fixed_generated` for ``"fixed"``),
    or the callbacks' (``generated`` None).

    ``None`` (with the reason appended to ``info``) when no start has a finite margin under
    every scenario of the set.
    """
    if generated == "rescheduled":
        from .robust_generated import solve_generated_round as solve_round
    elif generated == "fixed":
        from .robust_fixed_generated import solve_fixed_gain_round as solve_round
    else:
        from .robust_ipopt import solve_round
    cannot = [r for r in evaluator.evaluate_all(theta_start, scs) if r.status.startswith("cannot hover")]
    if cannot:
        raise InfeasibleHover(
            f"the uncertainty region holds a payload no layout can hover "
            f"(mass {cannot[0].scenario.mass:.4g} kg: {cannot[0].status}); narrow the region"
        )
    try:
        return solve_round(
            problem,
            evaluator,
            scs,
            starts=starts,
            seed=seed + k,
            theta0=theta_start,
            max_iter=max_iter,
            progress=progress,
        )
    except SolverError as exc:
        # No start has a finite margin under every scenario of the set (e.g. one the nominal
        # gain cannot stabilise anywhere near): the exchange stops, not converged.
        info.append({"round": k, "scenarios": len(scs), "status": f"no round result: {exc}"})
        return None
