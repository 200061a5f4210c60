"""A first command that never waits for a compiler: the detached, locked, watchdogged background build."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from casadi_codesign import Problem, load_payload
from casadi_codesign.cli.main import main
from casadi_codesign.cost.codegen import CodegenOptions
from casadi_codesign.cost.codegen import background as bg
from casadi_codesign.formulations import nlp_library

OPTS = CodegenOptions(compiler_flags=("-O0",))


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path))
    monkeypatch.delenv("CASADI_CODESIGN_COMPILE", raising=False)
    return tmp_path


def _wait(digest: str, seconds: float = 240.0) -> None:
    t0 = time.monotonic()
    while bg.build_running(digest):
        assert time.monotonic() - t0 < seconds, "the background build did not finish"
        time.sleep(0.2)


def _stages(cache: Path) -> list[Path]:
    return [p for p in cache.rglob(".stage-*")]


def test_concurrent_first_uses_start_one_build_then_load_it(cache):
    problem = Problem(*load_payload("panel-c"))
    started, compiled = bg.STARTED, nlp_library.NLP_COMPILE_COUNT
    first = nlp_library.nlp_library(problem, options=OPTS, background=True)
    second = nlp_library.nlp_library(problem, options=OPTS, background=True)
    assert first["pending"] and first["background"]["started"] and first["library"] is None
    assert second["pending"] and not second["background"]["started"]
    assert "already being built by another process" in second["background"]["reason"]
    assert bg.STARTED == started + 1  # one build, whatever the number of callers
    _wait(first["hash"])
    assert "background build done" in Path(first["background"]["log"]).read_text()
    meta = nlp_library.nlp_library(problem, options=OPTS, background=True)
    assert meta["reused"] and meta["hash"] == first["hash"]
    assert nlp_library.NLP_COMPILE_COUNT == compiled  # this process compiled nothing
    assert not _stages(cache)


def test_sigterm_and_the_watchdog_leave_nothing_partial(cache, monkeypatch):
    problem = Problem(*load_payload("panel-a"))
    opts = CodegenOptions()  # -O1 for the NLP: seconds of compiling to interrupt
    info = nlp_library.nlp_library(problem, options=opts, background=True)
    assert info["background"]["started"]
    t0 = time.monotonic()
    while not _stages(cache):  # the build has reached its staging folder
        assert time.monotonic() - t0 < 120
        time.sleep(0.05)
    os.kill(info["background"]["pid"], signal.SIGTERM)
    _wait(info["hash"])
    assert not _stages(cache) and not list(cache.rglob("*.so"))
    assert "stopped by SIGTERM; nothing was installed" in Path(info["background"]["log"]).read_text()
    # The watchdog: a build that outlives its time stops itself, the same way.
    monkeypatch.setenv("CASADI_CODESIGN_BACKGROUND_TIMEOUT", "1.5")
    info = nlp_library.nlp_library(problem, options=opts, background=True)
    assert info["background"]["started"]
    _wait(info["hash"])
    assert "watchdog" in Path(info["background"]["log"]).read_text()
    assert not _stages(cache) and not list(cache.rglob("*.so"))


def test_optimize_runs_interpreted_and_says_a_build_is_under_way(cache, tmp_path, capsys):
    out = tmp_path / "d.json"
    assert main(["optimize", "--payload", "panel-c", "--starts", "2", "--no-plot", "--quiet", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "(interpreted CasADi)" in text and "a compiled version is being built in the background" in text
    d = json.loads(out.read_text())
    _wait(d["nlp_library"]["hash"] if d.get("nlp_library") else d["background_compile"]["log"].split("/")[-1][:-4])
    assert main(["optimize", "--payload", "panel-c", "--starts", "2", "--no-plot", "--quiet", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "(generated C)" in text and "background" not in text
    again = json.loads(out.read_text())
    assert again["margin"] == pytest.approx(d["margin"], rel=1e-9)


def test_bad_compile_mode_names_the_variable(monkeypatch):
    monkeypatch.setenv("CASADI_CODESIGN_COMPILE", "later")
    with pytest.raises(Exception, match="CASADI_CODESIGN_COMPILE must be one of wait, background"):
        bg.compile_mode()


def test_optimize_leaves_the_process_compile_mode_as_it_was(cache, tmp_path):
    assert bg.compile_mode() == "wait"
    assert main(["optimize", "--payload", "panel-c", "--starts", "1", "--no-plot", "--quiet"]) == 0
    assert bg.compile_mode() == "wait"  # the Python API still waits for its compiler afterwards


def test_wait_for_blocks_while_a_build_holds_the_lock_and_not_inside_the_build(cache):
    import fcntl
    import subprocess
    import sys

    digest = "ab" * 32
    assert bg.wait_for(digest) is False  # no lock file: nothing to wait for
    lock, _, _ = bg._paths(digest)
    lock.parent.mkdir(parents=True, exist_ok=True)
    lock.touch()
    assert bg.wait_for(digest) is False  # a lock file nobody holds (a finished build)
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl,sys,time;f=open(sys.argv[1]);fcntl.flock(f,fcntl.LOCK_EX);"
            "print('held',flush=True);time.sleep(1.5)",
            str(lock),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout.readline().strip() == "held"
    t0 = time.monotonic()
    assert bg.wait_for(digest) is True
    assert time.monotonic() - t0 > 0.5 and holder.wait(timeout=10) == 0
    fd = os.open(lock, os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)  # held here: a build process never waits for its own lock
    try:
        bg._in_build = True
        assert bg.wait_for(digest) is False
    finally:
        bg._in_build = False
        os.close(fd)


def test_sizing_builds_later_module_counts_ahead_and_their_search_waits_for_the_build(cache, monkeypatch, capsys):
    from casadi_codesign.formulations import DEFAULT, ipopt_symbolic
    from casadi_codesign.study import sizing

    # The default formulation's record starts the build; -O0 here to keep the test short.
    monkeypatch.setattr(ipopt_symbolic, "nlp_library", lambda p, **kw: nlp_library.nlp_library(p, options=OPTS, **kw))
    payload, _ = load_payload("panel-c")
    started, compiled = bg.STARTED, nlp_library.NLP_COMPILE_COUNT
    assert sizing._build_ahead(payload, [3], {}, "nelder-mead") == []  # no generated code: nothing to build
    assert sizing._build_ahead(payload, [3], {}, DEFAULT) == [3] and bg.STARTED == started + 1
    assert sizing._build_ahead(payload, [3], {}, DEFAULT) == []  # one build per shape, whatever the callers
    problem = Problem(payload, 3)
    meta = nlp_library.nlp_library(problem, options=OPTS)  # wait mode: the build under way, not a second compile
    assert meta["reused"] and nlp_library.NLP_COMPILE_COUNT == compiled
    # The build process starts Python and writes the graph before compiling: still under way at the call.
    assert "waiting for the build of this generated NLP already under way" in capsys.readouterr().err
    assert not bg.build_running(meta["hash"]) and Path(meta["library"]).exists()
    assert not _stages(cache)
