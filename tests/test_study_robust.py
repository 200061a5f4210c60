"""Robust cases and random-search baselines in studies: fields, errors, records, store, report."""

from __future__ import annotations

import json
import math
import sqlite3

import numpy as np
import pytest
from test_vehicle_keepout import TOL, independent_check

from casadi_codesign import Problem, load_payload
from casadi_codesign.cli.main import main
from casadi_codesign.errors import StudyFileError
from casadi_codesign.study import EXPORT_COLUMNS, Study, load_results
from casadi_codesign.study.store import _ADDED_COLUMNS, ResultStore

from _studies import ROOT, write_study

# Three cheap cases on panel-b (3 modules): tiny budgets, no local search over the region.
ROBUST_STUDY = """\
[study]
name = "robust-small"
seed = 5

[defaults]
payload = "panel-b"
modules = 3
starts = 1
options = { xatol = 1e-3, fatol = 1e-6, max_evaluations = 25, restarts = 0 }

[[cases]]                      # rescheduled gain, mass only: each corner is the nominal problem of its payload
uncertainty = { mass_scale = [0.8, 1.2] }
gain = "rescheduled"
robust_options = { refine = false }
baseline = { layouts = 12, backend = "python" }

[[cases]]                      # a region of zero width: the worst case is the nominal case
uncertainty = { mass_scale = [1.0, 1.0], com_radius = 0.0 }

[[cases]]
uncertainty = { mass_scale = [0.9, 1.1], com_box = [[-0.01, 0.01], [0.0, 0.0]] }
robust = "optimize"
options = {}
robust_options = { refine = false, rounds = 1, max_evaluations = 20 }
"""


@pytest.fixture(scope="module")
def robust_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("robust")
    study = Study.from_file(write_study(tmp, ROBUST_STUDY, "robust.toml"))
    study.run(executor="serial", progress=False)
    return tmp, study, study.results().rows()


def test_definitions_carry_the_absolute_region_and_nominal_keys_do_not_change(tmp_path):
    text = ROBUST_STUDY + '\n[[cases]]\nrobust = "none"\nuncertainty = { mass_scale = [0.8, 1.2] }\n'
    text += "\n[[cases]]\nmodules = 3\n"
    cases = Study.from_file(write_study(tmp_path, text, "s.toml")).cases
    assert len(cases) == 4  # robust = "none" with an uncertainty and the plain case are one definition
    mass = load_payload("panel-b")[0].mass
    rb = cases[0].definition["robust"]
    assert rb["mode"] == "evaluate" and rb["gain"] == "rescheduled"
    assert rb["uncertainty"]["mass"] == [0.8 * mass, 1.2 * mass]
    assert "robust" not in cases[3].definition and "baseline" not in cases[3].definition
    # A nominal case has the same key as in a study written before the robust fields existed.
    plain = Study.from_dict(
        {
            "study": {"name": "p", "seed": 5},
            "defaults": {
                "payload": "panel-b",
                "starts": 1,
                "options": {"xatol": 1e-3, "fatol": 1e-6, "max_evaluations": 25, "restarts": 0},
            },
            "cases": [{"modules": 3}],
        },
        database=tmp_path / "p.sqlite",
    ).cases[0]
    assert plain.key == cases[3].key


def test_payload_file_uncertainty_applies_and_is_overridden_key_by_key():
    study = Study.from_file(ROOT / "studies" / "robust.toml")
    by = {(c.definition["payload"], c.definition.get("robust", {}).get("mode")): c for c in study.cases}
    own = by[("panel-a-uncertain.toml", "evaluate")].definition
    assert own["robust"]["uncertainty"] == {
        "mass": [0.816, 1.224],
        "com_box": None,
        "com_radius": 0.05,
        "inertia_scale": None,
    }
    assert own["baseline"] == {"layouts": 64, "backend": "casadi"}
    assert {m for _, m in by} == {"evaluate", "optimize"} and len(study.cases) == 7
    text = '[study]\nname = "o"\n[[cases]]\npayload = "%s"\nuncertainty = { com_box = [[-0.01, 0.02], [0, 0]] }\n' % (
        ROOT / "studies" / "panel-a-uncertain.toml"
    )
    import tomllib

    case = Study.from_dict(tomllib.loads(text), database="unused.sqlite").cases[0]
    # the file's mass range stays, its disk is replaced by the case's box
    assert case.definition["robust"]["uncertainty"] == {
        "mass": [0.816, 1.224],
        "com_box": [[-0.01, 0.02], [0.0, 0.0]],
        "com_radius": None,
        "inertia_scale": None,
    }


