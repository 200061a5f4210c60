"""Ctrl-C and SIGTERM: recorded once, never mistaken for a failed evaluation.

CasADi turns an exception raised inside a Python ``Callback`` (a ``KeyboardInterrupt``
too) into a generic ``RuntimeError``, which IPOPT and per-start or per-case error
handling would otherwise treat as a failed evaluation and carry on.  The signal
handler of :func:`signals_stop` therefore records the signal in a flag before it
raises :class:`Interrupted`; every place that catches solver or case errors calls
:func:`check` first, which raises :class:`Interrupted` again while the flag is set,
and the Python callbacks refuse to evaluate once it is set, so IPOPT stops at its next
evaluation.  The command line turns :class:`Interrupted` into exit status
``128 + signal number`` (130 for SIGINT, 143 for SIGTERM) and one line.

This module imports nothing heavy: the command line installs the handlers before it
imports the rest of the package.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator

__all__ = [
    "Interrupted",
    "check",
    "clear",
    "describe",
    "exit_status",
    "quiet_interrupt_warnings",
    "received",
    "signals_stop",
]

#: Signals that stop a run (their default action, or Ctrl-C's, is to end the process).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_received: int | None = None


class Interrupted(KeyboardInterrupt):
    """The run was stopped by a signal (SIGINT: Ctrl-C, or SIGTERM); ``signum`` names it."""

    def __init__(self, signum: int = signal.SIGINT):
        self.signum = int(signum)
        super().__init__(f"interrupted by {signal.Signals(self.signum).name}")


def received() -> int | None:
    """The stop signal received since the handlers were installed (or :func:`clear`), else None."""
    return _received


def check() -> None:
    """Raise :class:`Interrupted` if a stop signal was received (call it before handling an error)."""
    if _received is not None:
        raise Interrupted(_received)


def clear() -> None:
    """Forget a received signal (a new run starts)."""
    global _received
    _received = None


def describe() -> str:
    """``"interrupted (SIGINT)"``: what the command line prints when a stop signal ended it."""
    return f"interrupted ({signal.Signals(_received).name})" if _received is not None else "interrupted"


def exit_status(default: int = signal.SIGINT) -> int:
    """The conventional exit status of the received stop signal: ``128 + signum``."""
    return 128 + int(_received if _received is not None else default)


#: Seconds after which a signal that arrived inside a library callback is delivered again.
REDELIVERY_DELAY = 0.05


def _inside_foreign_callback(frame) -> bool:
    """Whether raising in ``frame`` would be lost or garbled: a destructor, or a callback from compiled code.

    An exception raised in a ``__del__`` (CasADi's objects have one) is printed and
    ignored; raising in Python code that an f2py routine of scipy called back makes
    the routine print its own failure lines ("capi_return is NULL") first; raising
    inside CasADi's SWIG wrappers (``casadi.py``, whose conversions run Python code for
    compiled code) can lose the exception and hand the caller ``None`` for a result
    (seen as an ``AttributeError`` traceback from a cost callback).
    """
    import sys

    if frame is None:
        return False
    if frame.f_code.co_name == "__del__":
        return True
    roots = []
    for name in ("scipy", "casadi"):
        roots += list(getattr(sys.modules.get(name), "__path__", None) or [])
    return bool(roots) and frame.f_code.co_filename.startswith(tuple(roots))


def _deliver_again(signum: int) -> None:
    if signal.getsignal(signum) is _handler:  # not once the run has ended and the handlers are gone
        os.kill(os.getpid(), signum)


def _handler(signum, frame) -> None:
    global _received
    _received = signum
    if _inside_foreign_callback(frame):
        # Deliver the signal again in a moment, when the callback has returned; until
        # then the flag stops every check().
        timer = threading.Timer(REDELIVERY_DELAY, _deliver_again, (signum,))
        timer.daemon = True
        timer.start()
        return
    raise Interrupted(signum)


class _WithoutInterruptWarnings:
    """A text stream that drops CasADi's warnings about an interrupted callback once a stop signal arrived.

    A callback interrupted inside IPOPT makes CasADi print ``WARNING("KeyboardInterruptException")``
    lines (through Python's ``sys.stdout``/``sys.stderr``); the command line says it was
    interrupted in one line of its own instead.
    """

    def __init__(self, stream):
        self._stream = stream
        self._line: str | None = None  # a CasADi message being collected (CasADi writes it in pieces)
        self._at_line_start = True

    def write(self, text: str) -> int:
        if self._line is None and self._at_line_start and text.startswith("CasADi"):
            self._line = ""
        if self._line is None:
            if text:
                self._at_line_start = text.endswith("\n")
            return self._stream.write(text)
        self._line += text
        if "\n" in self._line:
            line, self._line = self._line, None
            self._at_line_start = line.endswith("\n")
            if not (_received is not None and "KeyboardInterruptException" in line):
                self._stream.write(line)
        return len(text)

    def flush(self) -> None:
        if self._line:
            line, self._line = self._line, None
            if not (_received is not None and "KeyboardInterruptException" in line):
                self._stream.write(line)
        self._stream.flush()

    def __getattr__(self, name):
        return getattr(self._stream, name)


@contextlib.contextmanager
def quiet_interrupt_warnings() -> Iterator[None]:
    """Within the block, ``sys.stdout`` and ``sys.stderr`` drop CasADi's interrupted-callback warnings."""
    import sys

    with contextlib.redirect_stdout(_WithoutInterruptWarnings(sys.stdout)):
        with contextlib.redirect_stderr(_WithoutInterruptWarnings(sys.stderr)):
            yield


@contextlib.contextmanager
def signals_stop() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM set the flag and raise :class:`Interrupted`.

    A signal the process was started with ignored (``nohup``, a background job) stays
    ignored; handlers are installed in the main thread only and restored afterwards,
    when the flag is cleared too (read :func:`exit_status` inside the block).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    for sig in STOP_SIGNALS:
        current = signal.getsignal(sig)
        if current is signal.SIG_IGN or current is _handler:
            continue
        previous[sig] = current
        signal.signal(sig, _handler)
    clear()
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if previous:
            clear()  # the next run in this process (the Python API, a test) starts afresh
