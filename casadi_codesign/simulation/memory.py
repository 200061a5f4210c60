"""Memory a simulation needs against what the machine has: refuse runs that will not fit.

A run's time series are preallocated; a duration or rate off by orders of magnitude
would otherwise try to allocate terabytes and die with a ``MemoryError``.
"""

from __future__ import annotations

import os

from ..errors import ParameterError

__all__ = ["MEMORY_FRACTION", "available_memory", "check_memory"]


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (``MemAvailable``; else free pages), or None."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


#: Share of the available memory one simulation may use.
MEMORY_FRACTION = 0.5


def check_memory(needed: int, what: str, fix: str) -> None:
    """Refuse a run whose arrays would take more than :data:`MEMORY_FRACTION` of the available memory.

    Raises
    ------
    ParameterError
        Naming the estimate, the limit and ``fix``.
    """
    avail = available_memory()
    if avail is None:
        return
    limit = MEMORY_FRACTION * avail
    if needed > limit:
        raise ParameterError(
            f"{what} need about {needed / 2**30:.3g} GiB of memory, more than the limit of "
            f"{limit / 2**30:.3g} GiB ({MEMORY_FRACTION:.0%} of the {avail / 2**30:.3g} GiB available); {fix}"
        )