@pytest.mark.parametrize(
    "case, expected",
    [
        ("uncertainty = { mass = [0.2, 0.3] }", ["does not contain the case's mass 0.71", "mass_scale"]),
        ("uncertainty = { mass_scale = [1.1, 1.3] }", ["mass_scale [1.1, 1.3]", "0 < lo <= 1 <= hi"]),
        ("uncertainty = { mass = [0.6, 0.8], mass_scale = [0.9, 1.1] }", ["both mass", "keep one"]),
        ("uncertainty = { com_radius = 0.05, com_box = [[0, 0], [0, 0]] }", ["com_box or com_radius"]),
        ("uncertainty = { com_radius = nan }", ["com_radius"]),
        ("uncertainty = { spin = 1 }", ["unknown key(s) ['spin']", "mass_scale"]),
        ('robust = "optimise"', ["'optimise'", "'optimize'"]),
        ('robust = "optimize"', ["needs an uncertain payload", "uncertainty = {"]),
        ('gain = "fixed"', ["gain applies to robust cases only"]),
        ('gain = "adaptive"\nuncertainty = { com_radius = 0.01 }', ["'adaptive'", "'rescheduled'"]),
        (
            'uncertainty = { com_radius = 0.01 }\nrobust = "optimize"\nformulation = "ipopt-kkt"',
            ["'ipopt-kkt'", 'formulation = "nelder-mead"'],
        ),
        (
            'uncertainty = { com_radius = 0.01 }\nrobust = "optimize"\noptions = { xatol = 1e-3 }',
            ["options ['xatol']", "robust_options"],
        ),
        ("uncertainty = { com_radius = 0.01 }\nrobust_options = { rounds = 2 }", ["['rounds']", "refine, samples"]),
        ("uncertainty = { com_radius = 0.01 }\nrobust_options = { refine = 1 }", ["refine must be true or false"]),
        ('uncertainty = { com_radius = 0.01 }\nrobust = "optimize"\nbaseline = 8', ["baseline compares"]),
        ("baseline = 0", ["baseline.layouts must be >= 1"]),
        ('baseline = { layouts = 8, backend = "qp" }', ["'qp'", "casadi, c, python"]),
    ],
)
def test_bad_robust_fields_name_the_value_the_fix_and_the_line(tmp_path, case, expected):
    text = '[study]\nname = "bad"\n\n[defaults]\npayload = "panel-b"\nmodules = 3\n\n[[cases]]\n' + case + "\n"
    with pytest.raises(StudyFileError) as err:
        Study.from_file(write_study(tmp_path, text, "bad.toml"))
    message = str(err.value)
    assert "bad.toml, line" in message and "[[cases]] #1" in message
    for part in expected:
        assert part in message, (part, message)


