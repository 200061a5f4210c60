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


def test_printed_angles_retype_to_the_same_buildable_layout(tmp_path, capsys):
    """The degrees and radians optimize prints, given back, give the same buildable layout and margin."""
    import re

    from casadi_codesign.cli.main import main

    args = ["--payload", "panel-c", "--disturbance", "unit", "--no-plot"]
    assert (
        main(["optimize", *args, "--formulation", "nelder-mead", "--starts", "2", "--json", str(tmp_path / "o.json")])
        == 0
    )
    text = capsys.readouterr().out
    deg = re.search(r"angles \[deg\]\s+(\S+)", text).group(1)
    rad = re.search(r"angles \[rad\]\s+(\S+)", text).group(1)
    margin = float(re.search(r"margin\s+([0-9.]+) std devs at unit intensity", text).group(1))
    recorded = json.loads((tmp_path / "o.json").read_text())["margin_closed_form"]
    for option, value in (("--theta-deg", deg), ("--theta", rad)):
        out = tmp_path / f"e{option}.json"
        assert (
            main(
                [
                    "evaluate",
                    "--payload",
                    "panel-c",
                    "--disturbance",
                    "unit",
                    option,
                    value,
                    "--json",
                    str(out),
                ]
            )
            == 0
        )
        capsys.readouterr()
        data = json.loads(out.read_text())
        assert data["buildable"] is True
        assert abs(data["margin_closed_form"] - recorded) <= 1e-6 * abs(recorded)
    assert abs(margin - recorded) <= 5e-7


def test_angles_on_a_keepout_boundary_get_the_digits_they_need():
    """A layout whose rotor touches the keep-out: two decimals would retype unbuildable, so more are printed."""
    from casadi_codesign import Problem, ThrustModule, load_payload
    from casadi_codesign.angles import parse_angle_list, retypable_angles
    from casadi_codesign.cli.common import layout_angle_texts

    payload, n = load_payload("panel-c")
    problem = Problem(payload, n, module=ThrustModule(mount="ray"))
    # Module 0 moved from a clear angle towards the payload until its clearance is (nearly) zero.
    import scipy.optimize

    base = np.radians([90.0, 225.0, 325.0])  # modules 1 and 2 well inside their keep-out windows

    def clearance(a):
        th = base.copy()
        th[0] = a
        return problem.clearance_report(th).payload_clearance - 1e-9

    lo, hi = np.radians(90.0), np.radians(100.0)
    assert clearance(lo) > 0 > clearance(hi)
    theta = base.copy()
    theta[0] = scipy.optimize.brentq(clearance, lo, hi, xtol=1e-15)
    assert problem.buildable(theta)
    two = parse_angle_list(",".join(f"{a:.2f}" for a in np.degrees(theta)), "t", degrees=True)
    ev = problem.evaluate(theta)
    deg, rad = layout_angle_texts(ev)
    assert len(deg.split(",")[0].split(".")[1]) > 2 or problem.buildable(two)
    for text, degrees in ((deg, True), (rad, False)):
        again = parse_angle_list(text, "t", degrees=degrees)
        assert problem.buildable(again)
        assert abs(problem.cost(again, "python")[0] - ev.margin_closed_form) <= 1e-7 * ev.margin_closed_form
    # The function itself, on a rule that needs exactly 5 decimals.
    d, _ = retypable_angles([0.123456789], lambda th: abs(np.degrees(th[0]) - np.degrees(0.123456789)) < 1e-5)
    assert d == f"{np.degrees(0.123456789):.5f}"
