"""The generated cost in a folder of the caller's (``codegen --out DIR``), through the cache.

A library asked for in a folder of its own is built in the cache, like every other
(:func:`.build.generate_library`), and copied out: generating the same problem, or another
of its shape (:func:`.build.library_hash`: another payload mass, ...), into two folders, or
into a folder after ``optimize`` used it, compiles once.  When the folder
already holds the build (every artefact verified against its ``metadata.json``), it is
used as it is, and copied into the cache if the cache lacks it.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from ...errors import BackendError
from .artifacts import copy_build
from .build import (
    CacheIntegrityError,
    CodegenArtifact,
    cache_root,
    generate_library,
    library_hash,
    load_rebuilding_once,
    located_artifact,
)
from .symbolic import CodegenOptions

__all__ = ["export_library", "load_exported"]


def export_library(
    problem, out_dir: str | Path, options: CodegenOptions | None = None, force: bool = False
) -> CodegenArtifact:
    """The generated cost of ``problem`` in ``out_dir``, taken from the cache or built into it first.

    ``out_dir`` holding a verified build with this hash is used as it is (``reused``),
    and copied into the cache when the cache lacks it.  Otherwise the cache's build is
    reused, or compiled (always with ``force``), and copied to ``out_dir``; a build in
    ``out_dir`` that failed verification is replaced with a warning naming why.

    The artifact's ``extra["cache"]`` says what happened: ``directory`` (the cache
    folder), ``compiled`` (whether this call compiled) and ``copied`` (``"to out"``,
    ``"to cache"`` or ``None``).
    """
    folder = Path(out_dir)
    if folder.exists() and not folder.is_dir():
        raise BackendError(f"the artifact folder {str(folder)!r} is a file; give a folder (codegen --out DIR)")
    opts = (options or CodegenOptions()).resolve(problem)
    digest = library_hash(problem, opts)
    cache = cache_root() / digest[:16]
    here = located_artifact(folder, digest, opts)
    why = "" if force else here.verify()
    if not force and not why:
        copied = None
        if located_artifact(cache, digest, opts).verify():
            try:
                cache.mkdir(parents=True, exist_ok=True)
                copy_build(folder, cache)
                copied = "to cache"
            except (OSError, ValueError):
                pass  # the cache is a convenience: the folder's verified build stands
        here.reused = True
        here.extra["cache"] = {"directory": str(cache), "compiled": False, "copied": copied}
        return here
    cached = generate_library(problem, options=opts, force=force)
    out = located_artifact(folder, digest, cached.options)
    out.reused, out.generate_seconds, out.compile_seconds = (
        cached.reused,
        cached.generate_seconds,
        cached.compile_seconds,
    )
    if why and here.metadata.exists():
        warnings.warn(f"replacing the generated cost in {folder}: {why}", RuntimeWarning, stacklevel=2)
        out.rebuilt = why
    try:
        folder.mkdir(parents=True, exist_ok=True)
        copy_build(cached.directory, folder)
    except OSError as exc:
        raise BackendError(f"cannot copy the generated cost to {str(folder)!r}: {exc}") from None
    except ValueError as exc:
        raise CacheIntegrityError(f"the cached build in {cached.directory} cannot be copied: {exc}") from None
    out.extra["cache"] = {"directory": str(cached.directory), "compiled": not cached.reused, "copied": "to out"}
    return out


def load_exported(problem, out_dir: str | Path, options: CodegenOptions | None = None, force: bool = False):
    """``(artifact, (cost, gradient, spacing))``: :func:`export_library`, then loaded through ctypes (verified).

    As :func:`.build.load_verified`: a build that fails verification after loading (the
    library's own problem hash) is rebuilt once, in the cache and copied again.
    """

    def rebuild(reason: str) -> CodegenArtifact:
        warnings.warn(f"rebuilding the generated cost: {reason}", RuntimeWarning, stacklevel=4)
        rebuilt = export_library(problem, out_dir, options=options, force=True)
        rebuilt.rebuilt = reason
        return rebuilt

    return load_rebuilding_once(export_library(problem, out_dir, options=options, force=force), rebuild)
