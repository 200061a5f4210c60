"""Content-hashed build artefacts in a cache folder, and compiler processes that die with their parent.

A cache folder holds the files of one build and a ``metadata.json`` that records, for
every artefact, its SHA-256 and size (:func:`record_artifacts`).  Before a file of the
folder is used, and above all before a shared library is loaded (``dlopen`` runs
code), every recorded artefact is hashed again (:func:`verify_artifacts`); any
mismatch (truncated, zeroed, replaced, missing) is a reason to rebuild, never to load.
A compiled library also carries the hash it was generated for (its problem's shape,
:func:`embedded_hash_source`), checked after loading (:func:`read_embedded_hash`), so
a library of another problem under this key is caught even with matching metadata.
Any new kind of artefact is covered by recording it.

Builds happen in a private staging folder inside the cache folder
(:func:`make_stage`), so concurrent builds never see each other's half-written files,
and results are moved in with ``os.replace``.  The compiler runs under a small
watchdog process in its own process group (:func:`run_compiler`): when the calling
process dies, even by ``kill -9``, the watchdog kills the whole compiler group
(driver, ``cc1``, ``as``, ``ld``) and removes the staging folder; the compiler's
temporary files are kept in the staging folder (``TMPDIR``).  Each staging folder
holds a lock file that its builder keeps locked (``fcntl.flock``) while it builds; the
next build removes only staging folders whose lock nobody holds
(:func:`remove_stale_stages`), a test that holds across PID namespaces, containers and,
on file systems that support locks, hosts sharing the cache.  A full disk is reported
as such, naming the folder (:func:`disk_full_error`).
"""

from __future__ import annotations

import atexit
import ctypes
import errno
import fcntl
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "sha256_file",
    "record_artifacts",
    "read_metadata",
    "verify_artifacts",
    "embedded_hash_source",
    "read_embedded_hash",
    "make_stage",
    "copy_build",
    "remove_stage",
    "remove_stale_stages",
    "disk_full_error",
    "run_compiler",
    "CompilerRun",
]

_STAGE_PREFIX = ".stage-"


