"""Studies under faults: a worker killed by a signal, files that are not studies, a Dask scheduler without workers."""

from __future__ import annotations

import signal

import pytest
from _crash import DieOnUnpickle

from casadi_codesign.cli import main
from casadi_codesign.errors import ExecutorError, StudyFileError
from casadi_codesign.study import Study, load_results
from casadi_codesign.study.execute import died_message

CHEAP = """\
[study]
name = "faults"
seed = 3

[defaults]
starts = 1
options = { xatol = 1e-3, fatol = 1e-6, max_evaluations = 40 }

[[cases]]
payload = "panel-c"
modules = 3
mass = 0.6

[[cases]]
payload = "panel-b"
modules = 3
mass = 0.7

[[cases]]
payload = "panel-c"
modules = 3
mass = 0.8
"""


def test_a_worker_killed_by_a_signal_fails_its_case_and_the_study_goes_on(tmp_path):
    path = tmp_path / "faults.toml"
    path.write_text(CHEAP)
    study = Study.from_file(path)
    # The panel-b case kills whichever worker process receives it (as crashing native code would).
    study.spec.payloads["panel-b"] = DieOnUnpickle(signal.SIGSEGV)
    summary = study.run(executor="processes", workers=1, progress=False)
    assert summary.ran == 3 and summary.failed == 1 and summary.done == 2
    with load_results(study.database) as results:
        rows = {r["payload"]: r for r in results.rows() if r["payload"] == "panel-b"}
        done = [r for r in results.rows() if r["payload"] == "panel-c"]
    crashed = rows["panel-b"]
    assert crashed["status"] == "failed"
    assert "SIGSEGV" in crashed["error"] and "worker process died" in crashed["error"]
    # The two other cases ran on fresh workers and are complete results.
    assert [r["status"] for r in done] == ["done", "done"]
    assert all(r["margin"] is not None and r["margin"] > 0 for r in done)


def test_died_message_names_signals_and_exit_statuses():
    assert "SIGKILL" in died_message(-signal.SIGKILL)
    assert "SIGBUS" in died_message(-signal.SIGBUS)
    assert "status 3" in died_message(3)


@pytest.mark.parametrize(
    "text, expect",
    [
        ("", "no \\[study\\] table"),
        ("# only a comment\n", "no \\[study\\] table"),
        ('[grid]\nmodules = [3]\npayload = ["panel-c"]\n', "no \\[study\\] table"),
        ('[study]\nname = "x"\n', "names no case"),
        ('[study]\nname = "x"\n[defaults]\nmodules = 3\n', "names no case"),
        ('[study]\nname = "x"\n[grid]\n', "\\[grid\\]: is empty"),
        ('[study]\nname = "x"\n[[grid]]\nmodules = [3]\n[[grid]]\n', "is empty"),
    ],
)
def test_files_that_name_no_study_or_no_case_are_errors(tmp_path, text, expect):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(StudyFileError, match=expect):
        Study.from_file(path)


def test_study_status_refuses_a_file_that_is_not_a_study(tmp_path, capsys):
    other = tmp_path / "pyproject.toml"
    other.write_text('[project]\nname = "x"\n')
    binary = tmp_path / "picture.png"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00")
    for target in (other, binary, tmp_path):
        assert main(["study", "status", str(target)]) == 2
        err = capsys.readouterr().err
        assert "not" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_dask_scheduler_without_workers_times_out_clearly(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    path = tmp_path / "faults.toml"
    path.write_text(CHEAP)
    study = Study.from_file(path)
    with distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=None) as cluster:
        with pytest.raises(ExecutorError, match="has no workers after 1 s"):
            study.run(executor="dask", scheduler=cluster.scheduler_address, connect_timeout=1.0, progress=False)
    assert not study.database.exists()  # nothing written


@pytest.mark.parametrize("timeout", [0.0, -1.0, float("nan"), float("inf")])
def test_connect_timeout_must_be_a_positive_number(timeout):
    from casadi_codesign.study.execute import make_executor

    with pytest.raises(ExecutorError, match="--connect-timeout must be a positive number"):
        make_executor("dask", workers=1, connect_timeout=timeout)


def test_a_case_whose_margin_paths_disagree_says_so(tmp_path, monkeypatch):
    from casadi_codesign.cost.problem import Evaluation

    monkeypatch.setattr(Evaluation, "disagreements", lambda self: ["margin from the 8N QPs differs (forced)"])
    path = tmp_path / "faults.toml"
    path.write_text(CHEAP.split("[[cases]]")[0] + "[[cases]]" + CHEAP.split("[[cases]]")[1])
    study = Study.from_file(path)
    study.run(executor="serial", progress=False)
    with load_results(study.database) as results:
        (row,) = results.rows()
    assert row["status"] == "done" and "WARNING: margin from the 8N QPs differs" in row["solver_status"]
