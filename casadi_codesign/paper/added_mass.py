"""The added mass: a point mass attached in flight, and how each layout rejects it (panels A and B)."""

from __future__ import annotations

import numpy as np

from ..simulation import added_mass_metrics, default_added_mass_position, scenario_options
from .cases import ADDED_MASS_FRACTION, MAIN, READINGS
from .figures import side_by_side
from .findings import AGREES, DISAGREES, beyond_unless_agrees, verdict_direction
from .flights import loop_for, nominal_intensity

__all__ = ["FAILURE_EFFECTS", "added_mass_experiment", "added_mass_position", "nearest_module"]

ADDED_MASS_HEADER = [
    "reading",
    "payload",
    "controller",
    "layout",
    "mass [kg]",
    "status",
    "peak deviation [m]",
    "peak attitude [deg]",
    "recovery [s]",
    "steady offset [m]",
    "thrust spread before [N]",
    "thrust spread after [N]",
    "nearest module",
    "nearest module thrust rise [N]",
    "min Mahalanobis after",
    "diverged with noise",
]
#: What a layout's failure to re-stabilise (or to withstand the wind) needs beyond the model.
FAILURE_EFFECTS = (
    "disturbances beyond white noise and the drag model (the flight space's recirculation, the magnet's "
    "impact), motor lag, command delays and estimate noise (rerun with the lags below)"
)
#: The metrics compared as "S-opt. − Opt." (the optimal better when positive): key, claim, unit.
COMPARED = (
    ("peak_attitude_deviation_deg", "lower attitude oscillation (peak roll/pitch, S-opt. − Opt.)", " °"),
    ("recovery_time", "recovers more quickly (recovery time, S-opt. − Opt.)", " s"),
    ("module_thrust_spread_after", "more even thrust (module thrust spread after, S-opt. − Opt.)", " N"),
)


def added_mass_position(payload) -> tuple[tuple[float, float, float], str]:
    """Where the mass goes: the package's default (two thirds of the way to the outline at 45°, 2 cm
    under the panel) when that point is on the panel; otherwise (panel B, whose notch it falls in) the
    middle of the panel's nearest stretch at the same height."""
    from matplotlib.path import Path as MplPath

    pos = default_added_mass_position(payload)
    outline = MplPath(payload.outline)
    if outline.contains_point(pos[:2]):
        return pos, "two thirds of the way to the outline at 45°"
    xs = np.linspace(payload.outline[:, 0].min(), payload.outline[:, 0].max(), 4001)
    inside = outline.contains_points(np.column_stack([xs, np.full_like(xs, pos[1])]))
    edges = np.flatnonzero(np.diff(np.r_[0, inside.astype(int), 0]))
    runs = [(xs[a], xs[b - 1]) for a, b in zip(edges[::2], edges[1::2])]
    lo, hi = min(runs, key=lambda r: min(abs(r[0] - pos[0]), abs(r[1] - pos[0])))
    return (0.5 * (lo + hi), pos[1], pos[2]), (
        "the 45° point falls in the notch: moved to the middle of the nearest part of the panel at the same height"
    )


def nearest_module(ev, position) -> int:
    """Index of the module whose centre is closest (horizontally) to ``position``."""
    centres = ev.module_centres[:2].T
    return int(np.argmin(np.linalg.norm(centres - np.asarray(position[:2]), axis=1)))


def _fly(args, ev, name, controller, W):
    """The noise-free run with its metrics, the module nearest the mass, and the statuses of the noisy runs."""
    loop = loop_for(ev, controller)
    pos, _ = added_mass_position(ev.problem.payload)
    opts = scenario_options(
        "added-mass",
        ev,
        duration=args.mass_duration,
        noise_intensity=0.0,
        added_mass_fraction=ADDED_MASS_FRACTION[name],
        added_mass_position=pos,
    )
    r = loop.run(opts)
    m = added_mass_metrics(r) if r.status == "ok" else {}
    near = nearest_module(ev, opts.added_mass.position)
    noisy = [
        loop.run(
            scenario_options(
                "added-mass",
                ev,
                duration=args.mass_duration,
                seed=s,
                noise_intensity=W,
                added_mass_position=pos,
                added_mass_fraction=ADDED_MASS_FRACTION[name],
            )
        ).status
        for s in range(args.mass_runs)
    ]
    return (r, m, near, noisy), opts.added_mass.mass


def _row(reading, name, controller, key, mass, flown) -> list:
    r, m, near, noisy = flown
    after = m.get("module_thrust_after", [])
    before = m.get("module_thrust_before", [])
    return [
        reading,
        name,
        controller,
        key,
        round(mass, 4),
        r.status,
        m.get("peak_position_deviation"),
        m.get("peak_attitude_deviation_deg"),
        m.get("recovery_time"),
        m.get("steady_offset"),
        m.get("module_thrust_spread_before"),
        m.get("module_thrust_spread_after"),
        near + 1,
        after[near] - before[near] if after and before else None,
        m.get("min_mahalanobis_after"),
        f"{sum(s != 'ok' for s in noisy)}/{len(noisy)}",
    ]


def _ratio_verdict(ratio: float) -> tuple[str, str]:
    if 1.5 <= ratio <= 2.5:
        return "agrees", "ratio within 1.5–2.5"
    if ratio > 1:
        return "agrees in direction only", "sub-optimal larger, not double"
    return "disagrees", "the optimal deviates as much or more"


