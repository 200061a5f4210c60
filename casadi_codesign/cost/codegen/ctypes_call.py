"""Call a CasADi-generated C function through ctypes with preallocated buffers.

``casadi.external`` converts every argument to a ``DM`` and back, which costs tens of
microseconds per call; for a cost evaluated hundreds of thousands of times the
generated function is called here directly (the CasADi C API: ``<name>_work``,
``<name>_sparsity_in/out``, ``<name>_checkout``, ``<name>(arg, res, iw, w, mem)``).

The cost takes the problem's numbers ``p`` as its second input (:mod:`.numbers`): a
caller holds them with :meth:`GeneratedFunction.bind` and passes θ alone.  Many layouts
go through ``<name>_batch`` (:func:`batch_source`, compiled into the same library): a C
loop over layouts with one ``p``, called by :class:`BatchFunction` on chunks of the
batch from several Python threads at once.  ctypes releases the GIL during the call,
each thread has its own work vectors and checked-out memory, and threads take the
next chunk when they finish one, so a core that is busy with other work takes fewer.
"""

from __future__ import annotations

import ctypes
import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ...errors import BackendError

__all__ = ["BatchFunction", "GeneratedFunction", "batch_source"]

_c_int = ctypes.c_longlong  # casadi_int is long long in generated code
_c_double_p = ctypes.POINTER(ctypes.c_double)


