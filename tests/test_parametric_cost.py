"""The generated cost takes the problem's numbers as its input ``p``: one library per shape, scipy's values at any numbers.

A library compiled for one problem, called with the numbers of random problems of the
same shape (payload mass, centre of mass, inertia, module mass and inertia, yaw drag,
thrust limits, weights: :func:`conftest.draw_numbers`), must give each one's scipy margin
and J*; two payload masses through ``Problem.evaluate(..., backend="c")`` and
``cost_batch`` compile once.
"""

from __future__ import annotations

import numpy as np
import pytest

from casadi_codesign import BackendError, Problem, load_payload
from casadi_codesign.cost import codegen
from casadi_codesign.cost.codegen import CodegenOptions, build, runtime
from casadi_codesign.cost.codegen.numbers import N_NUMBERS, number_vector, shape_hash, shape_record

from conftest import draw_numbers

FAST = CodegenOptions(compiler_flags=("-O0",))
RTOL = 1e-9


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """An empty cache, no shape loaded in this process, the fast flags as the default options."""
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(runtime, "_SHAPES", {})
    monkeypatch.setattr(runtime, "DEFAULT_OPTIONS", FAST)


def test_compiled_cost_equals_scipy_at_random_numbers(fresh):
    base = Problem(*load_payload("panel-b"))
    first = codegen.compiled_cost(base, "c")
    count = build.COMPILE_COUNT
    rng = np.random.default_rng(26)
    n = base.n_modules
    for k in range(3):
        drawn = draw_numbers(base, rng)
        cc = codegen.compiled_cost(drawn, "c")
        assert cc.artifact.hash == first.artifact.hash and cc.artifact.reused
        assert not np.allclose(cc.parameter, first.parameter)
        theta = base.evenly_spaced() + rng.uniform(-0.2, 0.2, n)
        ref = drawn.evaluate(theta, backend="python")
        res = cc.evaluate(theta)
        assert not res.fallback and cc.fallbacks == 0
        assert abs(res.margin - ref.margin_closed_form) <= RTOL * abs(ref.margin_closed_form)
        assert abs(res.h2_cost - ref.h2_cost) <= RTOL * abs(ref.h2_cost)
        np.testing.assert_allclose(res.ubar, ref.ubar, rtol=RTOL)
        if k == 0:  # the interpreted functions of the shape take the same numbers
            vm = codegen.compiled_cost(drawn, "casadi").evaluate(theta)
            assert abs(vm.margin - ref.margin_closed_form) <= RTOL * abs(ref.margin_closed_form)
    assert build.COMPILE_COUNT == count
    # The library's functions of (θ, p) refuse a call without p, or a p of another length.
    fn = first.artifact.load_direct()[0]
    with pytest.raises(BackendError, match="takes 2 inputs, got 1"):
        fn(base.evenly_spaced())
    with pytest.raises(BackendError, match=f"takes {N_NUMBERS} numbers, got 3"):
        fn.bind(1, np.zeros(3))


def test_two_masses_compile_once_through_evaluate_and_cost_batch(fresh):
    payload, n = load_payload("panel-a")
    count = build.COMPILE_COUNT
    thetas = np.array([[0.8, 2.4, 3.9, 5.5], [0.7, 2.3, 4.0, 5.4]])
    margins = []
    for mass in (0.9, 1.3):
        problem = Problem(payload.with_mass(mass), n)
        ev = problem.evaluate(thetas[0], backend="c")
        ref = problem.evaluate(thetas[0], backend="python")
        assert ev.generated is not None and not ev.generated.fallback
        assert abs(ev.margin - ref.margin_closed_form) <= RTOL * abs(ref.margin_closed_form)
        batch = problem.cost_batch(thetas, backend="c")
        assert batch.statuses == ["ok", "ok"]
        for th, m in zip(thetas, batch.margins):
            want = problem.evaluate(th, backend="python").margin_closed_form
            assert abs(m - want) <= RTOL * abs(want)
        margins.append(ev.margin)
    assert build.COMPILE_COUNT == count + 1
    assert margins[0] != margins[1]


def test_shape_is_describe_without_the_numbers():
    """Every entry of Problem.describe() that is not a number keys the code, including ones not known here."""
    problem = Problem(*load_payload("panel-a"))
    opts = FAST.resolve(problem)

    class WithActuation:  # a problem whose describe() has an entry this version does not know
        def describe(self):
            return {**problem.describe(), "actuation": "module-wrench"}

    shape = shape_record(WithActuation())
    assert shape["actuation"] == "module-wrench" and shape_record(problem).keys() == shape.keys() - {"actuation"}
    assert "weights" not in shape and "mass" not in shape["payload"] and "thrust_max" not in shape["module"]
    assert shape["payload"]["outline"] == problem.describe()["payload"]["outline"]
    assert shape_hash(WithActuation(), opts) != shape_hash(problem, opts)
    # and every number is in p instead
    p = number_vector(problem, opts.shift)
    assert p.size == N_NUMBERS and p[0] == problem.payload.mass and p[19] == problem.module.thrust_max
