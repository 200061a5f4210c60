"""The scaling study of ``bench``: every formulation against the module count N.

On the ``platform`` preset with its mass scaled to N (:func:`scaling_payload`), each
formulation runs with :data:`SCALING_STARTS` seeded starts at N = 4 ... 64
(:data:`SCALING_NS`; ``bench --quick``: :data:`QUICK_SCALING_NS`), next to a random
baseline of buildable layouts scored by one :meth:`~casadi_codesign.cost.Problem.cost_batch`
call; :func:`scaling_target` is the N = 64 goal.  ``benchmarks/scaling.py`` runs it alone.
"""

from __future__ import annotations

import time

import numpy as np

from .errors import CodesignError
from .study.layouts import random_buildable_layouts

__all__ = [
    "QUICK_SCALING_NS",
    "SCALING_BASELINE_LAYOUTS",
    "SCALING_NLP_O0_FROM",
    "SCALING_NS",
    "SCALING_STARTS",
    "SCALING_TARGET_SECONDS",
    "fmt_seconds",
    "scaling_caps",
    "scaling_formulations",
    "merge_scaling",
    "random_buildable_layouts",
    "rebaseline_scaling",
    "run_scaling",
    "scaling_markdown",
    "scaling_payload",
    "scaling_target",
]


def fmt_seconds(s) -> str:
    """Seconds for a table: s, ms or µs; an en dash for ``None``."""
    if s is None:
        return "–"
    if s >= 1:
        return f"{s:.2f} s"
    if s >= 1e-3:
        return f"{s * 1e3:.2f} ms"
    return f"{s * 1e6:.0f} µs"


#: Module counts of the scaling study (``bench``) and of ``bench --quick``.
SCALING_NS = (4, 8, 16, 32, 64)
QUICK_SCALING_NS = (4, 8, 16)


def _specs():
    # Imported on first use: importing the command line (which imports this module) must not
    # load the formulations and the code generator they import.
    from .formulations import specs

    return specs()


def scaling_formulations() -> tuple[str, ...]:
    """Formulations whose record has a scaling row (:attr:`.FormulationSpec.scaling`), in registration order."""
    return tuple(spec.name for spec in _specs() if spec.scaling is not None)


def scaling_caps(quick: bool = False) -> dict[str, tuple[int, str]]:
    """Largest N of each formulation and why, from the records (``quick``: only the lower ``bench --quick`` caps)."""
    caps = {}
    for spec in _specs():
        row = spec.scaling
        if row is None:
            continue
        cap, reason = (row.quick_cap, row.quick_cap_reason) if quick else (row.cap, row.cap_reason)
        if cap is not None:
            caps[spec.name] = (cap, reason)
    return caps


#: Multi-start searches per row of the scaling study.
SCALING_STARTS = 2
#: Random buildable layouts scored by ``Problem.cost_batch`` for the baseline of each N.
SCALING_BASELINE_LAYOUTS = 64

#: Module attributes computed from the records on first use (PEP 562), so that importing this
#: module loads no formulation: ``SCALING_FORMULATIONS`` (the rows' order), ``SCALING_CAPS``
#: (largest N of each formulation and why, :attr:`.ScalingRow.cap`) and ``QUICK_SCALING_CAPS``
#: (the lower caps of ``bench --quick``).  Once read they are plain attributes (a test may replace them).
_FROM_RECORDS = {
    "SCALING_FORMULATIONS": scaling_formulations,
    "SCALING_CAPS": scaling_caps,
    "QUICK_SCALING_CAPS": lambda: scaling_caps(quick=True),
}


def __getattr__(name: str):
    if name in _FROM_RECORDS:
        value = globals()[name] = _FROM_RECORDS[name]()
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _module_value(name: str):
    """A :data:`_FROM_RECORDS` attribute: the module's own (possibly replaced) value, computed on first use."""
    return globals()[name] if name in globals() else __getattr__(name)


