#!/usr/bin/env python3
"""The paper's flight experiments in silico (Bosio et al., Sec. IV), claim by claim.

Writes to ``--out`` (default ``./paper-results``): ``report.md`` (opening with the
findings table: every claim the paper makes about its experiments, the paper's
statement, the value predicted by the linear model's covariance S2 where it applies,
the simulated value with its standard error across independent seeds, and a verdict),
one CSV per table, PNG figures and ``results.json`` (``findings``, ``sensitivity``,
``layouts`` and every table).  The default run takes about a quarter of an hour on two cores
(see the timings at the top of ``report.md``); ``--quick`` about two minutes, and its
numbers are not for comparison.

Choices (see ``report.md`` for the numbers):

* **Disturbance model.**  Both readings of the paper's ``B_d``: ``physical`` (a force
  and a torque at O, through the mass and the inertia J(θ): the paper's definition of
  d and its "B_d depends on θ through the inertia") is the main one; ``unit`` (unit
  accelerations, the paper's literal ``B_d(4,1) = … = 1``) is reported beside it.
  Each reading has its own optimal layouts.
* **Layouts.**  Optimal: ``formulations.solve(problem, "nelder-mead", starts, seed)``.
  Sub-optimal (the paper's layout figure is empty, so these are rules, not fits):
  every sub-optimal layout is buildable (rotor keep-out and spacing, where the package
  checks them).  Panel A: of the two symmetric candidates "modules at the corners" and
  "modules at the edge midpoints", the one with the smaller margin (the other is the
  optimum or next to it).  Panel B, the paper's "symmetric layout": the buildable
  layout mirror-symmetric about the notch axis (one module on the axis, at 90° or 270°,
  the other two at ± 60°…175° from it, 5° steps) with the largest margin, i.e. the
  best a designer restricted to symmetric layouts could do.  Panel C: the buildable
  evenly spaced layout whose first angle is closest to 45°.  The sensitivity section
  shows how the predicted improvements change with these choices.
* **Noise.**  White noise ``W = s I`` at the package's nominal intensity for the
  reading (``casadi_codesign.simulation.NOMINAL_INTENSITY``); not fitted to the paper's
  RMSE.  Predicted % improvements are ratios of S2 entries, independent of ``s``.
* **Controllers** at 200 Hz, zero-order hold, rotors clipped; RK4 at the same step.
  ``lqr``: the design's H2 gain (hover, circle, the step).  ``lqi``: the same weights
  plus integrators on x, y, z and yaw (``casadi_codesign.control.lqi_design_gain``),
  for the wind and added-mass experiments, where a constant disturbance would otherwise
  leave a layout-independent offset; the step is reported with both.
* **Statistics.**  Each configuration is flown with seeds ``0 … runs-1`` (independent
  noise and gust streams); the sub-optimal and optimal layouts see the same seeds, so
  the % improvement is a paired ratio of means, ``100 (1 - mean(opt)/mean(sub))``, with
  its standard error by the delta method from the per-seed values (stored in
  ``results.json``).  The step and added-mass experiments are noise-free, so their
  numbers are deterministic (standard error 0); the added mass is also flown with noise
  over the seeds to count divergences.
* **H2 vs H∞** (panel B, optimal layout): γ* by γ-iteration, H∞ gains at 1.01, 1.1 and
  1.5 γ*; ten-minute hovers at the nominal noise, several seeds.
"""

from __future__ import annotations

import argparse
import math
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from casadi_codesign import Problem, formulations, load_payload  # noqa: E402
from casadi_codesign.control.hinf import hinf_design_gain  # noqa: E402
from casadi_codesign.control.lqr import INTEGRAL_WEIGHT, lqi_design_gain  # noqa: E402
from casadi_codesign.errors import CodesignError  # noqa: E402
from casadi_codesign.files import atomic_write_bytes, write_json_atomic  # noqa: E402
from casadi_codesign.plots.layout import draw_layout, pyplot, save_figure  # noqa: E402
from casadi_codesign.simulation import (  # noqa: E402
    NOMINAL_INTENSITY,
    ClosedLoop,
    Wind,
    added_mass_metrics,
    default_added_mass_position,
    scenario_options,
    steady_offset,
    step_metrics,
    tracking_metrics,
)
from casadi_codesign.simulation.monte_carlo import covariance_check, predicted_saturation  # noqa: E402

READINGS = ("physical", "unit")
MAIN = "physical"
PANELS = ("panel-a", "panel-b", "panel-c")
CHANNELS = ("x", "y", "z", "yaw", "pitch", "roll")  # the paper's row order
STATE_INDEX = {"x": 0, "y": 1, "z": 2, "roll": 6, "pitch": 7, "yaw": 8}
UNITS = {"x": "m", "y": "m", "z": "m", "yaw": "rad", "pitch": "rad", "roll": "rad"}
CORNERS = [45.0, 135.0, 225.0, 315.0]
MIDPOINTS = [0.0, 90.0, 180.0, 270.0]
#: Mirror-symmetric layouts of panel B searched: one module on the notch axis (at 90° or 270°), the
#: other two at ± the half-opening (first, last, step; degrees).
SYMMETRIC_B_HALF = (60.0, 175.0, 5.0)
EVEN_C = [45.0, 165.0, 285.0]
ADDED_MASS_FRACTION = {"panel-a": 0.10, "panel-b": 0.07}
# The paper's Tables II and III (flight data, RMSE averaged over five trials): S-opt., Opt., and the printed %.
PAPER_HOVER = {
    "panel-a": {
        "x": (0.284, 0.1390, 51),
        "y": (0.1440, 0.0775, 46),
        "z": (0.0713, 0.0674, 5.5),
        "yaw": (0.0547, 0.0537, 1.8),
        "pitch": (0.0235, 0.0163, 31),
        "roll": (0.0213, 0.0149, 30),
    },
    "panel-b": {
        "x": (0.320, 0.0547, 83),
        "y": (0.1240, 0.0909, 27),
        "z": (0.0690, 0.0619, 10),
        "yaw": (0.0687, 0.0608, 12),
        "pitch": (0.0231, 0.0146, 37),
        "roll": (0.0206, 0.0161, 21),
    },
}
PAPER_WIND = {
    "panel-a": {
        "x": (0.6374, 0.216, 66),
        "y": (0.1520, 0.1373, 9.6),
        "z": (0.5203, 0.465, 10.5),
        "yaw": (0.1168, 0.0890, 24),
        "pitch": (0.0257, 0.0182, 29),
        "roll": (0.0232, 0.0156, 33),
    },
    "panel-b": {
        "x": (None, 0.1285, None),
        "y": (None, 0.1144, None),
        "z": (None, 0.0773, None),
        "yaw": (None, 0.1031, None),
        "pitch": (None, 0.0282, None),
        "roll": (None, 0.0407, None),
    },
}
#: A predicted improvement below this (percentage points) means the axis does not see the layout.
DECOUPLED_PP = 0.5


