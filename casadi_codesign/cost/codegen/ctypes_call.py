"""Call a CasADi-generated C function through ctypes with preallocated buffers.

``casadi.external`` converts every argument to a ``DM`` and back, which costs tens of
microseconds per call; for a cost evaluated hundreds of thousands of times the
generated function is called here directly (the CasADi C API: ``<name>_work``,
``<name>_sparsity_in/out``, ``<name>_checkout``, ``<name>(arg, res, iw, w, mem)``).
"""

from __future__ import annotations

import ctypes

import numpy as np

from ...errors import BackendError

__all__ = ["GeneratedFunction"]

_c_int = ctypes.c_longlong  # casadi_int is long long in generated code
_c_double_p = ctypes.POINTER(ctypes.c_double)


class GeneratedFunction:
    """A generated function ``name`` of shared library ``lib`` with dense inputs and outputs.

    Calling it with numpy arrays returns a list of 1-D float arrays (column-major
    nonzeros, i.e. the flattened dense outputs for the vectors and scalars used here).
    """

    def __init__(self, lib: ctypes.CDLL, name: str):
        self.name = name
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
        self._ptrs = (ctypes.cast(self._arg, ctypes.c_void_p), ctypes.cast(self._res, ctypes.c_void_p),
                      ctypes.cast(self._iw, ctypes.c_void_p), ctypes.cast(self._w, ctypes.c_void_p))

    def _dense_nnz(self, sp, kind: str, i: int) -> int:
        nrow, ncol = int(sp[0]), int(sp[1])
        if sp[2] == 1:  # dense shorthand in the CasADi C API
            return nrow * ncol
        nnz = int(sp[2 + ncol])
        if nnz != nrow * ncol:
            raise BackendError(f"{self.name} {kind} {i} is sparse ({nnz} of {nrow}x{ncol}); only dense supported")
        return nnz

    def __call__(self, *inputs) -> list[np.ndarray]:
        for buf, x in zip(self._in, inputs):
            buf[:] = np.ravel(x, order="F")
        if self._fn(*self._ptrs, self._mem) != 0:
            raise BackendError(f"generated function {self.name} returned an error")
        return self._out
