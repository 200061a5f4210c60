"""The scaling study's code path (small N): rows checked against independent evaluations and keep-out checks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from casadi_codesign import bench_report, benchmark, load_payload
from casadi_codesign.cost.codegen import CodegenOptions, runtime
from casadi_codesign.cost.problem import Problem
from casadi_codesign.plots.scaling import plot_scaling

from conftest import rel_close


@pytest.fixture(autouse=True)
def _fast_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path_factory.getbasetemp() / "codegen-cache"))
    monkeypatch.setattr(runtime, "DEFAULT_OPTIONS", CodegenOptions(compiler_flags=("-O0",)))


def _check_random_layouts(problem, count):
    n = problem.n_modules
    layouts = benchmark.random_buildable_layouts(problem, count, np.random.default_rng(1))
    assert layouts.shape == (count, n)
    assert not np.allclose(layouts[0], layouts[1])
    for theta in layouts:
        centres, _ = problem.plan_view(theta)
        d = np.linalg.norm(centres[:, None] - centres[None], axis=-1)[np.triu_indices(n, 1)]
        assert d.min() >= problem.clearance  # spacing, from the plan view alone
        assert problem.clearance_report(theta).payload_clearance >= 0


def test_random_buildable_layouts_when_modules_nearly_fill_the_curve():
    """8 modules on the pallet: a greedy placement fits 8, so random spreads are tight."""
    _check_random_layouts(Problem(load_payload("pallet")[0], 8), 4)


@pytest.mark.slow
def test_random_buildable_layouts_of_64_modules_on_the_platform():
    _check_random_layouts(Problem(benchmark.scaling_payload(64), 64), 3)


def test_scaling_payload_carries_the_same_load_per_module():
    for n in (4, 64):
        pay = benchmark.scaling_payload(n)
        assert rel_close(pay.mass, 30.0 * n / 64, 1e-12)
        assert rel_close(pay.inertia[2, 2] / pay.mass, load_payload("platform")[0].inertia[2, 2] / 30.0, 1e-12)


def test_scaling_rows_agree_with_scipy_and_the_keepout_check(tmp_path):
    caps = {"ipopt-kkt": (2, "too slow for a test")}
    panel = load_payload("panel-a")[0]  # the study's code path on a small payload (the platform: slow variant)
    result = benchmark.run_scaling(
        ns=[4],
        formulations=("nelder-mead", "ipopt-kkt"),
        starts=1,
        baseline_layouts=8,
        caps=caps,
        payload=lambda n: panel,
    )
    assert result["measured"] and result["ns"] == [4]
    nm, kkt = result["rows"]
    assert kkt["status"] == "skipped" and "too slow for a test" in kkt["message"]
    problem = Problem(panel, 4)
    theta = np.array(nm["theta"])
    ev = problem.evaluate(theta, backend="python")
    assert rel_close(nm["margin"], ev.margin_closed_form, 1e-9)
    assert nm["buildable"] == problem.clearance_report(theta).buildable
    assert nm["path"] == "generated C" and nm["evaluations"] > 0 and nm["optimizer_seconds"] > 0
    base = result["per_n"]["4"]["baseline"]
    assert base["layouts"] == 8 and problem.buildable(np.array(base["theta"]))
    assert rel_close(base["best_margin"], problem.evaluate(np.array(base["theta"])).margin_closed_form, 1e-9)
    assert rel_close(nm["margin_vs_baseline"], nm["margin"] - base["best_margin"], 1e-12)
    json.dumps(result)  # JSON-ready
    md = benchmark.scaling_markdown(result)
    assert "| 4 | nelder-mead | generated C |" in md and "skipped" in md
    png = plot_scaling(result, tmp_path / "scaling.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _fake_scaling(margin, baseline, seconds, buildable=True, cached_build=None):
    row = {
        "formulation": "ipopt-closed-form",
        "modules": 64,
        "wall_seconds": seconds,
        "ok": buildable,
        "margin": margin,
        "buildable": buildable,
        "status": "ok",
        "path": "generated C",
        "nlp_compiled": cached_build is None,
        "nlp_build_seconds": 10.0 if cached_build is None else cached_build,
    }
    return {
        "measured": True,
        "rows": [row],
        "per_n": {"64": {"build": {"seconds": 5.0}, "baseline": {"best_margin": baseline}}},
    }


@pytest.mark.parametrize(
    "margin, baseline, seconds, buildable, cached_build, met",
    [
        (0.3, 0.2, 100.0, True, None, True),
        (0.1, 0.2, 100.0, True, None, False),
        (0.3, 0.2, 121.0, True, None, False),
        (0.3, 0.2, 50.0, False, None, False),
        (0.3, 0.2, 100.0, True, 30.0, False),
        (0.3, 0.2, 100.0, True, 15.0, True),
    ],
)
def test_n64_goal_needs_quality_buildability_and_time(margin, baseline, seconds, buildable, cached_build, met):
    report = {
        "evaluation": {},
        "optimization": [],
        "scaling": _fake_scaling(margin, baseline, seconds, buildable, cached_build),
    }
    row = [t for t in bench_report.evaluate_targets(report) if t["target"].startswith("N=64")][0]
    # Whole run: the formulation's call, which compiles its NLP (a cached NLP adds its recorded build);
    # the generated cost's build serves the baseline and is reported apart.
    assert row["value"] == seconds + (cached_build or 0.0)
    assert row["absolute"]["cost_build_seconds"] == 5.0
    assert row["met"] is met


def test_merged_rows_say_they_come_from_an_earlier_run():
    def row(name, n, margin, load):
        return {
            "formulation": name,
            "modules": n,
            "status": "ok",
            "path": "generated C",
            "optimizer_seconds": 1.0,
            "build_seconds": 0.0,
            "wall_seconds": 1.0,
            "evaluations": 10,
            "margin": margin,
            "buildable": True,
            "load_average": load,
        }

    def run(rows, names, load):
        return {
            "measured": True,
            "ns": [4],
            "starts": 2,
            "seed": 0,
            "formulations": names,
            "load_average": load,
            "rows": rows,
            "per_n": {
                "4": {"payload_mass": 1.0, "baseline": {"layouts": 0, "seconds": 0.0}, "build": {"reused": True}}
            },
        }

    old = run(
        [row("nelder-mead", 4, 0.5, None), row("ipopt-closed-form", 4, 0.4, None)],
        ["nelder-mead", "ipopt-closed-form"],
        [14.0, 13.0, 12.0],
    )
    new = run([row("ipopt-closed-form", 4, 0.6, [1.5, 1.0, 1.0])], ["ipopt-closed-form"], [1.5, 1.0, 1.0])
    merged = benchmark.merge_scaling(new, old)
    by_name = {r["formulation"]: r for r in merged["rows"]}
    assert by_name["ipopt-closed-form"]["margin"] == 0.6 and not by_name["ipopt-closed-form"].get("earlier_run")
    assert by_name["nelder-mead"]["earlier_run"]
    md = benchmark.scaling_markdown(merged)
    assert "at load average 14.0, 13.0, 12.0" in md
    assert [line.rsplit("|", 2)[-2].strip() for line in md.splitlines() if "generated C" in line] == [
        "earlier",
        "1.5",
    ]


def test_quick_study_lowers_the_caps(monkeypatch):
    from casadi_codesign import scaling_study

    monkeypatch.setattr(scaling_study, "QUICK_SCALING_CAPS", {"ipopt-kkt": (2, "quick-run cap")})
    panel = load_payload("panel-a")[0]
    quick = benchmark.run_scaling(
        ns=[4], quick=True, formulations=("ipopt-kkt",), starts=1, baseline_layouts=4, payload=lambda n: panel
    )
    (row,) = quick["rows"]
    assert row["status"] == "skipped" and "quick-run cap" in row["message"]
    assert quick["caps"]["ipopt-kkt"]["max_modules"] == 2
