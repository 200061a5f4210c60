"""Payload inputs: outline cleaning (reported) or refusal (with the right reason), size and mass ranges,
and results that say so when two internal margin paths disagree."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from casadi_codesign import Problem
from casadi_codesign.cli.common import summary_lines
from casadi_codesign.errors import GeometryError, ParameterError
from casadi_codesign.payload.geometry import PAYLOAD_MASS_RANGE, PAYLOAD_SIZE_RANGE, Payload, polygon_area_moments

SQUARE = [[0.0, 0.0], [0.6, 0.0], [0.6, 0.6], [0.0, 0.6]]


def _same_polygon(a: np.ndarray, b) -> bool:
    """Same vertex set up to rotation of the start (both CCW)."""
    b = np.asarray(b, float)
    b = b - polygon_area_moments(b)[1]
    if a.shape != b.shape:
        return False
    return any(np.allclose(np.roll(a, k, axis=0), b, atol=1e-12) for k in range(len(a)))


@pytest.mark.parametrize(
    "vertices, note",
    [
        (SQUARE + [SQUARE[0]], "repeated closing vertex"),
        (SQUARE[:2] + [SQUARE[1]] + SQUARE[2:], "1 repeated consecutive vertex"),
        (
            [SQUARE[0], [0.3, 0.0], SQUARE[1], [0.6, 0.2], [0.6, 0.4], *SQUARE[2:]],
            "3 vertex(es) lying on a straight edge",
        ),
        (SQUARE + [SQUARE[0], SQUARE[0]], "repeated closing vertex"),
    ],
)
def test_outline_is_cleaned_and_the_cleaning_reported(vertices, note):
    p = Payload.from_polygon(vertices, 0.02, 1.0)
    assert any(note in n for n in p.cleaning)
    assert _same_polygon(p.outline, SQUARE)  # the cleaned outline is the plain square
    ref = Payload.from_polygon(SQUARE, 0.02, 1.0)
    assert np.allclose(p.inertia, ref.inertia, rtol=1e-12, atol=1e-15)
    assert ref.cleaning == () and p.describe()["cleaning"] == list(p.cleaning)


def test_cleaning_notes_reach_the_summary_and_json(panel_problems):
    p = Payload.from_polygon(SQUARE + [SQUARE[0]], 0.02, 1.0)
    prob = Problem(p, 4)
    ev = prob.evaluate(prob.evenly_spaced())
    assert any("repeated closing vertex" in line for line in summary_lines(ev, "x"))
    assert ev.to_dict(matrices=False)["outline_cleaning"] == list(p.cleaning)


@pytest.mark.parametrize(
    "vertices, reason",
    [
        ([[0, 0], [1, 0], [2, 0]], "lie on one line"),
        ([[0, 0], [1, 1], [2, 2], [3, 3]], "lie on one line"),
        ([[0, 0], [1, 1], [1, 0], [0, 1]], "Self-intersection"),  # a bow tie: zero area but not a line
        ([[0, 0], [2, 0], [1, 0], [1, 1]], "doubles back"),
        ([[0, 0], [0, 0], [0, 0]], "at least 3 distinct vertices"),
        ([[0, 0], [1, 0], [0, 0]], "at least 3 distinct vertices"),
    ],
)
def test_degenerate_outlines_are_refused_with_the_right_reason(vertices, reason):
    with pytest.raises(GeometryError, match=reason):
        Payload.from_polygon(vertices, 0.02, 1.0)


@pytest.mark.parametrize("scale", [1e3, 1e4, 1e-3])
def test_payload_sizes_outside_the_range_are_refused_up_front(scale):
    with pytest.raises(ParameterError, match=r"outside the range.*\[0.01, 10\] m"):
        Payload.from_polygon(np.array(SQUARE) * scale, 0.02, 1.0)


@pytest.mark.parametrize("mass", [1e-6, 1e5])
def test_payload_masses_outside_the_range_are_refused(mass):
    with pytest.raises(ParameterError, match=r"mass.*outside the range.*kg"):
        Payload.from_polygon(SQUARE, 0.02, mass)
    with pytest.raises(ParameterError, match=r"mass.*outside the range"):
        Payload.from_polygon(SQUARE, 0.02, 1.0).with_mass(mass)


def test_range_edges_evaluate_with_agreeing_paths():
    """At the ends of the accepted size range the closed form and the 8N QPs agree."""
    lo, hi = PAYLOAD_SIZE_RANGE
    for half in (lo * 1.001 / np.sqrt(2), hi * 0.999 / np.sqrt(2)):
        p = Payload.from_polygon([[-half, -half], [half, -half], [half, half], [-half, half]], 0.02, 1.0)
        prob = Problem(p, 4, clearance=0.0)
        ev = prob.evaluate(prob.evenly_spaced(), backend="qp")
        assert ev.consistent, ev.disagreements()
    assert PAYLOAD_MASS_RANGE[0] < 1.0 < PAYLOAD_MASS_RANGE[1]


def test_disagreeing_paths_are_reported(panel_problems):
    prob = panel_problems["panel-a"]
    ev = prob.evaluate(prob.evenly_spaced(), backend="qp")
    assert ev.consistent and ev.disagreements() == []
    off = replace(ev, qp=replace(ev.qp, margin=ev.qp.margin * (1 + 1e-4)))
    assert not off.consistent
    (msg,) = off.disagreements()
    assert "8N QPs" in msg and "closed form" in msg
    d = off.to_dict(matrices=False)
    assert d["consistent"] is False and d["disagreements"] == [msg]
    assert any(line.strip().startswith("WARNING") for line in summary_lines(off, "x"))


@pytest.mark.parametrize(
    "body, expect",
    [
        ("payload = 3\n", "must be a \\[payload\\] table"),
        ("[payload]\nvertices = []\nmass = 1.0\nmesh = 0.0\n", "mesh must be a file name"),
        ("[payload]\nvertices = 5\nthickness = 0.02\nmass = 1.0\n", "vertices must be a list"),
        ('[payload]\nvertices = [[0,0],[1,0],[0,1]]\nthickness = "thin"\nmass = 1.0\n', "thickness must be a number"),
        ("[payload]\nvertices = [[0,0],[1,0],[0,1]]\nthickness = 0.1\nmass = true\n", "mass must be a number"),
        ("[payload]\nname = 7\nvertices = [[0,0],[1,0],[0,1]]\nthickness = 0.1\nmass = 1\n", "name must be a string"),
    ],
)
def test_payload_toml_value_types_are_checked(tmp_path, body, expect):
    from casadi_codesign import load_payload
    from casadi_codesign.errors import PayloadFileError

    path = tmp_path / "p.toml"
    path.write_text(body)
    with pytest.raises(PayloadFileError, match=expect):
        load_payload(path)
