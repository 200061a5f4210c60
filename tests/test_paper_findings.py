"""``casadi_codesign.paper.findings``: each verdict on known cases, and the findings table."""

from __future__ import annotations

import pytest

from casadi_codesign.paper.cases import PAPER_HOVER
from casadi_codesign.paper.findings import (
    VERDICTS,
    Findings,
    beyond_unless_agrees,
    verdict_direction,
    verdict_improvement,
)


@pytest.mark.parametrize(
    ("paper", "sim", "se", "verdict", "because"),
    [
        (PAPER_HOVER["panel-a"]["x"][2], 48.0, 2.0, "agrees", "same sign and size"),
        (60.0, 31.0, 2.0, "agrees", "same sign and size"),  # 29 pp off, within half of 60
        (60.0, 29.0, 2.0, "agrees in direction only", "-31 pp"),
        (PAPER_HOVER["panel-b"]["x"][2], 20.0, 3.0, "agrees in direction only", "-63 pp"),
        (30.0, -15.0, 2.0, "disagrees", "opposite sign"),
        (30.0, 4.0, 2.0, "disagrees", "no significant difference"),  # exactly 2 SE is not significant
        (PAPER_HOVER["panel-a"]["yaw"][2], 1.0, 2.0, "agrees", "the paper's is small too"),
        (30.0, None, None, "disagrees", "diverged"),
        (30.0, 25.0, None, "not testable as specified", "single seed"),
    ],
)
def test_improvement_verdicts(paper, sim, se, verdict, because):
    v, reason = verdict_improvement(paper, sim, se, predicted=20.0, channel="x")
    assert v == verdict
    assert because in reason


def test_z_without_a_predicted_effect_says_the_difference_is_nonlinear():
    _, reason = verdict_improvement(5.5, 3.0, 1.0, predicted=0.1, channel="z")
    assert "predicts no effect" in reason
    # A contrary z result where the linear model predicts nothing is beyond the model, not a contradiction.
    v, reason = verdict_improvement(30.0, -5.0, 1.0, predicted=0.1, channel="z")
    assert v == "beyond the model" and "which the model does not have" in reason
    assert verdict_improvement(30.0, -5.0, 1.0, predicted=3.0, channel="z")[0] == "disagrees"
    assert verdict_improvement(4.0, 1.0, 1.0, predicted=0.1, channel="z")[0] == "agrees"
    _, reason = verdict_improvement(5.5, 3.0, 1.0, predicted=3.0, channel="z")
    assert "predicts no effect" not in reason
    _, reason = verdict_improvement(5.5, 3.0, 1.0, predicted=0.1, channel="x")
    assert "predicts no effect" not in reason


@pytest.mark.parametrize(
    ("value", "se", "scale", "verdict"),
    [
        (1.0, 0.4, 1.0, "agrees"),  # beyond 2 SE
        (0.7, 0.4, 1.0, "disagrees"),  # within 2 SE: no difference
        (-1.0, 0.4, 1.0, "disagrees"),  # opposite
        (0.6, 0.0, 100.0, "agrees"),  # deterministic: beyond 0.5 % of the scale
        (0.4, 0.0, 100.0, "disagrees"),  # within 0.5 % of the scale
        (None, 0.0, 1.0, "disagrees"),
    ],
)
def test_direction_verdicts(value, se, scale, verdict):
    assert verdict_direction(True, value, se, scale)[0] == verdict


def test_direction_verdict_reads_the_expected_sign():
    assert verdict_direction(False, -1.0, 0.1)[0] == "agrees"
    assert "opposite" in verdict_direction(False, 1.0, 0.1)[1]


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def test_findings_rows_and_their_markdown_table():
    f = Findings()
    f.add(
        "Table II A x: optimal | improves",
        "51 %",
        45.0,
        48.0,
        2.0,
        verdict_improvement(51, 48.0, 2.0),
        " %",
        samples={"sub": [2.0, 2.1], "opt": [1.0, 1.1]},
        seeds=range(2),
        unit_reading=(40.0, 3.0),
    )
    f.add("Step A: less overshoot", "lower overshoot", None, 0.0001, 0.0, verdict_direction(True, 0.0001, 0.0, 1.0))
    f.add("B fails in wind", "5 of 5", None, "1 of 4 runs diverged", None, ("disagrees", "survives"), unit_reading="0")
    f.add("Hover B: Mahalanobis", "greater", 0.5, 0.3, 0.2, verdict_direction(True, 0.3, 0.2), " σ")
    rows = f.rows
    assert rows[0]["seeds"] == [0, 1] and rows[0]["samples"]["opt"] == [1.0, 1.1]
    assert rows[0]["stderr_below_tenth_of_effect"] is True  # 2.0 < 48 / 10
    assert rows[3]["stderr_below_tenth_of_effect"] is False  # 0.2 > 0.3 / 10
    assert "stderr_below_tenth_of_effect" not in rows[2]
    assert f.counts() == {
        "agrees": 1,
        "agrees in direction only": 0,
        "disagrees": 3,
        "not testable as specified": 0,
        "beyond the model": 0,
    }
    assert list(f.counts()) == list(VERDICTS)
    lines = f.markdown().splitlines()
    assert len(lines) == 2 + len(rows)
    assert _cells(lines[0])[0] == "#" and len(_cells(lines[0])) == 8
    first, second, third, _ = (_cells(line) for line in lines[2:])
    assert first[0] == "1" and first[1] == "Table II A x: optimal / improves"  # a | in a cell cannot split it
    assert first[3] == "45 %" and first[4] == "48 % ± 2 %" and first[5] == "40 % ± 3 %"
    assert first[6] == "**agrees**"
    assert second[3] == "—" and "(noise-free)" in second[4] and second[5] == "—"
    assert second[6] == "**disagrees**"
    assert third[4] == "1 of 4 runs diverged" and third[5] == "0"


def test_beyond_the_model_replaces_only_a_contradiction():
    assert beyond_unless_agrees(("disagrees", "no difference"), "motor lag") == (
        "beyond the model",
        "no difference; needs motor lag, which the model does not have",
    )
    for kept in (("agrees", "x"), ("agrees in direction only", "y"), ("not testable as specified", "z")):
        assert beyond_unless_agrees(kept, "motor lag") == kept
