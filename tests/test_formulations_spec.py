"""Declared formulation records, typed statuses and search info.

* Every record's options are those its ``solve`` really takes, with the same defaults
  (read from the function signatures, an independent source), and ``formulations.solve``
  refuses an unknown option or a wrong type with a package error naming the valid options.
* Outside ``formulations/``, no code of the package names a registered formulation except as
  a default value (an ``ast`` scan, shown to catch a planted use).
* Status texts of older versions (design files, study databases) read back as the same
  :class:`Status`; a design's JSON keeps a plain string status and the typed search info
  reads the keys the formulations write.
"""

from __future__ import annotations

import ast
import inspect
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from casadi_codesign import ParameterError, Problem, formulations, load_payload
from casadi_codesign.cli import main
from casadi_codesign.cost.design import Design, SearchInfo
from casadi_codesign.formulations import ipopt_starts
from casadi_codesign.search_status import Status, is_budget_status, parse_status, status_line

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.wheel


@pytest.fixture(scope="module")
def problem():
    payload, n = load_payload("panel-b")
    return Problem(payload, n)


def _accepted(fn) -> dict[str, inspect.Parameter]:
    """Keyword parameters ``fn`` takes; through ``**options`` those of the multi-start IPOPT search it forwards to."""
    params = dict(inspect.signature(fn).parameters)
    params.pop("problem", None)
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        params = {k: v for k, v in params.items() if v.kind is not inspect.Parameter.VAR_KEYWORD}
        for k, v in inspect.signature(ipopt_starts.solve_starts).parameters.items():
            params.setdefault(k, v)
        params.pop("kind", None)
    return params


@pytest.mark.parametrize("spec", formulations.specs(), ids=formulations.names())
def test_declared_options_are_those_solve_takes_with_its_defaults(spec):
    accepted = _accepted(spec.solve)
    declared = {o.name: o for o in spec.all_options()}
    assert set(declared) <= set(accepted), f"{spec.name} declares options solve does not take"
    explicit = not any(
        p.kind is inspect.Parameter.VAR_KEYWORD for p in inspect.signature(spec.solve).parameters.values()
    )
    if explicit:  # every option of an explicit signature is declared
        assert set(accepted) <= set(declared), f"{spec.name}: undeclared {sorted(set(accepted) - set(declared))}"
    for name, opt in declared.items():
        default = accepted[name].default
        if default is not inspect.Parameter.empty and name != "builder_factory":
            assert opt.default == default, f"{spec.name}.{name}: record {opt.default!r}, solve {default!r}"
        assert opt.doc and "\n" not in opt.doc
    if spec.budget is not None:
        assert spec.budget.option in declared
    assert set(spec.bench_backends) <= set(spec.backends)


def test_records_cross_reference_registered_formulations():
    names = formulations.names()
    assert len(set(names)) == len(names) and formulations.DEFAULT in names
    for spec in formulations.specs():
        assert spec.twin is None or spec.twin in names
        if spec.twin is not None:
            assert formulations.get(spec.twin).twin == spec.name  # twins check each other
    assert [s.name for s in formulations.specs() if s.supports_hessian] == [formulations.DEFAULT]


@pytest.mark.parametrize("name", formulations.names())
def test_unknown_option_is_a_package_error_naming_the_valid_ones(problem, name):
    spec = formulations.get(name)
    with pytest.raises(ParameterError) as err:
        formulations.solve(problem, name, bad_option=1)
    text = str(err.value)
    assert f"formulation {name!r} has no option(s) ['bad_option']" in text
    assert all(o in text for o in spec.option_names())


def test_wrong_option_types_and_backends_are_refused_before_any_search(problem):
    cases = [
        ("nelder-mead", {"max_evaluations": "20"}, "option max_evaluations of formulation 'nelder-mead' must be int"),
        ("nelder-mead", {"xatol": True}, "must be float"),
        ("ipopt-closed-form", {"ipopt_options": [1]}, "must be dict or None"),
        ("ipopt-kkt-callback", {"agree": 1.5}, "must be int or None"),
        ("differential-evolution", {"backend": "qp"}, "runs on the backends c, casadi, python, not 'qp'"),
    ]
    for name, options, message in cases:
        with pytest.raises(ParameterError, match=message):
            formulations.solve(problem, name, **options)


