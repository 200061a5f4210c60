"""The robust and baseline parts of a study case: worst case over the case's uncertainty,
robust optimisation, and the random-search baseline scored by one ``cost_batch`` call.

Called by :func:`.execute.run_case`; each returns the record columns it fills.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..search_status import join_messages

__all__ = [
    "baseline_columns",
    "case_uncertainty",
    "json_margin",
    "robust_columns",
    "robust_optimum",
    "worst_case_columns",
]


def json_margin(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def case_uncertainty(definition: dict):
    from ..payload.uncertainty import Uncertainty

    u = definition["robust"]["uncertainty"]
    return Uncertainty(
        mass=u["mass"], com_box=u["com_box"], com_radius=u["com_radius"], inertia_scale=u["inertia_scale"]
    )


def robust_columns(wc, gain: str) -> dict:
    """The robust columns of a record from a :class:`~casadi_codesign.cost.robust.RobustEvaluation`."""
    block = wc.to_dict()
    details = {
        k: v for k, v in block.items() if k not in ("gain", "worst_margin", "nominal_margin", "binding_scenario")
    }
    details["scenarios_evaluated"] = len(block["scenarios"])
    details["scenarios"] = block["scenarios"][:16]  # the worst ones (sorted worst first)
    return {
        "gain": gain,
        "worst_margin": json_margin(wc.worst_margin),
        "nominal_margin": json_margin(wc.nominal_margin),
        "binding_scenario": {
            **wc.worst.scenario.to_dict(),
            "stable": bool(wc.worst.stable),
            "status": str(wc.worst.status),
        },
        "robust": details,
    }


def worst_case_columns(problem, design, definition: dict) -> dict:
    """``robust = "evaluate"``: the worst case of the nominal optimum over the case's uncertainty."""
    from ..cost.robust import ScenarioEvaluator

    rb = definition["robust"]
    opts = {"refine": True, **rb["options"]}
    evaluator = ScenarioEvaluator(problem, case_uncertainty(definition), rb["gain"])
    wc = evaluator.worst_case(design.theta, seed=definition["seed"], **opts)
    return robust_columns(wc, rb["gain"])


def robust_optimum(problem, definition: dict):
    """``robust = "optimize"``: the layout of largest worst case, next to the nominal optimum's worst case."""
    from ..formulations.robust import solve_robust

    rb = definition["robust"]
    rd = solve_robust(
        problem,
        case_uncertainty(definition),
        rb["gain"],
        formulation=definition["formulation"],
        starts=definition["starts"],
        seed=definition["seed"],
        **rb["options"],
    )
    out = robust_columns(rd.robust_evaluation, rb["gain"])
    out["robust"]["nominal_optimum"] = {
        "theta": [float(t) for t in rd.nominal.theta],
        "nominal_margin": json_margin(rd.nominal_evaluation.nominal_margin),
        "worst_margin": json_margin(rd.nominal_evaluation.worst_margin),
        "binding_scenario": rd.nominal_evaluation.worst.scenario.to_dict(),
    }
    out["robust"]["exchange"] = {
        "rounds": len(rd.rounds),
        "converged": bool(rd.converged),
        "upper_bound": json_margin(rd.upper_bound),
    }
    design = rd.robust
    if not rd.converged:
        design = dataclasses.replace(
            design,
            message=join_messages(
                design.message,
                f"exchange not converged in {len(rd.rounds)} round(s) (worst case may rise with more rounds)",
            ),
        )
    return design, out


def baseline_columns(problem, definition: dict) -> dict:
    """Random-search baseline of a case: seeded random buildable layouts scored by one
    :meth:`~casadi_codesign.cost.Problem.cost_batch` call.

    The layouts are :func:`casadi_codesign.random_buildable_layouts` with
    ``numpy.random.default_rng(seed)`` (modules spread by arc length along the
    module-centre curve, each layout checked buildable exactly).  Every
    scored layout keeps its status from ``cost_batch`` (``ok``, ``fallback``: the
    generated code's residuals failed and the value is scipy's, ``error: ...``: no
    value); the best margin is taken over layouts with a value only.
    """
    from .layouts import random_buildable_layouts

    b = definition["baseline"]
    draws = random_buildable_layouts(problem, b["layouts"], np.random.default_rng(definition["seed"]))
    out = {
        "requested": b["layouts"],
        "layouts": len(draws),
        "backend": b["backend"],
        "best_margin": None,
        "theta": None,
        "best_status": None,
        "statuses": {},
        "errors": [],
    }
    if len(draws) == 0:
        out["note"] = f"no buildable layout in {200 * b['layouts']} random draws"
        return out
    batch = problem.cost_batch(draws, backend=b["backend"])
    statuses = [str(st) for st in batch.statuses]
    for st in statuses:
        kind = st.split(":")[0]
        out["statuses"][kind] = out["statuses"].get(kind, 0) + 1
    out["errors"] = sorted({st for st in statuses if st.startswith("error")})[:4]
    valid = np.flatnonzero(np.isfinite(batch.margins))
    if valid.size:
        i = int(valid[np.argmax(batch.margins[valid])])
        out.update(best_margin=float(batch.margins[i]), theta=[float(t) for t in draws[i]], best_status=statuses[i])
    else:
        out["note"] = "no scored layout has a value (every status is an error)"
    return out
