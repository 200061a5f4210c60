"""Building the generated cost into a shared library: cache key, cache folder, C compiler, artifact.

Staged like acados: make consistent → generate C (``casadi.CodeGenerator``) → write
metadata → compile → load; :func:`generate_library` reuses a build whose every artefact
matches the SHA-256 recorded in its metadata for :func:`library_hash` of the problem's
shape and the options (the numbers are the library's input ``p``), and :func:`load_verified` loads it only after verifying it (see
:mod:`.artifacts`), rebuilding once on any mismatch.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import shutil
import sys
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import casadi as ca

from ...errors import BackendError
from ...files import write_json_atomic
from .artifacts import (
    disk_full_error,
    make_stage,
    read_embedded_hash,
    read_metadata,
    record_artifacts,
    remove_stage,
    run_compiler,
    sha256_file,
    verify_artifacts,
)
from .c_api import append_c_api, hash_function, problem_line
from .clearance import payload_clearance_function
from .formats import LIBRARY_FORMAT
from .numbers import N_NUMBERS, number_record, shape_hash, shape_record
from .symbolic import (
    CODEGEN_FORMAT,
    N_COST_OUTPUTS,
    N_GRAD_OUTPUTS,
    SCALAR_OUTPUTS,
    CodegenOptions,
    build_cost_functions,
)
from .toolchain import PORTABLE_FLAGS, cache_root, find_compiler, is_portable

__all__ = [
    "PORTABLE_FLAGS",
    "CacheIntegrityError",
    "CodegenArtifact",
    "cache_root",
    "compile_staged",
    "compiler_command",
    "find_compiler",
    "generate_library",
    "install_staged",
    "is_portable",
    "library_hash",
    "library_suffix",
    "load_verified",
    "located_artifact",
    "staging",
]

# --------------------------------------------------------------------------- hashing, cache


def library_hash(problem, options: CodegenOptions) -> str:
    """The cache key of the generated cost's library: :func:`.numbers.shape_hash` (the shape alone).

    The library takes the problem's numbers as its input ``p``, so every problem of one
    shape (payload outline, module count and geometry, clearance, disturbance model, the
    resolved options but the shift, ...) shares it: a new payload mass, centre of mass,
    inertia or thrust limit is not a new compile.
    """
    return shape_hash(problem, options)


#: Number of compilations done by this process (tests check the cache with it).
COMPILE_COUNT = 0


def _hash_function(options: CodegenOptions) -> str:
    """Name of the C function that returns the hash the library was generated for (:func:`.c_api.hash_function`)."""
    return hash_function(options.name)


def _output_shapes(function: ca.Function) -> list[dict]:
    """``[{"name", "rows", "columns"}, ...]`` of a function's outputs (all dense, column-major) for metadata.json."""
    return [
        {"name": function.name_out(i), "rows": function.size1_out(i), "columns": function.size2_out(i)}
        for i in range(function.n_out())
    ]


