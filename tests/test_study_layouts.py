"""Candidate layouts of sizing and the start screening against one-by-one references."""

import numpy as np
import pytest

from casadi_codesign import Problem, load_payload
from casadi_codesign.formulations.smooth_cells import buildable_draws
from casadi_codesign.study.layouts import allowed_angles, insertion_layouts


@pytest.mark.parametrize(("name", "n"), [("panel-a", 4), ("panel-b", 3), ("panel-a", 5)])
def test_insertion_layouts_are_the_exactly_checked_ones(name, n):
    """The batch check keeps exactly the layouts that the one-by-one spacing and keep-out checks keep."""
    payload, _ = load_payload(name)
    problem, previous = Problem(payload, n), Problem(payload, n - 1)
    bases = buildable_draws(previous, np.random.default_rng(n).uniform(0, 2 * np.pi, (3, n - 1)))
    bases = [b for b in bases if np.all(np.isfinite(b))]
    assert bases
    for theta in bases:
        got = insertion_layouts(problem, theta, samples=360)
        want = [
            lay
            for lay in (np.sort(np.append(np.mod(theta, 2 * np.pi), phi)) for phi in allowed_angles(problem, 360))
            if problem.spacing_violation(lay) == 0.0 and problem.buildable(lay)
        ]
        np.testing.assert_array_equal(got, np.array(want).reshape(-1, n))


def _draws_reference(problem, thetas, samples):
    """buildable_draws written out module by module and row by row, with the full pair matrix."""
    step = 2 * np.pi / samples
    centres, clear = problem.single_module_clearance(np.arange(samples) * step)
    feasible = np.flatnonzero(clear >= 0)
    c = centres[feasible]
    apart = ((c[:, None, 0] - c[None, :, 0]) ** 2 + (c[:, None, 1] - c[None, :, 1]) ** 2) >= problem.clearance**2
    out = np.full(thetas.shape, np.nan)
    for r, row in enumerate(np.mod(thetas, 2 * np.pi) / (2 * np.pi)):
        allowed = np.ones(feasible.size, dtype=bool)
        for i, f in enumerate(row):
            idx = np.flatnonzero(allowed)
            if idx.size == 0:
                break
            j = idx[min(int(f * idx.size), idx.size - 1)]
            out[r, i] = feasible[j] * step
            allowed &= apart[j]
    return out


@pytest.mark.parametrize(("name", "n"), [("panel-a", 4), ("panel-b", 5)])
def test_buildable_draws_match_the_pairwise_reference(name, n):
    payload, _ = load_payload(name)
    problem = Problem(payload, n)
    thetas = np.random.default_rng(1).uniform(0, 2 * np.pi, (50, n))
    got = buildable_draws(problem, thetas, samples=900)
    np.testing.assert_array_equal(got, _draws_reference(problem, thetas, 900))
    assert np.isfinite(got).all(axis=1).any()
