"""Many layouts at once: :meth:`.Problem.cost_batch`.

On the ``"c"`` backend the layouts go through the library's batch entry point
(``<name>_batch``, :class:`.codegen.ctypes_call.BatchFunction`): a C loop over layouts,
run on chunks of the batch by ``threads`` Python threads at once (ctypes releases the
GIL; each thread takes the next chunk when it is done, so a core that is busy with other
work takes fewer).  It is the same compiled function as a single call, with the problem's numbers ``p``
(:mod:`.codegen.numbers`) passed once for the batch, so the values are the same to the
bit and one library serves every problem of a shape.  On ``"casadi"`` the cost function is evaluated by
``casadi.Function.map`` (``"thread"`` parallelization with ``threads > 1``), in chunks of
:data:`CHUNK` layouts with the mapped functions kept between calls.  On both, each
layout's residuals are checked as in :class:`.codegen.CompiledCost` (vectorised) and a
layout that fails them is re-evaluated on the scipy path.  Other backends loop over
:meth:`.Problem.cost`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from ..angles import RADIAN_LIMIT, check_radians
from ..errors import CodesignError, ParameterError
from .layout_batch import check_layouts

__all__ = ["BatchResult", "cost_batch"]

#: Statuses of one layout in a :class:`BatchResult`.
STATUSES = ("ok", "fallback", "error")


@dataclass
class BatchResult:
    """Costs of many layouts (SI; margins in standard deviations).

    Attributes
    ----------
    margins, h2_costs : numpy.ndarray, shape (M,)
        Closed-form margin and J* per layout (NaN where ``statuses`` is ``"error"``).
    statuses : list of str
        ``"ok"`` (generated code converged, or the backend's own value), ``"fallback"``
        (the generated code's residuals failed; value from the scipy path) or
        ``"error: <message>"`` (no value: the layout cannot hover or is uncontrollable).
    backend : str
    threads : int
    seconds : float
        Wall time of the whole batch.
    buildable : numpy.ndarray of bool, shape (M,)
        Payload clearance and spacing both hold (:meth:`.Problem.buildable`, vectorised:
        :func:`.layout_batch.check_layouts`).  A margin is computed for every layout that
        can hover, buildable or not.
    payload_clearance, spacing_clearance : numpy.ndarray, shape (M,)
        Metres; negative where violated (:class:`.layout_batch.LayoutBatchChecks`).
    """

    margins: np.ndarray
    h2_costs: np.ndarray
    statuses: list
    backend: str
    threads: int
    seconds: float
    buildable: np.ndarray | None = None
    payload_clearance: np.ndarray | None = None
    spacing_clearance: np.ndarray | None = None

    def to_dict(self) -> dict:
        return {
            "margins": self.margins.tolist(),
            "h2_costs": self.h2_costs.tolist(),
            "statuses": self.statuses,
            "backend": self.backend,
            "threads": self.threads,
            "seconds": self.seconds,
            "buildable": None if self.buildable is None else self.buildable.tolist(),
            "payload_clearance": None if self.payload_clearance is None else self.payload_clearance.tolist(),
            "spacing_clearance": None if self.spacing_clearance is None else self.spacing_clearance.tolist(),
        }


def _layouts(problem, thetas, wrap: bool) -> np.ndarray:
    """``thetas`` as a finite (M, N) float array of radians, or :class:`ParameterError`."""
    th = np.asarray(thetas, dtype=float)
    if th.ndim == 1:
        th = th[None, :]
    if th.ndim != 2 or th.shape[1] != problem.n_modules or not np.all(np.isfinite(th)):
        raise ParameterError(
            f"thetas must be finite, shape (M, {problem.n_modules}) in radians; got shape {np.shape(thetas)}"
        )
    if not wrap and th.size and np.abs(th).max() > RADIAN_LIMIT:
        check_radians(th, "thetas", hint="convert degrees with numpy.radians, or pass wrap=True")
    return th


#: Most layouts per call of the mapped function (``"casadi"``): long batches run in chunks
#: of this size, so the mapped functions (one per chunk size and thread count, built once
#: and kept) and their work memory stay small.  Also the largest chunk a thread of the
#: ``"c"`` batch takes at a time (it takes about 1/16 of its share, at most this).
CHUNK = 256

_MAPS: dict = {}


def _mapped(fn: ca.Function, k: int, threads: int) -> ca.Function:
    """``fn.map(k)`` (``"thread"`` parallelization with ``threads`` > 1), built once per function, k and threads."""
    key = (id(fn), k, threads)
    hit = _MAPS.get(key)
    if hit is None or hit[0] is not fn:
        if len(_MAPS) > 64:
            _MAPS.clear()
        hit = _MAPS[key] = (fn, fn.map(k, "thread", threads) if threads > 1 else fn.map(k))
    return hit[1]


def cost_batch(
    problem, thetas: ArrayLike, backend: str = "c", threads: int | None = None, *, wrap: bool = False
) -> BatchResult:
    """Margins, J*, statuses and buildability of many layouts (see the module docstring).

    Parameters
    ----------
    thetas : array_like, shape (M, N)
        One layout (radians) per row.
    backend : str
        A cost backend (:data:`.backends.COST_BACKENDS`).
    threads : int, optional
        Threads evaluating the generated cost (default 1): the batch entry point of the
        C library on ``"c"``, CasADi's thread map on ``"casadi"``; ignored by the other
        backends.  Two threads need a second free core to gain anything.
    wrap : bool
        Accept angles beyond one turn on purpose; by default any ``|θ| > 2π`` is refused
        as degrees given as radians (:meth:`.Problem.check_theta`).
    """
    from .backends import COST_BACKENDS

    if backend not in COST_BACKENDS:
        raise ParameterError(f"unknown cost backend {backend!r}; valid backends: {sorted(COST_BACKENDS)}")
    th = _layouts(problem, thetas, wrap)
    threads = 1 if threads is None else threads
    if isinstance(threads, (bool, np.bool_)) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise ParameterError(f"threads must be a positive integer, got {threads!r}")
    threads = int(threads)
    m = th.shape[0]
    margins, h2 = np.full(m, np.nan), np.full(m, np.nan)
    statuses = ["ok"] * m
    t0 = time.perf_counter()

    def scipy_value(i, fallback):
        try:
            margins[i], h2[i] = problem.cost(th[i], "python", wrap=True)
            statuses[i] = "fallback" if fallback else "ok"
        except CodesignError as exc:
            statuses[i] = f"error: {exc}"

    if backend == "c" and m > 0:
        from .codegen import compiled_cost

        cc = compiled_cost(problem, "c")
        out, _ = cc.batch(th, threads=threads, chunk=CHUNK)  # error rows are NaN: fall back
        margin, cost, care, lyap, stab, hover = out.T
    elif backend == "casadi" and m > 0:
        from .codegen import compiled_cost

        cc = compiled_cost(problem, "casadi")
        fn, p = cc.cost_function.function, cc.cost_function.parameter  # the function of (θ, p) and p
        vals = np.empty((6, m))
        for lo in range(0, m, CHUNK):
            k = min(CHUNK, m - lo)
            out = _mapped(fn, k, threads)(th[lo : lo + k].T, p)  # p is the same for every layout
            for r, v in enumerate(out[:6]):
                vals[r, lo : lo + k] = np.asarray(v.full() if hasattr(v, "full") else v, dtype=float).reshape(-1)
        margin, cost, care, lyap, stab, hover = vals
    if backend in ("c", "casadi") and m > 0:
        ok = cc.converged(care, lyap, stab, hover)  # the same checks as a single call
        margins[ok], h2[ok] = margin[ok], cost[ok]
        for i in np.flatnonzero(~ok):
            scipy_value(i, fallback=True)
    else:
        for i in range(m):
            try:
                margins[i], h2[i] = problem.cost(th[i], backend, wrap=True)
            except CodesignError as exc:
                statuses[i] = f"error: {exc}"
    checks = check_layouts(problem, th)
    return BatchResult(
        margins,
        h2,
        statuses,
        backend,
        threads,
        time.perf_counter() - t0,
        checks.buildable,
        checks.payload_clearance,
        checks.spacing_clearance,
    )
