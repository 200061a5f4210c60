"""A search stopped by its evaluation budget says so: in its status, the CLI summary and study rows."""

from __future__ import annotations

import json

from casadi_codesign import formulations
from casadi_codesign.cli import main
from casadi_codesign.cost.design import OK_MESSAGE
from casadi_codesign.search_status import Status
from casadi_codesign.study import Study


def test_nelder_mead_budget_stopped_starts_are_reported(panel_problems):
    problem = panel_problems["panel-b"]
    cut = formulations.solve(problem, "nelder-mead", starts=2, seed=0, max_evaluations=25, restarts=0)
    full = formulations.solve(problem, "nelder-mead", starts=2, seed=0, restarts=0)
    assert cut.budget_stopped and cut.status is Status.BUDGET_STOPPED
    assert cut.message.startswith("2 of 2 starts stopped at max_evaluations=25")
    # each cut start used its whole budget (scipy may overshoot by up to a simplex of N + 1 points)
    assert all(s.budget_stopped and 25 <= s.evaluations <= 25 + problem.n_modules + 2 for s in cut.starts)
    # the full searches converged, needed more than the budget, and the cut search fell short of them
    assert not full.budget_stopped and full.status is Status.OK and full.status == "ok" and full.message == OK_MESSAGE
    assert all(not s.budget_stopped and s.evaluations > 25 for s in full.starts)
    assert cut.margin < full.margin
    record = cut.to_dict(matrices=False)
    assert record["budget_stopped"] is True and record["status"] == "budget-stopped"
    assert record["message"] == cut.message


def test_cli_summary_and_json_say_budget_reached(tmp_path, capsys):
    out = tmp_path / "o.json"
    assert (
        main(
            [
                "optimize",
                "--payload",
                "panel-b",
                "--formulation",
                "nelder-mead",
                "--starts",
                "1",
                "--budget",
                "20",
                "--no-plot",
                "--quiet",
                "--json",
                str(out),
            ]
        )
        == 1  # the result is printed and written, and the exit status says it is not final
    )
    captured = capsys.readouterr()
    text = captured.out
    assert captured.err.strip().startswith("casadi-codesign optimize: budget-stopped: 1 of 1 starts")
    assert "status         budget-stopped\n" in text
    assert "message        1 of 1 starts stopped at max_evaluations=20" in text
    assert "WARNING        the search ran out of its budget" in text
    data = json.loads(out.read_text())
    assert data["budget_stopped"] is True and data["starts"][0]["budget_stopped"] is True


def test_study_rows_counts_and_report_separate_budget_stopped_cases(tmp_path, capsys):
    study = Study.from_dict(
        {
            "study": {"name": "budget", "seed": 3},
            "defaults": {"payload": "panel-b", "modules": 3, "starts": 1, "options": {"restarts": 0}},
            "cases": [{"options": {"restarts": 0, "max_evaluations": 20}}, {"mass": 0.8}],
        },
        database=tmp_path / "b.sqlite",
    )
    summary = study.run(executor="serial", progress=False)
    assert summary.done == 2 and summary.budget_stopped == 1
    rows = study.results().rows()
    assert [r["budget_stopped"] for r in rows] == [True, False]
    assert rows[0]["solver_status"].startswith("budget-stopped: 1 of 1 starts") and rows[1]["solver_status"] == "ok"
    assert rows[0]["evaluations"] >= 20 and rows[1]["evaluations"] > 20
    counts = study.results().counts()
    assert (counts["done"], counts["converged"], counts["budget_stopped"]) == (2, 1, 1)
    report = study.results().report(tmp_path / "report")
    text = (tmp_path / "report" / "summary.md").read_text()
    assert "1 converged, 1 stopped by their evaluation budget" in text
    assert "## Stopped by the evaluation budget (1)" in text and rows[0]["key"] in text
    assert [r["key"] for r in report["budget_stopped"]] == [rows[0]["key"]]
    # both cases have N = 3: no margin-against-modules plot, and the summary says why
    assert "margin_vs_modules" not in report["files"] and not (tmp_path / "report" / "margin_vs_modules.png").exists()
    assert "](margin_vs_modules.png)" not in text and any("values of modules" in n for n in report["notes"])
    assert (tmp_path / "report" / "margin_vs_mass.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["study", "status", str(tmp_path / "b.sqlite")]) == 0
    assert f"budget-stopped {rows[0]['key']}" in capsys.readouterr().out
