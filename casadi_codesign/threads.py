"""Thread limits for the small dense linear algebra of the pipeline.

Every matrix of the pipeline is at most 144 × 144 (the Kronecker Lyapunov operator)
and most are 12 × 12.  Multi-threaded OpenBLAS gains nothing at that size and, on a
loaded machine, its spinning worker threads make each call 5–60 times slower
(measured: 6 ms vs 38 ms per closed-form cost evaluation on a 2-core machine under
load).  Searches therefore run with BLAS limited to one thread.
"""

from __future__ import annotations

import contextlib

__all__ = ["single_threaded_blas"]


@contextlib.contextmanager
def single_threaded_blas():
    """Limit BLAS/OpenMP pools to one thread inside the block (no-op without threadpoolctl)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        yield
        return
    with threadpool_limits(limits=1):
        yield
