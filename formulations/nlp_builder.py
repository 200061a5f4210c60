"""The contract between the multi-start IPOPT search and the NLP builders of the IPOPT formulations.

:class:`.ipopt_starts.MultiStartSearch` uses a builder only through the hooks of
:class:`NlpBuilder`, each declared once here with its default:

* ``engine``: margins of layouts (``engine(θ).margin``) and the ``n_evaluations`` count;
* :meth:`NlpBuilder.bounds`: variable and row bounds of the NLP (``w = [θ; t; …]``);
* :meth:`NlpBuilder.make_solver`: the IPOPT solvers (main, free phases, capped free phase),
  with ``ipopt_defaults`` over :data:`.ipopt_nlp.IPOPT_OPTIONS`;
* ``free_phases`` (``(second_order, max_iter, options)`` per phase) and ``free_max_iter``
  (cap of the single free phase; ``0``: none, ``None``: uncapped);
* :meth:`NlpBuilder.initial`: the NLP start of a layout, or :class:`StartRejected`;
* :meth:`NlpBuilder.theta_of`, :meth:`NlpBuilder.t_of`: layout and ``t`` of a solution ``w``;
* :meth:`NlpBuilder.screen_scores`: margins of start candidates (default: the scipy path);
* ``needs_hover_feasible_start`` with :meth:`NlpBuilder.hover_slack` and
  :meth:`NlpBuilder.hover_slack_values`: the hover repair of a start outside the thrust box;
* :meth:`NlpBuilder.lagrangian_gradient`: ``∇f + Jᵀλ`` for the kink-move certificate (default: none);
* :meth:`NlpBuilder.dual_bound`: a certified lower bound and duality gap at a solution (default: none);
* ``keep_solution``: whether each start's ``w`` is kept in its IPOPT details.

:class:`CallbackNlpBuilder` is the base of the builders whose NLP is a CasADi graph
over Python callbacks (``ipopt-closed-form-callback``, ``ipopt-kkt-callback``, the
robust epigraph): they write :meth:`CallbackNlpBuilder.build`, and the solvers and
bounds follow.  A subclass that leaves an abstract hook out fails when it is defined
(a ``TypeError`` naming the hooks), unless it declares itself a base with
``class B(NlpBuilder, abstract=True)``.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np

from casadi_codesign.cost.derivatives import SensitivityCallback
from casadi_codesign.cost.problem import Problem
from casadi_codesign.errors import CodesignError

__all__ = [
    "CallbackNlpBuilder",
    "DualBound",
    "NlpBounds",
    "NlpBuilder",
    "StartRejected",
    "SymbolicNlp",
    "epigraph_start",
]


class StartRejected(CodesignError):
    """A start the search cannot use; the message is the start's status (e.g. hover infeasible)."""


@dataclass(frozen=True)
class NlpBounds:
    """Bounds of an NLP: rows ``lbg ≤ g(w) ≤ ubg`` and variables ``lbw ≤ w ≤ ubw`` (θ first)."""

    lbg: np.ndarray
    ubg: np.ndarray
    lbw: np.ndarray
    ubw: np.ndarray


@dataclass(frozen=True)
class SymbolicNlp:
    """An NLP as CasADi expressions (variables ``x``, objective ``f``, rows ``g``) and its bounds."""

    x: ca.MX
    f: ca.MX
    g: ca.MX
    bounds: NlpBounds


@dataclass(frozen=True)
class DualBound:
    """A certified lower bound of the margin at a solution and the duality gap at its binding facet."""

    bound: float
    gap: float


