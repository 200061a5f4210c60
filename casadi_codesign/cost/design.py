"""Results of a formulation: ``Design`` (the best layout and its evaluation) and ``StartResult``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .problem import Evaluation, Problem

__all__ = ["Design", "StartResult"]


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

    def to_dict(self) -> dict:
        return {
            "theta0": self.theta0.tolist(),
            "theta": self.theta.tolist(),
            "margin": self.margin,
            "evaluations": self.evaluations,
            "iterations": self.iterations,
            "success": self.success,
            "message": self.message,
        }


@dataclass
class Design:
    """Result of a formulation: the best layout with every intermediate of its evaluation.

    ``theta`` is canonical (wrapped to [0, 2π), sorted); ``evaluation`` was recomputed
    at ``theta`` with the QP backend, so ``evaluation.margin_qp`` checks the closed form.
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

    @property
    def margin(self) -> float:
        return self.evaluation.margin_closed_form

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
                "starts": [s.to_dict() for s in self.starts],
            }
        )
        d.update(self.extras)
        return d