class GeneratedFunction:
    """A generated function ``name`` of shared library ``lib`` with dense inputs and outputs.

    Calling it with numpy arrays returns a list of 1-D float arrays (column-major
    nonzeros, i.e. the flattened dense outputs for the vectors and scalars used here):
    its own buffers, overwritten by the next call.  Inputs held by :meth:`bind` (the
    numbers ``p`` of one problem) are not passed again: a call gives the leading ones.
    """

    def __init__(self, lib: ctypes.CDLL, name: str):
        self.name = name
        self._lib = lib
        self._needed = None  # leading inputs a call must give (None: all of them)
        try:
            fn = getattr(lib, name)
            work = getattr(lib, f"{name}_work")
            n_in = getattr(lib, f"{name}_n_in")
            n_out = getattr(lib, f"{name}_n_out")
            sp_in = getattr(lib, f"{name}_sparsity_in")
            sp_out = getattr(lib, f"{name}_sparsity_out")
            checkout = getattr(lib, f"{name}_checkout")
        except AttributeError as exc:
            raise BackendError(f"generated library has no function {name!r} ({exc})") from exc
        n_in.restype = n_out.restype = _c_int
        sp_in.restype = sp_out.restype = ctypes.POINTER(_c_int)
        sp_in.argtypes = sp_out.argtypes = [_c_int]
        sz = [_c_int() for _ in range(4)]
        work.argtypes = [ctypes.POINTER(_c_int)] * 4
        if work(*[ctypes.byref(s) for s in sz]) != 0:
            raise BackendError(f"{name}_work failed")
        sz_arg, sz_res, sz_iw, sz_w = (int(s.value) for s in sz)
        self.n_in, self.n_out = int(n_in()), int(n_out())
        self.nnz_in = [self._dense_nnz(sp_in(i), "input", i) for i in range(self.n_in)]
        self.nnz_out = [self._dense_nnz(sp_out(i), "output", i) for i in range(self.n_out)]
        self._in = [np.zeros(k) for k in self.nnz_in]
        self._out = [np.zeros(k) for k in self.nnz_out]
        self._arg = (_c_double_p * max(sz_arg, 1))()
        self._res = (_c_double_p * max(sz_res, 1))()
        for i, buf in enumerate(self._in):
            self._arg[i] = buf.ctypes.data_as(_c_double_p)
        for i, buf in enumerate(self._out):
            self._res[i] = buf.ctypes.data_as(_c_double_p)
        self._iw = (_c_int * max(sz_iw, 1))()
        self._w = (ctypes.c_double * max(sz_w, 1))()
        checkout.restype = ctypes.c_int
        self._mem = int(checkout())
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        self._fn = fn
        self._ptrs = (
            ctypes.cast(self._arg, ctypes.c_void_p),
            ctypes.cast(self._res, ctypes.c_void_p),
            ctypes.cast(self._iw, ctypes.c_void_p),
            ctypes.cast(self._w, ctypes.c_void_p),
        )

    def _dense_nnz(self, sp, kind: str, i: int) -> int:
        nrow, ncol = int(sp[0]), int(sp[1])
        if sp[2] == 1:  # dense shorthand in the CasADi C API
            return nrow * ncol
        nnz = int(sp[2 + ncol])
        if nnz != nrow * ncol:
            raise BackendError(f"{self.name} {kind} {i} is sparse ({nnz} of {nrow}x{ncol}); only dense supported")
        return nnz

    def bind(self, index: int, value) -> GeneratedFunction:
        """A copy of this function (same library, buffers of its own) with input ``index`` held at ``value``.

        Only a trailing input may be held (input 1, the numbers ``p``, of the cost): calls of
        the copy give the inputs before it.  The copy keeps this one's ``batch`` and
        ``payload_clearance`` attributes.
        """
        if not 0 < index == self.n_in - 1:
            raise BackendError(f"{self.name}: only its last input ({self.n_in - 1}) can be held, not input {index}")
        x = np.asarray(value, dtype=float).ravel(order="F")
        if x.size != self.nnz_in[index]:
            raise BackendError(
                f"{self.name} input {index} takes {self.nnz_in[index]} numbers, got {x.size}: pass "
                "casadi_codesign.cost.codegen.numbers.number_vector(problem, shift)"
            )
        copy = self.copy()
        copy._in[index][:] = x
        copy._needed = index
        return copy

    def copy(self) -> GeneratedFunction:
        """This function with buffers of its own (same library; ``batch`` and ``payload_clearance`` kept)."""
        copy = GeneratedFunction(self._lib, self.name)
        for attr in ("batch", "payload_clearance"):
            if hasattr(self, attr):
                setattr(copy, attr, getattr(self, attr))
        return copy

    def __call__(self, *inputs) -> list[np.ndarray]:
        if len(inputs) < (self.n_in if self._needed is None else self._needed):
            raise BackendError(
                f"{self.name} takes {self.n_in} inputs, got {len(inputs)}: pass the problem's numbers p too "
                "(numbers.number_vector), hold them with bind(1, p), or call it through CompiledCost"
            )
        for buf, x in zip(self._in, inputs):
            buf[:] = np.ravel(x, order="F")
        if self._fn(*self._ptrs, self._mem) != 0:
            raise BackendError(f"generated function {self.name} returned an error")
        return self._out


#: Scalar outputs written by ``<name>_batch`` per layout (the first outputs of the cost:
#: margin, J*, CARE, Lyapunov, stability and hover residuals).
BATCH_OUTPUTS = 6


