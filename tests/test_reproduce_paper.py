"""``scripts/reproduce_paper.py`` runs end to end and writes every table and figure."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "reproduce_paper.py"


def test_reproduce_paper_smoke_writes_every_table_and_figure(tmp_path):
    spec = importlib.util.spec_from_file_location("reproduce_paper", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "out"
    code = module.main(["--smoke", "--out", str(out)])
    assert code == 0
    tables = ["designs", "table2_hover", "table3_wind", "saturation", "step", "added_mass", "circle", "hinf",
              "validation", "saturation_long"]
    for name in tables:
        rows = list(csv.reader((out / f"{name}.csv").open()))
        assert len(rows) >= 2, name
    for fig in ["layouts", "hover_panel-a", "wind_panel-b", "step_panel-a", "added_mass_panel-a",
                "added_mass_panel-b", "circle_panel-c", "covariance"]:
        assert (out / f"{fig}.png").stat().st_size > 1000, fig
    report = (out / "report.md").read_text()
    for title in ("Table II", "Table III", "Reference step", "Added mass", "Circle", "H2 vs H∞", "Validation"):
        assert title in report
    hover = list(csv.reader((out / "table2_hover.csv").open()))
    assert [r[0] for r in hover[1:]] == ["x [m]", "y [m]", "z [m]", "yaw [rad]", "pitch [rad]", "roll [rad]"]
