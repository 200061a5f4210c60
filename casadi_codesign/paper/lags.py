"""The claims the model could not reproduce, rerun with the lags real vehicles have.

The wind failure of panel B's sub-optimal layout, the step's overshoot and settling on panel A, and panel B's
failure to re-stabilise after the added mass are flown again with a first-order motor lag, a command delay and
state-estimate noise (:class:`casadi_codesign.simulation.ActuatorDynamics`) at the two ends of their typical
ranges, and judged by the same rules as the findings.  A verdict that changes says the lag is what the
lag-free model lacked; one that does not says the paper's result needs more than these lags.
"""

from __future__ import annotations

from ..control.lqr import INTEGRAL_WEIGHT, lqi_design_gain
from ..simulation import TYPICAL_ESTIMATE_NOISE, ActuatorDynamics, ClosedLoop, scenario_options, step_metrics
from .added_mass import FAILURE_EFFECTS, added_mass_position
from .cases import ADDED_MASS_FRACTION, MAIN
from .findings import beyond_unless_agrees, verdict_direction
from .flights import nominal_intensity
from .report import fmt
from .statistics import mean_se

__all__ = ["LAG_SETTINGS", "lags_experiment"]

#: The lags flown: the typical middle and the slow end of the ranges in ``ActuatorDynamics``' docstring.
LAG_SETTINGS = {
    "typical (τ 30 ms, δ 15 ms)": ActuatorDynamics(0.030, 0.015, TYPICAL_ESTIMATE_NOISE),
    "slow (τ 50 ms, δ 20 ms)": ActuatorDynamics(0.050, 0.020, tuple(2 * v for v in TYPICAL_ESTIMATE_NOISE)),
}


def _loop(ev, controller, act):
    if controller == "lqi":
        return ClosedLoop(ev, integral=lqi_design_gain(ev, INTEGRAL_WEIGHT), actuators=act)
    return ClosedLoop(ev, actuators=act)


def _failures(ev, scenario, act, seeds, duration, **kw) -> tuple[int, float]:
    """Diverged runs and the mean saturation fraction over ``seeds``."""
    loop = _loop(ev, "lqi", act)
    runs = [loop.run(scenario_options(scenario, ev, duration=duration, seed=s, **kw)) for s in seeds]
    return sum(r.status != "ok" for r in runs), float(mean_se([r.saturation_fraction for r in runs])[0])


def _failure_row(claim, setting, n_div, n, sat, n_opt):
    verdict = beyond_unless_agrees(
        ("agrees", "most runs diverge")
        if n_div > n / 2
        else ("disagrees", "the sub-optimal layout survives with the lags too"),
        FAILURE_EFFECTS.split(", motor lag")[0],
    )
    return [setting, claim, f"{n_div} of {n} diverged (optimal {n_opt}), saturated {sat:.1%}"], verdict


def _step_rows(lay, setting, act, duration) -> list:
    """Overshoot and settling of both panel-A layouts with the lags, noise-free (estimate noise off)."""
    quiet = ActuatorDynamics(act.motor_time_constant, act.delay)
    out = []
    for controller in ("lqr", "lqi"):
        m = {}
        for key in ("sub", "opt"):
            ev = lay["panel-a"][key]
            r = _loop(ev, controller, quiet).run(scenario_options("step", ev, duration=duration, noise_intensity=0.0))
            m[key] = step_metrics(r) if r.status == "ok" else None
        for metric, claim in (("overshoot_percent", "has less overshoot"), ("settling_time", "settles faster")):
            s, o = (None if m[k] is None else m[k][metric] for k in ("sub", "opt"))
            d = None if s is None or o is None else s - o
            scale = max(abs(s or 0.0), abs(o or 0.0))
            v = beyond_unless_agrees(
                verdict_direction(True, d, 0.0, scale), "more than a motor lag and a command delay"
            )
            out.append(
                (
                    [
                        setting,
                        f"Step A ({controller.upper()}): the optimal {claim}",
                        f"S-opt. {fmt(s, 3)}, Opt. {fmt(o, 3)}",
                    ],
                    v,
                )
            )
    return out


def _previous(findings, prefix: str) -> str:
    rows = [r for r in findings.rows if r["claim"].startswith(prefix)]
    return rows[0]["verdict"] if rows else "—"


def lags_experiment(args, report, lays, findings):
    """The wind, step and added-mass claims with each of :data:`LAG_SETTINGS`; rows and changed verdicts."""
    lay = lays[MAIN]
    W = nominal_intensity(MAIN)
    seeds = range(max(2, min(args.runs, args.lag_runs)))
    rows, data = [], []
    for setting, act in LAG_SETTINGS.items():
        checks = []
        sub, opt = lay["panel-b"]["sub"], lay["panel-b"]["opt"]
        n_div, sat = _failures(sub, "wind", act, seeds, args.hover_duration, noise_intensity=W)
        n_opt, _ = _failures(opt, "wind", act, seeds, args.hover_duration, noise_intensity=W)
        wind = "Table III B: the sub-optimal layout cannot withstand the wind (with LQI)"
        checks.append(_failure_row(wind, setting, n_div, len(seeds), sat, n_opt))
        pos, _ = added_mass_position(sub.problem.payload)
        kw = dict(noise_intensity=W, added_mass_fraction=ADDED_MASS_FRACTION["panel-b"], added_mass_position=pos)
        n_div, sat = _failures(sub, "added-mass", act, seeds, args.mass_duration, **kw)
        n_opt, _ = _failures(opt, "added-mass", act, seeds, args.mass_duration, **kw)
        mass = "Added mass B: the sub-optimal layout mostly fails to re-stabilise"
        checks.append(_failure_row(mass, setting, n_div, len(seeds), sat, n_opt))
        checks += _step_rows(lay, setting, act, args.step_duration)
        for row, (v, why) in checks:
            before = _previous(findings, row[1])
            rows.append(row + [before, v, why])
            data.append(
                {
                    "setting": setting,
                    "claim": row[1],
                    "value": row[2],
                    "without_lags": before,
                    "with_lags": v,
                    "reason": why,
                }
            )
    changed = [d for d in data if d["without_lags"] != d["with_lags"] and d["without_lags"] != "—"]
    report.section(
        "The claims beyond the model, with the lags real vehicles have",
        "Panel B's wind and added-mass failures and panel A's step flown again with a first-order motor lag τ, a "
        "command delay δ and state-estimate noise (`ActuatorDynamics`, typical position 1 mm, velocity 0.01 m/s, "
        f"attitude 5 mrad, rate 0.01 rad/s; twice that at the slow end), nominal noise, {len(seeds)} seeds of "
        f"{args.hover_duration:g} s (wind) and {args.mass_duration:g} s (added mass); the step noise-free with the "
        "lag and delay only. Verdicts by the findings' rules. "
        + (
            f"Verdicts that change with the lags: {len(changed)} ("
            + "; ".join(f"{d['claim']} under {d['setting']}: {d['without_lags']} → {d['with_lags']}" for d in changed)
            + ")."
            if changed
            else "No verdict changes with the lags: the paper's results need more than them."
        ),
    )
    report.table("lags", ["lags", "claim", "value", "verdict without lags", "verdict with lags", "why"], rows)
    report.data["lags"] = {
        "settings": {
            k: {
                "motor_time_constant": a.motor_time_constant,
                "delay": a.delay,
                "estimate_noise": list(a.estimate_noise),
            }
            for k, a in LAG_SETTINGS.items()
        },
        "rows": data,
        "changed": changed,
    }
    return data, changed
