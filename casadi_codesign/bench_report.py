"""What a ``bench`` report says: the package's performance goals met or not, its markdown and its plot.

:func:`evaluate_targets` reads the measured report of :func:`casadi_codesign.benchmark.run_benchmark`
(nothing is measured here); :func:`write_report` writes ``bench.json``, ``bench.md`` and
``bench.png`` (and ``bench_scaling.png`` when the scaling study ran) to one folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .bench_compile_once import compile_once_targets
from .scaling_study import fmt_seconds, scaling_markdown, scaling_target

__all__ = ["evaluate_targets", "markdown", "plot", "write_report"]


def _converged(row: dict) -> bool:
    """A measured ``bench`` row whose search converged (status ``ok``, also as stored by older versions)."""
    from .search_status import Status, parse_status

    return "optimizer_seconds" in row and parse_status(row.get("status", ""))[0] is Status.OK


def evaluate_targets(
    report: dict,
    *,
    derivative_free: str = "nelder-mead",
    reference: str = "ipopt-closed-form",
    kkt: str = "ipopt-kkt",
    kkt_twin: str = "ipopt-kkt-callback",
) -> list[dict]:
    """The package's performance goals, each with the measured value and ``met`` (None if not measured).

    The goals name four formulations: the derivative-free search whose 16 starts on C must take
    under a second, the ``reference`` (the default formulation) whose time and margin are
    measured against the others, and the embedded-KKT NLP against its callback twin.
    """
    ev = report["evaluation"]
    t = []

    def get(b, n):
        return ev.get(b, {}).get(str(n))

    c4, qp4, py4 = get("c", 4), get("qp", 4), get("python", 4)
    t.append(
        {
            "target": "C at N=4 at least 300x faster than qp",
            "value": (qp4 / c4) if c4 and qp4 else None,
            "threshold": 300,
        }
    )
    t.append(
        {
            "target": "C at N=4 at least 10x faster than python",
            "value": (py4 / c4) if c4 and py4 else None,
            "threshold": 10,
        }
    )
    rows = [
        r
        for r in report["optimization"]
        if r.get("backend") == "c" and r.get("formulation") == derivative_free and "optimizer_seconds" in r
    ]
    t.append(
        {
            "target": "panel-a, 16 Nelder-Mead starts on C: optimizer time under 1 s",
            "value": rows[0]["optimizer_seconds"] if rows else None,
            "threshold": 1.0,
            "below": True,
        }
    )
    ref = report.get("optimization_reference", {}).get("python_seconds_per_evaluation")
    done = [r for r in report["optimization"] if _converged(r)]
    sym = [r for r in done if r["formulation"] == reference and r.get("path") == "generated C" and not r.get("options")]
    t.append(
        {
            "target": f"panel-a, 16 starts, {reference} on generated C: optimizer time in single scipy "
            "evaluations at most 150",
            "value": sym[0]["optimizer_seconds"] / ref if sym and ref else None,
            "threshold": 150.0,
            "below_or_equal": True,
            "absolute": {
                "optimizer_seconds": sym[0]["optimizer_seconds"] if sym else None,
                "python_seconds_per_evaluation": ref,
            },
        }
    )
    others = [r["best_margin"] for r in done if r["formulation"] != reference]
    best_other = max(others) if others else None
    t.append(
        {
            "target": f"{reference} on generated C reaches the best margin of every other formulation "
            "within 1e-6 relative (value: its shortfall, relative)",
            "value": (best_other - sym[0]["best_margin"]) / abs(best_other) if sym and best_other else None,
            "threshold": 1e-6,
            "below_or_equal": True,
        }
    )
    # Any measured row (a budget-stopped start does not change the optimizer time or best margin).
    timed = [r for r in report["optimization"] if "optimizer_seconds" in r]
    kkt_rows = [r for r in timed if r["formulation"] == kkt and r.get("path") == "generated C" and not r.get("options")]
    kkt_cb = [r for r in timed if r["formulation"] == kkt_twin]
    t.append(
        {
            "target": f"panel-a, 16 starts, {kkt} on generated C at least 20x faster than {kkt_twin} (optimizer time)",
            "value": kkt_cb[0]["optimizer_seconds"] / kkt_rows[0]["optimizer_seconds"] if kkt_rows and kkt_cb else None,
            "threshold": 20.0,
            "absolute": {
                f"{kkt.replace('-', '_')}_seconds": kkt_rows[0]["optimizer_seconds"] if kkt_rows else None,
                f"{kkt_twin.replace('-', '_')}_seconds": kkt_cb[0]["optimizer_seconds"] if kkt_cb else None,
            },
        }
    )
    cf = [r["best_margin"] for r in timed if r["formulation"] == reference]
    t.append(
        {
            "target": f"{kkt} on generated C reaches {reference}'s margin within 1e-6 relative "
            "(value: relative difference)",
            "value": abs(kkt_rows[0]["best_margin"] - cf[0]) / abs(cf[0]) if kkt_rows and cf else None,
            "threshold": 1e-6,
            "below_or_equal": True,
        }
    )
    batch = report.get("batch")
    t.append(
        {
            "target": "cost_batch on C at N=4, 2 threads: at least 1.6x the throughput of sequential C calls",
            "value": batch["speedup_2_threads_vs_sequential"] if batch else None,
            "threshold": 1.6,
        }
    )
    t.append(scaling_target(report.get("scaling")))
    for b in ("python", "c"):
        v4, v64 = get(b, 4), get(b, 64)
        t.append(
            {
                "target": f"{b} at N=64 under 3x its time at N=4",
                "value": (v64 / v4) if v4 and v64 else None,
                "threshold": 3.0,
                "below": True,
            }
        )
    t += compile_once_targets(report.get("compile_once"))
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


def markdown(report: dict) -> str:
    """The report as markdown tables."""
    ns = [str(n) for n in report["ns"]]
    backends = report["backends"]
    lines = [
        "## Time per cost evaluation",
        "",
        "| N | " + " | ".join(backends) + " | " + " | ".join(f"{b} vs qp" for b in backends if b != "qp") + " |",
        "|---" * (1 + len(backends) + len([b for b in backends if b != "qp"])) + "|",
    ]
    for n in ns:
        cells = [fmt_seconds(report["evaluation"][b].get(n)) for b in backends]
        rat = []
        for b in backends:
            if b == "qp":
                continue
            r = report["ratios_vs_qp"].get(b, {}).get(n)
            rat.append("–" if r is None else f"{r:.0f}×")
        lines.append(f"| {n} | " + " | ".join(cells) + " | " + " | ".join(rat) + " |")
    if report["optimization"]:
        lines += [
            "",
            "## Whole optimizations (panel-a, 16 starts)",
            "",
            f"Reference: one scipy (`python`) cost evaluation on panel-a takes "
            f"{fmt_seconds(report.get('optimization_reference', {}).get('python_seconds_per_evaluation'))} "
            "in this run; `path` is what computed values and derivatives.",
            "",
            "| formulation | backend | path | optimizer time | wall time | evaluations | per evaluation "
            "| best margin | fallbacks |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in report["optimization"]:
            if "optimizer_seconds" not in r:
                lines.append(
                    f"| {r['formulation']} | {r['backend']} | | {r.get('status')}: {r.get('message', '')} | | | | | |"
                )
                continue
            label = r["formulation"] + "".join(f", {k}={v}" for k, v in (r.get("options") or {}).items())
            if r.get("starts_run") is not None and r["starts_run"] < r["starts"]:
                label += f" ({r['starts_run']} of {r['starts']} starts run)"
            lines.append(
                f"| {label} | {r['backend']} | {r.get('path', '')} | {r['optimizer_seconds']:.2f} s "
                f"| {r['wall_time']:.2f} s "
                f"| {r['evaluations']} | {fmt_seconds(r['seconds_per_evaluation'])} | {r['best_margin']:.6f} "
                f"| {r['fallbacks'] if r['fallbacks'] is not None else '–'} |"
            )
    b = report.get("batch")
    if b:
        lines += [
            "",
            f"## Batched cost (panel-a, N = {b['modules']}, {b['layouts']} layouts)",
            "",
            "| sequential C calls | cost_batch, 1 thread | cost_batch, 2 threads | 2 threads vs sequential |",
            "|---|---|---|---|",
            f"| {b['sequential_layouts_per_second']:.0f} /s | {b['batch_1_thread_layouts_per_second']:.0f} /s "
            f"| {b['batch_2_threads_layouts_per_second']:.0f} /s | {b['speedup_2_threads_vs_sequential']:.2f}× |",
        ]
        if b.get("speedup_2_threads_per_repeat"):
            reps = b["speedup_2_threads_per_repeat"]
            lines += [
                "",
                f"Best of {len(reps)} interleaved repeats; the 2-thread ratio of each ranged {min(reps):.2f}–"
                f"{max(reps):.2f}× (median {float(np.median(reps)):.2f}×) at a 1-minute load average of "
                f"{b['load_average_1min']:.1f} before and {b['load_average_1min_after']:.1f} after; batch "
                f"values identical to single calls: {'yes' if b['identical_to_single_calls'] else 'NO'}.",
            ]
    sc = scaling_markdown(report.get("scaling"))
    if sc:
        lines += ["", sc.rstrip("\n")]
    lines += ["", "## The package's performance goals", "", "| goal | measured | met |", "|---|---|---|"]
    for t in report["targets"]:
        v = t["value"]
        lines.append(
            f"| {t['target']} | {'not measured' if v is None else f'{v:.3g}'} | "
            f"{'–' if t['met'] is None else ('yes' if t['met'] else 'no')} |"
        )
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
