"""Scripted optimization studies: declarative sweeps, executors, resumable SQLite results, reports.

Quick use::

    from casadi_codesign.study import Study

    study = Study.from_file("studies/quick.toml")      # or Study.from_dict({...}, database=...)
    summary = study.run(executor="processes", workers=2)
    rows = study.results().rows()                     # one dict per case
    df = study.results().dataframe()                  # pandas
    study.results().export("quick.csv")
    study.results().report("quick-report")

See :mod:`.spec` (file format, keys, seeds), :mod:`.store` (database),
:mod:`.execute` (executors) and :mod:`.report`.
"""

from __future__ import annotations

import csv
import io as _io
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import StudyDatabaseError, StudyFileError
from ..progress import on_terminal, stage_line
from ..search_status import is_budget_status
from .execute import EXECUTORS, make_executor, refuse_start_while_importing_main, run_case
from .spec import CASE_FIELDS, Case, StudySpec, load_study_file, parse_study
from .store import ResultStore, RunnerLock, is_empty_database

__all__ = [
    "CASE_FIELDS",
    "EXECUTORS",
    "EXPORT_COLUMNS",
    "EXPORT_UNITS",
    "export_header",
    "Case",
    "RunSummary",
    "Study",
    "StudyResults",
    "StudySpec",
    "load_results",
    "run_case",
]

#: Columns of ``study export`` (``theta``, ``K`` and ``definition`` as JSON text).
EXPORT_COLUMNS = (
    "key",
    "idx",
    "status",
    "payload",
    "modules",
    "mass",
    "thrust_min",
    "thrust_max",
    "formulation",
    "backend",
    "starts",
    "seed",
    "margin",
    "margin_qp",
    "h2_cost",
    "feasible",
    "spacing_violation",
    "total_mass",
    "evaluations",
    "wall_time",
    "solver_status",
    "budget_stopped",
    "error",
    "theta",
    "K",
    "package_version",
    "worker",
    "finished_at",
    "payload_clearance",
    "buildable",
    "robust_mode",
    "gain",
    "nominal_margin",
    "worst_margin",
    "binding_scenario",
    "baseline_margin",
    "robust",
    "baseline",
    "definition",
)
_JSON_EXPORT = ("theta", "K", "binding_scenario", "robust", "baseline", "definition")

#: Unit of each numeric column of :data:`EXPORT_COLUMNS`; the CSV header names the column
#: with its unit in brackets (``mass [kg]``).  Margins are standard deviations at unit
#: intensity (W = I); ``count`` columns are whole numbers.
EXPORT_UNITS = {
    "idx": "count",
    "modules": "count",
    "mass": "kg",
    "thrust_min": "N",
    "thrust_max": "N",
    "starts": "count",
    "seed": "count",
    "margin": "std devs at W=I",
    "margin_qp": "std devs at W=I",
    "h2_cost": "weighted output per unit intensity",
    "spacing_violation": "m",
    "total_mass": "kg",
    "evaluations": "count",
    "wall_time": "s",
    "theta": "rad",
    "K": "SI: N per state unit",
    "payload_clearance": "m",
    "nominal_margin": "std devs at W=I",
    "worst_margin": "std devs at W=I",
    "baseline_margin": "std devs at W=I",
}


def export_header(column: str) -> str:
    """The CSV header of an :data:`EXPORT_COLUMNS` column: ``"mass [kg]"``, or the name alone for text columns."""
    unit = EXPORT_UNITS.get(column)
    return f"{column} [{unit}]" if unit else column


@dataclass
class RunSummary:
    """What one :meth:`Study.run` did."""

    database: Path
    executor: str
    total: int
    skipped: int
    ran: int
    done: int
    failed: int
    wall_time: float
    counts: dict
    #: Cases of this run (among ``done``) whose search ran out of its evaluation budget.
    budget_stopped: int = 0

    def to_dict(self) -> dict:
        return {
            "database": str(self.database),
            "executor": self.executor,
            "total": self.total,
            "skipped": self.skipped,
            "ran": self.ran,
            "done": self.done,
            "failed": self.failed,
            "budget_stopped": self.budget_stopped,
            "wall_time": self.wall_time,
            "counts": self.counts,
        }


