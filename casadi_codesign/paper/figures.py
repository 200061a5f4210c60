"""The report's figures: layouts, runs side by side, the step, the circle, H2 vs H∞, sensitivity and covariance.

Each function draws from numbers the experiments have already computed and saves one PNG
through :func:`casadi_codesign.plots.layout.save_figure`; none runs a simulation.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from ..plots.layout import draw_layout, pyplot, save_figure
from .cases import CHANNELS, MAIN, PANELS, UNITS
from .flights import channel_values
from .report import pm
from .statistics import mean_se

__all__ = [
    "circle_figure",
    "covariance_figure",
    "hinf_figure",
    "layouts_figure",
    "sensitivity_figure",
    "side_by_side",
    "step_figure",
]


def layouts_figure(lay: dict, marks: dict, path: Path) -> Path:
    """Optimal (top) and sub-optimal (bottom) layouts of every panel; ``marks[panel]``: the added mass's place."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(14, 10.5), layout="constrained")
    for j, name in enumerate(PANELS):
        for i, key in enumerate(("opt", "sub")):
            ev = lay[name][key]
            label = "optimal" if key == "opt" else f"sub-optimal ({lay[name]['sub_label']})"
            draw_layout(axes[i, j], ev, textwrap.fill(f"{name} {label}", 40) + f"\nmargin {ev.margin_closed_form:.4f}")
            if name in marks:
                pos = marks[name]
                axes[i, j].plot(pos[0], pos[1], "x", color="red", ms=14, mew=3, zorder=9, label="added mass")
    # One legend for the figure, below the panels: a legend inside an axes covers a module's label.
    seen: dict = {}
    for ax in axes.flat:
        for handle, text in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(text, handle)
    fig.legend(list(seen.values()), list(seen), loc="outside lower center", ncol=len(seen), fontsize=9, frameon=False)
    fig.suptitle(
        f"Layouts under the {MAIN} disturbance reading (top: optimal, bottom: sub-optimal); rotor labels: "
        "hover thrust in N; red cross: where the mass is added",
        fontsize=10,
    )
    return save_figure(fig, path)


def sensitivity_figure(paper: dict, bars: dict, path: Path) -> Path:
    """Per panel, the paper's Table II improvements (``paper[panel]``) and predicted ones (``bars[panel]``:
    ``(label, six values)``, at most six)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(14, 4.8), layout="constrained")
    width = 0.8 / 7
    for ax, name in zip(axes, ("panel-a", "panel-b")):
        ax.bar(np.arange(6) - 0.4 + width / 2, paper[name], width, color="k", label="paper (Table II)")
        for k, (label, pred) in enumerate(bars[name], 1):
            ax.bar(np.arange(6) - 0.4 + width * (k + 0.5), pred, width, color=f"C{k - 1}", label=label)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xticks(np.arange(6), CHANNELS)
        ax.set_ylabel("RMSE improvement of the optimal [%]")
        ax.set_title(f"{name}: paper vs predicted (S2)", fontsize=10)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7, loc="upper right")
    return save_figure(fig, path)


def step_figure(res: dict, path: Path) -> Path:
    """Panel A's step: x(t), z(t) and the x–z path of the main reading's runs ``res[(reading, controller, key)]``."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), layout="constrained")
    colours = {"sub": "C3", "opt": "C0"}
    for (reading, controller, key), (r, _) in res.items():
        if reading != MAIN:
            continue
        ls = "-" if controller == "lqr" else "--"
        lab = f"{'S-opt.' if key == 'sub' else 'Opt.'} {controller.upper()}"
        axes[0].plot(r.time, r.state[:, 0], ls, color=colours[key], label=lab)
        axes[1].plot(r.time, r.state[:, 2], ls, color=colours[key], label=lab)
        axes[2].plot(r.state[:, 0], r.state[:, 2], ls, color=colours[key], label=lab)
    r = list(res.values())[-1][0]
    axes[0].plot(r.time, r.reference[:, 0], "k:", label="reference")
    axes[0].set_ylabel("x [m]")
    axes[1].set_ylabel("z [m]")
    axes[2].set_xlabel("x [m]")
    axes[2].set_ylabel("z [m]")
    for ax in axes[:2]:
        ax.set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Panel A, 1 m step in x, noise-free, {MAIN} reading", fontsize=10)
    return save_figure(fig, path)


