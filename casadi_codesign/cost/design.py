"""Results of a formulation: ``Design`` (the best layout and its evaluation), ``StartResult`` and ``SearchInfo``.

A design's :attr:`Design.status` is a :class:`~casadi_codesign.search_status.Status` (ok,
budget-stopped, infeasible, failed) with the detail in :attr:`Design.message`; what a
formulation recorded about its search (path, starts run, Hessian, generated NLP, the
fixed-iteration check) is read as the typed :class:`SearchInfo` (:attr:`Design.info`)
from the JSON keys the formulations write into :attr:`Design.extras`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..search_status import OK_MESSAGE, Status, join_messages, parse_status

if TYPE_CHECKING:  # pragma: no cover
    from .problem import Evaluation, Problem

__all__ = [
    "OK_MESSAGE",
    "Design",
    "FixedIterationCheck",
    "NlpBuild",
    "SearchInfo",
    "StartResult",
    "Status",
    "buildable_status",
]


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


@dataclass(frozen=True)
class NlpBuild:
    """The generated NLP library a symbolic formulation built or loaded (JSON key ``nlp_library``)."""

    hash: str | None
    #: Loaded from the cache: nothing was generated or compiled in this run.
    reused: bool
    generate_seconds: float | None
    compile_seconds: float | None
    library: str | None

    @property
    def build_seconds(self) -> float:
        """Generate + compile seconds of its build (also when it came from the cache: its recorded build)."""
        return (self.generate_seconds or 0.0) + (self.compile_seconds or 0.0)

    @classmethod
    def from_dict(cls, d: dict) -> NlpBuild:
        return cls(
            d.get("hash"),
            bool(d.get("reused", True)),
            d.get("generate_seconds"),
            d.get("compile_seconds"),
            d.get("library"),
        )


@dataclass(frozen=True)
class FixedIterationCheck:
    """The generated NLP's optimum re-checked on the scipy path (JSON key ``fixed_iteration_check``).

    ``record`` is the whole JSON record (per-layout rows, tolerance, seconds).
    """

    ok: bool
    margin_relative_difference: float | None
    care_residual: float | None
    lyapunov_residual: float | None
    #: The callback formulation the run was repeated with when the check failed, else ``None``.
    resolved_with: str | None
    record: dict = field(default_factory=dict, compare=False, repr=False)

    #: The fields ``bench`` rows carry.
    SUMMARY = ("ok", "margin_relative_difference", "care_residual", "lyapunov_residual", "resolved_with")

    @classmethod
    def from_dict(cls, d: dict) -> FixedIterationCheck:
        return cls(
            bool(d.get("ok")),
            d.get("margin_relative_difference"),
            d.get("care_residual"),
            d.get("lyapunov_residual"),
            d.get("resolved_with"),
            d,
        )

    def summary(self) -> dict:
        """:data:`SUMMARY` as a dict (a ``bench`` row's ``fixed_iteration_check``)."""
        return {k: getattr(self, k) for k in self.SUMMARY}


@dataclass(frozen=True)
class SearchInfo:
    """What a formulation recorded about its search, read from :attr:`Design.extras` by JSON key.

    Formulations write these keys (``optimize --json`` carries them unchanged); ``bench``,
    the scaling study, studies and the command line read them here, typed.  A key a
    formulation does not write is ``None``.
    """

    #: The path that computed values and derivatives ("generated C", "interpreted CasADi", …).
    path: str | None = None
    #: Local searches run (fewer than asked when ``agree`` stopped the search).
    starts_run: int | None = None
    #: Hessian of the Lagrangian, in words.
    hessian: str | None = None
    #: Form of the constraint Jacobian, in words.
    jacobian: str | None = None
    #: The generated NLP library.
    nlp_library: NlpBuild | None = None
    #: The fixed-iteration check of a generated NLP's optimum.
    fixed_iteration_check: FixedIterationCheck | None = None
    #: Seconds building (or loading) the generated NLP before the search.
    setup_seconds: float | None = None
    #: Layouts the generated NLP's engine re-evaluated on the scipy path.
    engine_fallbacks: int | None = None

    @classmethod
    def from_extras(cls, extras: dict, default_starts_run: int | None = None) -> SearchInfo:
        lib, chk = extras.get("nlp_library"), extras.get("fixed_iteration_check")
        starts_run = extras.get("starts_run", default_starts_run)
        return cls(
            path=None if extras.get("path") is None else str(extras["path"]),
            starts_run=None if starts_run is None else int(starts_run),
            hessian=extras.get("hessian"),
            jacobian=extras.get("jacobian"),
            nlp_library=NlpBuild.from_dict(lib) if isinstance(lib, dict) else None,
            fixed_iteration_check=FixedIterationCheck.from_dict(chk) if isinstance(chk, dict) else None,
            setup_seconds=extras.get("setup_seconds"),
            engine_fallbacks=extras.get("engine_fallbacks"),
        )


def buildable_status(status: Status, evaluation: Evaluation) -> tuple[Status, str]:
    """``(status, message)`` of a search result, never ``ok`` while a constraint is violated.

    A search whose best layout is not :attr:`Evaluation.feasible` (hover thrust inside
    the limits, payload clearance and spacing met) gets :attr:`Status.INFEASIBLE` and a
    message naming the violations and how many modules a greedy placement fits; a
    feasible one keeps ``status`` and an empty message.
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
    return Status.INFEASIBLE, message


def _fmt_angles(values) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in values) + "]"


@dataclass(repr=False)
class Design:
    """Result of a formulation: the best layout with every intermediate of its evaluation.

    ``theta`` is canonical (wrapped to [0, 2π), sorted); ``evaluation`` was recomputed
    at ``theta`` with the QP backend, so ``evaluation.margin_qp`` checks the closed form.
    ``status`` is :attr:`Status.OK` only when the layout is feasible and buildable
    (:func:`buildable_status`, applied on construction, whatever the formulation);
    otherwise :attr:`Status.INFEASIBLE` and ``message`` says why (an ok design with nothing
    more to say has :data:`OK_MESSAGE`).  ``repr(design)`` is a one-screen summary, like
    scipy's ``OptimizeResult``; :meth:`save` writes the design file that
    :func:`casadi_codesign.load_design` reads back.  A status given as text
    on construction (design files and study rows of earlier versions), e.g. ``"ok (Solved_To_Acceptable_Level)"``, is read by
    :func:`~casadi_codesign.search_status.parse_status`: its detail joins ``message``.
    ``extras`` holds what the formulation recorded, by JSON key; :attr:`info` reads the
    keys bench and studies use as typed fields.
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
    status: Status = Status.OK
    extras: dict = field(default_factory=dict)
    message: str = ""
    #: Seconds spent building the cost backend's generated code (C compiled for ``"c"``)
    #: before the search, not part of :attr:`wall_time`; about 0 when nothing was built.
    compile_time: float = 0.0

    def __post_init__(self) -> None:
        given, detail = parse_status(self.status)
        status, infeasible = buildable_status(given, self.evaluation)
        object.__setattr__(self, "status", status)
        self.message = infeasible or join_messages(detail, self.message) or (OK_MESSAGE if status is Status.OK else "")

    def __setattr__(self, name, value) -> None:
        # After construction a status is a Status; its words go in ``message`` (text is read
        # only on construction, for design files and study rows of earlier versions).
        if name == "status" and "message" in self.__dict__ and not isinstance(value, Status):
            raise TypeError(f"Design.status must be a Status, got {value!r}; put the detail in Design.message")
        object.__setattr__(self, name, value)

    def __repr__(self) -> str:
        """One screen: status, message, θ (rad and degrees), margins, formulation, path, evaluations, times."""
        from ..simulation.noise import nominal_intensity

        ev, prob = self.evaluation, self.problem
        w = nominal_intensity(prob.disturbance)
        info = self.info
        rows = [
            ("status", str(self.status)),
            ("message", self.message),
            ("payload", f"{prob.payload.name}, {prob.n_modules} modules, {prob.disturbance} disturbance"),
            ("theta", f"{_fmt_angles(self.theta)} rad"),
            ("theta_deg", f"{_fmt_angles(np.degrees(self.theta))} deg"),
            ("margin", f"{self.margin:.6g} std devs at unit intensity; {self.margin / np.sqrt(w):.6g} at W = {w:g}"),
            ("h2_cost", f"{ev.h2_cost:.6g}"),
            ("feasible", f"{ev.feasible} (payload clearance {ev.payload_clearance * 1000:.1f} mm)"),
            ("formulation", self.formulation),
            ("path", info.path or "-"),
            ("backend", self.backend),
            ("evaluations", str(self.evaluations)),
            ("wall_time", f"{self.wall_time:.3g} s search, {self.compile_time:.3g} s building generated code"),
            ("seed", str(self.seed)),
        ]
        width = max(len(k) for k, _ in rows)
        return "Design(\n" + "\n".join(f"  {k.rjust(width)}: {v}" for k, v in rows) + "\n)"

    def save(self, path) -> Path:
        """Write the design file (``optimize --json``'s JSON) to ``path`` atomically; returns the file written.

        The output policy of :mod:`casadi_codesign.files` applies (regular files only,
        links written through, permissions kept).  :func:`casadi_codesign.load_design`
        reads it back (:meth:`~casadi_codesign.design_file.LoadedDesign.design` rebuilds
        the ``Design``).
        """
        from ..files import write_json_atomic

        return write_json_atomic(path, self.to_dict())

    @property
    def ok(self) -> bool:
        """The search converged to a feasible, buildable layout."""
        return self.status is Status.OK

    @property
    def margin(self) -> float:
        return self.evaluation.margin_closed_form

    @property
    def budget_stopped(self) -> bool:
        """Whether the search ran out of its evaluation budget (:attr:`Status.BUDGET_STOPPED`)."""
        return self.status is Status.BUDGET_STOPPED

    @property
    def info(self) -> SearchInfo:
        """What the formulation recorded about its search, typed (:class:`SearchInfo`)."""
        return SearchInfo.from_extras(self.extras, default_starts_run=len(self.starts))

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
                "status": self.status.value,
                "message": self.message,
                "budget_stopped": self.budget_stopped,
                "compile_time": self.compile_time,
                "starts": [s.to_dict() for s in self.starts],
            }
        )
        d.update(self.extras)
        return d
