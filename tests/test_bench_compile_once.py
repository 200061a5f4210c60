"""The compile_once goal rows of ``bench``: ratios read from the measured report, quality conditions enforced."""

from __future__ import annotations

import pytest

from casadi_codesign import bench_report


def _measured(
    first=2.0, compiles=1, sweep=2.0, robust=12.0, robust_diff=1e-9, rescheduled_diff=0.0, size=11.0, same=True
):
    return {
        "first_command": {"ratio": first, "first_path": "interpreted CasADi", "warm_path": "generated C"},
        "mass_sweep": {"ratio": sweep, "compiles": compiles},
        # The goals compare the cached runs (speedup_warm); the ratios with the builds are only named.
        "robust": {
            "speedup": 0.5,
            "speedup_warm": robust,
            "worst_margin_relative_difference": robust_diff,
            "nominal_path": "generated C",
            "round_paths": ["python callback"],
            "rescheduled": {"speedup_warm": 1.5, "worst_margin_relative_difference": rescheduled_diff},
        },
        "size": {"speedup": 0.5, "speedup_warm": size, "same_table": same, "new_formulation": "ipopt-closed-form"},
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
        ({"rescheduled_diff": 2e-6}, [2]),
        ({"size": 5.0}, [3]),
        ({"same": False}, [3]),
    ],
)
def test_each_goal_fails_on_its_own_condition(changes, failing):
    rows = _rows(_measured(**changes))
    assert len(rows) == 4
    assert [i for i, r in enumerate(rows) if not r["met"]] == failing
    assert "with the build: 0.50x" in rows[2]["target"] and "rounds: python callback" in rows[2]["target"]
    assert "with the builds: 0.50x" in rows[3]["target"]


def test_not_measured_rows_say_so_and_appear_in_the_markdown():
    rows = _rows(None)
    assert [r["met"] for r in rows] == [None] * 4
    report = {"evaluation": {}, "optimization": [], "targets": rows, "ns": [], "backends": []}
    report.update({"ratios_vs_qp": {}, "ratios_vs_python": {}, "build": {}, "agreement": {}})
    text = "\n".join(line for line in bench_report.markdown(report).splitlines() if "compile_once" in line)
    assert text.count("not measured") == 4