#: From this N on, the scaling study compiles the generated NLPs (formulations with ``codegen``) at ``-O0``; ``None``:
#: never, every N runs the package's default flags (``-O1`` for the NLP).  With the adjoint
#: Jacobian and the per-module kernels (:mod:`casadi_codesign.formulations.closed_form_adjoint`)
#: the default build of the 24-gon platform's NLP takes about 13 s at N = 64 (3.6 MB of C) on a
#: 2-core machine at load 2; rows say which flags they used.
SCALING_NLP_O0_FROM = None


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
    return Payload.from_polygon(
        spec.vertices,
        spec.thickness,
        mass,
        name="platform",
        source=f"preset:platform, mass scaled to {n_modules} modules ({mass:.4g} kg)",
    )


def _scaling_baseline(problem, layouts: int, seed: int) -> dict:
    """Best margin of seeded random buildable layouts scored by one ``cost_batch`` call on generated C."""
    t0 = time.perf_counter()
    draws = random_buildable_layouts(problem, layouts, np.random.default_rng(seed))
    if draws.shape[0] == 0:
        return {"layouts": 0, "best_margin": None, "seconds": time.perf_counter() - t0, "path": "generated C"}
    batch = problem.cost_batch(draws, backend="c")
    finite = np.isfinite(batch.margins)
    i = int(np.nanargmax(batch.margins)) if finite.any() else 0
    return {
        "layouts": int(draws.shape[0]),
        "best_margin": float(batch.margins[i]) if finite.any() else None,
        "theta": draws[i].tolist(),
        "seconds": time.perf_counter() - t0,
        "path": "generated C",
        "statuses": {st: batch.statuses.count(st) for st in set(batch.statuses)},
    }


def _scaling_row(problem, formulation: str, seed: int, starts: int) -> dict:
    """One formulation at one N: times (search, build, whole call), evaluations, margin, checks, path."""
    from . import formulations

    spec = formulations.get(formulation)
    backend = spec.scaling.backend if spec.scaling is not None else spec.default_backend
    row = {
        "formulation": formulation,
        "modules": problem.n_modules,
        "backend": backend,
        "starts": starts,
        "load_average": _load_average(),
    }
    extra = {}
    if (
        spec.codegen is not None
        and "codegen_options" in spec.option_names()
        and SCALING_NLP_O0_FROM is not None
        and problem.n_modules >= SCALING_NLP_O0_FROM
    ):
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
    info = design.info
    lib = info.nlp_library
    row.update(
        {
            "load_average_end": _load_average(),
            "status": design.status.value,
            "message": design.message,
            "path": formulations.path_of(design) + (" (NLP at -O0)" if extra else ""),
            "optimizer_seconds": design.wall_time,
            "build_seconds": design.compile_time,
            "nlp_compiled": None if lib is None else not lib.reused,
            # Generate + compile of the NLP library, also when it came from the cache (its recorded build).
            "nlp_build_seconds": None if lib is None else lib.build_seconds,
            "wall_seconds": wall,
            "evaluations": design.evaluations,
            "margin": design.margin,
            "margin_qp": design.evaluation.margin_qp,
            "budget_stopped": design.budget_stopped,
            "buildable": bool(report.buildable),
            "payload_clearance": report.payload_clearance,
            "ok": design.ok and bool(report.buildable),
            "theta": design.theta.tolist(),
        }
    )
    if info.fixed_iteration_check is not None:
        row["fixed_iteration_check_ok"] = info.fixed_iteration_check.ok
    if info.jacobian:
        row["jacobian"] = info.jacobian
    return row


