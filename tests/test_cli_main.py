"""The command line: optimize and evaluate write what they promise."""

import json
import subprocess
import sys

import numpy as np
import pytest

from casadi_codesign.cli.main import build_parser, main

pytestmark = pytest.mark.wheel

MATRIX_KEYS = {"A", "B", "Bd", "C", "D", "K", "S1", "S2", "Sigma_u", "ubar", "u_min", "u_max"}


def test_optimize_writes_summary_plot_and_json(tmp_path, capsys):
    out = tmp_path / "a.json"
    png = tmp_path / "a.png"
    assert (
        main(
            [
                "optimize",
                "--payload",
                "panel-b",
                "--starts",
                "2",
                "--seed",
                "1",
                "--json",
                str(out),
                "--plot",
                str(png),
                "--quiet",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "angles [deg]" in text and "margin" in text and "hover thrust" in text and str(png) in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads(out.read_text())
    for key in ("payload", "modules", "theta", "margin", "margin_qp", "h2_cost", "mass", "feasible", "matrices"):
        assert key in data
    assert set(data["matrices"]) == MATRIX_KEYS
    n_u = 4 * data["modules"]
    assert np.array(data["matrices"]["A"]).shape == (12, 12)
    assert np.array(data["matrices"]["B"]).shape == (12, n_u)
    assert np.array(data["matrices"]["K"]).shape == (n_u, 12)
    assert np.array(data["matrices"]["C"]).shape == (4 + n_u, 12)
    assert abs(data["margin_qp"] - data["margin"]) <= 1e-7 * abs(data["margin"])
    assert data["mass"] == pytest.approx(0.71 + 3 * 0.962)


def test_evaluate_matches_python_api(tmp_path, panel_problems):
    out = tmp_path / "e.json"
    theta = [1.5708, 3.4, 6.02]
    assert main(["evaluate", "--payload", "panel-b", "--theta", ",".join(map(str, theta)), "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    ev = panel_problems["panel-b"].evaluate(theta)
    assert data["margin"] == pytest.approx(ev.margin_closed_form, rel=1e-12)
    assert data["h2_cost"] == pytest.approx(ev.h2_cost, rel=1e-12)
    assert data["theta"] == theta


def test_every_command_has_help():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert {"optimize", "evaluate"} <= set(sub.choices)
    for name in sub.choices:
        r = subprocess.run(
            [sys.executable, "-m", "casadi_codesign.cli", name, "--help"], capture_output=True, text=True
        )
        assert r.returncode == 0 and "usage:" in r.stdout, name


@pytest.mark.slow
def test_codegen_writes_the_nlp_of_ipopt_closed_form(tmp_path, capsys):
    rec = tmp_path / "cg.json"
    rc = main(
        [
            "codegen",
            "--payload",
            "panel-c",
            "--formulation",
            "ipopt-closed-form",
            "--out",
            str(tmp_path),
            "--cflags=-O0",
            "--json",
            str(rec),
        ]
    )
    assert rc == 0
    data = json.loads(rec.read_text())
    assert (tmp_path / "codesign_nlp_ipopt_closed_form.c").exists()
    assert data["nlp"]["compiled"] and (tmp_path / "libcodesign_nlp_ipopt_closed_form.so").exists() == (
        data["nlp"]["library"].endswith(".so")
    )
    assert "nlp            ipopt-closed-form" in capsys.readouterr().out
