"""``bench``'s ``compile_once`` rows: what compiling once per shape buys where work is bulk, as ratios in one run.

:func:`run_compile_once` measures, each row naming the path it used:

* ``first_command``: ``casadi-codesign optimize --payload panel-a --starts 16`` with an empty
  cache (the interpreted NLP while the library is built in the background) against the same
  command once that build is in place;
* ``mass_sweep``: 16 cases of ``ipopt-closed-form`` on panel-a at payload masses 0.8 … 1.4 kg
  from an empty cache (compiles counted) against 16 × one warm case;
* ``robust``: ``optimize --robust`` on panel-b (±20 % mass, 5 cm centre-of-mass radius,
  4 starts, rescheduled gain) with ``ipopt-closed-form`` (generated path, empty cache: its
  build counted; again with it cached) against ``ipopt-closed-form-callback``, and their
  worst-case margins;
* ``size``: ``size --payload panel-a --max-modules 5 --target-margin 2.5`` with the default
  (``ipopt-closed-form``, empty cache; again with its libraries cached) against the callback
  formulation (the earlier default), and whether the two tables agree.

Commands run as subprocesses with a fresh ``$CASADI_CODESIGN_CACHE`` each, so nothing is
shared with the caller's cache; nothing is asserted (:mod:`casadi_codesign.bench_report`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["compile_once_targets", "run_compile_once"]


#: Payload masses of the mass sweep (kg), 16 cases.
def _generated_and_callback() -> tuple[str, str]:
    """The default formulation (compiled once per shape) and its callback twin, from the records."""
    from .formulations import DEFAULT, get

    return DEFAULT, get(DEFAULT).twin


SWEEP_MASSES = tuple(0.8 + 0.04 * k for k in range(16))


def _cli(args: list[str], cache: Path, json_path: Path | None = None, mode: str | None = None) -> tuple[float, dict]:
    """Run ``casadi-codesign ARGS`` with ``cache``; ``(wall seconds, its --json record or {})``."""
    env = {**os.environ, "CASADI_CODESIGN_CACHE": str(cache)}
    env.pop("CASADI_CODESIGN_COMPILE", None)
    if mode is not None:
        env["CASADI_CODESIGN_COMPILE"] = mode
    cmd = [sys.executable, "-m", "casadi_codesign.cli", *args, "--quiet"]
    if json_path is not None:
        cmd += ["--json", str(json_path)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return seconds, (json.loads(json_path.read_text()) if json_path is not None else {})


def _wait_for_background(cache: Path, seconds: float = 900.0) -> None:
    import fcntl

    t0 = time.monotonic()
    for lock in (cache / "background").glob("*.lock"):
        fd = os.open(lock, os.O_RDWR)
        try:
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() - t0 > seconds:
                        return
                    time.sleep(0.2)
        finally:
            os.close(fd)


def _first_command(tmp: Path) -> dict:
    cache = tmp / "first"
    args = ["optimize", "--payload", "panel-a", "--starts", "16", "--no-plot"]
    first, d1 = _cli(args, cache, tmp / "first.json")
    _wait_for_background(cache)
    warm, d2 = _cli(args, cache, tmp / "warm.json")
    return {
        "first_seconds": first,
        "warm_seconds": warm,
        "ratio": first / warm,
        "first_path": d1.get("path"),
        "warm_path": d2.get("path"),
        "background_started": bool((d1.get("background_compile") or {}).get("started")),
        "same_margin": abs(d1["margin"] - d2["margin"]) <= 1e-9 * abs(d2["margin"]),
    }


def _mass_sweep(tmp: Path) -> dict:
    """In this process, the cache pointed at a fresh folder for the duration."""
    from . import formulations
    from .cost.problem import Problem
    from .formulations import nlp_library
    from .payload.loading import load_payload

    old = os.environ.get("CASADI_CODESIGN_CACHE")
    os.environ["CASADI_CODESIGN_CACHE"] = str(tmp / "sweep")
    try:
        payload, n = load_payload("panel-a")
        compiles = nlp_library.NLP_COMPILE_COUNT
        t0 = time.perf_counter()
        paths = set()
        for mass in SWEEP_MASSES:
            d = formulations.solve(Problem(payload.with_mass(mass), n), _generated_and_callback()[0])
            paths.add(d.extras.get("path"))
        total = time.perf_counter() - t0
        compiles = nlp_library.NLP_COMPILE_COUNT - compiles
        t1 = time.perf_counter()
        formulations.solve(Problem(payload.with_mass(SWEEP_MASSES[7]), n), _generated_and_callback()[0])
        warm = time.perf_counter() - t1
    finally:
        if old is None:
            os.environ.pop("CASADI_CODESIGN_CACHE", None)
        else:
            os.environ["CASADI_CODESIGN_CACHE"] = old
    return {
        "cases": len(SWEEP_MASSES),
        "compiles": compiles,
        "total_seconds": total,
        "warm_case_seconds": warm,
        "ratio": total / (len(SWEEP_MASSES) * warm),
        "paths": sorted(p for p in paths if p),
    }


def _robust(tmp: Path) -> dict:
    base = ["optimize", "--payload", "panel-b", "--robust", "--mass-range", "0.568,0.852", "--com-radius", "0.05"]
    base += ["--starts", "4", "--gain", "rescheduled", "--no-plot"]
    generated, callback = _generated_and_callback()
    gen_s, gen = _cli([*base, "--formulation", generated], tmp / "robust", tmp / "robust-gen.json", "wait")
    cb_s, cb = _cli([*base, "--formulation", callback], tmp / "robust", tmp / "robust-cb.json")
    warm_s, _ = _cli([*base, "--formulation", generated], tmp / "robust", tmp / "robust-warm.json", "wait")
    a, b = gen["robust"]["worst_margin"], cb["robust"]["worst_margin"]
    return {
        "generated_seconds": gen_s,
        "callback_seconds": cb_s,
        "speedup": cb_s / gen_s,
        "generated_warm_seconds": warm_s,
        "speedup_warm": cb_s / warm_s,
        "generated_worst_margin": a,
        "callback_worst_margin": b,
        "worst_margin_relative_difference": abs(a - b) / abs(b),
        "generated_path": gen.get("path"),
        "callback_path": cb.get("path"),
        "gain": "rescheduled",
    }


def _size(tmp: Path) -> dict:
    args = ["size", "--payload", "panel-a", "--max-modules", "5", "--target-margin", "2.5", "--no-plot"]
    new_s, new = _cli(args, tmp / "size", tmp / "size-new.json", "wait")
    old_s, old = _cli([*args, "--formulation", _generated_and_callback()[1]], tmp / "size-old", tmp / "size-old.json")
    warm_s, _ = _cli(args, tmp / "size", tmp / "size-warm.json", "wait")

    def table(d):
        return [
            tuple(None if r.get(k) is None else round(r[k], 3) for k in ("margin", "max_mass", "hover_limit_mass"))
            for r in d["rows"]
        ]

    return {
        "new_seconds": new_s,
        "old_seconds": old_s,
        "speedup": old_s / new_s,
        "new_warm_seconds": warm_s,
        "speedup_warm": old_s / warm_s,
        "new_formulation": new.get("formulation"),
        "old_formulation": old.get("formulation"),
        "same_table": table(new) == table(old),
        "table": table(new),
    }


def run_compile_once(progress=None) -> dict:
    """Measure the four ``compile_once`` rows (module docstring); ``progress(text)`` names each."""
    out = {}
    with tempfile.TemporaryDirectory(prefix="cc-compile-once-") as folder:
        tmp = Path(folder)
        for name, fn in (("first_command", _first_command), ("mass_sweep", _mass_sweep), ("robust", _robust)):
            if progress is not None:
                progress(f"compile_once {name}")
            out[name] = fn(tmp)
        if progress is not None:
            progress("compile_once size")
        out["size"] = _size(tmp)
    return out


def compile_once_targets(measured: dict | None) -> list[dict]:
    """The goal rows of the ``compile_once`` measurements (``value`` None when not measured)."""
    m = measured or {}
    first, sweep, robust, size = (m.get(k) or {} for k in ("first_command", "mass_sweep", "robust", "size"))
    rows = [
        {
            "target": "compile_once: first optimize on panel-a with an empty cache within 2.5x of the warm one "
            f"(first: {first.get('first_path', '?')}, warm: {first.get('warm_path', '?')})",
            "value": first.get("ratio"),
            "threshold": 2.5,
            "below_or_equal": True,
        },
        {
            "target": "compile_once: 16-case mass sweep on panel-a with ipopt-closed-form within 3x of 16 warm "
            f"cases, at most one compile (compiles: {sweep.get('compiles', '?')})",
            "value": sweep.get("ratio"),
            "threshold": 3.0,
            "below_or_equal": True,
            "quality_met": None if not sweep else sweep["compiles"] <= 1,
        },
        {
            "target": "compile_once: robust optimize on panel-b (rescheduled gain) with ipopt-closed-form "
            "at least 10x faster than ipopt-closed-form-callback, worst margin within 1e-6 "
            f"(path: {robust.get('generated_path', '?')})",
            "value": robust.get("speedup"),
            "threshold": 10.0,
            "quality_met": None if not robust else robust["worst_margin_relative_difference"] <= 1e-6,
        },
        {
            "target": "compile_once: size panel-a, 5 modules, target 2.5 at least 10x faster than with "
            f"{_generated_and_callback()[1]}, same table ({size.get('new_formulation', '?')}, empty cache)",
            "value": size.get("speedup"),
            "threshold": 10.0,
            "quality_met": None if not size else size["same_table"],
        },
    ]
    for r in rows:
        if r.get("quality_met") is None:
            r.pop("quality_met", None)
    return rows
