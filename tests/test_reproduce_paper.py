"""``scripts/reproduce_paper.py``: runs end to end; its predicted values and standard errors check out."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from casadi_codesign import Problem, load_payload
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
    out = tmp_path_factory.mktemp("paper") / "out"
    assert _module().main(["--smoke", "--out", str(out)]) == 0
    return out, json.loads((out / "results.json").read_text())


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
    module = _module()
    finding = next(f for f in data["findings"] if f["claim"].startswith("Table II A x"))
    seeds = finding["seeds"]
    assert len(set(seeds)) == len(seeds) >= 2
    sub, opt = finding["samples"]["sub"], finding["samples"]["opt"]
    # Different seeds are different noise realisations.
    assert len(set(sub)) == len(sub)
    value, se = module.paired_improvement(sub, opt)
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


def test_paired_standard_error_matches_the_spread_over_replications():
    # The delta-method standard error of the paired ratio of means must match the
    # standard deviation of the estimate over independent replications.
    module = _module()
    rng = np.random.default_rng(5)
    n, reps = 40, 2000
    estimates, ses = [], []
    for _ in range(reps):
        common = rng.normal(1.0, 0.2, n)
        sub = common + rng.normal(0.0, 0.05, n)
        opt = 0.8 * common + rng.normal(0.0, 0.05, n)
        value, se = module.paired_improvement(sub, opt)
        estimates.append(value)
        ses.append(se)
    assert np.mean(estimates) == pytest.approx(20.0, abs=0.2)
    assert np.mean(ses) == pytest.approx(np.std(estimates, ddof=1), rel=0.08)
