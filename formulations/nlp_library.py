"""Generated C for the NLPs of ``ipopt-closed-form`` and ``ipopt-kkt``: generate, compile, cache by hash.

The staging folder, the compile under the watchdog and the move into place are the
generated cost's (:func:`casadi_codesign.cost.codegen.build.staging`,
:func:`~casadi_codesign.cost.codegen.build.compile_staged`,
:func:`~casadi_codesign.cost.codegen.build.install_staged`); see :mod:`.ipopt_symbolic`.
"""

from __future__ import annotations

import json
import os
import sys
import time
import warnings
from dataclasses import asdict
from pathlib import Path

import casadi as ca
import numpy as np

from casadi_codesign.cost.codegen import build as cg_build
from casadi_codesign.cost.codegen import runtime as cg_runtime
from casadi_codesign.cost.codegen.artifacts import read_metadata, verify_artifacts
from casadi_codesign.cost.codegen.numbers import shape_hash, shape_record
from casadi_codesign.cost.codegen.symbolic import CodegenOptions

from .symbolic_nlp import SymbolicNLP, resolve_jacobian

__all__ = ["NLP_FORMAT", "build_request", "nlp_compiler_flags", "nlp_key", "nlp_library"]

#: Bump when the generated NLP changes meaning (part of the cache key; 3: payload keep-out rows;
#: 4: SHA-256 of the source and the library recorded and verified before reuse; 5: the L-BFGS
#: closed-form NLP takes the problem's numbers as its parameter p, keyed by the shape alone).
NLP_FORMAT = 5


#: Options of the generated NLP's IPOPT solver: L-BFGS Hessian (module docstring).
IPOPT_OPTIONS = {"hessian_approximation": "limited-memory"}


def nlp_compiler_flags(options: CodegenOptions) -> tuple:
    """Compiler flags of the NLP library: the cost's, with ``-O3`` lowered to ``-O1``.

    Measured on panel-a: ``-O1`` compiles about 4× faster than ``-O3`` (10 s against 47 s on a
    loaded 2-core machine) and the 16-start solve is about 5 % slower, since IPOPT's own
    work dominates; build time counts against the first run of a command.
    """
    return tuple("-O1" if f == "-O3" else f for f in options.compiler_flags)


