r"""Sizing: how many modules a payload needs, and how heavy a payload N modules can carry.

For every module count ``N`` (skipping counts that do not fit around the payload):

* ``margin``: the best layout's saturation margin at noise intensity ``W``, in standard
  deviations.  The margin scales as :math:`1/\sqrt{W}` (the input covariance is
  linear in ``W``), so it is the unit-intensity margin divided by :math:`\sqrt W`;
* ``max_mass``: the largest payload mass whose best layout still meets the target
  margin, by bisection on the mass with the layout re-optimised at every mass;
* ``hover_limit_mass``: the largest mass whose best layout can hover at all (margin 0:
  the hover thrust reaches a rotor limit), by the same bisection.

With an :class:`~casadi_codesign.payload.uncertainty.Uncertainty` the margin is the worst case over the region
(:mod:`formulations.robust`); while the mass is bisected the mass range scales with the
mass (the relative uncertainty is kept), the centre-of-mass region stays in metres.

The bisection assumes the best margin decreases with the mass (heavier payload, less
thrust headroom), and reports the bracket it ended with.

Search of each row (nominal sizing, :mod:`.sizing_search`).  With the ray mount a module may sit only in
windows of the outline, and one multi-start search often ended in a poor arrangement
of the windows (the pallet's 5-module row once came out at a fifth of its best margin);
with many modules the spacing alone splits the layouts the same way.
Every row therefore keeps the best buildable layout of three searches:

* ``formulation`` with ``starts`` starts (as ``optimize`` would run it; default ``ipopt-closed-form``,
  whose generated NLP is compiled once per module count and called with each mass's numbers);
* local searches from the best :data:`.sizing_search.SEEDS` layouts of the previous row with one module
  added at every allowed angle (:func:`.layouts.insertion_layouts`);
* local searches from the best :data:`.sizing_search.SEEDS` of :data:`.sizing_search.SCREENED` random buildable
  layouts (:func:`casadi_codesign.random_buildable_layouts`; with fewer than ``seeds`` of them, as at
  many modules, the greedy placement along the outline joins them).

Both candidate sets are scored in one call each: on the formulation's own NLP graph when its
record declares a ``screen`` (the default's), else by :meth:`~casadi_codesign.cost.Problem.cost_batch`
on the scipy path.  When the formulation's code is compiled once per shape and its record declares
``build_ahead``, the libraries of the later module counts are built in background processes
while the first count is searched (:func:`_build_ahead`), and each row waits for its own build.

A search whose layout is not buildable (keep-out or spacing broken) counts as no layout,
in the rows and in every bisection step.

``SizingRow.search`` says what each gave.  A row whose margin is still below the
previous row's is marked in its ``note`` with the best margin of the previous layout
plus one module: when even that is lower, no allowed place for the added module keeps
the previous margin (keep-out near a notch, spacing, the added module's weight off the centre of
mass); a searched layout below it would be a search failure, which the insertion
seeds rule out.  The local searches (from the seeds and in the bisection) are one-start runs of
``formulation`` when its record says it is compiled once per shape
(:func:`.sizing_search.local_formulation`), else Nelder–Mead.  Each bisection step searches from the last layout found and, when that
misses the level, from the previous row's layout at the same mass with one module added.
Every search's layout is re-evaluated on the scipy path (:data:`.sizing_search.CHECK_BACKEND`):
the table holds closed-form margins, and the QP check of ``optimize`` would add 8N QPs per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..cost.problem import Problem
from ..errors import InfeasibleHover, ParameterError, RiccatiError
from ..payload.geometry import PAYLOAD_MASS_RANGE, Payload
from ..payload.uncertainty import Uncertainty
from ..vehicle.thrust_module import GRAVITY, ThrustModule
from .sizing_search import (
    LOCAL_DEFAULT,
    SCREENED,
    SEEDS,
    best_margin,
    is_kept,
    local_formulation,
    local_search,
    quiet,
    screen_score,
    seeded_search,
)

__all__ = ["SizingRow", "SizingResult", "size", "best_margin"]

#: Default relative bracket width at which a mass bisection stops.
MASS_TOLERANCE = 0.01
#: Nelder-Mead evaluations per module of each bisection step (one start, from the last layout).
BISECTION_EVALUATIONS = 100


@dataclass
class SizingRow:
    """One module count of a sizing table (SI units, margins at intensity ``W``)."""

    modules: int
    theta: list | None
    margin: float | None
    max_mass: float | None
    hover_limit_mass: float | None
    status: str = "ok"
    max_mass_bracket: list | None = None
    hover_limit_bracket: list | None = None
    evaluations: int = 0
    #: Margin (at W) each search of the row reached, and which one the row keeps.
    search: dict = field(default_factory=dict)
    #: Why the row is below the previous one, when it is.
    note: str = ""
    #: Layouts at the end of each bisection (seeds of the next row's bisections).
    bases: dict = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict:
        return {
            k: getattr(self, k)
            for k in (
                "modules",
                "theta",
                "margin",
                "max_mass",
                "hover_limit_mass",
                "status",
                "max_mass_bracket",
                "hover_limit_bracket",
                "evaluations",
                "search",
                "note",
            )
        }


@dataclass
class SizingResult:
    payload: str
    payload_mass: float
    target_margin: float
    noise_intensity: float
    rows: list[SizingRow] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    uncertainty: Uncertainty | None = None
    gain: str | None = None
    formulation: str = ""
    wall_time: float = 0.0

    @property
    def smallest_modules(self) -> int | None:
        """Smallest module count whose margin meets the target (``None``: none of those tried)."""
        ok = [r.modules for r in self.rows if r.margin is not None and r.margin >= self.target_margin]
        return min(ok) if ok else None

    def to_dict(self) -> dict:
        return {
            "payload": self.payload,
            "payload_mass": self.payload_mass,
            "target_margin": self.target_margin,
            "noise_intensity": self.noise_intensity,
            "formulation": self.formulation,
            "robust": None if self.uncertainty is None else {"gain": self.gain, **self.uncertainty.to_dict()},
            "rows": [r.to_dict() for r in self.rows],
            "skipped": self.skipped,
            "smallest_modules": self.smallest_modules,
            "wall_time": self.wall_time,
            "note": "margins in standard deviations at noise intensity W (unit-intensity margin / sqrt(W)); "
            "null: no layout can hover",
        }


def _problem(payload: Payload, n: int, base: dict) -> Problem:
    return Problem(payload, n, **base)


def _build_ahead(payload: Payload, counts, base: dict, formulation: str) -> list[int]:
    """Start the detached builds of ``formulation``'s generated code for the module counts ``counts``.

    Only for a formulation whose record declares ``build_ahead`` (code compiled once per shape):
    while the first count is searched (its build in the foreground), the later counts' libraries
    build in background processes (:mod:`casadi_codesign.cost.codegen.background`), and each
    row's search waits for its own build instead of compiling it again.  Counts whose problem
    cannot be built, or that cannot be compiled here, are left to the row.  Returns the counts
    whose build was started.
    """
    from .. import formulations
    from ..errors import CodesignError

    ahead = formulations.get(formulation).build_ahead
    started = []
    if ahead is None:
        return started
    for n in counts:
        try:
            info = ahead(_problem(payload, n, base))
        except CodesignError:  # cannot hover, does not fit, no compiler: the row says so itself
            continue
        if (info.get("background") or {}).get("started"):
            started.append(n)
    return started


def size(
    payload: Payload,
    target_margin: float,
    noise_intensity: float = 1.0,
    max_modules: int = 8,
    min_modules: int = 2,
    problem_options: dict | None = None,
    formulation: str = "ipopt-closed-form",
    starts: int = 4,
    seed: int = 0,
    uncertainty: Uncertainty | None = None,
    gain: str = "fixed",
    mass_tolerance: float = MASS_TOLERANCE,
    bisection_starts: int = 1,
    robust_options: dict | None = None,
    progress: bool = False,
    screened: int = SCREENED,
    seeds: int = SEEDS,
) -> SizingResult:
    """Sizing table for ``payload`` (module docstring).

    Parameters
    ----------
    payload : Payload
        Nominal payload (its mass is the one the ``margin`` column refers to).
    target_margin : float
        Required margin, standard deviations at intensity ``noise_intensity``.
    noise_intensity : float
        ``W`` (``W = w I``), in the problem's disturbance units squared times seconds.
    max_modules, min_modules : int
        Module counts tried: ``min_modules … max_modules``.
    problem_options : dict
        Keyword arguments of :class:`Problem` (module, weights, disturbance, clearance).
    formulation, starts, seed :
        Optimiser of the best layout at the nominal mass; each bisection step re-optimises
        by Nelder–Mead with ``bisection_starts`` starts, the first at the last layout found
        (``BISECTION_EVALUATIONS`` per module, one restart).
    uncertainty, gain :
        Robust sizing (worst-case margins); ``formulation`` is then Nelder–Mead.
    mass_tolerance : float
        Relative bracket width at which the mass bisections stop.
    screened, seeds : int
        Random buildable layouts screened per module count, and the searches started from
        the best of them and from the best insertions into the previous row's layout
        (module docstring; nominal sizing only).
    """
    import time

    t0 = time.perf_counter()
    for name, value, lo in (
        ("target margin", target_margin, None),
        ("noise intensity", noise_intensity, 0.0),
        ("mass tolerance", mass_tolerance, 0.0),
    ):
        if not (isinstance(value, (int, float)) and math.isfinite(value)) or (lo is not None and value <= lo):
            raise ParameterError(f"{name} must be a finite number{'' if lo is None else ' > 0'}, got {value!r}")
    from ..checks import check_count

    screened, seeds = check_count(screened, "screened", 0), check_count(seeds, "seeds", 1)
    for name, value in (("max_modules", max_modules), ("min_modules", min_modules)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ParameterError(f"{name} must be a positive integer, got {value!r}")
    if max_modules < min_modules:
        raise ParameterError(f"max_modules {max_modules} is below min_modules {min_modules}; raise --max-modules")
    base = dict(problem_options or {})
    scale = 1.0 / math.sqrt(noise_intensity)
    if uncertainty is not None:
        from ..formulations.robust import ROBUST_DEFAULT

        uncertainty.check_nominal(payload)
        formulation = ROBUST_DEFAULT
    result = SizingResult(
        payload.name,
        payload.mass,
        float(target_margin),
        float(noise_intensity),
        uncertainty=uncertainty,
        gain=gain if uncertainty is not None else None,
        formulation=formulation,
    )
    modules = range(min_modules, max_modules + 1)
    if uncertainty is None:
        _build_ahead(payload, modules[1:], base, formulation)
    if progress:
        from ..progress import progress as staged

        # A bar on a terminal; in a log, a start line and a line when the sizing loop ends.
        modules = staged(modules, desc="size", unit="module count")
    for n in modules:
        try:
            problem = _problem(payload, n, base)
        except InfeasibleHover as exc:
            problem, hover_error = None, str(exc)
        except ParameterError as exc:
            result.skipped.append({"modules": n, "reason": str(exc)})
            continue
        else:
            hover_error = None
        evaluations = 0
        search: dict = {}
        previous = result.rows[-1] if result.rows and result.rows[-1].modules == n - 1 else None
        if problem is not None and uncertainty is None:
            m, theta, ev, search = seeded_search(
                problem, formulation, starts, seed, None if previous is None else previous.theta, screened, seeds
            )
            evaluations += ev
        elif problem is not None:
            m, theta, ev = best_margin(
                problem, formulation, starts, seed, uncertainty, gain, robust_options=robust_options
            )
            evaluations += ev
        else:
            m, theta = -math.inf, None
        margin_keys = (
            "formulation",
            "insertion",
            "screened",
            "insertion_best_layout_margin",
            "screened_best_layout_margin",
        )
        search = {k: v * scale if k in margin_keys and v is not None else v for k, v in search.items()}
        module = base.get("module") or ThrustModule()
        # Payload mass at which the weight equals the thrust of 4N rotors at u_h.
        capacity = 4 * n * module.thrust_max / GRAVITY - n * module.mass

        def margin_at(mass, theta_start, level, label, n=n, previous=previous):
            pay = payload.with_mass(mass)
            unc = None if uncertainty is None else uncertainty.scaled(mass / payload.mass)
            try:
                prob = _problem(pay, n, base)
            except InfeasibleHover:
                return -math.inf, None, 0
            # A local search from the last layout found: the best layout moves little with the mass.
            nm = {"max_evaluations": BISECTION_EVALUATIONS * n, "restarts": 1}
            robust = {**(robust_options or {}), "max_evaluations": BISECTION_EVALUATIONS * n}
            local, local_options = local_formulation(formulation, nm) if uncertainty is None else (LOCAL_DEFAULT, nm)
            out = best_margin(
                prob,
                local,
                bisection_starts,
                seed,
                unc,
                gain,
                theta0=theta_start,
                robust_options=robust,
                options=local_options,
            )
            if out[0] * scale >= level or uncertainty is not None or previous is None:
                return out
            # Missed: also from the previous row's layouts (nominal and at its bracket) with one module added.
            from .layouts import insertion_layouts, screen_layouts

            evaluations = out[2]
            best = out
            score = screen_score(prob, formulation)
            for base_theta in {tuple(t) for t in (previous.theta, previous.bases.get(label)) if t is not None}:
                seeds_, _ = screen_layouts(prob, insertion_layouts(prob, base_theta), seeds, score=score)
                for th in seeds_:
                    with quiet():
                        d = local_search(prob, th, seed, nm, formulation if uncertainty is None else LOCAL_DEFAULT)
                    if d is None:
                        continue
                    evaluations += d.evaluations
                    if is_kept(d) and d.margin > best[0]:
                        best = (float(d.margin), np.asarray(d.theta), 0)
            return best[0], best[1], evaluations

        brackets, bases = {}, {}
        for label, level in (("max_mass", target_margin), ("hover_limit_mass", 0.0)):
            lo, hi = max(PAYLOAD_MASS_RANGE[0], mass_tolerance * payload.mass), capacity
            theta_lo = theta
            if hi <= lo:
                brackets[label] = (None, None)
                continue
            if m * scale >= level and payload.mass < hi:
                lo = payload.mass  # the nominal mass meets the level: bracket [nominal, capacity]
            else:
                hi = min(hi, payload.mass)
                m_lo, th, ev = margin_at(lo, theta_lo, level, label)
                evaluations += ev
                if not m_lo * scale >= level:
                    brackets[label] = (None, [0.0, lo])
                    continue
                theta_lo = th
            while hi - lo > mass_tolerance * hi:
                mid = 0.5 * (lo + hi)
                m_mid, th, ev = margin_at(mid, theta_lo, level, label)
                evaluations += ev
                if m_mid * scale >= level:
                    lo, theta_lo = mid, th
                else:
                    hi = mid
            brackets[label] = (lo, [lo, hi])
            bases[label] = None if theta_lo is None else np.asarray(theta_lo).tolist()
        status = "ok" if hover_error is None else f"cannot hover the nominal mass: {hover_error}"
        row = SizingRow(
            modules=n,
            theta=None if theta is None else np.asarray(theta).tolist(),
            margin=m * scale if math.isfinite(m) else None,
            max_mass=brackets["max_mass"][0],
            hover_limit_mass=brackets["hover_limit_mass"][0],
            status=status,
            max_mass_bracket=brackets["max_mass"][1],
            hover_limit_bracket=brackets["hover_limit_mass"][1],
            evaluations=evaluations,
            search=search,
            bases=bases,
        )
        row.note = _monotonicity_note(row, previous, mass_tolerance)
        result.rows.append(row)
    result.wall_time = time.perf_counter() - t0
    return result


def _monotonicity_note(row: SizingRow, previous: SizingRow | None, mass_tolerance: float) -> str:
    """Why ``row`` is below the row with one module fewer (empty when it is not)."""
    if previous is None:
        return ""
    notes = []
    if not row.search:  # robust sizing: one robust search per row, no insertion seeds
        below = row.margin is not None and previous.margin is not None and row.margin < previous.margin * (1 - 1e-6)
        if below:
            notes.append(
                f"worst-case margin below {previous.modules} modules' {previous.margin:.4g}: robust sizing "
                "searches each count once (no seeds from the previous count), so this may be the search"
            )
        return "; ".join(notes)
    if row.margin is not None and previous.margin is not None and row.margin < previous.margin * (1 - 1e-6):
        ins = row.search.get("insertion_best_layout_margin")
        if ins is None:
            notes.append(
                f"margin below {previous.modules} modules' {previous.margin:.4g}: the previous layout leaves "
                "no allowed place for one more module (keep-out windows, spacing)"
            )
        else:
            notes.append(
                f"margin below {previous.modules} modules' {previous.margin:.4g}: the previous layout with "
                f"one module added at its best allowed place gives {ins:.4g} (every allowed angle scored), "
                "so the added module cannot be placed without lowering the margin there; searched from "
                "those seeds and from random layouts too"
            )
    for label in ("max_mass", "hover_limit_mass"):
        a, b = getattr(row, label), getattr(previous, label)
        if a is not None and b is not None and a < b * (1 - 2 * mass_tolerance):
            notes.append(
                f"{label} below {previous.modules} modules' {b:.4g} kg although every bisection step "
                "that missed was also searched from that row's layout with one module added"
            )
    return "; ".join(notes)


def sizing_lines(result: SizingResult) -> list[str]:
    """The sizing table as text."""
    robust = "" if result.uncertainty is None else f", worst case ({result.gain} gain)"
    lines = [
        f"sizing {result.payload} ({result.payload_mass:.3f} kg): target margin {result.target_margin:g} σ "
        f"(std devs) at noise intensity W = {result.noise_intensity:g} I{robust}, {result.formulation}"
    ]
    lines.append("  modules  margin [σ]  max_mass [kg]  hover_limit [kg]  angles [deg]")
    for r in result.rows:
        mg = f"{r.margin:9.4f}" if r.margin is not None else "     none"
        mm = f"{r.max_mass:13.3f}" if r.max_mass is not None else "         none"
        hl = f"{r.hover_limit_mass:16.3f}" if r.hover_limit_mass is not None else "            none"
        ang = ", ".join(f"{a:.1f}" for a in np.degrees(r.theta)) if r.theta is not None else "-"
        flag = "" if r.margin is None or r.margin < result.target_margin else "  meets target"
        lines.append(f"  {r.modules:7d}  {mg}  {mm}  {hl}  {ang}{flag}")
    for r in result.rows:
        if r.note:
            lines.append(f"  note N={r.modules}: {r.note}")
    for s in result.skipped:
        lines.append(f"  {s['modules']:7d}  skipped: {s['reason'][:110]}")
    sm = result.smallest_modules
    lines.append(f"  smallest module count meeting the target: {sm if sm is not None else 'none in this range'}")
    return lines


__all__ += ["sizing_lines"]


def layout_capacity(
    problem: Problem,
    theta,
    target_margin: float = 0.0,
    noise_intensity: float = 1.0,
    mass_tolerance: float = 1e-4,
) -> dict:
    """Largest payload mass one fixed layout ``theta`` carries at ``target_margin`` (and at margin 0).

    The layout is not re-optimised (e.g. the paper's modules at panel A's corners); the gain
    and hover thrust are those of each mass.  Bisection on the mass between 0 and the mass
    whose weight equals the thrust of every rotor at ``u_h``.

    Returns
    -------
    dict
        ``max_mass`` (kg, margin >= target at intensity ``W``), ``hover_limit_mass`` (kg,
        margin >= 0), ``capacity_mass`` (kg, weight = 4N u_h), and the margin of the
        nominal payload at ``W``.
    """
    theta = problem.model.check_theta(theta)
    scale = 1.0 / math.sqrt(noise_intensity)
    n, module = problem.n_modules, problem.module
    capacity = 4 * n * module.thrust_max / problem.model.gravity - n * module.mass

    def margin(mass):
        try:
            prob = replace(problem, payload=problem.payload.with_mass(mass))
            return prob.evaluate(theta).margin_closed_form * scale
        except (InfeasibleHover, RiccatiError):
            return -math.inf

    out = {"capacity_mass": capacity, "nominal_margin": problem.evaluate(theta).margin_closed_form * scale}
    for label, level in (("max_mass", target_margin), ("hover_limit_mass", 0.0)):
        lo, hi = max(PAYLOAD_MASS_RANGE[0], mass_tolerance * problem.payload.mass), capacity
        if not margin(lo) >= level:
            out[label] = None
            continue
        while hi - lo > mass_tolerance * hi:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if margin(mid) >= level else (lo, mid)
        out[label] = lo
    return out


__all__ += ["layout_capacity"]
