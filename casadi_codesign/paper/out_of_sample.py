"""The out-of-sample test: the intensity fitted on the optimal layouts predicts the sub-optimal column; the
sub-optimal layouts identified from that column; and the report's section with both.

:func:`calibrate_and_identify` runs before the flights: it fits (:mod:`.calibration`), predicts the rule's
sub-optimal layouts, identifies the best-matching ones (:mod:`.identify`) and, where the match is clearly
better, flies the identified layout as the sub-optimal one (the rule's stays among the candidates).
"""

from __future__ import annotations

from .calibration import DISTURBANCES, FLOORS, calibrate
from .cases import CHANNELS, MAIN, READINGS
from .flights import nominal_intensity
from .identify import CLEARLY_BETTER, identify_suboptimal
from .layouts import buildability
from .report import log

__all__ = ["calibrate_and_identify", "calibration_section"]


def calibrate_and_identify(args, lays) -> dict:
    """Fits, predictions and identified layouts per reading; replaces a sub-optimal layout where clearly better."""
    out = {}
    for reading in READINGS:
        lay = lays[reading]
        cal = calibrate(lay, "hover")
        wind = calibrate(lay, "wind")
        ident = {}
        for name in ("panel-a", "panel-b"):
            found = identify_suboptimal(
                name,
                lay[name],
                cal[name]["intensity"],
                args.identify_samples,
                args.seed,
                flight_intensity=nominal_intensity(reading),
            )
            ev = found.pop("evaluation")
            ident[name] = found
            if found["used"]:
                label = f"identified: {found['best']['label']}"
                lay[name]["candidates"][label] = ev
                lay[name]["candidate_build"][label] = buildability(lay[name]["problem"], ev)
                lay[name].update(sub=ev, sub_label=label, rule=_identified_rule(found))
            log(
                f"{reading} {name}: identified {found['best']['label'] if found['best'] else None} "
                f"(score {found['best']['score'] if found['best'] else float('nan'):.3f} against the rule's "
                f"{found['rule']['score']:.3f}{', used' if found['used'] else ''})"
            )
        out[reading] = {"calibration": cal, "calibration_wind": wind, "identified": ident}
    return out


def _identified_rule(found) -> str:
    return (
        f"identified from Table II's S-opt. column with the intensity fitted to the optimal layout: the "
        f"buildable {found['family']} layout whose predicted RMSEs match it best (RMS log error "
        f"{found['best']['score']:.3f} against {found['rule']['score']:.3f} for the rule's {found['rule']['label']})"
    )


def _fit_rows(cal) -> list[list]:
    rows = []
    for label in ("panel-a", "panel-b", "joint", "joint_with_floor"):
        fit = cal[label]
        res = fit["residuals"]
        per = res.values() if label.startswith("joint") else [res]
        rows.append(
            [label]
            + [round(fit["intensity"][d], 5) for d in DISTURBANCES]
            + [round(fit["floor"][f], 6) for f in FLOORS]
            + [round(fit["rms_relative_residual"], 3)]
            + [" ".join(f"{c} {r[c]:+.2f}" for r in per for c in CHANNELS)]
        )
    return rows


def _prediction_rows(cal, paper_key="paper_suboptimal") -> list[list]:
    rows = []
    for name in ("panel-a", "panel-b"):
        fit = cal[name]
        for c in CHANNELS:
            p_sub = None if fit[paper_key] is None else fit[paper_key][c]
            rows.append(
                [
                    name,
                    c,
                    cal["paper_optimal"][name][c],
                    round(fit["predicted_optimal"][c], 4),
                    p_sub,
                    round(fit["predicted_suboptimal"][c], 4),
                    None if p_sub is None else round(100 * fit["suboptimal_relative_error"][c], 1),
                    fit["paper_improvement"][c],
                    round(fit["predicted_improvement"][c], 1),
                ]
            )
    return rows


def _identified_rows(ident) -> list[list]:
    rows = []
    for name, found in ident.items():
        for key in ("rule", "best", "best_general", "best_unbuildable"):
            e = found[key]
            if e is None:
                continue
            rows.append(
                [
                    name,
                    key,
                    e["label"],
                    " ".join(f"{a:.0f}" for a in e["theta_deg"]),
                    e["buildable"],
                    round(e["margin"], 4),
                    round(e["score"], 3),
                    round(e["improvement_mae_pp"], 1),
                    " ".join(f"{c} {e['predicted_improvement'][c]:.0f}" for c in CHANNELS),
                    found["used"] if key == "best" else "",
                ]
            )
    return rows


