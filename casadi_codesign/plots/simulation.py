"""PNG figures of simulated runs: errors, attitude, rotor thrusts against their limits, Mahalanobis distance."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..vehicle.thrust_module import rotor_label
from .layout import pyplot, save_figure

__all__ = ["plot_run", "plot_runs", "run_conditions", "saturating_rotor"]


#: Roll, pitch, yaw in the attitude panel: red, purple, teal, none of them near the grey
#: dotted zero line (yaw used to be brown, next to a black zero line it was hard to tell apart).
ATTITUDE_COLOURS = ("#d62728", "#7b3fb5", "#17a2b8")
#: The zero-error reference lines of the position and attitude panels.
REFERENCE_COLOUR = "#777777"


def run_conditions(result) -> str:
    """Wind, noise intensity and added mass of a run, in words for a plot title."""
    o = result.options
    if o.wind is None:
        wind = "no wind"
    else:
        wind = f"wind {o.wind.speed:g} m/s toward {math.degrees(o.wind.direction):g}°, gusts σ {o.wind.gust_std:g} m/s"
    W = np.atleast_2d(np.asarray(o.noise_intensity, dtype=float))
    scale = float(W[0, 0])
    if np.allclose(W, scale * np.eye(W.shape[0])):
        noise = "no noise" if scale == 0 else f"noise intensity W = {scale:g}·I"
    else:
        noise = f"noise intensity W (largest diagonal {np.diag(W).max():g})"
    parts = [wind, noise]
    if o.added_mass is not None:
        parts.append(f"{o.added_mass.mass:.3g} kg added at t = {o.added_mass.time:g} s")
    return ", ".join(parts)


def saturating_rotor(result) -> tuple[int, float, float]:
    """``(rotor index, fraction of steps outside the limits, least distance to a limit in N)``.

    The rotor whose command leaves ``[u_min, u_max]`` most often; among rotors that never
    leave it, the one that comes closest to a limit.
    """
    u = result.thrust_command
    if u.size == 0:
        return 0, 0.0, float("nan")
    outside = ((u < result.u_min) | (u > result.u_max)).mean(axis=0)
    slack = np.minimum(u - result.u_min, result.u_max - u).min(axis=0)
    k = int(np.lexsort((slack, -outside))[0])
    return k, float(outside[k]), float(slack[k])


def _event_lines(ax, r, ls: str) -> list[tuple]:
    """Vertical reference lines of a run (step, added mass, divergence), labelled once."""
    ref = r.options.reference
    events = []
    if type(ref).__name__ == "Step":
        events.append((ref.time, f"reference step at t = {ref.time:g} s", "0.4"))
    if r.options.added_mass is not None:
        events.append((r.options.added_mass.time, f"mass added at t = {r.options.added_mass.time:g} s", "purple"))
    if r.status != "ok" and r.time.size:
        events.append((r.time[-1], f"diverged at t = {r.time[-1]:.2f} s", "r"))
    return [(t, label, colour, ls) for t, label, colour in events]


def plot_runs(results: dict, path: str | Path, title: str = "") -> Path:
    """Several runs (``{label: SimulationResult}``) on shared axes.

    Panels: position error, attitude error, every rotor's thrust command against the
    lower and upper limit (the rotor that saturates most drawn bold and named), and
    the least Mahalanobis distance to saturation.  The title carries ``title`` and the
    wind, noise intensity and added mass of the runs; reference lines are labelled.
    """
    plt = pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(11.5, 10.5), sharex=True)
    styles = ["-", "--", ":", "-."]
    run_colours = ["C0", "C1", "C2", "C4"]
    events = []
    for i, (label, r) in enumerate(results.items()):
        ls = styles[i % len(styles)]
        suffix = f" ({label})" if len(results) > 1 else ""
        e = r.error
        for j, (name, c) in enumerate(zip(("x", "y", "z"), ("C0", "C1", "C2"))):
            axes[0].plot(r.time, e[:, j], ls, color=c, lw=1, label=f"{name}{suffix}")
        for j, (name, c) in enumerate(zip(("roll", "pitch", "yaw"), ATTITUDE_COLOURS)):
            axes[1].plot(r.time, np.degrees(e[:, 6 + j]), ls, color=c, lw=1, label=f"{name}{suffix}")
        colour = run_colours[i % len(run_colours)]
        u = r.thrust_command
        axes[2].plot(r.time, u, ls, color=colour, lw=0.5, alpha=0.25)
        if u.size:
            k, frac, slack = saturating_rotor(r)
            n_rot = u.shape[1]
            what = (
                f"outside its limits in {100 * frac:.1f} % of steps"
                if frac > 0
                else f"closest to a limit ({slack:.2f} N)"
            )
            axes[2].plot(r.time, u[:, k], ls, color=colour, lw=1.6, label=f"{rotor_label(k)}{suffix}: {what}")
            axes[2].plot([], [], ls, color=colour, lw=0.5, alpha=0.5, label=f"all {n_rot} rotors{suffix}")
        axes[3].plot(
            r.time, r.mahalanobis, ls, color=colour if len(results) > 1 else "k", lw=1, label=f"least distance{suffix}"
        )
        events += _event_lines(axes[0], r, ls)
    first = next(iter(results.values()))
    axes[2].axhline(first.u_max, color="r", ls="--", lw=1, label=f"upper limit u_h = {first.u_max:g} N")
    axes[2].axhline(first.u_min, color="darkorange", ls="--", lw=1, label=f"lower limit u_l = {first.u_min:g} N")
    for ax, what in ((axes[0], "reference (zero error)"), (axes[1], "reference (zero error)")):
        ax.axhline(0.0, color=REFERENCE_COLOUR, ls=":", lw=0.9, label=what)
    axes[3].axhline(0.0, color="r", lw=0.8, label="saturation facet (distance 0)")
    seen = set()
    for t, label, colour, ls in events:
        for ax in axes:
            ax.axvline(t, color=colour, ls=ls, lw=0.9, label=label if label not in seen and ax is axes[0] else None)
        seen.add(label)
    axes[0].set_ylabel("position error [m]")
    axes[1].set_ylabel("attitude error [deg]")
    axes[2].set_ylabel("rotor thrust command [N]")
    axes[3].set_ylabel(
        f"least Mahalanobis distance\nto saturation [σ at W = {first.options.mahalanobis_intensity:g}·I]"
    )
    axes[3].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        # beside the panel, never over the data
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    conditions = {run_conditions(r) for r in results.values()}
    lines = [title] if title else []
    lines += (
        sorted(conditions)
        if len(conditions) == 1
        else [f"{label}: {run_conditions(r)}" for label, r in results.items()]
    )
    axes[0].set_title("\n".join(lines), fontsize=9)
    fig.align_ylabels(axes)
    return save_figure(fig, path)


def plot_run(result, path: str | Path, title: str = "") -> Path:
    """One run: see :func:`plot_runs`."""
    return plot_runs({result.controller: result}, path, title)