# ---------------------------------------------------------------------- statistics
def mean_se(values) -> tuple[float | None, float | None]:
    """Mean and its standard error ``std(ddof=1)/√n`` across independent runs."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return None, None
    return float(v.mean()), (float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else None)


def paired_improvement(sub, opt) -> tuple[float | None, float | None]:
    r"""``100 (1 - mean(opt)/mean(sub))`` and its delta-method standard error.

    ``sub[i]`` and ``opt[i]`` come from the same seed ``i``; seeds are independent, so
    with :math:`R = \bar o/\bar s`, :math:`\mathrm{se}(R) = \mathrm{sd}(o_i - R s_i) / (\sqrt n\,\bar s)`.
    """
    s, o = np.asarray(sub, dtype=float), np.asarray(opt, dtype=float)
    ok = np.isfinite(s) & np.isfinite(o)
    s, o = s[ok], o[ok]
    if s.size == 0 or s.mean() == 0:
        return None, None
    R = o.mean() / s.mean()
    se = float(np.std(o - R * s, ddof=1) / (math.sqrt(s.size) * s.mean())) if s.size > 1 else None
    return float(100.0 * (1.0 - R)), (None if se is None else 100.0 * se)


def predicted_improvement(S2_sub: np.ndarray, S2_opt: np.ndarray, channel: str) -> float:
    """``100 (1 - σ_opt/σ_sub)`` from the Lyapunov covariances (any common intensity ``s I``)."""
    i = STATE_INDEX[channel]
    return float(100.0 * (1.0 - math.sqrt(S2_opt[i, i] / S2_sub[i, i])))


# ---------------------------------------------------------------------- formatting and output
def fmt(v, digits=4):
    if v is None:
        return "N/A"
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(v)
    if not math.isfinite(v):
        return str(v)
    return f"{v:.{digits}g}"


def pm(value, se, digits=3, unit=""):
    if value is None:
        return "N/A"
    text = f"{value:.{digits}g}{unit}"
    if se == 0:
        text += " (noise-free)"
    elif se is not None:
        text += f" ± {se:.2g}{unit}"
    return text


def md_table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(c).replace("|", "/") for c in row) + " |" for row in rows]
    return "\n".join(lines)


def write_csv(path: Path, header, rows) -> None:
    def cell(c):
        text = "" if c is None else str(c)
        return f'"{text}"' if "," in text else text

    text = ",".join(header) + "\n" + "\n".join(",".join(cell(c) for c in r) for r in rows) + "\n"
    atomic_write_bytes(path, text.encode())


class Report:
    def __init__(self, out: Path):
        self.out = out
        self.parts: list[str] = []
        self.data: dict = {}

    def section(self, title, text=""):
        self.parts.append(f"\n## {title}\n\n{text}".rstrip() + "\n")

    def text(self, text):
        self.parts.append(text.rstrip() + "\n")

    def table(self, name, header, rows, caption=""):
        write_csv(self.out / f"{name}.csv", header, rows)
        self.parts.append((f"{caption}\n\n" if caption else "") + md_table(header, rows) + f"\n\n(`{name}.csv`)\n")

    def figure(self, name, caption):
        self.parts.append(f"![{caption}]({name})\n\n*{caption}*\n")

    def write(self, header, findings_md):
        atomic_write_bytes(self.out / "report.md", (header + findings_md + "\n".join(self.parts)).encode())
        write_json_atomic(self.out / "results.json", self.data)


def log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


# ---------------------------------------------------------------------- layouts
def buildability(problem, ev) -> dict:
    """Spacing and, where the package computes it, payload clearance of a layout."""
    out = {"spacing_violation": float(problem.spacing_violation(ev.theta))}
    clearance = getattr(ev, "payload_clearance", None)
    if callable(clearance):
        clearance = clearance()
    if clearance is not None:
        out["payload_clearance"] = float(clearance)
    built = getattr(ev, "buildable", None)
    if built is None:
        built = out["spacing_violation"] == 0.0 and out.get("payload_clearance", 0.0) >= 0.0
    out["buildable"] = bool(built)
    return out


def symmetric_b(axis: float, half: float) -> list[float]:
    return [axis, (axis + half) % 360.0, (axis - half) % 360.0]


def evaluate_candidates(problem, candidates: dict) -> tuple[dict, dict]:
    """Evaluations and buildability of candidate layouts (degrees); layouts the pipeline rejects are left out."""
    evals, built = {}, {}
    for label, deg in candidates.items():
        try:
            ev = problem.evaluate(np.radians(deg))
        except CodesignError:
            continue
        evals[label], built[label] = ev, buildability(problem, ev)
    return evals, built


def admissible_angles(problem) -> np.ndarray:
    """Whole-degree angles (360,) at which a module clears the payload, from the package's per-module
    clearances of evenly spaced layouts; all True where the package has no keep-out check."""
    n = problem.n_modules
    ok = np.ones(360, dtype=bool)
    for offset in range(360 // n):
        deg = [(offset + k * 360 // n) % 360 for k in range(n)]
        try:
            ev = problem.evaluate(np.radians(deg))
        except CodesignError:
            continue
        parts = getattr(getattr(ev, "clearance", None), "part_clearances", None)
        if parts is None:
            return ok
        for k, d in enumerate(deg):
            ok[d] = float(np.min(parts[k])) >= 0.0
    return ok


def choose_layouts(args, reading: str) -> dict:
    """Optimal and sub-optimal layouts of every panel under one disturbance reading."""
    out = {}
    for name in PANELS:
        payload, n = load_payload(name)
        problem = Problem(payload, n, disturbance=reading)
        t0 = time.perf_counter()
        design = formulations.solve(
            problem, "nelder-mead", starts=args.starts, seed=args.seed, max_evaluations=args.max_evaluations
        )
        wall = time.perf_counter() - t0
        opt = design.evaluation
        if name == "panel-a":
            evals, built = evaluate_candidates(problem, {"corners": CORNERS, "edge midpoints": MIDPOINTS})
            order = sorted(evals, key=lambda k: (not built[k]["buildable"], evals[k].margin_closed_form))
            rule = "of corners and edge midpoints, the buildable one with the smaller margin"
            sub_label = order[0]
        elif name == "panel-b":
            grid = {
                f"symmetric {a:.0f}° ± {h:.0f}°": symmetric_b(a, h)
                for a in (90.0, 270.0)
                for h in np.arange(SYMMETRIC_B_HALF[0], SYMMETRIC_B_HALF[1] + 1e-9, SYMMETRIC_B_HALF[2])
            }
            evals, built = evaluate_candidates(problem, grid)
            ok = [k for k in evals if built[k]["buildable"]] or list(evals)
            sub_label = max(ok, key=lambda k: evals[k].margin_closed_form)
            rule = (
                "the buildable mirror-symmetric layout (one module on the notch axis, the other two mirrored) "
                "with the largest margin: the best a designer restricted to symmetric layouts could do"
            )
            # Keep, for the sensitivity table, every third buildable one, the chosen one and the evenly spaced two.
            keep = set(ok[::3]) | {sub_label, "symmetric 90° ± 120°", "symmetric 270° ± 120°"}
            evals = {k: v for k, v in evals.items() if k in keep}
            built = {k: built[k] for k in evals}
        else:
            target = np.asarray(EVEN_C)
            ok_angle = admissible_angles(problem)
            free = np.flatnonzero(ok_angle)
            moved = [
                float(free[np.argmin(np.abs((free - a + 180.0) % 360.0 - 180.0))]) if free.size else a for a in target
            ]
            sub_label = (
                "evenly spaced from 45°"
                if np.allclose(moved, target)
                else "evenly spaced from 45°, moved to clear the payload ("
                + ", ".join(f"{a:.0f}°" for a in moved)
                + ")"
            )
            evals, built = evaluate_candidates(problem, {sub_label: moved})
            rule = (
                "evenly spaced from 45°, each module moved to the nearest angle (1° grid) at which it clears "
                "the payload"
            )
        out[name] = {
            "problem": problem,
            "opt": opt,
            "sub": evals[sub_label],
            "sub_label": sub_label,
            "rule": rule,
            "candidates": evals,
            "candidate_build": built,
            "opt_build": buildability(problem, opt),
            "evaluations": design.evaluations,
            "seconds": wall,
        }
        log(
            f"{reading} {name}: optimal {np.degrees(opt.theta).round(2)} deg margin {opt.margin_closed_form:.4f}; "
            f"sub-optimal {sub_label} margin {evals[sub_label].margin_closed_form:.4f} ({wall:.1f} s)"
        )
    return out


# ---------------------------------------------------------------------- simulations
def loop_for(ev, controller: str) -> ClosedLoop:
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


def nominal_intensity(reading: str) -> float:
    """The package's nominal noise intensity for a disturbance reading (``W = s I``)."""
    from casadi_codesign.simulation import noise

    fn = getattr(noise, "nominal_intensity", None)
    return float(fn(reading)) if callable(fn) else float(NOMINAL_INTENSITY)


# ---------------------------------------------------------------------- findings
def verdict_improvement(paper, sim, se, predicted=None, channel="z"):
    """Verdict on a % improvement claim (judged on the simulation), and its reason."""
    v, reason = _verdict_improvement(paper, sim, se)
    if channel == "z" and predicted is not None and abs(predicted) < DECOUPLED_PP:
        reason += (
            "; the linear model predicts no effect (z does not see θ with the centre of mass at O): the "
            "simulated difference is nonlinear (thrust tilt)"
        )
    return v, reason


def _verdict_improvement(paper, sim, se):
    if sim is None:
        return "cannot be tested", "runs diverged"
    if se is None:
        return "cannot be tested", "a single seed gives no standard error"
    if abs(sim) <= 2 * se:
        if abs(paper) < 5:
            return "agrees", f"no significant difference ({sim:.1f} within 2 SE), the paper's is small too"
        return "disagrees", f"no significant difference ({sim:.1f} within 2 SE) where the paper has {paper:g} %"
    if np.sign(sim) != np.sign(paper):
        return "disagrees", "opposite sign"
    if abs(sim - paper) <= max(10.0, 0.5 * abs(paper)):
        return "agrees", "same sign and size (within 10 pp or half the paper's value)"
    return "agrees in direction only", f"same sign, {sim - paper:+.0f} pp from the paper"


