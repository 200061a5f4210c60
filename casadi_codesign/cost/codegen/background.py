r"""Compiling a generated NLP in the background: a first command that never waits for a compiler.

When the cache holds no library for a problem's shape, a command in ``background`` mode
(:func:`compile_mode`; ``casadi-codesign optimize`` uses it) runs the same NLP on CasADi's
interpreted functions and starts :func:`start_build`: a detached process
(``python -m casadi_codesign.formulations.nlp_library REQUEST LOCK_FD``, its own session, so
the command may exit first) that builds the library into the cache through the usual pipeline
(:func:`formulations.nlp_library.nlp_library`: staging folder with its ``owner.lock``,
the compiler under the watchdog, atomic install), for the next command to load.

One build per shape
    The request's lock file (``<cache>/background/<hash>.lock``) is locked (``flock``) by
    the command that starts the build and handed to the build process, which holds it
    until it exits: a concurrent command that finds it locked starts nothing and says a
    build is under way.  Once the build is installed, commands load it like any cached
    library.

Watchdog
    The build process stops itself after :data:`TIMEOUT` seconds
    (``$CASADI_CODESIGN_BACKGROUND_TIMEOUT``); like Ctrl-C or SIGTERM, that removes its
    staging folder and kills the compiler's process group (the exit handlers of
    :mod:`.artifacts`, run by the signal handler before it exits); ``kill -9`` leaves a staging
    folder whose lock nobody holds, which the next build removes.  Its output goes to
    ``<cache>/background/<hash>.log``.  It runs at a lower priority (:data:`NICE`), so the
    interpreted run of the command that started it is not slowed by the compiler.

Waiting instead of compiling twice
    A command in ``wait`` mode that needs a library whose background build is under way
    (started by an earlier command, or ahead of time by ``size`` for its later module counts)
    waits for that build (:func:`wait_for`) and loads its result.

``$CASADI_CODESIGN_COMPILE`` (``wait`` or ``background``) overrides the mode of every command.
"""

from __future__ import annotations

import fcntl
import json
import os
import signal
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

from ...errors import ParameterError

__all__ = [
    "MODES",
    "TIMEOUT",
    "build_running",
    "compile_mode",
    "prefer",
    "preferred",
    "run_build",
    "start_build",
    "wait_for",
]

#: Compile modes: wait for the compiler, or run interpreted and compile in the background.
MODES = ("wait", "background")
#: Seconds after which a background build stops itself (``$CASADI_CODESIGN_BACKGROUND_TIMEOUT``).
TIMEOUT = 1800.0
#: Niceness added to the build process and its compiler: the interpreted run goes first.
NICE = 10
#: Number of background builds started by this process (tests check the lock with it).
STARTED = 0

_preferred = "wait"
#: True in a build process (:func:`run_build`): it holds its own library's lock, so it never waits for it.
_in_build = False


def prefer(mode: str) -> None:
    """Set this process's compile mode (a command's default; ``$CASADI_CODESIGN_COMPILE`` still wins)."""
    global _preferred
    if mode not in MODES:
        raise ParameterError(f"compile mode must be one of {MODES}, got {mode!r}")
    _preferred = mode


@contextmanager
def preferred(mode: str):
    """:func:`prefer` ``mode`` within the block (a command's run), the previous preference restored after."""
    before = _preferred
    prefer(mode)
    try:
        yield
    finally:
        prefer(before)


def compile_mode() -> str:
    """``"wait"`` or ``"background"``: ``$CASADI_CODESIGN_COMPILE``, else :func:`prefer`'s (default ``"wait"``)."""
    env = os.environ.get("CASADI_CODESIGN_COMPILE")
    if env is None or env == "":
        return _preferred
    if env not in MODES:
        raise ParameterError(f"$CASADI_CODESIGN_COMPILE must be one of {', '.join(MODES)}, got {env!r}")
    return env


def _timeout() -> float:
    raw = os.environ.get("CASADI_CODESIGN_BACKGROUND_TIMEOUT")
    if raw is None or raw == "":
        return TIMEOUT
    try:
        value = float(raw)
    except ValueError:
        value = -1.0
    if not value > 0:
        raise ParameterError(f"$CASADI_CODESIGN_BACKGROUND_TIMEOUT must be a positive number of seconds, got {raw!r}")
    return value


