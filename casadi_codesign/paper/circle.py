"""Circle tracking on panel C: RMS position error after the ramp of both layouts, paired over seeds."""

from __future__ import annotations

import math

import numpy as np

from ..simulation import scenario_options, tracking_metrics
from .cases import MAIN, READINGS
from .figures import circle_figure
from .flights import loop_for, nominal_intensity
from .report import pm
from .statistics import mean_se, paired_improvement

__all__ = ["circle_experiment", "predicted_tracking_improvement"]


def predicted_tracking_improvement(S2_sub: np.ndarray, S2_opt: np.ndarray) -> float:
    """``100 (1 - σ_opt/σ_sub)`` of the position error, σ² the trace of S2's position block."""
    return float(100 * (1 - math.sqrt(np.trace(S2_opt[:3, :3]) / np.trace(S2_sub[:3, :3]))))


def _fly(args, ev, W):
    loop = loop_for(ev, "lqr")
    vals, ex = [], None
    for seed in range(args.runs):
        r = loop.run(scenario_options("circle", ev, seed=seed, duration=args.circle_duration, noise_intensity=W))
        vals.append(tracking_metrics(r)["rms_error_after_ramp"] if r.status == "ok" else np.nan)
        ex = ex or r
    return vals, ex


def circle_experiment(args, report, lays, findings):
    """The circle at nominal noise, both readings and layouts, and the paper's 'substantial differences'."""
    rows, res = [], {}
    for reading in READINGS:
        W = nominal_intensity(reading)
        for key in ("sub", "opt"):
            vals, ex = _fly(args, lays[reading]["panel-c"][key], W)
            res[(reading, key)] = (vals, ex)
            m, se = mean_se(vals)
            rows.append([reading, key, pm(m, se, 4), int(np.sum(~np.isfinite(vals)))])
    for reading in READINGS:
        d, d_se = paired_improvement(res[(reading, "sub")][0], res[(reading, "opt")][0])
        rows.append([reading, "improvement [%]", pm(d, d_se, 3), ""])
    report.section(
        "Circle tracking (panel C)",
        f"2 m diameter circle at 0.5 m/s and z = 2 m, LQR with position and "
        f"velocity reference, nominal noise; RMS position error after the ramp, mean ± SE over {args.runs} "
        "seeds, and the paired improvement of the optimal.",
    )
    report.table("circle", ["reading", "layout", "RMS error after ramp [m]", "diverged runs"], rows)
    d, d_se = paired_improvement(res[(MAIN, "sub")][0], res[(MAIN, "opt")][0])
    ud = paired_improvement(res[("unit", "sub")][0], res[("unit", "opt")][0])
    pred = predicted_tracking_improvement(lays[MAIN]["panel-c"]["sub"].S2, lays[MAIN]["panel-c"]["opt"].S2)
    findings.add(
        "Circle C: substantial differences in tracking (RMS error improvement of the optimal)",
        "qualitative: substantial differences",
        pred,
        d,
        d_se,
        ("agrees", "significant improvement of more than 5 %")
        if d is not None and d_se is not None and d > 2 * d_se and d > 5
        else ("disagrees", "no substantial difference in this model"),
        " %",
        samples={"sub": res[(MAIN, "sub")][0], "opt": res[(MAIN, "opt")][0]},
        seeds=range(args.runs),
        unit_reading=ud,
    )
    circle_figure({key: res[(MAIN, key)] for key in ("sub", "opt")}, report.out / "circle_panel-c.png")
    report.figure(
        "circle_panel-c.png",
        "Panel C, circle: horizontal paths of seed 0, sub-optimal (left) and optimal (right) (paper Fig. 8).",
    )
    report.data["circle"] = rows
    return res
