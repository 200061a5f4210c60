"""The JSON summary of a simulated run, and what a diverged run reports (null metrics, never zeros)."""

from __future__ import annotations

import numpy as np

__all__ = ["run_summary"]


def run_summary(result, start_time: float = 0.0) -> dict:
    """JSON-ready summary of a run: status, duration, RMSE, saturation, Mahalanobis, attitude.

    A diverged run has ``None`` for its RMSE, saturation fraction, least Mahalanobis
    distance and largest attitude (no meaningful value for a run that left the
    envelope, and never zeros); what it did before is under ``before_divergence``: the
    same metrics over the samples before it, labelled with their number and ``until``
    (the divergence time), or ``None`` when fewer than two samples preceded it.
    """
    metrics = {
        "rmse": result.rmse(start_time),
        "saturation_fraction": result.saturation_fraction,
        "min_mahalanobis": result.min_mahalanobis,
        "max_abs_attitude_deg": float(np.degrees(np.max(np.abs(result.state[:, 6:8])))) if result.time.size else 0.0,
    }
    d = {
        "status": result.status,
        "message": result.message,
        "controller": result.controller,
        "duration": float(result.time[-1] + result.options.control_period) if result.time.size else 0.0,
        "samples": int(result.time.size),
        "diverged_at": result.diverged_at,
    }
    if result.status != "diverged":
        return {**d, **metrics}
    before = None
    if result.time.size >= 2:
        before = {"samples": int(result.time.size), "until": result.diverged_at, **metrics}
    nothing = {"rmse": dict.fromkeys(metrics["rmse"]), "saturation_fraction": None, "min_mahalanobis": None}
    return {**d, **nothing, "max_abs_attitude_deg": None, "before_divergence": before}
