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
from pathlib import Path

import numpy as np

from .cost.backends import backend_names, get_backend
from .errors import CodesignError

__all__ = ["run_benchmark", "run_scaling", "write_report", "FULL_NS", "QUICK_NS", "BACKENDS", "SCALING_NS"]

FULL_NS = (2, 3, 4, 8, 16, 32, 64)
QUICK_NS = (2, 4, 16, 64)
#: Backends timed by default: every registered cost backend.
BACKENDS = tuple(backend_names())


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
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "processor": platform.processor() or platform.machine()},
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

        bar = tqdm(total=len(tasks) + (1 if optimization else 0), desc="bench", unit="case", leave=False)
    for n in ns:
        problem = Problem(pay, n, clearance=0.0)
        layouts = _layouts(problem, n_layouts, rng)
        if "c" in backends:
            t0 = time.perf_counter()
            cc = codegen.compiled_cost(problem, "c")
            art = cc.artifact
            report["build"][str(n)] = {
                "seconds": time.perf_counter() - t0, "reused": art.reused,
                "generate_seconds": art.generate_seconds, "compile_seconds": art.compile_seconds,
                "riccati_iterations": art.options.riccati_iterations,
                "lyapunov_iterations": art.options.lyapunov_iterations, "shift": art.options.shift,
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
        for name in formulations.names():
            if quick and name in SLOW_FORMULATIONS:
                continue
            for b in _formulation_backends(name, opt_backends):
                if bar is not None:
                    bar.set_postfix_str(f"{name} {b}")
                report["optimization"].append(_optimize_row(problem, name, b, seed))
                for variant in VARIANTS.get(name, ()):
                    report["optimization"].append(_optimize_row(problem, name, b, seed, **variant))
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
    if bar is not None:
        bar.close()
    report["targets"] = evaluate_targets(report)
    return report


#: Formulations that take minutes on panel-a with 16 starts (ipopt-kkt-callback: about 3 min):
#: left out of ``--quick`` and run once otherwise.
SLOW_FORMULATIONS = ("ipopt-kkt-callback",)


#: Cost backends on which each formulation's rows are measured (the symbolic IPOPT NLP runs
#: on generated C or interpreted CasADi; the callback formulation always evaluates the
#: scipy pipeline, whatever backend is named, so it gets one row).
def _formulation_backends(name: str, opt_backends: list[str]) -> list[str]:
    if name in ("ipopt-closed-form", "ipopt-kkt"):
        return [b for b in opt_backends if b in ("c", "casadi")]
    if name in ("ipopt-closed-form-callback", "ipopt-kkt-callback"):
        return ["python"]
    return opt_backends


def _scipy_evaluation_seconds(problem, min_seconds: float = 0.3) -> dict:
    """Seconds per single evaluation of the scipy (``python``) cost at the evenly spaced layout."""
    th = problem.evenly_spaced()
    problem.cost(th, "python")
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < min_seconds or calls < 5:
        problem.cost(th, "python")
        calls += 1
    return {"python_seconds_per_evaluation": (time.perf_counter() - t0) / calls, "calls": calls}


#: Further rows of a formulation with non-default options (measured next to the default row).
VARIANTS = {"ipopt-closed-form": ({"hessian": "exact"},)}


def _optimize_row(problem, formulation: str, backend: str, seed: int, **options) -> dict:
    from . import formulations
    from .cost.codegen import runtime as codegen

    row = {"formulation": formulation, "backend": backend, "payload": problem.payload.name,
           "modules": problem.n_modules, "starts": 16, "options": options}
    cc = codegen.compiled_cost(problem, backend) if backend in ("c", "casadi") else None
    before = cc.fallbacks if cc else 0
    t0 = time.perf_counter()
    try:
        design = formulations.solve(problem, formulation, starts=16, seed=seed, backend=backend, **options)
    except (CodesignError, TypeError) as exc:
        row.update({"status": "error", "message": str(exc)})
        return row
    row.update({
        "status": design.status,
        "wall_time": time.perf_counter() - t0,
        "optimizer_seconds": design.wall_time,
        "evaluations": design.evaluations,
        "seconds_per_evaluation": design.wall_time / max(design.evaluations, 1),
        "best_margin": design.margin,
        "best_margin_qp": design.evaluation.margin_qp,
        "theta": design.theta.tolist(),
        "fallbacks": (cc.fallbacks - before) if cc else None,
        "path": formulations.path_of(design),
        "starts_run": design.extras.get("starts_run", len(design.starts)),
        "hessian": design.extras.get("hessian"),
    })
    if "fixed_iteration_check" in design.extras:
        chk = design.extras["fixed_iteration_check"]
        row["fixed_iteration_check"] = {k: chk[k] for k in ("ok", "margin_relative_difference", "care_residual",
                                                           "lyapunov_residual", "resolved_with")}
        lib = design.extras.get("nlp_library")
        row["nlp_build_seconds"] = None if lib is None or lib["reused"] else (
            lib["generate_seconds"] + lib["compile_seconds"])
    return row


def _batch_throughput(problem, layouts: int, rng) -> dict:
    """Layouts per second: single sequential calls of the C cost against ``cost_batch`` on 1 and 2 threads.

    The baseline is the fastest single-layout path (:meth:`.CompiledCost.cost`: direct
    ctypes call, residual-checked); each figure is the best of three interleaved runs,
    and the 1-minute load average is recorded since the 2-thread figure needs a free core.
    """
    from .cost import codegen

    thetas = rng.uniform(0.0, 2 * np.pi, (layouts, problem.n_modules))
    cc = codegen.compiled_cost(problem, "c")
    problem.cost_batch(thetas[:8], backend="c", threads=2)  # load and map once before timing
    best = {}
    for _ in range(3):
        t0 = time.perf_counter()
        for th in thetas:
            cc.cost(th)
        best["sequential"] = min(best.get("sequential", np.inf), time.perf_counter() - t0)
        for threads in (1, 2):
            r = problem.cost_batch(thetas, backend="c", threads=threads)
            best[threads] = min(best.get(threads, np.inf), r.seconds)
    import os

    return {"modules": problem.n_modules, "layouts": layouts, "load_average_1min": os.getloadavg()[0],
            "sequential_layouts_per_second": layouts / best["sequential"],
            "batch_1_thread_layouts_per_second": layouts / best[1],
            "batch_2_threads_layouts_per_second": layouts / best[2],
            "speedup_2_threads_vs_sequential": best["sequential"] / best[2]}


def _ratios(evaluation: dict, ref: str) -> dict:
    base = evaluation.get(ref, {})
    out = {}
    for b, per_n in evaluation.items():
        out[b] = {n: (base[n] / s if n in base and s > 0 else None) for n, s in per_n.items()}
    return out


def evaluate_targets(report: dict) -> list[dict]:
    """The package's performance goals, each with the measured value and ``met`` (None if not measured)."""
    ev = report["evaluation"]
    t = []

    def get(b, n):
        return ev.get(b, {}).get(str(n))

    c4, qp4, py4 = get("c", 4), get("qp", 4), get("python", 4)
    t.append({"target": "C at N=4 at least 300x faster than qp", "value": (qp4 / c4) if c4 and qp4 else None,
              "threshold": 300})
    t.append({"target": "C at N=4 at least 10x faster than python", "value": (py4 / c4) if c4 and py4 else None,
              "threshold": 10})
    rows = [r for r in report["optimization"] if r.get("backend") == "c" and r.get("formulation") == "nelder-mead"
            and "optimizer_seconds" in r]
    t.append({"target": "panel-a, 16 Nelder-Mead starts on C: optimizer time under 1 s",
              "value": rows[0]["optimizer_seconds"] if rows else None, "threshold": 1.0, "below": True})
    ref = report.get("optimization_reference", {}).get("python_seconds_per_evaluation")
    done = [r for r in report["optimization"] if "optimizer_seconds" in r and r.get("status", "").startswith("ok")]
    sym = [r for r in done if r["formulation"] == "ipopt-closed-form" and r.get("path") == "generated C"
           and not r.get("options")]
    t.append({"target": "panel-a, 16 starts, ipopt-closed-form on generated C: optimizer time in single scipy "
                        "evaluations at most 150",
              "value": sym[0]["optimizer_seconds"] / ref if sym and ref else None, "threshold": 150.0,
              "below_or_equal": True,
              "absolute": {"optimizer_seconds": sym[0]["optimizer_seconds"] if sym else None,
                           "python_seconds_per_evaluation": ref}})
    others = [r["best_margin"] for r in done if r["formulation"] != "ipopt-closed-form"]
    best_other = max(others) if others else None
    t.append({"target": "ipopt-closed-form on generated C reaches the best margin of every other formulation "
                        "within 1e-6 relative (value: its shortfall, relative)",
              "value": (best_other - sym[0]["best_margin"]) / abs(best_other) if sym and best_other else None,
              "threshold": 1e-6, "below_or_equal": True})
    # Any measured row (a budget-stopped start does not change the optimizer time or best margin).
    timed = [r for r in report["optimization"] if "optimizer_seconds" in r]
    kkt = [r for r in timed if r["formulation"] == "ipopt-kkt" and r.get("path") == "generated C"]
    kkt_cb = [r for r in timed if r["formulation"] == "ipopt-kkt-callback"]
    t.append({"target": "panel-a, 16 starts, ipopt-kkt on generated C at least 20x faster than ipopt-kkt-callback "
                        "(optimizer time)",
              "value": kkt_cb[0]["optimizer_seconds"] / kkt[0]["optimizer_seconds"] if kkt and kkt_cb else None,
              "threshold": 20.0,
              "absolute": {"ipopt_kkt_seconds": kkt[0]["optimizer_seconds"] if kkt else None,
                           "ipopt_kkt_callback_seconds": kkt_cb[0]["optimizer_seconds"] if kkt_cb else None}})
    cf = [r["best_margin"] for r in timed if r["formulation"] == "ipopt-closed-form"]
    t.append({"target": "ipopt-kkt on generated C reaches ipopt-closed-form's margin within 1e-6 relative "
                        "(value: relative difference)",
              "value": abs(kkt[0]["best_margin"] - cf[0]) / abs(cf[0]) if kkt and cf else None,
              "threshold": 1e-6, "below_or_equal": True})
    batch = report.get("batch")
    t.append({"target": "cost_batch on C at N=4, 2 threads: at least 1.6x the throughput of sequential C calls",
              "value": batch["speedup_2_threads_vs_sequential"] if batch else None, "threshold": 1.6})
    t.append(scaling_target(report.get("scaling")))
    for b in ("python", "c"):
        v4, v64 = get(b, 4), get(b, 64)
        t.append({"target": f"{b} at N=64 under 3x its time at N=4", "value": (v64 / v4) if v4 and v64 else None,
                  "threshold": 3.0, "below": True})
    for row in t:
        v = row["value"]
        if v is None:
            row["met"] = None
        elif row.get("quality_met") is False:
            row["met"] = False
        elif row.get("below_or_equal"):
            row["met"] = bool(v <= row["threshold"])
        else:
            row["met"] = bool(v < row["threshold"] if row.get("below") else v >= row["threshold"])
    return t


def _fmt_seconds(s) -> str:
    if s is None:
        return "–"
    if s >= 1:
        return f"{s:.2f} s"
    if s >= 1e-3:
        return f"{s * 1e3:.2f} ms"
    return f"{s * 1e6:.0f} µs"


def markdown(report: dict) -> str:
    """The report as markdown tables."""
    ns = [str(n) for n in report["ns"]]
    backends = report["backends"]
    lines = ["## Time per cost evaluation", "",
             "| N | " + " | ".join(backends) + " | " + " | ".join(f"{b} vs qp" for b in backends if b != "qp") + " |",
             "|---" * (1 + len(backends) + len([b for b in backends if b != "qp"])) + "|"]
    for n in ns:
        cells = [_fmt_seconds(report["evaluation"][b].get(n)) for b in backends]
        rat = []
        for b in backends:
            if b == "qp":
                continue
            r = report["ratios_vs_qp"].get(b, {}).get(n)
            rat.append("–" if r is None else f"{r:.0f}×")
        lines.append(f"| {n} | " + " | ".join(cells) + " | " + " | ".join(rat) + " |")
    if report["optimization"]:
        lines += ["", "## Whole optimizations (panel-a, 16 starts)", "",
                  f"Reference: one scipy (`python`) cost evaluation on panel-a takes "
                  f"{_fmt_seconds(report.get('optimization_reference', {}).get('python_seconds_per_evaluation'))} "
                  "in this run; `path` is what computed values and derivatives.", "",
                  "| formulation | backend | path | optimizer time | wall time | evaluations | per evaluation "
                  "| best margin | fallbacks |", "|---|---|---|---|---|---|---|---|---|"]
        for r in report["optimization"]:
            if "optimizer_seconds" not in r:
                lines.append(f"| {r['formulation']} | {r['backend']} | | {r.get('status')}: {r.get('message', '')} "
                             "| | | | | |")
                continue
            label = r["formulation"] + "".join(f", {k}={v}" for k, v in (r.get("options") or {}).items())
            if r.get("starts_run") is not None and r["starts_run"] < r["starts"]:
                label += f" ({r['starts_run']} of {r['starts']} starts run)"
            lines.append(
                f"| {label} | {r['backend']} | {r.get('path', '')} | {r['optimizer_seconds']:.2f} s "
                f"| {r['wall_time']:.2f} s "
                f"| {r['evaluations']} | {_fmt_seconds(r['seconds_per_evaluation'])} | {r['best_margin']:.6f} "
                f"| {r['fallbacks'] if r['fallbacks'] is not None else '–'} |")
    b = report.get("batch")
    if b:
        lines += ["", f"## Batched cost (panel-a, N = {b['modules']}, {b['layouts']} layouts)", "",
                  "| sequential C calls | cost_batch, 1 thread | cost_batch, 2 threads | 2 threads vs sequential |",
                  "|---|---|---|---|",
                  f"| {b['sequential_layouts_per_second']:.0f} /s | {b['batch_1_thread_layouts_per_second']:.0f} /s "
                  f"| {b['batch_2_threads_layouts_per_second']:.0f} /s | {b['speedup_2_threads_vs_sequential']:.2f}× |"]
    sc = scaling_markdown(report.get("scaling"))
    if sc:
        lines += ["", sc.rstrip("\n")]
    lines += ["", "## The package's performance goals", "", "| goal | measured | met |", "|---|---|---|"]
    for t in report["targets"]:
        v = t["value"]
        lines.append(f"| {t['target']} | {'not measured' if v is None else f'{v:.3g}'} | "
                     f"{'–' if t['met'] is None else ('yes' if t['met'] else 'no')} |")
    return "\n".join(lines) + "\n"


def plot(report: dict, path: str | Path) -> Path:
    """PNG of seconds per evaluation against N (log–log), one line per backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .files import atomic_write_bytes

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for b in report["backends"]:
        pts = sorted((int(n), s) for n, s in report["evaluation"][b].items())
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=b)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("modules N")
    ax.set_ylabel("seconds per cost evaluation")
    ax.set_title(f"cost backends ({report['payload']})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    import io as _io

    buf = _io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def write_report(report: dict, out_dir: str | Path, json_path: str | Path | None = None) -> dict:
    """Write ``bench.json``, ``bench.md``, ``bench.png`` (and ``bench_scaling.png``) to ``out_dir``; returns the paths."""
    from .files import atomic_write_bytes, write_json_atomic

    out = Path(out_dir)
    paths = {
        "json": write_json_atomic(json_path or out / "bench.json", report),
        "markdown": atomic_write_bytes(out / "bench.md", markdown(report).encode()),
        "plot": plot(report, out / "bench.png"),
    }
    if (report.get("scaling") or {}).get("measured"):
        from .plots.scaling import plot_scaling

        paths["scaling_plot"] = plot_scaling(report["scaling"], out / "bench_scaling.png")
    return paths


# --------------------------------------------------------------------------- scaling
#: Module counts of the scaling study (``bench``) and of ``bench --quick``.
SCALING_NS = (4, 8, 16, 32, 64)
QUICK_SCALING_NS = (4, 8, 16)
#: Formulations of the scaling study, in the order of its rows.
SCALING_FORMULATIONS = ("nelder-mead", "ipopt-closed-form", "ipopt-closed-form-callback", "ipopt-kkt")
#: Multi-start searches per row of the scaling study.
SCALING_STARTS = 2
#: Random buildable layouts scored by ``Problem.cost_batch`` for the baseline of each N.
SCALING_BASELINE_LAYOUTS = 64
#: Largest N each formulation is run at, and why: rows beyond are skipped with the reason.
SCALING_CAPS = {
    "ipopt-kkt": (4, "the facet QPs' primals and duals are unknowns in Python callbacks: minutes at N = 4 "
                     "(panel-a, 16 starts: about 4 min), growing with the 8N QPs"),
    "ipopt-closed-form-callback": (8, "a 144 x 144 Kronecker LU in Python per layout plus N sensitivities: "
                                      "36 s at N = 4 with 2 starts on a loaded machine, growing faster than N"),
}


#: From this N on, the scaling study compiles ipopt-closed-form's generated NLP at ``-O0``
#: (its default ``-O1`` build grows with N × outline edges: about a minute at N = 4 on the
#: 24-gon platform on a loaded 2-core machine); rows say which flags they used.
SCALING_NLP_O0_FROM = 32


def scaling_payload(n_modules: int):
    """The ``platform`` preset with its mass scaled to ``n_modules`` (kg: 30 × N / 64).

    The platform's 30 kg need at least 38 default modules to hover, so the study keeps
    its outline and thickness and scales the mass (and so the inertia) with N: every N
    carries 0.47 kg per module and hovers at the same thrust fraction (81 % at the
    upper limit), so the curves show the cost of N, not of a heavier load.
    """
    from .payload.geometry import Payload
    from .payload.presets import PRESETS

    spec = PRESETS["platform"]
    mass = spec.mass * n_modules / spec.modules
    return Payload.from_polygon(spec.vertices, spec.thickness, mass, name="platform",
                                source=f"preset:platform, mass scaled to {n_modules} modules ({mass:.4g} kg)")


def random_buildable_layouts(problem, count: int, rng: np.random.Generator, attempts: int = 200) -> np.ndarray:
    """Up to ``count`` seeded random buildable layouts (rad), shape (k, N), k ≤ count.

    Uniform angles almost never give a buildable layout when N modules nearly fill the
    module-centre curve (64 on the platform), so the modules are spread along the curve
    by arc length: a uniform offset plus gaps of at least the clearance, the rest of the
    curve split by a flat Dirichlet draw (uniform over such spacings).  Where that
    rarely clears the payload (tight corners: 8 modules on the pallet), the rest are
    placed going round the curve like :meth:`.Problem.greedy_fit`: each at the first
    angle, a random extra arc beyond the previous module, where a single module clears
    the payload and whose centre is the clearance from the previous one, the extras
    splitting 90–100 % of the arc the tightest such placement leaves over.  Each draw is
    kept only if :meth:`.Problem.buildable` (exact payload keep-out and spacing of every
    pair) says so; at most ``attempts / 10 × count`` draws of the first kind and
    ``attempts × count`` of the second.
    """
    n = problem.n_modules
    out = []
    curve = problem.module_centre_curve(8192)
    seg_c = np.linalg.norm(np.diff(np.vstack([curve, curve[:1]]), axis=0), axis=1)
    s_curve = np.r_[0.0, np.cumsum(seg_c)]
    phi_curve = np.r_[np.linspace(0.0, 2 * np.pi, curve.shape[0], endpoint=False), 2 * np.pi]
    arc_gap = problem.clearance * 1.002  # arcs are a little longer than their chords
    arc_slack = float(s_curve[-1]) - n * arc_gap
    for _ in range(max(1, attempts // 10) * count if arc_slack >= 0 else 0):
        gaps = arc_gap + arc_slack * rng.dirichlet(np.ones(n))
        s_mod = np.mod(rng.uniform(0.0, s_curve[-1]) + np.cumsum(gaps), s_curve[-1])
        theta = np.interp(s_mod, s_curve, phi_curve)
        if problem.buildable(theta):
            out.append(theta)
            if len(out) == count:
                return np.array(out)
    samples = 8192
    phi = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    centres, clear = problem.single_module_clearance(phi)
    seg = np.linalg.norm(np.diff(np.vstack([centres, centres[:1]]), axis=0), axis=1)
    s_grid = np.r_[0.0, np.cumsum(seg)[:-1]]
    length = float(seg.sum())
    ok_idx = np.flatnonzero(clear >= 0)
    if ok_idx.size == 0:
        return np.zeros((0, n))
    m = ok_idx.size
    ok_s = np.r_[s_grid[ok_idx], s_grid[ok_idx] + length]
    ok_c = np.vstack([centres[ok_idx], centres[ok_idx]])
    ok_phi = np.r_[phi[ok_idx], phi[ok_idx]]
    clearance = problem.clearance

    def place(k0: int, extras: np.ndarray):
        ks = [k0]
        for e in extras[: n - 1]:
            k = ks[-1]
            lo = max(int(np.searchsorted(ok_s, ok_s[k] + e)), k + 1)
            cand = np.arange(lo, k0 + m)
            far = np.flatnonzero(np.linalg.norm(ok_c[cand] - ok_c[k], axis=1) >= clearance)
            if far.size == 0:
                return None
            ks.append(int(cand[far[0]]))
        if np.linalg.norm(ok_c[ks[-1]] - ok_c[k0]) < clearance:
            return None
        return ks

    for _ in range(attempts * count):
        k0 = int(rng.integers(m))
        tight = place(k0, np.zeros(n))
        if tight is None:
            continue
        slack = max(0.0, ok_s[k0] + length - ok_s[tight[-1]] - clearance)
        # Nearly all the slack, so the modules go all round (a bunched layout cannot hover).
        ks = place(k0, slack * rng.uniform(0.9, 1.0) * rng.dirichlet(np.ones(n)))
        if ks is None:
            continue
        theta = ok_phi[ks]
        if problem.buildable(theta):
            out.append(theta)
            if len(out) == count:
                break
    return np.array(out).reshape(-1, n)


def _scaling_baseline(problem, layouts: int, seed: int) -> dict:
    """Best margin of seeded random buildable layouts scored by one ``cost_batch`` call on generated C."""
    t0 = time.perf_counter()
    draws = random_buildable_layouts(problem, layouts, np.random.default_rng(seed))
    if draws.shape[0] == 0:
        return {"layouts": 0, "best_margin": None, "seconds": time.perf_counter() - t0, "path": "generated C"}
    batch = problem.cost_batch(draws, backend="c")
    finite = np.isfinite(batch.margins)
    i = int(np.nanargmax(batch.margins)) if finite.any() else 0
    return {"layouts": int(draws.shape[0]), "best_margin": float(batch.margins[i]) if finite.any() else None,
            "theta": draws[i].tolist(), "seconds": time.perf_counter() - t0, "path": "generated C",
            "statuses": {st: batch.statuses.count(st) for st in set(batch.statuses)}}


def _scaling_row(problem, formulation: str, seed: int, starts: int) -> dict:
    """One formulation at one N: times (search, build, whole call), evaluations, margin, checks, path."""
    from . import formulations

    backend = {"nelder-mead": "c", "ipopt-closed-form": "c"}.get(formulation, "python")
    row = {"formulation": formulation, "modules": problem.n_modules, "backend": backend, "starts": starts}
    extra = {}
    if formulation == "ipopt-closed-form" and problem.n_modules >= SCALING_NLP_O0_FROM:
        from .cost.codegen.symbolic import CodegenOptions

        extra["codegen_options"] = CodegenOptions(compiler_flags=("-O0",))
        row["nlp_compiler_flags"] = "-O0"
    t0 = time.perf_counter()
    try:
        design = formulations.solve(problem, formulation, starts=starts, seed=seed, backend=backend, **extra)
    except CodesignError as exc:
        row.update({"status": "error", "message": str(exc), "wall_seconds": time.perf_counter() - t0})
        return row
    wall = time.perf_counter() - t0
    report = problem.clearance_report(design.theta)
    lib = design.extras.get("nlp_library") or {}
    row.update({
        "status": design.status,
        "path": formulations.path_of(design) + (" (NLP at -O0)" if extra else ""),
        "optimizer_seconds": design.wall_time,
        "build_seconds": design.compile_time,
        "nlp_compiled": None if not lib else not lib.get("reused", True),
        "wall_seconds": wall,
        "evaluations": design.evaluations,
        "margin": design.margin,
        "margin_qp": design.evaluation.margin_qp,
        "budget_stopped": design.budget_stopped,
        "buildable": bool(report.buildable),
        "payload_clearance": report.payload_clearance,
        "ok": design.ok and bool(report.buildable),
        "theta": design.theta.tolist(),
    })
    chk = design.extras.get("fixed_iteration_check")
    if chk:
        row["fixed_iteration_check_ok"] = bool(chk.get("ok"))
    return row


def run_scaling(ns=None, quick: bool = False, formulations=SCALING_FORMULATIONS, seed: int = 0,
                starts: int = SCALING_STARTS, baseline_layouts: int = SCALING_BASELINE_LAYOUTS, caps=None,
                progress=None, payload=None, on_update=None) -> dict:
    """The scaling study: every formulation against N on the platform (JSON-ready dict).

    For each N (default :data:`SCALING_NS`, or :data:`QUICK_SCALING_NS` with ``quick``):
    the problem ``scaling_payload(N)`` with N modules at the default clearance; the
    generated cost's build time (``build``: generate + compile, 0 when cached); the
    best of ``baseline_layouts`` random buildable layouts scored by
    :meth:`.Problem.cost_batch` (``baseline``); then one row per formulation with
    ``starts`` seeded starts: the search's own time (``optimizer_seconds``), the build
    time of its generated code (``build_seconds``), the whole call (``wall_seconds``),
    cost evaluations, margin, status, whether Nelder–Mead stopped at its budget, an
    exact keep-out re-check of the returned layout (``buildable``) and the path that
    computed values and derivatives (:func:`formulations.path_of`).  Rows beyond
    ``caps`` (default :data:`SCALING_CAPS`) are skipped with the reason.

    Parameters
    ----------
    progress : callable, optional
        Called with a short text before each step.
    payload : callable, optional
        ``payload(N) -> Payload`` instead of :func:`scaling_payload` (e.g. a small
        panel, to exercise the study quickly).
    on_update : callable, optional
        Called with the result so far after every row (e.g. to save partial results of a
        long run).
    """
    from .cost.codegen import runtime as codegen
    from .cost.problem import Problem

    ns = tuple(ns or (QUICK_SCALING_NS if quick else SCALING_NS))
    caps = SCALING_CAPS if caps is None else caps
    out = {"measured": True, "payload": "platform (mass scaled with N: 30 kg x N / 64)" if payload is None
           else "custom", "ns": list(ns),
           "starts": starts, "seed": seed, "formulations": list(formulations), "caps": {
               k: {"max_modules": v[0], "reason": v[1]} for k, v in caps.items()},
           "load_average": _load_average(), "per_n": {}, "rows": []}
    for n in ns:
        if progress:
            progress(f"scaling N={n}: problem and generated cost")
        problem = Problem((payload or scaling_payload)(n), n)
        t0 = time.perf_counter()
        cc = codegen.compiled_cost(problem, "c")
        art = cc.artifact
        per_n = {"payload_mass": problem.payload.mass, "clearance": problem.clearance,
                 "build": {"seconds": time.perf_counter() - t0, "reused": art.reused,
                           "generate_seconds": art.generate_seconds, "compile_seconds": art.compile_seconds}}
        if progress:
            progress(f"scaling N={n}: random baseline")
        per_n["baseline"] = _scaling_baseline(problem, baseline_layouts, seed)
        out["per_n"][str(n)] = per_n
        for name in formulations:
            cap = caps.get(name)
            if cap is not None and n > cap[0]:
                out["rows"].append({"formulation": name, "modules": n, "status": "skipped",
                                    "message": f"N > {cap[0]}: {cap[1]}"})
                continue
            if progress:
                progress(f"scaling N={n}: {name}")
            row = _scaling_row(problem, name, seed, starts)
            base = per_n["baseline"].get("best_margin")
            if "margin" in row and base is not None:
                row["margin_vs_baseline"] = row["margin"] - base
            out["rows"].append(row)
            if on_update:
                on_update(out)
    out["load_average_end"] = _load_average()
    return out


def _load_average():
    try:
        import os

        return list(os.getloadavg())
    except (AttributeError, OSError):
        return None


def rebaseline_scaling(result: dict, layouts: int = SCALING_BASELINE_LAYOUTS, seed: int | None = None) -> dict:
    """``result`` with every N's random baseline drawn and scored again (margins only; no timing is redone).

    For combining runs made with different versions of :func:`random_buildable_layouts`;
    the generated costs come from the cache.
    """
    from .cost.problem import Problem

    seed = result.get("seed", 0) if seed is None else seed
    out = dict(result)
    out["per_n"] = {k: dict(v) for k, v in result["per_n"].items()}
    for key in out["per_n"]:
        n = int(key)
        out["per_n"][key]["baseline"] = _scaling_baseline(Problem(scaling_payload(n), n), layouts, seed)
    rows = []
    for r in result["rows"]:
        r = dict(r)
        base = out["per_n"].get(str(r["modules"]), {}).get("baseline", {}).get("best_margin")
        if "margin" in r and base is not None:
            r["margin_vs_baseline"] = r["margin"] - base
        rows.append(r)
    out["rows"] = rows
    out["rebaselined"] = True
    return out


def merge_scaling(result: dict, other: dict) -> dict:
    """``result`` with the measured rows and per-N records of ``other`` (another run of :func:`run_scaling`).

    A row of ``other`` replaces a skipped row of ``result`` for the same formulation and N
    and fills pairs ``result`` lacks (a measured row of ``result`` is kept); its
    ``per_n`` records fill counts ``result`` lacks.  The merged
    result lists both runs' load averages (``merged_runs``).
    """
    merged = dict(result)
    rows = list(result["rows"])
    for r in other["rows"]:
        same = [x for x in rows if x["formulation"] == r["formulation"] and x["modules"] == r["modules"]]
        if r.get("status") == "skipped" and same:
            continue  # a skipped row never replaces a row of this run
        if same and same[0].get("status") != "skipped" and r.get("status") != "skipped" and "optimizer_seconds" in same[0]:
            continue  # a measured row of this run is kept
        rows = [x for x in rows if x not in same]
        rows.append(r)
    order = {name: i for i, name in enumerate(SCALING_FORMULATIONS)}
    merged["rows"] = sorted(rows, key=lambda r: (r["modules"], order.get(r["formulation"], 99)))
    both = {**other["per_n"], **result["per_n"]}
    merged["per_n"] = {k: both[k] for k in sorted(both, key=int)}
    merged["ns"] = sorted({*result["ns"], *other["ns"]})
    merged["merged_runs"] = [{"ns": other["ns"], "formulations": other["formulations"],
                              "load_average": other.get("load_average"), "starts": other["starts"]}]
    return merged


#: Whole-run budget of the N = 64 goal (s, compile included).
SCALING_TARGET_SECONDS = 120.0


def scaling_target(scaling: dict | None) -> dict:
    """The N = 64 goal: ipopt-closed-form reaches a buildable optimum at least as good as the random baseline,
    in at most :data:`SCALING_TARGET_SECONDS` for the whole run (compile included)."""
    row = {"target": "N=64 (platform): ipopt-closed-form reaches a buildable optimum with margin at least the best "
                     "of 64 random buildable layouts (cost_batch), whole run incl. compile within 120 s "
                     "(value: seconds of the whole run)",
           "value": None, "threshold": SCALING_TARGET_SECONDS, "below_or_equal": True}
    if not scaling or not scaling.get("measured"):
        return row
    rows = [r for r in scaling["rows"] if r["formulation"] == "ipopt-closed-form" and r["modules"] == 64]
    base = scaling["per_n"].get("64", {}).get("baseline", {})
    if rows and "wall_seconds" not in rows[0] and rows[0].get("wall_seconds_lower_bound"):
        # A run stopped before it finished: the time is a lower bound, the goal is not met if it exceeds the budget.
        r = rows[0]
        row["value"] = float(r["wall_seconds_lower_bound"])
        row["absolute"] = {"status": r.get("status"), "message": r.get("message")}
        row["quality_met"] = False
        return row
    if not rows or "wall_seconds" not in rows[0]:
        return row
    r = rows[0]
    cost_build = scaling["per_n"]["64"]["build"]["seconds"]
    total = r["wall_seconds"] + cost_build
    good = bool(r.get("ok")) and base.get("best_margin") is not None and r.get("margin", -np.inf) >= base["best_margin"]
    row["absolute"] = {"whole_run_seconds": total, "solve_call_seconds": r["wall_seconds"],
                       "cost_build_seconds": cost_build, "margin": r.get("margin"),
                       "baseline_margin": base.get("best_margin"), "buildable": r.get("buildable"),
                       "status": r.get("status"), "path": r.get("path")}
    row["value"] = total
    row["quality_met"] = good
    return row


def scaling_markdown(scaling: dict) -> str:
    """The scaling study as markdown: one table of rows, one of per-N builds and baselines."""
    if not scaling or not scaling.get("measured"):
        return ""
    la = scaling.get("load_average") or []
    lines = ["## Scaling study (platform, mass 30 kg × N / 64)", "",
             f"{scaling['starts']} starts per row, seed {scaling['seed']}; load average at start "
             f"{', '.join(f'{v:.1f}' for v in la[:3]) or '–'} (2 cores shared: absolute times are inflated, "
             "compare ratios).  `build` is the generated code's build (0 when cached), `whole` the whole call.", "",
             "| N | formulation | path | status | optimizer | build | whole | evaluations | margin "
             "| vs random | buildable |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in scaling["rows"]:
        if "optimizer_seconds" not in r:
            lines.append(f"| {r['modules']} | {r['formulation']} | | {r['status']}: {r.get('message', '')} "
                         "| | | | | | | |")
            continue
        vs = r.get("margin_vs_baseline")
        status = r["status"] + (" (budget)" if r.get("budget_stopped") else "")
        lines.append(
            f"| {r['modules']} | {r['formulation']} | {r['path']} | {status} | {_fmt_seconds(r['optimizer_seconds'])} "
            f"| {_fmt_seconds(r['build_seconds'])} | {_fmt_seconds(r['wall_seconds'])} | {r['evaluations']} "
            f"| {r['margin']:.6f} | {'–' if vs is None else f'{vs:+.4f}'} | {'yes' if r['buildable'] else 'no'} |")
    lines += ["", "| N | payload mass | cost build (generate + compile) | random baseline (best of) | baseline time |",
              "|---|---|---|---|---|"]
    for n, p in scaling["per_n"].items():
        b, base = p["build"], p["baseline"]
        built = "cached" if b["reused"] else f"{b['generate_seconds']:.1f} + {b['compile_seconds']:.1f} s"
        bm = base.get("best_margin")
        lines.append(f"| {n} | {p['payload_mass']:.3f} kg | {built} | "
                     f"{'–' if bm is None else f'{bm:.6f}'} ({base['layouts']}) | {_fmt_seconds(base['seconds'])} |")
    return "\n".join(lines) + "\n"
