"""Studies: file validation, stable keys, executors agreeing, kill -9 and resume, storage errors, export, report."""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from casadi_codesign import Problem, ThrustModule, Weights, load_payload
from casadi_codesign.cli import main
from casadi_codesign.errors import ExecutorError, StudyDatabaseError, StudyFileError
from casadi_codesign.study import EXPORT_COLUMNS, Study, load_results
from casadi_codesign.study.execute import build_case_problem
from casadi_codesign.study.spec import load_base_payload
from casadi_codesign.study.store import ResultStore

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

RESULT_FIELDS = ("status", "theta", "margin", "margin_qp", "h2_cost", "K", "evaluations", "solver_status", "error",
                 "feasible", "spacing_violation", "total_mass")


def write_study(tmp_path: Path, text: str = SMALL_STUDY, name: str = "small.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def result_view(rows):
    return {r["key"]: {f: r[f] for f in RESULT_FIELDS} for r in rows}


# ---------------------------------------------------------------------- file format
def test_expansion_keys_seeds_and_definitions(tmp_path):
    study = Study.from_file(write_study(tmp_path))
    assert len(study.cases) == 5
    again = Study.from_file(write_study(tmp_path, name="copy.toml"))
    assert [c.key for c in again.cases] == [c.key for c in study.cases]
    for case in study.cases:
        # the key is the SHA-256 of the canonical JSON of the definition, computed here independently
        text = json.dumps(case.definition, sort_keys=True, separators=(",", ":"))
        assert case.key == hashlib.sha256(text.encode()).hexdigest()[:16]
    # an integer mass is the same case as the float; another mass or study seed is another case
    alt = SMALL_STUDY.replace("mass = 0.7", "mass = 0.70").replace("mass = [0.5, 0.9]", "mass = [0.5, 0.9]")
    assert [c.key for c in Study.from_file(write_study(tmp_path, alt, "alt.toml")).cases] == study.spec.keys
    other_seed = Study.from_file(write_study(tmp_path, SMALL_STUDY.replace("seed = 7", "seed = 8"), "s8.toml"))
    assert set(other_seed.spec.keys).isdisjoint(study.spec.keys)
    assert all(a.definition["seed"] != b.definition["seed"] for a, b in zip(study.cases, other_seed.cases))
    # the definition is complete: its Problem is the one built by hand from the same numbers
    d = study.cases[2].definition
    assert (d["payload"], d["modules"], d["mass"], d["module"]["thrust_max"]) == ("panel-b", 3, 0.7, 5.0)
    payload, _ = load_payload("panel-b", 0.7)
    by_hand = Problem(payload, 3, module=ThrustModule(thrust_max=5.0), weights=Weights())
    from_definition = build_case_problem(d, load_base_payload("panel-b", None)[0])
    assert json.dumps(from_definition.describe(), sort_keys=True) == json.dumps(by_hand.describe(), sort_keys=True)
    # explicit seeds are used as given
    seeded = Study.from_dict({"study": {"name": "x"}, "grid": {"seed": [3, 11], "payload": ["panel-c"]}})
    assert [c.definition["seed"] for c in seeded.cases] == [3, 11]


def test_payload_file_weights_disturbance_clearance(tmp_path):
    box = tmp_path / "box.toml"
    box.write_text('[payload]\nname = "box"\nvertices = [[0, 0], [0.6, 0], [0.6, 0.4], [0, 0.4]]\n'
                   'thickness = 0.01\nmass = 0.8\nmodules = 3\n')
    data = {
        "study": {"name": "files", "seed": 3},
        "defaults": {"starts": 1, "options": {"xatol": 1e-3, "fatol": 1e-6, "max_evaluations": 60}},
        "cases": [{"payload": "box.toml", "weights": {"yaw": 20.0}, "disturbance": "physical", "clearance": 0.5}],
    }
    study = Study.from_dict(data, database=tmp_path / "files.sqlite", base_dir=tmp_path)
    (case,) = study.cases
    d = case.definition
    assert d["payload_sha256"] == hashlib.sha256(box.read_bytes()).hexdigest()
    assert (d["modules"], d["mass"], d["weights"]["yaw"], d["weights"]["position_z"]) == (3, 0.8, 20.0, 10.0)
    payload, _ = load_payload(box)
    by_hand = Problem(payload, 3, weights=Weights(yaw=20.0), disturbance="physical", clearance=0.5)
    built = build_case_problem(d, study.spec.payloads["box.toml"])
    assert json.dumps(built.describe(), sort_keys=True) == json.dumps(by_hand.describe(), sort_keys=True)
    assert study.run(executor="serial", progress=False).done == 1
    row = study.results().rows()[0]
    assert abs(by_hand.evaluate(row["theta"]).margin_closed_form - row["margin"]) <= 1e-12 * abs(row["margin"])
    # the file's content is part of the definition: another thickness is another case
    box.write_text(box.read_text().replace("thickness = 0.01", "thickness = 0.02"))
    changed = Study.from_dict(data, database=tmp_path / "files.sqlite", base_dir=tmp_path)
    assert changed.cases[0].key != case.key
    with pytest.raises(StudyDatabaseError, match="1 case"):
        changed.run(executor="serial", progress=False)


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (("mass = [0.5, 0.9]", "mas = [0.5, 0.9]"), ["unknown key 'mas'", "line 12", "[grid]"]),
        (("modules = 3\nmass = 0.7", 'modules = "three"\nmass = 0.7'),
         ["modules must be an integer", "'three'", "line 16", "[[cases]] #1"]),
        (("starts = 1", 'starts = 1\nformulation = "simplex"'),
         ["unknown formulation 'simplex'", "nelder-mead", "line 7", "[defaults]"]),
        (("[defaults]", "[defaults]\noptions = { xtol = 1 }\n[oops]"), ["unknown top-level key 'oops'"]),
        (("starts = 1\noptions = { xatol = 1e-3, fatol = 1e-6, max_evaluations = 60 }", "starts = 1\noptions = { xtol = 1 }"),
         ["no option(s) ['xtol']", "xatol", "[defaults]"]),
        (('payload = ["panel-c"]', 'payload = "panel-c"'), ["must be a non-empty array", "line 10"]),
        (('payload = ["panel-c"]', 'payload = ["missing.toml"]'), ["missing.toml", "does not exist"]),
        (("seed = 7", "seed = 7\nworkers = 3"), ["unknown key 'workers'", "[study]", "line 4"]),
    ],
)
def test_bad_study_files_name_key_file_and_line(tmp_path, edit, expected):
    path = write_study(tmp_path, SMALL_STUDY.replace(*edit))
    with pytest.raises(StudyFileError) as err:
        Study.from_file(path)
    message = str(err.value)
    assert str(path) in message
    for part in expected:
        assert part in message