@dataclass
class CodegenArtifact:
    """Files of one generated and compiled cost.

    ``rebuilt`` holds the reason when a cached build failed verification and was
    rebuilt (empty otherwise).
    """

    directory: Path
    source: Path
    header: Path
    library: Path
    metadata: Path
    hash: str
    options: CodegenOptions
    reused: bool
    generate_seconds: float = 0.0
    compile_seconds: float = 0.0
    extra: dict = field(default_factory=dict)
    rebuilt: str = ""

    def verify(self) -> str:
        """Why the files cannot be used (hash of every artefact in ``metadata.json``), or ``""``."""
        return self._verified()[0]

    def _verified(self) -> tuple[str, dict | None]:
        meta, why = read_metadata(self.metadata)
        if meta is None:
            return why, None
        why = verify_artifacts(
            self.directory, meta, self.hash, required=(self.source.name, self.header.name, self.library.name)
        )
        return why, meta

    def _checked_cdll(self, then=None):
        """``ctypes.CDLL`` of the library, verified before loading and checked after.

        The file loaded is a private hard link (or copy) of the library whose hash is
        checked again, so what is loaded is exactly what was verified even if the cache
        file is replaced meanwhile, and a library rebuilt at the same path is never
        confused with one loaded earlier in this process.  ``then(path)``, if given,
        runs while the private path exists (``casadi.external`` loads it too).
        Raises :class:`CacheIntegrityError` when the files do not verify or the loaded
        library reports another problem hash.
        """
        import ctypes

        why, meta = self._verified()
        if why:
            raise CacheIntegrityError(f"the cached library {self.library} failed verification: {why}")
        private = self.directory / f".load-{os.getpid()}-{os.urandom(6).hex()}{self.library.suffix}"
        private_dir = None
        try:
            try:
                os.link(self.library, private)
            except OSError:
                try:
                    shutil.copyfile(self.library, private)
                except OSError:
                    # A read-only cache: the private copy goes to a temporary folder instead.
                    private_dir = Path(tempfile.mkdtemp(prefix="casadi-codesign-load-"))
                    private = private_dir / self.library.name
                    shutil.copyfile(self.library, private)
            if sha256_file(private) != meta["artifacts"][self.library.name]["sha256"]:
                raise CacheIntegrityError(f"the cached library {self.library} changed while it was being loaded")
            try:
                lib = ctypes.CDLL(str(private))
            except OSError as exc:
                raise CacheIntegrityError(f"cannot load the compiled cost {self.library}: {exc}") from exc
            embedded = read_embedded_hash(lib, _hash_function(self.options))
            if embedded != self.hash:
                raise CacheIntegrityError(
                    f"the library {self.library} was generated for another problem "
                    f"(it reports {str(embedded)[:16]}…, expected {self.hash[:16]}…)"
                )
            extra = then(str(private)) if then is not None else None
        finally:
            private.unlink(missing_ok=True)
            if private_dir is not None:
                shutil.rmtree(private_dir, ignore_errors=True)
        return lib, extra

    def load_direct(self):
        """Load the compiled functions for direct calls through ctypes (see :mod:`.ctypes_call`).

        The cost's :class:`.ctypes_call.GeneratedFunction` carries the library's batch
        entry point as its ``batch`` attribute (:class:`.ctypes_call.BatchFunction`) and
        ``<name>_payload_clearance`` (:mod:`.clearance`) as its ``payload_clearance``.
        The cost and the gradient take ``(θ, p)``: hold a problem's numbers ``p`` with
        :meth:`.ctypes_call.GeneratedFunction.bind` (:class:`.runtime.CompiledCost` does).

        Every artefact is verified before loading and the library's own problem hash
        after (:class:`CacheIntegrityError` otherwise; :func:`compiled_cost` rebuilds).
        """
        from .ctypes_call import BatchFunction, GeneratedFunction

        lib, _ = self._checked_cdll()
        name = self.options.name
        cost = GeneratedFunction(lib, name)
        try:
            if cost.n_in != 2 or cost.nnz_in[1] != N_NUMBERS:
                raise BackendError(f"{name} takes {cost.nnz_in[1:]} numbers, this version passes {N_NUMBERS}")
            cost.batch = BatchFunction(lib, name, cost.nnz_in[0], N_NUMBERS)
        except BackendError as exc:
            raise CacheIntegrityError(f"{self.library} is stale ({exc})") from None
        grad = GeneratedFunction(lib, f"{name}_grad") if self.options.gradient else None
        spacing = GeneratedFunction(lib, f"{name}_spacing")
        try:
            cost.payload_clearance = GeneratedFunction(lib, f"{name}_payload_clearance")
        except BackendError as exc:
            raise CacheIntegrityError(f"{self.library} is stale ({exc})") from None
        checks = ((cost, N_COST_OUTPUTS), (grad, N_GRAD_OUTPUTS), (spacing, 1), (cost.payload_clearance, 2))
        for f, n_out in checks:
            if f is not None and f.n_out != n_out:
                raise CacheIntegrityError(f"{self.library} is stale ({f.name} has {f.n_out} outputs, expected {n_out})")
        return cost, grad, spacing

    def load(self) -> tuple[ca.Function, ca.Function | None, ca.Function]:
        """Load the compiled functions (cost, gradient or None, spacing) with ``casadi.external`` (verified)."""
        name = self.options.name

        def external(lib: str):
            try:
                cost = ca.external(name, lib)
                grad = ca.external(f"{name}_grad", lib) if self.options.gradient else None
                spacing = ca.external(f"{name}_spacing", lib)
            except RuntimeError as exc:
                raise CacheIntegrityError(f"cannot load the compiled cost {self.library}: {exc}") from exc
            return cost, grad, spacing

        return self._checked_cdll(then=external)[1]

    def to_dict(self) -> dict:
        return {
            "directory": str(self.directory),
            "source": str(self.source),
            "header": str(self.header),
            "library": str(self.library),
            "metadata": str(self.metadata),
            "hash": self.hash,
            "reused": self.reused,
            "rebuilt": self.rebuilt or None,
            "generate_seconds": self.generate_seconds,
            "compile_seconds": self.compile_seconds,
            "options": asdict(self.options),
        }


