"""Candidate layouts for studies and sizing: random buildable layouts, one module added to a layout, screening.

A module's payload clearance depends on its own angle only
(:meth:`~casadi_codesign.cost.Problem.single_module_clearance`), so the angles where one
module may go are known before any layout is drawn; layouts are drawn over those angles
and kept when they are buildable (spacing and payload keep-out, checked exactly); :func:`random_buildable_layouts` (also ``casadi_codesign.random_buildable_layouts``) draws
seeded random buildable layouts by arc length along the module-centre curve.
Candidates are scored in one call, with each layout's status kept: on the code the search
runs on when its formulation declares a screen (the generated NLP's graph mapped over them),
else in one :meth:`~casadi_codesign.cost.Problem.cost_batch` call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Screening", "allowed_angles", "insertion_layouts", "random_buildable_layouts", "screen_layouts"]

#: Angle grid of the single-module keep-out map.
ANGLE_GRID = 2048


def allowed_angles(problem, samples: int = ANGLE_GRID) -> np.ndarray:
    """Angles (rad) of a ``samples``-point grid where a single module clears the payload."""
    grid = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    return grid[problem.single_module_clearance(grid)[1] >= 0.0]


def _buildable(problem, theta) -> bool:
    return problem.spacing_violation(theta) == 0.0 and bool(problem.buildable(theta))


def random_buildable_layouts(
    problem, count: int, seed: int | np.random.Generator | None = None, attempts: int = 200
) -> np.ndarray:
    """Up to ``count`` seeded random buildable layouts of ``problem``, radians, shape (k, N), k ≤ count.

    The modules are spread by arc length along the module-centre curve (a uniform
    offset plus gaps of at least the spacing clearance, the rest of the curve split
    uniformly), so crowded problems (64 modules on the platform) still get layouts;
    where that rarely clears the payload they are placed going round the curve like
    :meth:`.Problem.greedy_fit`.  Every layout returned is :meth:`.Problem.buildable`
    (checked exactly).  Fewer than ``count`` come back only when ``attempts × count``
    draws did not find them.

    Parameters
    ----------
    problem : Problem
    count : int
        Layouts wanted.
    seed : int, numpy.random.Generator or None
        As ``numpy.random.default_rng`` takes it: the same seed gives the same layouts.
    attempts : int
        Draws per layout wanted before giving up.
    """
    from ..errors import ParameterError
    from ..formulations.starts import spread_layouts

    if isinstance(count, (bool, np.bool_)) or not isinstance(count, (int, np.integer)) or count < 0:
        raise ParameterError(f"count must be a non-negative integer number of layouts, got {count!r}")
    if count == 0:
        return np.zeros((0, problem.n_modules))
    return np.asarray(spread_layouts(problem, int(count), np.random.default_rng(seed), attempts)).reshape(
        -1, problem.n_modules
    )


def insertion_layouts(problem, theta, samples: int = 720) -> np.ndarray:
    """Every buildable layout of ``problem`` (N modules) made of ``theta`` (N − 1 angles) plus one module.

    The added module goes at each allowed angle of a ``samples``-point grid; layouts
    that break spacing or keep-out are left out.  Shape ``(M, N)``, sorted angles.
    """
    from ..cost.layout_batch import check_layouts
    from ..vehicle.keepout import BUILDABLE_TOL

    theta = np.mod(np.asarray(theta, dtype=float), 2 * np.pi)
    phis = allowed_angles(problem, samples)
    layouts = np.sort(np.column_stack([np.tile(theta, (phis.size, 1)), phis]), axis=1)
    # Every candidate checked at once (cost.layout_batch); those within MARGIN of a limit again exactly,
    # one by one, so the layouts kept are those of the exact check of each.
    batch = check_layouts(problem, layouts)
    clear_in = (batch.spacing_clearance > _MARGIN) & (batch.payload_clearance > -BUILDABLE_TOL + _MARGIN)
    clear_out = (batch.spacing_clearance < -_MARGIN) | (batch.payload_clearance < -BUILDABLE_TOL - _MARGIN)
    keep = clear_in.copy()
    for k in np.flatnonzero(~clear_in & ~clear_out):
        keep[k] = _buildable(problem, layouts[k])
    return layouts[keep].reshape(-1, problem.n_modules)


#: Distance (m) from a keep-out limit within which the batch check of :func:`insertion_layouts` defers to the
#: exact one (the two agree to rounding, about 1e-15 m).
_MARGIN = 1e-9


def screen_layouts(problem, layouts, keep: int, backend: str = "python", score=None):
    """The ``keep`` best of ``layouts`` by margin, and the record of the margins (``margins``, ``statuses``).

    ``score`` (``thetas -> margins``, NaN where a layout has no value; e.g. a formulation's
    :attr:`~casadi_codesign.formulations.spec.FormulationSpec.screen`) scores them on its own
    code and the record is a :class:`Screening`; without it they are scored by
    :meth:`.Problem.cost_batch` on ``backend`` and the record is its
    :class:`~casadi_codesign.cost.batch.BatchResult`.  Layouts without a value (status
    ``error``) are never kept.
    """
    layouts = np.asarray(layouts, dtype=float)
    if layouts.shape[0] == 0:
        return layouts, None
    if score is None:
        batch = problem.cost_batch(layouts, backend=backend)
    else:
        margins = np.asarray(score(layouts), dtype=float).reshape(-1)
        statuses = ["ok" if np.isfinite(m) else "error: no margin (cannot hover or uncontrollable)" for m in margins]
        batch = Screening(margins, statuses)
    valid = np.flatnonzero(np.isfinite(batch.margins))
    order = valid[np.argsort(-batch.margins[valid])][:keep]
    return layouts[order], batch


@dataclass
class Screening:
    """Margins of screened layouts scored on a formulation's own code (:func:`screen_layouts`).

    Attributes
    ----------
    margins : numpy.ndarray, shape (M,)
        Closed-form margins (standard deviations at unit intensity; NaN: no value).
    statuses : list of str
        ``"ok"`` or ``"error: ..."`` per layout, as :class:`~casadi_codesign.cost.batch.BatchResult`'s.
    """

    margins: np.ndarray
    statuses: list
