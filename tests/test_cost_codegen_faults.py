"""The generated-code cache under faults: corrupted, replaced or missing artefacts, kill -9 during a compile,
an invalid $CC, a cache variable pointing at a file.

One small library is compiled for the whole module (``built``); every fault case works on
a copy of its folder.  Corrupted files must never be loaded (``ctypes.CDLL`` is watched).
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import types
from pathlib import Path

import numpy as np
import pytest

from casadi_codesign import Problem, ThrustModule, load_payload
from casadi_codesign.cli import main
from casadi_codesign.cost import codegen
from casadi_codesign.cost.codegen import CacheIntegrityError, CodegenOptions, build, runtime
from casadi_codesign.cost.codegen.artifacts import record_artifacts, sha256_file
from casadi_codesign.errors import BackendError

FAST = CodegenOptions(compiler_flags=("-O0",))
LIB = "libcodesign_cost.so"


@pytest.fixture(scope="module")
def payload():
    return load_payload("panel-a")[0]


@pytest.fixture(scope="module")
def built(tmp_path_factory, payload):
    """``(problem, pristine folder)``: one compile shared by every fault case."""
    problem = Problem(payload, 2, clearance=0.0)
    folder = tmp_path_factory.mktemp("pristine") / "lib"
    art = codegen.generate_library(problem, out_dir=folder, options=FAST)
    assert art.verify() == ""
    return problem, folder


@pytest.fixture
def copy(built, tmp_path):
    problem, folder = built
    dst = tmp_path / "lib"
    shutil.copytree(folder, dst)
    return problem, dst


@pytest.fixture
def dlopen_calls(monkeypatch):
    """Paths passed to ``ctypes.CDLL`` during the test (the real loader still runs)."""
    calls = []
    real = ctypes.CDLL

    def spy(name, *a, **k):
        calls.append(str(name))
        return real(name, *a, **k)

    monkeypatch.setattr(ctypes, "CDLL", spy)
    return calls


def _cached_artifact(problem, folder):
    """The artifact record for ``folder`` without building (what generate_library checks)."""
    opts = FAST.resolve(problem)
    digest = codegen.library_hash(problem, opts)
    return codegen.CodegenArtifact(
        folder,
        folder / "codesign_cost.c",
        folder / "codesign_cost.h",
        folder / LIB,
        folder / "metadata.json",
        digest,
        opts,
        reused=True,
    )


def _truncate(folder):
    p = folder / LIB
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


def _zero_block(folder):
    p = folder / LIB
    data = bytearray(p.read_bytes())
    start = len(data) // 3
    data[start : start + 4096] = bytes(4096)
    p.write_bytes(bytes(data))


def _zero_bytes(folder):
    (folder / LIB).write_bytes(b"")


def _garbage(folder):
    (folder / LIB).write_bytes(np.random.default_rng(0).bytes(20_000))


def _garbage_metadata(folder):
    (folder / "metadata.json").write_text("{ not json")


def _metadata_without_hashes(folder):
    meta = json.loads((folder / "metadata.json").read_text())
    meta.pop("artifacts")
    (folder / "metadata.json").write_text(json.dumps(meta))


def _missing_header(folder):
    (folder / "codesign_cost.h").unlink()


def _edited_source(folder):
    p = folder / "codesign_cost.c"
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0x01  # one bit, same size
    p.write_bytes(bytes(data))


FAULTS = {
    "truncated library": (_truncate, "bytes"),
    "zeroed block in the library": (_zero_block, "SHA-256"),
    "zero-byte library": (_zero_bytes, "0 bytes"),
    "garbage library": (_garbage, "bytes"),
    "garbage metadata": (_garbage_metadata, "unreadable"),
    "metadata without hashes": (_metadata_without_hashes, "no artefact hashes"),
    "missing header": (_missing_header, "missing"),
    "edited source": (_edited_source, "SHA-256"),
}


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_corrupted_cache_is_detected_before_loading(copy, dlopen_calls, fault):
    problem, folder = copy
    corrupt, reason = FAULTS[fault]
    corrupt(folder)
    art = _cached_artifact(problem, folder)
    assert reason in art.verify()
    with pytest.raises(CacheIntegrityError, match="failed verification"):
        art.load_direct()
    with pytest.raises(CacheIntegrityError, match="failed verification"):
        art.load()
    assert dlopen_calls == []  # never loaded


def test_library_of_another_problem_with_matching_hashes_is_caught_after_loading(copy, payload, dlopen_calls):
    """The library's own problem hash catches a file whose metadata was made to match."""
    problem, folder = copy
    other = Problem(payload, 2, ThrustModule(rod_length=0.3), clearance=0.0)  # another shape
    art = _cached_artifact(other, folder)
    meta = json.loads((folder / "metadata.json").read_text())
    meta["hash"] = art.hash
    (folder / "metadata.json").write_text(json.dumps(record_artifacts(meta, folder, [LIB])))
    assert art.verify() == ""  # the files themselves check out ...
    with pytest.raises(CacheIntegrityError, match="generated for another problem"):
        art.load_direct()  # ... but the loaded library reports the problem it was built for
    (loaded,) = dlopen_calls  # a private link of the verified file, removed right after loading
    assert Path(loaded).parent == folder and Path(loaded).name.startswith(".load-") and not Path(loaded).exists()