def verdict_direction(expect_positive: bool, value, se, scale=1.0, what=""):
    """Verdict on "sub-optimal is worse by ``value``" (positive: the paper's direction).

    Noisy values (``se > 0``) must be beyond 2 SE; deterministic ones (``se == 0``) beyond
    0.5 % of ``scale`` (the size of the compared quantities), below which the two layouts
    are the same to the accuracy of the simulation and the metric.
    """
    if value is None:
        return "cannot be tested", "runs diverged or the metric is undefined"
    bound = 2 * se if se else 5e-3 * abs(scale)
    if abs(value) <= bound:
        return "disagrees", f"no difference{what} ({value:.3g} within ±{bound:.2g})"
    if (value > 0) == expect_positive:
        return "agrees", f"difference{what} in the paper's direction"
    return "disagrees", f"difference{what} opposite to the paper's"


class Findings:
    def __init__(self):
        self.rows: list[dict] = []

    def add(
        self, claim, paper, predicted, simulated, stderr, verdict, unit="", samples=None, seeds=None, unit_reading=None
    ):
        v, reason = verdict
        row = {
            "claim": claim,
            "paper": paper,
            "predicted": predicted,
            "simulated": simulated,
            "stderr": stderr,
            "verdict": v,
            "reason": reason,
            "unit": unit,
        }
        if samples is not None:
            row["samples"] = samples
            row["seeds"] = list(seeds)
        if unit_reading is not None:
            row["unit_reading"] = unit_reading
        if simulated is not None and stderr is not None and simulated != 0:
            row["stderr_below_tenth_of_effect"] = bool(stderr < 0.1 * abs(simulated))
        self.rows.append(row)
        return row

    def markdown(self):
        header = ["#", "Claim", "Paper", "Predicted (S2)", "Simulated ± SE", "Unit reading ± SE", "Verdict", "Why"]
        rows = []
        for i, r in enumerate(self.rows, 1):
            unit = r["unit"]
            pred = (
                "—"
                if r["predicted"] is None
                else (f"{r['predicted']:.3g}{unit}" if isinstance(r["predicted"], float) else str(r["predicted"]))
            )
            sim = r["simulated"] if isinstance(r["simulated"], str) else pm(r["simulated"], r["stderr"], 3, unit)
            ur = r.get("unit_reading")
            ur_text = "—" if ur is None else (ur if isinstance(ur, str) else pm(ur[0], ur[1], 3, unit))
            rows.append([i, r["claim"], r["paper"], pred, sim, ur_text, f"**{r['verdict']}**", r["reason"]])
        return md_table(header, rows)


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


# ---------------------------------------------------------------------- experiments
def layouts_section(args, report, lays):
    rows = []
    for reading in READINGS:
        lay = lays[reading]
        W = nominal_intensity(reading)
        for name in PANELS:
            for key in ("opt", "sub"):
                ev = lay[name][key]
                b = lay[name]["opt_build"] if key == "opt" else lay[name]["candidate_build"][lay[name]["sub_label"]]
                rms = np.sqrt(np.diag(W * ev.S2))
                rows.append(
                    [
                        reading,
                        name,
                        "Opt." if key == "opt" else f"S-opt. ({lay[name]['sub_label']})",
                        " ".join(f"{d:.1f}" for d in np.degrees(ev.theta)),
                        round(ev.margin_closed_form, 5),
                        round(ev.margin_closed_form / math.sqrt(W), 3),
                        b["spacing_violation"],
                        b.get("payload_clearance"),
                        b["buildable"],
                    ]
                    + [round(float(rms[STATE_INDEX[c]]), 4) for c in CHANNELS]
                )
    report.section(
        "Layouts",
        "Optimal layouts from multi-start Nelder–Mead "
        f"({args.starts} starts, seed {args.seed}) under each disturbance reading; sub-optimal layouts by "
        "the rules in the script's docstring. Margin in standard deviations at unit intensity and at the "
        "nominal intensity; predicted RMS from the Lyapunov equation at the nominal intensity. "
        "`payload clearance` (m) is reported where the package computes it.",
    )
    report.table(
        "designs",
        [
            "reading",
            "payload",
            "layout",
            "theta [deg]",
            "margin (unit W)",
            "margin (nominal W)",
            "spacing violation [m]",
            "payload clearance [m]",
            "buildable",
        ]
        + [f"pred. {c} [{UNITS[c]}]" for c in CHANNELS],
        rows,
    )
    report.data["layouts"] = {
        name: {
            "optimal": lays[MAIN][name]["opt"].theta.tolist(),
            "suboptimal": lays[MAIN][name]["sub"].theta.tolist(),
            "suboptimal_rule": lays[MAIN][name]["rule"],
            "suboptimal_label": lays[MAIN][name]["sub_label"],
            "disturbance": MAIN,
            "modules": lays[MAIN][name]["problem"].n_modules,
            "optimal_margin": lays[MAIN][name]["opt"].margin_closed_form,
            "suboptimal_margin": lays[MAIN][name]["sub"].margin_closed_form,
            "optimal_build": lays[MAIN][name]["opt_build"],
        }
        for name in PANELS
    }
    report.data["layouts_by_reading"] = {
        reading: {
            name: {
                "optimal": lays[reading][name]["opt"].theta.tolist(),
                "suboptimal": lays[reading][name]["sub"].theta.tolist(),
                "disturbance": reading,
                "suboptimal_label": lays[reading][name]["sub_label"],
                "nelder_mead_evaluations": lays[reading][name]["evaluations"],
                "nelder_mead_seconds": lays[reading][name]["seconds"],
            }
            for name in PANELS
        }
        for reading in READINGS
    }
    plt = pyplot()
    lay = lays[MAIN]
    fig, axes = plt.subplots(2, 3, figsize=(14, 10.5), layout="constrained")
    for j, name in enumerate(PANELS):
        for i, key in enumerate(("opt", "sub")):
            ev = lay[name][key]
            label = "optimal" if key == "opt" else f"sub-optimal ({lay[name]['sub_label']})"
            draw_layout(axes[i, j], ev, textwrap.fill(f"{name} {label}", 40) + f"\nmargin {ev.margin_closed_form:.4f}")
            if name in ADDED_MASS_FRACTION:
                pos, _ = added_mass_position(ev.problem.payload)
                axes[i, j].plot(pos[0], pos[1], "x", color="red", ms=14, mew=3, zorder=9, label="added mass")
            axes[i, j].legend(loc="lower left", fontsize=6, framealpha=0.8)
    fig.suptitle(
        f"Layouts under the {MAIN} disturbance reading (top: optimal, bottom: sub-optimal); rotor labels: "
        "hover thrust in N; red cross: where the mass is added",
        fontsize=10,
    )
    save_figure(fig, report.out / "layouts.png")
    report.figure(
        "layouts.png",
        f"Optimal (top) and sub-optimal (bottom) layouts, {MAIN} reading; the red cross "
        "marks where the added mass is attached.",
    )


def hover_tables(args, report, lays, runs, findings):
    """Tables II and III: paper, predicted, simulated with SE, for both readings."""
    for scenario, paper, table_name, title in (
        ("hover", PAPER_HOVER, "table2_hover", "Table II: hover without wind (LQR)"),
        ("wind", PAPER_WIND, "table3_wind", "Table III: hover in a 1 m/s wind (LQI)"),
    ):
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
                            f"{sum(s != 'ok' for s in sub['status'])}/{sum(s != 'ok' for s in opt['status'])}",
                        ]
                    )
        div = {
            f"{reading} {name} {key}": sum(s != "ok" for s in runs[reading][(scenario, name, key)]["status"])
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
        header = [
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
        report.table(table_name, header, rows)
        report.data[table_name] = {"header": header, "rows": rows, "diverged_runs": div}
    # Wind without integral action: the offset the LQI removes.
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
                            sum(s != "ok" for s in rec["status"]),
                        ]
                    )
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
        rows,
    )
    main = runs[MAIN]
    unit_runs = {"unit": runs["unit"]} if "unit" in runs else {}
    table_findings(findings, "Table II", "hover", PAPER_HOVER, main, lays[MAIN], unit_runs, lays.get("unit"))
    table_findings(findings, "Table III", "wind", PAPER_WIND, main, lays[MAIN], unit_runs, lays.get("unit"))
    for label, sc in (("with LQI", "wind"), ("with LQR", "wind-lqr")):
        st = main[(sc, "panel-b", "sub")]["status"]
        so = main[(sc, "panel-b", "opt")]["status"]
        n_div, n_opt = sum(s != "ok" for s in st), sum(s != "ok" for s in so)
        ustat = runs["unit"][(sc, "panel-b", "sub")]["status"] if "unit" in runs else None
        findings.add(
            f"Table III B: the sub-optimal layout cannot withstand the wind ({label})",
            "diverged in 5 of 5 trials",
            None,
            f"{n_div} of {len(st)} runs diverged (optimal: {n_opt})",
            None,
            ("agrees", "most runs diverge")
            if n_div > len(st) / 2
            else ("disagrees", "the sub-optimal layout survives the wind in this model"),
            unit_reading=None if ustat is None else f"{sum(s != 'ok' for s in ustat)} of {len(ustat)}",
        )
    # Mahalanobis over time in hover: the optimal keeps a larger distance.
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


