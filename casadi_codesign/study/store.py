"""SQLite result store of a study: one file per study, WAL journal, one transaction per case.

Tables
------
``study``
    ``name -> value``: ``definition_hash`` (SHA-256 of the sorted case keys),
    ``definition`` (JSON of the study's tables and every expanded case), ``schema``,
    ``created``, ``package_version``.
``plan``
    One row per case of the study: key, position, definition (JSON) and its main
    fields as columns.  Written once, in one transaction, when the database is created.
``results``
    One row per *finished* case (``status`` ``done`` or ``failed``), written by the
    coordinating process in one transaction each.  A case that is not there is pending;
    a killed runner therefore leaves either a whole row or none.
``cases`` (view)
    One row per case of the plan with its results (``status`` ``pending`` when it
    has none): ``SELECT key, status, margin FROM cases``.

A database is bound to one study definition: opening it for a study whose set of
cases differs is refused with a message listing what changed.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import sqlite3
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from ..errors import StudyDatabaseError
from ..search_status import Status, is_budget_status, parse_status
from .spec import StudySpec, canonical_json


@contextlib.contextmanager
def _transaction(con: sqlite3.Connection) -> Iterator[sqlite3.Connection]:
    """One write transaction: ``BEGIN IMMEDIATE`` ... ``COMMIT``, rolled back on any error."""
    con.execute("BEGIN IMMEDIATE")
    try:
        yield con
        con.execute("COMMIT")
    except BaseException:
        try:
            con.execute("ROLLBACK")
        except sqlite3.Error:
            pass
        raise


__all__ = ["ResultStore", "RunnerLock", "RESULT_COLUMNS", "PLAN_COLUMNS", "is_empty_database"]

SCHEMA_VERSION = "2"

#: Columns of ``plan`` (besides the JSON definition): copied from the definition for SQL queries.
PLAN_COLUMNS = ("payload", "modules", "mass", "thrust_min", "thrust_max", "formulation", "backend", "starts", "seed")

#: Columns of ``results`` written from a worker's record (JSON-encoded where marked).
RESULT_COLUMNS = (
    "status",
    "theta",
    "margin",
    "margin_qp",
    "h2_cost",
    "K",
    "feasible",
    "spacing_violation",
    "total_mass",
    "evaluations",
    "wall_time",
    "solver_status",
    "error",
    "package_version",
    "worker",
    "finished_at",
    "payload_clearance",
    "buildable",
    "gain",
    "worst_margin",
    "nominal_margin",
    "binding_scenario",
    "robust",
    "baseline_margin",
    "baseline",
)
_JSON_COLUMNS = ("theta", "K", "binding_scenario", "robust", "baseline")
_BOOL_COLUMNS = ("feasible", "buildable")
#: Columns added after schema 1, with their SQL types: added to an older database when it is opened for writing.
_ADDED_COLUMNS = {
    "payload_clearance": "REAL",
    "buildable": "INTEGER",
    "gain": "TEXT",
    "worst_margin": "REAL",
    "nominal_margin": "REAL",
    "binding_scenario": "TEXT",
    "robust": "TEXT",
    "baseline_margin": "REAL",
    "baseline": "TEXT",
}

_SCHEMA = (
    """