def run_scaling(
    ns=None,
    quick: bool = False,
    formulations=None,
    seed: int = 0,
    starts: int = SCALING_STARTS,
    baseline_layouts: int = SCALING_BASELINE_LAYOUTS,
    caps=None,
    progress=None,
    payload=None,
    on_update=None,
) -> dict:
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
    ``caps`` (default :data:`SCALING_CAPS`; with ``quick`` lowered by :data:`QUICK_SCALING_CAPS`)
    are skipped with the reason.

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
    formulations = scaling_formulations() if formulations is None else tuple(formulations)
    if caps is None:
        full = _module_value("SCALING_CAPS")
        caps = {**full, **_module_value("QUICK_SCALING_CAPS")} if quick else full
    out = {
        "measured": True,
        "payload": "platform (mass scaled with N: 30 kg x N / 64)" if payload is None else "custom",
        "ns": list(ns),
        "starts": starts,
        "seed": seed,
        "formulations": list(formulations),
        "caps": {k: {"max_modules": v[0], "reason": v[1]} for k, v in caps.items()},
        "load_average": _load_average(),
        "per_n": {},
        "rows": [],
    }
    for n in ns:
        if progress:
            progress(f"scaling N={n}: problem and generated cost")
        problem = Problem((payload or scaling_payload)(n), n)
        t0 = time.perf_counter()
        cc = codegen.compiled_cost(problem, "c")
        art = cc.artifact
        per_n = {
            "payload_mass": problem.payload.mass,
            "clearance": problem.clearance,
            "build": {
                "seconds": time.perf_counter() - t0,
                "reused": art.reused,
                "generate_seconds": art.generate_seconds,
                "compile_seconds": art.compile_seconds,
            },
        }
        if progress:
            progress(f"scaling N={n}: random baseline")
        per_n["baseline"] = _scaling_baseline(problem, baseline_layouts, seed)
        out["per_n"][str(n)] = per_n
        for name in formulations:
            cap = caps.get(name)
            if cap is not None and n > cap[0]:
                out["rows"].append(
                    {"formulation": name, "modules": n, "status": "skipped", "message": f"N > {cap[0]}: {cap[1]}"}
                )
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
        if (
            same
            and same[0].get("status") != "skipped"
            and r.get("status") != "skipped"
            and "optimizer_seconds" in same[0]
        ):
            continue  # a measured row of this run is kept
        rows = [x for x in rows if x not in same]
        rows.append({**r, "earlier_run": True})
    order = {name: i for i, name in enumerate(scaling_formulations())}
    merged["rows"] = sorted(rows, key=lambda r: (r["modules"], order.get(r["formulation"], 99)))
    both = {**other["per_n"], **result["per_n"]}
    merged["per_n"] = {k: both[k] for k in sorted(both, key=int)}
    merged["ns"] = sorted({*result["ns"], *other["ns"]})
    merged["merged_runs"] = [
        *result.get("merged_runs", []),
        {
            "ns": other["ns"],
            "formulations": other["formulations"],
            "load_average": other.get("load_average"),
            "starts": other["starts"],
        },
        *other.get("merged_runs", []),
    ]
    return merged


#: Whole-run budget of the N = 64 goal (s, compile included).
SCALING_TARGET_SECONDS = 120.0


def scaling_target(scaling: dict | None, formulation: str = "ipopt-closed-form") -> dict:
    """The N = 64 goal: ``formulation`` (the default one) reaches a buildable optimum at least as good as the
    random baseline, in at most :data:`SCALING_TARGET_SECONDS` for the whole run (compile included).

    The whole run is the ``formulations.solve`` call (building and compiling its generated NLP,
    the multi-start search, the fixed-iteration check and the final evaluation); when the NLP
    came from the cache, its recorded generate + compile time is added.  The generated cost's
    build (for the random baseline and Nelder–Mead; this formulation does not use it) is
    reported apart, as ``cost_build_seconds``.
    """
    row = {
        "target": f"N=64 (platform): {formulation} reaches a buildable optimum with margin at least the best "
        "of 64 random buildable layouts (cost_batch), whole run incl. compile within 120 s "
        "(value: seconds of the whole run)",
        "value": None,
        "threshold": SCALING_TARGET_SECONDS,
        "below_or_equal": True,
    }
    if not scaling or not scaling.get("measured"):
        return row
    rows = [r for r in scaling["rows"] if r["formulation"] == formulation and r["modules"] == 64]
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
    cached_build = (r.get("nlp_build_seconds") or 0.0) if r.get("nlp_compiled") is False else 0.0
    total = r["wall_seconds"] + cached_build
    good = bool(r.get("ok")) and base.get("best_margin") is not None and r.get("margin", -np.inf) >= base["best_margin"]
    row["absolute"] = {
        "whole_run_seconds": total,
        "solve_call_seconds": r["wall_seconds"],
        "nlp_compiled_in_run": r.get("nlp_compiled"),
        "nlp_build_seconds": r.get("nlp_build_seconds"),
        "cost_build_seconds": cost_build,
        "margin": r.get("margin"),
        "baseline_margin": base.get("best_margin"),
        "buildable": r.get("buildable"),
        "status": r.get("status"),
        "path": r.get("path"),
    }
    row["value"] = total
    row["quality_met"] = good
    return row