def test_cli_refuses_a_bad_robust_field_in_one_line(tmp_path, capsys):
    path = write_study(tmp_path, '[study]\nname = "b"\n[[cases]]\nrobust = "optimize"\n', "b.toml")
    assert main(["study", "run", str(path), "--executor", "serial", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "needs an uncertain payload" in err and "Traceback" not in err
    assert not path.with_suffix(".sqlite").exists()


def test_rescheduled_worst_case_is_the_worst_nominal_problem_of_the_corners(robust_run):
    _, _, rows = robust_run
    row = rows[0]
    assert row["status"] == "done" and row["robust_mode"] == "evaluate" and row["gain"] == "rescheduled"
    payload, _ = load_payload("panel-b")
    # Independent: each corner's payload as its own nominal problem (what `evaluate --mass M` computes).
    corners = {
        m: Problem(payload.with_mass(m), 3).evaluate(row["theta"]).margin_closed_form
        for m in (0.8 * payload.mass, 1.2 * payload.mass)
    }
    nominal = Problem(payload, 3).evaluate(row["theta"]).margin_closed_form
    worst_mass = min(corners, key=corners.get)
    assert row["worst_margin"] == pytest.approx(min(min(corners.values()), nominal), rel=1e-9)
    assert row["nominal_margin"] == pytest.approx(nominal, rel=1e-9) and row["margin"] == pytest.approx(nominal)
    assert row["worst_margin"] <= row["nominal_margin"]
    assert row["binding_scenario"]["mass"] == pytest.approx(worst_mass) and row["binding_scenario"]["stable"]


def test_zero_width_region_gives_the_nominal_margin_exactly(robust_run):
    _, _, rows = robust_run
    row = rows[1]
    assert row["gain"] == "fixed" and row["worst_margin"] == row["nominal_margin"] == row["margin"]


def test_robust_optimum_is_not_worse_than_the_nominal_optimum_in_the_worst_case(robust_run):
    _, _, rows = robust_run
    row = rows[2]
    assert row["status"] == "done" and row["robust_mode"] == "optimize"
    other = row["robust"]["nominal_optimum"]
    assert row["worst_margin"] >= other["worst_margin"] - 1e-12
    assert row["worst_margin"] <= row["nominal_margin"] and other["worst_margin"] <= other["nominal_margin"]
    payload, _ = load_payload("panel-b")
    problem = Problem(payload, 3)
    assert row["nominal_margin"] == pytest.approx(problem.evaluate(row["theta"]).margin_closed_form, rel=1e-9)
    assert other["nominal_margin"] == pytest.approx(problem.evaluate(other["theta"]).margin_closed_form, rel=1e-9)
    assert row["robust"]["exchange"]["rounds"] == 1
    if not row["robust"]["exchange"]["converged"]:
        assert "exchange not converged" in row["solver_status"]


def test_payload_clearance_and_buildable_columns_match_an_independent_geometry(robust_run):
    _, _, rows = robust_run
    for row in rows:
        payload, _ = load_payload("panel-b")
        ev = Problem(payload, 3).evaluate(row["theta"])
        data = json.loads(json.dumps(ev.to_dict(matrices=True), default=lambda o: np.asarray(o).tolist()))
        check = independent_check(data)
        assert row["payload_clearance"] == pytest.approx(ev.payload_clearance, abs=1e-12)
        # never more optimistic than the independent disk-and-arm clearance; same verdict
        assert row["payload_clearance"] <= check["payload"] + TOL
        assert row["buildable"] == (check["payload"] >= -TOL and check["between_modules"] >= -TOL)


def test_baseline_scores_buildable_layouts_and_flags_a_search_below_it(robust_run):
    _, _, rows = robust_run
    row = rows[0]
    b = row["baseline"]
    assert b["requested"] == 12 and b["layouts"] == 12 and sum(b["statuses"].values()) == 12
    assert b["statuses"] == {"ok": 12} and b["best_status"] == "ok" and row["baseline_margin"] == b["best_margin"]
    payload, _ = load_payload("panel-b")
    problem = Problem(payload, 3)
    assert problem.buildable(b["theta"]) and problem.spacing_violation(b["theta"]) == 0.0
    assert b["best_margin"] == pytest.approx(problem.evaluate(b["theta"]).margin_closed_form, rel=1e-9)
    below = row["margin"] < b["best_margin"] - 1e-6 * max(1.0, abs(b["best_margin"]))
    assert below == ("below the random-search baseline" in row["solver_status"])
    assert rows[1]["baseline"] is None and rows[1]["baseline_margin"] is None


def test_store_export_and_summary_tables_show_the_robust_columns(robust_run):
    tmp, study, rows = robust_run
    with sqlite3.connect(study.database) as con:
        got = con.execute("SELECT key, worst_margin, gain, buildable FROM cases ORDER BY idx").fetchall()
    assert [(k, w, g, bool(bd)) for k, w, g, bd in got] == [
        (r["key"], r["worst_margin"], r["gain"], r["buildable"]) for r in rows
    ]
    assert {"worst_margin", "nominal_margin", "binding_scenario", "payload_clearance", "buildable"} <= set(
        EXPORT_COLUMNS
    )
    exported = study.results().export(tmp / "r.csv").read_text().splitlines()
    assert len(exported) == 4 and "worst_margin" in exported[0]
    from casadi_codesign.study.report import _baseline_lines, _robust_lines

    text = "\n".join(_robust_lines(rows) + _baseline_lines([r for r in rows if r["baseline"]]))
    assert "## Robust cases (3)" in text and "## Random-search baselines (1)" in text
    for r in rows:
        assert f"`{r['key']}`" in text
        assert f"{r['worst_margin']:.5f}" in text
    assert f"{rows[0]['baseline_margin']:.5f}" in text and "12 of 12 (ok 12)" in text


@pytest.mark.slow
def test_report_shows_the_robust_cases(robust_run):
    tmp, study, rows = robust_run
    out = tmp / "report"
    summary = study.results().report(out)
    assert (out / "robust_margins.png").read_bytes()[:4] == b"\x89PNG"
    text = (out / "summary.md").read_text()
    assert "## Robust cases (3)" in text and "## Random-search baselines (1)" in text
    for r in rows:
        assert f"`{r['key']}`" in text
    assert [r["key"] for r in summary["robust"]] == [r["key"] for r in rows]
    assert f"{rows[0]['worst_margin']:.5f}" in text


def test_schema_1_database_gains_the_new_columns_when_resumed(tmp_path):
    path = write_study(
        tmp_path,
        '[study]\nname = "old"\n[defaults]\nstarts = 1\noptions = { max_evaluations = 5 }\n[grid]\nmodules = [3, 4]\n',
        "old.toml",
    )
    study = Study.from_file(path)
    store = ResultStore.create_or_check(study.database, study.spec)
    con = store.connection
    con.execute("DROP VIEW cases")
    for c in _ADDED_COLUMNS:
        con.execute(f"ALTER TABLE results DROP COLUMN {c}")
    con.execute(
        "INSERT INTO results (key, status, error, wall_time) VALUES (?, 'failed', 'old row', 0)", (study.cases[0].key,)
    )
    store.close()
    old = load_results(study.database).rows()  # read without migrating
    assert old[0]["error"] == "old row" and old[0]["payload_clearance"] is None and old[0]["buildable"] is None
    study.run(executor="serial", progress=False)  # opened for writing: migrated, the missing case computed
    rows = load_results(study.database).rows()
    assert rows[0]["error"] == "old row" and rows[1]["status"] == "done"
    assert math.isfinite(rows[1]["payload_clearance"]) and rows[1]["buildable"] is not None
    with sqlite3.connect(study.database) as con:
        assert con.execute("SELECT payload_clearance FROM cases WHERE idx = 1").fetchone()[0] == pytest.approx(
            rows[1]["payload_clearance"]
        )


def test_random_buildable_layouts_and_screening_against_scipy():
    from casadi_codesign.study.layouts import random_buildable_layouts, screen_layouts

    problem = Problem(load_payload("panel-c")[0], 3)
    layouts = random_buildable_layouts(problem, 6, np.random.default_rng(3))
    assert layouts.shape == (6, 3)
    for th in layouts[:2]:  # buildable by the independent disk-and-arm geometry
        data = json.loads(
            json.dumps(problem.evaluate(th).to_dict(matrices=True), default=lambda o: np.asarray(o).tolist())
        )
        check = independent_check(data)
        assert check["payload"] >= -TOL and check["between_modules"] >= -TOL
    kept, batch = screen_layouts(problem, layouts, 2)
    scipy_margins = [problem.evaluate(th).margin_closed_form for th in layouts]
    order = np.argsort(scipy_margins)[::-1][:2]
    assert np.array_equal(kept, layouts[order]) and batch.statuses == ["ok"] * 6
    assert np.allclose(batch.margins, scipy_margins, rtol=1e-12)
