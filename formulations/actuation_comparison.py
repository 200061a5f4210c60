"""One problem under several actuation modes: the optimum of each, and the reference optimum flown in each.

For each actuation (:mod:`casadi_codesign.vehicle.actuation`) the same formulation, starts
and seed search the layout; then the first actuation's optimum (by default ``"rotors"``,
the paper's controller) is evaluated under every other mode.  Per mode the comparison
reports the optimal margin and J*, how far the optimal layout is from the reference one
(degrees, after sorting the angles), the margin of the reference layout under the mode
(what flying the ``rotors``-optimal layout with that actuation gives) and what re-optimising
for the mode gains over it: the layout *moves* when that gain exceeds
:data:`MOVE_RTOL` of the margin (an angular distance alone would call a mirror image of a
symmetric payload's optimum a move).

Checks that can fail: at each optimum the scipy pipeline (the Riccati equation in the
commands ``v``) and the generated code (the projector form ``B P``) must agree
(:meth:`.Evaluation.disagreements`), and ``"module-wrench"`` (an invertible mixer per
module) must equal ``"rotors"`` within :data:`WRENCH_RTOL` at the reference layout.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from casadi_codesign.cost.design import Design
from casadi_codesign.cost.problem import Problem, canonical_theta
from casadi_codesign.errors import CodesignError, ParameterError
from casadi_codesign.vehicle.actuation import ACTUATIONS, DEFAULT_ACTUATION

from . import DEFAULT, solve

__all__ = ["MOVE_RTOL", "WRENCH_RTOL", "ActuationRun", "ActuationComparison", "compare_actuations"]

#: Relative margin gain beyond which re-optimising for a mode counts as the layout moving.
MOVE_RTOL = 1e-6
#: ``module-wrench`` against ``rotors`` at the same layout (margin and J*, relative).
WRENCH_RTOL = 1e-10


def _angular_distance_deg(a, b) -> float:
    d = np.angle(np.exp(1j * (canonical_theta(a) - canonical_theta(b))))
    return float(np.degrees(np.max(np.abs(d))))


@dataclass
class ActuationRun:
    """One actuation's search and the reference layout evaluated under it (SI; margins in std devs)."""

    actuation: str
    design: Design | None
    error: str | None
    wall_time: float
    reference_margin: float = float("nan")
    reference_h2_cost: float = float("nan")
    distance_deg: float = float("nan")
    disagreements: list = field(default_factory=list)

    @property
    def margin(self) -> float:
        return self.design.margin if self.design is not None else float("nan")

    @property
    def h2_cost(self) -> float:
        return self.design.evaluation.h2_cost if self.design is not None else float("nan")

    @property
    def gain(self) -> float:
        """Margin of this mode's optimum less the reference layout's under this mode."""
        return self.margin - self.reference_margin

    @property
    def moved(self) -> bool:
        return bool(self.gain > MOVE_RTOL * max(abs(self.margin), 1e-12))

    def to_dict(self) -> dict:
        d = self.design
        return {
            "actuation": self.actuation,
            "margin": self.margin,
            "h2_cost": self.h2_cost,
            "theta": None if d is None else d.theta.tolist(),
            "theta_deg": None if d is None else np.degrees(d.theta).tolist(),
            "status": None if d is None else str(d.status),
            "buildable": None if d is None else bool(d.evaluation.buildable),
            "error": self.error,
            "wall_time": self.wall_time,
            "reference_layout_margin": self.reference_margin,
            "reference_layout_h2_cost": self.reference_h2_cost,
            "distance_from_reference_deg": self.distance_deg,
            "gain_over_reference_layout": self.gain,
            "moved": self.moved,
            "disagreements": list(self.disagreements),
        }