def nlp_key(
    problem,
    options: CodegenOptions,
    formulation: str,
    form: str,
    hessian: str = "lbfgs",
    jacobian: str = "forward",
    build_format: int | None = None,
) -> str:
    """The cache key of a generated NLP library: the shape, the formulation and its form, the formats, the flags.

    ``build_format``: the format of a library built by another module's ``build`` (bumped by
    that module when its functions change meaning); ``None`` for the NLPs of this module.
    """
    import hashlib

    key = {
        "shape": shape_hash(problem, options),
        "formulation": formulation,
        "form": form,
        "nlp_format": NLP_FORMAT,
        "flags": nlp_compiler_flags(options),
    }
    if hessian != "lbfgs":  # L-BFGS libraries keep the key they had before exact Hessians existed
        key["hessian"] = hessian
    if jacobian != "forward":  # forward-Jacobian libraries keep the key they had before adjoint ones existed
        key["jacobian"] = jacobian
    if build_format is not None:
        key["build_format"] = build_format
    text = json.dumps(key, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


#: Number of NLP compilations done by this process (tests check the cache with it).
NLP_COMPILE_COUNT = 0


#: Compile seconds per megabyte of generated NLP source at ``-O1`` when the cache holds no earlier
#: build to learn from (measured on a shared 2-core machine: panel-a's 1.35 MB in 8.6 s, 5 modules'
#: 1.53 MB in 14 s, 2 modules' 1.02 MB in 5.5 s).
SECONDS_PER_MB = 7.0


def compile_rate(flags, root: Path | None = None, limit: int = 200) -> tuple[float, int]:
    """``(seconds per megabyte, builds)``: the median compile rate of the cache's earlier NLP builds with ``flags``.

    Read from the JSON records of the NLPs under ``root`` (default the cache): their
    ``compile_seconds`` over their source's recorded size.  :data:`SECONDS_PER_MB` and 0
    builds when there is none.
    """
    root = cg_build.cache_root() if root is None else Path(root)
    rates = []
    try:
        records = sorted(root.glob("*/codesign_nlp_*.json"))[:limit]
    except OSError:
        records = []
    for path in records:
        meta, why = read_metadata(path)
        if why or not meta or not meta.get("compiled") or list(meta.get("compiler", [])[3:-4]) != list(flags):
            continue
        size = (meta.get("artifacts") or {}).get(meta.get("source", ""), {}).get("bytes")
        seconds = meta.get("compile_seconds")
        if size and seconds and seconds > 0:
            rates.append(seconds / (size / 1e6))
    if not rates:
        return SECONDS_PER_MB, 0
    return float(np.median(rates)), len(rates)


def estimate_nlp_seconds(source_bytes: int, flags, root: Path | None = None) -> tuple[float, int]:
    """``(seconds, builds)``: the compile time of ``source_bytes`` of generated NLP C with ``flags``.

    Proportional to the size of what is really generated (:func:`compile_rate`: the rate of
    the earlier builds in the cache, else :data:`SECONDS_PER_MB`); ``builds`` is how many it
    was learnt from.  Tested against recorded compile times of two sizes.
    """
    rate, builds = compile_rate(flags, root)
    return rate * source_bytes / 1e6, builds


def nlp_library(
    problem,
    formulation: str = "ipopt-closed-form",
    options: CodegenOptions | None = None,
    form: str = "sqrt",
    out_dir: str | Path | None = None,
    force: bool = False,
    nlp: SymbolicNLP | None = None,
    build=None,
    hessian: str = "lbfgs",
    jacobian: str = "auto",
    background: bool = False,
    background_module: str | None = None,
    build_format: int | None = None,
) -> dict:
    """Generate C for the NLP functions, compile it, cache it; return its metadata.

    Staged like :func:`casadi_codesign.cost.codegen.generate_library`: resolve → hash → reuse
    when ``out_dir`` (default ``cache_root()/<hash[:16]>``) holds a library with this hash
    → build the graph → ``nlpsol(...).generate_dependencies`` → compile → metadata.
    The returned dict has ``library`` (path), ``hash``, ``reused``, ``generate_seconds``,
    ``compile_seconds``.  ``build(problem, options)``, when given, builds the NLP object
    (anything with a ``functions`` dict) on a cache miss instead of :class:`SymbolicNLP`.
    ``hessian="exact"`` adds ``nlp_hess_l`` (the exact Hessian of the Lagrangian,
    :data:`.symbolic_nlp.HESSIANS`) to the library, cached under its own key.
    ``jacobian`` is the form of the constraint Jacobian (:func:`.symbolic_nlp.resolve_jacobian`;
    ``"auto"``: adjoint at large N); the one built is the returned ``jacobian``.
    ``background`` (the cache only): when no verified library is cached, start its build in a
    detached process (:func:`casadi_codesign.cost.codegen.background.start_build`, one per
    library whatever the number of callers) and return ``{"pending": True, "hash", "background"}``
    at once, for the caller to run the interpreted NLP meanwhile.  With ``build``, a background
    build needs ``background_module``: the module whose ``__main__`` rebuilds the request
    (:func:`casadi_codesign.cost.codegen.background.run_build`), and ``build_format``
    (:func:`nlp_key`) keys it by the format of what ``build`` makes.  Without ``background``, a
    detached build of the same library under way is waited for and its result loaded
    (:func:`casadi_codesign.cost.codegen.background.wait_for`) instead of compiling it twice.

    Raises
    ------
    BackendError
        No C compiler, or the compiler failed.
    """
    global NLP_COMPILE_COUNT
    opts = (options or cg_runtime.DEFAULT_OPTIONS).resolve(problem)
    if build is None:
        jacobian = resolve_jacobian(problem, hessian, jacobian, form)[0]
    else:
        jacobian = "forward"  # another formulation's NLP (its builder decides; the key is as before)
    digest = nlp_key(problem, opts, formulation, form, hessian, jacobian, build_format)
    directory = Path(out_dir) if out_dir is not None else cg_build.cache_root() / digest[:16]
    stem = (
        "codesign_nlp_"
        + formulation.replace("-", "_")
        + ("" if form == "sqrt" else f"_{form}")
        + ("" if hessian == "lbfgs" else f"_{hessian}")
    )
    library = directory / f"lib{stem}{cg_build.library_suffix()}"
    meta_path = directory / f"{stem}.json"
    source = directory / f"{stem}.c"
    if not force and meta_path.exists():
        # Never hand nlpsol a library that is not the one recorded: every artefact is checked
        # against its recorded SHA-256 and size (as for the generated cost), else rebuilt once.
        meta, why = read_metadata(meta_path)
        why = why or verify_artifacts(directory, meta, digest, required=(source.name, library.name))
        if not why:
            return {"jacobian": "forward", **meta, "library": str(library), "reused": True}
        warnings.warn(
            f"the cached generated NLP in {directory} cannot be used ({why}); rebuilding it",
            RuntimeWarning,
            stacklevel=2,
        )
    compiler = cg_build.find_compiler()
    if background and out_dir is None and nlp is None and (build is None or background_module):
        from casadi_codesign.cost.codegen import background as cg_background
        from casadi_codesign.cost.record import problem_record

        request = {
            "problem": problem_record(problem),
            "formulation": formulation,
            "options": asdict(opts),
            "form": form,
            "hessian": hessian,
            "jacobian": jacobian,
        }
        module = background_module or "casadi_codesign.formulations.nlp_library"
        started = cg_background.start_build(digest, request, module)
        return {"pending": True, "hash": digest, "jacobian": jacobian, "library": None, "background": started}
    if out_dir is None and nlp is None and (build is None or background_module) and not force:
        from casadi_codesign.cost.codegen import background as cg_background

        # A detached build of this very library is under way: its result, not a second compile.
        if cg_background.wait_for(digest) and meta_path.exists():
            meta, why = read_metadata(meta_path)
            if not (why or verify_artifacts(directory, meta, digest, required=(source.name, library.name))):
                return {"jacobian": "forward", **meta, "library": str(library), "reused": True}
    with cg_build.staging(directory, "NLP folder") as stage:
        t0 = time.perf_counter()
        if nlp is None:
            nlp = (
                build(problem, opts)
                if build is not None
                else SymbolicNLP(problem, opts, form=form, hessian=hessian, jacobian=jacobian)
            )
        cg = ca.CodeGenerator(f"{stem}.c")
        for fn in nlp.functions.values():
            cg.add(fn)
        cg.generate(str(stage) + os.sep)
        gen_s = time.perf_counter() - t0
        flags = nlp_compiler_flags(opts)
        source_bytes = (stage / source.name).stat().st_size
        estimate, builds = estimate_nlp_seconds(source_bytes, flags)
        learnt = f"from {builds} earlier build(s) in the cache" if builds else "at the default rate"
        print(
            f"casadi-codesign: compiling the generated NLP of {formulation} for {problem.payload.name}, "
            f"{problem.n_modules} modules, {len(problem.payload.outline)}-vertex outline (first use of this shape "
            f"and these options; {source_bytes / 1e6:.2f} MB of C, roughly {estimate:.0f} s {learnt}; "
            f"then cached in {directory})",
            file=sys.stderr,
            flush=True,
        )
        meta = {
            "hash": digest,
            "formulation": formulation,
            "casadi": ca.__version__,
            "nlp_format": NLP_FORMAT,
            "hessian": hessian,
            "jacobian": jacobian,
            "options": asdict(opts),
            "problem": problem.describe(),
            "parametric": True,  # every generated NLP takes the problem's numbers as its p
            "shape": shape_record(problem),
            "compiled": False,
            "generate_seconds": gen_s,
            "source": source.name,
            "estimated_compile_seconds": estimate,
        }
        # Under the cost compiler's watchdog: a killed process never leaves the compiler running.
        seconds = cg_build.compile_staged(compiler, flags, stage, library.name, source.name, directory, "NLP")
        NLP_COMPILE_COUNT += 1
        meta.update(
            {
                "compiled": True,
                "compiler": cg_build.compiler_command(compiler, flags, library.name, source.name),
                "compile_seconds": seconds,
                "library": library.name,
            }
        )
        cg_build.install_staged(stage, directory, (source.name, library.name), meta_path, meta)
    return {**meta, "library": str(library), "reused": False}


def build_request(request: dict) -> dict:
    """Build the NLP library of a background build request (:func:`nlp_library` with ``background=True``)."""
    from casadi_codesign.design_file import rebuild_problem

    problem = rebuild_problem(request["problem"], where="background build request")
    opts = dict(request["options"])
    options = CodegenOptions(**{**opts, "compiler_flags": tuple(opts["compiler_flags"])})
    return nlp_library(
        problem,
        formulation=request["formulation"],
        options=options,
        form=request["form"],
        hessian=request["hessian"],
        jacobian=request["jacobian"],
    )


if __name__ == "__main__":  # the background build process (casadi_codesign.cost.codegen.background)
    from casadi_codesign.cost.codegen import background as _background

    sys.exit(_background.run_build(sys.argv[1:], build_request))