class Study:
    """A study: its expanded cases and where its results go.

    Parameters
    ----------
    spec : StudySpec
        From :meth:`from_file` or :meth:`from_dict`.
    database : path, optional
        Overrides the study's database (default: ``[study] database``, else the study
        file with suffix ``.sqlite``).
    """

    def __init__(self, spec: StudySpec, database: str | Path | None = None):
        self.spec = spec
        self.database = Path(database) if database is not None else spec.database

    @classmethod
    def from_file(cls, path: str | Path, database: str | Path | None = None) -> Study:
        return cls(load_study_file(path), database)

    @classmethod
    def from_dict(cls, data: dict, database: str | Path | None = None, base_dir: str | Path | None = None) -> Study:
        """A study from the tables of a study file given as a dict (payload paths relative to ``base_dir``)."""
        spec = parse_study(data, base_dir=Path(base_dir) if base_dir is not None else None)
        return cls(spec, database)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def cases(self) -> list[Case]:
        return self.spec.cases

    def _database(self) -> Path:
        if self.database is None:
            raise StudyDatabaseError(
                f"study {self.name!r} has no database path: pass database=PATH (or set [study] database)"
            )
        return self.database

    def _check_existing(self) -> None:
        """Refuse (before anything starts or is written) a database of another study definition."""
        path = self._database()
        if path.exists() and not is_empty_database(path):
            store = ResultStore.open_existing(path)
            try:
                store.check_definition(self.spec)
            finally:
                store.close()

    def run(
        self,
        executor: str = "processes",
        workers: int | None = None,
        scheduler: str | None = None,
        retry_failed: bool = False,
        progress: bool = True,
        connect_timeout: float = 5.0,
        store: ResultStore | None = None,
    ) -> RunSummary:
        """Run every case not yet in the database; each finished case is saved in its own transaction.

        Parameters
        ----------
        executor : {"serial", "processes", "dask"}
            Where cases run; results are identical on all three.
        workers : int, optional
            Worker processes (default: the CPUs available); ignored by ``serial`` and
            by ``dask`` with a ``scheduler``.
        scheduler : str, optional
            Address of a running Dask scheduler (``tcp://host:8786``); default: a
            ``LocalCluster``.
        retry_failed : bool
            Also rerun the cases recorded as failed.
        progress : bool
            tqdm bar on stderr (done/total, failures, ETA).
        connect_timeout : float
            Seconds to wait for the Dask scheduler.
        store : ResultStore, optional
            An already opened store of this study (advanced use and tests).

        Raises
        ------
        StudyDatabaseError
            The database belongs to another definition or cannot be written; every
            case saved before the error is kept.
        ExecutorError
            Unknown executor, unreachable scheduler (raised before anything is written),
            or a call made while a worker process of the calling script imports it.

        Notes
        -----
        Worker processes import only the package, not the calling script, so a script
        may run a study at its top level without ``if __name__ == "__main__":``.
        """
        refuse_start_while_importing_main()
        t0 = time.perf_counter()
        if store is None:
            self._check_existing()
            if self._database().exists() and not is_empty_database(self._database()):
                # nothing left to do: do not start workers or a cluster
                with ResultStore.open_existing(self._database()) as existing:
                    skip = existing.finished_keys(("done",) if retry_failed else ("done", "failed"))
                    if all(c.key in skip for c in self.spec.cases):
                        make_executor(executor, workers=workers, scheduler=scheduler)  # still validate options
                        n = len(self.spec.cases)
                        return RunSummary(
                            database=self._database(),
                            executor=executor,
                            total=n,
                            skipped=n,
                            ran=0,
                            done=0,
                            failed=0,
                            wall_time=time.perf_counter() - t0,
                            counts=existing.counts(),
                        )
        runner = make_executor(executor, workers=workers, scheduler=scheduler, connect_timeout=connect_timeout)
        runner.start()  # first: an unreachable scheduler leaves no file behind
        try:
            lock = RunnerLock(self._database() if store is None else store.path).acquire()
        except BaseException:
            runner.close(cancel=True)
            raise
        own_store = store is None
        bar = None
        cancel = True
        try:
            if store is None:
                store = ResultStore.create_or_check(self._database(), self.spec)
            else:
                store.check_definition(self.spec)
                store.check_writable()
            skip = store.finished_keys(("done",) if retry_failed else ("done", "failed"))
            todo = [c for c in self.spec.cases if c.key not in skip]
            tasks = (
                {"key": c.key, "definition": c.definition, "payload": self.spec.payloads[c.definition["payload"]]}
                for c in todo
            )
            from tqdm import tqdm

            total = len(self.spec.cases)
            bar = tqdm(
                total=total,
                initial=total - len(todo),
                desc=self.name,
                unit="case",
                disable=None if progress else True,  # bars only on a terminal
                dynamic_ncols=True,
            )
            failed_before = store.counts()["failed"] if not retry_failed else 0
            done = failed = stopped = 0
            bar.set_postfix_str(f"failed {failed_before}")
            for record in runner.map_unordered(tasks):
                store.save(record)
                if record["status"] == "done":
                    done += 1
                    stopped += is_budget_status(record.get("solver_status"))
                else:
                    failed += 1
                bar.update(1)
                bar.set_postfix_str(
                    f"failed {failed_before + failed}" + (f", budget-stopped {stopped}" if stopped else "")
                )
            cancel = False
            counts = store.counts()
            if progress and not on_terminal():  # a log gets one line for the finished run instead of a bar
                print(
                    stage_line(
                        self.name,
                        total - len(todo) + done + failed,
                        total,
                        "case",
                        time.perf_counter() - t0,
                        f"failed {failed_before + failed}" + (f", budget-stopped {stopped}" if stopped else ""),
                    ),
                    file=sys.stderr,
                    flush=True,
                )
        finally:
            if bar is not None:
                bar.close()
            try:
                runner.close(cancel=cancel)
            finally:
                if own_store and store is not None:
                    store.close()
                lock.release()
        return RunSummary(
            database=self._database(),
            executor=runner.describe(),
            total=len(self.spec.cases),
            skipped=len(self.spec.cases) - len(todo),
            ran=done + failed,
            done=done,
            failed=failed,
            wall_time=time.perf_counter() - t0,
            counts=counts,
            budget_stopped=stopped,
        )

    def results(self) -> StudyResults:
        """The results saved so far (the database must exist and belong to this study)."""
        self._check_existing()
        return load_results(self._database())


