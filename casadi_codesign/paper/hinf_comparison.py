r"""H2 against H∞ on panel B's optimal layout: hover RMSE of the LQR gain and of H∞ gains near γ*.

The paper gives neither the H∞ weights nor γ, so its "at least 50 % lower" is not testable as specified.
With the package's choice (the LQR's Q, R and B_d) the least γ has a closed form, γ* = r/(κ√(4N)) (r the
input weight, κ the rotors' torque-to-thrust ratio): a constant yaw torque τ_z must be cancelled by rotor
thrusts, which costs at least ‖u‖ = |τ_z|/(κ√(4N)); every H∞ gain is then a yaw-only redesign.  Reported
beside the RMSE: the H2 cost tr((Q + KᵀRK) S2) at unit intensity (the LQR's objective) and the input RMS;
and a variant with performance weights of its own (:data:`OWN_WEIGHTS`: position and attitude weighted
tightly enough that they, not the yaw torque, set γ*), with the LQR of the same weights beside it.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import scipy.linalg

from ..control.hinf import hinf_design_gain, hinf_state_feedback
from ..control.lqr import lqr
from ..simulation import ClosedLoop
from .cases import CHANNELS, MAIN, STATE_INDEX
from .figures import hinf_figure
from .flights import channel_values, fly, nominal_intensity
from .report import pm
from .statistics import mean_se, paired_improvement

__all__ = ["HINF_FACTORS", "OWN_WEIGHTS", "gamma_closed_form", "h2_cost", "hinf_experiment", "own_weights"]

#: The H∞ gains flown, as multiples of the least γ.
HINF_FACTORS = (1.01, 1.1, 1.5)
#: The H∞ variant's own performance weights: position (m) and attitude (rad) deviations weighted as 1/σ²
#: (Bryson's rule), the inputs as in the LQR; flown at 1.1 γ*.
OWN_WEIGHTS = {"position": 0.01, "attitude": 0.001, "factor": 1.1}
_NOT_SPECIFIED = (
    "not testable as specified",
    "the paper gives neither the H∞ weights nor γ; with the LQR's weights γ* = 1/(κ√(4N)) = {g:.6g} (the cost "
    "of cancelling the yaw torque), so this H∞ gain only redesigns yaw; H2 cost {j:.4g} against the LQR's {j0:.4g}",
)


def gamma_closed_form(problem) -> float:
    """γ* = r/(κ√(4N)) of the LQR's weights (r the input weight, κ the yaw drag ratio, m)."""
    return float(problem.weights.input / (problem.module.yaw_drag * math.sqrt(problem.n_inputs)))


def h2_cost(ev, K, Q=None, R=None) -> float:
    """tr((Q + KᵀRK) S2) at unit intensity: the H2 cost of gain ``K`` (the LQR's weights by default)."""
    prob = ev.problem
    if Q is None:
        C, D = prob.weights.C(prob.n_inputs), prob.weights.D(prob.n_inputs)
        Q, R = C.T @ C, D.T @ D
    S = scipy.linalg.solve_continuous_lyapunov(ev.A - ev.B @ K, -ev.Bd @ ev.Bd.T)
    return float(np.trace((Q + K.T @ R @ K) @ S))


def _input_rms(ev, K, W) -> float:
    S = scipy.linalg.solve_continuous_lyapunov(ev.A - ev.B @ K, -W * ev.Bd @ ev.Bd.T)
    return float(np.sqrt(np.mean(np.diag(K @ S @ K.T))))


def own_weights(ev) -> tuple[np.ndarray, np.ndarray]:
    """``(Q, R)`` of :data:`OWN_WEIGHTS`."""
    q = np.zeros(12)
    q[[0, 1, 2]] = 1.0 / OWN_WEIGHTS["position"] ** 2
    q[[6, 7, 8]] = 1.0 / OWN_WEIGHTS["attitude"] ** 2
    prob = ev.problem
    D = prob.weights.D(prob.n_inputs)
    return np.diag(q), D.T @ D


def _diverged(rec) -> int:
    return sum(s != "ok" for s in rec["status"])


