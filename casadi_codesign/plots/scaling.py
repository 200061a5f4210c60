"""PNG of the scaling study (:func:`casadi_codesign.benchmark.run_scaling`): time and evaluations against N."""

from __future__ import annotations

from .layout import pyplot, save_figure

__all__ = ["plot_scaling"]


def _style(name: str) -> tuple[str, str]:
    """Colour and marker of a formulation's line: its record's :attr:`.FormulationSpec.plot_style`."""
    from ..formulations import FORMULATIONS

    spec = FORMULATIONS.get(name)
    return spec.plot_style if spec is not None else ("#444444", "x")


def plot_scaling(scaling: dict, path) -> object:
    """PNG, log–log: optimizer time and whole-call time (left), cost evaluations (right) against N.

    One colour per formulation; a solid line is the search's own time, a dashed one the
    whole call (build of its generated code included).  Rows that stopped at their
    evaluation budget have open markers; rows that were not buildable a red cross;
    rows without a result (skipped at a size cap, stopped) are absent and their N named in
    the legend.
    """
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10.5, 4.2))
    names = list(dict.fromkeys(r["formulation"] for r in scaling["rows"]))
    for name in names:
        color, marker = _style(name)
        rows = sorted(
            (r for r in scaling["rows"] if r["formulation"] == name and "optimizer_seconds" in r),
            key=lambda r: r["modules"],
        )
        missing = sorted(
            r["modules"] for r in scaling["rows"] if r["formulation"] == name and "optimizer_seconds" not in r
        )
        label = name + (f" (no result at N = {', '.join(map(str, missing))})" if missing else "")
        if not rows:
            ax1.plot([], [], color=color, marker=marker, label=label)
            continue
        n = [r["modules"] for r in rows]
        ax1.plot(n, [r["optimizer_seconds"] for r in rows], "-", color=color, label=label)
        ax1.plot(n, [r["wall_seconds"] for r in rows], "--", color=color, lw=1, alpha=0.8, marker="_", ms=10)
        ax2.plot(n, [max(r["evaluations"], 1) for r in rows], "-", color=color, label=name)
        for r in rows:
            face = "white" if r.get("budget_stopped") else color
            for ax, y in ((ax1, r["optimizer_seconds"]), (ax2, max(r["evaluations"], 1))):
                ax.plot([r["modules"]], [y], marker=marker, color=color, mfc=face, ms=6)
                if not r.get("buildable", True):
                    ax.plot([r["modules"]], [y], marker="x", color="red", ms=9)
    ns = scaling["ns"]
    for ax in (ax1, ax2):
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xticks(ns)
        ax.set_xticklabels([str(n) for n in ns])
        ax.set_xlabel("modules N")
        ax.grid(True, which="both", alpha=0.3)
    ax1.set_ylabel("seconds (solid: search, dashed: whole call incl. build)")
    ax1.set_title(f"time, {scaling['starts']} starts (platform, 30 kg × N/64)")
    ax2.set_ylabel("cost evaluations")
    ax2.set_title("evaluations (open marker: stopped at budget)")
    ax1.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return save_figure(fig, path)
