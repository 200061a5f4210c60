"""Sensitivity to the unknowns: predicted improvements under other sub-optimal layouts and disturbance readings.

The paper does not give its sub-optimal layouts nor which reading of ``B_d`` it flew; this
section predicts Table II's improvements (from S2) for every candidate pair and both readings,
with their mean absolute error against the paper.
"""

from __future__ import annotations

import numpy as np

from .cases import CHANNELS, DECOUPLED_PP, PAPER_HOVER, READINGS
from .figures import sensitivity_figure
from .flights import channel_values
from .report import fmt
from .statistics import paired_improvement, predicted_improvement

__all__ = ["candidate_pairs", "sensitivity", "sensitivity_row"]

#: At most this many predicted bar groups per panel in the figure.
MAX_BARS = 6


def _paper_row(name: str) -> np.ndarray:
    return np.array([PAPER_HOVER[name][c][2] for c in CHANNELS], dtype=float)


def candidate_pairs(name: str, lay: dict) -> list[tuple]:
    """``(optimal label, evaluation, sub-optimal label, evaluation)`` pairs compared for one panel and reading."""
    if name == "panel-a":
        c, m = lay["candidates"]["corners"], lay["candidates"]["edge midpoints"]
        return [
            ("corners", c, "edge midpoints", m),
            ("edge midpoints", m, "corners", c),
            ("optimum", lay["opt"], "corners", c),
            ("optimum", lay["opt"], "edge midpoints", m),
        ]
    return [("optimum", lay["opt"], label, ev) for label, ev in lay["candidates"].items()]


def sensitivity_row(name, reading, o_label, o_ev, s_label, s_ev, built: bool) -> dict:
    """Predicted improvement per axis of one pair and its error against the paper's Table II."""
    paper = _paper_row(name)
    pred = [predicted_improvement(s_ev.S2, o_ev.S2, ch) for ch in CHANNELS]
    mae = float(np.mean(np.abs(np.array(pred) - paper)))
    mae_noz = float(np.mean(np.abs(np.delete(np.array(pred) - paper, 2))))
    signs = int(sum(np.sign(p) == np.sign(q) for p, q in zip(pred, paper) if abs(p) >= DECOUPLED_PP))
    return {
        "panel": name,
        "reading": reading,
        "optimal": o_label,
        "optimal_theta": o_ev.theta.tolist(),
        "suboptimal": s_label,
        "suboptimal_theta": s_ev.theta.tolist(),
        "disturbance": reading,
        "suboptimal_buildable": built,
        "margin_optimal": o_ev.margin_closed_form,
        "margin_suboptimal": s_ev.margin_closed_form,
        "predicted": dict(zip(CHANNELS, pred)),
        "mae_pp": mae,
        "mae_pp_without_z": mae_noz,
        "axes_with_paper_sign": signs,
    }


def _table_row(row: dict) -> list:
    return (
        [
            row["panel"],
            row["reading"],
            row["optimal"],
            row["suboptimal"],
            row["suboptimal_buildable"],
            round(row["margin_optimal"], 4),
            round(row["margin_suboptimal"], 4),
        ]
        + [round(p, 1) for p in row["predicted"].values()]
        + [round(row["mae_pp"], 1), round(row["mae_pp_without_z"], 1), row["axes_with_paper_sign"]]
    )


def _simulated_mae(runs) -> dict:
    """MAE of the simulated hover improvements against Table II, per reading and panel."""
    sim_mae = {}
    for reading in READINGS:
        for name in ("panel-a", "panel-b"):
            sim = [
                paired_improvement(
                    channel_values(runs[reading][("hover", name, "sub")], c),
                    channel_values(runs[reading][("hover", name, "opt")], c),
                )[0]
                for c in CHANNELS
            ]
            sim_mae[f"{reading} {name}"] = (
                float(np.mean(np.abs(np.array(sim, dtype=float) - _paper_row(name))))
                if all(s is not None for s in sim)
                else None
            )
    return sim_mae


def sensitivity(args, report, lays, runs):
    """Predicted % improvements under alternative sub-optimal layouts and disturbance readings."""
    rows, data = [], []
    bars = {"panel-a": [], "panel-b": []}
    for name in ("panel-a", "panel-b"):
        for reading in READINGS:
            lay = lays[reading][name]
            for o_label, o_ev, s_label, s_ev in candidate_pairs(name, lay):
                built = lay["candidate_build"][s_label]["buildable"]
                row = sensitivity_row(name, reading, o_label, o_ev, s_label, s_ev, built)
                data.append(row)
                rows.append(_table_row(row))
                drawn = (name == "panel-a" and o_label != "optimum") or (
                    name == "panel-b" and s_label == lay["sub_label"]
                )
                if drawn and len(bars[name]) < MAX_BARS:
                    bars[name].append((f"{reading}: {o_label} vs {s_label}", list(row["predicted"].values())))
    sensitivity_figure({name: _paper_row(name) for name in bars}, bars, report.out / "sensitivity.png")
    best = {}
    for name in ("panel-a", "panel-b"):
        cand = [r for r in data if r["panel"] == name and r["suboptimal_buildable"]]
        best[name] = min(cand, key=lambda r: r["mae_pp"])
    sim_mae = _simulated_mae(runs)
    text = (
        "Predicted improvement (S2, % per axis, Table II's order) of an 'optimal' over a 'sub-optimal' layout "
        "for each disturbance reading and each choice of the two layouts; MAE: mean absolute error against the "
        "paper's Table II in percentage points (all six axes, and without z). Closest to the paper among "
        "buildable layouts: "
        + "; ".join(
            f"{name}: {r['reading']} reading, {r['optimal']} vs {r['suboptimal']}, MAE "
            f"{r['mae_pp']:.1f} pp ({r['mae_pp_without_z']:.1f} pp without z)"
            for name, r in best.items()
        )
        + ". Simulated MAE of the main tables (hover, same axes): "
        + ", ".join(f"{k} {fmt(v, 3)} pp" for k, v in sim_mae.items())
        + "."
    )
    report.section("Sensitivity to the unknowns: sub-optimal layouts and the disturbance reading", text)
    report.table(
        "sensitivity",
        ["panel", "reading", "optimal", "sub-optimal", "sub-optimal buildable", "margin opt.", "margin sub."]
        + [f"pred. {c} %" for c in CHANNELS]
        + ["MAE [pp]", "MAE w/o z [pp]", "axes with the paper's sign"],
        rows,
    )
    report.figure(
        "sensitivity.png",
        "The paper's Table II improvements (black) against those predicted from S2 "
        "under the two readings and layout choices.",
    )
    report.data["sensitivity"] = data
    report.data["sensitivity_best"] = best
    report.data["sensitivity_simulated_mae_pp"] = sim_mae
    return best, sim_mae
