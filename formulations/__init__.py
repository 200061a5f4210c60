"""Solver formulations of the layout co-design problem (installed as ``casadi_codesign.formulations``).

Each formulation is one module ending with its declared record, ``SPEC =``
:class:`~.spec.FormulationSpec` ``(...)``: its name, ``solve(problem, **options) -> Design``,
its options (types, defaults, one-line docs), budget option, backends and paths, and
what it supports (``--robust``, ``--hessian``, ``codegen``, its cross-check twin, its
``bench`` and scaling-study rows).  :data:`FORMULATIONS` holds the records by name;
:func:`get` is the one lookup and :func:`solve` the one entry point (unknown names and
options are a :class:`~casadi_codesign.errors.ParameterError` listing the valid ones).
All share one :class:`casadi_codesign.cost.Problem` and return one
:class:`casadi_codesign.cost.Design`, so they can be run on the same problem and
compared (:mod:`.comparison`).  :mod:`.nelder_mead` is the paper's derivative-free
multi-start search, :mod:`.ipopt_epigraph` the two IPOPT epigraph formulations,
:mod:`.differential_evolution` the global baseline and :mod:`.starts` the seeded start
layouts they share.  docs/adding-a-formulation.md says how to add one.
"""

from __future__ import annotations

from casadi_codesign import interrupts
from casadi_codesign.checks import check_count, check_seed
from casadi_codesign.cost.design import Design
from casadi_codesign.cost.problem import Problem
from casadi_codesign.errors import ParameterError

from . import differential_evolution, ipopt_epigraph, ipopt_kkt, ipopt_symbolic, nelder_mead
from .spec import FormulationSpec

__all__ = [
    "DEFAULT",
    "FORMULATIONS",
    "FormulationSpec",
    "get",
    "names",
    "options_help",
    "path_of",
    "register",
    "solve",
    "specs",
]

#: Declared records by name, in registration order (the order of ``compare``, ``bench`` and ``--help``).
FORMULATIONS: dict[str, FormulationSpec] = {}


def register(spec: FormulationSpec) -> None:
    """Register a formulation's record under its name (replacing one of the same name)."""
    if not isinstance(spec, FormulationSpec):
        raise ParameterError(f"register takes a FormulationSpec, got {type(spec).__name__}")
    FORMULATIONS[spec.name] = spec


for _spec in (
    nelder_mead.SPEC,
    ipopt_symbolic.SPEC,
    ipopt_kkt.SPEC,
    ipopt_epigraph.SPEC_CLOSED_FORM,
    ipopt_epigraph.SPEC_KKT,
    differential_evolution.SPEC,
):
    register(_spec)

#: The formulation ``optimize`` runs unless told otherwise: it reaches the best margin of
#: every other formulation on the presets and random polygons (tests/test_formulations_ipopt_symbolic.py)
#: in the least time (``bench``: panel-a, 16 starts).
DEFAULT = "ipopt-closed-form"


def names() -> list[str]:
    """Names of the registered formulations, in registration order."""
    return list(FORMULATIONS)


def specs() -> list[FormulationSpec]:
    """The registered records, in registration order."""
    return list(FORMULATIONS.values())


def get(name: str) -> FormulationSpec:
    """The record registered as ``name``; :class:`ParameterError` listing the valid names otherwise."""
    try:
        return FORMULATIONS[name]
    except (KeyError, TypeError):
        raise ParameterError(f"unknown formulation {name!r}; valid formulations: {', '.join(names())}") from None


def path_of(design: Design) -> str:
    """The path a design's formulation really used for values and derivatives.

    The path the formulation recorded (:attr:`.SearchInfo.path`: generated C or interpreted
    CasADi for the symbolic NLPs), else its record's path for the design's backend
    (:attr:`.FormulationSpec.paths`: Python callbacks, or the cost backend Nelder–Mead called).
    """
    recorded = design.info.path
    if recorded:
        return recorded
    spec = FORMULATIONS.get(design.formulation)
    return spec.path(design.backend) if spec is not None else design.backend


def options_help() -> str:
    """Every formulation's summary and own options, one a line (``optimize --help``, the docs)."""
    return "\n".join(spec.help_text() for spec in specs())


#: Most multi-start local searches one call runs (``--starts``).
MAX_STARTS = 1000


def solve(problem: Problem, formulation: str = DEFAULT, **options) -> Design:
    """Run formulation ``formulation`` on ``problem``.

    Seeds and start counts are checked first, then every option against the formulation's
    record (:meth:`.FormulationSpec.check_options`: an unknown option, one of the wrong type
    or a backend it does not run on is a :class:`ParameterError` naming the valid ones).
    """
    spec = get(formulation)
    if "seed" in options:
        options["seed"] = check_seed(options["seed"], "seed of the random starts")
    if "starts" in options:
        options["starts"] = check_count(options["starts"], "starts (number of multi-start local searches)")
        if options["starts"] > MAX_STARTS:
            raise ParameterError(
                f"starts = {options['starts']} is more than {MAX_STARTS} local searches (hours of search, and "
                f"minutes of start screening before the first one); use at most {MAX_STARTS}, or run several seeds"
            )
    spec.check_options(options)
    design = spec.solve(problem, **options)
    # A search whose callbacks refused to evaluate after Ctrl-C or SIGTERM may have
    # returned failed starts instead of raising: it is an interrupted run, not a result.
    interrupts.check()
    return design