def test_cli_reports_bad_file_in_one_line(tmp_path, capsys):
    path = write_study(tmp_path, SMALL_STUDY.replace("modules = [3]", "modules = [3.5]"))
    assert main(["study", "run", str(path), "--executor", "serial", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "modules must be an integer" in err and "line 11" in err
    assert not path.with_suffix(".sqlite").exists()


def test_example_studies_parse():
    quick = Study.from_file(ROOT / "studies" / "quick.toml")
    realistic = Study.from_file(ROOT / "studies" / "realistic.toml")
    assert len(quick.cases) >= 10 and len(realistic.cases) > len(quick.cases)


# ---------------------------------------------------------------------- executors agree
def test_serial_processes_dask_identical(tmp_path):
    from dask.distributed import LocalCluster

    study_file = write_study(tmp_path)
    runs = {}
    for name, kwargs in (
        ("serial", {"executor": "serial"}),
        ("processes", {"executor": "processes", "workers": 2}),
        ("dask", {"executor": "dask", "workers": 2}),
    ):
        study = Study.from_file(study_file, database=tmp_path / f"{name}.sqlite")
        summary = study.run(progress=False, **kwargs)
        assert (summary.ran, summary.done, summary.failed) == (5, 3, 2)
        rows = study.results().rows()
        runs[name] = result_view(rows)
        pids = {r["worker"].rsplit(":", 1)[1] for r in rows}
        assert (pids == {str(os.getpid())}) == (name == "serial"), (name, pids)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        study = Study.from_file(study_file, database=tmp_path / "scheduler.sqlite")
        study.run(executor="dask", scheduler=cluster.scheduler_address, progress=False)
        runs["dask-scheduler"] = result_view(study.results().rows())
    for name in ("processes", "dask", "dask-scheduler"):
        assert runs[name] == runs["serial"], name

    rows = {r["key"]: r for r in load_results(tmp_path / "serial.sqlite").rows()}
    failed = [r for r in rows.values() if r["status"] == "failed"]
    assert sorted(r["error"].split(":")[0] for r in failed) == ["InfeasibleHover", "ParameterError"]
    assert any("too small for 7 modules" in r["error"] for r in failed)
    assert all(r["theta"] is None and r["margin"] is None for r in failed)
    for r in rows.values():
        if r["status"] != "done":
            continue
        # independent check: the stored layout re-evaluated with the literal 8N QPs
        problem = build_case_problem(r["definition"], load_base_payload(r["payload"], None)[0])
        ev = problem.evaluate(r["theta"], backend="qp")
        assert abs(ev.margin_qp - r["margin"]) <= 1e-6 * abs(r["margin"])
        assert abs(ev.h2_cost - r["h2_cost"]) <= 1e-9 * abs(r["h2_cost"])
        assert np.array(r["K"]).shape == (12, 12)
        assert r["margin"] > 0 and r["feasible"] and r["spacing_violation"] == 0.0


def test_unreachable_scheduler_writes_nothing(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    study = Study.from_file(write_study(tmp_path))
    t0 = time.perf_counter()
    with pytest.raises(ExecutorError) as err:
        study.run(executor="dask", scheduler=f"tcp://127.0.0.1:{port}", connect_timeout=1.0, progress=False)
    assert f"tcp://127.0.0.1:{port}" in str(err.value) and "Nothing was written" in str(err.value)
    assert time.perf_counter() - t0 < 60
    assert sorted(p.name for p in tmp_path.iterdir()) == ["small.toml"]
    with pytest.raises(ExecutorError, match="only used by the dask executor"):
        study.run(executor="processes", scheduler=f"tcp://127.0.0.1:{port}", progress=False)
    with pytest.raises(ExecutorError, match="unknown executor 'threads'"):
        study.run(executor="threads", progress=False)


# ---------------------------------------------------------------------- interruption and resume
def test_sigkill_midway_then_resume(tmp_path):
    import psutil

    text = SMALL_STUDY.replace("mass = [0.5, 0.9]", "mass = [0.5, 0.6, 0.7, 0.8, 0.9, 1.0]")
    study_file = write_study(tmp_path, text)
    db = study_file.with_suffix(".sqlite")
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    cmd = [sys.executable, "-m", "casadi_codesign.cli", "study", "run", str(study_file), "--workers", "2", "--quiet"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    finished = 0
    workers = []
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if db.exists():
                try:
                    with sqlite3.connect(db) as con:
                        finished = con.execute("SELECT COUNT(*) FROM results").fetchone()[0]
                except sqlite3.OperationalError:
                    finished = 0
                if finished >= 2:
                    break
            time.sleep(0.05)
        assert proc.poll() is None, f"runner ended before it could be killed: {proc.communicate()}"
        workers = psutil.Process(proc.pid).children(recursive=True)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    # orphaned worker processes notice the lost coordinator and exit
    assert workers
    gone, alive = psutil.wait_procs(workers, timeout=30)
    assert not alive, f"worker processes left running after kill -9 of the runner: {alive}"
    with sqlite3.connect(db) as con:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    first = {r["key"]: r for r in load_results(db).rows() if r["status"] != "pending"}
    total = len(Study.from_file(study_file).cases)
    assert 2 <= len(first) < total
    for r in first.values():  # whole rows only
        if r["status"] == "done":
            assert len(r["theta"]) == 3 and math.isfinite(r["margin"]) and r["finished_at"] and r["K"]
        else:
            assert r["error"]

    rerun = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert f"skipped {len(first)} already saved" in rerun.stdout
    rows = load_results(db).rows()
    assert sorted(r["key"] for r in rows) == sorted(Study.from_file(study_file).spec.keys)
    with sqlite3.connect(db) as con:
        assert con.execute("SELECT COUNT(*), COUNT(DISTINCT key) FROM results").fetchone() == (total, total)
    assert all(r["status"] in ("done", "failed") for r in rows)
    for r in rows:  # cases finished before the kill were not recomputed
        if r["key"] in first:
            assert r["finished_at"] == first[r["key"]]["finished_at"]


def test_ctrl_c_stops_workers_and_resumes(tmp_path):
    import psutil

    text = SMALL_STUDY.replace("mass = [0.5, 0.9]", "mass = [0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2]")
    study_file = write_study(tmp_path, text)
    db = study_file.with_suffix(".sqlite")
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    cmd = [sys.executable, "-m", "casadi_codesign.cli", "study", "run", str(study_file), "--workers", "2", "--quiet"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if db.exists():
            try:
                with sqlite3.connect(db) as con:
                    if con.execute("SELECT COUNT(*) FROM results").fetchone()[0] >= 1:
                        break
            except sqlite3.OperationalError:
                pass
        time.sleep(0.05)
    assert proc.poll() is None, f"runner ended before the interrupt: {proc.communicate()}"
    workers = psutil.Process(proc.pid).children(recursive=True)
    assert workers, "the processes executor started no worker process"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted;" in err and "cases are saved: run the same command to resume" in err
    gone, alive = psutil.wait_procs(workers, timeout=30)
    assert not alive, f"worker processes left running: {alive}"
    saved = load_results(db).counts()
    assert saved["pending"] >= 1
    rerun = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    with sqlite3.connect(db) as con:
        total = len(Study.from_file(study_file).cases)
        assert con.execute("SELECT COUNT(*), COUNT(DISTINCT key) FROM results").fetchone() == (total, total)


def test_other_definition_refused_and_database_untouched(tmp_path):
    study_file = write_study(tmp_path)
    study = Study.from_file(study_file)
    study.run(executor="serial", progress=False)
    db = study.database
    before = db.read_bytes()
    changed = write_study(tmp_path, SMALL_STUDY.replace("mass = [0.5, 0.9]", "mass = [0.5, 1.1]"), "changed.toml")
    with pytest.raises(StudyDatabaseError) as err:
        Study.from_file(changed, database=db).run(executor="serial", progress=False)
    message = str(err.value)
    assert "different definition" in message and "grid.mass" in message and "[0.5, 0.9]" in message
    assert "[0.5, 1.1]" in message and "1 case(s) only in the study file, 1 only in the database" in message
    assert db.read_bytes() == before
    # unchanged definition: nothing to do
    assert Study.from_file(study_file).run(executor="serial", progress=False).ran == 0


def test_second_runner_on_one_database_refused(tmp_path):
    import fcntl

    study = Study.from_file(write_study(tmp_path))
    lock_path = Path(f"{study.database}.lock")
    with open(lock_path, "w") as held:  # what a running runner holds
        held.write("pid 12345 on elsewhere")
        held.flush()
        fcntl.flock(held.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(StudyDatabaseError, match="being written by another runner .pid 12345 on elsewhere."):
            study.run(executor="serial", progress=False)
    assert study.run(executor="serial", progress=False).ran == 5  # released: runs


def test_retry_failed_reruns_only_failures(tmp_path):
    study = Study.from_file(write_study(tmp_path))
    study.run(executor="serial", progress=False)
    done_before = {r["key"]: r["finished_at"] for r in study.results().rows() if r["status"] == "done"}
    summary = study.run(executor="serial", progress=False, retry_failed=True)
    assert (summary.ran, summary.failed, summary.skipped) == (2, 2, 3)
    after = {r["key"]: r["finished_at"] for r in study.results().rows() if r["status"] == "done"}
    assert after == done_before


def test_unwritable_database_fails_before_any_case(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    study = Study.from_file(write_study(tmp_path), database=blocker / "study.sqlite")
    with pytest.raises(StudyDatabaseError) as err:
        study.run(executor="serial", progress=False)
    assert str(blocker / "study.sqlite") in str(err.value) and "--database" in str(err.value)
    not_a_db = tmp_path / "junk.sqlite"
    not_a_db.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StudyDatabaseError, match="not a casadi-codesign study database"):
        Study.from_file(write_study(tmp_path), database=not_a_db).run(executor="serial", progress=False)


def test_read_only_database_refused_before_any_case(tmp_path, monkeypatch):
    """SQLITE_READONLY through ``PRAGMA query_only`` (chmod does not stop root, who runs these tests)."""
    import casadi_codesign.study.execute as execute

    study = Study.from_file(write_study(tmp_path))
    study.run(executor="serial", progress=False)
    before = study.database.read_bytes()
    store = ResultStore.open_existing(study.database)
    store.connection.execute("PRAGMA query_only = ON")
    computed = []
    monkeypatch.setattr(execute, "run_case", lambda task: computed.append(task) or pytest.fail("case computed"))
    with pytest.raises(StudyDatabaseError, match="readonly"):
        study.run(executor="serial", progress=False, retry_failed=True, store=store)
    store.close()
    assert computed == [] and study.database.read_bytes() == before
    monkeypatch.undo()
    # an empty file left by a creation killed before its transaction committed is taken over
    empty = tmp_path / "empty.sqlite"
    sqlite3.connect(empty).close()
    assert empty.exists()
    assert Study.from_file(write_study(tmp_path), database=empty).run(executor="serial", progress=False).ran == 5


def test_full_disk_stops_cleanly_and_keeps_saved_cases(tmp_path):
    """SQLITE_FULL from a page limit: the same error path as a full disk, without filling one."""
    study = Study.from_file(write_study(tmp_path))
    store = ResultStore.create_or_check(study.database, study.spec)
    pages = store.connection.execute("PRAGMA page_count").fetchone()[0]
    store.connection.execute(f"PRAGMA max_page_count = {pages + 2}")
    with pytest.raises(StudyDatabaseError) as err:
        study.run(executor="serial", progress=False, store=store)
    store.close()
    assert "full" in str(err.value) and "run the same command to resume" in str(err.value)
    with sqlite3.connect(study.database) as con:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    saved = load_results(study.database).counts()
    assert saved["pending"] >= 1
    summary = study.run(executor="serial", progress=False)
    assert summary.ran == saved["pending"] and summary.counts["pending"] == 0


# ---------------------------------------------------------------------- export, report, CLI
def test_cli_run_status_export_report_roundtrip(tmp_path, capsys):
    import pandas as pd

    study_file = write_study(tmp_path)
    assert main(["study", "status", str(study_file)]) == 0
    assert "5 cases, 0 done, 0 failed, 5 pending (no database yet" in capsys.readouterr().out
    assert main(["study", "export", str(study_file), "--csv", str(tmp_path / "early.csv")]) == 2
    assert "does not exist: run `casadi-codesign study run" in capsys.readouterr().err
    assert main(["study", "run", str(study_file), "--executor", "serial",
                 "--json", str(tmp_path / "run.json")]) == 0
    bar = capsys.readouterr().err  # the progress bar: done/total, failures, rate and ETA
    assert "5/5" in bar and "failed 2" in bar and ("case/s" in bar or "s/case" in bar)
    assert json.loads((tmp_path / "run.json").read_text())["counts"] == {"done": 3, "failed": 2, "pending": 0,
                                                                         "total": 5}
    assert main(["study", "status", str(study_file)]) == 0
    assert "5 cases, 3 done, 2 failed, 0 pending" in capsys.readouterr().out
    rows = load_results(study_file.with_suffix(".sqlite")).rows()
    with sqlite3.connect(study_file.with_suffix(".sqlite")) as con:  # the SQL view has the same rows
        view = con.execute("SELECT key, status, margin, definition FROM cases ORDER BY idx").fetchall()
    assert view == [(r["key"], r["status"], r["margin"], json.dumps(r["definition"], sort_keys=True,
                                                                    separators=(",", ":"))) for r in rows]

    assert main(["study", "export", str(study_file), "--csv", str(tmp_path / "out.csv")]) == 0
    with open(tmp_path / "out.csv", newline="") as fh:
        exported = list(csv.DictReader(fh))
    assert [e["key"] for e in exported] == [r["key"] for r in rows]
    assert list(exported[0]) == list(EXPORT_COLUMNS)
    for e, r in zip(exported, rows):
        assert e["status"] == r["status"]
        if r["status"] == "done":
            assert float(e["margin"]) == r["margin"] and json.loads(e["theta"]) == r["theta"]
            assert json.loads(e["K"]) == r["K"] and int(e["evaluations"]) == r["evaluations"]
        else:
            assert e["margin"] == "" and e["error"] == r["error"]
        assert json.loads(e["definition"]) == r["definition"]

    assert main(["study", "export", str(study_file.with_suffix(".sqlite")), "--parquet",
                 str(tmp_path / "out.parquet")]) == 0
    frame = pd.read_parquet(tmp_path / "out.parquet")
    assert list(frame["key"]) == [r["key"] for r in rows]
    done = frame[frame["status"] == "done"]
    assert list(done["margin"]) == [r["margin"] for r in rows if r["status"] == "done"]
    assert frame["margin"].isna().sum() == 2
    df = load_results(study_file.with_suffix(".sqlite")).dataframe()
    assert list(df.columns) == list(EXPORT_COLUMNS) and len(df) == 5

    out = tmp_path / "report"
    assert main(["study", "report", str(study_file), "--out", str(out), "--json", str(tmp_path / "r.json")]) == 0
    for name in ("margin_vs_mass.png", "margin_vs_modules.png", "layouts.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = (out / "summary.md").read_text()
    failed_keys = [r["key"] for r in rows if r["status"] == "failed"]
    assert all(k in summary for k in failed_keys) and "InfeasibleHover" in summary
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["notes"] == [] and {b["payload"] for b in report["best"]} == {"panel-b", "panel-c"}


def test_quick_example_from_readme(tmp_path):
    """The README's quick study, run through the CLI as documented, then its report."""
    db = tmp_path / "quick.sqlite"
    assert main(["study", "run", str(ROOT / "studies" / "quick.toml"), "--database", str(db), "--quiet"]) == 0
    counts = load_results(db).counts()
    assert counts["pending"] == 0 and counts["failed"] == 1 and counts["done"] == counts["total"] - 1
    assert main(["study", "report", str(db), "--out", str(tmp_path / "report")]) == 0
    assert (tmp_path / "report" / "summary.md").exists()
