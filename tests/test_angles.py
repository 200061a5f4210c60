"""Angles typed on the command line: radians, degrees, and the unit mistakes between them."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from casadi_codesign import ParameterError, Problem, load_payload
from casadi_codesign.angles import check_radians, parse_angle_list
from casadi_codesign.cli import main


def test_degree_looking_radians_are_refused_with_the_fix(capsys):
    assert main(["evaluate", "--payload", "panel-b", "--theta", "90,195,345"]) == 2
    err = capsys.readouterr().err
    assert "write them as --theta-deg 90,195,345" in err
    # the message shows what radians would have meant, computed here independently
    assert f"{90 * 180 / math.pi:.2f}°" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert main(["simulate", "--payload", "panel-b", "--theta", "1.57,3.4,7.0", "--quiet"]) == 2
    assert "--theta-deg" in capsys.readouterr().err


def test_theta_deg_equals_theta_in_radians(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["evaluate", "--payload", "panel-b", "--theta-deg", "90,195,345", "--json", str(a)]) == 0
    rad = ",".join(repr(v * math.pi / 180) for v in (90, 195, 345))
    assert main(["evaluate", "--payload", "panel-b", "--theta", rad, "--json", str(b)]) == 0
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    np.testing.assert_allclose(da["theta"], db["theta"], rtol=1e-15)
    assert abs(da["margin"] - db["margin"]) <= 1e-12 * abs(db["margin"])
    payload, n = load_payload("panel-b")
    ref = Problem(payload, n).evaluate(np.array([90, 195, 345]) * math.pi / 180)
    assert abs(da["margin_closed_form"] - ref.margin_closed_form) <= 1e-12 * abs(ref.margin_closed_form)


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--theta", "nan,1,2"], "finite"),
        (["--theta", "1,inf,2"], "finite"),
        (["--theta-deg", "90,195,400"], "within ±360°"),
        (["--theta-deg", "90,-1e300,12"], "within ±360°"),
        (["--theta", "1,2,x"], "comma-separated radians"),
        (["--theta-deg", ","], "is empty"),
    ],
)
def test_non_finite_and_absurd_angles_are_refused(args, needle, capsys):
    assert main(["evaluate", "--payload", "panel-b", *args]) == 2
    assert needle in capsys.readouterr().err


def test_both_units_at_once_and_absurd_wind_direction_are_refused(capsys):
    assert main(["evaluate", "--payload", "panel-b", "--theta", "1,2,3", "--theta-deg", "10,20,30"]) == 2
    assert "not allowed with argument" in capsys.readouterr().err
    assert (
        main(
            [
                "simulate",
                "--payload",
                "panel-b",
                "--theta",
                "1.57,3.4,6.02",
                "--wind-speed",
                "1",
                "--wind-direction",
                "1e9",
                "--quiet",
            ]
        )
        == 2
    )
    assert "--wind-direction must lie within ±360°" in capsys.readouterr().err


def test_a_rounded_full_turn_is_accepted_but_not_more():
    np.testing.assert_array_equal(check_radians([0.0, 6.2832, -6.2832]), [0.0, 6.2832, -6.2832])
    with pytest.raises(ParameterError, match="look like degrees"):
        check_radians([6.3])
    np.testing.assert_allclose(parse_angle_list("360, -90", "--theta-deg", degrees=True), [2 * math.pi, -math.pi / 2])