def saturation_section(args, report, lays, runs):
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
                            sum(s != "ok" for s in rec["status"]),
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


def sensitivity(args, report, lays, runs):
    """Predicted % improvements under alternative sub-optimal layouts and disturbance readings."""
    rows, data = [], []
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(14, 4.8), layout="constrained")
    for ax, name in zip(axes, ("panel-a", "panel-b")):
        paper = np.array([PAPER_HOVER[name][c][2] for c in CHANNELS], dtype=float)
        width = 0.8 / 7
        ax.bar(np.arange(6) - 0.4 + width / 2, paper, width, color="k", label="paper (Table II)")
        bars = 1
        for reading in READINGS:
            lay = lays[reading][name]
            pairs = []
            if name == "panel-a":
                c, m = lay["candidates"]["corners"], lay["candidates"]["edge midpoints"]
                pairs += [("corners", c, "edge midpoints", m), ("edge midpoints", m, "corners", c)]
                pairs += [("optimum", lay["opt"], "corners", c), ("optimum", lay["opt"], "edge midpoints", m)]
            else:
                for label, ev in lay["candidates"].items():
                    pairs.append(("optimum", lay["opt"], label, ev))
            for o_label, o_ev, s_label, s_ev in pairs:
                pred = [predicted_improvement(s_ev.S2, o_ev.S2, ch) for ch in CHANNELS]
                mae = float(np.mean(np.abs(np.array(pred) - paper)))
                mae_noz = float(np.mean(np.abs(np.delete(np.array(pred) - paper, 2))))
                signs = int(sum(np.sign(p) == np.sign(q) for p, q in zip(pred, paper) if abs(p) >= DECOUPLED_PP))
                built = lay["candidate_build"][s_label]["buildable"]
                row = {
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
                data.append(row)
                rows.append(
                    [
                        name,
                        reading,
                        o_label,
                        s_label,
                        built,
                        round(o_ev.margin_closed_form, 4),
                        round(s_ev.margin_closed_form, 4),
                    ]
                    + [round(p, 1) for p in pred]
                    + [round(mae, 1), round(mae_noz, 1), signs]
                )
                if (name == "panel-a" and o_label != "optimum") or (name == "panel-b" and s_label == lay["sub_label"]):
                    if bars < 7:
                        ax.bar(
                            np.arange(6) - 0.4 + width * (bars + 0.5),
                            pred,
                            width,
                            color=f"C{bars - 1}",
                            label=f"{reading}: {o_label} vs {s_label}",
                        )
                        bars += 1
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xticks(np.arange(6), CHANNELS)
        ax.set_ylabel("RMSE improvement of the optimal [%]")
        ax.set_title(f"{name}: paper vs predicted (S2)", fontsize=10)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7, loc="upper right")
    save_figure(fig, report.out / "sensitivity.png")
    best = {}
    for name in ("panel-a", "panel-b"):
        cand = [r for r in data if r["panel"] == name and r["suboptimal_buildable"]]
        best[name] = min(cand, key=lambda r: r["mae_pp"])
    # Simulated MAE of the main tables, per reading.
    sim_mae = {}
    for reading in READINGS:
        for name in ("panel-a", "panel-b"):
            paper = np.array([PAPER_HOVER[name][c][2] for c in CHANNELS], dtype=float)
            sim = [
                paired_improvement(
                    channel_values(runs[reading][("hover", name, "sub")], c),
                    channel_values(runs[reading][("hover", name, "opt")], c),
                )[0]
                for c in CHANNELS
            ]
            sim_mae[f"{reading} {name}"] = (
                float(np.mean(np.abs(np.array(sim, dtype=float) - paper))) if all(s is not None for s in sim) else None
            )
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


def step_experiment(args, report, lays, findings):
    rows, res = [], {}
    for reading in READINGS:
        for controller in ("lqr", "lqi"):
            for key in ("sub", "opt"):
                ev = lays[reading]["panel-a"][key]
                r = loop_for(ev, controller).run(
                    scenario_options("step", ev, duration=args.step_duration, noise_intensity=0.0)
                )
                m = step_metrics(r)
                res[(reading, controller, key)] = (r, m)
                rows.append(
                    [
                        reading,
                        controller,
                        key,
                        m["overshoot_percent"],
                        m["settling_time"],
                        m["rise_time"],
                        float(np.max(np.abs(r.error[:, 2]))),
                        float(np.degrees(np.max(np.abs(r.state[:, 7])))),
                        m["steady_offset"],
                        r.saturation_fraction,
                        r.status,
                    ]
                )
    report.section(
        "Reference step (panel A)",
        "1 m step of the x reference at t = 1 s, noise-free (deterministic: "
        "no seed dependence). Settling: last entry into the ±5 % band; rise: 10–90 %.",
    )
    report.table(
        "step",
        [
            "reading",
            "controller",
            "layout",
            "overshoot [%]",
            "settling time [s]",
            "rise time [s]",
            "peak |z error| [m]",
            "peak |pitch| [deg]",
            "steady offset [m]",
            "saturation fraction",
            "status",
        ],
        rows,
    )
    for controller in ("lqr", "lqi"):
        (_, ms), (_, mo) = res[(MAIN, controller, "sub")], res[(MAIN, controller, "opt")]
        (_, ums), (_, umo) = res[("unit", controller, "sub")], res[("unit", controller, "opt")]
        d = ms["overshoot_percent"] - mo["overshoot_percent"]
        findings.add(
            f"Step A ({controller.upper()}): the optimal has less overshoot (S-opt. − Opt.)",
            "lower overshoot",
            None,
            d,
            0.0,
            verdict_direction(True, d, 0.0, max(ms["overshoot_percent"], mo["overshoot_percent"])),
            " pp",
            unit_reading=(ums["overshoot_percent"] - umo["overshoot_percent"], 0.0),
        )
        if ms["settling_time"] is not None and mo["settling_time"] is not None:
            d = ms["settling_time"] - mo["settling_time"]
            ud = (
                None
                if ums["settling_time"] is None or umo["settling_time"] is None
                else (ums["settling_time"] - umo["settling_time"], 0.0)
            )
            findings.add(
                f"Step A ({controller.upper()}): the optimal settles faster (S-opt. − Opt., ±5 % band)",
                "faster transient; S-opt. not recovered after 6 s",
                None,
                d,
                0.0,
                verdict_direction(True, d, 0.0, max(ms["settling_time"], mo["settling_time"])),
                " s",
                unit_reading=ud,
            )
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), layout="constrained")
    colours = {"sub": "C3", "opt": "C0"}
    for (reading, controller, key), (r, _) in res.items():
        if reading != MAIN:
            continue
        ls = "-" if controller == "lqr" else "--"
        lab = f"{'S-opt.' if key == 'sub' else 'Opt.'} {controller.upper()}"
        axes[0].plot(r.time, r.state[:, 0], ls, color=colours[key], label=lab)
        axes[1].plot(r.time, r.state[:, 2], ls, color=colours[key], label=lab)
        axes[2].plot(r.state[:, 0], r.state[:, 2], ls, color=colours[key], label=lab)
    axes[0].plot(r.time, r.reference[:, 0], "k:", label="reference")
    axes[0].set_ylabel("x [m]")
    axes[1].set_ylabel("z [m]")
    axes[2].set_xlabel("x [m]")
    axes[2].set_ylabel("z [m]")
    for ax in axes[:2]:
        ax.set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Panel A, 1 m step in x, noise-free, {MAIN} reading", fontsize=10)
    save_figure(fig, report.out / "step_panel-a.png")
    report.figure(
        "step_panel-a.png",
        "Panel A, 1 m step in x: x(t), z(t) and the x–z path (paper Fig. 7); red "
        "sub-optimal, blue optimal, solid LQR, dashed LQI.",
    )
    report.data["step"] = rows


