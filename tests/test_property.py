"""Random layouts on every preset: no unhandled exception, each result finite or explicitly infeasible."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from casadi_codesign import CodesignError, Problem, load_payload
from casadi_codesign.payload.presets import PRESETS

_cache: dict = {}


def _prob(name, n):
    if (name, n) not in _cache:
        payload, _ = load_payload(name)
        _cache[name, n] = Problem(payload, n, clearance=0.0)
    return _cache[name, n]


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(sorted(PRESETS)),
    n=st.integers(1, 6),
    raw=st.lists(st.floats(-20, 20, allow_nan=False, allow_infinity=False), min_size=6, max_size=6),
)
def test_random_layouts_finite_or_infeasible(name, n, raw):
    try:
        prob = _prob(name, n)
    except CodesignError as exc:  # e.g. too heavy for n modules: refused up front with a message
        assert str(exc)
        return
    ev = prob.evaluate(np.array(raw[:n]), wrap=True)  # any number of turns, on purpose
    assert math.isfinite(ev.margin) and math.isfinite(ev.h2_cost)
    if ev.hover_feasible:
        assert ev.margin >= 0
    else:
        assert ev.margin < 0
    for name_ in ("K", "S1", "S2", "Sigma_u", "ubar"):
        assert np.all(np.isfinite(getattr(ev, name_)))