class StudyResults:
    """Read access to a study database: counts, rows, dataframe, export, report."""

    def __init__(self, store: ResultStore):
        self.store = store
        self.definition = store.definition()

    @property
    def name(self) -> str:
        return self.definition.get("name", "study")

    @property
    def path(self) -> Path:
        return self.store.path

    def counts(self) -> dict:
        """Cases by status: ``done``, ``failed``, ``pending``, ``total``; and ``done`` split into
        ``converged``, ``budget_stopped`` (the search ran out of its evaluation budget) and
        ``other_done`` (e.g. ``infeasible``)."""
        return self.store.counts()

    def rows(self) -> list[dict]:
        """One dict per case (pending included), in study order; ``theta``/``K`` are lists."""
        return self.store.rows()

    def dataframe(self):
        """The rows as a :class:`pandas.DataFrame` (one row per case, columns of :data:`EXPORT_COLUMNS`)."""
        try:
            import pandas as pd
        except ImportError as exc:
            raise StudyFileError(f"dataframes need pandas ({exc}): pip install 'casadi-codesign[study]'") from None
        return pd.DataFrame(self.rows(), columns=list(EXPORT_COLUMNS))

    def export(self, path: str | Path, format: str | None = None) -> Path:
        """Write one row per case as CSV or Parquet (by ``format`` or the suffix), atomically.

        CSV headers carry their units (:func:`export_header`); Parquet columns keep the
        plain names of :data:`EXPORT_COLUMNS` (their units are :data:`EXPORT_UNITS`).
        """
        from ..files import atomic_write_bytes

        if path is None or not os.fspath(path):
            raise StudyFileError(f"export needs a file name like results.csv, got {path!r}")
        path = Path(path)
        fmt = format or {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}.get(path.suffix.lower())
        if fmt not in ("csv", "parquet"):
            raise StudyFileError(f"cannot tell the export format of {str(path)!r}: use a .csv or .parquet path")
        rows = self.rows()
        flat = [
            {c: (json.dumps(r[c]) if c in _JSON_EXPORT and r[c] is not None else r[c]) for c in EXPORT_COLUMNS}
            for r in rows
        ]
        if fmt == "csv":
            buf = _io.StringIO()
            writer = csv.writer(buf, lineterminator="\n")
            writer.writerow([export_header(c) for c in EXPORT_COLUMNS])
            for r in flat:
                writer.writerow([_csv_value(r[c]) for c in EXPORT_COLUMNS])
            data = buf.getvalue().encode()
        else:
            try:
                import pandas as pd
            except ImportError as exc:
                raise StudyFileError(f"Parquet export needs pandas and pyarrow ({exc})") from None
            frame = pd.DataFrame(flat, columns=list(EXPORT_COLUMNS))
            buf = _io.BytesIO()
            try:
                frame.to_parquet(buf, index=False)
            except ImportError as exc:
                raise StudyFileError(f"Parquet export needs pyarrow ({exc}): pip install pyarrow") from None
            data = buf.getvalue()
        return atomic_write_bytes(path, data)

    def report(self, folder: str | Path) -> dict:
        """Write plots and a markdown summary to ``folder`` (see :mod:`.report`); returns the summary."""
        from .report import write_report

        return write_report(self, Path(folder))

    def close(self) -> None:
        self.store.close()

    def __enter__(self) -> StudyResults:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _csv_value(v):
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else str(v)
    return v


def load_results(path: str | Path) -> StudyResults:
    """Open a study database for reading."""
    return StudyResults(ResultStore.open_existing(path))
