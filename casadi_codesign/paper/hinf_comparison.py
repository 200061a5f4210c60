"""H2 against H∞ on panel B's optimal layout: hover RMSE of the LQR gain and of H∞ gains near γ*."""

from __future__ import annotations

import numpy as np

from ..control.hinf import hinf_design_gain
from ..simulation import ClosedLoop
from .cases import CHANNELS, MAIN, STATE_INDEX
from .figures import hinf_figure
from .flights import channel_values, fly, nominal_intensity
from .report import pm
from .statistics import mean_se, paired_improvement

__all__ = ["HINF_FACTORS", "hinf_experiment"]

#: The H∞ gains flown, as multiples of the least γ.
HINF_FACTORS = (1.01, 1.1, 1.5)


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
            + [pm(sat, sat_se, 3), round(float(np.linalg.norm(loop.K, 2)), 1)]
        )
    return recs, rows


def _reduction_verdict(worst, channel) -> tuple[str, str]:
    if worst is None:
        return "cannot be tested", "runs diverged"
    if worst >= 50:
        return "agrees", "every axis at least 50 % lower"
    return "disagrees", f"H2 reduction only {worst:.0f} % on {channel}"


def _finding(findings, label, rec, h2, red, seeds) -> None:
    """The paper's 'H2 RMSE at least 50 % lower' for one H∞ gain."""
    sat = mean_se(rec["saturation"])[0]
    n_div, n_div_h2 = _diverged(rec), _diverged(h2)
    if n_div:
        findings.add(
            f"H2 vs H∞ ({label}, panel B optimal): H2 RMSE at least 50 % lower",
            "≥ 50 % on every axis",
            None,
            f"{n_div} of {len(rec['status'])} H∞ runs diverged (saturated {sat:.0%} of steps), H2: {n_div_h2} diverged",
            None,
            ("agrees", "the H∞ loop saturates and diverges, H2 does not")
            if n_div_h2 == 0
            else ("cannot be tested", "both controllers diverge"),
        )
        return
    worst = min((d for d, _ in red if d is not None), default=None)
    wi = [d for d, _ in red].index(worst) if worst is not None else 0
    findings.add(
        f"H2 vs H∞ ({label}, panel B optimal): H2 RMSE at least 50 % lower on every axis "
        f"(smallest reduction: {CHANNELS[wi]}; H∞ saturated {sat:.1%} of steps)",
        "≥ 50 %",
        None,
        worst,
        red[wi][1],
        _reduction_verdict(worst, CHANNELS[wi]),
        " %",
        samples={"hinf": channel_values(rec, CHANNELS[wi]), "h2": channel_values(h2, CHANNELS[wi])},
        seeds=seeds,
    )


def hinf_experiment(args, report, lays, findings):
    """γ* by γ-iteration, hovers with H2 and each H∞ gain, the paired H2 reductions and their findings."""
    ev = lays[MAIN]["panel-b"]["opt"]
    W = nominal_intensity(MAIN)
    controllers = [("H2 (LQR)", None, None)]
    best = None
    for factor in HINF_FACTORS:
        best, used = hinf_design_gain(ev, factor)
        controllers.append((f"H∞ {factor:g} γ*", used, factor))
    seeds = range(args.hinf_runs)
    recs, rows = _fly_controllers(args, ev, controllers, W)
    h2 = recs["H2 (LQR)"]
    ratio_rows = []
    for label, _sol, _factor in controllers[1:]:
        rec = recs[label]
        red = [paired_improvement(channel_values(rec, c), channel_values(h2, c)) for c in CHANNELS]
        ratio_rows.append([label] + [pm(d, se, 3) for d, se in red] + [pm(*mean_se(rec["saturation"]), 3)])
        _finding(findings, label, rec, h2, red, seeds)
    report.section(
        "H2 vs H∞ (panel B, optimal layout)",
        f"Least γ by γ-iteration: γ* = {best.gamma:.6g} (bracket ({best.gamma_infeasible:.6g}, "
        f"{best.gamma:.6g}], {best.iterations} Riccati solves, residual {best.residual():.1e}). "
        f"{args.hinf_runs} nonlinear hovers of {args.hinf_duration:g} s per controller at the nominal "
        "noise (mean ± SE); predicted RMS from each closed loop's Lyapunov equation (no saturation).",
    )
    report.table(
        "hinf",
        ["controller", "γ/γ*", "diverged"]
        + [f"RMSE {c}" for c in CHANNELS]
        + [f"pred. {c}" for c in CHANNELS]
        + ["saturation fraction", "‖K‖₂"],
        rows,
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
        "gamma_infeasible": best.gamma_infeasible,
        "iterations": best.iterations,
        "rows": rows,
        "reduction_rows": ratio_rows,
    }
    hinf_figure([c[0] for c in controllers], recs, report.out / "hinf.png")
    report.figure(
        "hinf.png",
        "Panel B optimal: RMSE per axis (mean ± SE) of H2 and the H∞ gains, and the fraction "
        "of steps with a saturated rotor.",
    )
    return recs
