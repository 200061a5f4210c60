"""Thread limits for the small dense linear algebra of the pipeline.

Every matrix of the pipeline is at most 144 × 144 (the Kronecker Lyapunov operator)
and most are 12 × 12.  Multi-threaded OpenBLAS gains nothing at that size and, on a
loaded machine, its spinning worker threads make each call 5–60 times slower
(measured: 6 ms vs 38 ms per closed-form cost evaluation on a 2-core machine under
load).  Searches therefore run with BLAS limited to one thread.

CasADi's wheels bundle their own OpenBLAS (``libcasadi-tp-openblas``, used by IPOPT's MUMPS
for the factorizations of every IPOPT iteration), which ``threadpoolctl`` does not recognise
by name: it is limited directly.  Measured on ``ipopt-kkt`` (panel-a, 16 starts, a loaded
2-core machine): its two spinning threads cost 1.6 s of system time per run and up to twice
the wall time; with one thread, 0.1 s.
"""

from __future__ import annotations

import contextlib
import ctypes
from pathlib import Path

__all__ = ["single_threaded_blas"]


#: CasADi's bundled OpenBLAS (ctypes handle) once looked up; False when absent.
_CASADI_OPENBLAS = None


def _casadi_openblas():
    """CasADi's bundled OpenBLAS, or None (not shipped, or without the thread-count functions)."""
    global _CASADI_OPENBLAS
    if _CASADI_OPENBLAS is None:
        _CASADI_OPENBLAS = False
        try:
            import casadi

            path = Path(casadi.__file__).parent / "libcasadi-tp-openblas.so.0"
            if path.exists():
                lib = ctypes.CDLL(str(path))  # the copy IPOPT's MUMPS uses (same soname)
                if hasattr(lib, "openblas_set_num_threads") and hasattr(lib, "openblas_get_num_threads"):
                    lib.openblas_get_num_threads.restype = ctypes.c_int
                    _CASADI_OPENBLAS = lib
        except (ImportError, OSError):  # pragma: no cover - casadi is a dependency; a wheel without it
            pass
    return _CASADI_OPENBLAS or None


@contextlib.contextmanager
def _casadi_blas_limited():
    lib = _casadi_openblas()
    if lib is None:
        yield
        return
    before = int(lib.openblas_get_num_threads())
    lib.openblas_set_num_threads(1)
    try:
        yield
    finally:
        lib.openblas_set_num_threads(before)


@contextlib.contextmanager
def single_threaded_blas():
    """Limit BLAS/OpenMP pools (and CasADi's bundled OpenBLAS) to one thread inside the block."""
    with _casadi_blas_limited():
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:  # pragma: no cover - threadpoolctl is a dependency
            yield
            return
        with threadpool_limits(limits=1):
            yield
