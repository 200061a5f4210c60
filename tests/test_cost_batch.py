"""``Problem.cost_batch``: the mapped generated cost against the scipy path, layout by layout."""

from __future__ import annotations

import numpy as np
import pytest

from casadi_codesign import ParameterError, Problem, load_payload


@pytest.mark.parametrize("threads, chunk", [(1, 256), (2, 256), (2, 5)])
def test_cost_batch_matches_single_scipy_evaluations(threads, chunk, monkeypatch):
    from casadi_codesign.cost import batch as batch_module

    monkeypatch.setattr(batch_module, "CHUNK", chunk)  # 5: three chunks, the last one short
    payload, n = load_payload("panel-c")
    problem = Problem(payload, n)
    thetas = np.random.default_rng(4).uniform(0, 2 * np.pi, (12, n))
    thetas[0] = [3.3, 3.9, 4.5]  # hover thrust outside the box: a negative margin, still a value
    batch = problem.cost_batch(thetas, backend="casadi", threads=threads)
    loop = problem.cost_batch(thetas, backend="python")
    assert loop.statuses == ["ok"] * 12
    for i, th in enumerate(thetas):
        ref = problem.evaluate(th, backend="python")
        assert batch.statuses[i] in ("ok", "fallback")
        assert abs(batch.margins[i] - ref.margin) <= 1e-9 * max(abs(ref.margin), 1e-12)
        assert abs(batch.h2_costs[i] - ref.h2_cost) <= 1e-9 * abs(ref.h2_cost)
        assert loop.margins[i] == ref.margin
    assert batch.margins[0] < 0


def test_cost_batch_refuses_bad_shapes():
    payload, n = load_payload("panel-c")
    problem = Problem(payload, n)
    with pytest.raises(ParameterError, match="shape"):
        problem.cost_batch(np.zeros((2, n + 1)))
    with pytest.raises(ParameterError, match="threads"):
        problem.cost_batch(np.zeros((2, n)), backend="casadi", threads=0)
