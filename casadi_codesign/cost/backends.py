"""Cost backends: the :class:`CostBackend` protocol and the one registry of backends.

A cost backend decides how :meth:`Problem.evaluate <casadi_codesign.cost.problem.Problem.evaluate>`
and :meth:`Problem.cost <casadi_codesign.cost.problem.Problem.cost>` compute the saturation
margin of a layout.  The closed form (:func:`.margin.closed_form_margin`) is always
computed; a backend may add

- a second margin computation from the pipeline's matrices (:meth:`CostBackend.margin`,
  the paper's 8N QPs for ``"qp"``), kept in ``Evaluation.qp``;
- a generated function of θ (:meth:`CostBackend.evaluate`, ``"casadi"`` and ``"c"``),
  kept in ``Evaluation.generated`` and then the evaluation's margin;
- a fast path θ → (margin, J*) (:meth:`CostBackend.cost`) used by ``Problem.cost``, and
  θ → (margin, spacing violation) (:meth:`CostBackend.objective_terms`) used by Nelder–Mead.

Every place that lists or checks backends (CLI choices, ``bench``, study specs,
``compare``) reads :data:`COST_BACKENDS` / :func:`backend_names` and looks a name up with
:func:`get_backend`, which raises :class:`~casadi_codesign.errors.BackendError` naming
the valid backends.  The generated backends are registered lazily: their module is
imported the first time one of them is looked up, so importing the package never
imports the code generator.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from ..errors import BackendError
from .margin import MarginResult, input_covariance_factor, qp_margin

if TYPE_CHECKING:  # pragma: no cover
    from .problem import Problem

__all__ = [
    "COST_BACKENDS",
    "DEFAULT_BACKEND",
    "CostBackend",
    "GeneratedResult",
    "backend_names",
    "get_backend",
    "prepare_backend",
    "register_backend",
]

#: The backend used when none is named: the closed form.
DEFAULT_BACKEND = "python"


@runtime_checkable
class GeneratedResult(Protocol):
    """What a generated backend's :meth:`CostBackend.evaluate` returns (e.g. ``codegen.CostResult``)."""

    margin: float
    h2_cost: float

    def residuals(self) -> dict: ...

    def to_dict(self) -> dict: ...


@runtime_checkable
class CostBackend(Protocol):
    """What every cost backend provides.

    Attributes
    ----------
    name : str
        The name it is registered under.
    """

    name: str

    def margin(
        self, ubar: np.ndarray, K: np.ndarray, S2: np.ndarray, u_min: float, u_max: float
    ) -> MarginResult | None:
        """A margin computed besides the closed form from ``ubar`` (N·4,), ``K`` (4N×12), ``S2`` (12×12); or None."""
        ...

    def evaluate(self, problem: Problem, theta: np.ndarray) -> GeneratedResult | None:
        """A generated evaluation of ``theta`` that replaces the closed-form margin; or None."""
        ...

    def cost(self, problem: Problem, theta: np.ndarray) -> tuple[float, float] | None:
        """A fast ``(margin, J*)`` at ``theta``; None to run the full evaluation instead."""
        ...

    def objective_terms(self, problem: Problem, theta: np.ndarray) -> tuple[float, float] | None:
        """``(margin, spacing violation in m)`` at ``theta`` in one call; None if the backend has no such path."""
        ...


class ClosedFormBackend:
    """``"python"``: the closed-form margin only (min over the 8N facets of ``d/σ``)."""

    name = "python"

    def margin(self, ubar, K, S2, u_min, u_max) -> MarginResult | None:
        return None

    def evaluate(self, problem, theta) -> GeneratedResult | None:
        return None

    def cost(self, problem, theta) -> tuple[float, float] | None:
        return None

    def objective_terms(self, problem, theta) -> tuple[float, float] | None:
        return None


class QPBackend(ClosedFormBackend):
    """``"qp"``: the paper's literal 8N QPs (qpsolvers + Clarabel) besides the closed form."""

    name = "qp"

    def margin(self, ubar, K, S2, u_min, u_max) -> MarginResult | None:
        return qp_margin(ubar, input_covariance_factor(K, S2), u_min, u_max)


def _generated(name: str) -> CostBackend:
    # Imported on first use: the code generator is only loaded when a generated backend is asked for.
    from .codegen.runtime import GeneratedBackend

    return GeneratedBackend(name)


class _Registry(Mapping):
    """Backends by name, in registration order; lazily created entries are built on first lookup."""

    def __init__(self) -> None:
        self._backends: dict[str, CostBackend | None] = {}
        self._factories: dict[str, Callable[[str], CostBackend]] = {}

    def add(
        self, name: str, backend: CostBackend | None = None, factory: Callable[[str], CostBackend] | None = None
    ) -> None:
        self._backends[name] = backend
        if factory is not None:
            self._factories[name] = factory

    def __getitem__(self, name: str) -> CostBackend:
        backend = self._backends[name]
        if backend is None:
            backend = self._backends[name] = self._factories[name](name)
        return backend

    def __iter__(self) -> Iterator[str]:
        return iter(self._backends)

    def __len__(self) -> int:
        return len(self._backends)

    def __contains__(self, name: object) -> bool:
        return name in self._backends


#: Cost backends by name (a read-only mapping; add one with :func:`register_backend`).
COST_BACKENDS = _Registry()
COST_BACKENDS.add("python", ClosedFormBackend())
COST_BACKENDS.add("qp", QPBackend())
COST_BACKENDS.add("casadi", factory=_generated)
COST_BACKENDS.add("c", factory=_generated)


def backend_names() -> list[str]:
    """Names of the registered cost backends, in registration order."""
    return list(COST_BACKENDS)


def prepare_backend(problem: Problem, name: str) -> float:
    """Build what backend ``name`` needs for ``problem`` before a search (generated code is built here).

    Returns the seconds this took (generating and compiling C for ``"c"``, building the
    CasADi functions for ``"casadi"``; about 0 when they were built or cached before),
    so that searches report it apart from their own time.
    """
    compiled = getattr(get_backend(name), "compiled", None)
    if compiled is None:
        return 0.0
    t0 = time.perf_counter()
    compiled(problem)
    return time.perf_counter() - t0


def get_backend(name: str) -> CostBackend:
    """The backend registered as ``name``.

    Raises
    ------
    BackendError
        ``name`` is not registered; the message lists the valid names.
    """
    if name not in COST_BACKENDS:
        raise BackendError(f"unknown cost backend {name!r}; valid backends: {sorted(COST_BACKENDS)}")
    return COST_BACKENDS[name]


def register_backend(name: str, backend: CostBackend) -> None:
    """Register ``backend`` under ``name`` (it must provide :class:`CostBackend`'s methods)."""
    if not isinstance(backend, CostBackend):
        raise BackendError(
            f"backend {name!r} ({type(backend).__name__}) does not provide margin, evaluate, cost and objective_terms; "
            "see casadi_codesign.cost.backends.CostBackend"
        )
    COST_BACKENDS.add(name, backend)
