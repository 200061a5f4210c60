"""The layouts flown: optimal ones from Nelder–Mead, sub-optimal ones by rule, and the report's Layouts section.

The sub-optimal rules (the paper's layout figure is empty, so these are rules, not fits) are
described in the docstring of ``scripts/reproduce_paper.py``: panel A the smaller-margin of
corners and edge midpoints, panel B the best buildable mirror-symmetric layout, panel C the
evenly spaced layout from 45° moved to clear the payload.  :mod:`.out_of_sample` may then replace
A's and B's by the layout identified from the paper's sub-optimal column (:mod:`.identify`).
"""

from __future__ import annotations

import math
import time

import numpy as np

from .. import Problem, formulations, load_payload
from ..errors import CodesignError
from .added_mass import added_mass_position
from .cases import ADDED_MASS_FRACTION, CHANNELS, MAIN, PANELS, READINGS, STATE_INDEX, UNITS
from .figures import layouts_figure
from .flights import nominal_intensity
from .report import log

__all__ = [
    "CORNERS",
    "EVEN_C",
    "MIDPOINTS",
    "SYMMETRIC_B_HALF",
    "admissible_angles",
    "buildability",
    "choose_layouts",
    "evaluate_candidates",
    "layouts_section",
    "symmetric_b",
]

CORNERS = [45.0, 135.0, 225.0, 315.0]
MIDPOINTS = [0.0, 90.0, 180.0, 270.0]
#: Mirror-symmetric layouts of panel B searched: one module on the notch axis (at 90° or 270°), the
#: other two at ± the half-opening (first, last, step; degrees).
SYMMETRIC_B_HALF = (60.0, 175.0, 5.0)
EVEN_C = [45.0, 165.0, 285.0]


def buildability(problem, ev) -> dict:
    """Spacing violation, payload clearance and whether the layout can be built."""
    return {
        "spacing_violation": float(problem.spacing_violation(ev.theta)),
        "payload_clearance": float(ev.payload_clearance),
        "buildable": bool(ev.buildable),
    }


def symmetric_b(axis: float, half: float) -> list[float]:
    """Panel B's mirror-symmetric layout: one module at ``axis``, the other two at ``axis ± half`` (degrees)."""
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
    clearances of evenly spaced layouts."""
    n = problem.n_modules
    ok = np.ones(360, dtype=bool)
    for offset in range(360 // n):
        deg = [(offset + k * 360 // n) % 360 for k in range(n)]
        try:
            ev = problem.evaluate(np.radians(deg))
        except CodesignError:
            continue
        parts = ev.clearance.part_clearances
        for k, d in enumerate(deg):
            ok[d] = float(np.min(parts[k])) >= 0.0
    return ok


def _panel_a(problem):
    evals, built = evaluate_candidates(problem, {"corners": CORNERS, "edge midpoints": MIDPOINTS})
    order = sorted(evals, key=lambda k: (not built[k]["buildable"], evals[k].margin_closed_form))
    rule = "of corners and edge midpoints, the buildable one with the smaller margin"
    return order[0], rule, evals, built


def _panel_b(problem):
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
    return sub_label, rule, evals, built


def _panel_c(problem):
    target = np.asarray(EVEN_C)
    free = np.flatnonzero(admissible_angles(problem))
    moved = [float(free[np.argmin(np.abs((free - a + 180.0) % 360.0 - 180.0))]) if free.size else a for a in target]
    sub_label = (
        "evenly spaced from 45°"
        if np.allclose(moved, target)
        else "evenly spaced from 45°, moved to clear the payload (" + ", ".join(f"{a:.0f}°" for a in moved) + ")"
    )
    evals, built = evaluate_candidates(problem, {sub_label: moved})
    rule = "evenly spaced from 45°, each module moved to the nearest angle (1° grid) at which it clears the payload"
    return sub_label, rule, evals, built


#: The sub-optimal rule of each panel: ``problem -> (label, rule, candidate evaluations, their buildability)``.
SUBOPTIMAL_RULES = {"panel-a": _panel_a, "panel-b": _panel_b, "panel-c": _panel_c}


def choose_layouts(args, reading: str, formulation: str = "nelder-mead") -> dict:
    """Optimal and sub-optimal layouts of every panel under one disturbance reading.

    The optimal layouts come from ``formulation``, by default the paper's derivative-free
    multi-start search (its Sec. IV).
    """
    out = {}
    for name in PANELS:
        payload, n = load_payload(name)
        problem = Problem(payload, n, disturbance=reading)
        t0 = time.perf_counter()
        design = formulations.solve(
            problem, formulation, starts=args.starts, seed=args.seed, max_evaluations=args.max_evaluations
        )
        wall = time.perf_counter() - t0
        opt = design.evaluation
        sub_label, rule, evals, built = SUBOPTIMAL_RULES[name](problem)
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


def _design_rows(lays) -> list[list]:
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
    return rows


def _layout_data(lays) -> tuple[dict, dict]:
    main = {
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
    by_reading = {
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
    return main, by_reading


def layouts_section(args, report, lays):
    """The Layouts section: the ``designs`` table, the layouts in ``results.json`` and ``layouts.png``."""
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
        _design_rows(lays),
    )
    report.data["layouts"], report.data["layouts_by_reading"] = _layout_data(lays)
    marks = {name: added_mass_position(lays[MAIN][name]["opt"].problem.payload)[0] for name in ADDED_MASS_FRACTION}
    layouts_figure(lays[MAIN], marks, report.out / "layouts.png")
    report.figure(
        "layouts.png",
        f"Optimal (top) and sub-optimal (bottom) layouts, {MAIN} reading; the red cross "
        "marks where the added mass is attached.",
    )
