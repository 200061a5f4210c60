"""Symmetries of the cost: translation, 180° rotation, mirror, permutation of theta."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from casadi_codesign import Payload, Problem
from casadi_codesign.payload.presets import PRESETS

from conftest import rel_close

_SHAPES = {
    name: (np.array(p.vertices, dtype=float), p.mass, p.modules)
    for name, p in PRESETS.items()
    if name.startswith("panel")
}
# A concave, non-symmetric pentagon that is not one of the presets.
_SHAPES["pentagon"] = (np.array([[0, 0], [0.5, -0.05], [0.62, 0.3], [0.3, 0.18], [0.05, 0.42]]), 0.6, 3)

_problems: dict = {}


def _problem(vertices, mass, n, key):
    if key not in _problems:
        _problems[key] = Problem(Payload.from_polygon(vertices, 0.008, mass, name=str(key)), n, clearance=0.0)
    return _problems[key]


def _margin(prob, theta):
    ev = prob.evaluate(theta, wrap=True)  # rotated layouts may leave one turn
    return ev.margin_closed_form, ev.h2_cost


angles = st.lists(st.floats(0, 2 * np.pi, allow_nan=False), min_size=4, max_size=4)


@settings(max_examples=25, deadline=None)
@given(name=st.sampled_from(sorted(_SHAPES)), raw=angles, shift=st.tuples(st.floats(-5, 5), st.floats(-5, 5)))
def test_translation_rotation_mirror_permutation(name, raw, shift):
    v, mass, n = _SHAPES[name]
    theta = np.array(raw[:n])
    base = _problem(v, mass, n, (name, "base"))
    m0, j0 = _margin(base, theta)

    moved = Problem(Payload.from_polygon(v + np.array(shift), 0.008, mass), n, clearance=0.0)
    m, j = _margin(moved, theta)
    assert rel_close(m, m0, 1e-9) and rel_close(j, j0, 1e-9)

    rotated = _problem(-v, mass, n, (name, "rot180"))
    m, j = _margin(rotated, theta + np.pi)
    assert rel_close(m, m0, 1e-9) and rel_close(j, j0, 1e-9)

    mirrored = _problem(v * np.array([-1.0, 1.0]), mass, n, (name, "mirror"))
    m, j = _margin(mirrored, np.pi - theta)
    assert rel_close(m, m0, 1e-9) and rel_close(j, j0, 1e-9)

    perm = np.random.default_rng(len(raw)).permutation(n)
    m, j = _margin(base, theta[perm])
    assert rel_close(m, m0, 1e-12) and rel_close(j, j0, 1e-12)
