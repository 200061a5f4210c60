"""``scripts/reproduce_paper.py``, the entry point of :mod:`casadi_codesign.paper`: its options, a smoke run end to
end (every table and figure, only into ``--out``), and the predicted values and standard errors of that run checked
against scipy's CARE/Lyapunov solvers and fresh simulations."""

from __future__ import annotations

import ast
import csv
import importlib.util
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from casadi_codesign import Problem, load_payload
from casadi_codesign.paper.statistics import paired_improvement
from casadi_codesign.simulation import ClosedLoop, scenario_options

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "reproduce_paper.py"
STATE_INDEX = {"x": 0, "y": 1, "z": 2, "roll": 6, "pitch": 7, "yaw": 8}


def _module():
    spec = importlib.util.spec_from_file_location("reproduce_paper", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """A ``--smoke`` run from an empty working folder, into a sibling folder ``out``."""
    base = tmp_path_factory.mktemp("paper")
    cwd = base / "cwd"
    cwd.mkdir()
    out = base / "out"
    here = os.getcwd()
    os.chdir(cwd)
    try:
        assert _module().main(["--smoke", "--out", str(out)]) == 0
    finally:
        os.chdir(here)
    return out, json.loads((out / "results.json").read_text())


def test_help_lists_every_option_and_exits_cleanly(tmp_path):
    run = subprocess.run(
        [sys.executable, str(SCRIPT), "--help"], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert run.returncode == 0, run.stderr
    for option in (
        "--out",
        "--quick",
        "--smoke",
        "--starts",
        "--seed",
        "--max-evaluations",
        "--runs",
        "--hover-duration",
        "--hinf-runs",
        "--hinf-duration",
    ):
        assert option in run.stdout, option
    # The description is the first line of the script's docstring.
    first = ast.get_docstring(ast.parse(SCRIPT.read_text())).splitlines()[0]
    assert " ".join(first.split()) in " ".join(run.stdout.split())
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv", [["--runs", "0"], ["--starts", "-1"], ["--hover-duration", "nan"]])
def test_bad_options_are_refused_with_argparse_status(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        _module().parse(argv)
    assert exc.value.code == 2
    assert argv[0] in capsys.readouterr().err


def test_the_script_is_a_thin_entry_point():
    """The experiments live in the package: the script is short and defines only its entry points."""
    tree = ast.parse(SCRIPT.read_text())
    assert len(SCRIPT.read_text().splitlines()) < 150
    defined = {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    assert defined == {"parse", "main"}
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert "casadi_codesign.paper" in imported


def test_smoke_writes_its_files_into_out_and_nowhere_else(smoke):
    out, _ = smoke
    base = out.parent
    assert sorted(p.name for p in base.iterdir()) == ["cwd", "out"]
    assert list((base / "cwd").iterdir()) == [], "the run wrote into the working folder"
    report = (out / "report.md").read_text()
    figures = set(re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report))
    tables = set(re.findall(r"\(`([\w-]+\.csv)`\)", report))
    assert len(figures) >= 10 and len(tables) >= 20
    # Exactly what the report refers to, plus the report and its data: no temporary or stray files.
    assert {p.name for p in out.iterdir()} == figures | tables | {"report.md", "results.json"}


def test_smoke_writes_every_table_and_figure(smoke):
    out, _ = smoke
    tables = [
        "designs",
        "table2_hover",
        "table3_wind",
        "wind_offset",
        "saturation",
        "sensitivity",
        "step",
        "added_mass",
        "circle",
        "hinf",
        "hinf_reduction",
        "validation",
        "saturation_long",
        "calibration_fit",
        "calibration_prediction",
        "identified_suboptimal",
        "calibration_wind_fit",
        "calibration_wind_prediction",
        "hinf_own_weights",
        "lags",
    ]
    for name in tables:
        rows = list(csv.reader((out / f"{name}.csv").open()))
        assert len(rows) >= 2, name
    for fig in [
        "layouts",
        "hover_panel-a",
        "wind_panel-b",
        "step_panel-a",
        "added_mass_panel-a",
        "added_mass_panel-b",
        "circle_panel-c",
        "covariance",
        "sensitivity",
        "hinf",
    ]:
        assert (out / f"{fig}.png").stat().st_size > 1000, fig
    report = (out / "report.md").read_text()
    assert report.splitlines()[0].startswith("**SMOKE RUN: these numbers are not for comparison**")
    for title in (
        "## Findings",
        "Table II",
        "Table III",
        "Sensitivity",
        "Reference step",
        "Added mass",
        "Circle",
        "H2 vs H∞",
        "Validation",
    ):
        assert title in report
    # The findings table is in the report, one line per finding.
    _, data = smoke
    assert report.count("\n| ") >= len(data["findings"])


def test_quick_says_on_its_first_line_that_it_is_not_for_comparison():
    module = _module()
    assert module.first_line(module.parse(["--quick"])).startswith("**QUICK RUN: these numbers are not for comparison")
    assert module.first_line(module.parse([])) == ""


def _lqr_covariance(ev):
    """S2 of a layout from its A, B, B_d with scipy's CARE and Lyapunov solvers (not the package's)."""
    prob = ev.problem
    C, D = prob.weights.C(prob.n_inputs), prob.weights.D(prob.n_inputs)
    Q, R = C.T @ C, D.T @ D
    X = scipy.linalg.solve_continuous_are(ev.A, ev.B, Q, R)
    K = np.linalg.solve(R, ev.B.T @ X)
    return scipy.linalg.solve_continuous_lyapunov(ev.A - ev.B @ K, -ev.Bd @ ev.Bd.T)


def test_predicted_improvements_equal_the_s2_recomputed_from_the_layouts(smoke):
    _, data = smoke
    layouts = data["layouts"]
    checked = 0
    for finding in data["findings"]:
        claim = finding["claim"]
        if not claim.startswith("Table II "):
            continue
        _, panel_letter, channel = claim.split(":")[0].split()[1:]
        panel = f"panel-{panel_letter.lower()}"
        lay = layouts[panel]
        payload, n = load_payload(panel)
        problem = Problem(payload, len(lay["optimal"]), disturbance=lay["disturbance"])
        s2_opt = _lqr_covariance(problem.evaluate(lay["optimal"]))
        s2_sub = _lqr_covariance(problem.evaluate(lay["suboptimal"]))
        i = STATE_INDEX[channel]
        expected = 100 * (1 - math.sqrt(s2_opt[i, i] / s2_sub[i, i]))
        assert finding["predicted"] == pytest.approx(expected, rel=1e-6, abs=1e-6), claim
        checked += 1
    assert checked == 12
    # Sensitivity rows carry their layouts and reading: recompute one of each panel.
    for panel in ("panel-a", "panel-b"):
        row = next(r for r in data["sensitivity"] if r["panel"] == panel)
        payload, n = load_payload(panel)
        problem = Problem(payload, n, disturbance=row["disturbance"])
        s2_opt = _lqr_covariance(problem.evaluate(row["optimal_theta"]))
        s2_sub = _lqr_covariance(problem.evaluate(row["suboptimal_theta"]))
        for channel, value in row["predicted"].items():
            i = STATE_INDEX[channel]
            assert value == pytest.approx(100 * (1 - math.sqrt(s2_opt[i, i] / s2_sub[i, i])), rel=1e-6, abs=1e-6)


def test_standard_errors_come_from_independent_seeds(smoke):
    _, data = smoke
    finding = next(f for f in data["findings"] if f["claim"].startswith("Table II A x"))
    seeds = finding["seeds"]
    assert len(set(seeds)) == len(seeds) >= 2
    sub, opt = finding["samples"]["sub"], finding["samples"]["opt"]
    # Different seeds are different noise realisations.
    assert len(set(sub)) == len(sub)
    value, se = paired_improvement(sub, opt)
    assert finding["simulated"] == pytest.approx(value, rel=1e-12) and finding["stderr"] == pytest.approx(se, rel=1e-12)
    # The stored per-seed value is what a fresh run with that seed gives.
    lay = data["layouts"]["panel-a"]
    payload, n = load_payload("panel-a")
    ev = Problem(payload, n, disturbance=lay["disturbance"]).evaluate(lay["suboptimal"])
    settings = data["settings"]
    run = ClosedLoop(ev).run(
        scenario_options(
            "hover",
            ev,
            duration=settings["hover_duration"],
            seed=seeds[-1],
            noise_intensity=settings["nominal_intensity"][lay["disturbance"]],
        )
    )
    assert run.rmse()["x"] == pytest.approx(sub[-1], rel=1e-9)


def _own_contributions(ev) -> np.ndarray:
    """Variance of each axis (rows: x, y, z, yaw, pitch, roll) per disturbance column of B_d at unit intensity,
    from scipy's CARE and Lyapunov solvers."""
    prob = ev.problem
    C, D = prob.weights.C(prob.n_inputs), prob.weights.D(prob.n_inputs)
    Q, R = C.T @ C, D.T @ D
    X = scipy.linalg.solve_continuous_are(ev.A, ev.B, Q, R)
    Af = ev.A - ev.B @ np.linalg.solve(R, ev.B.T @ X)
    rows = [STATE_INDEX[c] for c in ("x", "y", "z", "yaw", "pitch", "roll")]
    out = np.zeros((6, 6))
    for j in range(6):
        S = scipy.linalg.solve_continuous_lyapunov(Af, -np.outer(ev.Bd[:, j], ev.Bd[:, j]))
        out[:, j] = np.diag(S)[rows]
    return out


def test_calibration_is_recomputed_by_an_independent_nnls(smoke):
    """results.json's fitted intensities: scipy.optimize.nnls on the exported S2 contributions (relative rows),
    and the contributions themselves from the layouts' matrices."""
    import scipy.optimize

    _, data = smoke
    cal = data["calibration"]
    axes, disturbances = cal["rows"], cal["columns"]
    assert axes == ["x", "y", "z", "yaw", "pitch", "roll"] and disturbances == ["fx", "fy", "fz", "tx", "ty", "tz"]
    contributions = {n: {k: np.array(v) for k, v in cal["contributions"][n].items()} for n in ("panel-a", "panel-b")}
    paper_opt = {n: np.array([cal["paper_optimal"][n][c] for c in axes]) for n in ("panel-a", "panel-b")}
    for name in ("panel-a", "panel-b"):
        entry = cal[name]
        assert set(entry) >= {"intensity", "residuals", "predicted_suboptimal", "paper_suboptimal"}
        C, r = contributions[name]["opt"], paper_opt[name]
        w, _ = scipy.optimize.nnls(C / r[:, None] ** 2, np.ones(6))
        got = np.array([entry["intensity"][d] for d in disturbances])
        assert np.allclose(got, w, rtol=1e-9, atol=1e-12), name
        assert np.all(got >= 0)
        pred_opt = np.sqrt(C @ w)
        for i, c in enumerate(axes):
            assert entry["residuals"][c] == pytest.approx(pred_opt[i] / r[i] - 1, rel=1e-9, abs=1e-12)
        pred_sub = np.sqrt(contributions[name]["sub"] @ w)
        assert [entry["predicted_suboptimal"][c] for c in axes] == pytest.approx(pred_sub, rel=1e-9)
        assert entry["paper_suboptimal"]["x"] == {"panel-a": 0.284, "panel-b": 0.320}[name]
        # The exported contributions are those of the layouts (recomputed with scipy from the matrices).
        payload, n = load_payload(name)
        problem = Problem(payload, n, disturbance="physical")
        lay = data["layouts"][name]
        opt_ev = problem.evaluate(lay["optimal"])
        assert np.allclose(_own_contributions(opt_ev), C, rtol=1e-6, atol=1e-14)
        sub_theta = np.radians(cal["suboptimal_theta_deg"][name])
        assert np.allclose(
            _own_contributions(problem.evaluate(sub_theta)), contributions[name]["sub"], rtol=1e-6, atol=1e-14
        )
    # Jointly, with the floors: 12 rows, the floors' columns ones on position (x, y, z) or attitude rows.
    floor = np.array([[1.0, 0.0] if c in ("x", "y", "z") else [0.0, 1.0] for c in axes])
    M = np.vstack(
        [np.hstack([contributions[n]["opt"], floor]) / paper_opt[n][:, None] ** 2 for n in ("panel-a", "panel-b")]
    )
    x, _ = scipy.optimize.nnls(M, np.ones(12))
    joint = cal["joint_with_floor"]
    assert [joint["intensity"][d] for d in disturbances] + list(joint["floor"].values()) == pytest.approx(
        x, rel=1e-9, abs=1e-12
    )


def test_identified_suboptimal_layouts_are_exported_with_their_fit(smoke):
    _, data = smoke
    ident = data["identified_suboptimal"]
    intensity = data["calibration"]
    for name in ("panel-a", "panel-b"):
        found = ident[name]
        best, rule = found["best"], found["rule"]
        assert best["buildable"] and best["score"] <= rule["score"] + 1e-12
        paper_sub = np.array([intensity[name]["paper_suboptimal"][c] for c in ("x", "y", "z", "yaw", "pitch", "roll")])
        payload, n = load_payload(name)
        ev = Problem(payload, n, disturbance="physical").evaluate(np.radians(best["theta_deg"]))
        w = np.array(list(intensity[name]["intensity"].values()))
        pred = np.sqrt(_own_contributions(ev) @ w)
        assert np.sqrt(np.mean(np.log(pred / paper_sub) ** 2)) == pytest.approx(best["score"], rel=1e-6)
        # Its score at the isotropic intensity the layouts are flown at, recomputed.
        w_flown = np.full(6, found["flight_intensity"])
        pred_flown = np.sqrt(_own_contributions(ev) @ w_flown)
        assert np.sqrt(np.mean(np.log(pred_flown / paper_sub) ** 2)) == pytest.approx(
            best["score_at_flight_intensity"], rel=1e-6
        )
        # Used as the sub-optimal layout exactly when clearly better at both intensities, and then it is flown.
        clearly = best["score"] < 0.75 * rule["score"] and (
            best["score_at_flight_intensity"] < 0.75 * rule["score_at_flight_intensity"]
        )
        assert found["used"] == clearly
        flown = np.degrees(data["layouts"][name]["suboptimal"]) % 360
        if found["used"]:
            assert np.allclose(np.sort(flown), np.sort(np.asarray(best["theta_deg"]) % 360), atol=1e-9)
    # Panel B's is mirror-symmetric about the notch axis, as the paper says.
    axis, a, b = ident["panel-b"]["best"]["theta_deg"]
    assert axis in (90.0, 270.0) and (a - axis) % 360 == pytest.approx((axis - b) % 360)


def test_the_report_opens_with_the_verdict_counts_and_the_lags_rerun(smoke):
    out, data = smoke
    lines = (out / "report.md").read_text().splitlines()
    counts = {}
    for f in data["findings"]:
        counts[f["verdict"]] = counts.get(f["verdict"], 0) + 1
    opening = lines[4]
    assert opening.startswith(f"**Verdicts of the {len(data['findings'])} claims:**")
    for verdict in ("agrees", "agrees in direction only", "disagrees", "not testable as specified", "beyond the model"):
        assert f"{verdict} {counts.get(verdict, 0)}" in opening
    assert set(counts) <= {
        "agrees",
        "agrees in direction only",
        "disagrees",
        "not testable as specified",
        "beyond the model",
    }
    lags = data["lags"]
    assert len(lags["rows"]) == 2 * 6
    assert lags["changed"] == [r for r in lags["rows"] if r["without_lags"] not in (r["with_lags"], "—")]
    assert f"{len(lags['changed'])} verdict(s) change" in opening
