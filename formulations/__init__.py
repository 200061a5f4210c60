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

from . import ipopt_epigraph, ipopt_symbolic, nelder_mead

__all__ = ["FORMULATIONS", "solve", "names", "path_of"]

#: Formulations by name.
FORMULATIONS: dict[str, Callable[..., Design]] = {
    "nelder-mead": nelder_mead.solve,
    "ipopt-closed-form": ipopt_symbolic.solve,
    "ipopt-kkt": ipopt_epigraph.solve_kkt,
    "ipopt-closed-form-callback": ipopt_epigraph.solve_closed_form,
}

#: The formulation ``optimize`` runs unless told otherwise: it reaches the best margin of
#: every other formulation on the presets and random polygons (tests/test_ipopt_symbolic.py)
#: in the least time (``bench``: panel-a, 16 starts).
DEFAULT = "ipopt-closed-form"


def names() -> list[str]:
    return list(FORMULATIONS)


#: How values and derivatives are computed, per cost backend of a Python-loop formulation.
_BACKEND_PATHS = {"python": "python (scipy)", "qp": "python (scipy + QPs)", "casadi": "interpreted CasADi",
                  "c": "generated C"}


def path_of(design: Design) -> str:
    """The path a design's formulation really used for values and derivatives.

    ``ipopt-closed-form`` records it (generated C or interpreted CasADi); the callback
    formulations evaluate the scipy pipeline in Python callbacks; Nelder–Mead calls
    its cost backend.
    """
    if "path" in design.extras:
        return str(design.extras["path"])
    if design.formulation.startswith("ipopt"):
        return "python callback"
    return _BACKEND_PATHS.get(design.backend, design.backend)


def solve(problem: Problem, formulation: str = DEFAULT, **options) -> Design:
    """Run formulation ``formulation`` on ``problem``."""
    try:
        fn = FORMULATIONS[formulation]
    except KeyError:
        raise ParameterError(
            f"unknown formulation {formulation!r}; valid formulations: {', '.join(names())}"
        ) from None
    return fn(problem, **options)