def _fly_controllers(args, ev, controllers, W):
    """Hover records and table rows of each controller."""
    recs, rows = {}, []
    for label, sol, factor in controllers:
        loop = ClosedLoop(ev) if sol is None else ClosedLoop(ev, sol.K, "hinf")
        rec = fly(loop, ev, "hover", range(args.hinf_runs), args.hinf_duration, noise_intensity=W)
        recs[label] = rec
        pred = np.sqrt(np.diag(loop.predicted_covariance(W)))
        sat, sat_se = mean_se(rec["saturation"])
        rows.append(
            [label, factor, f"{_diverged(rec)}/{len(rec['status'])}"]
            + [pm(*mean_se(channel_values(rec, c)), 3) for c in CHANNELS]
            + [round(float(pred[STATE_INDEX[c]]), 4) for c in CHANNELS]
            + [round(h2_cost(ev, loop.K), 1), round(_input_rms(ev, loop.K, W), 4)]
            + [pm(sat, sat_se, 3), round(float(np.linalg.norm(loop.K, 2)), 1)]
        )
    return recs, rows


def _finding(findings, label, rec, h2, red, seeds, gamma, costs) -> None:
    """The paper's 'H2 RMSE at least 50 % lower' for one H∞ gain: not testable as specified."""
    sat = mean_se(rec["saturation"])[0]
    valid = [d for d, _ in red if d is not None]
    worst = min(valid) if valid else None
    wi = [d for d, _ in red].index(worst) if worst is not None else 0
    v, why = _NOT_SPECIFIED
    findings.add(
        f"H2 vs H∞ ({label}, panel B optimal): H2 RMSE at least 50 % lower on every axis "
        f"(smallest reduction: {CHANNELS[wi]}; H∞ saturated {sat:.1%} of steps, "
        f"{_diverged(rec)} of {len(rec['status'])} H∞ runs diverged, H2 {_diverged(h2)})",
        "≥ 50 %",
        None,
        worst,
        None if worst is None else red[wi][1],
        (v, why.format(g=gamma, j=costs[label], j0=costs["H2 (LQR)"])),
        " %",
        samples={"hinf": channel_values(rec, CHANNELS[wi]), "h2": channel_values(h2, CHANNELS[wi])},
        seeds=seeds,
    )


def _own_weights_rows(ev, W) -> tuple[list, dict]:
    """The H∞ variant with its own weights, and the LQR of the same weights: predicted RMS, costs, inputs."""
    Q, R = own_weights(ev)
    best = hinf_state_feedback(ev.A, ev.B, ev.Bd, Q, R)
    used = hinf_state_feedback(ev.A, ev.B, ev.Bd, Q, R, gamma=OWN_WEIGHTS["factor"] * best.gamma)
    same = lqr(ev.A, ev.B, Q, R)
    rows = []
    for label, K in (
        ("H2 (LQR, the design's weights)", ev.K),
        ("H2 (LQR, own weights)", same.K),
        ("H∞ own weights", used.K),
    ):
        S = scipy.linalg.solve_continuous_lyapunov(ev.A - ev.B @ K, -W * ev.Bd @ ev.Bd.T)
        rows.append(
            [label]
            + [round(float(np.sqrt(S[STATE_INDEX[c], STATE_INDEX[c]])), 5) for c in CHANNELS]
            + [round(h2_cost(ev, K), 1), round(h2_cost(ev, K, Q, R), 1), round(_input_rms(ev, K, W), 4)]
        )
    return rows, {"gamma_star": best.gamma, "gamma": used.gamma, "K": used.K, "weights": dict(OWN_WEIGHTS)}


