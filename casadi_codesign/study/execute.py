"""Running the cases of a study: the case function and the serial, process and Dask executors.

Workers only compute: :func:`run_case` takes a picklable task (key, definition and the
payload object) and returns a plain record; the coordinating process writes every
record to the database.  A case that raises is returned as ``status="failed"`` with
its message, so the study goes on.  The function is the same on every executor and
the seed is part of the definition, so results do not depend on the executor.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import math
import os
import signal
import socket
import sys
import time
import traceback
import types
from collections.abc import Iterable, Iterator

from threadpoolctl import threadpool_limits

from .. import interrupts
from ..errors import CodesignError, ExecutorError
from ..search_status import status_line
from .robust_cases import baseline_columns, robust_optimum, worst_case_columns

__all__ = [
    "EXECUTORS",
    "build_case_problem",
    "make_executor",
    "refuse_start_while_importing_main",
    "run_case",
    "workers_without_main",
]


def build_case_problem(definition: dict, payload):
    """The :class:`~casadi_codesign.cost.Problem` of a case (``payload`` before its mass is applied)."""
    from ..cost.problem import Problem, Weights
    from ..vehicle.actuation import DEFAULT_ACTUATION
    from ..vehicle.thrust_module import ThrustModule

    module = ThrustModule(**{k: tuple(v) if isinstance(v, list) else v for k, v in definition["module"].items()})
    weights = dict(definition["weights"])
    if weights.get("state_output") is not None:
        weights["state_output"] = tuple(map(tuple, weights["state_output"]))
    return Problem(
        payload.with_mass(definition["mass"]),
        definition["modules"],
        module=module,
        weights=Weights(**weights),
        disturbance=definition["disturbance"],
        clearance=definition["clearance"],
        actuation=definition.get("actuation", DEFAULT_ACTUATION),
    )


def _error_text(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}"
    if not isinstance(exc, CodesignError):
        tb = traceback.extract_tb(exc.__traceback__)
        if tb:
            text += f" (at {os.path.basename(tb[-1].filename)}:{tb[-1].lineno})"
    return text


def run_case(task: dict) -> dict:
    """Solve one case; never raises for a failing case (returns ``status="failed"`` and the message).

    Parameters
    ----------
    task : dict
        ``key``, ``definition`` (see :mod:`.spec`) and ``payload`` (a
        :class:`~casadi_codesign.payload.Payload`).

    Returns
    -------
    dict
        The columns of the ``results`` table (see :mod:`.store`).
    """
    from .. import __version__, formulations

    definition = task["definition"]
    record = {"key": task["key"], "worker": f"{socket.gethostname()}:{os.getpid()}", "package_version": __version__}
    t0 = time.perf_counter()
    try:
        problem = build_case_problem(definition, task["payload"])
        # One BLAS thread per case on every executor: the same floating-point reductions
        # everywhere (identical results), and no oversubscription when workers share cores.
        robust = definition.get("robust")
        with threadpool_limits(limits=1):
            if robust is not None and robust["mode"] == "optimize":
                design, robust_record = robust_optimum(problem, definition)
            else:
                design = formulations.solve(
                    problem,
                    definition["formulation"],
                    starts=definition["starts"],
                    seed=definition["seed"],
                    backend=definition["backend"],
                    progress=False,
                    **definition["options"],
                )
                robust_record = None if robust is None else worst_case_columns(problem, design, definition)
            baseline = None if "baseline" not in definition else baseline_columns(problem, definition)
        ev = design.evaluation
        record.update(
            status="done",
            theta=[float(t) for t in design.theta],
            margin=float(design.margin),
            margin_qp=None if ev.margin_qp is None else float(ev.margin_qp),
            h2_cost=float(ev.h2_cost),
            K=ev.K.tolist(),
            feasible=bool(ev.feasible),
            spacing_violation=float(problem.spacing_violation(design.theta)),
            total_mass=float(ev.mass),
            evaluations=int(design.evaluations),
            payload_clearance=float(ev.payload_clearance),
            buildable=bool(ev.buildable),
            # Two internal margin paths that disagree are said so in the record.
            # The status and its message in one text (search_status.parse_status reads it back).
            solver_status=status_line(design.status, design.message)
            + ("" if ev.consistent else "; WARNING: " + " ".join(ev.disagreements())),
        )
        if robust_record is not None:
            record.update(robust_record)
        if baseline is not None:
            record["baseline"] = baseline
            record["baseline_margin"] = baseline["best_margin"]
            best = baseline["best_margin"]
            if best is not None and float(design.margin) < best - 1e-6 * max(1.0, abs(best)):
                record["solver_status"] += (
                    f"; WARNING: margin {float(design.margin):.6g} is below the random-search baseline {best:.6g} "
                    f"(best of {baseline['layouts']} random buildable layouts): the search missed a better layout"
                )
    except Exception as exc:  # a failing case is recorded with its message; the study goes on
        interrupts.check()  # an interrupted case is not a failed one: it is not recorded at all
        record.update(status="failed", error=_error_text(exc))
    record["wall_time"] = time.perf_counter() - t0
    record["finished_at"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")
    return record


# ---------------------------------------------------------------------- worker start-up
@contextlib.contextmanager
def workers_without_main() -> Iterator[None]:
    """Start worker processes that do not import the calling script.

    ``spawn`` workers are fresh interpreters, and by default :mod:`multiprocessing`
    (and Dask's nannies, which use it) re-run the main script in each of them so that
    objects defined there can be unpickled.  A script that starts a study at its top
    level, without ``if __name__ == "__main__":``, would then start the study again in
    every worker.  Workers here only need the package (:func:`run_case` and plain
    data), so while they start, ``sys.modules["__main__"]`` is a stand-in without
    ``__file__`` or ``__spec__``, which :mod:`multiprocessing` does not re-import: a
    study runs the same with or without the guard.
    """
    main = sys.modules.get("__main__")
    if main is None or (getattr(main, "__file__", None) is None and getattr(main, "__spec__", None) is None):
        yield
        return
    stand_in = types.ModuleType("__main__")
    stand_in.__spec__ = None
    sys.modules["__main__"] = stand_in
    try:
        yield
    finally:
        sys.modules["__main__"] = main


def refuse_start_while_importing_main(what: str = "Study.run") -> None:
    """Raise :class:`ExecutorError` when called while a spawned worker imports the main script.

    That happens when a script that starts worker processes itself (or through a
    library) runs a study at its top level: every worker re-runs the script and would
    start the study again (and then fail on the runner lock of the first).
    """
    # A "<module>" frame of "__mp_main__" exists only while multiprocessing's spawn
    # start-up re-runs the main script in a new process (before its parent is even known).
    frame = sys._getframe(1)
    while frame is not None:
        if frame.f_code.co_name == "<module>" and frame.f_globals.get("__name__") == "__mp_main__":
            script = frame.f_globals.get("__file__", "your script")
            raise ExecutorError(
                f"{what} was called while a worker process was importing {script} (line {frame.f_lineno}): "
                "worker processes are fresh interpreters that import the main script, so the study would start "
                'again in each of them. Put the code that runs the study under `if __name__ == "__main__":`'
            )
        frame = frame.f_back


# ---------------------------------------------------------------------- executors
class SerialExecutor:
    """Every case in the calling process, in study order."""

    name = "serial"

    def __init__(self, workers: int | None = None, scheduler: str | None = None, connect_timeout: float = 5.0):
        if scheduler:
            raise ExecutorError("--scheduler is only used by the dask executor; add --executor dask")
        self.workers = 1

    def start(self) -> None:
        pass

    def map_unordered(self, tasks: Iterable[dict]) -> Iterator[dict]:
        for task in tasks:
            yield run_case(task)

    def close(self, cancel: bool = False) -> None:
        pass

    def describe(self) -> str:
        return "serial (this process)"


def _worker_init(parent_pid: int) -> None:
    """Set up a worker process: ignore Ctrl-C, and exit when the coordinator is gone.

    Ctrl-C reaches the whole process group; the coordinator decides and stops the
    workers.  If the coordinator is killed (``kill -9``), nothing tells idle workers,
    which would wait for work forever: a daemon thread notices the lost parent and exits.
    """
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="casadi-codesign-parent-watch", daemon=True).start()


def _worker_main(conn, parent_pid: int) -> None:
    """Loop of a worker process: receive a task, run it, send the record; ``None`` ends it."""
    _worker_init(parent_pid)
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        conn.send(run_case(task))


def died_message(exitcode: int | None) -> str:
    """What happened to a worker process, from its exit code (a negative code is a signal)."""
    if exitcode is not None and exitcode < 0:
        try:
            sig = signal.Signals(-exitcode)
            name, text = sig.name, signal.strsignal(sig) or ""
        except ValueError:
            name, text = f"signal {-exitcode}", ""
        return f"the worker process died from signal {name}" + (f" ({text.lower()})" if text else "")
    return f"the worker process exited unexpectedly with status {exitcode}"


def failed_record(task: dict, error: str, worker: str = "") -> dict:
    """A ``status="failed"`` record for a case whose worker never returned one."""
    from .. import __version__

    return {
        "key": task["key"],
        "worker": worker,
        "package_version": __version__,
        "status": "failed",
        "error": error,
        "wall_time": 0.0,
        "finished_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds"),
    }


class ProcessExecutor:
    """Local worker processes (``spawn``: a fresh interpreter each, safe with CasADi and threads).

    Each worker runs one case at a time, so when a worker dies (a signal from crashed
    native code, the out-of-memory killer, ``kill -9``), the case it was running is
    known: it is recorded as failed with the signal named, a fresh worker replaces the
    dead one, and the study goes on.
    """

    name = "processes"

    def __init__(self, workers: int | None = None, scheduler: str | None = None, connect_timeout: float = 5.0):
        if scheduler:
            raise ExecutorError("--scheduler is only used by the dask executor; add --executor dask")
        self.workers = _check_workers(workers)
        self._ctx = None
        self._live: list[dict] = []

    def start(self) -> None:
        import multiprocessing

        self._ctx = multiprocessing.get_context("spawn")

    def _spawn(self) -> dict:
        parent_conn, child_conn = self._ctx.Pipe()
        proc = self._ctx.Process(
            target=_worker_main, args=(child_conn, os.getpid()), daemon=True, name="casadi-codesign-study-worker"
        )
        with workers_without_main():  # the worker needs the package only, never the calling script
            proc.start()
        child_conn.close()
        w = {"proc": proc, "conn": parent_conn, "task": None}
        self._live.append(w)
        return w

    def _retire(self, w: dict) -> None:
        w["conn"].close()
        w["proc"].join(timeout=5)
        self._live.remove(w)

    def map_unordered(self, tasks: Iterable[dict]) -> Iterator[dict]:
        from collections import deque
        from multiprocessing.connection import wait

        pending = deque(tasks)
        idle = [self._spawn() for _ in range(min(self.workers, len(pending)))]
        busy: list[dict] = []
        while pending or busy:
            while idle and pending:
                w = idle.pop()
                w["task"] = pending.popleft()
                try:
                    w["conn"].send(w["task"])
                except (BrokenPipeError, OSError):
                    pass  # the worker is already dead: its sentinel reports it below
                busy.append(w)
            ready = set(wait([w["conn"] for w in busy] + [w["proc"].sentinel for w in busy]))
            for w in list(busy):
                record, lost = None, False
                if w["conn"] in ready:
                    try:
                        record = w["conn"].recv()
                    except (EOFError, OSError):
                        lost = True
                if record is not None:
                    w["task"] = None
                    busy.remove(w)
                    idle.append(w)
                    yield record
                elif lost or w["proc"].sentinel in ready or not w["proc"].is_alive():
                    w["proc"].join(timeout=5)
                    task, worker = w["task"], f"{socket.gethostname()}:{w['proc'].pid}"
                    busy.remove(w)
                    self._retire(w)
                    if pending:
                        idle.append(self._spawn())
                    yield failed_record(
                        task,
                        f"{died_message(w['proc'].exitcode)} while running this case; "
                        "the study went on without it (rerun with --retry-failed)",
                        worker,
                    )
        for w in idle:
            try:
                w["conn"].send(None)
            except (BrokenPipeError, OSError):
                pass

    def close(self, cancel: bool = False) -> None:
        for w in list(self._live):
            if cancel:
                w["proc"].kill()
            else:
                try:
                    w["conn"].send(None)
                except (BrokenPipeError, OSError):
                    w["proc"].kill()
        for w in list(self._live):
            w["proc"].join(timeout=10)
            if w["proc"].is_alive():
                w["proc"].kill()
                w["proc"].join()
            self._retire(w)

    def describe(self) -> str:
        return f"{self.workers} local processes"


class DaskExecutor:
    """``dask.distributed``: a ``LocalCluster`` of ``workers`` processes, or the scheduler at ``scheduler``."""

    name = "dask"

    def __init__(self, workers: int | None = None, scheduler: str | None = None, connect_timeout: float = 5.0):
        self.workers = _check_workers(workers)
        self.scheduler = scheduler
        try:
            self.connect_timeout = float(connect_timeout)
        except (TypeError, ValueError):
            self.connect_timeout = math.nan
        if not (math.isfinite(self.connect_timeout) and self.connect_timeout > 0):
            raise ExecutorError(f"--connect-timeout must be a positive number of seconds, got {connect_timeout!r}")
        self.client = None
        self.cluster = None

    def start(self) -> None:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError as exc:
            raise ExecutorError(
                f"the dask executor needs dask.distributed ({exc}): pip install 'casadi-codesign[study]'"
            ) from None
        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout=f"{self.connect_timeout}s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise ExecutorError(
                    f"cannot reach the Dask scheduler at {self.scheduler!r} within {self.connect_timeout:g} s "
                    f"({type(exc).__name__}: {exc}); check the address (tcp://HOST:PORT) and that "
                    "`dask scheduler` is running there. Nothing was written"
                ) from None
            try:
                # A scheduler without workers would accept the cases and never run them.
                self.client.wait_for_workers(1, timeout=self.connect_timeout)
            except (OSError, TimeoutError) as exc:
                self.close()
                raise ExecutorError(
                    f"the Dask scheduler at {self.scheduler!r} has no workers after {self.connect_timeout:g} s "
                    f"({type(exc).__name__}); start some (`dask worker {self.scheduler}`) or raise "
                    "--connect-timeout. Nothing was written"
                ) from None
        else:
            with workers_without_main():
                self.cluster = LocalCluster(
                    n_workers=self.workers, threads_per_worker=1, processes=True, dashboard_address=None
                )
            self.client = Client(self.cluster)

    def map_unordered(self, tasks: Iterable[dict]) -> Iterator[dict]:
        from dask.distributed import as_completed

        tasks = list(tasks)
        if not tasks:
            return
        from dask.distributed import KilledWorker

        futures = self.client.map(run_case, tasks, pure=False)
        by_key = {f.key: t for f, t in zip(futures, tasks)}
        try:
            for fut in as_completed(futures):
                try:
                    yield fut.result()
                except KilledWorker as exc:
                    # The case took its workers down (a signal in native code, out of memory):
                    # it fails alone and the study goes on.
                    yield failed_record(
                        by_key[fut.key],
                        f"the Dask workers running this case died ({exc}); "
                        "the study went on without it (rerun with --retry-failed)",
                    )
        except CodesignError:
            raise
        except Exception as exc:  # KilledWorker, lost connection, ...
            raise ExecutorError(
                f"the Dask cluster failed ({type(exc).__name__}: {exc}); the cases saved so far are kept: "
                "run the same command to resume"
            ) from None
        finally:
            self.client.cancel(futures)

    def close(self, cancel: bool = False) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None

    def describe(self) -> str:
        return f"dask scheduler {self.scheduler}" if self.scheduler else f"dask LocalCluster of {self.workers} workers"


def _check_workers(workers: int | None) -> int:
    if workers is None:
        return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ExecutorError(f"--workers must be a positive integer, got {workers!r}")
    return workers


#: Executors by name.
EXECUTORS = {"serial": SerialExecutor, "processes": ProcessExecutor, "dask": DaskExecutor}


def make_executor(name: str, workers: int | None = None, scheduler: str | None = None, connect_timeout: float = 5.0):
    """An executor by name (see :data:`EXECUTORS`); not started yet."""
    try:
        cls = EXECUTORS[name]
    except KeyError:
        raise ExecutorError(f"unknown executor {name!r}; valid executors: {', '.join(EXECUTORS)}") from None
    return cls(workers=workers, scheduler=scheduler, connect_timeout=connect_timeout)
