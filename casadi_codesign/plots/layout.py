"""PNG figures: the layout of a design (payload, rods, modules with rotors, centre of mass)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["draw_layout", "plot_layout", "pyplot", "save_figure"]


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend (files only, no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path) -> Path:
    """Save a matplotlib figure atomically as PNG and close it."""
    import io as _io

    from ..files import atomic_write_bytes

    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=130, bbox_inches="tight")
    pyplot().close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def draw_layout(ax, evaluation, title: str | None = None) -> None:
    """Draw one layout on a matplotlib axis (payload frame, metres)."""
    import matplotlib.patches as mpatches

    prob = evaluation.problem
    mod = prob.module
    outline = prob.payload.outline
    ax.add_patch(mpatches.Polygon(outline, closed=True, fc="#d9c7a3", ec="#6b5531", lw=1.5, zorder=1))
    attach = prob.payload.attachment_points(evaluation.theta)
    centres = evaluation.module_centres[:2].T
    rotors = evaluation.rotor_positions[:2].T
    spins = prob.model.spins
    report = evaluation.clearance
    bad_parts = set()
    bad_modules = set()
    if report is not None:
        for v in report.violations:
            if v.kind == "payload":
                bad_parts.add((v.module - 1, v.part))
            else:
                bad_modules.update((v.module - 1, v.other - 1))
    for i, (a, c) in enumerate(zip(attach, centres)):
        ax.plot([a[0], c[0]], [a[1], c[1]], color="#444", lw=2.5, zorder=2)
        for j in range(4):
            r = rotors[4 * i + j]
            ax.plot([c[0], r[0]], [c[1], r[1]], color="#222", lw=1.5, zorder=3)
            k = 4 * i + j
            colour = "#1f77b4" if spins[k] > 0 else "#2ca02c"  # red is kept for keep-out violations
            ax.add_patch(mpatches.Circle(r, mod.propeller_diameter / 2, fc=colour, alpha=0.25, ec=colour, zorder=4))
            if (i, f"rotor {j + 1}") in bad_parts:
                ax.add_patch(mpatches.Circle(r, mod.propeller_diameter / 2, fc="red", alpha=0.5, ec="red",
                                             lw=2.5, hatch="xx", zorder=6))
            ax.annotate(f"{evaluation.ubar[k]:.2f}", r, ha="center", va="center", fontsize=6, zorder=6)
        ax.add_patch(mpatches.Circle(c, 0.03, fc="#333", zorder=5))
        if (i, "hub") in bad_parts:
            ax.add_patch(mpatches.Circle(c, mod.hub_radius, fc="red", alpha=0.45, ec="red", lw=2.5, zorder=6))
        if i in bad_modules:
            ax.add_patch(mpatches.Circle(c, prob.clearance / 2, fc="none", ec="red", lw=2, ls="--", zorder=6))
        ax.annotate(f"{i + 1}: {np.degrees(evaluation.theta[i]):.1f}°", c, xytext=(6, 6),
                    textcoords="offset points", fontsize=8, zorder=7)
    ax.plot(0, 0, "k+", ms=10, mew=1.5, zorder=8, label="reference point O")
    ax.plot(*evaluation.com[:2], "o", mfc="none", mec="m", ms=10, mew=2, zorder=8, label="centre of mass")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if report is not None and report.violations:
        ax.plot([], [], color="red", lw=2.5, label="keep-out violated")
    status = "" if report is None else (
        f", clearance {1000 * report.payload_clearance:.0f} mm" + ("" if report.buildable else " NOT BUILDABLE"))
    ax.set_title(title or f"{prob.payload.name}, N={prob.n_modules}: margin {evaluation.margin_closed_form:.4f}"
                 f"{status}", fontsize=9, color="black" if report is None or report.buildable else "red")
    ext = np.abs(rotors).max() + mod.propeller_diameter
    ax.set_xlim(-ext, ext)
    ax.set_ylim(-ext, ext)


def plot_layout(evaluation, path: str | Path, title: str | None = None) -> Path:
    """Write a PNG of the layout: payload, rods, rotors (blue/green by spin, hover thrust in N), centre of mass.

    Rotor disks or hubs that violate the payload keep-out are filled red and hatched,
    modules closer than the clearance get a dashed red circle, and the title says
    ``NOT BUILDABLE``.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 6))
    draw_layout(ax, evaluation, title)
    ax.legend(loc="lower right", fontsize=7)
    return save_figure(fig, path)