def test_optimize_help_lists_every_formulations_options(capsys):
    with pytest.raises(SystemExit):
        main(["optimize", "--help"])
    out = capsys.readouterr().out
    for spec in formulations.specs():
        assert f"{spec.name}: {spec.summary}" in out
        for opt in spec.options:
            assert f"  {opt.name} (" in out
    assert "cost evaluations for nelder-mead (default 400 x modules)" in " ".join(out.split())


# ------------------------------------------------------------------ no formulation named outside formulations/
def _named_formulations(source: str, names: set[str]) -> list[tuple[int, str]]:
    """``(line, name)`` of string constants equal to a formulation name used other than as a default value.

    Defaults are: function parameter defaults, ``default=`` keywords (argparse), and values
    assigned to a name ending in ``DEFAULT``/``DEFAULTS`` (a module's declared defaults).
    """
    tree = ast.parse(source)
    allowed: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            for d in [*node.args.defaults, *node.args.kw_defaults]:
                if d is not None:
                    allowed.update(id(n) for n in ast.walk(d))
        elif isinstance(node, ast.keyword) and node.arg == "default":
            allowed.update(id(n) for n in ast.walk(node.value))
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if node.value is not None and any(
                isinstance(t, ast.Name) and t.id.endswith(("DEFAULT", "DEFAULTS")) for t in targets
            ):
                allowed.update(id(n) for n in ast.walk(node.value))
    return sorted(
        (node.lineno, node.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant) and node.value in names and id(node) not in allowed
    )


def test_no_formulation_is_named_outside_formulations_except_as_a_default():
    names = set(formulations.names())
    found = []
    for path in sorted((ROOT / "casadi_codesign").rglob("*.py")):
        for line, name in _named_formulations(path.read_text(), names):
            found.append(f"{path.relative_to(ROOT)}:{line}: {name!r}")
    assert not found, "formulation names used in code (read the records instead):\n" + "\n".join(found)


def test_the_name_scan_finds_a_planted_use_and_allows_defaults():
    names = {"nelder-mead", "ipopt-kkt"}
    planted = (
        "def f(x, formulation='nelder-mead'):\n"
        "    if x == 'ipopt-kkt':\n"
        "        return {'nelder-mead': 1}\n"
        "LOCAL_DEFAULT = 'nelder-mead'\n"
        "p.add_argument('--f', default='ipopt-kkt')\n"
        "CHOICES = ('nelder-mead',)\n"
    )
    assert _named_formulations(planted, names) == [(2, "ipopt-kkt"), (3, "nelder-mead"), (6, "nelder-mead")]


# ------------------------------------------------------------------ typed statuses
LEGACY = [
    ("ok", Status.OK, ""),
    ("ok (Solved_To_Acceptable_Level)", Status.OK, "Solved_To_Acceptable_Level"),
    (
        "ok (Solved_To_Acceptable_Level) (stopped after 3 of 16 starts: 4 reached the best margin)",
        Status.OK,
        "Solved_To_Acceptable_Level; stopped after 3 of 16 starts: 4 reached the best margin",
    ),
    (
        "budget reached: 2 of 8 starts stopped at max_iter=500 before converging (best layout from a converged start)",
        Status.BUDGET_STOPPED,
        "2 of 8 starts stopped at max_iter=500 before converging (best layout from a converged start)",
    ),
    ("max evaluations reached", Status.BUDGET_STOPPED, "max evaluations reached"),
    (
        "not converged (IPOPT: Infeasible_Problem_Detected)",
        Status.FAILED,
        "not converged (IPOPT: Infeasible_Problem_Detected)",
    ),
    ("failed", Status.FAILED, ""),
    ("infeasible", Status.INFEASIBLE, ""),
    ("ok; WARNING: margin below the baseline", Status.OK, "WARNING: margin below the baseline"),
    ("budget-stopped: 1 of 1 starts", Status.BUDGET_STOPPED, "1 of 1 starts"),
]


@pytest.mark.parametrize("text,status,message", LEGACY, ids=[t[:30] for t, _, _ in LEGACY])
def test_status_texts_of_every_version_read_back(text, status, message):
    assert parse_status(text) == (status, message)
    assert is_budget_status(text) == (status is Status.BUDGET_STOPPED)
    assert parse_status(status_line(status, message)) == (status, message)  # the new text round-trips


