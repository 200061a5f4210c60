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


# --------------------------------------------------------------------------- the C batch entry point
@pytest.fixture
def fast_c(tmp_path_factory, monkeypatch):
    """Generated code in a private cache, compiled at -O0; ``fast_c(**options)`` sets the default options."""
    from casadi_codesign.cost.codegen import CodegenOptions, runtime

    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path_factory.getbasetemp() / "batch-cache"))

    def use(**options):
        monkeypatch.setattr(runtime, "DEFAULT_OPTIONS", CodegenOptions(compiler_flags=("-O0",), **options))

    use()
    return use


@pytest.mark.parametrize("threads, chunk", [(1, 256), (2, 3), (3, 256)])
def test_c_batch_is_bitwise_the_single_c_calls(fast_c, threads, chunk, monkeypatch):
    """ok rows are the single C call's numbers to the bit; rows whose residuals fail are scipy's, as in a single call.

    Five SDA/Smith steps leave some layouts short of the residual tolerance (checked
    below), so the batch mixes converged layouts and scipy fallbacks.
    """
    import warnings

    from casadi_codesign.cost import batch as batch_module
    from casadi_codesign.cost import codegen

    monkeypatch.setattr(batch_module, "CHUNK", chunk)  # 3: many chunks, the last one short
    fast_c(riccati_iterations=5, lyapunov_iterations=5)
    problem = Problem(load_payload("panel-a")[0], 2, clearance=0.0)
    thetas = np.random.default_rng(7).uniform(0, 2 * np.pi, (40, 2))
    batch = problem.cost_batch(thetas, backend="c", threads=threads)
    cc = codegen.compiled_cost(problem, "c")
    raw = np.array([[float(v[0]) for v in cc.cost_function(th)[:6]] for th in thetas])
    converged = np.array([cc._converged(*row[2:]) for row in raw])
    assert 0 < converged.sum() < len(thetas)  # both kinds present
    assert batch.statuses == ["ok" if c else "fallback" for c in converged]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the single call's fallback warning
        single = np.array([problem.cost(th, "c") for th in thetas])
    assert np.array_equal(batch.margins, single[:, 0]) and np.array_equal(batch.h2_costs, single[:, 1])
    assert np.array_equal(batch.margins[converged], raw[converged, 0])
    for i in np.flatnonzero(~converged):  # the scipy path's value
        assert (batch.margins[i], batch.h2_costs[i]) == problem.cost(thetas[i], "python")
    for i in np.flatnonzero(converged)[:4]:  # and the generated values agree with scipy (independent check)
        ref = problem.evaluate(thetas[i], backend="python")
        assert abs(batch.margins[i] - ref.margin) <= 1e-9 * abs(ref.margin)
        assert abs(batch.h2_costs[i] - ref.h2_cost) <= 1e-9 * abs(ref.h2_cost)


def test_c_batch_reports_layouts_without_a_value(fast_c):
    """An uncontrollable problem: every layout is an ``error`` row with scipy's message, as the single call raises."""
    import warnings
    from dataclasses import replace

    from casadi_codesign import CodesignError, ThrustModule

    problem = Problem(load_payload("panel-a")[0], 2, module=replace(ThrustModule(), yaw_drag=0.0), clearance=0.0)
    thetas = np.array([[0.5, 3.9], [0.1, 2.0], [1.0, 4.0]])
    batch = problem.cost_batch(thetas, backend="c", threads=2)
    assert np.isnan(batch.margins).all() and np.isnan(batch.h2_costs).all()
    for th, status in zip(thetas, batch.statuses):
        with pytest.raises(CodesignError) as exc:
            problem.cost(th, "python")
        assert status == f"error: {exc.value}" and "yaw" in status
        with pytest.raises(type(exc.value)) as single, warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the single call's fallback warning
            problem.cost(th, "c")  # the single C call falls back and raises the same error
        assert str(single.value) == str(exc.value)


def test_c_batch_function_direct(fast_c):
    """The C entry point alone: its rows equal the library's single-layout function; empty and bad shapes."""
    from casadi_codesign import BackendError
    from casadi_codesign.cost import codegen

    problem = Problem(load_payload("panel-a")[0], 2, clearance=0.0)
    cc = codegen.compiled_cost(problem, "c")
    fn = cc.cost_function
    thetas = np.random.default_rng(3).uniform(0, 2 * np.pi, (9, 2))
    out, errors = cc.batch(thetas[:, ::-1][:, ::-1], threads=2, chunk=2)  # a non-contiguous view
    assert errors == 0 and out.shape == (9, 6)
    for th, row in zip(thetas, out):
        assert np.array_equal(row, [float(v[0]) for v in fn(th)[:6]])
    # Another problem of the shape: the same library with its own numbers p, per layout and in the batch.
    heavier = Problem(problem.payload.with_mass(1.4), 2, clearance=0.0)
    other = codegen.compiled_cost(heavier, "c")
    assert other.artifact.hash == cc.artifact.hash and other.artifact.reused
    rows, _ = other.batch(thetas, threads=2, chunk=2)
    for th, row, first in zip(thetas, rows, out):
        assert np.array_equal(row, [float(v[0]) for v in other.cost_function(th)[:6]])
        assert row[0] != first[0]
    empty, errors = cc.batch(np.zeros((0, 2)), threads=2)
    assert empty.shape == (0, 6) and errors == 0
    with pytest.raises(BackendError, match=r"shape \(M, 2\)"):
        cc.batch(np.zeros((3, 3)))
    with pytest.raises(BackendError, match="takes 166 numbers p, got 3"):
        fn.batch(thetas, np.zeros(3))


@pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="needs os.fork")
def test_c_batch_threads_work_in_a_forked_child(fast_c):
    """A child forked after the thread pool started gets its own pool (the parent's threads are not there)."""
    import os
    import signal

    problem = Problem(load_payload("panel-a")[0], 2, clearance=0.0)
    thetas = np.random.default_rng(5).uniform(0, 2 * np.pi, (20, 2))
    parent = problem.cost_batch(thetas, backend="c", threads=2)
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: a batch on 2 threads must finish (a hang ends at the alarm) and agree
        signal.alarm(60)
        try:
            child = problem.cost_batch(thetas, backend="c", threads=2)
            os.write(write, b"1" if np.array_equal(child.margins, parent.margins) else b"0")
        finally:
            os._exit(0)
    os.close(write)
    got = os.read(read, 1)
    os.waitpid(pid, 0)
    assert got == b"1"
