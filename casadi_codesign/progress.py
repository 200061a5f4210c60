"""Progress output: a bar on a terminal, one line per stage in logs.

On a terminal the package draws tqdm bars.  Written to a file or a pipe, a bar would be
carriage-return frames in the log, so instead :func:`progress` prints one line when a
stage starts (``nelder-mead: 8 starts``) and one when it finishes (``nelder-mead: 8/8
starts in 1.2 s, 6.7 start/s``), on standard error.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator

__all__ = ["on_terminal", "progress", "stage_line"]


def on_terminal(stream=None) -> bool:
    """Whether ``stream`` (default standard error) is a terminal."""
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def stage_line(desc: str, done: int, total: int | None, unit: str, seconds: float, extra: str = "") -> str:
    """``"nelder-mead: 8/8 starts in 1.2 s, 6.7 start/s"`` (the line a finished stage writes to a log)."""
    units = unit if done == 1 and total in (None, 1) else f"{unit}s"
    count = f"{done}/{total}" if total is not None else str(done)
    rate = f", {done / seconds:.3g} {unit}/s" if seconds > 0 and done else ""
    return f"{desc}: {count} {units} in {seconds:.3g} s{rate}" + (f", {extra}" if extra else "")


def progress(iterable: Iterable, desc: str, unit: str, total: int | None = None) -> Iterator:
    """``iterable`` with a tqdm bar on a terminal, else with a start line and a finished-stage line."""
    if total is None:
        try:
            total = len(iterable)  # type: ignore[arg-type]
        except TypeError:
            total = None
    if on_terminal():
        from tqdm import tqdm

        yield from tqdm(iterable, desc=desc, unit=unit, total=total, leave=False)
        return
    what = f"{total} {unit}{'' if total == 1 else 's'}" if total is not None else unit + "s"
    print(f"{desc}: {what}", file=sys.stderr, flush=True)
    t0, done = time.perf_counter(), 0
    for item in iterable:
        yield item
        done += 1
    # only a stage that ran to its end writes this line (a stopped one says why elsewhere)
    print(stage_line(desc, done, total, unit, time.perf_counter() - t0), file=sys.stderr, flush=True)