def test_design_keeps_a_plain_string_status_and_splits_legacy_text(problem):
    theta = problem.evenly_spaced()
    ev = problem.evaluate(theta)
    assert ev.feasible

    def design(status, **kw):
        return Design(problem, theta, ev, "nelder-mead", "python", 1, 0.0, 0, status=status, **kw)

    d = design("ok (Solved_To_Acceptable_Level) (stopped after 1 of 3 starts: 1 reached the best margin)")
    assert d.status is Status.OK and d.ok and not d.budget_stopped
    assert d.message == "Solved_To_Acceptable_Level; stopped after 1 of 3 starts: 1 reached the best margin"
    record = json.loads(json.dumps(d.to_dict(matrices=False)))
    assert record["status"] == "ok" and record["message"] == d.message
    # after construction a status is a Status: text is refused (its words belong in the message)
    with pytest.raises(TypeError, match="Design.message"):
        d.status = "ok (fixed-iteration check failed)"
    d.status = Status.BUDGET_STOPPED
    assert d.budget_stopped and not d.ok
    d.status = Status.OK
    stopped = design("budget reached: 1 of 1 starts stopped at max_evaluations=9 before converging")
    assert stopped.budget_stopped and not stopped.ok and stopped.to_dict(matrices=False)["status"] == "budget-stopped"
    # an infeasible layout is never ok, whatever the formulation said
    bad = np.zeros(problem.n_modules)
    infeasible = Design(problem, bad, problem.evaluate(bad), "nelder-mead", "python", 1, 0.0, 0, status=Status.OK)
    assert infeasible.status is Status.INFEASIBLE and "no start found a buildable layout" in infeasible.message


def test_search_info_reads_the_keys_formulations_write():
    extras = {
        "path": "generated C",
        "starts_run": 3,
        "hessian": "L-BFGS (limited-memory)",
        "nlp_library": {"hash": "ab", "reused": False, "generate_seconds": 1.5, "compile_seconds": 2.0, "library": "x"},
        "fixed_iteration_check": {"ok": True, "margin_relative_difference": 1e-12, "resolved_with": None, "rows": [1]},
    }
    info = SearchInfo.from_extras(extras, default_starts_run=8)
    assert (info.path, info.starts_run, info.hessian, info.jacobian) == ("generated C", 3, extras["hessian"], None)
    assert info.nlp_library.build_seconds == 3.5 and not info.nlp_library.reused
    assert info.fixed_iteration_check.ok and info.fixed_iteration_check.record["rows"] == [1]
    assert info.fixed_iteration_check.summary()["margin_relative_difference"] == 1e-12
    assert SearchInfo.from_extras({}, default_starts_run=8) == SearchInfo(starts_run=8)


def test_old_design_files_and_study_databases_still_load(tmp_path, capsys):
    from casadi_codesign.design_file import load_design
    from casadi_codesign.study import Study, load_results

    from _studies import write_study

    # A design file written before the status/message split: it loads and its status reads back.
    base = tmp_path / "d.json"
    assert main(["evaluate", "--payload", "panel-b", "--theta", "1.5708,3.4,6.02", "--json", str(base)]) == 0
    record = json.loads(base.read_text())
    record.update(status="budget reached: 2 of 8 starts stopped at max_evaluations=40 before converging", message="")
    base.write_text(json.dumps(record))
    loaded = load_design(base)
    assert loaded.recorded_status == (
        Status.BUDGET_STOPPED,
        "2 of 8 starts stopped at max_evaluations=40 before converging",
    )
    assert main(["evaluate", "--design", str(base)]) == 0
    # A study database whose rows carry the older sentences: counted and flagged as they meant.
    study = Study.from_file(write_study(tmp_path))
    study.run(executor="serial", progress=False)
    done = [r["key"] for r in study.results().rows() if r["status"] == "done"]
    assert len(done) >= 3
    old = [
        "ok (Solved_To_Acceptable_Level)",
        "budget reached: 1 of 1 starts stopped at max_evaluations=20",
        "not converged",
    ]
    with sqlite3.connect(study.database) as con:
        for key, text in zip(done, old + ["ok"] * (len(done) - len(old))):
            con.execute("UPDATE results SET solver_status = ? WHERE key = ?", (text, key))
    results = load_results(study.database)
    counts = results.counts()
    assert (counts["converged"], counts["budget_stopped"]) == (len(done) - 2, 1)
    flags = {r["key"]: r["budget_stopped"] for r in results.rows() if r["status"] == "done"}
    assert [flags[k] for k in done[:3]] == [False, True, False]
    capsys.readouterr()


def test_the_formulations_page_has_a_row_per_registered_formulation():
    text = (ROOT / "docs" / "formulations.md").read_text()
    rows = {line.split("|")[1].strip().strip("`") for line in text.splitlines() if line.startswith("| `")}
    assert rows == set(formulations.names())