def batch_source(name: str, n_modules: int, sz_arg: int, sz_res: int, n_out: int) -> str:
    """C code of ``<name>_batch``, appended to the generated source of ``<name>``.

    ``casadi_int <name>_batch(const casadi_real *theta, casadi_int n, const casadi_real *p,
    casadi_real *out, casadi_int *iw, casadi_real *w, int mem)`` evaluates ``<name>`` at the
    ``n`` layouts ``theta`` (row-major ``n × n_modules``) with the numbers ``p`` (one problem's,
    :mod:`.numbers`) and writes the first :data:`BATCH_OUTPUTS` outputs of each to ``out``
    (row-major ``n × 6``); the other outputs are not stored.  ``iw``, ``w`` and ``mem`` are
    one caller's work vectors (``<name>_work``) and memory (``<name>_checkout``), so calls
    with distinct ones may run concurrently.  A layout whose evaluation reports an error gets
    NaN in its row; the return value counts them.  ``sz_arg``/``sz_res`` are the function's
    pointer-array sizes (``Function.sz_arg()``, at least 2: θ and ``p``).
    """
    if not name.isidentifier() or min(n_modules, sz_arg - 1, sz_res, n_out - BATCH_OUTPUTS + 1) < 1:
        raise ValueError(f"bad batch entry point for {name!r} ({n_modules}, {sz_arg}, {sz_res}, {n_out})")
    return f"""
/* {name}_batch: {name} at n layouts (theta: n x {n_modules}, row-major) with the numbers p
   ({name}_N_NUMBERS reals, see {name}.h); the first {BATCH_OUTPUTS} outputs of each layout to out
   (n x {BATCH_OUTPUTS}, row-major), NaN where an evaluation reports an error; returns how many did.
   iw, w, mem: this caller's own. */
CASADI_SYMBOL_EXPORT casadi_int {name}_batch(const casadi_real* theta, casadi_int n, const casadi_real* p,
                                         casadi_real* out, casadi_int* iw, casadi_real* w, int mem) {{
  const casadi_real* arg[{sz_arg}];
  casadi_real* res[{sz_res}];
  casadi_int i, k, failed = 0;
  for (k = 0; k < {sz_arg}; ++k) arg[k] = 0;
  for (k = 0; k < {sz_res}; ++k) res[k] = 0;
  arg[1] = p;
  for (i = 0; i < n; ++i) {{
    arg[0] = theta + i * {n_modules};
    for (k = 0; k < {BATCH_OUTPUTS}; ++k) res[k] = out + i * {BATCH_OUTPUTS} + k;
    for (k = {BATCH_OUTPUTS}; k < {n_out}; ++k) res[k] = 0;
    if ({name}(arg, res, iw, w, mem)) {{
      for (k = 0; k < {BATCH_OUTPUTS}; ++k) out[i * {BATCH_OUTPUTS} + k] = NAN;
      ++failed;
    }}
  }}
  return failed;
}}
"""


def batch_header(name: str) -> str:
    """The declaration of ``<name>_batch`` for the generated header."""
    args = (
        "const casadi_real* theta, casadi_int n, const casadi_real* p, casadi_real* out, casadi_int* iw, "
        "casadi_real* w, int mem"
    )
    return f"\ncasadi_int {name}_batch({args});\n"


class _Workspace:
    """One thread's work vectors and checked-out memory of a generated function."""

    def __init__(self, sz_iw: int, sz_w: int, mem: int):
        self.iw = np.zeros(max(sz_iw, 1), dtype=np.int64)
        self.w = np.zeros(max(sz_w, 1))
        self.mem = mem
        self.iw_ptr = self.iw.ctypes.data
        self.w_ptr = self.w.ctypes.data


_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0
_POOL_LOCK = threading.Lock()


def _pool(workers: int) -> ThreadPoolExecutor:
    """A process-wide pool of at least ``workers`` threads (kept between batches)."""
    global _POOL, _POOL_SIZE
    with _POOL_LOCK:
        if _POOL is None or _POOL_SIZE < workers:
            old = _POOL
            _POOL, _POOL_SIZE = ThreadPoolExecutor(workers, thread_name_prefix="codesign-batch"), workers
            if old is not None:
                old.shutdown(wait=False)
        return _POOL


def _forget_pool() -> None:
    """In a forked child (a study's worker process): the parent's pool threads do not exist there."""
    global _POOL, _POOL_SIZE, _POOL_LOCK
    _POOL, _POOL_SIZE, _POOL_LOCK = None, 0, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


