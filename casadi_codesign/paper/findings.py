"""The findings table: each claim of the paper with its verdict, one of :data:`VERDICTS`.

* **agrees**, **agrees in direction only**, **disagrees**: the package tested the claim (the model and the
  simulation have what the test needs) and the result has the paper's sign and size, only its sign, or not;
* **not testable as specified**: the paper leaves out what the test needs (the reason says what);
* **beyond the model**: the claim rests on an effect the model does not have (the reason says which), so a
  contrary result is no contradiction; :func:`beyond_unless_agrees` turns a "disagrees" into it.

A claim about a % improvement is judged on the simulated value and its standard error
(:func:`verdict_improvement`); a claim that one layout is worse by some amount on the
sign and size of the difference (:func:`verdict_direction`).  :class:`Findings` collects
the rows the report opens with and ``results.json`` stores.
"""

from __future__ import annotations

import numpy as np

from .cases import DECOUPLED_PP
from .report import md_table, pm

__all__ = [
    "AGREES",
    "BEYOND",
    "DIRECTION",
    "DISAGREES",
    "NOT_TESTABLE",
    "VERDICTS",
    "Findings",
    "beyond_unless_agrees",
    "verdict_direction",
    "verdict_improvement",
]

AGREES, DIRECTION, DISAGREES = "agrees", "agrees in direction only", "disagrees"
NOT_TESTABLE, BEYOND = "not testable as specified", "beyond the model"
#: Every verdict, in the order the report counts them.
VERDICTS = (AGREES, DIRECTION, DISAGREES, NOT_TESTABLE, BEYOND)


def beyond_unless_agrees(verdict: tuple[str, str], effect: str) -> tuple[str, str]:
    """``verdict`` unless it is "disagrees": then "beyond the model", naming the missing ``effect``."""
    v, reason = verdict
    if v != DISAGREES:
        return v, reason
    return BEYOND, f"{reason}; needs {effect}, which the model does not have"


def verdict_improvement(paper, sim, se, predicted=None, channel="z"):
    """Verdict on a % improvement claim (judged on the simulation), and its reason."""
    v, reason = _verdict_improvement(paper, sim, se)
    if channel == "z" and predicted is not None and abs(predicted) < DECOUPLED_PP:
        reason += (
            "; the linear model predicts no effect (z does not see θ with the centre of mass at O): the "
            "simulated difference is nonlinear (thrust tilt)"
        )
        return beyond_unless_agrees((v, reason), "a coupling of height to the layout (rotor-payload aerodynamics)")
    return v, reason


def _verdict_improvement(paper, sim, se):
    if sim is None:
        return DISAGREES, "runs diverged in the simulation, where the paper flew them"
    if se is None:
        return NOT_TESTABLE, "this run: a single seed gives no standard error"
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
        return DISAGREES, "runs diverged or the metric is undefined (no recovery) in the simulation"
    bound = 2 * se if se else 5e-3 * abs(scale)
    if abs(value) <= bound:
        return "disagrees", f"no difference{what} ({value:.3g} within ±{bound:.2g})"
    if (value > 0) == expect_positive:
        return "agrees", f"difference{what} in the paper's direction"
    return "disagrees", f"difference{what} opposite to the paper's"


class Findings:
    """The findings rows in the order they were added, and their markdown table."""

    def __init__(self):
        self.rows: list[dict] = []

    def add(
        self, claim, paper, predicted, simulated, stderr, verdict, unit="", samples=None, seeds=None, unit_reading=None
    ):
        """One finding; ``verdict`` is ``(verdict, reason)``; ``samples`` are the per-seed values behind it."""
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

    def counts(self) -> dict[str, int]:
        """Number of findings per verdict, every verdict of :data:`VERDICTS` in order (zeros included)."""
        counts = dict.fromkeys(VERDICTS, 0)
        for r in self.rows:
            counts[r["verdict"]] = counts.get(r["verdict"], 0) + 1
        return counts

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
