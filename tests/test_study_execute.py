"""Study execution: executors agreeing bit for bit, unreachable schedulers, kill -9 / Ctrl-C and resume."""

from __future__ import annotations

import math
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from casadi_codesign.errors import ExecutorError
from casadi_codesign.study import Study, load_results
from casadi_codesign.study.execute import build_case_problem
from casadi_codesign.study.spec import load_base_payload

from _studies import ROOT, SMALL_STUDY, result_view, write_study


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

    # Enough work after the first saved case that the interrupt always lands mid-study: cases
    # that run to their evaluation budget (tolerances they cannot meet), about a second each.
    masses = ", ".join(f"{0.5 + 0.05 * k:.2f}" for k in range(12))
    text = SMALL_STUDY.replace("mass = [0.5, 0.9]", f"mass = [{masses}]").replace(
        "xatol = 1e-3, fatol = 1e-6, max_evaluations = 60", "xatol = 1e-12, fatol = 1e-15, max_evaluations = 800"
    )
    study_file = write_study(tmp_path, text)
    db = study_file.with_suffix(".sqlite")
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    cmd = [sys.executable, "-m", "casadi_codesign.cli", "study", "run", str(study_file), "--workers", "2", "--quiet"]
    # The runner gets the default SIGINT disposition, as from a terminal, whatever the
    # disposition of the test process (an ignored signal is inherited by child processes).
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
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
    assert "interrupted (SIGINT);" in err and "cases are saved: run the same command to resume" in err
    gone, alive = psutil.wait_procs(workers, timeout=30)
    assert not alive, f"worker processes left running: {alive}"
    saved = load_results(db).counts()
    assert saved["pending"] >= 1
    rerun = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    with sqlite3.connect(db) as con:
        total = len(Study.from_file(study_file).cases)
        assert con.execute("SELECT COUNT(*), COUNT(DISTINCT key) FROM results").fetchone() == (total, total)


# ---------------------------------------------------------------------- scripts without the main guard
UNGUARDED_SCRIPT = """\
{prelude}
from casadi_codesign.study import Study

with open("runs.txt", "a") as fh:  # one line per execution of this script's top level
    fh.write("ran\\n")
study = Study.from_dict({{"study": {{"name": "u", "seed": 1}},
                         "defaults": {{"starts": 1, "options": {{"max_evaluations": 30, "restarts": 0}}}},
                         "grid": {{"payload": ["panel-b"], "mass": [0.6, 0.8]}}}}, database="u.sqlite")
summary = study.run(executor="processes", workers=2, progress=False)
print("done", summary.done, "failed", summary.failed)
"""


def _run_script(tmp_path, prelude=""):
    script = tmp_path / "unguarded.py"
    script.write_text(UNGUARDED_SCRIPT.format(prelude=prelude))
    return subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300)


def test_study_at_the_top_level_of_a_script_runs_without_the_main_guard(tmp_path):
    proc = _run_script(tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "done 2 failed 0" in proc.stdout
    # the workers did not re-run the script: its top level ran once, in the parent
    assert (tmp_path / "runs.txt").read_text().splitlines() == ["ran"]
    rows = load_results(tmp_path / "u.sqlite").rows()
    assert [r["status"] for r in rows] == ["done", "done"]


def test_workers_that_import_the_script_get_the_guard_explained(tmp_path):
    # Without the stand-in main module, spawn re-runs the script in each worker: the study call
    # there is refused with the fix instead of the runner-lock and dead-worker errors.
    proc = _run_script(
        tmp_path,
        "import contextlib\nimport casadi_codesign.study.execute as execute\n"
        "execute.workers_without_main = contextlib.nullcontext",
    )
    # (each dead worker fails only its case, so the run itself may end normally)
    assert "Study.run was called while a worker process was importing" in proc.stderr
    assert 'Put the code that runs the study under `if __name__ == "__main__":`' in proc.stderr
    assert "being written by another runner" not in proc.stderr