class CacheIntegrityError(BackendError):
    """A cached build does not verify (hash of an artefact, or the library's own problem hash)."""


def library_suffix() -> str:
    """File suffix of a shared library on this platform (``.so``, ``.dylib`` or ``.dll``)."""
    return ".dylib" if sys.platform == "darwin" else ".dll" if os.name == "nt" else ".so"


def located_artifact(directory: Path, digest: str, options: CodegenOptions) -> CodegenArtifact:
    """The record of the build of hash ``digest`` and resolved ``options`` in ``directory`` (its files may be missing)."""
    name, directory = options.name, Path(directory)
    library = directory / f"lib{name}{library_suffix()}"
    return CodegenArtifact(
        directory,
        directory / f"{name}.c",
        directory / f"{name}.h",
        library,
        directory / "metadata.json",
        digest,
        options,
        reused=False,
    )


#: Seconds to generate and compile the cost of N modules when the cache holds no earlier
#: build to go by: ``a + b N``, from builds at -O3 on a 2-core x86-64 machine of
#: ``panel-a`` (about 7 s at N = 4, 16 s at N = 64: the 12-state kernels are most of the
#: code; what grows with N is the front, about the same size for every outline since
#: the ray–outline distances are one mapped kernel: the 24-gon platform takes 11 s at
#: N = 64).
BUILD_SECONDS_FALLBACK = (6.5, 0.15)