class BatchFunction:
    """``<name>_batch`` of shared library ``lib``: the scalar outputs of many layouts (see :func:`batch_source`).

    Parameters
    ----------
    lib : ctypes.CDLL
    name : str
        The generated function (``<name>``, ``<name>_batch``, ``<name>_work``, ...).
    n_modules : int
        Layout length N.
    n_numbers : int
        Length of the numbers ``p`` (:data:`.numbers.N_NUMBERS`).

    Each thread that runs a chunk uses a workspace (work vectors and a memory index from
    ``<name>_checkout``) of its own, kept for the life of this object and reused, as
    :class:`GeneratedFunction` keeps its one.
    """

    def __init__(self, lib: ctypes.CDLL, name: str, n_modules: int, n_numbers: int):
        self.name = name
        self.n_modules = n_modules
        self.n_numbers = n_numbers
        try:
            fn = getattr(lib, f"{name}_batch")
            work = getattr(lib, f"{name}_work")
            self._checkout = getattr(lib, f"{name}_checkout")
        except AttributeError as exc:
            raise BackendError(f"generated library has no batch function {name}_batch ({exc})") from exc
        self._lib = lib  # keeps the library loaded while the function pointers are in use
        sz = [_c_int() for _ in range(4)]
        work.argtypes = [ctypes.POINTER(_c_int)] * 4
        if work(*[ctypes.byref(s) for s in sz]) != 0:
            raise BackendError(f"{name}_work failed")
        self._sz_iw, self._sz_w = int(sz[2].value), int(sz[3].value)
        self._checkout.restype = ctypes.c_int
        fn.restype = _c_int
        fn.argtypes = [ctypes.c_void_p, _c_int, ctypes.c_void_p] + [ctypes.c_void_p] * 3 + [ctypes.c_int]
        self._fn = fn
        self._free: list[_Workspace] = []
        self._lock = threading.Lock()

    def _acquire(self) -> _Workspace:
        with self._lock:
            if self._free:
                return self._free.pop()
            return _Workspace(self._sz_iw, self._sz_w, int(self._checkout()))

    def _give_back(self, ws: _Workspace) -> None:
        with self._lock:
            self._free.append(ws)

    def __call__(
        self, thetas: np.ndarray, numbers: np.ndarray, threads: int = 1, chunk: int = 256
    ) -> tuple[np.ndarray, int]:
        """``(outputs, errors)``: the ``(M, 6)`` scalar outputs of the layouts ``thetas`` (M × N, rad).

        ``numbers`` is the ``p`` of the problem (:func:`.numbers.number_vector`), the same
        for every layout.

        With ``threads > 1`` the batch is cut into chunks of at most ``chunk`` layouts
        (about 16 per thread, so that the threads finish together even when one core
        is shared) which ``threads`` threads (this one and pool threads) take in turn.
        ``errors`` counts the layouts whose evaluation reported an error (NaN rows).
        """
        th = np.ascontiguousarray(thetas, dtype=float)
        if th.ndim != 2 or th.shape[1] != self.n_modules:
            raise BackendError(f"{self.name}_batch takes layouts of shape (M, {self.n_modules}), got {th.shape}")
        p = np.ascontiguousarray(numbers, dtype=float).ravel()
        if p.size != self.n_numbers:
            raise BackendError(
                f"{self.name}_batch takes {self.n_numbers} numbers p, got {p.size}: pass "
                "casadi_codesign.cost.codegen.numbers.number_vector(problem, shift) (CompiledCost.batch does)"
            )
        m = th.shape[0]
        out = np.empty((m, BATCH_OUTPUTS))
        if m == 0:
            return out, 0
        threads = max(1, min(int(threads), m))
        size = m if threads == 1 else max(1, min(int(chunk), math.ceil(m / (16 * threads))))
        th_ptr, out_ptr, p_ptr = th.ctypes.data, out.ctypes.data, p.ctypes.data
        row_in, row_out = 8 * self.n_modules, 8 * BATCH_OUTPUTS
        starts = iter(range(0, m, size))  # next() on a range iterator is atomic under the GIL
        fn = self._fn

        def work() -> int:
            ws = self._acquire()
            errors = 0
            try:
                for lo in starts:
                    k = min(size, m - lo)
                    errors += fn(th_ptr + lo * row_in, k, p_ptr, out_ptr + lo * row_out, ws.iw_ptr, ws.w_ptr, ws.mem)
            finally:
                self._give_back(ws)
            return errors

        if threads == 1:
            return out, work()
        futures = [_pool(threads - 1).submit(work) for _ in range(threads - 1)]
        errors = work()
        errors += sum(f.result() for f in futures)
        return out, errors