_PRED_HEADER = [
    "panel",
    "axis",
    "paper Opt.",
    "fit Opt.",
    "paper S-opt.",
    "predicted S-opt.",
    "S-opt. error [%]",
    "paper %",
    "predicted %",
]


def calibration_section(report, result: dict) -> None:
    """The fit, its out-of-sample prediction, the identified layouts, and the same for Table III."""
    main = result[MAIN]
    cal, wind, ident = main["calibration"], main["calibration_wind"], main["identified"]
    mae = {n: cal[n].get("improvement_mae_pp") for n in ("panel-a", "panel-b")}
    report.section(
        "Calibrated noise: fitted on the optimal layouts, predicting the sub-optimal ones",
        "A diagonal intensity W = diag(w_fx … w_tz) (the problem's disturbance units squared times s) fitted by "
        "non-negative least squares to the paper's optimal-layout RMSEs of Table II (relative residuals: each "
        "row divided by the paper's RMSE squared), per panel, jointly, and jointly with a layout-independent "
        "floor on position (m²) and attitude (rad²); predicted RMSE² = Σ_j w_j S2_j[i, i], S2_j the Lyapunov "
        "solution with the j-th column of B_d alone (`results.json` `calibration.contributions`). Residuals: "
        "predicted/paper − 1. The sub-optimal column is then predicted with the panel's intensity for the "
        f"rule's sub-optimal layout (out of sample): MAE of the % improvements {mae['panel-a']:.1f} pp (A), "
        f"{mae['panel-b']:.1f} pp (B). Margin at the fitted intensity (σ), optimal and sub-optimal: "
        + "; ".join(
            f"{n} {cal[n]['margin_sigma']['opt']:.2f} and {cal[n]['margin_sigma']['sub']:.2f}"
            for n in ("panel-a", "panel-b")
        )
        + ".",
    )
    report.table(
        "calibration_fit",
        ["fit"]
        + [f"w_{d}" for d in DISTURBANCES]
        + [f"floor {f}" for f in FLOORS]
        + ["RMS rel. residual", "residuals"],
        _fit_rows(cal),
    )
    report.table("calibration_prediction", _PRED_HEADER, _prediction_rows(cal))
    used = [n for n, f in ident.items() if f["used"]]
    report.section(
        "Which sub-optimal layout did the paper fly?",
        "With each panel's fitted intensity, every candidate layout predicts a sub-optimal column; score: RMS of "
        "log(predicted/paper) over the six axes (the candidates and families in `casadi_codesign.paper.identify`; "
        "panel B among mirror-symmetric layouts, as the paper says; unbuildable and non-symmetric ones labelled). "
        f"The identified layout is flown as the sub-optimal one when its score is below {CLEARLY_BETTER:g} times "
        "the rule's both at the fitted intensity and at the nominal intensity the layouts are flown at: "
        + (", ".join(used) + " (from here on its Table II agreement is partly a fit, not a test)" if used else "none")
        + ". MAE: of the predicted % improvements against the paper's.",
    )
    report.table(
        "identified_suboptimal",
        [
            "panel",
            "which",
            "layout",
            "θ [deg]",
            "buildable",
            "margin",
            "score",
            "MAE [pp]",
            "predicted %",
            "flown",
        ],
        _identified_rows(ident),
    )
    report.section(
        "Table III calibrated the same way",
        "The white-noise intensity equivalent to the flights' wind, fitted to Table III's optimal columns (the "
        "simulated wind of the drag model is far smaller: see Table III above), and the sub-optimal column of A it "
        "predicts (B's sub-optimal has none: it failed). Margin at this intensity (σ), optimal and sub-optimal: "
        + "; ".join(
            f"{n} {wind[n]['margin_sigma']['opt']:.2f} and {wind[n]['margin_sigma']['sub']:.2f}"
            for n in ("panel-a", "panel-b")
        )
        + ".",
    )
    report.table(
        "calibration_wind_fit",
        ["fit"]
        + [f"w_{d}" for d in DISTURBANCES]
        + [f"floor {f}" for f in FLOORS]
        + ["RMS rel. residual", "residuals"],
        _fit_rows(wind),
    )
    report.table("calibration_wind_prediction", _PRED_HEADER, _prediction_rows(wind))
    report.data["calibration"] = cal
    report.data["calibration_wind"] = wind
    report.data["identified_suboptimal"] = ident
    report.data["calibration_by_reading"] = {
        r: {"calibration": result[r]["calibration"], "identified": result[r]["identified"]} for r in READINGS
    }