def test_folder_of_another_problem_is_refused_before_loading(copy, payload, dlopen_calls):
    _, folder = copy  # holds the build of the 1.02 kg panel, metadata included
    # The heavier panel is the same shape, so the same library; longer rods are another shape.
    assert _cached_artifact(Problem(payload.with_mass(1.3), 2, clearance=0.0), folder).verify() == ""
    art = _cached_artifact(Problem(payload, 2, ThrustModule(rod_length=0.3), clearance=0.0), folder)
    assert "belongs to another problem" in art.verify()
    with pytest.raises(CacheIntegrityError, match="another problem"):
        art.load_direct()
    assert dlopen_calls == []


def test_library_of_another_problem_under_this_key_is_rebuilt_once(copy, payload, recwarn):
    """Problem A's library, with metadata made to match problem B: loaded, caught, rebuilt, said so, correct.

    It was loaded once in this process, so this also checks that the rebuilt file at
    the same path is really loaded (not the handle of the first one).
    """
    _, folder = copy  # holds the library of the panel with the default rods
    # Another shape (longer rods; a new mass alone is the same library):
    heavier = Problem(payload.with_mass(1.3), 2, ThrustModule(rod_length=0.3), clearance=0.0)
    meta = json.loads((folder / "metadata.json").read_text())
    meta["hash"] = _cached_artifact(heavier, folder).hash
    (folder / "metadata.json").write_text(json.dumps(meta))
    count = build.COMPILE_COUNT
    with pytest.warns(RuntimeWarning, match="rebuilding the generated cost.*generated for another problem"):
        art, (cost, _, _) = codegen.load_verified(heavier, out_dir=folder, options=FAST)
    assert build.COMPILE_COUNT == count + 1
    assert "another problem" in art.rebuilt and art.to_dict()["rebuilt"] == art.rebuilt
    cc = codegen.CompiledCost(heavier, cost, None, art.options, "c", artifact=art)
    theta = np.array([0.4, 3.5])
    ref = heavier.evaluate(theta).margin_closed_form
    assert abs(cc.evaluate(theta).margin - ref) <= 1e-9 * abs(ref)
    meta = json.loads((folder / "metadata.json").read_text())
    assert meta["artifacts"][LIB]["sha256"] == sha256_file(folder / LIB)
    # Now it verifies: the next load reuses it without compiling.
    again, _ = codegen.load_verified(heavier, out_dir=folder, options=FAST)
    assert again.reused and build.COMPILE_COUNT == count + 1
    assert not [p for p in folder.iterdir() if p.name.startswith(".")]  # no staging leftovers


@pytest.mark.slow
def test_cli_evaluate_with_corrupted_c_backend_rebuilds_and_says_so(built, tmp_path, monkeypatch, capsys):
    """Through the CLI (one more compile; the default run covers the rebuild through the API)."""
    problem, folder = built
    monkeypatch.setattr(runtime, "DEFAULT_OPTIONS", FAST)
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path / "cache"))
    key = tmp_path / "cache" / codegen.library_hash(problem, FAST.resolve(problem))[:16]
    shutil.copytree(folder, key)
    _truncate(key)
    theta = "0.4,3.5"
    with pytest.warns(RuntimeWarning, match="rebuilding the generated cost.*bytes"):
        assert main(["evaluate", "--modules", "2", "--clearance", "0", "--theta", theta, "--backend", "c"]) == 0
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    margin_c = float(next(line for line in out.out.splitlines() if "margin (c)" in line).split()[2])
    ref = problem.evaluate([0.4, 3.5]).margin_closed_form
    assert abs(margin_c - ref) <= 1e-5 * abs(ref)  # printed with 6 decimals


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(t) for t in text]
    return out


