"""``bench``'s ``compile_once`` rows: what compiling once per shape buys where work is bulk, as ratios in one run.

:func:`run_compile_once` measures, each row naming the path it used:

* ``first_command``: ``casadi-codesign optimize --payload panel-a --starts 16`` with an empty
  cache (the interpreted NLP while the library is built in the background) against the same
  command once that build is in place;
* ``mass_sweep``: 16 cases of ``ipopt-closed-form`` on panel-a at payload masses 0.8 … 1.4 kg
  from an empty cache (compiles counted) against 16 × one warm case;
* ``robust``: the issue's ``optimize --robust`` on panel-b (±20 % mass, 5 cm centre-of-mass
  radius, 4 starts, the default fixed gain) with ``ipopt-closed-form`` (empty cache: its build
  counted; again with it cached) against ``ipopt-closed-form-callback``, their worst-case
  margins and the path of the nominal optimum and of every exchange round (with the fixed
  gain the rounds run on the fixed-gain scenario rows' own library,
  :mod:`formulations.robust_fixed_generated`); under ``rescheduled`` the same with
  ``--gain rescheduled``, where every round runs on the generated library;
* ``size``: ``size --payload panel-a --max-modules 5 --target-margin 2.5`` with the default
  (``ipopt-closed-form``, empty cache; again with its libraries cached) against the callback
  formulation (the earlier default), and whether the two tables agree.

The goal ratios of ``robust`` and ``size`` are those with the generated libraries cached
(:data:`GOAL_RATIO`): a library is built once per shape (outline, module count, options) and
then serves every later command on that shape, which is what compiling once per shape is
for; the cost of a first use is the ``first_command`` row's.  The ratios with the builds
included are measured in the same run and named in the rows.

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

__all__ = ["GOAL_RATIO", "compile_once_targets", "run_compile_once"]

#: Which ratio of the ``robust`` and ``size`` rows is the goal's (module docstring).
GOAL_RATIO = "with the generated libraries cached"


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


def _robust_gain(tmp: Path, gain: str, build: bool) -> dict:
    """One gain of the ``robust`` row: generated (with its build when ``build``, then cached) and callback."""
    base = ["optimize", "--payload", "panel-b", "--robust", "--mass-range", "0.568,0.852", "--com-radius", "0.05"]
    base += ["--starts", "4", "--gain", gain, "--no-plot"]
    generated, callback = _generated_and_callback()
    cache = tmp / "robust"
    out: dict = {"gain": gain}
    if build:
        out["generated_seconds"], _ = _cli([*base, "--formulation", generated], cache, tmp / f"rb-{gain}.json", "wait")
    cb_s, cb = _cli([*base, "--formulation", callback], cache, tmp / f"rc-{gain}.json")
    warm_s, gen = _cli([*base, "--formulation", generated], cache, tmp / f"rw-{gain}.json", "wait")
    a, b = gen["robust"]["worst_margin"], cb["robust"]["worst_margin"]
    if build:
        out["speedup"] = cb_s / out["generated_seconds"]
    out.update(
        {
            "callback_seconds": cb_s,
            "generated_warm_seconds": warm_s,
            "speedup_warm": cb_s / warm_s,
            "generated_worst_margin": a,
            "callback_worst_margin": b,
            "worst_margin_relative_difference": abs(a - b) / abs(b),
            "generated_path": gen.get("path"),
            "nominal_path": gen["exchange"].get("nominal_path"),
            "round_paths": sorted({r.get("path") for r in gen["exchange"]["rounds"] if r.get("path")}),
            "callback_path": cb.get("path") or cb["exchange"].get("nominal_path"),
        }
    )
    return out


def _robust(tmp: Path) -> dict:
    """The default (fixed) gain with the build and cached, then the rescheduled gain (same library, cached)."""
    out = _robust_gain(tmp, "fixed", build=True)
    out["rescheduled"] = _robust_gain(tmp, "rescheduled", build=False)
    return out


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


def _x(value) -> str:
    return "?" if value is None else f"{value:.2f}x"


def _robust_text(robust: dict) -> str:
    rescheduled = robust.get("rescheduled") or {}
    return (
        "compile_once: robust optimize on panel-b (+-20 % mass, 5 cm, 4 starts, fixed gain: the default) with "
        f"ipopt-closed-form, {GOAL_RATIO}, at least 10x faster than ipopt-closed-form-callback, worst margin within "
        f"1e-6 (nominal optimum: {robust.get('nominal_path', '?')}, rounds: "
        f"{', '.join(robust.get('round_paths') or ['?'])}; with the build: {_x(robust.get('speedup'))}; "
        f"rescheduled gain, rounds {', '.join(rescheduled.get('round_paths') or ['?'])}: "
        f"{_x(rescheduled.get('speedup_warm'))})"
    )


def compile_once_targets(measured: dict | None) -> list[dict]:
    """The goal rows of the ``compile_once`` measurements (``value`` None when not measured).

    ``robust`` and ``size`` compare :data:`GOAL_RATIO` (``speedup_warm``); their ratios with
    the builds (``speedup``) are named in the row.
    """
    m = measured or {}
    first, sweep, robust, size = (m.get(k) or {} for k in ("first_command", "mass_sweep", "robust", "size"))
    robust_quality = None
    if robust:
        diffs = [robust["worst_margin_relative_difference"]]
        diffs += [(robust.get("rescheduled") or {}).get("worst_margin_relative_difference", 0.0)]
        robust_quality = max(diffs) <= 1e-6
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
            "target": _robust_text(robust),
            "value": robust.get("speedup_warm"),
            "threshold": 10.0,
            "quality_met": robust_quality,
        },
        {
            "target": f"compile_once: size panel-a, 5 modules, target 2.5 with {size.get('new_formulation', '?')}, "
            f"{GOAL_RATIO} (one per module count), at least 10x faster than with {_generated_and_callback()[1]}, "
            f"same table (with the builds: {_x(size.get('speedup'))})",
            "value": size.get("speedup_warm"),
            "threshold": 10.0,
            "quality_met": None if not size else size["same_table"],
        },
    ]
    for r in rows:
        if r.get("quality_met") is None:
            r.pop("quality_met", None)
    return rows