def added_mass_position(payload) -> tuple[tuple[float, float, float], str]:
    """Where the mass goes: the package's default (two thirds of the way to the outline at 45°, 2 cm
    under the panel) when that point is on the panel; otherwise (panel B, whose notch it falls in) the
    middle of the panel's nearest stretch at the same height."""
    from matplotlib.path import Path as MplPath

    pos = default_added_mass_position(payload)
    outline = MplPath(payload.outline)
    if outline.contains_point(pos[:2]):
        return pos, "two thirds of the way to the outline at 45°"
    xs = np.linspace(payload.outline[:, 0].min(), payload.outline[:, 0].max(), 4001)
    inside = outline.contains_points(np.column_stack([xs, np.full_like(xs, pos[1])]))
    edges = np.flatnonzero(np.diff(np.r_[0, inside.astype(int), 0]))
    runs = [(xs[a], xs[b - 1]) for a, b in zip(edges[::2], edges[1::2])]
    lo, hi = min(runs, key=lambda r: min(abs(r[0] - pos[0]), abs(r[1] - pos[0])))
    return (0.5 * (lo + hi), pos[1], pos[2]), (
        "the 45° point falls in the notch: moved to the middle of the nearest part of the panel at the same height"
    )


def nearest_module(ev, position) -> int:
    centres = ev.module_centres[:2].T
    return int(np.argmin(np.linalg.norm(centres - np.asarray(position[:2]), axis=1)))


def added_mass_experiment(args, report, lays, findings):
    rows, res = [], {}
    for reading in READINGS:
        W = nominal_intensity(reading)
        for name in ("panel-a", "panel-b"):
            for controller in ("lqi", "lqr"):
                for key in ("sub", "opt"):
                    ev = lays[reading][name][key]
                    loop = loop_for(ev, controller)
                    pos, _ = added_mass_position(ev.problem.payload)
                    opts = scenario_options(
                        "added-mass",
                        ev,
                        duration=args.mass_duration,
                        noise_intensity=0.0,
                        added_mass_fraction=ADDED_MASS_FRACTION[name],
                        added_mass_position=pos,
                    )
                    r = loop.run(opts)
                    m = added_mass_metrics(r) if r.status == "ok" else {}
                    near = nearest_module(ev, opts.added_mass.position)
                    noisy = [
                        loop.run(
                            scenario_options(
                                "added-mass",
                                ev,
                                duration=args.mass_duration,
                                seed=s,
                                noise_intensity=W,
                                added_mass_position=pos,
                                added_mass_fraction=ADDED_MASS_FRACTION[name],
                            )
                        ).status
                        for s in range(args.mass_runs)
                    ]
                    res[(reading, name, controller, key)] = (r, m, near, noisy)
                    after = m.get("module_thrust_after", [])
                    before = m.get("module_thrust_before", [])
                    rows.append(
                        [
                            reading,
                            name,
                            controller,
                            key,
                            round(opts.added_mass.mass, 4),
                            r.status,
                            m.get("peak_position_deviation"),
                            m.get("peak_attitude_deviation_deg"),
                            m.get("recovery_time"),
                            m.get("steady_offset"),
                            m.get("module_thrust_spread_before"),
                            m.get("module_thrust_spread_after"),
                            near + 1,
                            after[near] - before[near] if after and before else None,
                            m.get("min_mahalanobis_after"),
                            f"{sum(s != 'ok' for s in noisy)}/{len(noisy)}",
                        ]
                    )
    where = "; ".join(
        f"{name}: ({', '.join(f'{c:.3f}' for c in added_mass_position(lays[MAIN][name]['opt'].problem.payload)[0])}) m, "
        f"{added_mass_position(lays[MAIN][name]['opt'].problem.payload)[1]}"
        for name in ADDED_MASS_FRACTION
    )
    report.section(
        "Added mass (disturbance rejection)",
        "A point mass (10 % of the total on A, 7 % on B) is attached at t = 2 s 2 cm under the panel ("
        f"payload frame, {where}); the controller keeps its design gain. Noise-free run "
        "(deterministic), plus the number of runs with nominal noise (seeds 0…) that diverge. Peak "
        "deviation of position and attitude after attachment; recovery: within 10 % of the peak "
        "deviation from the final steady state; steady offset: mean position error over the last tenth; "
        "thrust spread: max − min of the per-module mean thrusts; nearest module: the one closest to the "
        "mass, and the rise of its steady thrust.",
    )
    report.table(
        "added_mass",
        [
            "reading",
            "payload",
            "controller",
            "layout",
            "mass [kg]",
            "status",
            "peak deviation [m]",
            "peak attitude [deg]",
            "recovery [s]",
            "steady offset [m]",
            "thrust spread before [N]",
            "thrust spread after [N]",
            "nearest module",
            "nearest module thrust rise [N]",
            "min Mahalanobis after",
            "diverged with noise",
        ],
        rows,
    )
    report.data["added_mass"] = rows
    for name in ("panel-a", "panel-b"):
        p = name[-1].upper()
        (_, ms, ns, noisy_s), (_, mo, no, _) = res[(MAIN, name, "lqi", "sub")], res[(MAIN, name, "lqi", "opt")]
        u = (res[("unit", name, "lqi", "sub")], res[("unit", name, "lqi", "opt")])
        if ms and mo:
            ratio = ms["peak_position_deviation"] / mo["peak_position_deviation"]
            ur = (
                u[0][1]["peak_position_deviation"] / u[1][1]["peak_position_deviation"] if u[0][1] and u[1][1] else None
            )
            ok = 1.5 <= ratio <= 2.5
            findings.add(
                f"Added mass {p} (LQI): the sub-optimal's peak deviation is nearly double the optimal's "
                "(ratio S-opt./Opt.)",
                "≈ 2",
                None,
                ratio,
                0.0,
                ("agrees", "ratio within 1.5–2.5")
                if ok
                else ("agrees in direction only", "sub-optimal larger, not double")
                if ratio > 1
                else ("disagrees", "the optimal deviates as much or more"),
                "",
                unit_reading=None if ur is None else (ur, 0.0),
            )
            for metric, claim, unit in (
                ("peak_attitude_deviation_deg", "lower attitude oscillation (peak roll/pitch, S-opt. − Opt.)", " °"),
                ("recovery_time", "recovers more quickly (recovery time, S-opt. − Opt.)", " s"),
                ("module_thrust_spread_after", "more even thrust (module thrust spread after, S-opt. − Opt.)", " N"),
            ):
                if ms.get(metric) is None or mo.get(metric) is None:
                    findings.add(
                        f"Added mass {p} (LQI): {claim}",
                        "optimal better",
                        None,
                        None,
                        None,
                        ("cannot be tested", "the metric is undefined (no recovery)"),
                        unit,
                    )
                    continue
                d = ms[metric] - mo[metric]
                findings.add(
                    f"Added mass {p} (LQI): {claim}",
                    "optimal better",
                    None,
                    d,
                    0.0,
                    verdict_direction(True, d, 0.0, max(abs(ms[metric]), abs(mo[metric]))),
                    unit,
                )
            rise_s = ms["module_thrust_after"][ns] - ms["module_thrust_before"][ns]
            rise_o = mo["module_thrust_after"][no] - mo["module_thrust_before"][no]
            findings.add(
                f"Added mass {p} (LQI): the module nearest the mass works harder in the sub-optimal layout "
                "(rise of its steady thrust, S-opt. − Opt.)",
                "higher in S-opt.",
                None,
                rise_s - rise_o,
                0.0,
                verdict_direction(True, rise_s - rise_o, 0.0, max(abs(rise_s), abs(rise_o))),
                " N",
            )
            d = mo["min_mahalanobis_after"] - ms["min_mahalanobis_after"]
            findings.add(
                f"Added mass {p} (LQI): the optimal keeps a larger Mahalanobis distance (min after, Opt. − S-opt.)",
                "greater for the optimal",
                None,
                d,
                0.0,
                verdict_direction(
                    True, d, 0.0, max(abs(ms["min_mahalanobis_after"]), abs(mo["min_mahalanobis_after"]))
                ),
                " σ",
            )
        if name == "panel-b":
            n_div = sum(s != "ok" for s in noisy_s)
            findings.add(
                "Added mass B: the sub-optimal layout mostly fails to re-stabilise (LQI, nominal noise)",
                "most of the time",
                None,
                f"{n_div} of {len(noisy_s)} runs diverged",
                None,
                ("agrees", "most runs diverge")
                if n_div > len(noisy_s) / 2
                else ("disagrees", "the sub-optimal layout recovers in this model"),
            )
        ex = {"S-opt.": res[(MAIN, name, "lqi", "sub")][0], "Opt.": res[(MAIN, name, "lqi", "opt")][0]}
        fn = f"added_mass_{name}.png"
        side_by_side(
            ex,
            report.out / fn,
            f"{name}: {ADDED_MASS_FRACTION[name]:.0%} of the total mass added at t = 2 s "
            f"(LQI, noise-free, {MAIN} reading)",
            event=2.0,
        )
        report.figure(
            fn,
            f"{name}, added mass: sub-optimal (left) and optimal (right); dashed line: attachment; "
            "thrust: mean per module with the band of its four rotors; bottom: least Mahalanobis "
            "distance (paper Fig. 9).",
        )


