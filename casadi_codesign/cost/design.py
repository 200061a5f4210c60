"""Results of a formulation: ``Design`` (the best layout and its evaluation) and ``StartResult``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..search_status import is_budget_status

if TYPE_CHECKING:  # pragma: no cover
    from .problem import Evaluation, Problem

__all__ = ["Design", "StartResult", "buildable_status"]


@dataclass
class StartResult:
    """One local search of a multi-start formulation."""

    theta0: np.ndarray
    theta: np.ndarray
    margin: float
    evaluations: int
    iterations: int
    success: bool
    message: str
    #: The search stopped because its evaluation or iteration budget ran out, not
    #: because it met its convergence test.
    budget_stopped: bool = False

    def to_dict(self) -> dict:
        return {
            "theta0": self.theta0.tolist(),
            "theta": self.theta.tolist(),
            "margin": self.margin,
            "evaluations": self.evaluations,
            "iterations": self.iterations,
            "success": self.success,
            "message": self.message,
            "budget_stopped": self.budget_stopped,
        }


def buildable_status(status: str, evaluation: Evaluation) -> tuple[str, str]:
    """``(status, message)`` of a search result, never ``ok`` while a constraint is violated.

    A search whose best layout is not :attr:`Evaluation.feasible` (hover thrust inside
    the limits, payload clearance and spacing met) gets status ``"infeasible"`` and a
    message naming the violations and how many modules a greedy placement fits.
    """
    if evaluation.feasible:
        return status, ""
    prob = evaluation.problem
    what = [v.describe() for v in evaluation.clearance.violations[:4]]
    if not evaluation.hover_feasible:
        what.insert(0, "hover thrust outside the rotor limits")
    more = len(evaluation.clearance.violations) - 4
    fits, _ = prob.greedy_fit()
    message = (
        f"no start found a buildable layout of {prob.n_modules} modules; the best one has "
        f"{'; '.join(what)}{f' and {more} more' if more > 0 else ''}. "
    )
    if fits >= prob.n_modules:
        message += f"A greedy placement does fit {fits} modules: try more starts (--starts) or another seed"
    else:
        hint = prob.fit_hint(fits)
        message += hint[0].upper() + hint[1:]
    return "infeasible", message


@dataclass
class Design:
    """Result of a formulation: the best layout with every intermediate of its evaluation.

    ``theta`` is canonical (wrapped to [0, 2π), sorted); ``evaluation`` was recomputed
    at ``theta`` with the QP backend, so ``evaluation.margin_qp`` checks the closed form.
    ``status`` starts with ``"ok"`` only when the layout is feasible and buildable
    (:func:`buildable_status`, applied on construction, whatever the formulation);
    otherwise it is ``"infeasible"`` and ``message`` says why.
    """

    problem: Problem
    theta: np.ndarray
    evaluation: Evaluation
    formulation: str
    backend: str
    evaluations: int
    wall_time: float
    seed: int | None
    starts: list[StartResult] = field(default_factory=list)
    status: str = "ok"
    extras: dict = field(default_factory=dict)
    message: str = ""
    #: Seconds spent building the cost backend's generated code (C compiled for ``"c"``)
    #: before the search, not part of :attr:`wall_time`; about 0 when nothing was built.
    compile_time: float = 0.0

    def __post_init__(self) -> None:
        status, message = buildable_status(self.status, self.evaluation)
        self.status = status
        self.message = message or self.message

    @property
    def ok(self) -> bool:
        """The search converged to a feasible, buildable layout."""
        return self.status.startswith("ok")

    @property
    def margin(self) -> float:
        return self.evaluation.margin_closed_form

    @property
    def budget_stopped(self) -> bool:
        """Whether the search ran out of its evaluation budget (:func:`~casadi_codesign.search_status.budget_status`)."""
        return is_budget_status(self.status)

    @property
    def K(self) -> np.ndarray:
        return self.evaluation.K

    def to_dict(self, matrices: bool = True) -> dict:
        d = self.evaluation.to_dict(matrices=matrices)
        d["margin"] = self.margin
        d.update(
            {
                "formulation": self.formulation,
                "backend": self.backend,
                "evaluations": self.evaluations,
                "wall_time": self.wall_time,
                "seed": self.seed,
                "status": self.status,
                "message": self.message,
                "budget_stopped": self.budget_stopped,
                "compile_time": self.compile_time,
                "starts": [s.to_dict() for s in self.starts],
            }
        )
        d.update(self.extras)
        return d