def _paths(digest: str) -> tuple[Path, Path, Path]:
    from .toolchain import cache_root

    folder = cache_root() / "background"
    stem = digest[:16]
    return folder / f"{stem}.lock", folder / f"{stem}.json", folder / f"{stem}.log"


def build_running(digest: str) -> bool:
    """Whether a background build of the library with hash ``digest`` holds its lock now."""
    lock, _, _ = _paths(digest)
    try:
        fd = os.open(lock, os.O_RDWR)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


def wait_for(digest: str) -> bool:
    """Block until no background build of ``digest`` holds its lock; whether one did (and was waited for).

    A command that needs the library now (``wait`` mode) waits for the build under way instead of
    compiling the same code a second time; the build's own watchdog (:data:`TIMEOUT`) bounds the
    wait, and Ctrl-C interrupts it as any other wait.
    """
    if _in_build or not build_running(digest):
        return False
    lock, _, log = _paths(digest)
    print(
        f"casadi-codesign: waiting for the build of this generated NLP already under way (log: {log})",
        file=sys.stderr,
        flush=True,
    )
    fd = os.open(lock, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # granted once the build process exits
    finally:
        os.close(fd)  # closing releases the lock taken here
    return True


def start_build(digest: str, request: dict, module: str) -> dict:
    """Start the detached build of ``request`` (module docstring) unless one holds the lock of ``digest``.

    ``module`` is run as the build process (``python -m module REQUEST LOCK_FD``); its
    ``__main__`` calls :func:`run_build` with the function that builds a request.

    Returns ``{"started": bool, "pid", "log", "reason"}``; never raises for an unwritable
    cache (the build is then not started, and ``reason`` says why).
    """
    global STARTED
    lock, req_path, log = _paths(digest)
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        return {"started": False, "pid": None, "log": None, "reason": f"cannot write to the cache ({exc})"}
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return {"started": False, "pid": None, "log": str(log), "reason": "already being built by another process"}
    try:
        req_path.write_text(json.dumps(request, default=str))
        with open(log, "w") as out:
            proc = subprocess.Popen(
                [sys.executable, "-m", module, str(req_path), str(fd)],
                pass_fds=(fd,),
                start_new_session=True,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
    except OSError as exc:
        return {"started": False, "pid": None, "log": str(log), "reason": f"cannot start the build ({exc})"}
    finally:
        os.close(fd)  # the build process holds the lock from here on
    STARTED += 1
    return {"started": True, "pid": proc.pid, "log": str(log), "reason": ""}


def _stop(signum, frame):
    """Stop the build now: its staging folder and compiler go (the exit handlers of :mod:`.artifacts`), then exit.

    Not an exception: one raised inside a CasADi call can be turned into a warning there and lost.
    """
    import atexit

    why = "its watchdog" if signum == signal.SIGALRM else signal.Signals(signum).name
    print(f"casadi-codesign background build stopped by {why}; nothing was installed", flush=True)
    atexit._run_exitfuncs()
    os._exit(124 if signum == signal.SIGALRM else 128 + signum)


def run_build(argv: list[str], build) -> int:
    """The build process: ``REQUEST.json LOCK_FD``, ``build(request)`` under the watchdog; holds the lock until it exits."""
    global _in_build
    _in_build = True
    request = json.loads(Path(argv[0]).read_text())
    # Stop signals stop the build whatever its starter ignored or blocked (both survive exec).
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM):
        signal.signal(sig, _stop)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM, signal.SIGALRM})
    try:
        os.nice(NICE)  # the command that started it (interpreted, meanwhile) keeps the processors first
    except OSError:
        pass
    signal.setitimer(signal.ITIMER_REAL, _timeout())
    try:
        meta = build(request)
    except Exception as exc:  # logged for the user; staging and the compiler are cleaned up on the way out
        print(f"casadi-codesign background build failed: {type(exc).__name__}: {exc}", flush=True)
        return 1
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    print(f"casadi-codesign background build done: {meta['library']}", flush=True)
    return 0