def sha256_file(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def record_artifacts(meta: dict, directory: str | Path, names) -> dict:
    """Record SHA-256 and size of ``directory/<name>`` for each name in ``meta["artifacts"]``.

    Existing records of other names are kept, so several build steps (a cost library,
    an NLP library, ...) can add their files to one ``metadata.json``.
    """
    directory = Path(directory)
    arts = dict(meta.get("artifacts") or {})
    for name in names:
        p = directory / name
        arts[name] = {"sha256": sha256_file(p), "bytes": p.stat().st_size}
    meta["artifacts"] = arts
    return meta


def read_metadata(path: str | Path) -> tuple[dict | None, str]:
    """``(metadata, "")`` or ``(None, why it cannot be used)`` for a ``metadata.json``."""
    path = Path(path)
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        return None, "no metadata.json"
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        return None, f"metadata.json is unreadable ({type(exc).__name__})"
    if not isinstance(meta, dict):
        return None, "metadata.json is not a JSON object"
    return meta, ""


def verify_artifacts(directory: str | Path, meta: dict | None, expected_hash: str, required=()) -> str:
    """Why the build in ``directory`` cannot be used, or ``""`` when every artefact checks out.

    Checks that the metadata belongs to ``expected_hash`` and is complete, that every
    name in ``required`` is recorded, and that every recorded artefact exists with the
    recorded size and SHA-256.
    """
    if meta is None:
        return "no usable metadata"
    if meta.get("hash") != expected_hash:
        return f"metadata.json belongs to another problem (hash {str(meta.get('hash'))[:16]}…)"
    if not meta.get("compiled"):
        return "the build was not completed"
    arts = meta.get("artifacts")
    if not isinstance(arts, dict) or not arts:
        return "metadata.json records no artefact hashes"
    for name in required:
        if name not in arts:
            return f"{name} is not recorded in metadata.json"
    directory = Path(directory)
    for name, rec in arts.items():
        p = directory / str(name)
        if os.sep in str(name) or (os.altsep and os.altsep in str(name)) or str(name).startswith("."):
            return f"metadata.json records an artefact outside the folder ({name!r})"
        try:
            size = p.stat().st_size
        except FileNotFoundError:
            return f"{name} is missing"
        except OSError as exc:
            return f"{name} cannot be read ({exc.strerror})"
        if not isinstance(rec, dict) or size != rec.get("bytes"):
            return (
                f"{name} has {size} bytes, metadata.json records {rec.get('bytes') if isinstance(rec, dict) else '?'}"
            )
        try:
            digest = sha256_file(p)
        except OSError as exc:
            return f"{name} cannot be read ({exc.strerror})"
        if digest != rec.get("sha256"):
            return f"{name} does not match its recorded SHA-256 (changed or corrupted)"
    return ""


def embedded_hash_source(function: str, digest: str) -> str:
    """C code of ``const char *<function>(void)`` returning ``digest`` (appended to generated sources)."""
    if not function.isidentifier() or not all(c in "0123456789abcdef" for c in digest):
        raise ValueError(f"bad embedded-hash function {function!r} or digest {digest!r}")
    return (
        "\n/* The hash (cache key) this library was generated for, checked after loading. */\n"
        f'const char *{function}(void) {{ return "{digest}"; }}\n'
    )


def read_embedded_hash(lib: ctypes.CDLL, function: str) -> str | None:
    """The hash returned by ``<function>()`` of a loaded library, or None if it has no such function."""
    try:
        fn = getattr(lib, function)
    except AttributeError:
        return None
    fn.restype = ctypes.c_char_p
    fn.argtypes = []
    value = fn()
    return None if value is None else value.decode("ascii", "replace")


# ---------------------------------------------------------------------- staging
#: Name of the lock file inside a staging folder, locked by its builder while it builds.
STAGE_LOCK = "owner.lock"
#: A staging folder without a lock file (its builder is between creating the folder and
#: the lock, or an older version made it) is left alone for this long, s.
UNLOCKED_STAGE_GRACE = 600.0

_STAGE_LOCKS: dict[str, int] = {}
_STAGE_LOCKS_LOCK = threading.Lock()


def make_stage(directory: Path) -> Path:
    """A new private staging folder ``directory/.stage-<pid>-XXXX``, locked by this process.

    Remove it with :func:`remove_stage` (which also releases the lock); if this process
    dies, the lock is released by the system and the next build removes the folder.
    """
    directory.mkdir(parents=True, exist_ok=True)
    remove_stale_stages(directory)
    stage = Path(tempfile.mkdtemp(prefix=f"{_STAGE_PREFIX}{os.getpid()}-", dir=directory))
    try:
        fd = os.open(stage / STAGE_LOCK, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        finally:
            with _STAGE_LOCKS_LOCK:
                _STAGE_LOCKS[str(stage)] = fd
    except BaseException:  # an error or a stop signal: no half-made stage is left behind
        remove_stage(stage)
        raise
    return stage


def _remove_own_stages() -> None:
    """At exit: remove the staging folders this process still holds (a stop signal between two statements)."""
    with _STAGE_LOCKS_LOCK:
        stages = list(_STAGE_LOCKS)
    for stage in stages:
        remove_stage(Path(stage))


atexit.register(_remove_own_stages)


def remove_stage(stage: Path) -> None:
    """Remove a staging folder made by :func:`make_stage` and release its lock."""
    shutil.rmtree(stage, ignore_errors=True)
    with _STAGE_LOCKS_LOCK:
        fd = _STAGE_LOCKS.pop(str(stage), None)
    if fd is not None:
        os.close(fd)


def _stage_is_live(stage: Path) -> bool:
    """Whether a builder still holds the lock of ``stage`` (or may be about to take it)."""
    try:
        fd = os.open(stage / STAGE_LOCK, os.O_RDWR | os.O_CLOEXEC)
    except FileNotFoundError:
        import time

        try:
            age = time.time() - stage.stat().st_mtime
        except OSError:
            return False
        return age < UNLOCKED_STAGE_GRACE
    except OSError:
        return True  # cannot tell: never remove another builder's folder
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def copy_build(source: str | Path, target: str | Path) -> None:
    """Copy the build in ``source`` (its ``metadata.json`` and every artefact it records) to ``target``.

    The files are copied into a staging folder of ``target`` and moved in with
    ``os.replace``, ``metadata.json`` last, so a reader of ``target`` sees the old build,
    the new one, or a mismatch it rebuilds from; never a half-copied file.  The caller
    verifies ``target`` afterwards (:func:`verify_artifacts`).

    Raises
    ------
    OSError
        A file cannot be read or written.
    ValueError
        ``source`` has no usable metadata (the reason is the message).
    """
    source, target = Path(source), Path(target)
    meta, why = read_metadata(source / "metadata.json")
    if meta is None or not isinstance(meta.get("artifacts"), dict):
        raise ValueError(why or "metadata.json records no artefacts")
    names = [str(n) for n in meta["artifacts"]]
    if any(os.sep in n or n.startswith(".") or n == "metadata.json" for n in names):
        raise ValueError(f"metadata.json records an artefact outside the folder ({names!r})")
    stage = make_stage(target)
    try:
        for name in [*names, "metadata.json"]:
            shutil.copy2(source / name, stage / name)
        for name in [*names, "metadata.json"]:
            os.replace(stage / name, target / name)
    finally:
        remove_stage(stage)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_stages(directory: Path) -> list[Path]:
    """Remove staging folders nobody builds in any more (and old temporary files).

    A staging folder is stale when no process holds its lock file
    (:data:`STAGE_LOCK`); process ids are not used for them, since a live builder in
    another PID namespace or on another host may carry any id.  Private load links
    (``.load-<pid>-...``) and half-written libraries of older versions, which no other
    namespace can still be using for long, are judged by their process id.
    """
    removed = []
    try:
        entries = list(directory.iterdir())
    except OSError:
        return removed
    for p in entries:
        name = p.name
        if name.startswith(_STAGE_PREFIX):
            if not p.is_dir() or _stage_is_live(p):
                continue
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
            continue
        if name.startswith(".load-"):
            pid_text = name.split("-", 2)[1]
        elif name.startswith(".lib") and name.endswith(".tmp"):
            # Libraries half-written by older versions: ".lib<name>.<pid>.tmp".
            pid_text = name.rsplit(".", 2)[-2]
        elif name.startswith(".gen-"):
            pid_text = "0"  # staging folders of older versions (no owner recorded)
        else:
            continue  # e.g. an atomic write of another process in progress: never touched
        if not pid_text.isdigit() or (pid_text != "0" and _pid_alive(int(pid_text))):
            continue
        try:
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
        except OSError:
            continue  # a read-only cache: nothing to clean
        removed.append(p)
    return removed


#: Below this many free bytes a failed build is reported as a full disk.
LOW_DISK_BYTES = 1 << 20
_DISK_FULL_ERRNOS = (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC))


def disk_full_error(directory: Path, exc: BaseException | None = None, compiler_output: str = ""):
    """A one-line :class:`~casadi_codesign.errors.BackendError` when ``directory``'s disk is full, else None.

    Full means: ``exc`` is an out-of-space ``OSError``, the compiler said so, or fewer
    than :data:`LOW_DISK_BYTES` are free there (a truncated generated source then makes
    the compiler report syntax errors instead).
    """
    from ...errors import BackendError

    full = isinstance(exc, OSError) and exc.errno in _DISK_FULL_ERRNOS
    full = full or "No space left on device" in compiler_output or "Disk quota exceeded" in compiler_output
    if not full:
        try:
            full = shutil.disk_usage(directory).free < LOW_DISK_BYTES
        except OSError:
            full = False
    if not full:
        return None
    return BackendError(
        f"the disk of the generated-code folder {str(directory)!r} is full (no space left on device): "
        "free some space there, or set CASADI_CODESIGN_CACHE (or codegen --out) to a folder on another disk"
    )


# ---------------------------------------------------------------------- compiler
_WATCHDOG = r"""
import os, shutil, signal, subprocess, sys, time
parent, stage, cmd = int(sys.argv[1]), sys.argv[2], sys.argv[3:]
proc = subprocess.Popen(cmd, start_new_session=True)
def kill_group():
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except OSError:
        pass
def stop():
    kill_group()
    proc.wait()
    shutil.rmtree(stage, ignore_errors=True)
    os._exit(125)
# The handlers only take note: stop() waits for the compiler, and a wait inside a handler that
# interrupted proc.wait(timeout) would block on the wait lock that call holds.
requested = []
signal.signal(signal.SIGTERM, lambda *_: requested.append(1))
signal.signal(signal.SIGHUP, lambda *_: requested.append(1))
try:
    import ctypes
    ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG (Linux)
except Exception:
    pass
while True:
    if requested or os.getppid() != parent:
        stop()
    try:
        rc = proc.wait(timeout=0.05)
        break
    except subprocess.TimeoutExpired:
        pass
kill_group()
sys.exit(rc)
"""

_RUNNING: set = set()
_RUNNING_LOCK = threading.Lock()


def _kill_running() -> None:
    with _RUNNING_LOCK:
        procs = list(_RUNNING)
    for p in procs:
        try:
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            pass


atexit.register(_kill_running)


@dataclass
class CompilerRun:
    """Outcome of :func:`run_compiler`."""

    returncode: int
    stdout: str
    stderr: str


def run_compiler(cmd: list[str], stage: Path, env: dict | None = None) -> CompilerRun:
    """Run ``cmd`` (a compiler command) so that it never outlives this process.

    The command runs in its own process group under a watchdog; temporary files go
    to ``stage`` (``TMPDIR``).  If this process dies, the watchdog kills the group and
    removes ``stage``; if this process is interrupted (an exception, Ctrl-C, normal
    exit), the group is killed before the exception propagates.
    """
    env = dict(os.environ if env is None else env)
    env["TMPDIR"] = env["TMP"] = env["TEMP"] = str(stage)
    proc = subprocess.Popen(
        [sys.executable, "-I", "-c", _WATCHDOG, str(os.getpid()), str(stage), *cmd],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,
    )
    with _RUNNING_LOCK:
        _RUNNING.add(proc)
    try:
        out, err = proc.communicate()
    except BaseException:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
        raise
    finally:
        with _RUNNING_LOCK:
            _RUNNING.discard(proc)
    return CompilerRun(proc.returncode, out, err)