def _group_members(pgid: int) -> list[int]:
    members = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == pgid and fields[0] != "Z":
                members.append(int(d.name))
    return members


def _kill_parent_during_compile(script: str, folder: Path) -> None:
    """Run ``script`` (which compiles into ``folder``), kill -9 it mid-compile, check what is left."""
    proc = subprocess.Popen([sys.executable, "-c", script])
    compiler = None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and compiler is None:
        time.sleep(0.05)
        for watchdog in _children(proc.pid):
            try:
                grand = _children(watchdog)
            except OSError:
                continue
            if grand:
                compiler = grand[0]
        assert proc.poll() is None, "the build finished before the compiler was seen"
    assert compiler is not None
    stages = [p for p in folder.iterdir() if p.name.startswith(".stage-")]
    assert stages
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and (_group_members(compiler) or any(s.exists() for s in stages)):
        time.sleep(0.05)
    assert _group_members(compiler) == []  # the compiler and everything it started: gone
    assert not any(s.exists() for s in stages)  # the staging folder with the temporary files: removed
    assert not (folder / LIB).exists()


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc to find the compiler")
def test_kill_9_during_a_compile_kills_the_compiler_group_and_removes_the_stage(tmp_path):
    """A stand-in compiler (a shell with a child, writing a temporary file) under the real watchdog."""
    folder = tmp_path / "k"
    script = textwrap.dedent(f"""
        from pathlib import Path
        from casadi_codesign.cost.codegen.artifacts import make_stage, run_compiler
        stage = make_stage(Path({str(folder)!r}))
        run_compiler(["sh", "-c", 'echo tmp > "$TMPDIR/cc1.s"; sleep 60 & sleep 60; wait'], stage)
    """)
    _kill_parent_during_compile(script, folder)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc to find the compiler")
def test_kill_9_during_a_real_compile_leaves_no_compiler_and_no_files(tmp_path):
    folder = tmp_path / "k"
    script = textwrap.dedent(f"""
        from casadi_codesign import Problem, load_payload
        from casadi_codesign.cost import codegen
        from casadi_codesign.cost.codegen import CodegenOptions
        p = Problem(load_payload("panel-a")[0], 2, clearance=0.0)
        codegen.generate_library(p, out_dir={str(folder)!r}, options=CodegenOptions(compiler_flags=("-O0",)))
    """)
    _kill_parent_during_compile(script, folder)


def test_invalid_cc_is_an_error_naming_the_variable(monkeypatch, built, tmp_path):
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    with pytest.raises(BackendError, match="environment variable CC.*no-such-compiler-xyz"):
        codegen.find_compiler()
    problem, _ = built
    with pytest.raises(BackendError, match="CC"):
        codegen.generate_library(problem, out_dir=tmp_path / "x", options=FAST)
    assert not (tmp_path / "x" / LIB).exists()


def test_cache_variable_pointing_at_a_file_is_an_error_naming_it(monkeypatch, tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    for value in (f, f / "sub"):
        monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(value))
        with pytest.raises(BackendError, match="CASADI_CODESIGN_CACHE.*is a file"):
            codegen.cache_root()
    assert main(["codegen", "--modules", "2"]) == 2
    err = capsys.readouterr().err
    assert "CASADI_CODESIGN_CACHE" in err and "Traceback" not in err


def test_stale_staging_folders_of_dead_processes_are_removed(tmp_path):
    from casadi_codesign.cost.codegen.artifacts import make_stage

    folder = tmp_path / "s"
    folder.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = folder / f".stage-{dead.pid}-abc"
    stale.mkdir()
    (stale / "ccXYZ.s").write_text("tmp")
    (stale / "owner.lock").write_text("")  # nobody holds it: its builder is gone
    old = folder / ".stage-1-old"  # of an older version (no lock file), long abandoned
    old.mkdir()
    os.utime(old, (time.time() - 3600, time.time() - 3600))
    mine = make_stage(folder)
    assert not stale.exists() and not old.exists() and mine.exists() and str(os.getpid()) in mine.name