def circle_experiment(args, report, lays, findings):
    rows, res = [], {}
    for reading in READINGS:
        W = nominal_intensity(reading)
        for key in ("sub", "opt"):
            ev = lays[reading]["panel-c"][key]
            loop = loop_for(ev, "lqr")
            vals, ex = [], None
            for seed in range(args.runs):
                r = loop.run(
                    scenario_options("circle", ev, seed=seed, duration=args.circle_duration, noise_intensity=W)
                )
                vals.append(tracking_metrics(r)["rms_error_after_ramp"] if r.status == "ok" else np.nan)
                ex = ex or r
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
    pred = float(
        100
        * (
            1
            - math.sqrt(
                np.trace(lays[MAIN]["panel-c"]["opt"].S2[:3, :3]) / np.trace(lays[MAIN]["panel-c"]["sub"].S2[:3, :3])
            )
        )
    )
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
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.4), sharex=True, sharey=True)
    for ax, key, colour in zip(axes, ("sub", "opt"), ("C3", "C0")):
        r = res[(MAIN, key)][1]
        ax.plot(r.reference[:, 0], r.reference[:, 1], "k:", label="reference")
        ax.plot(r.state[:, 0], r.state[:, 1], color=colour, lw=1, label="flown (seed 0)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_title(
            f"{'sub-optimal' if key == 'sub' else 'optimal'}: RMS error {pm(*mean_se(res[(MAIN, key)][0]), 3)} m",
            fontsize=9,
        )
        ax.legend(fontsize=7, loc="lower left")
    axes[0].set_ylabel("y [m]")
    save_figure(fig, report.out / "circle_panel-c.png")
    report.figure(
        "circle_panel-c.png",
        "Panel C, circle: horizontal paths of seed 0, sub-optimal (left) and optimal (right) (paper Fig. 8).",
    )
    report.data["circle"] = rows


def hinf_experiment(args, report, lays, findings):
    ev = lays[MAIN]["panel-b"]["opt"]
    W = nominal_intensity(MAIN)
    controllers = [("H2 (LQR)", None, None)]
    best = None
    for factor in (1.01, 1.1, 1.5):
        best, used = hinf_design_gain(ev, factor)
        controllers.append((f"H∞ {factor:g} γ*", used, factor))
    seeds = range(args.hinf_runs)
    recs = {}
    rows = []
    for label, sol, factor in controllers:
        loop = ClosedLoop(ev) if sol is None else ClosedLoop(ev, sol.K, "hinf")
        rec = fly(loop, ev, "hover", seeds, args.hinf_duration, noise_intensity=W)
        recs[label] = rec
        pred = np.sqrt(np.diag(loop.predicted_covariance(W)))
        sat, sat_se = mean_se(rec["saturation"])
        rows.append(
            [label, factor, f"{sum(s != 'ok' for s in rec['status'])}/{len(rec['status'])}"]
            + [pm(*mean_se(channel_values(rec, c)), 3) for c in CHANNELS]
            + [round(float(pred[STATE_INDEX[c]]), 4) for c in CHANNELS]
            + [pm(sat, sat_se, 3), round(float(np.linalg.norm(loop.K, 2)), 1)]
        )
    h2 = recs["H2 (LQR)"]
    ratio_rows = []
    for label, _sol, _factor in controllers[1:]:
        rec = recs[label]
        red = []
        for c in CHANNELS:
            d, se = paired_improvement(channel_values(rec, c), channel_values(h2, c))
            red.append((d, se))
        ratio_rows.append([label] + [pm(d, se, 3) for d, se in red] + [pm(*mean_se(rec["saturation"]), 3)])
        sat = mean_se(rec["saturation"])[0]
        n_div = sum(s != "ok" for s in rec["status"])
        n_div_h2 = sum(s != "ok" for s in h2["status"])
        if n_div:
            findings.add(
                f"H2 vs H∞ ({label}, panel B optimal): H2 RMSE at least 50 % lower",
                "≥ 50 % on every axis",
                None,
                f"{n_div} of {len(rec['status'])} H∞ runs diverged (saturated {sat:.0%} of steps), "
                f"H2: {n_div_h2} diverged",
                None,
                ("agrees", "the H∞ loop saturates and diverges, H2 does not")
                if n_div_h2 == 0
                else ("cannot be tested", "both controllers diverge"),
            )
            continue
        worst = min((d for d, _ in red if d is not None), default=None)
        wi = [d for d, _ in red].index(worst) if worst is not None else 0
        findings.add(
            f"H2 vs H∞ ({label}, panel B optimal): H2 RMSE at least 50 % lower on every axis "
            f"(smallest reduction: {CHANNELS[wi]}; H∞ saturated {sat:.1%} of steps)",
            "≥ 50 %",
            None,
            worst,
            red[wi][1],
            ("agrees", "every axis at least 50 % lower")
            if worst is not None and worst >= 50
            else ("disagrees", f"H2 reduction only {worst:.0f} % on {CHANNELS[wi]}")
            if worst is not None
            else ("cannot be tested", "runs diverged"),
            " %",
            samples={"hinf": channel_values(rec, CHANNELS[wi]), "h2": channel_values(h2, CHANNELS[wi])},
            seeds=seeds,
        )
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
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.2), gridspec_kw={"width_ratios": [3, 1]}, layout="constrained")
    width = 0.8 / len(controllers)
    for i, (label, _, _) in enumerate(controllers):
        vals = [mean_se(channel_values(recs[label], c)) for c in CHANNELS]
        n_div = sum(st != "ok" for st in recs[label]["status"])
        axes[0].bar(
            np.arange(6) - 0.4 + width * (i + 0.5),
            [v[0] or 0 for v in vals],
            width,
            yerr=[v[1] or 0 for v in vals],
            color=f"C{i}",
            capsize=2,
            label=label + (f" ({n_div} of {len(recs[label]['status'])} runs diverged)" if n_div else ""),
        )
        for k, v in enumerate(vals):
            if v[0] is None:
                axes[0].text(
                    k - 0.4 + width * (i + 0.5),
                    0.02,
                    "diverged",
                    rotation=90,
                    ha="center",
                    va="bottom",
                    fontsize=7,
                    color=f"C{i}",
                    transform=axes[0].get_xaxis_transform(),
                )
        axes[1].bar(i, mean_se(recs[label]["saturation"])[0], color=f"C{i}")
    axes[0].set_xticks(np.arange(6), [f"{c} [{UNITS[c]}]" for c in CHANNELS])
    axes[0].set_yscale("log")
    axes[0].set_ylabel("RMSE")
    axes[0].legend(fontsize=7)
    axes[0].grid(alpha=0.3, axis="y")
    axes[1].set_xticks(
        range(len(controllers)), [c[0].replace(" (LQR)", "") for c in controllers], rotation=30, fontsize=7
    )
    axes[1].set_ylabel("saturation fraction")
    axes[1].grid(alpha=0.3, axis="y")
    save_figure(fig, report.out / "hinf.png")
    report.figure(
        "hinf.png",
        "Panel B optimal: RMSE per axis (mean ± SE) of H2 and the H∞ gains, and the fraction "
        "of steps with a saturated rotor.",
    )


