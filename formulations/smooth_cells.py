"""The smooth cells of the IPOPT searches, and random draws carried onto the angles a module can take.

:class:`Cells` are the smooth cells of the margin (each module's angle between two
breakpoints of its mount, :func:`breakpoints`); :func:`buildable_draws` carries random
draws onto buildable angles (the candidates of :func:`.starts.buildable_candidates`,
screened by :func:`.starts.screened_starts`).
"""

from __future__ import annotations

import numpy as np

from casadi_codesign.cost.problem import Problem
from casadi_codesign.vehicle.mount import mount_breakpoints

__all__ = ["Cells", "breakpoints", "buildable_draws"]


def breakpoints(problem: Problem) -> np.ndarray:
    """Angles (rad, sorted in [0, 2π)) where a module's pose is not smooth in its angle.

    Between two consecutive breakpoints the module centre stays on one piece of its
    mount's curve, so its pose (and the whole pipeline) is smooth in that module's
    angle (:func:`casadi_codesign.vehicle.mount.mount_breakpoints`: the outline's
    vertices seen from ``O`` for the ray mount, the ends of the shifted edges for the
    normal mount).
    """
    mod = problem.module
    outline = np.ascontiguousarray(problem.payload.outline, dtype=float)
    key = (outline.tobytes(), outline.shape, float(mod.rod_length), mod.mount)
    cached = _BREAKPOINTS.get(key)
    if cached is None:
        # They depend on the shape only (outline, rod, mount): computed once per shape, as the NLP is
        # compiled once (a sizing bisection or a mass sweep solves one shape many times).
        if len(_BREAKPOINTS) >= 64:
            _BREAKPOINTS.clear()
        cached = _BREAKPOINTS[key] = mount_breakpoints(outline, mod.rod_length, mod.mount)
    return cached.copy()


#: Breakpoints by shape (outline bytes and shape, rod length, mount).
_BREAKPOINTS: dict = {}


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
    cx, cy = centres[feasible, 0], centres[feasible, 1]
    allowed = np.ones((k, feasible.size), dtype=bool)
    for i in range(n):
        count = allowed.sum(axis=1)
        pick = np.minimum((frac[:, i] * count).astype(int), np.maximum(count - 1, 0))
        # Column of the (pick + 1)-th allowed sample of each row.
        j = np.argmax(np.cumsum(allowed, axis=1, dtype=np.int32) > pick[:, None], axis=1)
        out[:, i] = np.where(count > 0, feasible[j] * step, np.nan)
        if clearance > 0 and i + 1 < n:
            # The samples clearance apart from each row's pick: K × F distances, not all F² pairs.
            allowed &= (cx[j, None] - cx[None, :]) ** 2 + (cy[j, None] - cy[None, :]) ** 2 >= clearance**2
    return out
