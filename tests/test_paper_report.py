"""``casadi_codesign.paper.report``: cells, markdown and CSV tables, and files written atomically into ``out`` only."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

from casadi_codesign.errors import OutputError
from casadi_codesign.paper.report import Report, fmt, md_table, pm, write_csv


def test_cells_and_values_with_errors():
    assert fmt(None) == "N/A"
    assert fmt(np.bool_(True)) == "True" and fmt(np.int64(7)) == "7"
    assert fmt(float("nan")) == "nan" and fmt(0.123456) == "0.1235" and fmt(0.123456, 2) == "0.12"
    assert pm(None, 1.0) == "N/A"
    assert pm(12.345, 0.0, 3, " %") == "12.3 % (noise-free)"
    assert pm(12.345, 1.234, 3, " %") == "12.3 % ± 1.2 %"
    assert pm(12.345, None) == "12.3"


def test_markdown_table_has_one_line_per_row_and_escapes_bars():
    text = md_table(["a", "b"], [[1, "x|y"], [None, 2.5]])
    assert text.splitlines() == ["| a | b |", "|---|---|", "| 1 | x/y |", "| N/A | 2.5 |"]


def test_csv_reads_back_with_the_csv_module(tmp_path):
    rows = [["panel-a", 0.1234567891234, None], ["evenly spaced from 45°, moved (10°, 20°)", 3, True]]
    write_csv(tmp_path / "t.csv", ["name", "value", "flag"], rows)
    back = list(csv.reader((tmp_path / "t.csv").open()))
    assert back[0] == ["name", "value", "flag"]
    assert back[1] == ["panel-a", "0.1234567891234", ""]
    assert back[2] == ["evenly spaced from 45°, moved (10°, 20°)", "3", "True"]


def test_report_writes_its_files_into_the_folder_asked_and_nowhere_else(tmp_path, monkeypatch):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    out = tmp_path / "out"
    out.mkdir()
    report = Report(out)
    report.section("First", "Some text.")
    report.table("numbers", ["k", "v"], [["a", 1.5], ["b", None]], caption="A caption.")
    report.figure("plot.png", "A figure")
    report.text("Closing words.")
    report.data["values"] = {"array": np.arange(3), "nan": float("nan"), "x": np.float64(2.5)}
    report.write("# Header\n\n", "| findings |\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cwd", "out"]
    assert list(cwd.iterdir()) == []
    assert sorted(p.name for p in out.iterdir()) == ["numbers.csv", "report.md", "results.json"]
    text = (out / "report.md").read_text()
    assert text.startswith("# Header\n\n| findings |\n")
    order = [
        text.index(s) for s in ("## First", "A caption.", "| a | 1.5 |", "(`numbers.csv`)", "![A figure](plot.png)")
    ]
    assert order == sorted(order) and text.rstrip().endswith("Closing words.")
    assert json.loads((out / "results.json").read_text()) == {"values": {"array": [0, 1, 2], "nan": None, "x": 2.5}}


def test_a_failed_write_keeps_the_previous_report_whole(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.md").write_text("previous report\n")
    report = Report(out)
    report.section("New", "text " * 1000)

    def fail(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", fail)
    with pytest.raises(OutputError, match="report.md"):
        report.write("# New header\n", "")
    assert (out / "report.md").read_text() == "previous report\n"
    assert [p.name for p in out.iterdir()] == ["report.md"], "a temporary file was left behind"
