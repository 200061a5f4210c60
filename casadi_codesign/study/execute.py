"""Running the cases of a study: the case function and the serial, process and Dask executors.

Workers only compute: :func:`run_case` takes a picklable task (key, definition and the
payload object) and returns a plain record; the coordinating process writes every
record to the database.  A case that raises is returned as ``status="failed"`` with
its message, so the study goes on.  The function is the same on every executor and
the seed is part of the definition, so results do not depend on the executor.
"""

from __future__ import annotations

import datetime as _dt
import os
import signal
import socket
import time
import traceback
from collections.abc import Iterable, Iterator

from threadpoolctl import threadpool_limits

from ..errors import CodesignError, ExecutorError

__all__ = ["EXECUTORS", "build_case_problem", "make_executor", "run_case"]


def build_case_problem(definition: dict, payload):
    """The :class:`~casadi_codesign.cost.Problem` of a case (``payload`` before its mass is applied)."""
    from ..cost.problem import Problem, Weights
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
        with threadpool_limits(limits=1):
            design = formulations.solve(
                problem, definition["formulation"], starts=definition["starts"], seed=definition["seed"],
                backend=definition["backend"], progress=False, **definition["options"],
            )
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
            solver_status=str(design.status),
        )
    except Exception as exc:  # a failing case is recorded with its message; the study goes on
        record.update(status="failed", error=_error_text(exc))
    record["wall_time"] = time.perf_counter() - t0
    record["finished_at"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")
    return record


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


class ProcessExecutor:
    """Local worker processes (``spawn``: a fresh interpreter each, safe with CasADi and threads)."""

    name = "processes"

    def __init__(self, workers: int | None = None, scheduler: str | None = None, connect_timeout: float = 5.0):
        if scheduler:
            raise ExecutorError("--scheduler is only used by the dask executor; add --executor dask")
        self.workers = _check_workers(workers)
        self.pool = None

    def start(self) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.pool = ProcessPoolExecutor(
            max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_init, initargs=(os.getpid(),),
        )

    def map_unordered(self, tasks: Iterable[dict]) -> Iterator[dict]:
        from concurrent.futures import as_completed
        from concurrent.futures.process import BrokenProcessPool

        futures = [self.pool.submit(run_case, t) for t in tasks]
        try:
            for fut in as_completed(futures):
                yield fut.result()
        except BrokenProcessPool as exc:
            raise ExecutorError(
                f"a worker process died ({exc}); the cases saved so far are kept: run the same command to resume"
            ) from None

    def close(self, cancel: bool = False) -> None:
        if self.pool is None:
            return
        if cancel:
            kill = getattr(self.pool, "kill_workers", None)  # Python >= 3.14
            if kill is not None:
                kill()
            else:
                for p in list(getattr(self.pool, "_processes", {}).values()):
                    p.kill()
        self.pool.shutdown(wait=True, cancel_futures=True)
        self.pool = None

    def describe(self) -> str:
        return f"{self.workers} local processes"


class DaskExecutor:
    """``dask.distributed``: a ``LocalCluster`` of ``workers`` processes, or the scheduler at ``scheduler``."""

    name = "dask"

    def __init__(self, workers: int | None = None, scheduler: str | None = None, connect_timeout: float = 5.0):
        self.workers = _check_workers(workers)
        self.scheduler = scheduler
        self.connect_timeout = float(connect_timeout)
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
        else:
            self.cluster = LocalCluster(
                n_workers=self.workers, threads_per_worker=1, processes=True, dashboard_address=None
            )
            self.client = Client(self.cluster)

    def map_unordered(self, tasks: Iterable[dict]) -> Iterator[dict]:
        from dask.distributed import as_completed

        tasks = list(tasks)
        if not tasks:
            return
        futures = self.client.map(run_case, tasks, pure=False)
        try:
            for fut in as_completed(futures):
                yield fut.result()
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