def _metric_findings(findings, p, ms, mo) -> None:
    for metric, claim, unit in COMPARED:
        if ms.get(metric) is None or mo.get(metric) is None:
            only_sub = ms.get(metric) is None and mo.get(metric) is not None
            findings.add(
                f"Added mass {p} (LQI): {claim}",
                "optimal better",
                None,
                None,
                None,
                (AGREES, "the sub-optimal does not recover within the run, the optimal does")
                if only_sub
                else (DISAGREES, "the metric is undefined for the optimal (no recovery within the run)"),
                unit,
            )
            continue
        d = ms[metric] - mo[metric]
        findings.add(
            f"Added mass {p} (LQI): {claim}",
            "optimal better",
            None,
            d,
            0.0,
            verdict_direction(True, d, 0.0, max(abs(ms[metric]), abs(mo[metric]))),
            unit,
        )


def _panel_findings(findings, res, name) -> None:
    """The paper's added-mass claims for one panel (LQI, main reading, the unit reading beside)."""
    p = name[-1].upper()
    (_, ms, ns, noisy_s), (_, mo, no, _) = res[(MAIN, name, "lqi", "sub")], res[(MAIN, name, "lqi", "opt")]
    u = (res[("unit", name, "lqi", "sub")], res[("unit", name, "lqi", "opt")])
    if ms and mo:
        ratio = ms["peak_position_deviation"] / mo["peak_position_deviation"]
        ur = u[0][1]["peak_position_deviation"] / u[1][1]["peak_position_deviation"] if u[0][1] and u[1][1] else None
        findings.add(
            f"Added mass {p} (LQI): the sub-optimal's peak deviation is nearly double the optimal's "
            "(ratio S-opt./Opt.)",
            "≈ 2",
            None,
            ratio,
            0.0,
            _ratio_verdict(ratio),
            "",
            unit_reading=None if ur is None else (ur, 0.0),
        )
        _metric_findings(findings, p, ms, mo)
        rise_s = ms["module_thrust_after"][ns] - ms["module_thrust_before"][ns]
        rise_o = mo["module_thrust_after"][no] - mo["module_thrust_before"][no]
        findings.add(
            f"Added mass {p} (LQI): the module nearest the mass works harder in the sub-optimal layout "
            "(rise of its steady thrust, S-opt. − Opt.)",
            "higher in S-opt.",
            None,
            rise_s - rise_o,
            0.0,
            verdict_direction(True, rise_s - rise_o, 0.0, max(abs(rise_s), abs(rise_o))),
            " N",
        )
        d = mo["min_mahalanobis_after"] - ms["min_mahalanobis_after"]
        findings.add(
            f"Added mass {p} (LQI): the optimal keeps a larger Mahalanobis distance (min after, Opt. − S-opt.)",
            "greater for the optimal",
            None,
            d,
            0.0,
            verdict_direction(True, d, 0.0, max(abs(ms["min_mahalanobis_after"]), abs(mo["min_mahalanobis_after"]))),
            " σ",
        )
    if name == "panel-b":
        n_div = sum(s != "ok" for s in noisy_s)
        findings.add(
            "Added mass B: the sub-optimal layout mostly fails to re-stabilise (LQI, nominal noise)",
            "most of the time",
            None,
            f"{n_div} of {len(noisy_s)} runs diverged",
            None,
            beyond_unless_agrees(
                ("agrees", "most runs diverge")
                if n_div > len(noisy_s) / 2
                else ("disagrees", "the sub-optimal layout recovers in this model"),
                FAILURE_EFFECTS,
            ),
        )


def added_mass_experiment(args, report, lays, findings):
    """A mass attached at t = 2 s on panels A and B: both readings, controllers and layouts."""
    rows, res = [], {}
    for reading in READINGS:
        W = nominal_intensity(reading)
        for name in ("panel-a", "panel-b"):
            for controller in ("lqi", "lqr"):
                for key in ("sub", "opt"):
                    flown, mass = _fly(args, lays[reading][name][key], name, controller, W)
                    res[(reading, name, controller, key)] = flown
                    rows.append(_row(reading, name, controller, key, mass, flown))
    where = "; ".join(
        f"{name}: ({', '.join(f'{c:.3f}' for c in added_mass_position(lays[MAIN][name]['opt'].problem.payload)[0])}) m, "
        f"{added_mass_position(lays[MAIN][name]['opt'].problem.payload)[1]}"
        for name in ADDED_MASS_FRACTION
    )
    report.section(
        "Added mass (disturbance rejection)",
        "A point mass (10 % of the total on A, 7 % on B) is attached at t = 2 s 2 cm under the panel ("
        f"payload frame, {where}); the controller keeps its design gain. Noise-free run "
        "(deterministic), plus the number of runs with nominal noise (seeds 0…) that diverge. Peak "
        "deviation of position and attitude after attachment; recovery: within 10 % of the peak "
        "deviation from the final steady state; steady offset: mean position error over the last tenth; "
        "thrust spread: max − min of the per-module mean thrusts; nearest module: the one closest to the "
        "mass, and the rise of its steady thrust.",
    )
    report.table("added_mass", ADDED_MASS_HEADER, rows)
    report.data["added_mass"] = rows
    for name in ("panel-a", "panel-b"):
        _panel_findings(findings, res, name)
        ex = {"S-opt.": res[(MAIN, name, "lqi", "sub")][0], "Opt.": res[(MAIN, name, "lqi", "opt")][0]}
        fn = f"added_mass_{name}.png"
        side_by_side(
            ex,
            report.out / fn,
            f"{name}: {ADDED_MASS_FRACTION[name]:.0%} of the total mass added at t = 2 s "
            f"(LQI, noise-free, {MAIN} reading)",
            event=2.0,
        )
        report.figure(
            fn,
            f"{name}, added mass: sub-optimal (left) and optimal (right); dashed line: attachment; "
            "thrust: mean per module with the band of its four rotors; bottom: least Mahalanobis "
            "distance (paper Fig. 9).",
        )
    return res
