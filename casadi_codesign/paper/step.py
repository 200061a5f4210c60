"""The reference step on panel A: overshoot and settling of both layouts, LQR and LQI, noise-free."""

from __future__ import annotations

import numpy as np

from ..simulation import scenario_options, step_metrics
from .cases import MAIN, READINGS
from .figures import step_figure
from .findings import beyond_unless_agrees, verdict_direction
from .flights import loop_for

__all__ = ["SAME_DAMPING", "horizontal_mode", "step_experiment", "step_verdict"]

STEP_HEADER = [
    "reading",
    "controller",
    "layout",
    "overshoot [%]",
    "settling time [s]",
    "rise time [s]",
    "peak |z error| [m]",
    "peak |pitch| [deg]",
    "steady offset [m]",
    "saturation fraction",
    "status",
]


def horizontal_mode(ev) -> tuple[float, float]:
    """Natural frequency (rad/s) and damping ratio of the oscillatory closed-loop mode that dominates the
    response of x to a step of the x reference (largest |residue/λ| of that transfer, repeated eigenvalues
    grouped)."""
    Af = ev.A - ev.B @ ev.K
    lam, V = np.linalg.eig(Af)
    b = np.linalg.solve(V, ev.B @ ev.K[:, 0])  # input direction of the x-reference step, modal coordinates
    contribution = np.abs(V[0] * b / lam)
    groups: dict = {}
    for i in np.flatnonzero(lam.imag > 1e-9):
        key = (round(lam[i].real, 6), round(lam[i].imag, 6))
        groups[key] = groups.get(key, 0.0) + contribution[i]
    re, im = max(groups, key=groups.get)
    mode = complex(re, im)
    return float(abs(mode)), float(-mode.real / abs(mode))


#: Below this difference of damping ratio the linear x loops of the two layouts respond alike.
SAME_DAMPING = 0.01


def step_verdict(verdict, same_damping: bool):
    """A step verdict: "beyond the model" for a contrary result where the linear loops have the same damping."""
    if not same_damping:
        return verdict
    return beyond_unless_agrees(
        verdict,
        "a layout-dependent damping, which the linear x loop does not have (both layouts' x modes have the "
        "same damping ratio): motor lag or command delays acting on layouts of different bandwidth",
    )


def _step_findings(findings, res, same_damping: bool) -> None:
    for controller in ("lqr", "lqi"):
        (_, ms), (_, mo) = res[(MAIN, controller, "sub")], res[(MAIN, controller, "opt")]
        (_, ums), (_, umo) = res[("unit", controller, "sub")], res[("unit", controller, "opt")]
        d = ms["overshoot_percent"] - mo["overshoot_percent"]
        findings.add(
            f"Step A ({controller.upper()}): the optimal has less overshoot (S-opt. − Opt.)",
            "lower overshoot",
            None,
            d,
            0.0,
            step_verdict(
                verdict_direction(True, d, 0.0, max(ms["overshoot_percent"], mo["overshoot_percent"])), same_damping
            ),
            " pp",
            unit_reading=(ums["overshoot_percent"] - umo["overshoot_percent"], 0.0),
        )
        if ms["settling_time"] is not None and mo["settling_time"] is not None:
            d = ms["settling_time"] - mo["settling_time"]
            ud = (
                None
                if ums["settling_time"] is None or umo["settling_time"] is None
                else (ums["settling_time"] - umo["settling_time"], 0.0)
            )
            findings.add(
                f"Step A ({controller.upper()}): the optimal settles faster (S-opt. − Opt., ±5 % band)",
                "faster transient; S-opt. not recovered after 6 s",
                None,
                d,
                0.0,
                step_verdict(
                    verdict_direction(True, d, 0.0, max(ms["settling_time"], mo["settling_time"])), same_damping
                ),
                " s",
                unit_reading=ud,
            )


def step_experiment(args, report, lays, findings):
    """1 m step of the x reference on panel A for both readings, controllers and layouts."""
    rows, res = [], {}
    for reading in READINGS:
        for controller in ("lqr", "lqi"):
            for key in ("sub", "opt"):
                ev = lays[reading]["panel-a"][key]
                r = loop_for(ev, controller).run(
                    scenario_options("step", ev, duration=args.step_duration, noise_intensity=0.0)
                )
                m = step_metrics(r)
                res[(reading, controller, key)] = (r, m)
                rows.append(
                    [
                        reading,
                        controller,
                        key,
                        m["overshoot_percent"],
                        m["settling_time"],
                        m["rise_time"],
                        float(np.max(np.abs(r.error[:, 2]))),
                        float(np.degrees(np.max(np.abs(r.state[:, 7])))),
                        m["steady_offset"],
                        r.saturation_fraction,
                        r.status,
                    ]
                )
    report.section(
        "Reference step (panel A)",
        "1 m step of the x reference at t = 1 s, noise-free (deterministic: "
        "no seed dependence). Settling: last entry into the ±5 % band; rise: 10–90 %.",
    )
    report.table("step", STEP_HEADER, rows)
    (_, z_sub), (_, z_opt) = (horizontal_mode(lays[MAIN]["panel-a"][key]) for key in ("sub", "opt"))
    _step_findings(findings, res, abs(z_sub - z_opt) < SAME_DAMPING)
    step_figure(res, report.out / "step_panel-a.png")
    report.figure(
        "step_panel-a.png",
        "Panel A, 1 m step in x: x(t), z(t) and the x–z path (paper Fig. 7); red "
        "sub-optimal, blue optimal, solid LQR, dashed LQI.",
    )
    report.data["step"] = rows
    return res
