"""The compile_once goal rows of ``bench``: ratios read from the measured report, quality conditions enforced."""

from __future__ import annotations

import pytest

from casadi_codesign import bench_report


def _measured(first=2.0, compiles=1, sweep=2.0, robust=12.0, robust_diff=1e-9, size=11.0, same=True):
    return {
        "first_command": {"ratio": first, "first_path": "interpreted CasADi", "warm_path": "generated C"},
        "mass_sweep": {"ratio": sweep, "compiles": compiles},
        "robust": {"speedup": robust, "worst_margin_relative_difference": robust_diff, "generated_path": "generated C"},
        "size": {"speedup": size, "same_table": same, "new_formulation": "ipopt-closed-form"},
    }


def _rows(measured):
    report = {"evaluation": {}, "optimization": [], "compile_once": measured}
    return [t for t in bench_report.evaluate_targets(report) if t["target"].startswith("compile_once")]


@pytest.mark.parametrize(
    "changes, failing",
    [
        ({}, []),
        ({"first": 2.6}, [0]),
        ({"compiles": 2}, [1]),
        ({"sweep": 3.5}, [1]),
        ({"robust": 9.0}, [2]),
        ({"robust_diff": 2e-6}, [2]),
        ({"size": 5.0}, [3]),
        ({"same": False}, [3]),
    ],
)
def test_each_goal_fails_on_its_own_condition(changes, failing):
    rows = _rows(_measured(**changes))
    assert len(rows) == 4
    assert [i for i, r in enumerate(rows) if not r["met"]] == failing


def test_not_measured_rows_say_so_and_appear_in_the_markdown():
    rows = _rows(None)
    assert [r["met"] for r in rows] == [None] * 4
    report = {"evaluation": {}, "optimization": [], "targets": rows, "ns": [], "backends": []}
    report.update({"ratios_vs_qp": {}, "ratios_vs_python": {}, "build": {}, "agreement": {}})
    text = "\n".join(line for line in bench_report.markdown(report).splitlines() if "compile_once" in line)
    assert text.count("not measured") == 4