def estimate_build_seconds(n_modules: int, root: Path | None = None) -> float:
    """Rough seconds to generate and compile the cost of ``n_modules`` modules on this machine.

    Taken from the earlier build in the cache (``root``, default :func:`cache_root`)
    whose module count is closest, scaled by the affine model
    :data:`BUILD_SECONDS_FALLBACK` (a fixed part plus one growing with N); the model
    alone when there is none.
    """
    best = None
    root = cache_root() if root is None else root
    try:
        metas = sorted(root.glob("*/metadata.json"))[:500]
    except OSError:
        metas = []
    for path in metas:
        try:
            meta = json.loads(path.read_text())
            n = int(meta["problem"]["modules"])
            seconds = float(meta["generate_seconds"]) + float(meta["compile_seconds"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if n > 0 and math.isfinite(seconds) and (best is None or abs(n - n_modules) < abs(best[0] - n_modules)):
            best = (n, seconds)
    a, b = BUILD_SECONDS_FALLBACK
    if best is None:
        return a + b * n_modules
    return best[1] * (a + b * n_modules) / (a + b * best[0])


# --------------------------------------------------------------------------- the build pipeline
# Written once for the generated cost (generate_library) and the generated NLPs
# (formulations.nlp_library): a private staging folder, the compile, the move into place.


@contextlib.contextmanager
def staging(directory: Path, what: str):
    """A private staging folder in ``directory`` (:func:`.artifacts.make_stage`), removed on the way out.

    A full disk while building is a one-line :class:`~casadi_codesign.errors.BackendError`;
    ``what`` names the folder in errors ("artifact folder", "NLP folder").
    """
    try:
        # Concurrent builds never see half-written files; if this process is killed, the
        # compiler's watchdog (or the next build) removes the folder.
        stage = make_stage(directory)
    except OSError as exc:
        raise BackendError(f"cannot create the {what} {str(directory)!r}: {exc.strerror}") from None
    try:
        yield stage
    except OSError as exc:
        full = disk_full_error(directory, exc)
        if full is not None:
            raise full from None
        raise
    finally:
        remove_stage(stage)


def compiler_command(compiler: str, flags, library: str, source: str) -> list[str]:
    """The command compiling ``source`` into the shared library ``library`` with ``flags``."""
    return [compiler, "-shared", "-fPIC", *flags, "-o", library, source, "-lm"]


def compile_staged(compiler: str, flags, stage: Path, library: str, source: str, directory: Path, what: str) -> float:
    """Compile ``stage/source`` into ``stage/library`` under the watchdog; the seconds it took.

    Raises :class:`~casadi_codesign.errors.BackendError` when the compiler cannot run or
    fails (its output in the message, or a full disk of ``directory`` said in one line);
    ``what`` names the code ("cost", "NLP").
    """
    cmd = compiler_command(compiler, flags, str(stage / library), str(stage / source))
    t1 = time.perf_counter()
    try:
        proc = run_compiler(cmd, stage)
    except OSError as exc:
        raise BackendError(f"cannot run the C compiler {compiler!r}: {exc}") from exc
    if proc.returncode != 0:
        full = disk_full_error(directory, compiler_output=proc.stderr)
        if full is not None:
            raise full
        via = " (from the environment variable CC)" if os.environ.get("CC") else ""
        raise BackendError(
            f"compiling the generated {what} failed with compiler {compiler}{via} ({' '.join(cmd)}):\n"
            f"{proc.stderr.strip()[-2000:]}"
        )
    return time.perf_counter() - t1


def install_staged(stage: Path, directory: Path, names, meta_path: Path, meta: dict) -> None:
    """Record the staged files' SHA-256 in ``meta``, move them into ``directory``, write ``meta_path`` last.

    Until the metadata is replaced, readers see the old record and either the old files
    (still matching) or new ones (a mismatch: they rebuild).
    """
    record_artifacts(meta, stage, names)
    for name in names:
        os.replace(stage / name, directory / name)
    write_json_atomic(meta_path, meta)


def generate_library(
    problem,
    out_dir: str | Path | None = None,
    options: CodegenOptions | None = None,
    force: bool = False,
    _reason: str = "",
) -> CodegenArtifact:
    """Generate C for the cost of ``problem``'s shape, compile it, and return the files.

    Stages (acados-style): resolve the options → hash (:func:`library_hash`, the shape
    alone: the library takes the numbers as its input ``p``) → if ``out_dir`` holds a
    build with this hash whose every artefact matches the SHA-256 recorded in
    ``metadata.json``, reuse it → otherwise (saying why, when a build was there)
    generate ``<name>.c``/``<name>.h`` with the hash compiled in
    (``<name>_problem_hash()``) and the problem's numbers as ``<name>_default_numbers()``
    (:mod:`.c_api`), and compile ``lib<name>`` in a private staging folder → move the
    files in with ``os.replace`` → write ``metadata.json`` (the problem first built for,
    its shape, the layout and values of ``p`` under ``numbers``, and the hash of every
    artefact) last.

    Parameters
    ----------
    out_dir : path, optional
        Directory of the artifacts; default ``cache_root()/<first 16 hex of the hash>``.
    force : bool
        Regenerate and recompile even when the cache matches.

    Raises
    ------
    BackendError
        No C compiler, an invalid ``$CC``, the compiler failed (its output is in the
        message), or the cache folder is unusable.
    """
    global COMPILE_COUNT
    opts = (options or CodegenOptions()).resolve(problem)
    digest = library_hash(problem, opts)
    directory = Path(out_dir) if out_dir is not None else cache_root() / digest[:16]
    if directory.exists() and not directory.is_dir():
        raise BackendError(f"the artifact folder {str(directory)!r} is a file; give a folder (codegen --out DIR)")
    name = opts.name
    art = located_artifact(directory, digest, opts)
    source, header, library, meta_path = art.source, art.header, art.library, art.metadata
    if not force:
        why = art.verify()
        if not why:
            art.reused = True
            return art
        if directory.exists() and any(p.exists() for p in (meta_path, library, source)):
            _reason = _reason or why
    if _reason:
        warnings.warn(f"rebuilding the generated cost in {directory}: {_reason}", RuntimeWarning, stacklevel=2)
        art.rebuilt = _reason
    compiler = find_compiler()  # fail before spending time on generation
    print(
        f"casadi-codesign: compiling the generated cost for {problem.payload.name}, {problem.n_modules} modules "
        f"(first use of this shape and these options; roughly {estimate_build_seconds(problem.n_modules):.0f} s, "
        f"then cached in {directory})",
        file=sys.stderr,
        flush=True,
    )
    with staging(directory, "artifact folder") as stage:
        t0 = time.perf_counter()
        fns = build_cost_functions(problem, opts)
        functions = [*fns.functions(), payload_clearance_function(problem, name)]
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": True})
        for f in functions:
            cg.add(f)
        cg.generate(str(stage) + os.sep)
        numbers = number_record(problem, opts.shift)
        append_c_api(stage, name, digest, fns.cost, problem.n_modules, numbers, problem_line(problem))
        art.generate_seconds = time.perf_counter() - t0
        flags = opts.compiler_flags
        art.compile_seconds = compile_staged(compiler, flags, stage, library.name, source.name, directory, "cost")
        COMPILE_COUNT += 1
        meta = {
            "hash": digest,
            "casadi": ca.__version__,
            "format": CODEGEN_FORMAT,
            "library_format": LIBRARY_FORMAT,
            "options": asdict(opts),
            "problem": problem.describe(),
            "parametric": True,
            "shape": shape_record(problem),
            "numbers": numbers,
            "functions": [f.name() for f in functions]
            + [_hash_function(opts), f"{name}_batch", f"{name}_default_numbers"],
            "inputs": {
                "theta": f"{problem.n_modules} attachment angles, rad",
                "p": f"{N_NUMBERS} numbers of the problem (cost and gradient), in the order and units of "
                "numbers.layout; numbers.values: those of the problem above, also <name>_default_numbers()",
            },
            "outputs": [*SCALAR_OUTPUTS, "facet_distances", "ubar", "sigma"],
            "function_outputs": {f.name(): _output_shapes(f) for f in functions},
            "compiled": True,
            "compiler": compiler_command(compiler, flags, library.name, source.name),
            "compiler_flags": list(flags),
            "portable": is_portable(flags),
            "machine": platform.machine(),
            "generate_seconds": art.generate_seconds,
            "compile_seconds": art.compile_seconds,
            "library": library.name,
        }
        install_staged(stage, directory, (source.name, header.name, library.name), meta_path, meta)
    return art


def load_verified(
    problem, out_dir: str | Path | None = None, options: CodegenOptions | None = None, force: bool = False
):
    """``(artifact, (cost, gradient, spacing))``: the verified library of ``problem``, loaded through ctypes.

    A build that fails verification (an artefact's hash, the library's own problem
    hash) is rebuilt once, atomically, with a warning naming the reason; a second
    failure is a :class:`BackendError`.
    """
    art = generate_library(problem, out_dir=out_dir, options=options, force=force)
    return load_rebuilding_once(
        art, lambda reason: generate_library(problem, out_dir=out_dir, options=options, force=True, _reason=reason)
    )


def load_rebuilding_once(art: CodegenArtifact, rebuild):
    """``(artifact, functions)``: ``art`` loaded through ctypes, or ``rebuild(reason)`` loaded when it fails verification.

    A second failure, right after the rebuild, is a :class:`BackendError` (another
    process may be writing the folder).
    """
    try:
        return art, art.load_direct()
    except CacheIntegrityError as exc:
        reason = str(exc)
    art = rebuild(reason)
    try:
        return art, art.load_direct()
    except CacheIntegrityError as exc:
        raise BackendError(
            f"the generated cost in {art.directory} failed verification right after it was rebuilt ({exc}); "
            "another process may be writing there: use another folder (--out, $CASADI_CODESIGN_CACHE)"
        ) from None
