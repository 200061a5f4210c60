"""Study report: PNG plots and a markdown summary written to one folder.

Files
-----
``margin_vs_mass.png``
    One panel per payload: margin of every finished case against payload mass, one
    series per combination of the other swept fields (module count first); the line
    joins the best margin at each mass (over seeds or repeats).
``margin_vs_modules.png``
    The same against the module count, one series per mass (and other swept fields).
``layouts.png``
    Gallery of the best layout of each (payload, module count), redrawn from θ with
    :func:`casadi_codesign.plots.draw_layout` after re-evaluating the case's problem.
``robust_margins.png``
    Only for studies with robust cases: the nominal and worst-case margin of each robust
    case (and, for robust optimisation, the nominal optimum's worst case next to it).
``summary.md``
    Counts, timings, the best case per payload and module count (with its payload
    clearance), the robust cases (nominal and worst-case margin, binding scenario, gain),
    the random-search baselines, and every failure with its message.
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from ..errors import StudyDatabaseError

__all__ = ["write_report", "SWEEP_FIELDS"]

#: Fields that may distinguish series in the plots, besides the x axis.
SWEEP_FIELDS = ("modules", "mass", "thrust_min", "thrust_max", "formulation", "backend", "starts")
_GALLERY_MAX = 16


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _series_label(row: dict, fields: list[str]) -> str:
    units = {"mass": ("m", "kg"), "thrust_min": ("u_l", "N"), "thrust_max": ("u_h", "N")}
    parts = []
    for f in fields:
        v = row[f]
        if f == "modules":
            parts.append(f"N={v}")
        elif f in units:
            parts.append(f"{units[f][0]}={v:.4g} {units[f][1]}")
        else:
            parts.append(f"{f}={v}")
    return ", ".join(parts) or "all cases"


def _varying(rows: list[dict], exclude: str) -> list[str]:
    return [f for f in SWEEP_FIELDS if f != exclude and len({r[f] for r in rows}) > 1]


def _label_payloads(rows: list[dict]) -> None:
    """``row["payload_label"]``: the payload's own name (a file's ``name``, not ``lplate.toml``), else its spec."""
    from ..errors import CodesignError
    from .spec import load_base_payload

    names: dict = {}
    for r in rows:
        key = (r["payload"], r.get("payload_path"))
        if key not in names:
            try:
                names[key] = load_base_payload(*key)[0].name
            except (CodesignError, OSError):
                names[key] = r["payload"]  # file gone or changed since the run: its spec, as stored
        r["payload_label"] = names[key]


def _plot_against(plt, rows: list[dict], x_field: str, x_label: str, path: Path) -> tuple[Path | None, str | None]:
    """The plot of margin against ``x_field``, one panel per payload whose cases span two or more values.

    Returns ``(path, None)``, or ``(None, reason)`` when no payload has two values of
    ``x_field`` (a plot of one x value per panel shows nothing a table does not).
    """
    from ..plots.layout import save_figure

    by_payload: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by_payload[r["payload"]].append(r)
    single = {p: prs[0][x_field] for p, prs in by_payload.items() if len({r[x_field] for r in prs}) < 2}
    if single:
        by_payload = {p: prs for p, prs in by_payload.items() if p not in single}
    if not by_payload:
        path.unlink(missing_ok=True)  # an earlier report's plot would no longer match the summary
        values = sorted({str(v) for v in single.values()})
        return None, (
            f"{path.name} not drawn: no payload has cases at two or more values of {x_field} "
            f"(all at {', '.join(values)})"
            if single
            else f"{path.name} not drawn: no finished case"
        )
    n = max(1, len(by_payload))
    fig, axes = plt.subplots(1, n, figsize=(5.0 * n, 4.0), squeeze=False)
    for ax, (payload, prs) in zip(axes[0], sorted(by_payload.items())):
        fields = _varying(prs, x_field)
        series: dict[str, list[dict]] = defaultdict(list)
        for r in prs:
            series[_series_label(r, fields)].append(r)
        for label, srs in sorted(series.items()):
            xs = np.array([r[x_field] for r in srs], dtype=float)
            ys = np.array([r["margin"] for r in srs], dtype=float)
            (line,) = ax.plot(xs, ys, "o", alpha=0.45, ms=4)
            ux = np.unique(xs)
            best = [ys[xs == x].max() for x in ux]
            ax.plot(ux, best, "-", color=line.get_color(), label=label)
        ax.axhline(0.0, color="k", lw=0.6)
        if x_field == "modules":
            from matplotlib.ticker import MaxNLocator

            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel(x_label)
        ax.set_ylabel("saturation margin (closed form)")
        ax.set_title(prs[0].get("payload_label", payload))
        ax.grid(alpha=0.3)
        if len(series) > 1 or fields:
            ax.legend(fontsize=7)
    note = None
    if single:
        note = f"{path.name}: payload(s) {', '.join(sorted(single))} left out (one value of {x_field} each)"
    return save_figure(fig, path), note


def _best_per_group(rows: list[dict]) -> list[dict]:
    best: dict[tuple, dict] = {}
    for r in rows:
        k = (r["payload"], r["modules"])
        if k not in best or r["margin"] > best[k]["margin"]:
            best[k] = r
    return [best[k] for k in sorted(best)]


#: Width (inches) of ``layouts.png``: both columns of a two-column paper.
GALLERY_WIDTH = 7.0
#: Panels per row of ``layouts.png``.
GALLERY_COLUMNS = 2


def _gallery(plt, results, best: list[dict], path: Path) -> tuple[Path, list[str]]:
    from ..plots.layout import draw_layout, save_figure
    from .execute import build_case_problem
    from .spec import load_base_payload

    shown = best[:_GALLERY_MAX]
    cols = min(GALLERY_COLUMNS, max(1, len(shown)))
    nrows = max(1, math.ceil(len(shown) / cols))
    # Sized to be printed at two-column width (GALLERY_WIDTH inches) with legible text; constrained
    # layout keeps titles, tick labels and axis labels of neighbouring panels apart.
    fig, axes = plt.subplots(
        nrows,
        cols,
        figsize=(GALLERY_WIDTH, GALLERY_WIDTH / cols * 1.08 * nrows + 0.5),
        squeeze=False,
        layout="constrained",
    )
    handles = []
    notes = []
    if len(best) > len(shown):
        notes.append(f"layouts.png shows the first {len(shown)} of {len(best)} payload and module-count groups")
    for ax in axes.ravel()[len(shown) :]:
        ax.axis("off")
    for ax, row in zip(axes.ravel(), shown):
        d = row["definition"]
        try:
            payload, _ = load_base_payload(d["payload"], row.get("payload_path"))
            ev = build_case_problem(d, payload).evaluate(row["theta"])
        except Exception as exc:  # the report goes on without this panel, and says why
            notes.append(f"layout of case {row['key']} not drawn: {type(exc).__name__}: {exc}")
            ax.axis("off")
            continue
        if abs(ev.margin_closed_form - row["margin"]) > 1e-6 * max(1.0, abs(row["margin"])):
            notes.append(
                f"case {row['key']}: re-evaluated margin {ev.margin_closed_form:.6g} differs from the stored "
                f"{row['margin']:.6g} (payload file or package changed since the run?)"
            )
        stopped = "  [budget reached]" if row.get("budget_stopped") else ""
        handles = draw_layout(
            ax,
            ev,
            title=f"{payload.name}, N={d['modules']}, m={d['mass']:.3g} kg\n"
            f"margin {row['margin']:.4f} σ at unit intensity{stopped}\ncase {row['key'][:8]}",
            compact=True,
        )
        if stopped:
            ax.title.set_color("#b00000")
        index = int(np.flatnonzero(axes.ravel() == ax)[0])
        if index // cols != nrows - 1 and index + cols < len(shown):
            ax.set_xlabel("")  # the panel below carries the x label
        if index % cols:
            ax.set_ylabel("")
    if not shown:
        axes[0][0].text(0.5, 0.5, "no finished case", ha="center", va="center")
        axes[0][0].axis("off")
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncol=2, fontsize=7, frameon=False)
    return save_figure(fig, path), notes


def _scenario_text(sc: dict | None) -> str:
    if not sc:
        return "-"
    dx, dy = sc["com_offset"]
    text = f"{sc['mass']:.4g} kg, ({dx:+.3f}, {dy:+.3f}) m"
    if sc.get("inertia_scale", 1.0) != 1.0:
        text += f", inertia x{sc['inertia_scale']:.3g}"
    if sc.get("stable") is False:
        text += f" (unstable: {sc.get('status', '')})"
    return text


def _margin_text(v) -> str:
    return f"{v:.5f}" if _finite(v) else "-inf" if v is None else str(v)


def _robust_plot(plt, rows: list[dict], path: Path) -> Path:
    """Nominal and worst-case margin of every robust case (bars), the nominal optimum's worst case beside."""
    from ..plots.layout import save_figure

    fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(rows) + 2.0), 4.2), layout="constrained")
    x = np.arange(len(rows))
    nominal = [r["nominal_margin"] if _finite(r["nominal_margin"]) else np.nan for r in rows]
    worst = [r["worst_margin"] if _finite(r["worst_margin"]) else np.nan for r in rows]
    other = [((r.get("robust") or {}).get("nominal_optimum") or {}).get("worst_margin") for r in rows]
    other = [v if _finite(v) else np.nan for v in other]
    w = 0.27
    ax.bar(x - w, nominal, w, label="nominal margin", color="#4c72b0")
    ax.bar(x, worst, w, label="worst-case margin", color="#dd8452")
    if any(np.isfinite(other)):
        ax.bar(x + w, other, w, label="nominal optimum's worst case", color="#8c8c8c")
    for i, r in enumerate(rows):
        if not _finite(r["worst_margin"]):
            ax.annotate("-inf", (x[i], 0.0), ha="center", va="bottom", fontsize=8, color="#b00000")
    ax.set_xticks(
        x,
        [
            f"{r.get('payload_label', r['payload'])}\nN={r['modules']} {r['mass']:.3g} kg\n{r['robust_mode']}, {r['gain']}"
            for r in rows
        ],
        fontsize=7,
    )
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_ylabel("saturation margin (unit intensity)")
    ax.set_title("robust cases: nominal and worst-case margin")
    ax.grid(axis="y", alpha=0.3)
    top = np.nanmax([*nominal, *worst, *other, 0.0])
    if np.isfinite(top) and top > 0:
        ax.set_ylim(top=1.35 * top)  # room for the legend above the bars
    ax.legend(fontsize=7, loc="upper right", ncol=3)
    return save_figure(fig, path)