class NlpBuilder(abc.ABC):
    """One formulation's NLP for :class:`.ipopt_starts.MultiStartSearch` (module docstring).

    Subclasses set ``problem`` and ``engine`` (anything with ``engine(θ).margin`` and an
    ``n_evaluations`` count) in their ``__init__``.
    """

    #: The formulation's name.
    name: ClassVar[str] = ""
    #: IPOPT options over :data:`.ipopt_nlp.IPOPT_OPTIONS`.
    ipopt_defaults: ClassVar[dict] = {}
    #: Free phases ``(second_order, max_iter, IPOPT options)`` of each start; empty: one free phase.
    free_phases: tuple = ()
    #: Cap on the iterations of the single free phase: ``0`` no free phase, ``None`` no cap.
    free_max_iter: ClassVar[int | None] = None
    #: Whether a start outside the hover-feasible set is first repaired (:meth:`hover_slack`).
    needs_hover_feasible_start: ClassVar[bool] = False
    #: Whether the search keeps each start's solution ``w`` in its IPOPT details (``"w"``).
    keep_solution: ClassVar[bool] = False

    problem: Problem
    engine: object
    _repair_callbacks: tuple = ()

    def __init_subclass__(cls, abstract: bool = False, **kwargs):
        super().__init_subclass__(**kwargs)
        if abstract:
            return
        missing = sorted(n for n in dir(cls) if getattr(getattr(cls, n, None), "__isabstractmethod__", False))
        if missing:
            raise TypeError(f"NLP builder {cls.__name__} does not define {', '.join(missing)}")
        if not cls.name:
            raise TypeError(f"NLP builder {cls.__name__} must set the class attribute name (its formulation)")

    @abc.abstractmethod
    def bounds(self) -> NlpBounds:
        """Bounds of the NLP's variables and rows (θ's bounds are replaced by the search's cells)."""

    @abc.abstractmethod
    def make_solver(self, name: str, options: dict, second_order: str | None = None):
        """An IPOPT solver ``solver(x0=, lbx=, ubx=, lbg=, ubg=)`` with ``stats()``, called ``name``."""

    @abc.abstractmethod
    def initial(self, theta0: np.ndarray) -> np.ndarray:
        """The NLP start ``w0`` at the layout ``theta0``; :class:`StartRejected` when there is none."""

    def theta_of(self, w: np.ndarray) -> np.ndarray:
        """The layout (rad) in a solution ``w``."""
        return w[: self.problem.n_modules]

    def t_of(self, w: np.ndarray) -> float:
        """The epigraph variable ``t`` in a solution ``w``."""
        return float(w[self.problem.n_modules])

    def screen_scores(self, thetas: np.ndarray) -> np.ndarray:
        """Margins of start candidates (K × N, rad); NaN where the pipeline fails.  Default: the scipy path."""
        out = np.full(len(thetas), np.nan)
        for c, th in enumerate(thetas):
            try:
                out[c] = float(self.problem.cost(th, wrap=True)[0])
            except CodesignError:
                continue
        return out

    def hover_slack(self, theta: ca.MX) -> ca.MX:
        """Thrust slacks ``[ū_0 − u_l, u_h − ū_0, …]`` (8N) as an expression of ``theta`` (hover repair).

        Default: a :class:`~casadi_codesign.cost.derivatives.SensitivityCallback` on ``engine``,
        kept alive by the builder as long as the solver built on it.
        """
        cb = SensitivityCallback(self.problem, ("slack",), engine=self.engine, name="hover_slack")
        self._repair_callbacks = (*self._repair_callbacks, cb)
        return cb(theta)

    def hover_slack_values(self, theta: np.ndarray) -> np.ndarray:
        """The thrust slacks (8N) at the layout ``theta`` (start of the hover repair)."""
        return self.engine(theta).slack

    def lagrangian_gradient(self, w: np.ndarray, lam_g: np.ndarray) -> np.ndarray | None:
        """``∇f + Jᵀλ_g`` at ``w`` (CasADi's sign of ``lam_g``), or None: kink moves are then always re-solved."""
        return None

    def dual_bound(self, w: np.ndarray) -> DualBound | None:
        """A certified lower bound of the margin at the solution ``w``, or None (no such bound)."""
        return None


class CallbackNlpBuilder(NlpBuilder, abstract=True):
    """A builder whose NLP is a CasADi graph (:meth:`build`), on Python callbacks kept alive by the builder.

    The first graph built gives the bounds and the main solver; every further solver
    (the free phases) is built on a graph of its own.
    """

    def __init__(self, problem: Problem, engine):
        self.problem = problem
        self.engine = engine
        self._first: SymbolicNlp | None = None
        self._first_used = False

    @abc.abstractmethod
    def build(self, second_order: str | None = None) -> SymbolicNlp:
        """The NLP as CasADi expressions; ``second_order`` is the callbacks' Hessian mode."""

    def _first_nlp(self) -> SymbolicNlp:
        if self._first is None:
            self._first = self.build()
        return self._first

    def bounds(self) -> NlpBounds:
        return self._first_nlp().bounds

    def make_solver(self, name: str, options: dict, second_order: str | None = None):
        if second_order is None and not self._first_used:
            nlp, self._first_used = self._first_nlp(), True
        else:
            nlp = self.build(second_order)
        return ca.nlpsol(name, "ipopt", {"x": nlp.x, "f": nlp.f, "g": nlp.g}, options)


def epigraph_start(engine, theta0) -> np.ndarray:
    """``(θ0, t0)`` of a worst-case epigraph over scenarios: ``t0`` just below the least margin at ``θ0``.

    Raises :class:`StartRejected` where a scenario has no margin (``engine(θ0)`` fails or is not finite).
    """
    try:
        m = engine(theta0).margin
    except CodesignError as exc:
        raise StartRejected(f"start rejected: {exc}") from exc
    if not np.isfinite(m):
        raise StartRejected("start rejected: a scenario has no margin there")
    return np.concatenate([theta0, [m - 1e-3 * abs(m)]])
