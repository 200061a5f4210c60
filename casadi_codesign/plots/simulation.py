"""PNG figures of simulated runs: errors, attitude, module thrusts and the Mahalanobis distance over time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .layout import pyplot, save_figure

__all__ = ["plot_run", "plot_runs"]


def plot_runs(results: dict, path: str | Path, title: str = "") -> Path:
    """Several runs (``{label: SimulationResult}``) on shared axes: position error, attitude,
    per-module applied thrust, and the least Mahalanobis distance to saturation."""
    plt = pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    styles = ["-", "--", ":", "-."]
    for i, (label, r) in enumerate(results.items()):
        ls = styles[i % len(styles)]
        e = r.error
        for j, (name, c) in enumerate(zip(("x", "y", "z"), ("C0", "C1", "C2"))):
            axes[0].plot(r.time, e[:, j], ls, color=c, lw=1, label=f"{name} ({label})")
        for j, (name, c) in enumerate(zip(("roll", "pitch", "yaw"), ("C3", "C4", "C5"))):
            axes[1].plot(r.time, np.degrees(e[:, 6 + j]), ls, color=c, lw=1, label=f"{name} ({label})")
        thrust = r.module_thrust()
        for j in range(thrust.shape[1]):
            axes[2].plot(r.time, thrust[:, j], ls, color=f"C{j}", lw=1, label=f"module {j + 1} ({label})")
        axes[3].plot(r.time, r.mahalanobis, ls, color="k", lw=1, label=label)
        if r.status != "ok" and r.time.size:
            for ax in axes:
                ax.axvline(r.time[-1], color="r", ls=ls, lw=1)
    axes[0].set_ylabel("position error [m]")
    axes[1].set_ylabel("attitude error [deg]")
    axes[2].set_ylabel("module thrust [N]")
    axes[3].set_ylabel("min Mahalanobis\nto saturation")
    axes[3].axhline(0.0, color="r", lw=0.8)
    axes[3].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=3, loc="upper right")
    if title:
        axes[0].set_title(title, fontsize=9)
    return save_figure(fig, path)


def plot_run(result, path: str | Path, title: str = "") -> Path:
    """One run: see :func:`plot_runs`."""
    return plot_runs({result.controller: result}, path, title)
