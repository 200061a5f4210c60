"""The default search never stops below a known better layout.

Against two independent searches: Nelder–Mead with 8 starts, and the best of many random
buildable layouts scored with :meth:`~casadi_codesign.cost.Problem.cost_batch`
(``scripts/preset_optima.py``).  The default ``optimize`` search (``ipopt-closed-form``,
8 starts, seed 0) must reach the better of the two within 1e-6 relative, under both
disturbance readings.  The default run holds a reduced variant (the interpreted CasADi
path of the same NLP, 512 random layouts); ``-m slow`` runs every preset and random convex
and concave polygons on the generated C with 4,096.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from test_vehicle_mount import random_convex

from casadi_codesign import Problem, formulations, load_payload

from _polygons import random_polygon

_spec = importlib.util.spec_from_file_location(
    "preset_optima", Path(__file__).resolve().parents[1] / "scripts" / "preset_optima.py"
)
preset_optima = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(preset_optima)

RTOL = preset_optima.REACHED_RTOL


def _check(problem: Problem, random_layouts: int, **default_options):
    default = formulations.solve(problem, formulations.DEFAULT, starts=8, seed=0, **default_options)
    nm = formulations.solve(problem, "nelder-mead", starts=8, seed=0)
    rand, rand_theta = preset_optima.best_random(problem, random_layouts, seed=0)
    assert default.ok and problem.buildable(default.theta), default.status
    # The reference values are recomputed on the scipy path, not taken from the searches.
    m_default = problem.evaluate(default.theta).margin_closed_form
    best = max(problem.evaluate(nm.theta).margin_closed_form if nm.ok else -np.inf, rand)
    assert m_default >= best - RTOL * abs(best), (m_default, nm.margin, rand, default.status)
    assert rand_theta is not None and problem.buildable(rand_theta)
    # The status says what the search guarantees: how many converged starts reached its best.
    assert "reached the best margin" in default.status or default.status == "ok", default.status


@pytest.mark.parametrize(
    "case",
    [
        ("random-concave", "physical"),
        ("random-convex", "unit"),
        ("panel-b", "unit"),
    ],
)
def test_default_search_reaches_the_best_known_margin(case):
    name, disturbance = case
    rng = np.random.default_rng(21)
    if name == "random-concave":
        payload, n = random_polygon(rng, vertices=6), 3
    elif name == "random-convex":
        payload, n = random_convex(rng, 6), 3
    else:
        payload, n = load_payload(name)
    problem = Problem(payload, n, disturbance=disturbance)
    _check(problem, 512, backend="casadi")


@pytest.mark.slow
@pytest.mark.parametrize("disturbance", ["physical", "unit"])
@pytest.mark.parametrize("name", ["panel-a", "panel-b", "panel-c", "pallet", "convex-0", "convex-1", "concave-0"])
def test_default_search_reaches_the_best_known_margin_everywhere(name, disturbance):
    rng = np.random.default_rng(int(name[-1]) if name[-1].isdigit() else 0)
    if name.startswith("convex"):
        payload, n = random_convex(rng, 8), 4
    elif name.startswith("concave"):
        payload, n = random_polygon(rng, vertices=7), 4
    else:
        payload, n = load_payload(name)
    _check(Problem(payload, n, disturbance=disturbance), 4096)
