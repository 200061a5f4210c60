"""The Python API's conventions: θ checks, Design summary/save/load, batch buildability, random layouts."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import casadi_codesign as cc
from casadi_codesign import Design, ParameterError, Problem, load_payload
from casadi_codesign.cost.design import OK_MESSAGE


@pytest.fixture(scope="module")
def problem():
    payload, n = load_payload("panel-a")
    return Problem(payload, n)


@pytest.fixture(scope="module")
def design(problem):
    theta = problem.evenly_spaced()
    return Design(problem, theta, problem.evaluate(theta, "qp"), "nelder-mead", "python", 12, 0.25, 3, compile_time=0.5)


DEGREES = [45.0, 135.0, 225.0, 315.0]


@pytest.mark.parametrize(
    "call",
    [
        lambda p, th, **kw: p.evaluate(th, **kw),
        lambda p, th, **kw: p.cost(th, **kw),
        lambda p, th, **kw: p.buildable(th, **kw),
        lambda p, th, **kw: p.payload_clearance(th, **kw),
        lambda p, th, **kw: p.clearance_report(th, **kw),
        lambda p, th, **kw: p.cost_batch([th], backend="python", **kw),
    ],
    ids=["evaluate", "cost", "buildable", "payload_clearance", "clearance_report", "cost_batch"],
)
def test_angles_beyond_one_turn_are_refused_unless_wrap(problem, call):
    with pytest.raises(ParameterError) as info:
        call(problem, DEGREES)
    text = str(info.value)
    assert "315" in text and "degrees" in text and "wrap=True" in text
    call(problem, np.radians(DEGREES))  # the same layout in radians passes
    call(problem, np.radians(DEGREES) + 2 * np.pi, wrap=True)  # one turn further, on purpose


def test_wrapped_angles_give_the_layout_modulo_one_turn(problem):
    th = np.radians(DEGREES)
    a = problem.evaluate(th)
    b = problem.evaluate(th + np.array([2, -2, 4, 0]) * np.pi, wrap=True)
    assert math.isclose(a.margin, b.margin, rel_tol=1e-9)
    assert math.isclose(problem.payload_clearance(th), problem.payload_clearance(th - 2 * np.pi, wrap=True))


@pytest.mark.parametrize("n", [2, 8, 9, 16, 64])
def test_evenly_spaced_layout_is_within_one_turn_and_evenly_spaced(n):
    """The reference layout passes the one-turn check as it is, at every N, and is still N equal steps."""
    payload, _ = load_payload("panel-a", mass=0.5)
    p = Problem(payload, n, clearance=0.0)
    theta = p.evenly_spaced()
    assert np.all(theta >= 0) and np.all(theta <= 2 * math.pi)
    p.check_theta(theta)  # raises if any angle were beyond one turn
    steps = np.diff(np.sort(theta))
    assert np.allclose(np.append(steps, 2 * math.pi - np.ptp(theta)), 2 * math.pi / n, atol=1e-12)


def test_repr_is_one_screen_summary(design):
    text = repr(design)
    lines = text.splitlines()
    assert len(lines) <= 20 and max(map(len, lines)) <= 160
    assert "outline" not in text and "Payload(" not in text and "ThrustModule" not in text
    for needle in ("status: ok", "nelder-mead", "rad", "deg", "evaluations: 12", "unit intensity", "W = 0.004"):
        assert needle in text, needle
    deg = np.degrees(design.theta)
    assert f"{deg[1]:.6g}" in text and f"{design.theta[1]:.6g}" in text
    assert f"{design.margin:.6g}" in text and f"{design.margin / math.sqrt(0.004):.6g}" in text


def test_message_says_something_when_ok(design):
    assert design.ok and design.message and "feasible" in design.message


def test_save_and_load_design_round_trip(design, tmp_path):
    path = design.save(tmp_path / "d.json")
    assert path.is_file() and not list(tmp_path.glob("*.tmp*"))
    loaded = cc.load_design(tmp_path / "d.json")
    np.testing.assert_allclose(loaded.theta, design.theta, rtol=0, atol=0)
    again = loaded.design()
    a, b = design.to_dict(), again.to_dict()
    for key in ("seconds",):
        a.pop(key), b.pop(key)
    assert json.loads(cc.files.json_text(a)) == json.loads(cc.files.json_text(b))
    assert again.message == design.message == OK_MESSAGE


def test_save_refuses_a_directory(design, tmp_path):
    with pytest.raises(cc.errors.OutputError):
        design.save(tmp_path)


def test_cost_batch_reports_buildability_per_layout(problem):
    rng = np.random.default_rng(5)
    thetas = rng.uniform(0, 2 * np.pi, (60, problem.n_modules))
    batch = problem.cost_batch(thetas, backend="python")
    expected = np.array([problem.buildable(t) for t in thetas])
    assert expected.any() and not expected.all()  # the check must be able to tell both apart
    np.testing.assert_array_equal(batch.buildable, expected)
    np.testing.assert_allclose(
        batch.payload_clearance, [problem.payload_clearance(t) for t in thetas], rtol=1e-9, atol=1e-9
    )
    spacing = [problem.clearance_report(t).spacing_clearance for t in thetas]
    np.testing.assert_allclose(batch.spacing_clearance, spacing, rtol=1e-9, atol=1e-9)
    d = batch.to_dict()
    assert d["buildable"] == expected.tolist() and len(d["payload_clearance"]) == 60


def test_random_buildable_layouts_is_public_seeded_and_buildable(problem):
    a = cc.random_buildable_layouts(problem, 7, seed=11)
    b = cc.random_buildable_layouts(problem, 7, seed=11)
    assert a.shape == (7, problem.n_modules)
    np.testing.assert_array_equal(a, b)
    assert all(problem.buildable(t) for t in a)
    assert not np.array_equal(a, cc.random_buildable_layouts(problem, 7, seed=12))
    with pytest.raises(ParameterError, match="count"):
        cc.random_buildable_layouts(problem, -1)


def test_public_signatures_are_typed():
    import inspect

    for fn in (Problem.evaluate, Problem.cost, Problem.buildable, Problem.check_theta):
        hint = inspect.signature(fn).parameters["theta"].annotation
        assert "ArrayLike" in str(hint), fn
    assert cc.plots.layout.plot_layout.__doc__ and "Parameters" in cc.plots.layout.plot_layout.__doc__
