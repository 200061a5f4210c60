"""Performance suite: time per cost evaluation per backend and N, and whole optimizations.

Run by ``casadi-codesign bench [--quick] [--json PATH] [--out DIR]`` (or
``benchmarks/run_benchmarks.py``).  Every number of one report is measured in one run
on one machine, and ratios are taken against the paper's literal QP backend of that
run.  Nothing here is asserted in tests: the package's performance goals are evaluated
and reported as met or not.

The evaluation problems are ``panel-a`` with N modules and clearance 0 (64 modules do
not fit around the panel at the default clearance, and the cost does not depend on the
clearance); layouts are the evenly spaced one plus seeded perturbations.
"""

from __future__ import annotations

import math
import platform
import time

import numpy as np

from . import scaling_study
from .bench_report import evaluate_targets
from .cost.backends import backend_names, get_backend
from .errors import CodesignError
from .scaling_study import (  # noqa: F401  (re-exported: benchmark.run_scaling etc.)
    QUICK_SCALING_NS,
    SCALING_BASELINE_LAYOUTS,
    SCALING_NLP_O0_FROM,
    SCALING_NS,
    SCALING_STARTS,
    SCALING_TARGET_SECONDS,
    fmt_seconds,
    merge_scaling,
    random_buildable_layouts,
    rebaseline_scaling,
    run_scaling,
    scaling_markdown,
    scaling_payload,
    scaling_target,
)

__all__ = ["run_benchmark", "run_scaling", "bench_backends", "FULL_NS", "QUICK_NS", "BACKENDS", "SCALING_NS"]

FULL_NS = (2, 3, 4, 8, 16, 32, 64)
QUICK_NS = (2, 4, 16, 64)
#: Backends timed by default: every registered cost backend.
BACKENDS = tuple(backend_names())


