"""Validation of the linear model: empirical against predicted covariance, and saturation in long hovers."""

from __future__ import annotations

import math
import time

import numpy as np

from ..simulation.monte_carlo import covariance_check, predicted_saturation
from .cases import MAIN
from .figures import covariance_figure
from .flights import nominal_intensity

__all__ = ["validation"]

MARKERS = {"linear": "o", "nonlinear": "x"}


def _covariance_rows(args, report, lays, points) -> list[list]:
    """Optimal layouts at low noise, linear and nonlinear simulators."""
    rows = []
    for ci, name in enumerate(("panel-a", "panel-b")):
        ev = lays[MAIN][name]["opt"]
        for sim, W, kw in (
            ("linear", 1.0, dict(runs=args.cov_runs_linear, duration=200.0)),
            ("nonlinear", 1e-4, dict(runs=args.cov_runs_nonlinear, duration=args.cov_duration, step=0.01)),
        ):
            t0 = time.perf_counter()
            c = covariance_check(ev, sim, intensity=W, burn_in=min(10.0, kw["duration"] / 2), seed=11, **kw)
            rows.append(
                [
                    name,
                    "Opt.",
                    sim,
                    W,
                    c.runs,
                    c.duration,
                    c.samples,
                    c.relative_frobenius,
                    c.max_relative_diagonal,
                    float(np.max(c.diagonal_standard_error)),
                    c.saturation_fraction,
                    round(time.perf_counter() - t0, 2),
                ]
            )
            points.append(
                {
                    "predicted": np.diag(c.predicted) / W,
                    "empirical": np.diag(c.empirical) / W,
                    "marker": MARKERS[sim],
                    "color": f"C{ci}",
                    "label": f"{name} Opt. {sim}, W = {W:g}",
                }
            )
            report.data.setdefault("covariance", {})[f"{name} opt {sim}"] = c.to_dict()
    return rows


def _saturation_rows(args, report, lays, points) -> list[list]:
    """Both layouts at the nominal intensity, nonlinear simulator."""
    rows = []
    W = nominal_intensity(MAIN)
    for ci, name in enumerate(("panel-a", "panel-b")):
        for key, label in (("sub", "S-opt."), ("opt", "Opt.")):
            ev = lays[MAIN][name][key]
            c = covariance_check(
                ev,
                "nonlinear",
                intensity=W,
                runs=args.sat_runs,
                duration=args.sat_duration,
                burn_in=min(10.0, args.sat_duration / 2),
                step=0.005,
                seed=12,
            )
            pred = predicted_saturation(ev.ubar, ev.K, W * ev.S2, ev.problem.u_min, ev.problem.u_max, seed=0)
            rows.append(
                [
                    name,
                    label,
                    round(ev.margin_closed_form / math.sqrt(W), 3),
                    c.saturation_fraction,
                    c.saturation_standard_error,
                    pred.lower_bound,
                    pred.monte_carlo,
                    pred.union_bound,
                    c.relative_frobenius,
                    c.max_relative_diagonal,
                ]
            )
            if key == "sub":
                points.append(
                    {
                        "predicted": np.diag(c.predicted) / W,
                        "empirical": np.diag(c.empirical) / W,
                        "marker": "^",
                        "color": f"C{ci + 2}",
                        "label": f"{name} S-opt. nonlinear, nominal W = {W:g}",
                    }
                )
            report.data.setdefault("saturation_long", {})[f"{name} {key}"] = {
                "check": {k: v for k, v in c.to_dict().items() if "covariance" not in k},
                "prediction": pred.to_dict(),
            }
    return rows


def validation(args, report, lays):
    """The covariance check of the optimal layouts and the long nominal hovers' saturation."""
    points: list[dict] = []
    rows = _covariance_rows(args, report, lays, points)
    sat_rows = _saturation_rows(args, report, lays, points)
    covariance_figure(points, report.out / "covariance.png")
    report.section(
        "Validation of the predicted covariance",
        "Independent hover runs started at hover with a burn-in discarded, so S2 is not used to generate "
        "the data. Linear: exact (Van Loan) discretisation at unit intensity. Nonlinear: CasADi RK4 "
        "plant, zero-order-hold control at 100 Hz, rotor clipping, W = 1e-4 I so that saturation and "
        "nonlinearity are negligible; and the sub-optimal layouts at the nominal intensity (200 Hz), "
        "where the nonlinearity and saturation show.",
    )
    report.table(
        "validation",
        [
            "payload",
            "layout",
            "simulator",
            "W",
            "runs",
            "s per run",
            "samples",
            "rel. Frobenius error",
            "max rel. diagonal error",
            "max diagonal std. error",
            "saturation fraction",
            "wall [s]",
        ],
        rows,
    )
    report.figure(
        "covariance.png",
        "Diagonal of the empirical vs predicted stationary covariance (12 states), "
        "optimal layouts at low noise and sub-optimal layouts at the nominal noise.",
    )
    report.section(
        "Saturation in long nominal hovers",
        f"{args.sat_runs} independent nonlinear hovers of {args.sat_duration:g} s at the nominal "
        "intensity: observed fraction of steps with any rotor command outside its limits (SE across "
        "runs) against the Gaussian prediction, and the covariance error at this noise level.",
    )
    report.table(
        "saturation_long",
        [
            "payload",
            "layout",
            "nominal margin",
            "observed",
            "std. error",
            "pred. lower",
            "pred. MC",
            "pred. union",
            "cov. rel. Frobenius",
            "cov. max rel. diagonal",
        ],
        sat_rows,
    )
