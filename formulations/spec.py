"""The declared record of a formulation: what it is, what it takes and where it can run.

Every formulation module ends with ``SPEC = FormulationSpec(...)``; the package's
registry (:data:`casadi_codesign.formulations.FORMULATIONS`) holds these records, and
everything that has to know a formulation's abilities reads them instead of naming it:
``optimize`` (budget option, ``--hessian``, ``--help``), ``codegen``, ``compare``,
``bench`` (backends, slow rows, variants), the scaling study and its plot, studies,
sizing and the robust search.  :meth:`FormulationSpec.check_options` is the one option
check: an unknown option or one of the wrong type is a
:class:`~casadi_codesign.errors.ParameterError` naming the valid options.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from casadi_codesign.errors import ParameterError

__all__ = ["Budget", "FormulationSpec", "Option", "ScalingRow", "COMMON_OPTIONS", "INT", "REAL"]

#: Types of numeric options: Python and numpy integers / reals alike (``bool`` is refused for both).
INT: tuple[type, ...] = (numbers.Integral,)
REAL: tuple[type, ...] = (numbers.Real,)


@dataclass(frozen=True)
class Option:
    """One keyword option of a formulation's ``solve``.

    ``types`` are the accepted types (``object``: anything); ``None`` is accepted when the
    default is ``None`` or ``optional`` is set; ``doc`` is one line for ``--help``, the
    docs and errors.
    """

    name: str
    types: tuple[type, ...]
    default: Any
    doc: str
    optional: bool = False

    def accepts(self, value) -> bool:
        """Whether ``value`` has one of the option's types (the formulation checks its range)."""
        if value is None and (self.default is None or self.optional):
            return True
        if object in self.types:
            return True
        if isinstance(value, bool) and bool not in self.types:
            return False
        return isinstance(value, self.types)

    def type_text(self) -> str:
        """The types as one word each (``int``, ``float``, ``str``, …)."""
        if object in self.types:
            return "any"
        names = {numbers.Integral: "int", numbers.Real: "float"}
        text = " or ".join(names.get(t, t.__name__) for t in self.types)
        return text + (" or None" if self.default is None or self.optional else "")

    def describe(self) -> str:
        """``name (type, default D): doc`` on one line."""
        return f"{self.name} ({self.type_text()}, default {self.default!r}): {self.doc}"


#: Options every formulation takes (``compare``, ``bench`` and studies pass them to any of them).
COMMON_OPTIONS: tuple[Option, ...] = (
    Option("starts", INT, 8, "number of multi-start local searches (at most 1000)"),
    Option("seed", INT, 0, "seed of numpy.random.default_rng for the random starts"),
    Option("backend", (str,), "c", "cost backend of the search (see the formulation's backends)"),
    Option("theta0", (object,), None, "first start (N angles, rad; default: evenly spaced)"),
    Option("progress", (bool,), False, "progress bar over the starts on stderr"),
    Option("check_backend", (str,), "qp", "backend re-evaluating the returned layout (None: the search's)", True),
)


@dataclass(frozen=True)
class Budget:
    """The option bounding each local search, as ``optimize --budget N`` sets it."""

    #: Keyword of ``solve`` (e.g. ``"max_evaluations"``).
    option: str
    #: What one unit of the budget is (e.g. ``"cost evaluations"``).
    unit: str
    #: The default, in words (e.g. ``"400 x modules"``).
    default: str


@dataclass(frozen=True)
class ScalingRow:
    """How the scaling study (:mod:`casadi_codesign.scaling_study`) runs a formulation."""

    #: Cost backend of its rows.
    backend: str
    #: Largest N it runs at (``None``: every N) and why; rows beyond are skipped with the reason.
    cap: int | None = None
    cap_reason: str = ""
    #: Lower cap of ``bench --quick`` (``None``: as :attr:`cap`) and why.
    quick_cap: int | None = None
    quick_cap_reason: str = ""