def validation(args, report, lays):
    rows = []
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    markers = {"linear": "o", "nonlinear": "x"}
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
            ax.loglog(
                np.diag(c.predicted) / W,
                np.diag(c.empirical) / W,
                markers[sim],
                color=f"C{ci}",
                mfc="none",
                label=f"{name} Opt. {sim}, W = {W:g}",
            )
            report.data.setdefault("covariance", {})[f"{name} opt {sim}"] = c.to_dict()
    sat_rows = []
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
            sat_rows.append(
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
                ax.loglog(
                    np.diag(c.predicted) / W,
                    np.diag(c.empirical) / W,
                    "^",
                    color=f"C{ci + 2}",
                    mfc="none",
                    label=f"{name} S-opt. nonlinear, nominal W = {W:g}",
                )
            report.data.setdefault("saturation_long", {})[f"{name} {key}"] = {
                "check": {k: v for k, v in c.to_dict().items() if "covariance" not in k},
                "prediction": pred.to_dict(),
            }
    lim = ax.get_xlim()
    ax.plot(lim, lim, "k:", lw=1, label="empirical = predicted")
    ax.set_xlabel("predicted variance / W (Lyapunov S2)")
    ax.set_ylabel("empirical variance / W")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper left")
    save_figure(fig, report.out / "covariance.png")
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


# ---------------------------------------------------------------------- figures
def side_by_side(results: dict, path: Path, title: str, event: float | None = None, smooth: float = 0.0) -> Path:
    """Runs in columns (shared axes): position error, attitude error, module thrust (mean line with the band
    of its rotors), and one bottom row with every run's least Mahalanobis distance in distinct colours.

    ``smooth`` (s): moving-average window applied to the thrusts and the Mahalanobis distance (the raw
    distance is drawn faintly behind), so noisy runs stay readable.
    """
    from scipy.ndimage import uniform_filter1d

    plt = pyplot()

    def filt(a, r):
        w = int(round(smooth / r.options.control_period))
        return uniform_filter1d(a, size=w, axis=0, mode="nearest") if w > 1 else a

    labels = list(results)
    fig = plt.figure(figsize=(6.0 * len(labels), 10))
    gs = fig.add_gridspec(4, len(labels), hspace=0.35, wspace=0.12)
    axes = np.empty((3, len(labels)), dtype=object)
    for j in range(len(labels)):
        for i in range(3):
            axes[i, j] = fig.add_subplot(
                gs[i, j], sharex=axes[0, 0] if (i or j) else None, sharey=axes[i, 0] if j else None
            )
    bottom = fig.add_subplot(gs[3, :], sharex=axes[0, 0])
    run_colours = ["C3", "C0", "C2", "C4"]
    for j, label in enumerate(labels):
        r = results[label]
        e = r.error
        for k, (name, c) in enumerate(zip(("x", "y", "z"), ("C0", "C1", "C2"))):
            axes[0, j].plot(r.time, e[:, k], color=c, lw=0.8, label=name)
        for k, (name, c) in enumerate(zip(("roll", "pitch", "yaw"), ("C3", "C4", "C5"))):
            axes[1, j].plot(r.time, np.degrees(e[:, 6 + k]), color=c, lw=0.8, label=name)
        thrust = filt(r.thrust_applied, r).reshape(r.time.size, -1, 4)
        for m in range(thrust.shape[1]):
            axes[2, j].fill_between(
                r.time, thrust[:, m].min(axis=1), thrust[:, m].max(axis=1), color=f"C{m}", alpha=0.2, lw=0
            )
            axes[2, j].plot(r.time, thrust[:, m].mean(axis=1), color=f"C{m}", lw=1, label=f"module {m + 1}")
        axes[0, j].set_title(f"{label}" + ("" if r.status == "ok" else f" ({r.status}: {r.message})"), fontsize=10)
        colour = run_colours[j % len(run_colours)]
        if smooth:
            bottom.plot(r.time, r.mahalanobis, color=colour, lw=0.5, alpha=0.25)
        bottom.plot(
            r.time,
            filt(r.mahalanobis, r),
            color=colour,
            lw=1.2,
            label=label + (f" ({smooth:g} s moving average)" if smooth else ""),
        )
        if r.status != "ok" and r.time.size:
            for ax in axes[:, j]:
                ax.axvline(r.time[-1], color="r", lw=1)
    for j in range(len(labels)):
        if event is not None:
            for ax in axes[:, j]:
                ax.axvline(event, color="k", ls="--", lw=0.8)
        for i in range(3):
            axes[i, j].grid(alpha=0.3)
            if j:
                plt.setp(axes[i, j].get_yticklabels(), visible=False)
    if event is not None:
        bottom.axvline(event, color="k", ls="--", lw=0.8, label="mass attached")
    axes[0, 0].set_ylabel("position error [m]")
    axes[1, 0].set_ylabel("attitude error [deg]")
    axes[2, 0].set_ylabel(
        "thrust per rotor [N]\n(module mean, rotor band)" + (f"\n{smooth:g} s moving average" if smooth else "")
    )
    for i in range(3):
        axes[i, -1].legend(fontsize=7, loc="upper right", ncol=3)
    bottom.set_ylabel("least Mahalanobis\ndistance to saturation")
    bottom.axhline(0.0, color="0.4", ls=":", lw=0.8)
    bottom.set_xlabel("time [s]")
    bottom.grid(alpha=0.3)
    bottom.legend(fontsize=8, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=len(labels) + 1, frameon=False)
    fig.suptitle(title, fontsize=11)
    return save_figure(fig, path)


# ---------------------------------------------------------------------- main
def horizontal_mode(ev) -> tuple[float, float]:
    """Natural frequency (rad/s) and damping ratio of the oscillatory closed-loop mode that dominates the
    response of x to a step of the x reference (largest |residue/λ| of that transfer, repeated eigenvalues
    grouped)."""
    Af = ev.A - ev.B @ ev.K
    lam, V = np.linalg.eig(Af)
    b = np.linalg.solve(V, ev.B @ ev.K[:, 0])  # input direction of the x-reference step, modal coordinates
    contribution = np.abs(V[0] * b / lam)
    groups: dict = {}
    for i in np.flatnonzero(lam.imag > 1e-9):
        key = (round(lam[i].real, 6), round(lam[i].imag, 6))
        groups[key] = groups.get(key, 0.0) + contribution[i]
    re, im = max(groups, key=groups.get)
    mode = complex(re, im)
    return float(abs(mode)), float(-mode.real / abs(mode))


def model_limits(lays, runs) -> str:
    """Which of the paper's numbers the linear model can and cannot reproduce, and why (from this run's numbers)."""
    lay = lays[MAIN]
    z = {name: predicted_improvement(lay[name]["sub"].S2, lay[name]["opt"].S2, "z") for name in ("panel-a", "panel-b")}
    com = {name: float(np.linalg.norm(lay[name]["opt"].com[:2])) for name in ("panel-a", "panel-b")}
    (w_s, z_s), (w_o, z_o) = horizontal_mode(lay["panel-a"]["sub"]), horizontal_mode(lay["panel-a"]["opt"])
    off = {key: mean_se(runs[MAIN][("wind-lqr", "panel-a", key)]["offset"])[0] for key in ("sub", "opt")}
    b_sat = mean_se(runs[MAIN][("wind", "panel-b", "sub")]["saturation"])[0]
    b_div = sum(st != "ok" for st in runs[MAIN][("wind", "panel-b", "sub")]["status"])
    W = nominal_intensity(MAIN)
    lines = [
        "## What the linear model can and cannot reproduce",
        "",
        "* **Relative hover improvements (Table II)** are what S2 predicts; the nonlinear simulation follows the "
        "prediction on every axis the layout acts on (compare the two columns of the findings table). Their size "
        "depends on the unknown sub-optimal layouts and on the disturbance reading (see the sensitivity section).",
        f"* **z** (Table II/III): with the centre of mass at O (panel A: {com['panel-a'] * 1e3:.1f} mm from O) the "
        "height loop does not see θ, so S2 predicts no improvement "
        f"({z['panel-a']:+.2f} % on A); on B the centre of mass is {com['panel-b'] * 1e3:.0f} mm from O and S2 "
        f"predicts {z['panel-b']:+.1f} %. The simulated z differences on A are nonlinear (the thrust lost to tilt "
        "grows with the attitude variance), not a first-order effect of the layout.",
        f"* **The step** (panel A): the closed-loop mode that carries x has natural frequency {w_s:.3f} rad/s and "
        f"damping {z_s:.3f} for the sub-optimal layout and {w_o:.3f} rad/s, {z_o:.3f} for the optimal one"
        + (
            ". The damping is the same: the x loop is a chain of four integrators (x ← ẋ ← pitch ← pitch rate ← "
            "torque), whose LQR poles have a fixed angular pattern (Butterworth-like) whatever the inertia; the "
            "layout only scales their frequency. The two step responses are then the same curve stretched in "
            "time: equal overshoot, and the slower layout settles later. The paper's 'lower overshoot, faster "
            "transient' cannot come from this linear model with these layouts."
            if abs(z_s - z_o) < 0.01
            else ": the overshoot follows the damping, the settling the frequency and damping together."
        ),
        "* **The wind** (Table III) is a mean drag force plus gusts, not white noise: S2 says nothing about it. "
        f"Without integral action the mean wind leaves a steady offset of {fmt(off['sub'], 3)} m (S-opt.) and "
        f"{fmt(off['opt'], 3)} m (Opt.) on A, the same for both layouts, which dominates x RMSE; with LQI it is "
        "removed and the remaining differences are the layouts'.",
        f"* **Panel B's sub-optimal layout in wind**: it saturates {fmt(b_sat, 2)} of the controller steps with LQI "
        f"yet {b_div} of {len(runs[MAIN][('wind', 'panel-b', 'sub')]['status'])} runs diverge; the paper's failure "
        "in all five trials needs more than the modelled drag (larger gusts, the flight space's recirculation, "
        "delays, estimation noise), which the model does not have.",
        f"* **Absolute RMSE values** are not comparable: the noise intensity (W = {W:g} I) is a modelling choice, "
        "not fitted to the flights, and the flights include estimation noise and delays.",
        "* **H2 vs H∞**: the claim compares controllers under the same white noise, which the model has, so it is "
        "tested directly (findings above, per γ with its saturation fraction).",
        "",
    ]
    return "\n".join(lines) + "\n"


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="paper-results", help="output folder (default ./paper-results)")
    p.add_argument(
        "--quick",
        action="store_true",
        help="two Nelder-Mead starts, 4 seeds of 30 s (about two minutes); numbers not for comparison",
    )
    p.add_argument(
        "--smoke",
        action="store_true",
        help="tiny budgets and seconds-long runs: checks that everything runs (numbers meaningless)",
    )
    p.add_argument(
        "--starts", type=int, default=None, help="Nelder-Mead starts per payload and reading (default 6, quick 2)"
    )
    p.add_argument("--seed", type=int, default=0, help="Nelder-Mead seed (default 0)")
    p.add_argument(
        "--max-evaluations",
        type=int,
        default=None,
        help="Nelder-Mead evaluation budget per start (default: the formulation's, 400 N)",
    )
    p.add_argument(
        "--runs", type=int, default=None, help="seeds per hover/wind/circle configuration (default 24, quick 4)"
    )
    p.add_argument("--hover-duration", type=float, default=None, help="s per hover/wind run (default 120, quick 30)")
    p.add_argument("--hinf-runs", type=int, default=None, help="seeds per H2/H∞ controller (default 4, quick 2)")
    p.add_argument("--hinf-duration", type=float, default=None, help="s per H2/H∞ run (default 600, quick 60)")
    args = p.parse_args(argv)
    for name in ("starts", "runs", "hinf_runs", "max_evaluations"):
        v = getattr(args, name)
        if v is not None and v < 1:
            p.error(f"--{name.replace('_', '-')} must be a positive integer")
    for name in ("hover_duration", "hinf_duration"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v > 0):
            p.error(f"--{name.replace('_', '-')} must be a positive number of seconds")
    q = args.quick or args.smoke
    args.starts = args.starts or (1 if args.smoke else 2 if q else 6)
    args.runs = args.runs or (2 if args.smoke else 4 if q else 24)
    args.hover_duration = args.hover_duration or (3.0 if args.smoke else 30.0 if q else 120.0)
    args.hinf_runs = args.hinf_runs or (2 if q else 4)
    args.hinf_duration = args.hinf_duration or (3.0 if args.smoke else 60.0 if q else 600.0)
    args.step_duration, args.mass_duration, args.mass_runs = 10.0, 15.0, (2 if args.smoke else 4 if q else 10)
    args.circle_duration = None
    args.cov_runs_linear = 50 if q else 200
    args.cov_runs_nonlinear = 10 if q else 40
    args.cov_duration = 40.0 if q else 100.0
    args.sat_runs = 4 if q else 20
    args.sat_duration = 30.0 if q else 100.0
    if args.smoke:
        args.max_evaluations = args.max_evaluations or 30
        args.step_duration, args.mass_duration, args.circle_duration = 4.0, 4.0, 4.0
        args.cov_runs_linear, args.cov_runs_nonlinear, args.cov_duration = 10, 2, 12.0
        args.sat_runs, args.sat_duration = 2, 12.0
    return args


