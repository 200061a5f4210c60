import numpy as np
import pytest

from casadi_codesign import Problem, load_payload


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
