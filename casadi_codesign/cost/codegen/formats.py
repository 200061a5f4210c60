"""The format numbers of the generated code, part of every cache key (:func:`.numbers.shape_hash`).

Kept apart so that the keys can be computed without importing the code that uses them.
"""

from __future__ import annotations

__all__ = ["CODEGEN_FORMAT", "LIBRARY_FORMAT"]

#: Bump when the generated function changes meaning (part of the cache key; 6: the problem's
#: numbers are the input ``p``, :mod:`.numbers`).
CODEGEN_FORMAT = 6

#: Bump when the C written around the generated functions changes (part of the cache
#: key, like :data:`CODEGEN_FORMAT` for the functions themselves).  1: ``<name>_problem_hash``
#: and ``<name>_batch`` (:func:`.ctypes_call.batch_source`); 2: ``<name>_payload_clearance``
#: (:mod:`.clearance`); 3: the header declares those two inside ``extern "C"`` for C++; 4: the
#: numbers ``p`` are an input of the cost (and of ``<name>_batch``), ``<name>_default_numbers``
#: (:mod:`.c_api`).
LIBRARY_FORMAT = 4
