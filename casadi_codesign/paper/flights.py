"""The closed-loop flights behind the tables: the controller of an experiment, runs over seeds, their records."""

from __future__ import annotations

import numpy as np

from ..control.lqr import INTEGRAL_WEIGHT, lqi_design_gain
from ..simulation import ClosedLoop, nominal_intensity, scenario_options, steady_offset
from .report import log

__all__ = ["channel_values", "fly", "hover_and_wind", "loop_for", "nominal_intensity"]


def loop_for(ev, controller: str) -> ClosedLoop:
    """The closed loop of ``controller``: ``"lqr"`` (the design's H2 gain) or ``"lqi"`` (with integrators)."""
    if controller == "lqi":
        return ClosedLoop(ev, integral=lqi_design_gain(ev, INTEGRAL_WEIGHT))
    return ClosedLoop(ev)


def fly(loop, ev, scenario, seeds, duration, **kw):
    """Runs over ``seeds``: per-seed RMSE (with and without mean), status, saturation, offset, Mahalanobis."""
    rec = {
        "seeds": list(seeds),
        "rmse": [],
        "rmse_about_mean": [],
        "status": [],
        "saturation": [],
        "offset": [],
        "mean_mahalanobis": [],
        "example": None,
    }
    for seed in seeds:
        r = loop.run(scenario_options(scenario, ev, duration=duration, seed=seed, **kw))
        rec["status"].append(r.status)
        ok = r.status == "ok"
        rec["rmse"].append(r.rmse() if ok else None)
        rec["rmse_about_mean"].append(r.rmse(remove_mean=True) if ok else None)
        rec["saturation"].append(r.saturation_fraction)
        rec["offset"].append(steady_offset(r)["steady_offset"] if ok else None)
        rec["mean_mahalanobis"].append(float(np.mean(r.mahalanobis)) if ok else None)
        if rec["example"] is None:
            rec["example"] = r
    return rec


def channel_values(rec, channel, key="rmse"):
    """One channel of a record's per-seed values (NaN where the run diverged)."""
    return [np.nan if v is None else v[channel] for v in rec[key]]


def hover_and_wind(args, lay, reading):
    """Hover (LQR) and wind (LQI and LQR) runs on panels A and B, sub-optimal and optimal."""
    runs = {}
    for name in ("panel-a", "panel-b"):
        for key in ("sub", "opt"):
            ev = lay[name][key]
            lqr_loop, lqi_loop = loop_for(ev, "lqr"), loop_for(ev, "lqi")
            W = nominal_intensity(reading)
            seeds = range(args.runs)
            runs[("hover", name, key)] = fly(lqr_loop, ev, "hover", seeds, args.hover_duration, noise_intensity=W)
            runs[("wind", name, key)] = fly(lqi_loop, ev, "wind", seeds, args.hover_duration, noise_intensity=W)
            runs[("wind-lqr", name, key)] = fly(lqr_loop, ev, "wind", seeds, args.hover_duration, noise_intensity=W)
        log(f"{reading} hover/wind {name}: done")
    return runs
