"""Run every formulation on one problem and check that they agree.

Agreement (every formulation checking the others) means both:

* the best margins of all formulations agree within ``MARGIN_RTOL`` (1e-6) relative,
  ``|a - b| <= rtol * max(|a|, |b|)`` for every pair;
* at each formulation's optimum, every registered cost backend
  (:data:`casadi_codesign.cost.COST_BACKENDS`, so backends added later join
  automatically) gives the same margin within ``BACKEND_RTOL`` (1e-9) relative.

A formulation that raises, returns a layout that is not buildable (modules overlapping
each other or the payload, :mod:`casadi_codesign.vehicle.keepout`), or reports a non-"ok"
status (:class:`~casadi_codesign.search_status.Status`) counts as disagreeing.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from casadi_codesign.cost.backends import backend_names
from casadi_codesign.cost.design import Design
from casadi_codesign.cost.problem import Problem
from casadi_codesign.cost.tolerances import SPACING_TOLERANCE
from casadi_codesign.errors import CodesignError
from casadi_codesign.search_status import status_line
from casadi_codesign.threads import single_threaded_blas

from . import names as formulation_names
from . import path_of, solve

__all__ = [
    "MARGIN_RTOL",
    "BACKEND_RTOL",
    "FormulationRun",
    "Comparison",
    "compare_formulations",
    "rel_diff",
    "random_search_baseline",
]

MARGIN_RTOL = 1e-6
BACKEND_RTOL = 1e-9


def rel_diff(values) -> float:
    """Largest pairwise ``|a - b| / max(|a|, |b|)`` of ``values`` (0 for fewer than two)."""
    v = np.asarray([x for x in values], dtype=float)
    if v.size < 2:
        return 0.0
    if not np.all(np.isfinite(v)):
        return float("inf")
    spread = float(v.max() - v.min())
    scale = float(np.max(np.abs(v)))
    return spread / scale if scale > 0 else (0.0 if spread == 0 else float("inf"))


@dataclass
class FormulationRun:
    """One formulation's result in a comparison."""

    formulation: str
    design: Design | None
    error: str | None
    wall_time: float
    backend_margins: dict = field(default_factory=dict)

    @property
    def margin(self) -> float:
        return self.design.margin if self.design is not None else float("nan")

    @property
    def backend_spread(self) -> float:
        return rel_diff(self.backend_margins.values()) if self.backend_margins else float("inf")

    @property
    def ok(self) -> bool:
        d = self.design
        return (
            d is not None
            and d.ok
            and d.evaluation.buildable
            and d.problem.spacing_violation(d.theta) <= SPACING_TOLERANCE
            and self.backend_spread <= BACKEND_RTOL
        )

    @property
    def status(self) -> str:
        """The design's status value (``ok``, ``budget-stopped``, …), or ``error`` when the formulation raised."""
        return "error" if self.design is None else self.design.status.value

    @property
    def message(self) -> str:
        """The design's message, or the error."""
        return str(self.error) if self.design is None else self.design.message

    @property
    def status_text(self) -> str:
        """Status and message in one text (:func:`~casadi_codesign.search_status.status_line`)."""
        return status_line(self.design.status, self.message) if self.design is not None else f"error: {self.error}"

    def to_dict(self) -> dict:
        d = self.design
        return {
            "formulation": self.formulation,
            "margin": self.margin,
            "theta": None if d is None else d.theta.tolist(),
            "theta_deg": None if d is None else np.degrees(d.theta).tolist(),
            "evaluations": None if d is None else d.evaluations,
            "wall_time": self.wall_time,
            "build_time": None if d is None else d.compile_time,
            "search_time": None if d is None else d.wall_time,
            "path": None if d is None else path_of(d),
            "status": self.status,
            "message": self.message,
            "spacing_violation": None if d is None else d.problem.spacing_violation(d.theta),
            "payload_clearance": None if d is None else d.evaluation.payload_clearance,
            "buildable": None if d is None else d.evaluation.buildable,
            "module_centres": None if d is None else d.evaluation.module_centres[:2].T.tolist(),
            "backend_margins": self.backend_margins,
            "backend_spread": self.backend_spread,
            "extras": {} if d is None else d.extras,
        }


