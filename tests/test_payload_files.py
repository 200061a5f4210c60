"""Payload files and objects: handled whole or refused with a reason (multi-piece meshes, sizes, FIFOs, garbage).

The Python constructors refuse what the command line refuses, with the same messages.
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest
import trimesh

from casadi_codesign import Payload, Problem, load_payload
from casadi_codesign.cli.main import main
from casadi_codesign.cost.batch import cost_batch
from casadi_codesign.errors import GeometryError, ParameterError, PayloadFileError
from casadi_codesign.payload.sections import MAX_OUTLINE_VERTICES


def _two_plates(path):
    a = trimesh.creation.box((0.6, 0.5, 0.02))
    b = trimesh.creation.box((0.3, 0.3, 0.02))
    b.apply_translation((0.8, 0.0, 0.0))
    trimesh.util.concatenate([a, b]).export(path)
    return path


def test_a_mesh_of_two_disjoint_plates_is_refused(tmp_path, capsys):
    path = _two_plates(tmp_path / "two.stl")
    with pytest.raises(GeometryError, match=r"2 separate pieces \(areas 3000, 900 cm²\).*one connected section"):
        Payload.from_mesh(path, 1.0)
    assert main(["evaluate", "--payload", str(path), "--mass", "1", "--theta-deg", "45,135,225,315"]) == 2
    err = capsys.readouterr().err
    assert "separate pieces" in err and len(err.strip().splitlines()) == 1


def test_a_plate_with_a_hole_is_one_piece(tmp_path):
    import shapely

    hole = [(0.1, 0.1), (0.2, 0.1), (0.2, 0.2), (0.1, 0.2)]
    plate = shapely.Polygon([(-0.3, -0.3), (0.3, -0.3), (0.3, 0.3), (-0.3, 0.3)], [hole])
    path = tmp_path / "holed.stl"
    trimesh.creation.extrude_polygon(plate, 0.02).export(path)
    payload = Payload.from_mesh(path, 1.0)  # the hole's inside is not a second piece
    assert abs(payload.area - 0.36) <= 1e-6 * 0.36  # the outline: the shell of the one piece


def test_a_fine_mesh_section_is_simplified_and_says_so(tmp_path):
    path = tmp_path / "disk.stl"
    trimesh.creation.cylinder(radius=0.3, height=0.02, sections=2000).export(path)
    payload = Payload.from_mesh(path, 1.0)
    assert len(payload.outline) <= MAX_OUTLINE_VERTICES
    assert any("simplified the mid-plane section from 1999" in n and "tolerance" in n for n in payload.cleaning)
    assert abs(payload.area - np.pi * 0.09) <= 1e-3 * np.pi * 0.09
    problem = Problem(payload, 4)
    assert problem.evaluate(problem.evenly_spaced()).consistent


def test_an_outline_above_the_vertex_limit_is_refused_with_the_fix():
    t = np.linspace(0, 2 * np.pi, MAX_OUTLINE_VERTICES + 10, endpoint=False)
    with pytest.raises(GeometryError, match=f"more than {MAX_OUTLINE_VERTICES}.*simplify"):
        Payload.from_polygon(np.c_[0.3 * np.cos(t), 0.3 * np.sin(t)], 0.02, 1.0)


@pytest.mark.parametrize("suffix, what", [(".toml", "payload file"), (".stl", "mesh file")])
def test_a_fifo_payload_is_refused_without_blocking(tmp_path, suffix, what, capsys):
    fifo = tmp_path / f"p{suffix}"
    os.mkfifo(fifo)
    with pytest.raises(PayloadFileError, match=f"{what} .* is a FIFO"):
        load_payload(fifo, 1.0)
    assert main(["evaluate", "--payload", str(fifo), "--mass", "1", "--theta-deg", "45,135,225,315"]) == 2
    assert "FIFO" in capsys.readouterr().err


def test_a_garbage_stl_says_what_is_wrong_with_the_file(tmp_path):
    path = tmp_path / "bad.stl"
    path.write_bytes(np.random.default_rng(0).bytes(3000))
    with pytest.raises(PayloadFileError, match="not a valid STL file") as info:
        load_payload(path, 1.0)
    assert "charset_normalizer" not in str(info.value)


@pytest.mark.parametrize(
    "change, match",
    [
        ({"mass": -1.0}, "mass must be positive"),
        ({"mass": float("nan")}, "mass must be positive"),
        ({"mass": True}, "mass must be a real number"),
        ({"thickness": -0.1}, "thickness"),
        ({"com": np.array([0.0, 0.0, np.nan])}, "com contains NaN"),
        ({"inertia": np.eye(2)}, "inertia must be real, shape"),
        ({"outline": np.zeros((3, 3))}, "outline must have shape"),
    ],
)
def test_the_constructor_refuses_what_the_command_line_refuses(panel_problems, change, match):
    payload = panel_problems["panel-a"].payload
    with pytest.raises((GeometryError, ParameterError), match=match):
        replace(payload, **change)


def test_a_negative_mass_has_the_command_line_message(panel_problems, capsys):
    payload = panel_problems["panel-a"].payload
    with pytest.raises(ParameterError) as info:
        replace(payload, mass=-1)
    assert main(["evaluate", "--mass", "-1", "--theta-deg", "45,135,225,315"]) == 2
    assert str(info.value).rsplit("got", 1)[0] in capsys.readouterr().err


@pytest.mark.parametrize(
    "theta, match",
    [
        (np.array([0.8, 2.4, 3.9, 5.5]) + 0.5j, "real angles"),
        ([[0.8, 2.4], [3.9, 5.5]], "shape"),
        ([True, False, True, True], "real angles"),
        ([0.8, 2.4, 3.9, 5.5j], "real angles"),
    ],
)
def test_theta_must_be_real_and_flat(panel_problems, theta, match):
    with pytest.raises(ParameterError, match=match):
        panel_problems["panel-a"].evaluate(theta)


def test_theta_column_vectors_are_accepted(panel_problems):
    problem = panel_problems["panel-a"]
    a = problem.evaluate(np.array([[0.8], [2.4], [3.9], [5.5]]))
    assert a.margin_closed_form == problem.evaluate([0.8, 2.4, 3.9, 5.5]).margin_closed_form


def test_numpy_integer_thread_counts_are_accepted(panel_problems):
    problem = panel_problems["panel-a"]
    thetas = np.array([[0.8, 2.4, 3.9, 5.5]])
    result = cost_batch(problem, thetas, backend="python", threads=np.int64(2))
    assert np.isfinite(result.margins).all()
    with pytest.raises(ParameterError, match="threads"):
        cost_batch(problem, thetas, backend="python", threads=np.bool_(True))


def test_a_huge_start_count_is_refused_at_once(capsys):
    assert main(["optimize", "--starts", "10000", "--no-plot", "--quiet"]) == 2
    assert "more than 1000" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["study", "status"], ["evaluate", "--design"]])
def test_a_fifo_study_or_design_file_is_refused_without_blocking(tmp_path, capsys, argv):
    fifo = tmp_path / "f.toml"
    os.mkfifo(fifo)
    assert main([*argv, str(fifo)]) == 2
    assert "FIFO" in capsys.readouterr().err
