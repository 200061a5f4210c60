"""Where the multi-start local searches start, and the smooth cells of the IPOPT searches.

:class:`Cells` are the smooth cells of the margin (each module's angle between two
breakpoints of its mount, :func:`breakpoints`); :func:`buildable_draws` carries random
draws onto buildable angles; :func:`screened_starts` picks the starts of
:class:`.ipopt_starts.MultiStartSearch`: start 0 as given, each further one the best of
``screen`` buildable candidates by margin.
"""

from __future__ import annotations

import numpy as np

from casadi_codesign.cost.problem import Problem, canonical_theta
from casadi_codesign.errors import CodesignError
from casadi_codesign.vehicle.mount import mount_breakpoints

from .starts import draw_starts, spread_layouts

__all__ = ["SCREEN", "Cells", "breakpoints", "buildable_draws", "screened_starts"]


def breakpoints(problem: Problem) -> np.ndarray:
    """Angles (rad, sorted in [0, 2π)) where a module's pose is not smooth in its angle.

    Between two consecutive breakpoints the module centre stays on one piece of its
    mount's curve, so its pose (and the whole pipeline) is smooth in that module's
    angle (:func:`casadi_codesign.vehicle.mount.mount_breakpoints`: the outline's
    vertices seen from ``O`` for the ray mount, the ends of the shifted edges for the
    normal mount).
    """
    mod = problem.module
    return mount_breakpoints(problem.payload.outline, mod.rod_length, mod.mount)


class Cells:
    """Smooth cells of the layout space: each module's angle confined between two breakpoints."""

    def __init__(self, problem: Problem):
        self.breaks = breakpoints(problem)

    def bounds(self, angle: float, side: int = 0) -> tuple[float, float]:
        """Cell ``[lo, hi]`` containing ``angle`` (same 2π branch); ``side=±1`` picks the neighbour cell."""
        b = self.breaks
        base = angle - np.mod(angle, 2 * np.pi)
        a = np.mod(angle, 2 * np.pi)
        ext = np.concatenate([b - 2 * np.pi, b, b + 2 * np.pi])
        k = int(np.searchsorted(ext, a, side="right")) + side
        return base + ext[k - 1], base + ext[k]


def buildable_draws(problem: Problem, thetas: np.ndarray, samples: int = 3600) -> np.ndarray:
    """Uniform draws (rad, K × N) carried onto sampled angles where each layout is buildable.

    Module by module, the angles of a ``samples``-point grid where that module clears
    the payload (:meth:`.Problem.single_module_clearance`: every angle on a convex outline
    with the normal mount) and whose centre is ``problem.clearance`` from the centres
    already placed are laid end to end, and the module's draw picks the one at the same
    fraction of ``2π``; so a uniform draw becomes a uniform choice over where each module
    can go, never an excluded arc.  Rows where some module has nowhere left to go are NaN.
    The draws are on the grid: layouts are checked exactly afterwards.
    """
    step = 2 * np.pi / samples
    centres, clear = problem.single_module_clearance(np.arange(samples) * step)
    clearance = problem.clearance if problem.n_modules > 1 else 0.0
    frac = np.mod(np.atleast_2d(np.asarray(thetas, dtype=float)), 2 * np.pi) / (2 * np.pi)
    k, n = frac.shape
    feasible = np.flatnonzero(clear >= 0)
    out = np.full((k, n), np.nan)
    if feasible.size == 0:
        return out
    if clearance > 0:
        c = centres[feasible]
        d2 = (c[:, None, 0] - c[None, :, 0]) ** 2 + (c[:, None, 1] - c[None, :, 1]) ** 2
        apart = d2 >= clearance**2  # which feasible samples are clearance apart
    allowed = np.ones((k, feasible.size), dtype=bool)
    for i in range(n):
        count = allowed.sum(axis=1)
        pick = np.minimum((frac[:, i] * count).astype(int), np.maximum(count - 1, 0))
        # Column of the (pick + 1)-th allowed sample of each row.
        j = np.argmax(np.cumsum(allowed, axis=1, dtype=np.int32) > pick[:, None], axis=1)
        out[:, i] = np.where(count > 0, feasible[j] * step, np.nan)
        if clearance > 0:
            allowed &= apart[j]
    return out


def _safe(score, theta) -> float:
    try:
        return float(score(theta))
    except CodesignError:
        return float("nan")


#: Candidate layouts screened per random start (:func:`screened_starts`).
SCREEN = 24


def screened_starts(
    problem: Problem,
    starts: int,
    rng: np.random.Generator,
    first: np.ndarray,
    screen: int,
    score=None,
    score_many=None,
) -> list[np.ndarray]:
    """Start 0 is ``first``; each further start is the best of ``screen`` buildable candidates.

    Candidates are the seeded
    uniform draws of :mod:`formulations.starts` carried onto buildable angles
    (:func:`buildable_draws`: uniform over the angles where a module clears the payload);
    those whose modules are spaced apart are scored by the margin (``score_many(thetas)``
    when given, else ``score(theta)``, default the closed-form margin on the scipy path)
    and the best buildable ones not
    already taken (up to permutation) become the starts.  Without enough buildable
    candidates, layouts spread by arc length along the module-centre curve
    (:func:`.starts.spread_layouts`; buildable by construction) are screened the same way,
    and only then do plain draws fill up.
    """
    draws = draw_starts(problem.n_modules, starts, rng, first)
    out = [draws[0]]
    if starts == 1:
        return out
    # Candidates need not be apart (taken starts are kept apart below): plain seeded draws.
    candidates = rng.uniform(0.0, 2 * np.pi, ((starts - 1) * screen, problem.n_modules))
    if score is None:

        def score(th):
            return problem.cost(th)[0]

    placed = buildable_draws(problem, candidates)
    placed = np.array([canonical_theta(th) for th in placed if np.all(np.isfinite(th))]).reshape(-1, problem.n_modules)
    scored = []
    if len(placed):
        if score_many is not None:
            margins = np.asarray(score_many(placed), dtype=float)
        else:
            margins = np.full(len(placed), np.nan)
            for c, th in enumerate(placed):
                try:
                    margins[c] = float(score(th))
                except CodesignError:
                    continue
        scored = [(m, th) for m, th in zip(margins, placed) if np.isfinite(m)]
    scored.sort(key=lambda c: -c[0])

    def take(scored):
        for _, th in scored:
            if len(out) == starts:
                break
            if all(np.max(np.abs(np.angle(np.exp(1j * (th - o))))) > 1e-2 for o in out) and problem.buildable(th):
                out.append(th)

    take(scored)
    if len(out) < starts:
        # Too few buildable candidates (modules nearly filling the module-centre curve, where
        # module-by-module draws run out of room): layouts spread by arc length along the curve,
        # buildable by construction, screened the same way; from a child generator, so the
        # draws above are those of every other problem.
        spread = spread_layouts(problem, screen * (starts - len(out)), rng.spawn(1)[0])
        spread = np.array([canonical_theta(th) for th in spread]).reshape(-1, problem.n_modules)
        if len(spread):
            margins = np.asarray(score_many(spread) if score_many is not None else [_safe(score, th) for th in spread])
            take(sorted(((m, th) for m, th in zip(margins, spread) if np.isfinite(m)), key=lambda c: -c[0]))
    for cand in draws[1:]:  # still too few buildable candidates: fill with plain draws
        if len(out) == starts:
            break
        out.append(cand)
    return out
