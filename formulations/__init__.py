"""Solver formulations of the layout co-design problem.

Each formulation is a module with a ``solve(problem, **options) -> Design`` function
and registers itself in :data:`FORMULATIONS`.  All share one
:class:`casadi_codesign.Problem` and return one :class:`casadi_codesign.Design`, so
they can be run on the same problem and compared.
"""

from __future__ import annotations

from collections.abc import Callable

from casadi_codesign.errors import ParameterError
from casadi_codesign.pipeline import Design, Problem

from . import ipopt_epigraph, nelder_mead

__all__ = ["FORMULATIONS", "solve", "names"]

#: Formulations by name.
FORMULATIONS: dict[str, Callable[..., Design]] = {
    "nelder-mead": nelder_mead.solve,
    "ipopt-closed-form": ipopt_epigraph.solve_closed_form,
    "ipopt-kkt": ipopt_epigraph.solve_kkt,
}

DEFAULT = "nelder-mead"


def names() -> list[str]:
    return list(FORMULATIONS)


def solve(problem: Problem, formulation: str = DEFAULT, **options) -> Design:
    """Run formulation ``formulation`` on ``problem``."""
    try:
        fn = FORMULATIONS[formulation]
    except KeyError:
        raise ParameterError(
            f"unknown formulation {formulation!r}; valid formulations: {', '.join(names())}"
        ) from None
    return fn(problem, **options)
