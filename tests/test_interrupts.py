"""Ctrl-C and SIGTERM stop every command at once, and an interrupted study case is never recorded.

CasADi reports an interrupt raised inside a Python callback as a ``RuntimeError``: the
in-process tests raise the signal exactly there (inside :class:`CostCallback` and
:class:`SensitivityCallback` evaluations); the subprocess tests send it from outside
to the installed command.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from casadi_codesign import interrupts
from casadi_codesign.cli.main import main
from casadi_codesign.cost import callbacks, derivatives


def _signal_on_evaluation(monkeypatch, cls, method, k: int, sig=signal.SIGINT):
    """Make the ``k``-th call of ``cls.method`` raise ``sig`` in this process (inside the callback)."""
    real = getattr(cls, method)
    calls = {"n": 0}

    def wrapped(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == k:
            signal.raise_signal(sig)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(cls, method, wrapped)
    return calls


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_inside_a_cost_callback_stops_nelder_mead(monkeypatch, capsys, sig, status):
    calls = _signal_on_evaluation(monkeypatch, callbacks.CostCallback, "eval", 5, sig)
    rc = main(
        ["optimize", "--formulation", "nelder-mead", "--backend", "python", "--starts", "64", "--no-plot", "--quiet"]
    )
    err = capsys.readouterr().err
    assert rc == status, err
    assert err.strip().splitlines() == [f"casadi-codesign optimize: interrupted ({signal.Signals(sig).name})"]
    assert calls["n"] <= 6  # stopped at the next evaluation, not after 64 starts


def test_signal_inside_an_ipopt_callback_stops_the_search(monkeypatch, capsys):
    calls = _signal_on_evaluation(monkeypatch, derivatives.SensitivityEngine, "_compute", 3)
    rc = main(["optimize", "--formulation", "ipopt-closed-form-callback", "--starts", "6", "--no-plot", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 130, err
    assert err.strip().splitlines() == ["casadi-codesign optimize: interrupted (SIGINT)"]
    assert calls["n"] <= 4


def test_interrupted_study_case_is_not_recorded_as_failed(tmp_path, monkeypatch, capsys):
    study = tmp_path / "s.toml"
    study.write_text(
        '[study]\nname = "s"\nseed = 1\n[defaults]\nformulation = "nelder-mead"\nbackend = "python"\nstarts = 8\n'
        '[grid]\npayload = ["panel-a"]\nmodules = [3, 4]\n'
    )
    _signal_on_evaluation(monkeypatch, callbacks.CostCallback, "eval", 5)
    assert main(["study", "run", str(study), "--executor", "serial", "--quiet"]) == 130
    assert "interrupted (SIGINT)" in capsys.readouterr().err
    from casadi_codesign.study import load_results

    with load_results(tmp_path / "s.sqlite") as results:
        counts = results.counts()
    assert counts["failed"] == 0 and counts["pending"] == 2, counts


def test_run_case_reraises_a_wrapped_interrupt(monkeypatch):
    """A case whose search died of CasADi's RuntimeError after a stop signal is an interrupt, not a failure."""
    from casadi_codesign import formulations
    from casadi_codesign.study import execute

    def solve(*args, interrupted=True, **kwargs):
        if interrupted:
            interrupts._received = signal.SIGINT  # what the handler records before CasADi wraps the interrupt
        raise RuntimeError("Error in Function::call for 'codesign_cost' [CallbackInternal]: KeyboardInterrupt")

    monkeypatch.setattr(formulations, "solve", solve)
    monkeypatch.setattr(execute, "build_case_problem", lambda definition, payload: object())
    definition = {"formulation": "nelder-mead", "starts": 1, "seed": 0, "backend": "python", "options": {}}
    try:
        with pytest.raises(KeyboardInterrupt):
            execute.run_case({"key": "k", "definition": definition, "payload": None})
    finally:
        interrupts.clear()
    # Without a stop signal the same error is an ordinary failed case.
    definition["options"] = {"interrupted": False}
    record = execute.run_case({"key": "k", "definition": definition, "payload": None})
    assert record["status"] == "failed" and "RuntimeError" in record["error"]


def _command(*args):
    return [sys.executable, "-m", "casadi_codesign.console", *args]


def _started(proc, timeout: float = 60.0) -> None:
    """Wait until the command printed its first progress output on stderr (its search has started)."""
    os.set_blocking(proc.stderr.fileno(), False)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.stderr.read(1):
            return
        if proc.poll() is not None:
            pytest.fail(f"the command ended before it started its search: {proc.returncode}")
        time.sleep(0.02)
    pytest.fail("the command did not start its search")


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_the_installed_command_stops_within_a_second(tmp_path, sig, status):
    proc = subprocess.Popen(
        _command("optimize", "--formulation", "nelder-mead", "--backend", "python", "--starts", "64", "--no-plot"),
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    _started(proc)
    proc.send_signal(sig)
    t0 = time.monotonic()
    try:
        proc.wait(timeout=10)
    finally:
        proc.kill()
    waited = time.monotonic() - t0
    os.set_blocking(proc.stderr.fileno(), True)
    err = proc.stderr.read().decode()
    assert proc.returncode == status, err
    assert "Traceback" not in err and f"interrupted ({signal.Signals(sig).name})" in err.strip().splitlines()[-1]
    assert waited < 1.0, waited


def test_signal_while_the_package_loads_is_one_line(tmp_path):
    proc = subprocess.Popen(
        _command("evaluate", "--theta-deg", "45,135,225,315"),
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    text = err.decode()
    assert "Traceback" not in text
    if proc.returncode != 0:  # the command may have finished before the signal on a fast machine
        assert proc.returncode == 130 and len(text.strip().splitlines()) == 1, text


@pytest.mark.slow
@pytest.mark.parametrize("formulation", ["ipopt-closed-form-callback", "ipopt-kkt-callback", "ipopt-kkt"])
def test_ipopt_formulations_stop_within_a_second(tmp_path, formulation):
    proc = subprocess.Popen(
        _command("optimize", "--formulation", formulation, "--starts", "64", "--no-plot"),
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    _started(proc, timeout=600)
    time.sleep(2.0)
    proc.send_signal(signal.SIGINT)
    t0 = time.monotonic()
    try:
        proc.wait(timeout=30)
    finally:
        proc.kill()
    waited = time.monotonic() - t0
    os.set_blocking(proc.stderr.fileno(), True)
    err = proc.stderr.read().decode()
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert waited < 1.0, waited


def test_the_flag_does_not_outlive_the_command(monkeypatch, capsys, panel_problems):
    _signal_on_evaluation(monkeypatch, callbacks.CostCallback, "eval", 2)
    assert main(["optimize", "--formulation", "nelder-mead", "--backend", "python", "--no-plot", "--quiet"]) == 130
    assert interrupts.received() is None
    monkeypatch.undo()
    problem = panel_problems["panel-a"]
    cb = callbacks.CostCallback(problem)
    assert float(cb(problem.evenly_spaced())[0]) > 0  # the Python API evaluates again
