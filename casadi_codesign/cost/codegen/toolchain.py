"""Where generated code is built and with what: the cache folder, the C compiler, portable flags."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from ...errors import BackendError

__all__ = ["PORTABLE_FLAGS", "cache_root", "find_compiler", "is_portable"]

#: Compiler flags of a library that runs on any machine of this architecture
#: (``codegen --portable``): optimised, but not for this CPU's instruction set extensions.
PORTABLE_FLAGS = ("-O3",)


def is_portable(flags) -> bool:
    """Whether a library compiled with ``flags`` runs on other machines of the same architecture.

    ``False`` when a flag tunes the code to the compiling CPU (``-march=native``,
    ``-mcpu=native``, ``-mtune=native``, ...: any flag naming ``native``).
    """
    return not any("native" in f for f in flags)


def cache_root() -> Path:
    """Root of the library cache: ``$CASADI_CODESIGN_CACHE`` or ``~/.cache/casadi-codesign``.

    Raises
    ------
    BackendError
        When the chosen path (or one of its parents) is an existing file, naming the
        environment variable it came from.
    """
    env = os.environ.get("CASADI_CODESIGN_CACHE")
    if env:
        root, source = Path(env).expanduser(), "$CASADI_CODESIGN_CACHE"
    else:
        base = os.environ.get("XDG_CACHE_HOME")
        root = Path(base or Path.home() / ".cache") / "casadi-codesign"
        source = "$XDG_CACHE_HOME" if base else "the default cache (~/.cache/casadi-codesign)"
    for p in (root, *root.parents):
        if p.exists():
            if not p.is_dir():
                raise BackendError(
                    f"{source} points at {str(root)!r}, but {str(p)!r} is a file, not a folder: set "
                    "CASADI_CODESIGN_CACHE to a folder (it is created if missing)"
                )
            break
    return root


def find_compiler() -> str:
    """Path of the C compiler: ``$CC``, else the first of ``cc``, ``gcc``, ``clang`` on PATH.

    Raises
    ------
    BackendError
        When ``$CC`` is set but is not an executable (never a silent switch to another
        compiler), or when no compiler is found (the message names what to install).
    """
    cc = os.environ.get("CC")
    if cc is not None and cc.strip():
        path = shutil.which(cc.strip())
        if path is None:
            raise BackendError(
                f"the environment variable CC is set to {cc!r}, which is not an executable C compiler on "
                "PATH: set CC to a compiler (e.g. CC=gcc or CC=/usr/bin/clang) or unset it"
            )
        return path
    candidates = ["cc", "gcc", "clang"]
    for c in candidates:
        path = shutil.which(c)
        if path:
            return path
    raise BackendError(
        f"no C compiler found (looked for {', '.join(candidates)} on PATH): install one, e.g. "
        "'apt-get install gcc' (Debian/Ubuntu), 'dnf install gcc' (Fedora), 'xcode-select --install' "
        "(macOS), or set CC to the compiler's path; or use the 'casadi' backend, which needs no compiler"
    )