def circle_figure(res: dict, path: Path) -> Path:
    """Panel C's circle: horizontal paths of seed 0; ``res[key] = (per-seed RMS errors, example run)``."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.4), sharex=True, sharey=True)
    for ax, key, colour in zip(axes, ("sub", "opt"), ("C3", "C0")):
        vals, r = res[key]
        ax.plot(r.reference[:, 0], r.reference[:, 1], "k:", label="reference")
        ax.plot(r.state[:, 0], r.state[:, 1], color=colour, lw=1, label="flown (seed 0)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_title(
            f"{'sub-optimal' if key == 'sub' else 'optimal'}: RMS error {pm(*mean_se(vals), 3)} m",
            fontsize=9,
        )
        ax.legend(fontsize=7, loc="lower left")
    axes[0].set_ylabel("y [m]")
    return save_figure(fig, path)


def hinf_figure(labels: list[str], recs: dict, path: Path, title: str = "") -> Path:
    """RMSE per axis (mean ± SE) and saturation fraction of each controller's hover record ``recs[label]``.

    ``title`` (e.g. the layout and γ* with its closed form) heads the figure.
    """
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.2), gridspec_kw={"width_ratios": [3, 1]}, layout="constrained")
    width = 0.8 / len(labels)
    for i, label in enumerate(labels):
        vals = [mean_se(channel_values(recs[label], c)) for c in CHANNELS]
        n_div = sum(st != "ok" for st in recs[label]["status"])
        axes[0].bar(
            np.arange(6) - 0.4 + width * (i + 0.5),
            [v[0] or 0 for v in vals],
            width,
            yerr=[v[1] or 0 for v in vals],
            color=f"C{i}",
            capsize=2,
            label=label + (f" ({n_div} of {len(recs[label]['status'])} runs diverged)" if n_div else ""),
        )
        for k, v in enumerate(vals):
            if v[0] is None:
                axes[0].text(
                    k - 0.4 + width * (i + 0.5),
                    0.02,
                    "diverged",
                    rotation=90,
                    ha="center",
                    va="bottom",
                    fontsize=7,
                    color=f"C{i}",
                    transform=axes[0].get_xaxis_transform(),
                )
        axes[1].bar(i, mean_se(recs[label]["saturation"])[0], color=f"C{i}")
    axes[0].set_xticks(np.arange(6), [f"{c} [{UNITS[c]}]" for c in CHANNELS])
    axes[0].set_yscale("log")
    axes[0].set_ylabel("RMSE")
    axes[0].legend(fontsize=7)
    axes[0].grid(alpha=0.3, axis="y")
    axes[1].set_xticks(range(len(labels)), [c.replace(" (LQR)", "") for c in labels], rotation=30, fontsize=7)
    axes[1].set_ylabel("saturation fraction")
    axes[1].grid(alpha=0.3, axis="y")
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


def covariance_figure(points: list[dict], path: Path) -> Path:
    """Empirical against predicted variances on log axes; each point set: ``predicted``, ``empirical``
    (already divided by W), ``marker``, ``color``, ``label``."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    for p in points:
        ax.loglog(p["predicted"], p["empirical"], p["marker"], color=p["color"], mfc="none", label=p["label"])
    lim = ax.get_xlim()
    ax.plot(lim, lim, "k:", lw=1, label="empirical = predicted")
    ax.set_xlabel("predicted variance / W (Lyapunov S2)")
    ax.set_ylabel("empirical variance / W")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper left")
    return save_figure(fig, path)


# ---------------------------------------------------------------------- runs side by side
def _smoothed(smooth: float):
    from scipy.ndimage import uniform_filter1d

    def filt(a, r):
        w = int(round(smooth / r.options.control_period))
        return uniform_filter1d(a, size=w, axis=0, mode="nearest") if w > 1 else a

    return filt