def hinf_experiment(args, report, lays, findings):
    """γ* by γ-iteration, hovers with H2 and each H∞ gain, the paired H2 reductions and their findings."""
    ev = lays[MAIN]["panel-b"]["opt"]
    W = nominal_intensity(MAIN)
    controllers = [("H2 (LQR)", None, None)]
    best = None
    for factor in HINF_FACTORS:
        best, used = hinf_design_gain(ev, factor)
        controllers.append((f"H∞ {factor:g} γ*", used, factor))
    own_rows, own = _own_weights_rows(ev, W)
    controllers.append(("H∞ own weights", SimpleNamespace(K=own["K"]), OWN_WEIGHTS["factor"]))
    costs = {label: h2_cost(ev, ev.K if sol is None else sol.K) for label, sol, _ in controllers}
    closed = gamma_closed_form(ev.problem)
    seeds = range(args.hinf_runs)
    recs, rows = _fly_controllers(args, ev, controllers, W)
    h2 = recs["H2 (LQR)"]
    ratio_rows = []
    for label, _sol, _factor in controllers[1:]:
        rec = recs[label]
        red = [paired_improvement(channel_values(rec, c), channel_values(h2, c)) for c in CHANNELS]
        ratio_rows.append([label] + [pm(d, se, 3) for d, se in red] + [pm(*mean_se(rec["saturation"]), 3)])
        if label != "H∞ own weights":
            _finding(findings, label, rec, h2, red, seeds, closed, costs)
    report.section(
        "H2 vs H∞ (panel B, optimal layout)",
        f"Least γ by γ-iteration: γ* = {best.gamma:.6g} (bracket ({best.gamma_infeasible:.6g}, "
        f"{best.gamma:.6g}], {best.iterations} Riccati solves, residual {best.residual():.1e}); the closed form "
        f"γ* = 1/(κ√(4N)) = {closed:.6g} (κ = {ev.problem.module.yaw_drag:g} m, 4N = {ev.problem.n_inputs}): "
        "the cost of cancelling a yaw torque with the rotors, so with the LQR's weights every H∞ gain is a "
        "yaw-only redesign and the paper's claim is not testable as specified (it gives neither weights nor γ). "
        "H2 cost: tr((Q + KᵀRK) S2) at unit intensity with the LQR's weights (the objective the LQR minimises); "
        "input RMS: predicted rotor thrust deviation at the nominal noise, N. "
        f"{args.hinf_runs} nonlinear hovers of {args.hinf_duration:g} s per controller at the nominal "
        "noise (mean ± SE); predicted RMS from each closed loop's Lyapunov equation (no saturation).",
    )
    report.table(
        "hinf",
        ["controller", "γ/γ*", "diverged"]
        + [f"RMSE {c}" for c in CHANNELS]
        + [f"pred. {c}" for c in CHANNELS]
        + ["H2 cost", "input RMS [N]", "saturation fraction", "‖K‖₂"],
        rows,
    )
    report.table(
        "hinf_own_weights",
        ["controller"]
        + [f"pred. {c}" for c in CHANNELS]
        + ["H2 cost (design weights)", "cost (own weights)", "input RMS [N]"],
        own_rows,
        caption=f"H∞ with weights of its own (position 1/({OWN_WEIGHTS['position']:g} m)², attitude "
        f"1/({OWN_WEIGHTS['attitude']:g} rad)², inputs as the LQR's; γ* = {own['gamma_star']:.6g}, above the "
        f"yaw bound {closed:.6g}, so position and attitude set it), flown at {OWN_WEIGHTS['factor']:g} γ* "
        "(last row of the table above), beside the LQR of the same weights: predicted RMS at the nominal noise.",
    )
    report.table(
        "hinf_reduction",
        ["H∞ controller"] + [f"H2 reduction {c} [%]" for c in CHANNELS] + ["H∞ saturation fraction"],
        ratio_rows,
        caption="RMSE reduction of H2 relative to each H∞ gain, 100 (1 − H2/H∞), paired by seed (the "
        "paper: at least 50 %).",
    )
    report.data["hinf"] = {
        "gamma_star": best.gamma,
        "gamma_closed_form": closed,
        "h2_costs": costs,
        "own_weights": {k: v for k, v in own.items() if k != "K"} | {"rows": own_rows},
        "gamma_infeasible": best.gamma_infeasible,
        "iterations": best.iterations,
        "rows": rows,
        "reduction_rows": ratio_rows,
    }
    hinf_figure(
        [c[0] for c in controllers],
        recs,
        report.out / "hinf.png",
        title=f"Panel B optimal: H2 (LQR) and H∞ at multiples of γ* = {best.gamma:.4g} (closed form 1/(κ√(4N)) = "
        f"{closed:.4g}) with the LQR's weights, and H∞ with weights of its own (γ* = {own['gamma_star']:.4g})",
    )
    report.figure(
        "hinf.png",
        "Panel B optimal: RMSE per axis (mean ± SE) of H2 and the H∞ gains, and the fraction "
        "of steps with a saturated rotor.",
    )
    return recs
