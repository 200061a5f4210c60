"""Which sub-optimal layout did the paper fly?  The layout whose predicted RMSEs best match Table II's S-opt. column.

With the intensity fitted to the optimal layouts (:mod:`.calibration`), every candidate layout predicts a
sub-optimal column; the score is the RMS of ``log(predicted/paper)`` over the six axes (scale-free: a factor
of 2 too large or too small counts the same on x and on yaw).  Candidates (the optimum itself left out): panel
A the evenly spaced layouts (every whole-degree rotation) and seeded random layouts of whole-degree angles at
which a module clears the payload, every one of them a candidate (the paper says nothing of A's); panel B the mirror-symmetric layouts about the notch
axis (the paper's "symmetric layout": one module at 90° or 270°, the others at ± 1°…179°) and, labelled
non-symmetric, seeded random layouts.  Buildable and unbuildable candidates are both scored and labelled; the
identified layout is the best buildable one of the family the paper describes.  It replaces the rule's layout
when its score is below :data:`CLEARLY_BETTER` times the rule's both at the fitted intensity and at the
intensity the flights use (the layouts are flown at the nominal isotropic noise, so a layout that matches only
under the fitted noise would be compared at another noise than it was chosen for).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import CodesignError
from .calibration import predicted_rmse, s2_contributions
from .cases import CHANNELS, PAPER_HOVER
from .layouts import admissible_angles

__all__ = ["CLEARLY_BETTER", "candidate_layouts", "identify_suboptimal", "score"]

#: The identified layout replaces the rule's when its score is below this fraction of the rule's (a quarter
#: less log error).
CLEARLY_BETTER = 0.75
#: Candidates within this angle (degrees, every module, any order) of the optimum are the optimum.
SAME_LAYOUT_DEG = 2.0


def score(predicted: np.ndarray, paper: np.ndarray) -> float:
    """RMS over the axes of ``log(predicted/paper)``."""
    return float(np.sqrt(np.mean(np.log(np.asarray(predicted) / np.asarray(paper)) ** 2)))


def candidate_layouts(name: str, n: int, samples: int, seed: int = 0, admissible=None) -> dict:
    """Candidate layouts (degrees) of a panel by family: ``{family: {label: angles}}``; the random ones drawn
    from the whole-degree ``admissible`` angles (a boolean mask of 360, default every angle)."""
    rng = np.random.default_rng(seed)
    pool = np.arange(360.0) if admissible is None else np.flatnonzero(admissible).astype(float)
    random = {}
    for k in range(samples):
        deg = np.sort(rng.choice(pool, n, replace=False))
        random[f"random {k}: " + ", ".join(f"{a:.0f}°" for a in deg)] = deg.tolist()
    if name == "panel-a":
        even = {f"evenly spaced from {a}°": [(a + 90.0 * k) % 360.0 for k in range(4)] for a in range(90)}
        return {"evenly spaced": even, "general": random}
    sym = {
        f"symmetric {axis:.0f}° ± {h}°": [axis, (axis + h) % 360.0, (axis - h) % 360.0]
        for axis in (90.0, 270.0)
        for h in range(1, 180)
    }
    return {"symmetric": sym, "general": random}


def _same(deg, theta_opt) -> bool:
    """Whether the layout ``deg`` is the optimum ``theta_opt`` (radians) up to the order of the modules."""
    a = np.sort(np.asarray(deg, float) % 360.0)
    b = np.sort(np.degrees(np.asarray(theta_opt, float)) % 360.0)
    return any(np.all(np.abs((np.roll(a, k) - b + 180.0) % 360.0 - 180.0) <= SAME_LAYOUT_DEG) for k in range(a.size))


def _scored(problem, family: dict, w, paper_sub, theta_opt=None) -> list[dict]:
    out = []
    for label, deg in family.items():
        if theta_opt is not None and _same(deg, theta_opt):
            continue
        try:
            ev = problem.evaluate(np.radians(deg))
            pred = predicted_rmse(s2_contributions(ev), w)
        except CodesignError:
            continue
        if not np.all(np.isfinite(pred)) or np.any(pred <= 0):
            continue
        out.append(
            {
                "label": label,
                "theta_deg": [float(a) for a in deg],
                "buildable": bool(ev.buildable),
                "margin": float(ev.margin_closed_form),
                "predicted": dict(zip(CHANNELS, map(float, pred))),
                "score": score(pred, paper_sub),
                "evaluation": ev,
            }
        )
    return out


def _public(entry: dict | None) -> dict | None:
    return None if entry is None else {k: v for k, v in entry.items() if k != "evaluation"}


def identify_suboptimal(
    name: str, lay: dict, intensity: dict, samples: int = 2000, seed: int = 0, flight_intensity: float | None = None
) -> dict:
    """The best-matching sub-optimal layout of one panel, beside the rule's layout.

    ``lay`` is the panel's entry of :func:`.layouts.choose_layouts`, ``intensity`` the fitted {fx … tz}.
    Returns ``best`` (buildable, of the paper's family), ``best_unbuildable`` and ``best_general`` (labelled),
    ``rule`` (the rule's layout scored the same way), ``used`` (whether ``best`` replaces the rule's layout:
    clearly better at ``intensity`` and, when ``flight_intensity`` (the isotropic intensity the layouts are flown
    at) is given, clearly better at it too; ``score_at_flight_intensity`` of both records it),
    the improvement MAE of each against the paper's printed %, and ``evaluation`` (of ``best``, not exported).
    """
    problem = lay["problem"]
    w = list(intensity.values())
    paper_sub = np.array([PAPER_HOVER[name][c][0] for c in CHANNELS])
    paper_pct = np.array([PAPER_HOVER[name][c][2] for c in CHANNELS])
    opt_pred = predicted_rmse(s2_contributions(lay["opt"]), w)
    families = candidate_layouts(name, problem.n_modules, samples, seed, admissible_angles(problem))
    scored = {fam: _scored(problem, cands, w, paper_sub, lay["opt"].theta) for fam, cands in families.items()}
    # The paper: panel B's sub-optimal is "a symmetric layout"; of panel A's it says nothing.
    main = "any" if name == "panel-a" else "symmetric"
    family = [e for v in scored.values() for e in v] if main == "any" else scored[main]
    ok = [e for e in family if e["buildable"]]
    best = min(ok, key=lambda e: e["score"]) if ok else None
    unbuilt = [e for fam in scored.values() for e in fam if not e["buildable"]]
    general = [e for e in scored["general"] if e["buildable"]]
    rule = _scored(problem, {lay["sub_label"]: list(np.degrees(lay["sub"].theta))}, w, paper_sub)[0]

    def mae(entry):
        if entry is None:
            return None
        pred = np.array(list(entry["predicted"].values()))
        return float(np.mean(np.abs(100 * (1 - opt_pred / pred) - paper_pct)))

    picks = {
        "best": best,
        "best_unbuildable": min(unbuilt, key=lambda e: e["score"]) if unbuilt else None,
        "best_general": min(general, key=lambda e: e["score"]) if general else None,
        "rule": rule,
    }
    out = {key: _public(e) for key, e in picks.items()}
    for key, e in picks.items():
        if out[key] is not None:
            out[key]["improvement_mae_pp"] = mae(e)
            out[key]["predicted_improvement"] = dict(
                zip(CHANNELS, map(float, 100 * (1 - opt_pred / np.array(list(e["predicted"].values())))))
            )
    used = best is not None and best["score"] < CLEARLY_BETTER * rule["score"]
    if flight_intensity is not None:
        flown = [float(flight_intensity)] * len(w)
        at_flight = {
            key: _scored(problem, {e["label"]: e["theta_deg"]}, flown, paper_sub)[0]["score"]
            for key, e in (("best", best), ("rule", rule))
            if e is not None
        }
        for key, value in at_flight.items():
            out[key]["score_at_flight_intensity"] = value
        out["flight_intensity"] = float(flight_intensity)
        used = used and at_flight["best"] < CLEARLY_BETTER * at_flight["rule"]
    out["used"] = bool(used)
    out["family"] = main
    out["candidates_scored"] = {fam: len(v) for fam, v in scored.items()}
    out["candidates_buildable"] = {fam: sum(e["buildable"] for e in v) for fam, v in scored.items()}
    out["evaluation"] = None if best is None else best["evaluation"]
    out["score_ratio"] = None if best is None else best["score"] / rule["score"] if rule["score"] > 0 else math.inf
    return out