def first_line(args) -> str:
    """The report's first line: a warning for ``--quick`` and ``--smoke`` runs, empty otherwise."""
    if args.smoke:
        return (
            "**SMOKE RUN: these numbers are not for comparison** (seconds-long runs; checks that everything runs).\n\n"
        )
    if args.quick:
        return (
            "**QUICK RUN: these numbers are not for comparison** (too few seeds and too short runs for their "
            "standard errors to be small).\n\n"
        )
    return ""


def main(argv=None) -> int:
    args = parse(argv)
    if args.quick or args.smoke:
        print(first_line(args).strip().replace("**", ""), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = Report(out)
    findings = Findings()
    t0 = time.perf_counter()
    timings = {}

    def timed(label, fn, *a):
        t = time.perf_counter()
        value = fn(*a)
        timings[label] = time.perf_counter() - t
        log(f"{label}: {timings[label]:.1f} s")
        return value

    lays = timed("layouts", lambda: {reading: choose_layouts(args, reading) for reading in READINGS})
    layouts_section(args, report, lays)
    runs = timed(
        "hover and wind", lambda: {reading: hover_and_wind(args, lays[reading], reading) for reading in READINGS}
    )
    hover_tables(args, report, lays, runs, findings)
    saturation_section(args, report, lays, runs)
    best, sim_mae = timed("sensitivity", sensitivity, args, report, lays, runs)
    timed("step", step_experiment, args, report, lays, findings)
    timed("added mass", added_mass_experiment, args, report, lays, findings)
    timed("circle", circle_experiment, args, report, lays, findings)
    timed("H2 vs H-infinity", hinf_experiment, args, report, lays, findings)
    timed("covariance validation", validation, args, report, lays)
    total = time.perf_counter() - t0
    report.data["findings"] = findings.rows
    report.data["timings_seconds"] = timings
    report.data["settings"] = {
        **vars(args),
        "nominal_intensity": {r: nominal_intensity(r) for r in READINGS},
        "integral_weight": INTEGRAL_WEIGHT,
        "main_reading": MAIN,
    }
    counts = {}
    for r in findings.rows:
        counts[r["verdict"]] = counts.get(r["verdict"], 0) + 1
    noisy = [r for r in findings.rows if "stderr_below_tenth_of_effect" in r]
    small = [r["claim"] for r in noisy if not r["stderr_below_tenth_of_effect"]]
    quick_line = first_line(args)
    header = (
        f"{quick_line}# The paper's experiments in silico, claim by claim\n\n"
        f"Generated by `scripts/reproduce_paper.py{' --smoke' if args.smoke else ' --quick' if args.quick else ''}` "
        f"in {total:.0f} s ({', '.join(f'{k} {v:.0f} s' for k, v in timings.items())}). Main disturbance reading: "
        f"`{MAIN}` (force and torque at O); the `unit` reading beside it. Nominal noise W = "
        f"{', '.join(f'{nominal_intensity(r):g} I ({r})' for r in READINGS)}; controller 200 Hz; integral weight "
        f"κ = {INTEGRAL_WEIGHT} 1/s. Wind: {Wind()}.\n\n"
        "## Findings\n\n"
        f"Verdicts: {', '.join(f'{v} {n}' for v, n in sorted(counts.items()))}. Simulated: mean ± standard error "
        f"across {args.runs} independent seeds (hover, wind, circle; {args.hinf_runs} for H∞), paired by seed; the "
        "step and added mass are noise-free runs, deterministic (SE 0). The standard error is below a tenth of the "
        f"simulated effect for {len(noisy) - len(small)} of the {len(noisy)} noisy findings"
        + (f"; not for: {'; '.join(small)} (small effects)" if small else "")
        + ". Predicted: from the Lyapunov "
        "covariance S2 of the two layouts (white noise, no saturation); '—' where S2 says nothing about the claim. "
        "A claim 'agrees' when the simulated effect has the paper's sign, is beyond 2 SE, and is within 10 pp or "
        "half the paper's value; 'agrees in direction only' when only the sign matches.\n\n"
    )
    report.write(header, findings.markdown() + "\n\n" + model_limits(lays, runs))
    log(f"wrote {out / 'report.md'} ({total:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