@dataclass
class ActuationComparison:
    """:func:`compare_actuations`: one :class:`ActuationRun` per mode, the first the reference."""

    payload: str
    n_modules: int
    formulation: str
    starts: int
    seed: int
    runs: list[ActuationRun]
    problems: list[str] = field(default_factory=list)

    @property
    def reference(self) -> ActuationRun:
        return self.runs[0]

    def check(self) -> list[str]:
        """Every problem found: failed searches, disagreeing paths, module-wrench not equal to rotors."""
        out = list(self.problems)
        for r in self.runs:
            if r.error is not None:
                out.append(f"{r.actuation}: {r.error}")
            out.extend(f"{r.actuation}: {t}" for t in r.disagreements)
        return out

    @property
    def ok(self) -> bool:
        return not self.check()

    def table(self) -> str:
        ref = self.reference
        head = (
            f"{'actuation':<18}{'margin [σ]':>12}{'J*':>12}{'moved':>7}{'Δθ [deg]':>10}"
            f"{f'{ref.actuation} layout [σ]':>22}{'lost [σ]':>11}{'wall [s]':>10}"
        )
        lines = [head]
        for r in self.runs:
            lost = ref.margin - r.reference_margin
            lines.append(
                f"{r.actuation:<18}{r.margin:>12.6f}{r.h2_cost:>12.6g}{'yes' if r.moved else 'no':>7}"
                f"{r.distance_deg:>10.3f}{r.reference_margin:>22.6f}{lost:>11.2e}{r.wall_time:>10.1f}"
            )
        lines.append(
            f"(margins at unit intensity; '{ref.actuation} layout' = the {ref.actuation} optimum flown with each "
            f"actuation, 'lost' = {ref.actuation} optimum's margin less that; moved = re-optimising gains more than "
            f"{MOVE_RTOL:g} relative)"
        )
        for text in self.check():
            lines.append(f"DISAGREE: {text}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "payload": self.payload,
            "modules": self.n_modules,
            "formulation": self.formulation,
            "starts": self.starts,
            "seed": self.seed,
            "reference": self.reference.actuation,
            "runs": [r.to_dict() for r in self.runs],
            "ok": self.ok,
            "problems": self.check(),
            "note": "margins in standard deviations at unit intensity; h2_cost per unit intensity",
        }


def compare_actuations(
    problem: Problem,
    actuations=("rotors", "module-thrust", "module-collective"),
    formulation: str = DEFAULT,
    starts: int = 8,
    seed: int = 0,
    check_backend: str = "casadi",
    progress: bool = False,
) -> ActuationComparison:
    """Optimise ``problem`` under each of ``actuations`` (the first is the reference; module docstring).

    ``check_backend``: the generated cost backend compared with the scipy pipeline at each
    optimum (``None``: no comparison).
    """
    actuations = list(actuations)
    bad = [a for a in actuations if a not in ACTUATIONS]
    if bad or not actuations or len(set(actuations)) != len(actuations):
        raise ParameterError(f"actuations must be distinct names among {', '.join(ACTUATIONS)}, got {actuations!r}")
    runs, problems = [], []
    for a in actuations:
        prob = replace(problem, actuation=a)
        t0 = time.perf_counter()
        try:
            design, error = solve(prob, formulation, starts=starts, seed=seed, progress=progress), None
        except CodesignError as exc:
            design, error = None, f"{type(exc).__name__}: {exc}"
        run = ActuationRun(a, design, error, time.perf_counter() - t0)
        if design is not None and check_backend is not None:
            run.disagreements = prob.evaluate(design.theta, backend=check_backend, wrap=True).disagreements()
        runs.append(run)
    ref = runs[0]
    for run in runs:
        if ref.design is None:
            break
        prob = replace(problem, actuation=run.actuation)
        try:
            ev = prob.evaluate(ref.design.theta, wrap=True)
            run.reference_margin, run.reference_h2_cost = ev.margin_closed_form, ev.h2_cost
        except CodesignError as exc:
            problems.append(f"{run.actuation}: the {ref.actuation} optimum cannot be flown: {exc}")
            run.reference_margin = run.reference_h2_cost = -math.inf
        if run.design is not None:
            run.distance_deg = _angular_distance_deg(run.design.theta, ref.design.theta)
    if ref.actuation == DEFAULT_ACTUATION and ref.design is not None:
        for run in runs:
            if run.actuation == "module-wrench" and math.isfinite(run.reference_margin):
                ref_ev = ref.design.evaluation
                for what, a, b in (
                    ("margin", run.reference_margin, ref_ev.margin_closed_form),
                    ("J*", run.reference_h2_cost, ref_ev.h2_cost),
                ):
                    if abs(a - b) > WRENCH_RTOL * max(abs(a), abs(b)):
                        problems.append(
                            f"module-wrench {what} {a:.12g} differs from rotors {b:.12g} at the same layout by more "
                            f"than {WRENCH_RTOL:g} relative (an invertible mixer per module must change nothing)"
                        )
    return ActuationComparison(problem.payload.name, problem.n_modules, formulation, starts, seed, runs, problems)
