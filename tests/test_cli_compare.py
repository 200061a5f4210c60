"""``casadi-codesign compare`` and ``optimize --formulation`` from the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from casadi_codesign import Problem, load_payload
from casadi_codesign.cli.main import main


def test_compare_prints_the_table_and_writes_json(tmp_path, capsys):
    path = tmp_path / "cmp.json"
    rc = main(
        [
            "compare",
            "--payload",
            "panel-c",
            "--starts",
            "1",
            "--formulations",
            "nelder-mead,ipopt-closed-form",
            "--json",
            str(path),
            "--quiet",
        ]
    )
    out = capsys.readouterr().out
    data = json.loads(path.read_text())
    assert rc == (0 if data["agree"] else 1)
    for word in ("formulation", "best margin", "evals", "wall", "nelder-mead", "ipopt-closed-form", "agree:"):
        assert word in out
    assert [r["formulation"] for r in data["runs"]] == ["nelder-mead", "ipopt-closed-form"]
    for r in data["runs"]:
        assert set(r["backend_margins"]) >= {"python", "qp"}
        assert len(r["theta"]) == 3 and len(r["module_centres"]) == 3
        assert r["evaluations"] > 0 and r["wall_time"] > 0
        # Build (generated code) and search are reported apart; together they fit in the run's wall time.
        assert r["build_time"] >= 0 and r["search_time"] > 0
        assert r["build_time"] + r["search_time"] <= r["wall_time"] * (1 + 1e-9) + 1e-6
    m = [r["margin"] for r in data["runs"]]
    base = data["random_search_baseline"]
    assert base["layouts"] > 0 and base["theta"] is not None
    # The baseline's layout is buildable by the package's exact check, and its margin is the scipy path's.
    problem = Problem(*load_payload("panel-c"))
    assert problem.buildable(np.array(base["theta"]))
    assert base["best_margin"] == pytest.approx(problem.evaluate(np.array(base["theta"])).margin, rel=1e-9)
    assert data["agree"] == (
        abs(m[0] - m[1]) <= 1e-6 * max(map(abs, m))
        and all(r["backend_spread"] <= 1e-9 and r["status"].startswith("ok") for r in data["runs"])
        and min(m) >= base["best_margin"] * (1 - 1e-6)
    )


def test_optimize_with_ipopt_writes_formulation_centres_and_clearance(tmp_path, capsys):
    path = tmp_path / "opt.json"
    rc = main(
        [
            "optimize",
            "--payload",
            "panel-b",
            "--formulation",
            "ipopt-closed-form",
            "--starts",
            "2",
            "--json",
            str(path),
            "--no-plot",
            "--quiet",
        ]
    )
    assert rc == 0
    data = json.loads(path.read_text())
    assert data["formulation"] == "ipopt-closed-form"
    assert data["clearance"] == pytest.approx(2 * (0.165 + 0.203 / 2) + 0.02)
    centres = np.array(data["module_centres"])
    assert centres.shape == (3, 2)
    d = np.linalg.norm(centres[:, None] - centres[None], axis=2)[np.triu_indices(3, 1)]
    assert d.min() >= data["clearance"] - 1e-6
    assert data["status"].startswith("ok")
    assert "ipopt" in data and data["ipopt"]["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@pytest.mark.parametrize(
    "argv, message",
    [
        (["optimize", "--formulation", "simplex"], "valid formulations: nelder-mead, ipopt-closed-form, ipopt-kkt"),
        (["compare", "--formulations", "nelder-mead,simplex"], "unknown formulation(s) simplex"),
        (["compare", "--clearance", "-0.2"], "clearance"),
        (["compare", "--payload", "panel-a", "--modules", "9"], "too small for 9 modules"),
        (["compare", "--starts", "0"], "--starts"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, message, capsys):
    rc = main(argv + ["--quiet"] if argv[0] == "compare" else argv + ["--quiet", "--no-plot"])
    err = capsys.readouterr().err
    assert rc == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1


def test_compare_help_lists_formulations(capsys):
    with pytest.raises(SystemExit):
        main(["compare", "--help"])
    out = capsys.readouterr().out
    assert "nelder-mead, ipopt-closed-form, ipopt-kkt" in out and "--json" in out
