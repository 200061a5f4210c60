"""PNG of a sizing table: margin and payload capacity against the number of modules."""

from __future__ import annotations

import numpy as np

from .layout import pyplot, save_figure

__all__ = ["plot_sizing"]


def plot_sizing(result, path) -> object:
    """PNG: margin and max mass against the module count (:class:`~casadi_codesign.study.sizing.SizingResult`)."""
    plt = pyplot()
    rows = result.rows
    n = [r.modules for r in rows]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9.5, 3.8))
    ax1.plot(n, [np.nan if r.margin is None else r.margin for r in rows], "o-", color="#1f5f8b", label="best margin")
    ax1.axhline(result.target_margin, color="#b03a2e", ls="--", lw=1, label=f"target {result.target_margin:g}")
    sm = result.smallest_modules
    if sm is not None:
        ax1.axvline(sm, color="#999999", lw=0.8, ls=":")
    noted = [r for r in rows if getattr(r, "note", "") and r.margin is not None]
    if noted:
        # Rows below the previous count (their note says why): ringed, so the dip is not read as noise.
        ax1.plot(
            [r.modules for r in noted],
            [r.margin for r in noted],
            "o",
            ms=11,
            mfc="none",
            mec="#b03a2e",
            label="below N-1 (see the row's note)",
        )
    ax1.set_xlabel("modules N")
    ax1.set_ylabel(f"margin [std. dev. at W = {result.noise_intensity:g}]")
    ax1.set_title(("worst-case " if result.uncertainty is not None else "") + "saturation margin")
    ax1.legend(fontsize=8)
    ax2.plot(
        n,
        [np.nan if r.max_mass is None else r.max_mass for r in rows],
        "s-",
        color="#1f5f8b",
        label="max mass (target margin)",
    )
    ax2.plot(
        n,
        [np.nan if r.hover_limit_mass is None else r.hover_limit_mass for r in rows],
        "^--",
        color="#7a7a7a",
        label="hover limit (margin 0)",
    )
    ax2.axhline(result.payload_mass, color="#b03a2e", ls="--", lw=1, label=f"payload {result.payload_mass:g} kg")
    ax2.set_xlabel("modules N")
    ax2.set_ylabel("payload mass [kg]")
    ax2.set_title("payload capacity")
    ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.set_xticks(n)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{result.payload}: sizing", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)
