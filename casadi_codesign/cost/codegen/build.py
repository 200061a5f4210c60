"""Building the generated cost into a shared library: cache key, cache folder, C compiler, artifact.

Staged like acados: make consistent → generate C (``casadi.CodeGenerator``) → write
metadata → compile → load; :func:`generate_library` reuses a library whose metadata
matches :func:`problem_hash` of the problem and options.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import casadi as ca

from ...errors import BackendError
from ...files import atomic_write_bytes, write_json_atomic
from .symbolic import (
    CODEGEN_FORMAT,
    N_COST_OUTPUTS,
    N_GRAD_OUTPUTS,
    SCALAR_OUTPUTS,
    CodegenOptions,
    build_cost_functions,
)

__all__ = ["CodegenArtifact", "cache_root", "find_compiler", "generate_library", "problem_hash"]


# --------------------------------------------------------------------------- hashing, cache
def problem_hash(problem, options: CodegenOptions) -> str:
    """SHA-256 of everything that defines the generated code.

    The problem (:meth:`.Problem.describe`), the resolved options (compiler flags
    included), the CasADi version, the format of this module and the machine
    architecture (and the host name for ``-march=native`` builds).
    """
    import platform

    key = {
        "problem": problem.describe(),
        "options": asdict(options),
        "casadi": ca.__version__,
        "format": CODEGEN_FORMAT,
        "machine": platform.machine(),
    }
    if any("native" in f for f in options.compiler_flags):
        # A library tuned for this CPU must not be loaded on another host sharing the cache.
        key["host"] = platform.node()
    text = json.dumps(key, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def cache_root() -> Path:
    """Root of the library cache: ``$CASADI_CODESIGN_CACHE`` or ``~/.cache/casadi-codesign``."""
    env = os.environ.get("CASADI_CODESIGN_CACHE")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "casadi-codesign"


def find_compiler() -> str:
    """Path of the C compiler: ``$CC``, else the first of ``cc``, ``gcc``, ``clang`` on PATH.

    Raises
    ------
    BackendError
        When none is found (the message names what to install).
    """
    candidates = [os.environ["CC"]] if os.environ.get("CC") else []
    candidates += ["cc", "gcc", "clang"]
    for c in candidates:
        path = shutil.which(c)
        if path:
            return path
    raise BackendError(
        f"no C compiler found (looked for {', '.join(candidates)} on PATH): install one, e.g. "
        "'apt-get install gcc' (Debian/Ubuntu), 'dnf install gcc' (Fedora), 'xcode-select --install' "
        "(macOS), or set CC to the compiler's path; or use the 'casadi' backend, which needs no compiler"
    )


#: Number of compilations done by this process (tests check the cache with it).
COMPILE_COUNT = 0


@dataclass
class CodegenArtifact:
    """Files of one generated and compiled cost."""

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

    def load_direct(self):
        """Load the compiled functions for direct calls through ctypes (see :mod:`._ctypes_call`)."""
        import ctypes

        from .ctypes_call import GeneratedFunction

        try:
            lib = ctypes.CDLL(str(self.library))
        except OSError as exc:
            raise BackendError(f"cannot load the compiled cost {self.library}: {exc}; delete {self.directory} "
                               "to rebuild") from exc
        name = self.options.name
        cost = GeneratedFunction(lib, name)
        grad = GeneratedFunction(lib, f"{name}_grad") if self.options.gradient else None
        spacing = GeneratedFunction(lib, f"{name}_spacing")
        for f, n_out in ((cost, N_COST_OUTPUTS), (grad, N_GRAD_OUTPUTS), (spacing, 1)):
            if f is not None and f.n_out != n_out:
                raise BackendError(f"{self.library} is stale ({f.name} has {f.n_out} outputs, expected {n_out}); "
                                   f"delete {self.directory} or run codegen with --force")
        return cost, grad, spacing

    def load(self) -> tuple[ca.Function, ca.Function | None, ca.Function]:
        """Load the compiled functions (cost, gradient or None, spacing) with ``casadi.external``."""
        name = self.options.name
        lib = str(self.library)
        try:
            cost = ca.external(name, lib)
            grad = ca.external(f"{name}_grad", lib) if self.options.gradient else None
            spacing = ca.external(f"{name}_spacing", lib)
        except RuntimeError as exc:
            raise BackendError(f"cannot load the compiled cost {lib}: {exc}; delete {self.directory} to rebuild") from exc
        return cost, grad, spacing

    def to_dict(self) -> dict:
        return {
            "directory": str(self.directory),
            "source": str(self.source),
            "header": str(self.header),
            "library": str(self.library),
            "metadata": str(self.metadata),
            "hash": self.hash,
            "reused": self.reused,
            "generate_seconds": self.generate_seconds,
            "compile_seconds": self.compile_seconds,
            "options": asdict(self.options),
        }


def _library_suffix() -> str:
    import sys

    return ".dylib" if sys.platform == "darwin" else ".dll" if os.name == "nt" else ".so"


def generate_library(problem, out_dir: str | Path | None = None, options: CodegenOptions | None = None,
                     force: bool = False) -> CodegenArtifact:
    """Generate C for the cost of ``problem``, compile it, and return the files.

    Stages (acados-style): resolve the options → hash → if ``out_dir`` already holds a
    library with this hash, reuse it → generate ``<name>.c``/``<name>.h`` → write
    ``metadata.json`` → compile ``lib<name>`` with the system C compiler → record the
    compile in the metadata.

    Parameters
    ----------
    out_dir : path, optional
        Directory of the artifacts; default ``cache_root()/<first 16 hex of the hash>``.
    force : bool
        Regenerate and recompile even when the cache matches.

    Raises
    ------
    BackendError
        No C compiler, or the compiler failed (its output is in the message).
    """
    global COMPILE_COUNT
    opts = (options or CodegenOptions()).resolve(problem)
    digest = problem_hash(problem, opts)
    directory = Path(out_dir) if out_dir is not None else cache_root() / digest[:16]
    name = opts.name
    source, header = directory / f"{name}.c", directory / f"{name}.h"
    library = directory / f"lib{name}{_library_suffix()}"
    meta_path = directory / "metadata.json"
    art = CodegenArtifact(directory, source, header, library, meta_path, digest, opts, reused=False)
    if not force and meta_path.exists() and library.exists():
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            meta = {}
        if meta.get("hash") == digest and meta.get("compiled"):
            art.reused = True
            return art
    compiler = find_compiler()  # fail before spending time on generation
    directory.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    fns = build_cost_functions(problem, opts)
    # Private staging directory and library name: concurrent builds (processes of a
    # study) never see each other's half-written files.
    tmp_dir = Path(tempfile.mkdtemp(prefix=".gen-", dir=directory))
    try:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": True})
        for f in fns.functions():
            cg.add(f)
        cg.generate(str(tmp_dir) + os.sep)
        for path in (source, header):
            atomic_write_bytes(path, (tmp_dir / path.name).read_bytes())
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    art.generate_seconds = time.perf_counter() - t0
    meta = {
        "hash": digest,
        "casadi": ca.__version__,
        "format": CODEGEN_FORMAT,
        "options": asdict(opts),
        "problem": problem.describe(),
        "functions": [f.name() for f in fns.functions()],
        "inputs": {"theta": f"{problem.n_modules} attachment angles, rad"},
        "outputs": [*SCALAR_OUTPUTS, "facet_distances", "ubar", "sigma"],
        "compiled": False,
        "generate_seconds": art.generate_seconds,
    }
    write_json_atomic(meta_path, meta)
    tmp_lib = directory / f".{library.name}.{os.getpid()}.tmp"
    cmd = [compiler, "-shared", "-fPIC", *opts.compiler_flags, "-o", str(tmp_lib), str(source), "-lm"]
    t1 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as exc:
        raise BackendError(f"cannot run the C compiler {compiler!r}: {exc}") from exc
    if proc.returncode != 0:
        tmp_lib.unlink(missing_ok=True)
        raise BackendError(
            f"compiling the generated cost failed ({' '.join(cmd)}):\n{proc.stderr.strip()[-2000:]}"
        )
    os.replace(tmp_lib, library)
    COMPILE_COUNT += 1
    art.compile_seconds = time.perf_counter() - t1
    meta.update({"compiled": True, "compiler": cmd, "compile_seconds": art.compile_seconds,
                 "library": library.name})
    write_json_atomic(meta_path, meta)
    return art