def __getattr__(name: str):
    # SCALING_FORMULATIONS and SCALING_CAPS come from the formulations' records on first use.
    if name in ("SCALING_FORMULATIONS", "SCALING_CAPS", "QUICK_SCALING_CAPS"):
        return getattr(scaling_study, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _layouts(problem, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    base = problem.evenly_spaced()
    return [base] + [base + rng.normal(0.0, 0.15, base.size) for _ in range(count - 1)]


def _time_backend(problem, backend: str, layouts, min_seconds: float, max_repeats: int) -> tuple[float, int]:
    """Seconds per ``problem.cost`` call: the best pass over ``layouts`` (like ``timeit``).

    Passes repeat until ``min_seconds`` have been spent (at least one pass), so short
    evaluations are timed over many passes and a busy machine disturbs the minimum least.
    """
    for th in layouts:  # warm-up (and lazy builds) outside the timing
        problem.cost(th, backend)
    best, calls, spent, reps = math.inf, 0, 0.0, 0
    while reps < max_repeats and (reps == 0 or spent < min_seconds):
        t0 = time.perf_counter()
        for th in layouts:
            problem.cost(th, backend)
        dt = time.perf_counter() - t0
        best = min(best, dt / len(layouts))
        spent += dt
        calls += len(layouts)
        reps += 1
    return best, calls


def _check_agreement(problem, layouts, backends) -> dict:
    """Largest relative margin / J* difference of each backend against ``python``."""
    ref = [problem.cost(th, "python") for th in layouts]
    out = {}
    for b in backends:
        if b == "python":
            continue
        vals = [problem.cost(th, b) for th in layouts]
        out[b] = {
            "margin": max(abs(v[0] - r[0]) / max(abs(r[0]), 1e-300) for v, r in zip(vals, ref)),
            "h2_cost": max(abs(v[1] - r[1]) / abs(r[1]) for v, r in zip(vals, ref)),
        }
    return out


def run_benchmark(
    quick: bool = False,
    ns=None,
    backends=BACKENDS,
    optimization: bool = True,
    seed: int = 0,
    progress: bool = True,
    payload: str = "panel-a",
    scaling: bool | None = None,
    compile_once: bool | None = None,
) -> dict:
    """Measure and return the report (JSON-ready dict; see module docstring).

    Parameters
    ----------
    quick : bool
        Fewer N values (:data:`QUICK_NS`), the QP backend only up to N = 8, shorter
        timing windows, and only the C backend for the optimization (about a minute).
    ns : sequence of int, optional
        Module counts (default :data:`FULL_NS` or :data:`QUICK_NS`).
    backends : sequence of str
        Backends to time (subset of :data:`BACKENDS`).
    optimization : bool
        Also run the whole optimizations (``panel-a``, 16 Nelder–Mead starts).
    scaling : bool, optional
        Also run the scaling study (:func:`run_scaling`: every formulation at N = 4 … 64,
        or up to 16 with ``quick``, on the platform); default: as ``optimization``.
    compile_once : bool, optional
        Also measure the ``compile_once`` rows (:mod:`casadi_codesign.bench_compile_once`: first
        command, mass sweep, robust design, sizing; several minutes); default: ``optimization``
        and not ``quick``.
    """
    from . import formulations
    from .cost.codegen import runtime as codegen
    from .cost.problem import Problem
    from .payload.loading import load_payload

    for b in backends:
        get_backend(b)
    ns = tuple(ns or (QUICK_NS if quick else FULL_NS))
    rng = np.random.default_rng(seed)
    pay, default_n = load_payload(payload)
    n_layouts = 4 if quick else 8
    min_seconds = 0.3 if quick else 1.0
    max_repeats = 100_000  # time-bound: passes repeat until min_seconds have been spent
    qp_max_n = 8 if quick else max(ns)

    report: dict = {
        "machine": {
            "python": platform.python_version(),
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
        },
        "quick": quick,
        "payload": payload,
        "ns": list(ns),
        "backends": list(backends),
        "evaluation": {b: {} for b in backends},
        "evaluations_timed": {b: {} for b in backends},
        "build": {},
        "agreement": {},
        "optimization": [],
    }
    tasks = [(n, b) for n in ns for b in backends]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks) + (1 if optimization else 0), desc="bench", unit="case", leave=False, disable=None)
    for n in ns:
        problem = Problem(pay, n, clearance=0.0)
        layouts = _layouts(problem, n_layouts, rng)
        if "c" in backends:
            t0 = time.perf_counter()
            cc = codegen.compiled_cost(problem, "c")
            art = cc.artifact
            report["build"][str(n)] = {
                "seconds": time.perf_counter() - t0,
                "reused": art.reused,
                "generate_seconds": art.generate_seconds,
                "compile_seconds": art.compile_seconds,
                "riccati_iterations": art.options.riccati_iterations,
                "lyapunov_iterations": art.options.lyapunov_iterations,
                "shift": art.options.shift,
            }
        for b in backends:
            if bar is not None:
                bar.set_postfix_str(f"N={n} {b}")
            if b == "qp" and n > qp_max_n:
                if bar is not None:
                    bar.update()
                continue
            reps = 1 if b == "qp" else max_repeats
            lay = layouts[:2] if b == "qp" and n > 8 else layouts
            sec, calls = _time_backend(problem, b, lay, 0.0 if b == "qp" else min_seconds, reps)
            report["evaluation"][b][str(n)] = sec
            report["evaluations_timed"][b][str(n)] = calls
            if bar is not None:
                bar.update()
        report["agreement"][str(n)] = _check_agreement(problem, layouts[:3], [b for b in backends if b != "qp"])
    report["ratios_vs_qp"] = _ratios(report["evaluation"], "qp")
    report["ratios_vs_python"] = _ratios(report["evaluation"], "python")

    if optimization:
        payload_opt, n_opt = load_payload("panel-a")
        problem = Problem(payload_opt, n_opt)
        opt_backends = [b for b in (("c",) if quick else ("c", "casadi", "python")) if b in backends]
        report["optimization_reference"] = _scipy_evaluation_seconds(problem)
        for spec in formulations.specs():
            if quick and spec.slow_in_bench:
                continue
            for b in bench_backends(spec, opt_backends):
                if bar is not None:
                    bar.set_postfix_str(f"{spec.name} {b}")
                report["optimization"].append(_optimize_row(problem, spec.name, b, seed))
                for variant in spec.bench_variants:
                    report["optimization"].append(_optimize_row(problem, spec.name, b, seed, **variant))
        if bar is not None:
            bar.update()
    if "c" in backends:
        report["batch"] = _batch_throughput(Problem(*load_payload("panel-a")), 500 if quick else 2000, rng)
    if scaling is None:
        scaling = optimization
    if scaling:

        def say(text):
            if bar is not None:
                bar.set_postfix_str(text)

        report["scaling"] = run_scaling(quick=quick, seed=seed, progress=say)
    else:
        report["scaling"] = {"measured": False, "reason": "not requested (--no-scaling or --no-optimization)"}
    if compile_once is None:
        compile_once = optimization and not quick
    if compile_once:
        from .bench_compile_once import run_compile_once

        report["compile_once"] = run_compile_once(
            progress=None if bar is None else (lambda text: bar.set_postfix_str(text))
        )
    if bar is not None:
        bar.close()
    report["targets"] = evaluate_targets(report)
    return report


def bench_backends(spec, opt_backends: list[str]) -> list[str]:
    """Cost backends of a formulation's ``bench`` rows: those of its record's ``bench_backends`` being timed.

    A formulation whose path does not depend on the backend named (the callback formulations
    always evaluate the scipy pipeline) gets one row, on its first bench backend, whatever is timed.
    Formulations whose record says ``slow_in_bench`` are left out of ``--quick`` by the caller.
    """
    if len(set(spec.paths.values())) == 1:
        return list(spec.bench_backends[:1])
    return [b for b in spec.bench_backends if b in opt_backends]


