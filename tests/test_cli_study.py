"""``casadi-codesign study``: run, status, export and report round trip, and the quick example."""

from __future__ import annotations

import csv
import json
import sqlite3

from casadi_codesign.cli.main import main
from casadi_codesign.study import EXPORT_COLUMNS, load_results

from _studies import ROOT, write_study


# ---------------------------------------------------------------------- export, report, CLI
def test_cli_run_status_export_report_roundtrip(tmp_path, capsys):
    import pandas as pd

    study_file = write_study(tmp_path)
    assert main(["study", "status", str(study_file)]) == 0
    assert "5 cases, 0 done, 0 failed, 5 pending (no database yet" in capsys.readouterr().out
    assert main(["study", "export", str(study_file), "--csv", str(tmp_path / "early.csv")]) == 2
    assert "does not exist: run `casadi-codesign study run" in capsys.readouterr().err
    assert main(["study", "run", str(study_file), "--executor", "serial", "--json", str(tmp_path / "run.json")]) == 0
    bar = capsys.readouterr().err  # the progress bar: done/total, failures, rate and ETA
    assert "5/5" in bar and "failed 2" in bar and ("case/s" in bar or "s/case" in bar)
    counts = json.loads((tmp_path / "run.json").read_text())["counts"]
    stopped, other = counts.pop("budget_stopped"), counts.pop("other_done")
    assert counts.pop("converged") == 3 - stopped - other
    assert counts == {"done": 3, "failed": 2, "pending": 0, "total": 5}
    assert main(["study", "status", str(study_file)]) == 0
    out = capsys.readouterr().out
    assert "5 cases, 3 done" in out and "2 failed, 0 pending" in out
    rows = load_results(study_file.with_suffix(".sqlite")).rows()
    with sqlite3.connect(study_file.with_suffix(".sqlite")) as con:  # the SQL view has the same rows
        view = con.execute("SELECT key, status, margin, definition FROM cases ORDER BY idx").fetchall()
    assert view == [
        (r["key"], r["status"], r["margin"], json.dumps(r["definition"], sort_keys=True, separators=(",", ":")))
        for r in rows
    ]

    assert main(["study", "export", str(study_file), "--csv", str(tmp_path / "out.csv")]) == 0
    with open(tmp_path / "out.csv", newline="") as fh:
        exported = list(csv.DictReader(fh))
    # headers carry units in brackets ("mass [kg]"); read the rows by plain column name
    assert [h.split(" [")[0] for h in exported[0]] == list(EXPORT_COLUMNS)
    exported = [{k.split(" [")[0]: v for k, v in e.items()} for e in exported]
    assert [e["key"] for e in exported] == [r["key"] for r in rows]
    for e, r in zip(exported, rows):
        assert e["status"] == r["status"]
        if r["status"] == "done":
            assert float(e["margin"]) == r["margin"] and json.loads(e["theta"]) == r["theta"]
            assert json.loads(e["K"]) == r["K"] and int(e["evaluations"]) == r["evaluations"]
        else:
            assert e["margin"] == "" and e["error"] == r["error"]
        assert json.loads(e["definition"]) == r["definition"]

    assert (
        main(["study", "export", str(study_file.with_suffix(".sqlite")), "--parquet", str(tmp_path / "out.parquet")])
        == 0
    )
    frame = pd.read_parquet(tmp_path / "out.parquet")
    assert list(frame["key"]) == [r["key"] for r in rows]
    done = frame[frame["status"] == "done"]
    assert list(done["margin"]) == [r["margin"] for r in rows if r["status"] == "done"]
    assert frame["margin"].isna().sum() == 2
    df = load_results(study_file.with_suffix(".sqlite")).dataframe()
    assert list(df.columns) == list(EXPORT_COLUMNS) and len(df) == 5

    out = tmp_path / "report"
    assert main(["study", "report", str(study_file), "--out", str(out), "--json", str(tmp_path / "r.json")]) == 0
    for name in ("margin_vs_mass.png", "layouts.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # every finished case has N = 3: a plot against the module count would show one x value
    assert not (out / "margin_vs_modules.png").exists()
    summary = (out / "summary.md").read_text()
    assert "](margin_vs_modules.png)" not in summary and "](margin_vs_mass.png)" in summary
    failed_keys = [r["key"] for r in rows if r["status"] == "failed"]
    assert all(k in summary for k in failed_keys) and "InfeasibleHover" in summary
    report = json.loads((tmp_path / "r.json").read_text())
    # panel-b has one finished case: no panel of its own against the mass
    assert report["notes"] == [
        "margin_vs_mass.png: payload(s) panel-b left out (one value of mass each)",
        "margin_vs_modules.png not drawn: no payload has cases at two or more values of modules (all at 3)",
    ]
    assert {b["payload"] for b in report["best"]} == {"panel-b", "panel-c"}


def test_quick_example_from_readme(tmp_path):
    """The README's quick study, run through the CLI as documented, then its report."""
    db = tmp_path / "quick.sqlite"
    assert main(["study", "run", str(ROOT / "studies" / "quick.toml"), "--database", str(db), "--quiet"]) == 0
    counts = load_results(db).counts()
    assert counts["pending"] == 0 and counts["failed"] == 1 and counts["done"] == counts["total"] - 1
    assert counts["budget_stopped"] == 0  # the example's budget is enough for every search to converge
    assert main(["study", "report", str(db), "--out", str(tmp_path / "report")]) == 0
    assert (tmp_path / "report" / "summary.md").exists()


def test_report_labels_name_the_payload_not_its_file(tmp_path):
    """A payload file's own name labels the report (``L-plate``, not ``lplate.toml``); a vanished file keeps its spec."""
    from casadi_codesign.study.report import _label_payloads

    toml = tmp_path / "lplate.toml"
    toml.write_text(
        '[payload]\nname = "L-plate"\nvertices = [[0, 0], [0.5, 0], [0.5, 0.4], [0, 0.4]]\nthickness = 0.01\nmass = 0.8\n'
    )
    rows = [
        {"payload": "lplate.toml", "payload_path": str(toml)},
        {"payload": "panel-b", "payload_path": None},
        {"payload": "gone.toml", "payload_path": str(tmp_path / "gone.toml")},
    ]
    _label_payloads(rows)
    assert [r["payload_label"] for r in rows] == ["L-plate", "panel-b", "gone.toml"]
