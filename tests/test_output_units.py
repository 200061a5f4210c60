"""Every printed metric and every numeric CSV column carries its unit (scanned, not compared with fixed text)."""

from __future__ import annotations

import csv
import re

import pytest

from casadi_codesign.cli.main import main

from _studies import write_study

#: A number that is a measured value (a decimal point or an exponent), not a count or a label.
VALUE = re.compile(r"(?<![\w.])-?\d+\.\d+(?:e[+-]?\d+)?")
#: What counts as a unit: a bracketed unit, an SI symbol after the value, degrees, percent,
#: standard deviations of a margin, or "relative" for ratios.
UNIT = re.compile(r"\[[^\]]+\]|\d\s?(?:mm|m|kg|N|s|rad|deg|m/s|rad/s)\b|°|%|std devs|\brelative\b")
#: A summary line: two spaces, a name, at least two spaces, the value(s).
METRIC_LINE = re.compile(r"^  (\S[^:]*?)\s{2,}(.*)$")


def _parts(text: str) -> list[str]:
    """``text`` split at the commas outside brackets and parentheses."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        depth += ch in "([" and 1 or (ch in ")]" and -1 or 0)
        if ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    return parts + [text[start:]]


def metric_lines_without_units(text: str) -> list[str]:
    bad = []
    for line in text.splitlines():
        m = METRIC_LINE.match(line)
        if not m or m.group(1).startswith(("json", "csv", "plot", "design file", "status", "formulation")):
            continue
        values = m.group(2)
        # every comma-separated part with a value must name its unit (or share the line's bracketed one)
        if VALUE.search(values) and not UNIT.search(line):
            bad.append(line)
            continue
        if "[" in m.group(1):
            continue  # "angles [deg]  45.00,135.00": the name carries the unit of every part
        for part in _parts(values):
            if VALUE.search(part) and not UNIT.search(part):
                bad.append(f"{line}   <- {part!r}")
    return bad


def test_scanner_flags_a_metric_without_unit():
    assert metric_lines_without_units("  settling       settling_time 3.5, rise_time 0.4 s")
    assert metric_lines_without_units("  margin         0.2648 (closed form)")
    assert not metric_lines_without_units("  margin         0.2648 std devs at unit intensity")


@pytest.fixture(scope="module")
def design_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("units")
    path = folder / "e.json"
    args = ["evaluate", "--payload", "panel-a", "--theta-deg", "45,135,225,315", "--json", str(path)]
    assert main(args) == 0
    return path


def test_evaluate_metric_lines_carry_units(design_file, capsys):
    assert main(["evaluate", "--design", str(design_file)]) == 0
    out = capsys.readouterr().out
    assert "margin at W" in out  # both scales, each labelled with its intensity
    assert metric_lines_without_units(out) == []


@pytest.mark.parametrize("scenario", ["added-mass", "step"])
def test_simulate_metric_lines_and_csv_headers_carry_units(design_file, tmp_path, capsys, scenario):
    out_csv = tmp_path / "run.csv"
    args = ["simulate", "--design", str(design_file), "--scenario", scenario, "--duration", "4", "--csv", str(out_csv)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert metric_lines_without_units(out) == []
    with open(out_csv, newline="") as fh:
        header = next(csv.reader(fh))
    assert [h for h in header if not re.search(r"\[[^\]]+\]$", h)] == []


def test_study_csv_numeric_headers_carry_units(tmp_path, capsys):
    study = write_study(tmp_path)
    assert main(["study", "run", str(study)]) == 0
    out_csv = tmp_path / "out.csv"
    assert main(["study", "export", str(study), "--csv", str(out_csv)]) == 0
    capsys.readouterr()
    with open(out_csv, newline="") as fh:
        rows = list(csv.DictReader(fh))

    def numeric(column):
        values = [r[column] for r in rows if r[column] not in ("", "True", "False")]
        try:
            return bool(values) and all(float(v) is not None for v in values)
        except ValueError:
            return False

    unitless = [h for h in rows[0] if numeric(h) and not re.search(r"\[[^\]]+\]$", h)]
    assert unitless == []
    assert main(["study", "export", str(study), "--json", str(tmp_path / "rows.json")]) == 0