def _scipy_evaluation_seconds(problem, min_seconds: float = 0.3) -> dict:
    """Seconds per single evaluation of the scipy (``python``) cost at the evenly spaced layout."""
    th = problem.evenly_spaced()
    problem.cost(th, "python")
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < min_seconds or calls < 5:
        problem.cost(th, "python")
        calls += 1
    return {"python_seconds_per_evaluation": (time.perf_counter() - t0) / calls, "calls": calls}


def _optimize_row(problem, formulation: str, backend: str, seed: int, **options) -> dict:
    from . import formulations
    from .cost.codegen import runtime as codegen

    row = {
        "formulation": formulation,
        "backend": backend,
        "payload": problem.payload.name,
        "modules": problem.n_modules,
        "starts": 16,
        "options": options,
    }
    cc = codegen.compiled_cost(problem, backend) if backend in ("c", "casadi") else None
    before = cc.fallbacks if cc else 0
    t0 = time.perf_counter()
    try:
        design = formulations.solve(problem, formulation, starts=16, seed=seed, backend=backend, **options)
    except (CodesignError, TypeError) as exc:
        row.update({"status": "error", "message": str(exc)})
        return row
    info = design.info
    row.update(
        {
            "status": design.status.value,
            "message": design.message,
            "wall_time": time.perf_counter() - t0,
            "optimizer_seconds": design.wall_time,
            "evaluations": design.evaluations,
            "seconds_per_evaluation": design.wall_time / max(design.evaluations, 1),
            "best_margin": design.margin,
            "best_margin_qp": design.evaluation.margin_qp,
            "theta": design.theta.tolist(),
            "fallbacks": (cc.fallbacks - before) if cc else None,
            "path": formulations.path_of(design),
            "starts_run": info.starts_run,
            "hessian": info.hessian,
        }
    )
    if info.fixed_iteration_check is not None:
        row["fixed_iteration_check"] = info.fixed_iteration_check.summary()
        lib = info.nlp_library
        row["nlp_build_seconds"] = None if lib is None or lib.reused else lib.build_seconds
    return row


#: Interleaved runs of each batch figure (the best is kept).
BATCH_REPEATS = 7


def _batch_throughput(problem, layouts: int, rng) -> dict:
    """Layouts per second: single sequential calls of the C cost against ``cost_batch`` on 1 and 2 threads.

    The baseline is the fastest single-layout path (:meth:`.CompiledCost.cost`: direct
    ctypes call, residual-checked).  Each figure is the best of :data:`BATCH_REPEATS`
    interleaved runs (a shared machine's second core is free only part of the time); the
    ratio of every repeat, the 1-minute load average before and after, and whether the
    batch equals the single calls to the bit are recorded too.
    """
    import os

    from .cost import codegen

    thetas = rng.uniform(0.0, 2 * np.pi, (layouts, problem.n_modules))
    cc = codegen.compiled_cost(problem, "c")
    load_before = os.getloadavg()[0]
    check = problem.cost_batch(thetas, backend="c", threads=2)  # loads the library and the thread pool
    single = np.array([cc.cost(th) for th in thetas]).T
    identical = bool(np.array_equal(check.margins, single[0]) and np.array_equal(check.h2_costs, single[1]))
    best, ratios = {}, []
    for _ in range(BATCH_REPEATS):
        t0 = time.perf_counter()
        for th in thetas:
            cc.cost(th)
        sequential = time.perf_counter() - t0
        best["sequential"] = min(best.get("sequential", np.inf), sequential)
        for threads in (1, 2):
            r = problem.cost_batch(thetas, backend="c", threads=threads)
            best[threads] = min(best.get(threads, np.inf), r.seconds)
        ratios.append(sequential / r.seconds)
    return {
        "modules": problem.n_modules,
        "layouts": layouts,
        "cpus": os.cpu_count(),
        "path": "generated C batch entry point, chunks on Python threads",
        "load_average_1min": load_before,
        "load_average_1min_after": os.getloadavg()[0],
        "sequential_layouts_per_second": layouts / best["sequential"],
        "batch_1_thread_layouts_per_second": layouts / best[1],
        "batch_2_threads_layouts_per_second": layouts / best[2],
        "speedup_2_threads_vs_sequential": best["sequential"] / best[2],
        "speedup_2_threads_per_repeat": ratios,
        "identical_to_single_calls": identical,
    }


def _ratios(evaluation: dict, ref: str) -> dict:
    base = evaluation.get(ref, {})
    out = {}
    for b, per_n in evaluation.items():
        out[b] = {n: (base[n] / s if n in base and s > 0 else None) for n, s in per_n.items()}
    return out