@dataclass(frozen=True)
class FormulationSpec:
    """A formulation's declared record (module docstring).

    Attributes
    ----------
    name : str
        Registered name (``--formulation NAME``).
    solve : callable
        ``solve(problem, **options) -> Design``.
    summary : str
        One line: what the formulation is.
    options : tuple of Option
        Its own options besides :data:`COMMON_OPTIONS` (checked by :meth:`check_options`).
    budget : Budget or None
        The option ``optimize --budget`` sets (``None``: no per-search budget).
    paths : mapping
        Cost backend it accepts -> the path that then computes values and derivatives
        (:func:`casadi_codesign.formulations.path_of`); its keys are the backends it runs on.
    bench_backends : tuple of str
        Backends of its ``bench`` rows (those of :attr:`paths` that give a distinct path).
    supports_robust : bool
        ``optimize --robust`` can run it (:mod:`.robust`).
    supports_hessian : bool
        Takes ``hessian="lbfgs"|"exact"`` (``optimize --hessian``).
    codegen : callable or None
        ``codegen(problem, options, out_dir, force) -> dict``: generate and compile its NLP
        (``codegen --formulation``); ``None``: it has no generated NLP.
    twin : str or None
        Its independent cross-check: the formulation computing the same optimum another way.
    slow_in_bench : bool
        Takes minutes in ``bench`` (panel-a, 16 starts): left out of ``bench --quick``.
    bench_variants : tuple of mapping
        Further ``bench`` rows with these options, next to its default row.
    scaling : ScalingRow or None
        Its rows of the scaling study (``None``: not in it).
    plot_style : (colour, marker)
        Its line in the scaling plot.
    compiled_per_shape : bool
        Its generated code takes the problem's numbers as parameters
        (:mod:`casadi_codesign.cost.codegen.numbers`): problems of one shape share one build, so
        bulk work over masses (sizing's bisection, studies) runs it instead of a derivative-free search.
    screen : callable or None
        ``screen(problem) -> score`` with ``score(thetas)`` the margins of many layouts (K × N, rad;
        NaN where a layout has no value) on the formulation's own generated graph, residual-checked
        (:class:`.generated_nlp.GraphEngine`): bulk screening of candidate layouts (sizing's seeds)
        then runs on the code its search runs on.  ``None``: screening runs on the scipy pipeline.
    build_ahead : callable or None
        ``build_ahead(problem) -> dict``: start building its generated code for ``problem`` in a
        detached process unless it is cached (:mod:`casadi_codesign.cost.codegen.background`), for
        bulk work that will need it soon (sizing's later module counts build while the first is
        searched); a later search of that shape waits for the build instead of compiling again.
    """

    name: str
    solve: Callable[..., Any]
    summary: str
    paths: Mapping[str, str]
    options: tuple[Option, ...] = ()
    budget: Budget | None = None
    bench_backends: tuple[str, ...] = ()
    supports_robust: bool = False
    supports_hessian: bool = False
    codegen: Callable[..., dict] | None = None
    twin: str | None = None
    slow_in_bench: bool = False
    bench_variants: tuple[Mapping[str, Any], ...] = ()
    scaling: ScalingRow | None = None
    plot_style: tuple[str, str] = ("#444444", "x")
    compiled_per_shape: bool = False
    screen: Callable[[Any], Callable[[Any], Any]] | None = None
    build_ahead: Callable[[Any], dict] | None = None
    #: Default of :attr:`COMMON_OPTIONS`' ``backend`` for this formulation.
    default_backend: str = "c"
    _by_name: dict = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        names = [o.name for o in self.all_options()]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"formulation {self.name!r} declares option(s) {twice} more than once")
        if self.budget is not None and self.budget.option not in names:
            raise ValueError(f"formulation {self.name!r}: budget option {self.budget.option!r} is not an option")
        if not set(self.bench_backends) <= set(self.paths):
            raise ValueError(f"formulation {self.name!r}: bench backends {self.bench_backends} not all in its paths")
        object.__setattr__(self, "_by_name", {o.name: o for o in self.all_options()})

    @property
    def backends(self) -> tuple[str, ...]:
        """Cost backends it accepts."""
        return tuple(self.paths)

    def all_options(self) -> tuple[Option, ...]:
        """:data:`COMMON_OPTIONS` (with this formulation's backend default) then its own options."""
        common = tuple(replace(o, default=self.default_backend) if o.name == "backend" else o for o in COMMON_OPTIONS)
        return common + tuple(self.options)

    def option_names(self) -> list[str]:
        return [o.name for o in self.all_options()]

    def check_options(self, options: Mapping[str, Any]) -> None:
        """Refuse an unknown option, one of the wrong type, or a backend it does not run on."""
        unknown = sorted(set(options) - set(self._by_name))
        if unknown:
            raise ParameterError(
                f"formulation {self.name!r} has no option(s) {unknown}; valid options: {', '.join(self.option_names())}"
            )
        for key, value in options.items():
            opt = self._by_name[key]
            if not opt.accepts(value):
                raise ParameterError(
                    f"option {key} of formulation {self.name!r} must be {opt.type_text()}, got {value!r} "
                    f"({type(value).__name__}): {opt.doc}"
                )
        backend = options.get("backend")
        if backend is not None and backend not in self.paths:
            raise ParameterError(
                f"formulation {self.name!r} runs on the backends {', '.join(self.paths)}, not {backend!r}"
            )

    def path(self, backend: str) -> str:
        """The path computing values and derivatives when run on ``backend``."""
        return self.paths.get(backend, backend)

    def help_text(self) -> str:
        """Its summary and options, for ``--help`` and the docs (one option a line)."""
        lines = [f"{self.name}: {self.summary}"]
        lines += [f"  {o.describe()}" for o in self.options]
        return "\n".join(lines)