def scaling_markdown(scaling: dict) -> str:
    """The scaling study as markdown: one table of rows, one of per-N builds and baselines."""
    if not scaling or not scaling.get("measured"):
        return ""
    la = scaling.get("load_average") or []
    lines = [
        "## Scaling study (platform, mass 30 kg × N / 64)",
        "",
        f"{scaling['starts']} starts per row, seed {scaling['seed']}; load average at start "
        f"{', '.join(f'{v:.1f}' for v in la[:3]) or '–'} (2 cores shared: absolute times are inflated, "
        "compare ratios).  `build` is the generated code's build (0 when cached), `whole` the whole call, "
        "`load` the 1-minute load average when the row started (– in older runs).",
        "",
        "| N | formulation | path | status | optimizer | build | whole | evaluations | margin "
        "| vs random | buildable | load |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    earlier = scaling.get("merged_runs") or []
    if earlier:
        runs = "; ".join(
            f"{', '.join(m['formulations'])} at load average "
            f"{', '.join(f'{v:.1f}' for v in (m.get('load_average') or [])[:3]) or '–'}"
            for m in earlier
        )
        lines[2:2] = [
            f"Rows of other runs merged in ({runs}); a row whose `load` says *earlier* comes from a run "
            "that recorded no per-row load average and was not measured again.",
            "",
        ]
    for r in scaling["rows"]:
        if "optimizer_seconds" not in r:
            lines.append(
                f"| {r['modules']} | {r['formulation']} | | {r['status']}: {r.get('message', '')} | | | | | | | | |"
            )
            continue
        vs = r.get("margin_vs_baseline")
        status = r["status"] + (" (budget)" if r.get("budget_stopped") else "")
        path = r["path"] + (f", {r['jacobian'].split(':')[0]} Jacobian" if r.get("jacobian") else "")
        load = (r.get("load_average") or [None])[0]
        load_text = f"{load:.1f}" if load is not None else "earlier" if r.get("earlier_run") else "–"
        lines.append(
            f"| {r['modules']} | {r['formulation']} | {path} | {status} | {fmt_seconds(r['optimizer_seconds'])} "
            f"| {fmt_seconds(r['build_seconds'])} | {fmt_seconds(r['wall_seconds'])} | {r['evaluations']} "
            f"| {r['margin']:.6f} | {'–' if vs is None else f'{vs:+.4f}'} | {'yes' if r['buildable'] else 'no'} "
            f"| {load_text} |"
        )
    lines += [
        "",
        "| N | payload mass | cost build (generate + compile) | random baseline (best of) | baseline time |",
        "|---|---|---|---|---|",
    ]
    for n, p in scaling["per_n"].items():
        b, base = p["build"], p["baseline"]
        built = "cached" if b["reused"] else f"{b['generate_seconds']:.1f} + {b['compile_seconds']:.1f} s"
        bm = base.get("best_margin")
        lines.append(
            f"| {n} | {p['payload_mass']:.3f} kg | {built} | "
            f"{'–' if bm is None else f'{bm:.6f}'} ({base['layouts']}) | {fmt_seconds(base['seconds'])} |"
        )
    return "\n".join(lines) + "\n"
