"""Buildability of many layouts at once.

:func:`check_layouts` is the vectorised counterpart of :meth:`.Problem.clearance_report`
for an (M, N) array of layouts: a module's payload clearance depends on its own angle
only (:meth:`.Problem.single_module_clearance`), so all M·N modules are checked in one
call, and the spacing of every pair of modules of every layout in one numpy expression.
:meth:`.Problem.cost_batch` returns these arrays with the margins
(:class:`~casadi_codesign.cost.batch.BatchResult`).

:func:`casadi_codesign.random_buildable_layouts` (:mod:`casadi_codesign.study.layouts`)
draws seeded random layouts that are buildable.

Quick use::

    from casadi_codesign import Problem, load_payload, random_buildable_layouts

    problem = Problem(*load_payload("panel-a"))
    layouts = random_buildable_layouts(problem, 100, seed=0)   # (100, 4) radians
    batch = problem.cost_batch(layouts)
    batch.buildable.all(), batch.payload_clearance.min()      # True, metres
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..vehicle.keepout import BUILDABLE_TOL

__all__ = ["LayoutBatchChecks", "check_layouts"]


@dataclass(frozen=True)
class LayoutBatchChecks:
    """Keep-out checks of M layouts (metres; see :mod:`casadi_codesign.vehicle.keepout`).

    Attributes
    ----------
    payload_clearance : numpy.ndarray, shape (M,)
        Least module-disk-to-outline distance minus the rotor gap per layout (negative: overlap).
    spacing_clearance : numpy.ndarray, shape (M,)
        Least module-centre distance minus ``Problem.clearance`` per layout (``inf`` for one module).
    buildable : numpy.ndarray of bool, shape (M,)
        Both hold within :data:`~casadi_codesign.vehicle.keepout.BUILDABLE_TOL`, as
        :meth:`.Problem.buildable`.
    """

    payload_clearance: np.ndarray
    spacing_clearance: np.ndarray
    buildable: np.ndarray


def check_layouts(problem, thetas: ArrayLike) -> LayoutBatchChecks:
    """Payload clearance, spacing clearance and buildability of each row of ``thetas`` (M × N, rad)."""
    th = np.asarray(thetas, dtype=float)
    th = th.reshape(-1, problem.n_modules) if th.size else np.zeros((0, problem.n_modules))
    m, n = th.shape
    if m == 0:
        empty = np.zeros(0)
        return LayoutBatchChecks(empty, empty.copy(), np.zeros(0, dtype=bool))
    centres, clear = problem.single_module_clearance(th.reshape(-1))
    payload = clear.reshape(m, n).min(axis=1)
    if n > 1:
        c = centres.reshape(m, n, 2)
        i, j = np.triu_indices(n, 1)
        spacing = np.linalg.norm(c[:, i] - c[:, j], axis=-1).min(axis=1) - problem.clearance
    else:
        spacing = np.full(m, np.inf)
    buildable = (payload >= -BUILDABLE_TOL) & (spacing >= -BUILDABLE_TOL)
    return LayoutBatchChecks(payload, spacing, buildable)
