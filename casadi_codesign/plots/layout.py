"""PNG figures: the layout of a design (payload, rods, modules with rotors, centre of mass)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["SPIN_COLOURS", "draw_layout", "layout_title", "plot_layout", "pyplot", "save_figure"]


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend (files only, no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path) -> Path:
    """Save a matplotlib figure atomically in the format its suffix names (PNG, PDF, SVG) and close it.

    An unknown suffix is refused (:class:`~casadi_codesign.errors.ParameterError`).
    """
    import io as _io

    from ..checks import plot_format
    from ..files import atomic_write_bytes

    try:
        fmt = plot_format(path)
        buf = _io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=130, bbox_inches="tight")
    finally:
        pyplot().close(fig)
    return atomic_write_bytes(path, buf.getvalue())


#: Rotor colours by spin sign (red is kept for what violates a keep-out condition).
SPIN_COLOURS = {1: "#1f77b4", -1: "#2ca02c"}
#: Font size of the per-rotor hover-thrust labels, pt.
THRUST_FONT = 8
#: Font size of the rotor numbers (1–4 within each module), pt.
ROTOR_FONT = 7
#: Colour of keep-out violations and their values.
VIOLATION_COLOUR = "red"


def layout_title(evaluation) -> str:
    """``"panel-a, N=4: margin 0.2970 σ, clearance 20 mm"``: payload, module count, margin (closed form,
    Mahalanobis distance of the hover thrust to the nearest limit), payload clearance, and
    ``NOT BUILDABLE`` when a keep-out condition is violated."""
    prob = evaluation.problem
    report = evaluation.clearance
    status = (
        ""
        if report is None
        else (f", clearance {1000 * report.payload_clearance:.0f} mm" + ("" if report.buildable else " NOT BUILDABLE"))
    )
    return f"{prob.payload.name}, N={prob.n_modules}: margin {evaluation.margin_closed_form:.4f} σ (unit intensity){status}"


#: Font sizes (pt) of :func:`draw_layout`: full-size figures, and ``compact`` panels of a
#: gallery printed at two-column width (about 3.4 in per panel).
FONTS = {
    False: {"module": 8, "rotor": ROTOR_FONT, "violation": 8, "title": 9, "ticks": 9},
    True: {"module": 6.5, "rotor": 5.5, "violation": 6.5, "title": 7.5, "ticks": 7},
}


def draw_layout(ax, evaluation, title: str | None = None, compact: bool = False) -> list:
    """Draw one layout on a matplotlib axis (payload frame, metres).

    Rotor disks coloured by spin (:data:`SPIN_COLOURS`) with their hover thrust in N and
    their number 1–4 within the module at the disk's outer edge (so "module 3 rotor 2" of
    the text and the simulation legends is found on the plot; each number's text has
    ``gid="rotor-label-K"``, ``K`` the 0-based rotor index), module labels (number and
    angle) outside the module on its ray from O, the
    reference point O and the centre of mass; the title gives the margin in σ and the
    payload clearance.  What violates the keep-out is drawn red with its value: rotor
    disks or hubs over the payload (or inside its gap) hatched, with how far in (mm);
    modules closer than the clearance joined by a dashed red line with the shortfall.

    ``compact=True`` draws a gallery panel: smaller text (:data:`FONTS`) and no
    hover-thrust labels.

    Returns the legend handles (rotor numbers, spin directions, O, centre of mass, violations).
    """
    import matplotlib.patches as mpatches

    prob = evaluation.problem
    mod = prob.module
    outline = prob.payload.outline
    ax.add_patch(mpatches.Polygon(outline, closed=True, fc="#d9c7a3", ec="#6b5531", lw=1.5, zorder=1))
    attach = prob.attachment_points(evaluation.theta)
    centres = evaluation.module_centres[:2].T
    rotors = evaluation.rotor_positions[:2].T
    spins = prob.model.spins
    report = evaluation.clearance
    bad_parts: dict[tuple[int, str], float] = {}
    bad_pairs: list[tuple[int, int, float]] = []
    if report is not None:
        for v in report.violations:
            if v.kind == "payload":
                key = (v.module - 1, v.part)
                bad_parts[key] = min(bad_parts.get(key, 0.0), v.clearance)
            else:
                bad_pairs.append((v.module - 1, v.other - 1, v.clearance))
    fonts = FONTS[bool(compact)]
    violation_style = {
        "color": VIOLATION_COLOUR,
        "fontsize": fonts["violation"],
        "fontweight": "bold",
        "zorder": 9,
        "bbox": {"boxstyle": "round,pad=0.15", "fc": "white", "ec": VIOLATION_COLOUR, "alpha": 0.9},
    }
    reach = mod.footprint_radius + 0.02  # module labels sit just outside the rotor disks
    label_ext = 0.0
    for i, (a, c) in enumerate(zip(attach, centres)):
        ax.plot([a[0], c[0]], [a[1], c[1]], color="#444", lw=2.5, zorder=2)
        for j in range(4):
            r = rotors[4 * i + j]
            ax.plot([c[0], r[0]], [c[1], r[1]], color="#222", lw=1.5, zorder=3)
            k = 4 * i + j
            colour = SPIN_COLOURS[1 if spins[k] > 0 else -1]
            ax.add_patch(mpatches.Circle(r, mod.propeller_diameter / 2, fc=colour, alpha=0.25, ec=colour, zorder=4))
            depth = bad_parts.get((i, f"rotor {j + 1}"))
            thrust_at = (0, 0)
            if depth is not None:
                ax.add_patch(
                    mpatches.Circle(
                        r,
                        mod.propeller_diameter / 2,
                        fc=VIOLATION_COLOUR,
                        alpha=0.5,
                        ec=VIOLATION_COLOUR,
                        lw=2.5,
                        hatch="xx",
                        zorder=6,
                    )
                )
                # the thrust above the centre, how far the disk reaches into the keep-out below it
                thrust_at = (0, 5)
                ax.annotate(
                    f"{1000 * depth:.0f} mm",
                    r,
                    xytext=(0, -5),
                    textcoords="offset points",
                    ha="center",
                    va="center",
                    **violation_style,
                )
            # the rotor's number within its module, at the disk's outer edge along the arm
            arm = (r - c) / max(float(np.linalg.norm(r - c)), 1e-12)
            ax.annotate(
                f"{j + 1}",
                r + 0.8 * (mod.propeller_diameter / 2) * arm,
                ha="center",
                va="center",
                fontsize=fonts["rotor"],
                fontweight="bold",
                color=colour,
                zorder=8,
                gid=f"rotor-label-{k}",
                bbox={"boxstyle": "circle,pad=0.12", "fc": "white", "ec": colour, "lw": 0.8},
            )
            if compact:
                continue
            ax.annotate(
                f"{evaluation.ubar[k]:.2f} N",
                r,
                xytext=thrust_at,
                textcoords="offset points",
                ha="center",
                va="center",
                fontsize=THRUST_FONT,
                zorder=7,
                bbox={"boxstyle": "square,pad=0.05", "fc": "white", "ec": "none", "alpha": 0.55},
            )
        ax.add_patch(mpatches.Circle(c, 0.03, fc="#333", zorder=5))
        depth = bad_parts.get((i, "hub"))
        if depth is not None:
            ax.add_patch(
                mpatches.Circle(
                    c, mod.hub_radius, fc=VIOLATION_COLOUR, alpha=0.45, ec=VIOLATION_COLOUR, lw=2.5, zorder=6
                )
            )
            ax.annotate(
                f"hub {1000 * depth:.0f} mm",
                c,
                xytext=(0, 10),
                textcoords="offset points",
                ha="center",
                va="bottom",
                **violation_style,
            )
        ray = c / max(float(np.linalg.norm(c)), 1e-12)
        at = c + reach * ray
        label_ext = max(label_ext, float(np.abs(at).max()) + 0.25)  # room for the text beside it
        ax.annotate(
            f"module {i + 1}\n{np.degrees(evaluation.theta[i]):.1f}°",
            at,
            fontsize=fonts["module"],
            zorder=8,
            ha="left" if ray[0] > 0.35 else "right" if ray[0] < -0.35 else "center",
            va="bottom" if ray[1] > 0.35 else "top" if ray[1] < -0.35 else "center",
            bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "#888", "alpha": 0.85},
        )
    for i, j, shortfall in bad_pairs:
        (x0, y0), (x1, y1) = centres[i], centres[j]
        ax.plot([x0, x1], [y0, y1], color=VIOLATION_COLOUR, ls="--", lw=2, zorder=8)
        for m in (i, j):
            ax.add_patch(
                mpatches.Circle(centres[m], prob.clearance / 2, fc="none", ec=VIOLATION_COLOUR, lw=2, ls="--", zorder=6)
            )
        # the shortfall beside the pair, outside their rotors (seen from O)
        mid = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        out = mid / max(float(np.linalg.norm(mid)), 1e-12)
        ax.annotate(
            f"{1000 * shortfall:.0f} mm",
            mid + (mod.footprint_radius + 0.04) * out,
            ha="center",
            va="center",
            **violation_style,
        )
    handles = [
        mpatches.Patch(fc="white", ec="#555", label="1–4: rotor number within its module (module 3 rotor 2 …)"),
    ] + [
        mpatches.Patch(
            fc=SPIN_COLOURS[sign],
            alpha=0.4,
            ec=SPIN_COLOURS[sign],
            label=f"rotor turning {turn} seen from above (spin {sign:+d})",
        )
        for sign, turn in ((1, "clockwise"), (-1, "counter-clockwise"))
    ]
    if bad_parts:
        handles.append(
            mpatches.Patch(
                fc=VIOLATION_COLOUR,
                alpha=0.5,
                ec=VIOLATION_COLOUR,
                hatch="xx",
                label="over the payload or inside its gap (mm into the keep-out)",
            )
        )
    if bad_pairs:
        handles.append(
            mpatches.Patch(
                fc="none",
                ec=VIOLATION_COLOUR,
                ls="--",
                lw=2,
                label=f"modules closer than the clearance {1000 * prob.clearance:.0f} mm (mm short)",
            )
        )
    ax.plot(0, 0, "k+", ms=10, mew=1.5, zorder=8, label="reference point O")
    ax.plot(*evaluation.com[:2], "o", mfc="none", mec="m", ms=10, mew=2, zorder=8, label="centre of mass")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.tick_params(labelsize=fonts["ticks"])
    ax.xaxis.label.set_size(fonts["ticks"])
    ax.yaxis.label.set_size(fonts["ticks"])
    ax.set_title(
        title or layout_title(evaluation),
        fontsize=fonts["title"],
        color="black" if report is None or report.buildable else VIOLATION_COLOUR,
    )
    ext = max(np.abs(rotors).max() + mod.propeller_diameter, label_ext)
    ax.set_xlim(-ext, ext)
    ax.set_ylim(-ext, ext)
    return handles + ax.get_legend_handles_labels()[0]


def plot_layout(evaluation, path: str | Path, title: str | None = None) -> Path:
    """Write a figure of one layout (see :func:`draw_layout`) and return the file written.

    Payload outline, rods, module labels (number and angle), rotors (blue/green by spin,
    numbered 1–4 within their module, hover thrust in N), the reference point and the
    centre of mass; keep-out violations in red with their values; the legend sits below
    the axes.

    Parameters
    ----------
    evaluation : Evaluation
        ``Problem.evaluate(theta)`` (or ``design.evaluation``).
    path : str or Path
        Output file; its suffix picks the format (``.png``, ``.pdf``, ``.svg``).  Written
        atomically (:func:`save_figure`, the output policy of :mod:`casadi_codesign.files`).
    title : str, optional
        Replaces the default title (:func:`layout_title`: payload, N, margin, clearance).

    Example::

        from casadi_codesign.plots import plot_layout

        plot_layout(design.evaluation, "layout.png")
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 7.8))
    handles = draw_layout(ax, evaluation, title)
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=2, fontsize=8, frameon=False)
    return save_figure(fig, path)
