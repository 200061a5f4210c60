"""The generated cost θ → (margin, J*, residuals[, gradient]) in CasADi operations, compiled to C.

:mod:`.symbolic` writes the map with CasADi operations only (doubling Riccati and
Lyapunov solvers; the maths is in its docstring), the problem's numbers an input ``p``
(:mod:`.numbers`: what is shape, what is numbers); :mod:`.build` generates C, compiles
it and caches the library by a hash of the shape alone (:mod:`.c_api`: the C around
the functions, the default numbers among it); :mod:`.runtime` loads and runs it,
checking residuals on every call, and provides the ``"casadi"`` and ``"c"`` backends;
:mod:`.clearance` writes the payload clearance of a layout for the same library;
:mod:`.ctypes_call` calls the compiled functions without CasADi's overhead;
:mod:`.export` puts a build in a folder of the caller's through the cache;
:mod:`.artifacts` hashes and verifies every cached artefact and runs the compiler so
that it never outlives its caller.
"""

from .build import (
    PORTABLE_FLAGS,
    CacheIntegrityError,
    CodegenArtifact,
    cache_root,
    find_compiler,
    generate_library,
    is_portable,
    library_hash,
    load_verified,
)
from .export import export_library, load_exported
from .runtime import DEFAULT_OPTIONS, CompiledCost, CostResult, GeneratedBackend, compiled_cost
from .symbolic import CodegenOptions, CostFunctions, build_cost_functions

__all__ = [
    "DEFAULT_OPTIONS",
    "PORTABLE_FLAGS",
    "CacheIntegrityError",
    "CodegenArtifact",
    "CodegenOptions",
    "CompiledCost",
    "CostFunctions",
    "CostResult",
    "GeneratedBackend",
    "build_cost_functions",
    "cache_root",
    "compiled_cost",
    "export_library",
    "find_compiler",
    "generate_library",
    "is_portable",
    "library_hash",
    "load_exported",
    "load_verified",
]