def _run_column(axes, r, label: str, filt) -> None:
    """One run's position error, attitude error and module thrusts (mean line, band of its rotors)."""
    e = r.error
    for k, (name, c) in enumerate(zip(("x", "y", "z"), ("C0", "C1", "C2"))):
        axes[0].plot(r.time, e[:, k], color=c, lw=0.8, label=name)
    for k, (name, c) in enumerate(zip(("roll", "pitch", "yaw"), ("C3", "C4", "C5"))):
        axes[1].plot(r.time, np.degrees(e[:, 6 + k]), color=c, lw=0.8, label=name)
    thrust = filt(r.thrust_applied, r).reshape(r.time.size, -1, 4)
    for m in range(thrust.shape[1]):
        axes[2].fill_between(r.time, thrust[:, m].min(axis=1), thrust[:, m].max(axis=1), color=f"C{m}", alpha=0.2, lw=0)
        axes[2].plot(r.time, thrust[:, m].mean(axis=1), color=f"C{m}", lw=1, label=f"module {m + 1}")
    axes[0].set_title(f"{label}" + ("" if r.status == "ok" else f" ({r.status}: {r.message})"), fontsize=10)


def _mahalanobis_line(bottom, r, label: str, colour: str, smooth: float, filt) -> None:
    if smooth:
        bottom.plot(r.time, r.mahalanobis, color=colour, lw=0.5, alpha=0.25)
    bottom.plot(
        r.time,
        filt(r.mahalanobis, r),
        color=colour,
        lw=1.2,
        label=label + (f" ({smooth:g} s moving average)" if smooth else ""),
    )


def _grid_axes(fig, n: int):
    gs = fig.add_gridspec(4, n, hspace=0.35, wspace=0.12)
    axes = np.empty((3, n), dtype=object)
    for j in range(n):
        for i in range(3):
            axes[i, j] = fig.add_subplot(
                gs[i, j], sharex=axes[0, 0] if (i or j) else None, sharey=axes[i, 0] if j else None
            )
    return axes, fig.add_subplot(gs[3, :], sharex=axes[0, 0])


def _label_axes(plt, axes, bottom, n: int, event, smooth: float) -> None:
    for j in range(n):
        if event is not None:
            for ax in axes[:, j]:
                ax.axvline(event, color="k", ls="--", lw=0.8)
        for i in range(3):
            axes[i, j].grid(alpha=0.3)
            if j:
                plt.setp(axes[i, j].get_yticklabels(), visible=False)
    if event is not None:
        bottom.axvline(event, color="k", ls="--", lw=0.8, label="mass attached")
    axes[0, 0].set_ylabel("position error [m]")
    axes[1, 0].set_ylabel("attitude error [deg]")
    axes[2, 0].set_ylabel(
        "thrust per rotor [N]\n(module mean, rotor band)" + (f"\n{smooth:g} s moving average" if smooth else "")
    )
    for i in range(3):
        axes[i, -1].legend(fontsize=7, loc="upper right", ncol=3)
    bottom.set_ylabel("least Mahalanobis\ndistance to saturation")
    bottom.axhline(0.0, color="0.4", ls=":", lw=0.8)
    bottom.set_xlabel("time [s]")
    bottom.grid(alpha=0.3)
    bottom.legend(fontsize=8, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=n + 1, frameon=False)


def side_by_side(results: dict, path: Path, title: str, event: float | None = None, smooth: float = 0.0) -> Path:
    """Runs in columns (shared axes): position error, attitude error, module thrust (mean line with the band
    of its rotors), and one bottom row with every run's least Mahalanobis distance in distinct colours.

    ``smooth`` (s): moving-average window applied to the thrusts and the Mahalanobis distance (the raw
    distance is drawn faintly behind), so noisy runs stay readable.
    """
    plt = pyplot()
    filt = _smoothed(smooth)
    labels = list(results)
    fig = plt.figure(figsize=(6.0 * len(labels), 10))
    axes, bottom = _grid_axes(fig, len(labels))
    run_colours = ["C3", "C0", "C2", "C4"]
    for j, label in enumerate(labels):
        r = results[label]
        _run_column(axes[:, j], r, label, filt)
        _mahalanobis_line(bottom, r, label, run_colours[j % len(run_colours)], smooth, filt)
        if r.status != "ok" and r.time.size:
            for ax in axes[:, j]:
                ax.axvline(r.time[-1], color="r", lw=1)
    _label_axes(plt, axes, bottom, len(labels), event, smooth)
    fig.suptitle(title, fontsize=11)
    return save_figure(fig, path)
