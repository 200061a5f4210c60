"""Experiments of ``casadi_codesign.paper`` on the ``--smoke`` layouts: the numbers their tables print, checked
against scipy's CARE/Lyapunov solvers, the linear model's step response and fresh simulations."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from casadi_codesign.control.hinf import hinf_design_gain, hinf_state_feedback
from casadi_codesign.paper.cases import CHANNELS, MAIN, READINGS, STATE_INDEX
from casadi_codesign.paper.findings import Findings
from casadi_codesign.paper.hinf_comparison import (
    HINF_FACTORS,
    OWN_WEIGHTS,
    gamma_closed_form,
    hinf_experiment,
    own_weights,
)
from casadi_codesign.paper.layouts import CORNERS, EVEN_C, MIDPOINTS, choose_layouts
from casadi_codesign.paper.options import parse
from casadi_codesign.paper.report import Report
from casadi_codesign.paper.step import step_experiment
from casadi_codesign.simulation import ClosedLoop, nominal_intensity, scenario_options


@pytest.fixture(scope="module")
def setting(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper-experiments")
    args = parse(["--smoke", "--out", str(out)])
    lays = {reading: choose_layouts(args, reading) for reading in READINGS}
    return args, lays, out


def _rows(path) -> list[dict]:
    return list(csv.DictReader(path.open()))


def _mean(cell: str) -> float:
    """The value of a ``value ± se`` cell."""
    return float(cell.split(" ± ")[0])


def _lqr_S2(ev) -> np.ndarray:
    """S2 of a layout's H2 loop at unit intensity, from scipy's CARE and Lyapunov solvers (not the package's)."""
    prob = ev.problem
    C, D = prob.weights.C(prob.n_inputs), prob.weights.D(prob.n_inputs)
    Q, R = C.T @ C, D.T @ D
    X = scipy.linalg.solve_continuous_are(ev.A, ev.B, Q, R)
    K = np.linalg.solve(R, ev.B.T @ X)
    return scipy.linalg.solve_continuous_lyapunov(ev.A - ev.B @ K, -ev.Bd @ ev.Bd.T)


def test_layouts_follow_their_rules(setting):
    _, lays, _ = setting
    for reading in READINGS:
        lay = lays[reading]
        for name, entry in lay.items():
            assert entry["candidate_build"][entry["sub_label"]]["buildable"], (reading, name)
            # The optimum is no worse than the layout it is compared with.
            assert entry["opt"].margin_closed_form >= entry["sub"].margin_closed_form - 1e-9, (reading, name)
        # Panel A: of corners and edge midpoints (evaluated afresh), the one with the smaller margin.
        problem = lay["panel-a"]["problem"]
        margins = {
            label: problem.evaluate(np.radians(deg)).margin_closed_form
            for label, deg in (("corners", CORNERS), ("edge midpoints", MIDPOINTS))
        }
        assert lay["panel-a"]["sub_label"] == min(margins, key=margins.get)
        # Panel B: one module on the notch axis, the other two mirrored about it.
        axis, a, b = np.degrees(lay["panel-b"]["sub"].theta) % 360
        assert min(abs(axis - 90), abs(axis - 270)) < 1e-9
        assert (a - axis) % 360 == pytest.approx((axis - b) % 360)
        # Panel C: evenly spaced from 45°, each module moved by a few degrees at most.
        moved = np.degrees(lay["panel-c"]["sub"].theta)
        assert np.max(np.abs((moved - np.asarray(EVEN_C) + 180) % 360 - 180)) <= 20


def test_hinf_table_prints_the_lyapunov_prediction_and_rmse_near_it(setting):
    args, lays, out = setting
    args.hinf_runs, args.hinf_duration = 4, 40.0
    findings = Findings()
    recs = hinf_experiment(args, Report(out), lays, findings)
    rows = {r["controller"]: r for r in _rows(out / "hinf.csv")}
    ev = lays[MAIN]["panel-b"]["opt"]
    W = nominal_intensity(MAIN)
    # Predicted RMS: sqrt(W S2) of each closed loop, S2 from scipy (H∞ gains: scipy's Lyapunov on A − B K).
    expected = {"H2 (LQR)": np.sqrt(W * np.diag(_lqr_S2(ev)))}
    for factor in HINF_FACTORS:
        K = hinf_design_gain(ev, factor)[1].K
        S = scipy.linalg.solve_continuous_lyapunov(ev.A - ev.B @ K, -W * ev.Bd @ ev.Bd.T)
        expected[f"H∞ {factor:g} γ*"] = np.sqrt(np.diag(S))
    Q, R = own_weights(ev)
    K = hinf_state_feedback(ev.A, ev.B, ev.Bd, Q, R, gamma=OWN_WEIGHTS["factor"] * own_gamma(ev, Q, R)).K
    S = scipy.linalg.solve_continuous_lyapunov(ev.A - ev.B @ K, -W * ev.Bd @ ev.Bd.T)
    expected["H∞ own weights"] = np.sqrt(np.diag(S))
    assert set(rows) == set(expected)
    for label, rms in expected.items():
        for c in CHANNELS:
            assert float(rows[label][f"pred. {c}"]) == pytest.approx(rms[STATE_INDEX[c]], abs=6e-5), (label, c)
    # The H2 loop rarely saturates: its simulated RMSE (4 seeds of 40 s from hover) is near the prediction.
    h2 = rows["H2 (LQR)"]
    assert h2["diverged"] == "0/4"
    for c in CHANNELS:
        assert _mean(h2[f"RMSE {c}"]) == pytest.approx(expected["H2 (LQR)"][STATE_INDEX[c]], rel=0.25), c
    # The printed RMSE is the mean over the seeds, and a seed's value is what a fresh run with that seed gives.
    x = [v["x"] for v in recs["H2 (LQR)"]["rmse"]]
    assert _mean(h2["RMSE x"]) == pytest.approx(np.mean(x), rel=2e-3)
    run = ClosedLoop(ev).run(scenario_options("hover", ev, duration=args.hinf_duration, seed=2, noise_intensity=W))
    assert run.rmse()["x"] == pytest.approx(x[2], rel=1e-9)
    # The finding of the 1.5 γ* gain: the least per-axis reduction 100 (1 − mean(H2)/mean(H∞)).
    label = f"H∞ {HINF_FACTORS[-1]:g} γ*"
    finding = next(f for f in findings.rows if f"({label}," in f["claim"])
    reductions = [
        100 * (1 - np.mean([v[c] for v in recs["H2 (LQR)"]["rmse"]]) / np.mean([v[c] for v in recs[label]["rmse"]]))
        for c in CHANNELS
    ]
    assert finding["simulated"] == pytest.approx(min(reductions), rel=1e-9)
    # The paper gives neither weights nor γ: every H∞ claim is "not testable as specified", γ* stated.
    hinf_findings = [f for f in findings.rows if f["claim"].startswith("H2 vs H∞")]
    assert len(hinf_findings) == len(HINF_FACTORS)
    assert all(f["verdict"] == "not testable as specified" for f in hinf_findings)
    assert all(f"{gamma_closed_form(ev.problem):.6g}" in f["reason"] for f in hinf_findings)
    # H2 cost tr((Q + KᵀRK) S2) at unit intensity: the LQR's is its J*, the least of every gain's.
    prob = ev.problem
    C, D = prob.weights.C(prob.n_inputs), prob.weights.D(prob.n_inputs)
    S2 = _lqr_S2(ev)
    assert float(rows["H2 (LQR)"]["H2 cost"]) == pytest.approx(
        np.trace((C.T @ C + ev.K.T @ D.T @ D @ ev.K) @ S2), rel=1e-3
    )
    assert all(float(r["H2 cost"]) >= float(rows["H2 (LQR)"]["H2 cost"]) for r in rows.values())


def own_gamma(ev, Q, R) -> float:
    """The least γ of the own-weights H∞ problem, by bisection on the Hamiltonian's imaginary-axis eigenvalues
    of the closed loop of each trial (scipy only): the smallest γ for which a stabilising solution exists."""
    from casadi_codesign.control.hinf import hinf_riccati

    lo, hi = 1.0, 1000.0
    for _ in range(60):
        mid = np.sqrt(lo * hi)
        X, _ = hinf_riccati(ev.A, ev.B, ev.Bd, Q, R, mid)
        lo, hi = (lo, mid) if X is not None else (mid, hi)
    return hi


def test_gamma_star_is_the_cost_of_cancelling_the_yaw_torque(setting):
    """γ* = 1/(κ√(4N)) with the LQR's weights, on both panels' optima: the package's γ-iteration finds it."""
    _, lays, _ = setting
    for name in ("panel-a", "panel-b"):
        ev = lays[MAIN][name]["opt"]
        prob = ev.problem
        closed = 1.0 / (prob.module.yaw_drag * np.sqrt(4 * prob.n_modules))
        assert gamma_closed_form(prob) == pytest.approx(closed, rel=1e-12)
        best, _ = hinf_design_gain(ev, 1.0, rtol=1e-7)
        assert best.gamma == pytest.approx(closed, rel=1e-5), name
        assert best.gamma >= closed * (1 - 1e-9), name  # no γ below the yaw bound is feasible
    assert 1.0 / (0.016 * np.sqrt(12)) == pytest.approx(18.0422, rel=1e-4)


def test_step_table_prints_the_overshoot_of_the_linear_model(setting):
    args, lays, out = setting
    args.step_duration = 10.0
    findings = Findings()
    step_experiment(args, Report(out), lays, findings)
    rows = _rows(out / "step.csv")
    assert len(rows) == len(READINGS) * 2 * 2
    overshoot = {}
    for row in rows:
        if row["controller"] != "lqr":
            continue
        # The linear closed loop's response of x to a 1 m step of the x reference (scipy, continuous time).
        ev = lays[row["reading"]]["panel-a"][row["layout"]]
        t = np.linspace(0.0, args.step_duration - 1.0, 4001)
        loop = scipy.signal.StateSpace(ev.A - ev.B @ ev.K, (ev.B @ ev.K[:, 0])[:, None], np.eye(12)[:1], 0.0)
        _, y, _ = scipy.signal.lsim(loop, np.ones_like(t), t)
        linear = 100 * (np.max(y) - 1.0)
        printed = float(row["overshoot [%]"])
        assert printed == pytest.approx(linear, abs=0.5), row
        assert row["status"] == "ok"
        overshoot[(row["reading"], row["layout"])] = printed
    finding = next(f for f in findings.rows if f["claim"].startswith("Step A (LQR): the optimal has less overshoot"))
    assert finding["simulated"] == pytest.approx(overshoot[(MAIN, "sub")] - overshoot[(MAIN, "opt")], abs=1e-9)
    assert finding["unit_reading"][0] == pytest.approx(overshoot[("unit", "sub")] - overshoot[("unit", "opt")])
