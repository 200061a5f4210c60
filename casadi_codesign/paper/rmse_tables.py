"""Tables II and III (hover and wind RMSE), wind with and without integral action, and saturation.

The paper's per-axis % improvements of the optimal over the sub-optimal layout are set
against the improvement predicted from the Lyapunov covariances S2 and the one simulated
over independent seeds (paired by seed), for both disturbance readings.
"""

from __future__ import annotations

import math

import numpy as np

from ..simulation.monte_carlo import predicted_saturation
from .added_mass import FAILURE_EFFECTS
from .cases import CHANNELS, MAIN, PAPER_HOVER, PAPER_WIND, READINGS, UNITS
from .figures import side_by_side
from .findings import beyond_unless_agrees, verdict_direction, verdict_improvement
from .flights import channel_values, loop_for, nominal_intensity
from .report import pm
from .statistics import mean_se, paired_improvement, predicted_improvement

__all__ = ["hover_tables", "saturation_section", "table_findings"]

TABLE_HEADER = [
    "reading",
    "panel",
    "axis",
    "paper S-opt.",
    "paper Opt.",
    "paper %",
    "predicted %",
    "sim. S-opt.",
    "sim. Opt.",
    "sim. %",
    "sim. % about mean",
    "diverged",
]


def _diverged(statuses) -> int:
    return sum(s != "ok" for s in statuses)


def table_findings(findings, table, scenario, paper, res, lay, reading_res, unit_lay):
    """Table II/III rows as findings (main reading), with the unit reading beside them."""
    for name in ("panel-a", "panel-b"):
        for ch in CHANNELS:
            p_sub, p_opt, p_pct = paper[name][ch]
            if p_pct is None:
                continue
            sub, opt = res[(scenario, name, "sub")], res[(scenario, name, "opt")]
            s_vals, o_vals = channel_values(sub, ch), channel_values(opt, ch)
            sim, se = paired_improvement(s_vals, o_vals)
            pred = predicted_improvement(lay[name]["sub"].S2, lay[name]["opt"].S2, ch)
            u = reading_res.get("unit")
            ur = None
            if u is not None:
                ur = paired_improvement(
                    channel_values(u[(scenario, name, "sub")], ch), channel_values(u[(scenario, name, "opt")], ch)
                )
            findings.add(
                f"{table} {name[-1].upper()} {ch}: optimal improves RMSE",
                f"{p_pct:g} %",
                pred,
                sim,
                se,
                verdict_improvement(p_pct, sim, se, pred, ch),
                " %",
                samples={"sub": s_vals, "opt": o_vals},
                seeds=sub["seeds"],
                unit_reading=ur,
            )


def _table_rows(scenario, paper, lays, runs) -> list[list]:
    rows = []
    for reading in READINGS:
        res, lay = runs[reading], lays[reading]
        for name in ("panel-a", "panel-b"):
            sub, opt = res[(scenario, name, "sub")], res[(scenario, name, "opt")]
            for ch in CHANNELS:
                s_vals, o_vals = channel_values(sub, ch), channel_values(opt, ch)
                s_mean, s_se = mean_se(s_vals)
                o_mean, o_se = mean_se(o_vals)
                sim, se = paired_improvement(s_vals, o_vals)
                sim_c, se_c = paired_improvement(
                    channel_values(sub, ch, "rmse_about_mean"), channel_values(opt, ch, "rmse_about_mean")
                )
                pred = predicted_improvement(lay[name]["sub"].S2, lay[name]["opt"].S2, ch)
                p_sub, p_opt, p_pct = paper[name][ch]
                rows.append(
                    [
                        reading,
                        name,
                        f"{ch} [{UNITS[ch]}]",
                        p_sub,
                        p_opt,
                        p_pct,
                        round(pred, 2),
                        pm(s_mean, s_se, 4),
                        pm(o_mean, o_se, 4),
                        pm(sim, se, 3),
                        pm(sim_c, se_c, 3),
                        f"{_diverged(sub['status'])}/{_diverged(opt['status'])}",
                    ]
                )
    return rows