CREATE TABLE IF NOT EXISTS study (name TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS plan (
    key TEXT PRIMARY KEY, idx INTEGER NOT NULL, definition TEXT NOT NULL, payload_path TEXT,
    payload TEXT, modules INTEGER, mass REAL, thrust_min REAL, thrust_max REAL,
    formulation TEXT, backend TEXT, starts INTEGER, seed INTEGER
);
CREATE TABLE IF NOT EXISTS results (
    key TEXT PRIMARY KEY REFERENCES plan(key),
    status TEXT NOT NULL CHECK (status IN ('done', 'failed')),
    theta TEXT, margin REAL, margin_qp REAL, h2_cost REAL, K TEXT,
    feasible INTEGER, spacing_violation REAL, total_mass REAL,
    evaluations INTEGER, wall_time REAL, solver_status TEXT, error TEXT,
    package_version TEXT, worker TEXT, finished_at TEXT,
    payload_clearance REAL, buildable INTEGER, gain TEXT, worst_margin REAL, nominal_margin REAL,
    binding_scenario TEXT, robust TEXT, baseline_margin REAL, baseline TEXT
);
"""
    + """
CREATE VIEW IF NOT EXISTS cases AS
    SELECT p.key, p.idx, COALESCE(r.status, 'pending') AS status, p.payload, p.modules, p.mass, p.thrust_min,
           p.thrust_max, p.formulation, p.backend, p.starts, p.seed, r.theta, r.margin, r.margin_qp, r.h2_cost, r.K,
           r.feasible, r.spacing_violation, r.total_mass, r.evaluations, r.wall_time, r.solver_status, r.error,
           r.package_version, r.worker, r.finished_at, r.payload_clearance, r.buildable, r.gain, r.worst_margin,
           r.nominal_margin, r.binding_scenario, r.baseline_margin, p.definition
    FROM plan p LEFT JOIN results r ON r.key = p.key;
"""
)
_VIEW = _SCHEMA[_SCHEMA.index("CREATE VIEW") :]


def _result_columns(con: sqlite3.Connection) -> set[str]:
    return {row[1] for row in con.execute("PRAGMA table_info(results)")}


def _migrate(con: sqlite3.Connection) -> None:
    """Bring a schema-1 database up to date: add the newer result columns and the view that shows them."""
    missing = [c for c in _ADDED_COLUMNS if c not in _result_columns(con)]
    if not missing:
        return
    with _transaction(con):
        for c in missing:
            con.execute(f"ALTER TABLE results ADD COLUMN {c} {_ADDED_COLUMNS[c]}")
        con.execute("DROP VIEW IF EXISTS cases")
        con.execute(_VIEW.strip().rstrip(";"))
        con.execute("INSERT OR REPLACE INTO study (name, value) VALUES ('schema', ?)", (SCHEMA_VERSION,))


def _flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(obj, dict):
        out: dict[str, Any] = {}
        for k, v in obj.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out or {prefix: {}}
    return {prefix: obj}


def describe_difference(stored: dict, current: dict, limit: int = 8) -> list[str]:
    """Human-readable differences between two stored study definitions."""
    a, b = _flatten(stored.get("source", {})), _flatten(current.get("source", {}))
    lines = []
    for k in sorted(set(a) | set(b)):
        if a.get(k, "<unset>") != b.get(k, "<unset>"):
            lines.append(
                f"{k}: database has {json.dumps(a.get(k, '<unset>'))}, study file has {json.dumps(b.get(k, '<unset>'))}"
            )
    old = {c["key"] for c in stored.get("cases", [])}
    new = {c["key"] for c in current.get("cases", [])}
    if old != new:
        lines.append(f"{len(new - old)} case(s) only in the study file, {len(old - new)} only in the database")
    if len(lines) > limit:
        lines = lines[:limit] + [f"... and {len(lines) - limit} more"]
    return lines


class ResultStore:
    """A study's SQLite database.

    Use :meth:`create_or_check` for running (creates the file or checks it belongs to
    the study) and :meth:`open_existing` for reading.
    """

    def __init__(self, path: Path, connection: sqlite3.Connection):
        self.path = Path(path)
        self.connection = connection

    # ------------------------------------------------------------ opening
    @staticmethod
    def _connect(path: Path) -> sqlite3.Connection:
        con = sqlite3.connect(str(path), timeout=30.0, isolation_level=None)
        con.row_factory = sqlite3.Row
        return con

    @classmethod
    def _wrap(cls, path: Path, exc: BaseException, doing: str) -> StudyDatabaseError:
        return StudyDatabaseError(
            f"cannot {doing} study database {str(path)!r}: {exc}; check that the directory exists, is writable "
            "and has free space, or pass --database PATH elsewhere"
        )

    @classmethod
    def open_existing(cls, path: str | Path) -> ResultStore:
        """Open a study database for reading (it must exist and be a study database)."""
        path = Path(path)
        if not path.is_file():
            raise StudyDatabaseError(
                f"study database {str(path)!r} does not exist: run `casadi-codesign study run STUDY.toml` first"
            )
        con = None
        try:
            con = cls._connect(path)
            store = cls(path, con)
            store.definition()
        except sqlite3.DatabaseError as exc:
            if con is not None:
                con.close()
            raise StudyDatabaseError(f"{str(path)!r} is not a casadi-codesign study database ({exc})") from None
        return store

    @classmethod
    def create_or_check(cls, path: str | Path, spec: StudySpec) -> ResultStore:
        """Create the database of ``spec`` at ``path``, or open it and check it is ``spec``'s.

        Raises
        ------
        StudyDatabaseError
            The file cannot be created or written, is not a study database, or was
            written by a different study definition (the message lists what differs).
        """
        from .. import __version__

        path = Path(path)
        if path.exists() and not is_empty_database(path):
            store = cls.open_existing(path)
            try:
                store.check_definition(spec)
            except StudyDatabaseError:
                store.close()
                raise
            try:
                store.connection.execute("PRAGMA journal_mode=WAL")
                store.connection.execute("PRAGMA synchronous=FULL")
                store.check_writable()
                _migrate(store.connection)
            except (sqlite3.Error, StudyDatabaseError) as exc:
                store.close()
                raise exc if isinstance(exc, StudyDatabaseError) else cls._wrap(path, exc, "open") from None
            return store
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            con = cls._connect(path)
        except (OSError, sqlite3.Error) as exc:
            raise cls._wrap(path, exc, "create") from None
        store = cls(path, con)
        try:
            con.execute("PRAGMA journal_mode=WAL")
            con.execute("PRAGMA synchronous=FULL")
            with _transaction(con):
                for statement in _SCHEMA.strip().split(";"):
                    if statement.strip():
                        con.execute(statement)
                now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
                meta = {
                    "schema": SCHEMA_VERSION,
                    "definition_hash": spec.definition_hash,
                    "definition": canonical_json(spec.stored_definition()),
                    "created": now,
                    "package_version": __version__,
                }
                con.executemany("INSERT INTO study (name, value) VALUES (?, ?)", meta.items())
                con.executemany(
                    f"INSERT INTO plan (key, idx, definition, payload_path, {', '.join(PLAN_COLUMNS)}) "
                    f"VALUES ({', '.join('?' * (4 + len(PLAN_COLUMNS)))})",
                    [
                        (
                            c.key,
                            c.index,
                            canonical_json(c.definition),
                            c.payload_path,
                            *(_plan_value(c.definition, k) for k in PLAN_COLUMNS),
                        )
                        for c in spec.cases
                    ],
                )
        except (OSError, sqlite3.Error) as exc:
            con.close()
            _remove_quietly(path)
            raise cls._wrap(path, exc, "create") from None
        return store

    def check_definition(self, spec: StudySpec) -> None:
        """Refuse a database written by another study definition, saying what differs."""
        if self.meta("definition_hash") == spec.definition_hash:
            return
        stored = self.definition()
        diff = describe_difference(stored, spec.stored_definition())
        raise StudyDatabaseError(
            f"study database {str(self.path)!r} was written by a different definition of study "
            f"{stored.get('name')!r}: "
            + "; ".join(diff)
            + ". Use another --database PATH for the changed study, or delete the file to start over"
        )

    def check_writable(self) -> None:
        """Write one small row now, so an unwritable database fails before any case is computed."""
        con = self.connection
        try:
            with _transaction(con):
                con.execute(
                    "INSERT OR REPLACE INTO study (name, value) VALUES ('opened', ?)",
                    (_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),),
                )
        except sqlite3.Error as exc:
            raise self._wrap(self.path, exc, "write") from None

    def close(self) -> None:
        self.connection.close()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------ reading
    def meta(self, name: str) -> str | None:
        row = self.connection.execute("SELECT value FROM study WHERE name = ?", (name,)).fetchone()
        return None if row is None else row[0]

    def definition(self) -> dict:
        text = self.meta("definition")
        if text is None:
            raise sqlite3.DatabaseError("no study definition table")
        return json.loads(text)

    def finished_keys(self, statuses: Iterable[str] = ("done", "failed")) -> set[str]:
        statuses = tuple(statuses)
        q = f"SELECT key FROM results WHERE status IN ({', '.join('?' * len(statuses))})"
        return {r[0] for r in self.connection.execute(q, statuses)}

    def counts(self) -> dict[str, int]:
        """Cases by status: ``done``, ``failed``, ``pending`` and ``total``."""
        total = self.connection.execute("SELECT COUNT(*) FROM plan").fetchone()[0]
        out = {"done": 0, "failed": 0}
        for status, n in self.connection.execute("SELECT status, COUNT(*) FROM results GROUP BY status"):
            out[status] = n
        out["pending"] = total - out["done"] - out["failed"]
        out["total"] = total
        # Done cases split by how their search ended (search_status.parse_status, which also reads the
        # sentences older versions stored): converged, stopped by the evaluation budget, or otherwise
        # (infeasible, failed).
        statuses = [
            parse_status(st)[0]
            for (st,) in self.connection.execute("SELECT solver_status FROM results WHERE status = 'done'")
        ]
        out["budget_stopped"] = sum(st is Status.BUDGET_STOPPED for st in statuses)
        out["converged"] = sum(st is Status.OK for st in statuses)
        out["other_done"] = out["done"] - out["budget_stopped"] - out["converged"]
        return out

    def rows(self) -> list[dict]:
        """One dict per case of the plan (pending cases have ``status`` ``"pending"``), in study order."""
        have = _result_columns(self.connection)  # a schema-1 database opened for reading lacks the newer ones
        cols = ", ".join(f"r.{c}" if c in have else f"NULL AS {c}" for c in RESULT_COLUMNS if c != "status")
        q = (
            f"SELECT p.key, p.idx, COALESCE(r.status, 'pending') AS status, "
            f"{', '.join('p.' + c for c in PLAN_COLUMNS)}, {cols}, p.definition "
            "FROM plan p LEFT JOIN results r ON r.key = p.key ORDER BY p.idx"
        )
        out = []
        for row in self.connection.execute(q):
            d = dict(row)
            for c in _JSON_COLUMNS:
                d[c] = None if d[c] is None else json.loads(d[c])
            d["definition"] = json.loads(d["definition"])
            for c in _BOOL_COLUMNS:
                if d[c] is not None:
                    d[c] = bool(d[c])
            robust = d["definition"].get("robust")
            d["robust_mode"] = None if robust is None else robust["mode"]
            d["budget_stopped"] = is_budget_status(d["solver_status"]) if d["status"] == "done" else None
            out.append(d)
        return out

    # ------------------------------------------------------------ writing
    def save(self, record: dict) -> None:
        """Write one finished case in one transaction (replacing a failed row on retry)."""
        values = [record["key"]]
        for c in RESULT_COLUMNS:
            v = record.get(c)
            if c in _JSON_COLUMNS and v is not None:
                v = canonical_json(v)
            if c in _BOOL_COLUMNS and v is not None:
                v = int(bool(v))
            values.append(v)
        con = self.connection
        try:
            with _transaction(con):
                con.execute(
                    f"INSERT OR REPLACE INTO results (key, {', '.join(RESULT_COLUMNS)}) "
                    f"VALUES ({', '.join('?' * (1 + len(RESULT_COLUMNS)))})",
                    values,
                )
        except sqlite3.Error as exc:
            raise StudyDatabaseError(
                f"cannot write case {record['key']} to study database {str(self.path)!r}: {exc}. Every case "
                "saved before is intact; free space or make the file writable and run the same command to resume"
            ) from None


class RunnerLock:
    """An exclusive ``flock`` on ``<database>.lock`` held while a runner writes the database.

    Two runners on one database would compute the same cases twice; the second is
    refused.  The operating system releases the lock when the runner dies, even by
    ``kill -9``, so a stale lock cannot block a resume.  (No lock where ``fcntl`` is
    missing, i.e. on Windows.)
    """

    def __init__(self, database: Path):
        self.path = Path(f"{database}.lock")
        self.handle = None

    def acquire(self) -> RunnerLock:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - Windows
            return self
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            handle = open(self.path, "a+")
        except OSError as exc:
            raise StudyDatabaseError(
                f"cannot create the runner lock {str(self.path)!r}: {exc}; check that the directory is writable "
                "or pass --database PATH elsewhere"
            ) from None
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.seek(0)
            owner = handle.read().strip() or "another process"
            handle.close()
            raise StudyDatabaseError(
                f"study database {str(self.path)[:-5]!r} is being written by another runner ({owner}); wait for it "
                "to finish, or stop it, then run again"
            ) from None
        import os
        import socket

        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()} on {socket.gethostname()}")
        handle.flush()
        self.handle = handle
        return self

    def release(self) -> None:
        if self.handle is not None:
            self.handle.close()  # closing the descriptor releases the flock
            self.handle = None


def is_empty_database(path: Path) -> bool:
    """An SQLite file without tables: a creation that was killed before its one transaction committed."""
    try:
        con = sqlite3.connect(str(path))
        try:
            return con.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()[0] == 0
        finally:
            con.close()
    except sqlite3.DatabaseError:
        return False


def _plan_value(definition: dict, column: str):
    if column in ("thrust_min", "thrust_max"):
        return definition["module"][column]
    return definition[column]


def _remove_quietly(path: Path) -> None:
    for p in (path, Path(f"{path}-wal"), Path(f"{path}-shm")):
        try:
            p.unlink()
        except OSError:
            pass