def test_a_stage_locked_by_a_builder_in_another_pid_namespace_is_kept(tmp_path):
    """The process id in a stage's name means nothing across PID namespaces or hosts: its lock decides."""
    from casadi_codesign.cost.codegen.artifacts import make_stage, remove_stage, remove_stale_stages

    folder = tmp_path / "s"
    folder.mkdir()
    foreign = folder / ".stage-999999999-ns"  # no such process here, but a live builder elsewhere
    foreign.mkdir()
    (foreign / "owner.lock").write_text("")
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl, sys, time; f = open(sys.argv[1], 'r+'); "
            "fcntl.flock(f, fcntl.LOCK_EX); print('locked', flush=True); time.sleep(60)",
            str(foreign / "owner.lock"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert remove_stale_stages(folder) == []
        mine = make_stage(folder)
        assert foreign.exists() and (foreign / "owner.lock").exists()
    finally:
        holder.kill()
        holder.wait()
    assert remove_stale_stages(folder) == [foreign]  # the builder is gone: its lock is free
    assert mine.exists()
    remove_stage(mine)
    assert not mine.exists()


def test_a_complete_read_only_cache_serves_the_c_backend(copy, monkeypatch):
    """Nothing is written next to a verified library: a read-only cache loads from a private copy elsewhere."""
    import errno

    problem, folder = copy

    def refuse(real):
        def wrapped(src, dst, *a, **k):
            if Path(dst).parent == folder:
                raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(dst))
            return real(src, dst, *a, **k)

        return wrapped

    monkeypatch.setattr(os, "link", refuse(os.link))
    monkeypatch.setattr(shutil, "copyfile", refuse(shutil.copyfile))
    art, (cost, _, _) = codegen.load_verified(problem, out_dir=folder, options=FAST)
    assert art.reused and cost is not None
    assert sorted(p.name for p in folder.iterdir() if p.name.startswith(".")) == []


def test_a_full_cache_disk_is_said_first_and_where(built, tmp_path, monkeypatch):
    """A truncated source makes the compiler report syntax errors: the message says the disk is full instead."""
    from casadi_codesign.cost.codegen import artifacts, build
    from casadi_codesign.cost.codegen.artifacts import CompilerRun

    problem, _ = built
    out = tmp_path / "full"
    monkeypatch.setattr(build, "run_compiler", lambda cmd, stage: CompilerRun(1, "", "x.c:9: error: expected ';'"))
    monkeypatch.setattr(
        artifacts.shutil, "disk_usage", lambda path: types.SimpleNamespace(total=10**9, used=10**9, free=0)
    )
    with pytest.raises(BackendError) as info:
        codegen.generate_library(problem, out_dir=out, options=FAST)
    text = str(info.value)
    assert len(text.splitlines()) == 1 and "is full" in text and str(out) in text and "CASADI_CODESIGN_CACHE" in text
    assert [p for p in out.iterdir() if p.name.startswith(".stage-")] == []


def test_sigterm_during_code_generation_leaves_no_stage(tmp_path):
    folder, cache = tmp_path / "gen", tmp_path / "cache"
    # codegen --out compiles into the cache first (then copies): the staging folder is the cache's.
    proc = subprocess.Popen(
        [sys.executable, "-m", "casadi_codesign.console", "codegen", "--modules", "2", "--out", str(folder)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "CASADI_CODESIGN_CACHE": str(cache)},
    )
    line = proc.stderr.readline()  # "compiling the generated cost ...": generation starts now
    assert "compiling the generated cost" in line, line

    def stages():
        return [p for d in (folder, cache) if d.is_dir() for p in d.rglob(".stage-*")]

    deadline = time.monotonic() + 60
    while not stages() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert stages(), "no staging folder was seen before the build ended"
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=60)
    assert proc.returncode == 143
    assert stages() == []


def test_a_crash_in_native_code_under_the_cli_is_not_silent():
    """A segmentation fault inside a command (as from broken native code) is reported on stderr."""
    code = textwrap.dedent("""
        import os, signal
        import casadi_codesign.cost.problem as pipeline
        def crash(self, *a, **k):
            os.kill(os.getpid(), signal.SIGSEGV)
        pipeline.Problem.evaluate = crash
        from casadi_codesign.cli import main
        main(["evaluate", "--theta", "0,1,2,3"])
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == -signal.SIGSEGV
    assert "Segmentation fault" in r.stderr and "cmd_evaluate" in r.stderr


def test_stale_cleanup_never_touches_files_of_live_processes(tmp_path):
    from casadi_codesign.cost.codegen.artifacts import remove_stale_stages

    folder = tmp_path / "s"
    folder.mkdir()
    keep = [folder / ".metadata.json.k3j2h1.tmp", folder / f".stage-{os.getpid()}-x", folder / "metadata.json"]
    keep[0].write_text("{}")
    keep[1].mkdir()
    keep[2].write_text("{}")
    old = folder / ".libcodesign_cost.so.999999999.tmp"
    old.write_bytes(b"x")
    assert remove_stale_stages(folder) == [old]
    assert all(p.exists() for p in keep)