def _wind_offset_rows(runs) -> list[list]:
    rows = []
    for reading in READINGS:
        for name in ("panel-a", "panel-b"):
            for key in ("sub", "opt"):
                for label, sc in (("LQR", "wind-lqr"), ("LQI", "wind")):
                    rec = runs[reading][(sc, name, key)]
                    off, off_se = mean_se(rec["offset"])
                    x, x_se = mean_se(channel_values(rec, "x"))
                    xc, xc_se = mean_se(channel_values(rec, "x", "rmse_about_mean"))
                    p, p_se = mean_se(channel_values(rec, "pitch"))
                    sat, sat_se = mean_se(rec["saturation"])
                    rows.append(
                        [
                            reading,
                            name,
                            key,
                            label,
                            pm(off, off_se, 3),
                            pm(x, x_se, 3),
                            pm(xc, xc_se, 3),
                            pm(p, p_se, 3),
                            pm(sat, sat_se, 3),
                            _diverged(rec["status"]),
                        ]
                    )
    return rows


def _wind_failure_findings(findings, runs) -> None:
    """Table III B: the paper's sub-optimal layout diverged in wind in every trial."""
    main = runs[MAIN]
    for label, sc in (("with LQI", "wind"), ("with LQR", "wind-lqr")):
        st = main[(sc, "panel-b", "sub")]["status"]
        so = main[(sc, "panel-b", "opt")]["status"]
        n_div, n_opt = _diverged(st), _diverged(so)
        ustat = runs["unit"][(sc, "panel-b", "sub")]["status"] if "unit" in runs else None
        findings.add(
            f"Table III B: the sub-optimal layout cannot withstand the wind ({label})",
            "diverged in 5 of 5 trials",
            None,
            f"{n_div} of {len(st)} runs diverged (optimal: {n_opt})",
            None,
            beyond_unless_agrees(
                ("agrees", "most runs diverge")
                if n_div > len(st) / 2
                else ("disagrees", "the sub-optimal layout survives the wind in this model"),
                FAILURE_EFFECTS,
            ),
            unit_reading=None if ustat is None else f"{_diverged(ustat)} of {len(ustat)}",
        )


def _mahalanobis_findings(findings, lays, main) -> None:
    """Mahalanobis over time in hover: the optimal keeps a larger distance."""
    for name in ("panel-a", "panel-b"):
        s_vals = main[("hover", name, "sub")]["mean_mahalanobis"]
        o_vals = main[("hover", name, "opt")]["mean_mahalanobis"]
        diff = [o - s if o is not None and s is not None else np.nan for s, o in zip(s_vals, o_vals)]
        d, d_se = mean_se(diff)
        W = nominal_intensity(MAIN)
        pred = (lays[MAIN][name]["opt"].margin_closed_form - lays[MAIN][name]["sub"].margin_closed_form) / math.sqrt(W)
        findings.add(
            f"Hover {name[-1].upper()}: the optimal keeps a larger Mahalanobis distance to saturation "
            "(mean over time, Opt. − S-opt.)",
            "greater for the optimal",
            pred,
            d,
            d_se,
            verdict_direction(True, d, d_se),
            " σ",
            samples={"sub": s_vals, "opt": o_vals},
            seeds=main[("hover", name, "sub")]["seeds"],
        )


def _example_figures(report, main) -> None:
    for scenario in ("hover", "wind"):
        for name in ("panel-a", "panel-b"):
            fn = f"{scenario}_{name}.png"
            ex = {"S-opt.": main[(scenario, name, "sub")]["example"], "Opt.": main[(scenario, name, "opt")]["example"]}
            side_by_side(
                ex,
                report.out / fn,
                f"{name}, {scenario} ({'LQI' if scenario == 'wind' else 'LQR'}), seed 0, {MAIN} reading",
                smooth=0.25,
            )
            report.figure(
                fn,
                f"{name}, {scenario}: sub-optimal (left) and optimal (right), seed 0 (the same noise); "
                "thrust per module as the mean of its rotors with their band; bottom: least "
                "Mahalanobis distance to saturation of both (thrusts and distance smoothed over 0.25 s).",
            )


