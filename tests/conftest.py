from dataclasses import replace

import numpy as np
import pytest

from casadi_codesign import Problem, load_payload
from casadi_codesign.cost import Weights
from casadi_codesign.payload.geometry import Payload


@pytest.fixture(scope="session")
def panel_problems():
    """One Problem per paper preset (built once; tests must not mutate them)."""
    out = {}
    for name in ("panel-a", "panel-b", "panel-c"):
        payload, n = load_payload(name)
        out[name] = Problem(payload, n)
    return out


def rel_close(a, b, rtol):
    """Two-sided relative closeness."""
    return abs(a - b) <= rtol * max(abs(a), abs(b))


def random_feasible_theta(problem, rng, tries=10_000):
    """A uniformly random layout that respects the module clearance."""
    for _ in range(tries):
        th = rng.uniform(0, 2 * np.pi, problem.n_modules)
        if problem.spacing_violation(th) == 0.0:
            return th
    raise RuntimeError("no spacing-feasible layout found")


def draw_numbers(problem: Problem, rng) -> Problem:
    """A problem of the same shape with random numbers (every entry of the number vector moved)."""
    pay, mod = problem.payload, problem.module
    A = rng.normal(size=(3, 3))
    inertia = pay.inertia * rng.uniform(0.7, 1.4) + 1e-4 * (A @ A.T)
    com = np.r_[rng.uniform(-0.03, 0.03, 2), rng.uniform(-0.01, 0.01)]
    payload = Payload(
        pay.name, pay.outline.copy(), pay.mass * rng.uniform(0.7, 1.3), com, inertia, pay.thickness, pay.origin
    )
    module = replace(
        mod,
        frame_mass=mod.frame_mass * rng.uniform(0.9, 1.1),
        inertia=tuple(np.asarray(mod.inertia) * rng.uniform(0.8, 1.2, 3)),
        yaw_drag=mod.yaw_drag * rng.uniform(0.7, 1.3),
        thrust_min=rng.uniform(0.0, 0.4),
        thrust_max=mod.thrust_max * rng.uniform(1.0, 1.3),
    )
    weights = Weights(
        position_xy=rng.uniform(0.3, 1.0),
        position_z=rng.uniform(5, 15),
        yaw=rng.uniform(20, 80),
        input=rng.uniform(0.7, 1.5),
    )
    return Problem(payload, problem.n_modules, module, weights, problem.disturbance, problem.clearance)


def central_differences(fn, x, h: float = 1e-6) -> np.ndarray:
    """Jacobian of ``fn`` (x -> CasADi DM or array) at ``x`` by central differences, one column per entry of ``x``."""
    x = np.asarray(x, dtype=float)
    cols = [(np.asarray(fn(x + h * e)).ravel() - np.asarray(fn(x - h * e)).ravel()) / (2 * h) for e in np.eye(x.size)]
    return np.column_stack(cols)
