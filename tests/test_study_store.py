"""The study database: other definitions and second runners refused, retries, unwritable, read-only and full storage."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from casadi_codesign.errors import StudyDatabaseError
from casadi_codesign.study import Study, load_results
from casadi_codesign.study.store import ResultStore

from _studies import SMALL_STUDY, write_study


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
