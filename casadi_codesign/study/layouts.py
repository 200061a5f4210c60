"""Candidate layouts for studies and sizing: random buildable layouts, one module added to a layout, screening.

A module's payload clearance depends on its own angle only
(:meth:`~casadi_codesign.cost.Problem.single_module_clearance`), so the angles where one
module may go are known before any layout is drawn; layouts are drawn over those angles
and kept when they are buildable (spacing and payload keep-out, checked exactly); random buildable layouts are those of
:func:`casadi_codesign.random_buildable_layouts` (:mod:`casadi_codesign.cost.layout_batch`).
Candidates are scored in one :meth:`~casadi_codesign.cost.Problem.cost_batch` call, with
each layout's status kept.
"""

from __future__ import annotations

import numpy as np

from ..cost.layout_batch import random_buildable_layouts

__all__ = ["allowed_angles", "insertion_layouts", "random_buildable_layouts", "screen_layouts"]

#: Angle grid of the single-module keep-out map.
ANGLE_GRID = 2048


def allowed_angles(problem, samples: int = ANGLE_GRID) -> np.ndarray:
    """Angles (rad) of a ``samples``-point grid where a single module clears the payload."""
    grid = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    return grid[problem.single_module_clearance(grid)[1] >= 0.0]


def _buildable(problem, theta) -> bool:
    return problem.spacing_violation(theta) == 0.0 and bool(problem.buildable(theta))


def insertion_layouts(problem, theta, samples: int = 720) -> np.ndarray:
    """Every buildable layout of ``problem`` (N modules) made of ``theta`` (N − 1 angles) plus one module.

    The added module goes at each allowed angle of a ``samples``-point grid; layouts
    that break spacing or keep-out are left out.  Shape ``(M, N)``, sorted angles.
    """
    theta = np.mod(np.asarray(theta, dtype=float), 2 * np.pi)
    out = []
    for phi in allowed_angles(problem, samples):
        lay = np.sort(np.append(theta, phi))
        if _buildable(problem, lay):
            out.append(lay)
    return np.array(out).reshape(-1, problem.n_modules)


def screen_layouts(problem, layouts, keep: int, backend: str = "python"):
    """The ``keep`` best of ``layouts`` by margin, and the :class:`~casadi_codesign.cost.batch.BatchResult`.

    Layouts without a value (status ``error``) are never kept.
    """
    layouts = np.asarray(layouts, dtype=float)
    if layouts.shape[0] == 0:
        return layouts, None
    batch = problem.cost_batch(layouts, backend=backend)
    valid = np.flatnonzero(np.isfinite(batch.margins))
    order = valid[np.argsort(-batch.margins[valid])][:keep]
    return layouts[order], batch
