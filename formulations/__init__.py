"""Solver formulations of the layout co-design problem (installed as ``casadi_codesign.formulations``).

Each formulation is a function ``solve(problem, **options) -> Design`` registered in
:data:`FORMULATIONS`; :func:`get_formulation` is the one lookup (it raises
:class:`~casadi_codesign.errors.ParameterError` naming the valid formulations).  All
share one :class:`casadi_codesign.cost.Problem` and return one
:class:`casadi_codesign.cost.Design`, so they can be run on the same problem and
compared (:mod:`.comparison`).  :mod:`.nelder_mead` is the paper's derivative-free
multi-start search, :mod:`.ipopt_epigraph` the two IPOPT epigraph formulations and
:mod:`.starts` the seeded start layouts they share.
"""

from __future__ import annotations

from typing import Protocol

from casadi_codesign import interrupts
from casadi_codesign.checks import check_count, check_seed
from casadi_codesign.cost.design import Design
from casadi_codesign.cost.problem import Problem
from casadi_codesign.errors import ParameterError

from . import ipopt_epigraph, ipopt_kkt, ipopt_symbolic, nelder_mead

__all__ = [
    "DEFAULT",
    "FORMULATIONS",
    "Formulation",
    "get_formulation",
    "names",
    "path_of",
    "register_formulation",
    "solve",
]


class Formulation(Protocol):
    """What every formulation is: a function of a problem and keyword options returning a Design."""

    def __call__(self, problem: Problem, **options) -> Design: ...


#: Formulations by name.
FORMULATIONS: dict[str, Formulation] = {
    "nelder-mead": nelder_mead.solve,
    "ipopt-closed-form": ipopt_symbolic.solve,
    "ipopt-kkt": ipopt_kkt.solve,
    "ipopt-closed-form-callback": ipopt_epigraph.solve_closed_form,
    "ipopt-kkt-callback": ipopt_epigraph.solve_kkt,
}

#: The formulation ``optimize`` runs unless told otherwise: it reaches the best margin of
#: every other formulation on the presets and random polygons (tests/test_formulations_ipopt_symbolic.py)
#: in the least time (``bench``: panel-a, 16 starts).
DEFAULT = "ipopt-closed-form"


def names() -> list[str]:
    """Names of the registered formulations, in registration order."""
    return list(FORMULATIONS)


#: How values and derivatives are computed, per cost backend of a Python-loop formulation.
_BACKEND_PATHS = {
    "python": "python (scipy)",
    "qp": "python (scipy + QPs)",
    "casadi": "interpreted CasADi",
    "c": "generated C",
}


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


def register_formulation(name: str, solve_fn: Formulation) -> None:
    """Register ``solve_fn(problem, **options) -> Design`` under ``name``."""
    FORMULATIONS[name] = solve_fn


def get_formulation(name: str) -> Formulation:
    """The formulation registered as ``name``; :class:`ParameterError` listing the valid names otherwise."""
    try:
        return FORMULATIONS[name]
    except KeyError:
        raise ParameterError(f"unknown formulation {name!r}; valid formulations: {', '.join(names())}") from None


#: Most multi-start local searches one call runs (``--starts``).
MAX_STARTS = 1000


def solve(problem: Problem, formulation: str = DEFAULT, **options) -> Design:
    """Run formulation ``formulation`` on ``problem`` (seeds and start counts checked first)."""
    fn = get_formulation(formulation)
    if "seed" in options:
        options["seed"] = check_seed(options["seed"], "seed of the random starts")
    if "starts" in options:
        options["starts"] = check_count(options["starts"], "starts (number of multi-start local searches)")
        if options["starts"] > MAX_STARTS:
            raise ParameterError(
                f"starts = {options['starts']} is more than {MAX_STARTS} local searches (hours of search, and "
                f"minutes of start screening before the first one); use at most {MAX_STARTS}, or run several seeds"
            )
    design = fn(problem, **options)
    # A search whose callbacks refused to evaluate after Ctrl-C or SIGTERM may have
    # returned failed starts instead of raising: it is an interrupted run, not a result.
    interrupts.check()
    return design
