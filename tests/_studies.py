"""Shared pieces of the study tests: a small study file and a view of result rows."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Cheap cases: one start, a small evaluation budget.  Two infeasible definitions:
# panel-c with 20 kg cannot hover on 3 modules, panel-a has no room for 7 modules.
SMALL_STUDY = """\
[study]
name = "small"
seed = 7

[defaults]
starts = 1
options = { xatol = 1e-3, fatol = 1e-6, max_evaluations = 60 }

[grid]
payload = ["panel-c"]
modules = [3]
mass = [0.5, 0.9]

[[cases]]
payload = "panel-b"
modules = 3
mass = 0.7
thrust_max = 5.0

[[cases]]
payload = "panel-c"
modules = 3
mass = 20.0

[[cases]]
payload = "panel-a"
modules = 7
"""

RESULT_FIELDS = (
    "status",
    "theta",
    "margin",
    "margin_qp",
    "h2_cost",
    "K",
    "evaluations",
    "solver_status",
    "error",
    "feasible",
    "spacing_violation",
    "total_mass",
)


def write_study(tmp_path: Path, text: str = SMALL_STUDY, name: str = "small.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def result_view(rows):
    return {r["key"]: {f: r[f] for f in RESULT_FIELDS} for r in rows}