def hover_tables(args, report, lays, runs, findings):
    """Tables II and III: paper, predicted, simulated with SE, for both readings."""
    for scenario, paper, table_name, title in (
        ("hover", PAPER_HOVER, "table2_hover", "Table II: hover without wind (LQR)"),
        ("wind", PAPER_WIND, "table3_wind", "Table III: hover in a 1 m/s wind (LQI)"),
    ):
        rows = _table_rows(scenario, paper, lays, runs)
        div = {
            f"{reading} {name} {key}": _diverged(runs[reading][(scenario, name, key)]["status"])
            for reading in READINGS
            for name in ("panel-a", "panel-b")
            for key in ("sub", "opt")
        }
        report.section(
            title,
            f"Simulated RMSE: mean ± standard error over {args.runs} seeds of "
            f"{args.hover_duration:g} s (the paper: five trials of about 15 s); % improvement "
            "100 (1 − Opt./S-opt.) paired by seed, ± its standard error; `% about mean`: the same with "
            "each run's mean error removed. Predicted: from the Lyapunov covariance S2 of each layout "
            "(white-noise model; for the wind table it is the model's prediction for any white "
            "disturbance, the wind itself is not in it). Diverged runs: S-opt./Opt.",
        )
        report.table(table_name, TABLE_HEADER, rows)
        report.data[table_name] = {"header": TABLE_HEADER, "rows": rows, "diverged_runs": div}
    # Wind without integral action: the offset the LQI removes.
    report.section(
        "Wind with and without integral action",
        "Steady offset (norm of the mean position error over the last tenth of each run, m), x RMSE with "
        "and without the mean, pitch RMSE, saturation fraction; mean ± SE over the seeds.",
    )
    report.table(
        "wind_offset",
        [
            "reading",
            "panel",
            "layout",
            "controller",
            "steady offset [m]",
            "x RMSE [m]",
            "x RMSE about mean [m]",
            "pitch RMSE [rad]",
            "saturation fraction",
            "diverged",
        ],
        _wind_offset_rows(runs),
    )
    main = runs[MAIN]
    unit_runs = {"unit": runs["unit"]} if "unit" in runs else {}
    table_findings(findings, "Table II", "hover", PAPER_HOVER, main, lays[MAIN], unit_runs, lays.get("unit"))
    table_findings(findings, "Table III", "wind", PAPER_WIND, main, lays[MAIN], unit_runs, lays.get("unit"))
    _wind_failure_findings(findings, runs)
    _mahalanobis_findings(findings, lays, main)
    _example_figures(report, main)


def saturation_section(args, report, lays, runs):
    """Observed saturation fraction of the hover and wind runs against the Gaussian prediction."""
    rows = []
    for reading in READINGS:
        W = nominal_intensity(reading)
        for scenario in ("hover", "wind"):
            for name in ("panel-a", "panel-b"):
                for key in ("sub", "opt"):
                    ev = lays[reading][name][key]
                    rec = runs[reading][(scenario, name, key)]
                    loop = loop_for(ev, "lqr" if scenario == "hover" else "lqi")
                    pred = predicted_saturation(
                        ev.ubar,
                        loop.augmented_gain,
                        loop.predicted_augmented_covariance(W),
                        ev.problem.u_min,
                        ev.problem.u_max,
                        seed=0,
                    )
                    obs, obs_se = mean_se(rec["saturation"])
                    rows.append(
                        [
                            reading,
                            scenario,
                            name,
                            key,
                            pm(obs, obs_se, 3),
                            round(pred.lower_bound, 5),
                            round(pred.monte_carlo, 5),
                            round(pred.union_bound, 5),
                            _diverged(rec["status"]),
                        ]
                    )
    report.section(
        "Saturation: observed vs predicted",
        "Fraction of controller steps with any rotor command outside [u_l, u_h] (mean ± SE over seeds) "
        "against the Gaussian prediction u ~ N(ū, Σ_u) of the controller used (LQR in hover, LQI in "
        "wind; the prediction ignores the wind): the largest facet probability (lower bound), Monte "
        "Carlo (200 000 samples) and the union bound.",
    )
    report.table(
        "saturation",
        [
            "reading",
            "scenario",
            "payload",
            "layout",
            "observed",
            "pred. lower",
            "pred. MC",
            "pred. union",
            "diverged runs",
        ],
        rows,
    )