def _robust_lines(rows: list[dict]) -> list[str]:
    lines = ["", f"## Robust cases ({len(rows)})", ""]
    if not rows:
        return []
    lines += [
        "Margins at unit noise intensity. `evaluate`: the worst case of the case's optimum over its uncertainty; "
        "`optimize`: the layout of largest worst case, with the nominal optimum's worst case under the same "
        "uncertainty beside it. Worst cases are the least margin found (corners, samples, a local search over "
        "the region): an upper bound on the true worst case.",
        "",
        "| payload | N | mass [kg] | mode | gain | nominal margin | worst-case margin | binding scenario | "
        "nominal optimum's worst case | buildable | key |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        nom = (r.get("robust") or {}).get("nominal_optimum") or {}
        other = _margin_text(nom.get("worst_margin")) if nom else "-"
        lines.append(
            f"| {r.get('payload_label', r['payload'])} | {r['modules']} | {r['mass']:.4g} | {r['robust_mode']} | "
            f"{r['gain']} | "
            f"{_margin_text(r['nominal_margin'])} | {_margin_text(r['worst_margin'])} | "
            f"{_scenario_text(r['binding_scenario'])} | {other} | {'yes' if r['buildable'] else 'no'} | "
            f"`{r['key']}` |"
        )
    return lines


def _baseline_lines(rows: list[dict]) -> list[str]:
    if not rows:
        return []
    lines = [
        "",
        f"## Random-search baselines ({len(rows)})",
        "",
        "Best of random buildable layouts scored by `Problem.cost_batch`; a search below its baseline missed a "
        "better layout (its solver status carries a WARNING).",
        "",
        "| key | payload | N | mass [kg] | margin | baseline | layouts (statuses) | verdict |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        b = r["baseline"]
        statuses = ", ".join(f"{k} {v}" for k, v in sorted(b["statuses"].items())) or b.get("note", "")
        best = b["best_margin"]
        if best is None:
            verdict = "no baseline value"
        elif r["margin"] >= best - 1e-6 * max(1.0, abs(best)):
            verdict = "search at or above"
        else:
            verdict = "**search below the baseline**"
        lines.append(
            f"| `{r['key']}` | {r.get('payload_label', r['payload'])} | {r['modules']} | {r['mass']:.4g} | "
            f"{r['margin']:.5f} | "
            f"{'-' if best is None else f'{best:.5f}'} | {b['layouts']} of {b['requested']} ({statuses}) | {verdict} |"
        )
    return lines


def write_report(results, folder: Path) -> dict:
    """Write the report of a study database (a :class:`~casadi_codesign.study.StudyResults`) to ``folder``."""
    from ..plots.layout import pyplot

    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StudyDatabaseError(f"cannot create report folder {str(folder)!r}: {exc}") from None
    rows = results.rows()
    plan_paths = {r["key"]: r for r in results.definition.get("cases", [])}
    for r in rows:
        r["payload_path"] = plan_paths.get(r["key"], {}).get("payload_path")
    _label_payloads(rows)
    counts = results.counts()
    done = [r for r in rows if r["status"] == "done" and _finite(r["margin"])]
    failed = [r for r in rows if r["status"] == "failed"]
    plt = pyplot()
    files, notes = {}, []
    for key, field_name, label in (
        ("margin_vs_mass", "mass", "payload mass [kg]"),
        ("margin_vs_modules", "modules", "number of modules N"),
    ):
        path, note = _plot_against(plt, done, field_name, label, folder / f"{key}.png")
        if path is not None:
            files[key] = path
        if note:
            notes.append(note)
    best = _best_per_group(done)
    robust_rows = [r for r in done if r.get("robust_mode")]
    baseline_rows = [r for r in done if r.get("baseline")]
    if robust_rows:
        files["robust_margins"] = _robust_plot(plt, robust_rows, folder / "robust_margins.png")
    else:
        (folder / "robust_margins.png").unlink(missing_ok=True)  # an earlier report's plot would not match
    files["layouts"], gallery_notes = _gallery(plt, results, best, folder / "layouts.png")
    notes += gallery_notes
    wall = sum(r["wall_time"] or 0.0 for r in rows if r["status"] != "pending")
    lines = [
        f"# Study `{results.name}`",
        "",
        f"Database `{results.path}`: {counts['total']} cases, {counts['done']} done "
        f"({counts['converged']} converged, {counts['budget_stopped']} stopped by their evaluation budget"
        f"{', ' + str(counts['other_done']) + ' neither' if counts['other_done'] else ''}), "
        f"{counts['failed']} failed, {counts['pending']} pending. Compute time of the finished cases {wall:.3g} s "
        f"(mean {wall / max(1, counts['done'] + counts['failed']):.3g} s per case).",
        "",
        *(["![margin against mass](margin_vs_mass.png)", ""] if "margin_vs_mass" in files else []),
        *(["![margin against module count](margin_vs_modules.png)", ""] if "margin_vs_modules" in files else []),
        *(["![robust cases](robust_margins.png)", ""] if "robust_margins" in files else []),
        "![best layouts](layouts.png)",
        "",
        "## Best case per payload and module count",
        "",
        "| payload | N | mass [kg] | margin | margin (8N QPs) | J* | payload clearance [mm] | θ [deg] | "
        "solver status | key |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in best:
        theta = ", ".join(f"{t:.1f}" for t in np.degrees(r["theta"]))
        qp = f"{r['margin_qp']:.5f}" if _finite(r["margin_qp"]) else "-"
        clear = "-" if not _finite(r.get("payload_clearance")) else f"{1e3 * r['payload_clearance']:.1f}"
        if r.get("buildable") is False:
            clear += " (not buildable)"
        status = "**budget reached** (may fall short of the best layout)" if r["budget_stopped"] else r["solver_status"]
        lines.append(
            f"| {r.get('payload_label', r['payload'])} | {r['modules']} | {r['mass']:.4g} | {r['margin']:.5f} | {qp} | "
            f"{r['h2_cost']:.4g} | {clear} | {theta} | {status} | `{r['key']}` |"
        )
    if not best:
        lines.append("| (no finished case) | | | | | | | | | |")
    lines += _robust_lines(robust_rows) + _baseline_lines(baseline_rows)
    stopped = [r for r in done if r["budget_stopped"]]
    lines += ["", f"## Stopped by the evaluation budget ({len(stopped)})", ""]
    if stopped:
        lines += [
            "These searches ran out of their evaluation budget before converging: their margins may fall "
            "short of what a converged search reaches. Raise `max_evaluations` (Nelder-Mead) or "
            "`max_iter` (IPOPT) in the study's options.",
            "",
            "| key | payload | N | mass [kg] | margin | solver status |",
            "|---|---|---|---|---|---|",
        ]
        for r in stopped:
            lines.append(
                f"| `{r['key']}` | {r.get('payload_label', r['payload'])} | {r['modules']} | {r['mass']:.4g} | "
                f"{r['margin']:.5f} | "
                f"{r['solver_status']} |"
            )
    else:
        lines.append("None: every finished search converged.")
    lines += ["", f"## Failures ({len(failed)})", ""]
    if failed:
        lines += ["| key | payload | N | mass [kg] | error |", "|---|---|---|---|---|"]
        for r in failed:
            msg = (r["error"] or "").replace("|", "\\|").replace("\n", " ")
            lines.append(
                f"| `{r['key']}` | {r.get('payload_label', r['payload'])} | {r['modules']} | {r['mass']:.4g} | {msg} |"
            )
    else:
        lines.append("None.")
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    from ..files import atomic_write_bytes

    files["summary"] = atomic_write_bytes(folder / "summary.md", ("\n".join(lines) + "\n").encode())
    return {
        "study": results.name,
        "database": str(results.path),
        "counts": counts,
        "compute_time": wall,
        "files": {k: str(v) for k, v in files.items()},
        "best": [
            {
                k: r[k]
                for k in (
                    "key",
                    "payload",
                    "modules",
                    "mass",
                    "margin",
                    "margin_qp",
                    "h2_cost",
                    "theta",
                    "solver_status",
                    "budget_stopped",
                )
            }
            for r in best
        ],
        "robust": [
            {
                k: r[k]
                for k in (
                    "key",
                    "payload",
                    "modules",
                    "mass",
                    "robust_mode",
                    "gain",
                    "nominal_margin",
                    "worst_margin",
                    "binding_scenario",
                    "buildable",
                )
            }
            for r in robust_rows
        ],
        "baselines": [
            {
                "key": r["key"],
                "margin": r["margin"],
                "baseline_margin": r["baseline_margin"],
                "layouts": r["baseline"]["layouts"],
                "statuses": r["baseline"]["statuses"],
            }
            for r in baseline_rows
        ],
        "failures": [{"key": r["key"], "error": r["error"]} for r in failed],
        "budget_stopped": [
            {"key": r["key"], "margin": r["margin"], "solver_status": r["solver_status"]} for r in stopped
        ],
        "notes": notes,
    }