@dataclass
class Comparison:
    problem: Problem
    runs: list[FormulationRun]
    #: Random-search baseline: the best of seeded random buildable layouts
    #: (:func:`random_search_baseline`); every formulation must reach at least its margin.
    baseline: dict | None = None

    @property
    def margin_spread(self) -> float:
        return rel_diff([r.margin for r in self.runs])

    @property
    def agree(self) -> bool:
        return bool(self.runs) and not self.reasons()

    def reasons(self) -> list[str]:
        out = []
        for r in self.runs:
            if r.design is None:
                out.append(f"{r.formulation} failed: {r.error}")
                continue
            if not r.design.ok:
                out.append(f"{r.formulation} status {r.status_text!r}")
            if r.design.problem.spacing_violation(r.design.theta) > SPACING_TOLERANCE:
                out.append(f"{r.formulation} returned overlapping modules")
            for v in r.design.evaluation.clearance.violations:
                out.append(f"{r.formulation}: {v.describe()}")
            if r.backend_spread > BACKEND_RTOL:
                out.append(f"{r.formulation}: backends differ by {r.backend_spread:.2e} relative (> {BACKEND_RTOL:g})")
        if self.margin_spread > MARGIN_RTOL:
            out.append(f"best margins differ by {self.margin_spread:.2e} relative (> {MARGIN_RTOL:g})")
        b = self.baseline
        if b and np.isfinite(b["best_margin"]):
            for r in self.runs:
                if r.design is not None and r.margin < b["best_margin"] * (1 - MARGIN_RTOL):
                    out.append(
                        f"{r.formulation} is below the best of {b['layouts']} random layouts "
                        f"({r.margin:.6f} < {b['best_margin']:.6f})"
                    )
        return out

    def to_dict(self) -> dict:
        return {
            "problem": self.problem.describe(),
            "agree": self.agree,
            "margin_rtol": MARGIN_RTOL,
            "backend_rtol": BACKEND_RTOL,
            "margin_spread": self.margin_spread,
            "backends": sorted(backend_names()),
            "reasons": self.reasons(),
            "random_search_baseline": self.baseline,
            "runs": [r.to_dict() for r in self.runs],
        }

    def table(self) -> str:
        head = (
            f"{'formulation':<26} {'best margin':>14} {'evals':>7} {'build [s]':>9} {'search [s]':>10} "
            f"{'wall [s]':>9} {'backends':>9}  "
            f"{'path':<20} status / θ [deg]"
        )
        lines = [head, "-" * len(head)]
        for r in self.runs:
            d = r.design
            theta = "" if d is None else ", ".join(f"{a:.3f}" for a in np.degrees(d.theta))
            lines.append(
                f"{r.formulation:<26} {r.margin:>14.10f} {'' if d is None else d.evaluations:>7} "
                f"{'' if d is None else f'{d.compile_time:.2f}':>9} {'' if d is None else f'{d.wall_time:.2f}':>10} "
                f"{r.wall_time:>9.2f} {r.backend_spread:>9.1e}  {'' if d is None else path_of(d):<20} {r.status_text}"
            )
            if theta:
                lines.append(f"{'':<26}   θ = [{theta}]")
        b = self.baseline
        if b:
            lines.append(
                f"{'random search':<26} {b['best_margin']:>14.10f} {b['layouts']:>7} {'':>9} {b['seconds']:>10.2f} "
                f"{b['seconds']:>9.2f} "
                f"{'':>9}  {b['path']:<20} best of {b['layouts']} random buildable layouts "
                f"(Problem.cost_batch, seed {b['seed']})"
            )
        verdict = "YES" if self.agree else "NO"
        lines.append(
            f"agree: {verdict} (best margins spread {self.margin_spread:.1e} relative, tolerance "
            f"{MARGIN_RTOL:g}; cost backends {', '.join(sorted(backend_names()))} within {BACKEND_RTOL:g} "
            f"at every optimum)"
        )
        lines.extend(f"  - {why}" for why in self.reasons())
        return "\n".join(lines)


def random_search_baseline(problem: Problem, layouts: int = 64, seed: int = 0, backend: str = "casadi") -> dict:
    """Best margin of ``layouts`` seeded uniform random buildable layouts (spacing and payload
    keep-out, :meth:`~casadi_codesign.cost.Problem.buildable`), scored by one
    :meth:`~casadi_codesign.cost.Problem.cost_batch` call (``backend``; interpreted CasADi by
    default, nothing compiled)."""
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    draws = []
    for _ in range(200 * layouts):
        th = rng.uniform(0.0, 2 * np.pi, problem.n_modules)
        if problem.spacing_violation(th) == 0.0 and problem.buildable(th, wrap=True):
            draws.append(th)
            if len(draws) == layouts:
                break
    if not draws:
        return {"layouts": 0, "best_margin": float("nan"), "theta": None, "seed": seed, "seconds": 0.0, "path": backend}
    batch = problem.cost_batch(np.array(draws), backend=backend, wrap=True)
    i = int(np.nanargmax(batch.margins)) if np.any(np.isfinite(batch.margins)) else 0
    paths = {"casadi": "interpreted CasADi", "c": "generated C", "python": "python (scipy)"}
    return {
        "layouts": len(draws),
        "best_margin": float(batch.margins[i]),
        "theta": draws[i].tolist(),
        "seed": seed,
        "seconds": time.perf_counter() - t0,
        "path": paths.get(backend, backend),
        "statuses": {st: batch.statuses.count(st) for st in set(batch.statuses)},
    }


def compare_formulations(
    problem: Problem,
    formulations: list[str] | None = None,
    starts: int = 4,
    seed: int = 0,
    progress: bool = False,
    options: dict | None = None,
    baseline_layouts: int = 64,
) -> Comparison:
    """Run ``formulations`` (default: all registered) on ``problem`` with the same starts.

    ``options`` maps a formulation name to extra keyword arguments for it;
    ``baseline_layouts`` random layouts (0: none) make the random-search baseline row.
    """
    registered = formulation_names()
    names = registered if formulations is None else list(formulations)
    runs = []
    for name in names:
        t0 = time.perf_counter()
        try:
            with single_threaded_blas():
                design = solve(
                    problem, name, starts=starts, seed=seed, progress=progress, **(options or {}).get(name, {})
                )
            error = None
        except CodesignError as exc:
            if name not in registered:
                raise
            design, error = None, str(exc)
        run = FormulationRun(name, design, error, time.perf_counter() - t0)
        if design is not None:
            with single_threaded_blas():
                for backend in sorted(backend_names()):
                    try:
                        run.backend_margins[backend] = float(problem.cost(design.theta, backend, wrap=True)[0])
                    except CodesignError as exc:
                        run.backend_margins[backend] = float("nan")
                        run.error = f"backend {backend}: {exc}"
        runs.append(run)
    baseline = random_search_baseline(problem, baseline_layouts, seed) if baseline_layouts else None
    return Comparison(problem, runs, baseline)
