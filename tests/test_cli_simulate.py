"""``casadi-codesign simulate``: JSON keys, seeded reproducibility, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg

from casadi_codesign import Problem, load_payload
from casadi_codesign.cli.common import parse_theta
from casadi_codesign.cli.main import main
from casadi_codesign.simulation import nominal_intensity

THETA_A = "0,1.5707963,3.1415927,4.712389"


def _run(tmp_path, name, *extra):
    path = tmp_path / f"{name}.json"
    code = main(["simulate", "--payload", "panel-a", "--theta", THETA_A, "--quiet", "--json", str(path), *extra])
    assert code == 0
    return json.loads(path.read_text())


def test_hover_json_keys_and_reproducibility(tmp_path, capsys):
    a = _run(tmp_path, "a", "--duration", "8", "--seed", "3", "--burn-in", "2")
    b = _run(tmp_path, "b", "--duration", "8", "--seed", "3", "--burn-in", "2")
    c = _run(tmp_path, "c", "--duration", "8", "--seed", "4", "--burn-in", "2")
    for key in (
        "status",
        "rmse",
        "saturation_fraction",
        "min_mahalanobis",
        "empirical_covariance",
        "predicted_covariance",
    ):
        assert key in a
    assert set(a["rmse"]) == {"x", "y", "z", "roll", "pitch", "yaw"}
    assert np.asarray(a["empirical_covariance"]).shape == (12, 12)
    assert np.asarray(a["predicted_covariance"]).shape == (12, 12)
    assert a == b
    assert a["rmse"] != c["rmse"]
    # The predicted covariance is the Lyapunov solution at the run's intensity (checked with scipy directly).
    payload, n = load_payload("panel-a")
    ev = Problem(payload, n).evaluate(parse_theta(THETA_A))
    assert a["noise_intensity"] == nominal_intensity("physical")  # the default model's nominal intensity
    ref = scipy.linalg.solve_continuous_lyapunov(ev.A - ev.B @ ev.K, -a["noise_intensity"] * ev.Bd @ ev.Bd.T)
    pred = np.asarray(a["predicted_covariance"])
    assert np.linalg.norm(pred - ref) <= 1e-9 * np.linalg.norm(ref)
    assert a["status"] == "ok"
    out = capsys.readouterr().out
    assert "RMSE" in out and "saturation" in out


@pytest.mark.parametrize("scenario,key", [("step", "step"), ("added-mass", "added_mass"), ("circle", "tracking")])
def test_scenarios_write_their_metrics(tmp_path, scenario, key):
    rec = _run(tmp_path, scenario, "--scenario", scenario, "--duration", "4", "--noise-intensity", "0")
    assert rec["scenario"] == scenario and key in rec and rec["status"] == "ok"
    assert "empirical_covariance" not in rec


def test_wind_hinf_and_csv_plot(tmp_path):
    csv = tmp_path / "run.csv"
    png = tmp_path / "run.png"
    rec = _run(
        tmp_path,
        "w",
        "--scenario",
        "wind",
        "--duration",
        "3",
        "--controller",
        "hinf",
        "--csv",
        str(csv),
        "--plot",
        str(png),
        "--burn-in",
        "1",
    )
    assert rec["controller"] == "hinf" and rec["hinf"]["gamma_used"] > rec["hinf"]["gamma_least"]
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert data.shape == (600, 1 + 12 + 12 + 16 + 16 + 1)
    assert png.stat().st_size > 1000


def test_bad_input_exits_2(capsys):
    assert main(["simulate", "--payload", "panel-a", "--theta", "0,1", "--quiet"]) == 2
    assert "theta" in capsys.readouterr().err
    assert main(["simulate", "--payload", "panel-a", "--theta", THETA_A, "--noise-intensity", "-1", "--quiet"]) == 2
    assert "noise intensity" in capsys.readouterr().err


def test_lqi_controller_reports_its_weight_and_the_steady_offset(tmp_path):
    rec = _run(
        tmp_path, "lqi", "--scenario", "wind", "--duration", "3", "--controller", "lqi", "--integral-weight", "0.7"
    )
    assert rec["controller"] == "lqi" and rec["lqi"]["integral_weight"] == 0.7
    assert rec["lqi"]["integrated_states"] == ["x", "y", "z", "yaw"]
    assert len(rec["steady_offset_xyz"]) == 3
    assert rec["steady_offset"] == pytest.approx(np.linalg.norm(rec["steady_offset_xyz"]), rel=1e-12)
    assert set(rec["rmse_about_mean"]) == set(rec["rmse"])
    code = main(["simulate", "--payload", "panel-a", "--theta", THETA_A, "--integral-weight", "0.7", "--quiet"])
    assert code == 2


def test_an_absurd_duration_is_one_line(capsys):
    assert main(["simulate", "--theta-deg", "45,135,225,315", "--duration", "1e308", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "controller steps" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("intensity, before", [("1e12", False), ("1e3", True)])
def test_a_diverged_run_reports_no_zero_metrics(tmp_path, capsys, intensity, before):
    out = tmp_path / "d.json"
    assert (
        main(
            [
                "simulate",
                "--theta-deg",
                "45,135,225,315",
                "--noise-intensity",
                intensity,
                "--duration",
                "5",
                "--quiet",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "RMSE           x 0.0000" not in text and "saturation     0.00 %" not in text
    assert "metrics        none: the run diverged" in text
    d = json.loads(out.read_text())
    assert d["status"] == "diverged"
    assert set(d["rmse"].values()) == {None}
    assert d["saturation_fraction"] is None and d["max_abs_attitude_deg"] is None and d["rmse_about_mean"] is None
    if before:
        b = d["before_divergence"]
        assert b["samples"] >= 2 and b["until"] == d["diverged_at"] and b["max_abs_attitude_deg"] > 0
        assert all(v > 0 for v in b["rmse"].values())
    else:
        assert d["before_divergence"] is None
