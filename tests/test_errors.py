"""Bad input gets the package's own exceptions with messages that name the value and the fix."""

import numpy as np
import pytest
import trimesh

from casadi_codesign import (
    GeometryError,
    InfeasibleHover,
    ParameterError,
    Payload,
    PayloadFileError,
    Problem,
    RiccatiError,
    ThrustModule,
    load_payload,
)
from casadi_codesign.cli.main import main

pytestmark = pytest.mark.wheel


def test_self_intersecting_polygon():
    with pytest.raises(GeometryError, match="not a simple polygon"):
        Payload.from_polygon([[0, 0], [1, 1], [1, 0], [0, 1]], 0.01, 1.0)


def test_degenerate_polygons():
    with pytest.raises(GeometryError, match="at least 3"):
        Payload.from_polygon([[0, 0], [1, 1]], 0.01, 1.0)
    with pytest.raises(GeometryError):
        Payload.from_polygon([[0, 0], [1, 0], [2, 0]], 0.01, 1.0)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"thickness": 0.0, "mass": 1.0}, "thickness"),
        ({"thickness": 0.01, "mass": -1.0}, "mass"),
    ],
)
def test_non_positive_payload_numbers(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        Payload.from_polygon([[0, 0], [1, 0], [1, 1]], **kwargs)


def test_non_positive_module_lengths_and_thrust_limits():
    with pytest.raises(ParameterError, match="arm_length"):
        ThrustModule(arm_length=0.0)
    with pytest.raises(ParameterError, match="rod_length"):
        ThrustModule(rod_length=-0.1)
    with pytest.raises(ParameterError, match="thrust_min < thrust_max"):
        ThrustModule(thrust_min=3.0, thrust_max=3.0)


def test_open_mesh(tmp_path):
    box = trimesh.creation.box(extents=(0.4, 0.3, 0.02))
    box.update_faces(np.arange(len(box.faces)) != 0)
    path = tmp_path / "open.stl"
    box.export(path)
    with pytest.raises(GeometryError, match="not watertight"):
        Payload.from_mesh(path, 1.0)


def test_theta_wrong_length_and_module_count(panel_problems):
    with pytest.raises(ParameterError, match="4 module"):
        panel_problems["panel-a"].evaluate([0.1, 0.2, 0.3])
    payload, _ = load_payload("panel-a")
    with pytest.raises(ParameterError, match="at least 1"):
        Problem(payload, 0)


def test_too_heavy_is_refused_before_optimizing():
    payload, _ = load_payload("panel-a")
    m = ThrustModule()
    need = int(np.ceil(5.0 * 9.81 / (4 * m.thrust_max - m.mass * 9.81)))  # net lift per module
    assert need == 7
    with pytest.raises(InfeasibleHover, match=f"no layout can hover.*at least {need} modules"):
        Problem(payload.with_mass(5.0), 4)


def test_zero_yaw_drag_names_yaw():
    payload, _ = load_payload("panel-a")
    prob = Problem(payload, 4, module=ThrustModule(yaw_drag=0.0))
    with pytest.raises(RiccatiError, match="yaw torque.*yaw-drag"):
        prob.evaluate(prob.evenly_spaced())


def test_payload_file_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[payload]\nname = "x"\nvertices = [[0,0],[1,0],[1,1]]\nthickness = 0.01\nmass = 1\ncolour = 3\n')
    with pytest.raises(PayloadFileError, match="colour"):
        load_payload(bad)
    with pytest.raises(PayloadFileError, match="needs a mass"):
        load_payload(tmp_path / "part.stl")
    with pytest.raises(PayloadFileError, match="cannot load payload"):
        load_payload("panel-z")


def test_too_small_payload_for_n_modules():
    payload, _ = load_payload("panel-b")
    with pytest.raises(ParameterError, match="too small for 12 modules"):
        Problem(payload, 12)
    with pytest.raises(ParameterError, match="clearance"):
        Problem(payload, 3, clearance=-1.0)


@pytest.mark.parametrize(
    "argv,match",
    [
        (["evaluate", "--payload", "panel-b", "--theta", "0.1,0.2"], "3 module"),
        (["evaluate", "--theta", "a,b"], "comma-separated"),
        (["optimize", "--payload", "nope.toml"], "does not exist"),
        (["optimize", "--mass", "6", "--no-plot"], "no layout can hover"),
        (["optimize", "--formulation", "simplex", "--no-plot"], "valid formulations"),
    ],
)
def test_cli_prints_one_line_and_exits_2(argv, match, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err and len(err.strip().splitlines()) <= 2


def test_callback_reraises_package_errors_with_their_type():
    from casadi_codesign import CostCallback

    payload, _ = load_payload("panel-a")
    prob = Problem(payload, 4, module=ThrustModule(yaw_drag=0.0))
    cb = CostCallback(prob)
    with pytest.raises(RiccatiError, match="yaw"):
        cb(prob.evenly_spaced())
