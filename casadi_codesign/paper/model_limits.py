"""What the linear model can and cannot reproduce of the paper's numbers, and why, from one run's numbers."""

from __future__ import annotations

import numpy as np

from .cases import MAIN
from .flights import nominal_intensity
from .report import fmt
from .statistics import mean_se, predicted_improvement
from .step import horizontal_mode

__all__ = ["model_limits"]

_SAME_DAMPING = (
    ". The damping is the same: the x loop is a chain of four integrators (x ← ẋ ← pitch ← pitch rate ← "
    "torque), whose LQR poles have a fixed angular pattern (Butterworth-like) whatever the inertia; the "
    "layout only scales their frequency. The two step responses are then the same curve stretched in "
    "time: equal overshoot, and the slower layout settles later. The paper's 'lower overshoot, faster "
    "transient' cannot come from this linear model with these layouts."
)
_OTHER_DAMPING = ": the overshoot follows the damping, the settling the frequency and damping together."


def model_limits(lays, runs) -> str:
    """Which of the paper's numbers the linear model can and cannot reproduce, and why (from this run's numbers)."""
    lay = lays[MAIN]
    z = {name: predicted_improvement(lay[name]["sub"].S2, lay[name]["opt"].S2, "z") for name in ("panel-a", "panel-b")}
    com = {name: float(np.linalg.norm(lay[name]["opt"].com[:2])) for name in ("panel-a", "panel-b")}
    (w_s, z_s), (w_o, z_o) = horizontal_mode(lay["panel-a"]["sub"]), horizontal_mode(lay["panel-a"]["opt"])
    off = {key: mean_se(runs[MAIN][("wind-lqr", "panel-a", key)]["offset"])[0] for key in ("sub", "opt")}
    b_sat = mean_se(runs[MAIN][("wind", "panel-b", "sub")]["saturation"])[0]
    b_div = sum(st != "ok" for st in runs[MAIN][("wind", "panel-b", "sub")]["status"])
    W = nominal_intensity(MAIN)
    lines = [
        "## What the linear model can and cannot reproduce",
        "",
        "* **Relative hover improvements (Table II)** are what S2 predicts; the nonlinear simulation follows the "
        "prediction on every axis the layout acts on (compare the two columns of the findings table). Their size "
        "depends on the unknown sub-optimal layouts and on the disturbance reading (see the sensitivity section).",
        f"* **z** (Table II/III): with the centre of mass at O (panel A: {com['panel-a'] * 1e3:.1f} mm from O) the "
        "height loop does not see θ, so S2 predicts no improvement "
        f"({z['panel-a']:+.2f} % on A); on B the centre of mass is {com['panel-b'] * 1e3:.0f} mm from O and S2 "
        f"predicts {z['panel-b']:+.1f} %. The simulated z differences on A are nonlinear (the thrust lost to tilt "
        "grows with the attitude variance), not a first-order effect of the layout.",
        f"* **The step** (panel A): the closed-loop mode that carries x has natural frequency {w_s:.3f} rad/s and "
        f"damping {z_s:.3f} for the sub-optimal layout and {w_o:.3f} rad/s, {z_o:.3f} for the optimal one"
        + (_SAME_DAMPING if abs(z_s - z_o) < 0.01 else _OTHER_DAMPING),
        "* **The wind** (Table III) is a mean drag force plus gusts, not white noise: S2 says nothing about it. "
        f"Without integral action the mean wind leaves a steady offset of {fmt(off['sub'], 3)} m (S-opt.) and "
        f"{fmt(off['opt'], 3)} m (Opt.) on A, the same for both layouts, which dominates x RMSE; with LQI it is "
        "removed and the remaining differences are the layouts'.",
        f"* **Panel B's sub-optimal layout in wind**: it saturates {fmt(b_sat, 2)} of the controller steps with LQI "
        f"yet {b_div} of {len(runs[MAIN][('wind', 'panel-b', 'sub')]['status'])} runs diverge; the paper's failure "
        "in all five trials needs more than the modelled drag (larger gusts, the flight space's recirculation), "
        "and the motor lag, delay and estimate noise of the last section do not supply it unless a verdict "
        "there changes.",
        f"* **Absolute RMSE values**: at the nominal noise (W = {W:g} I, a modelling choice) the predicted RMSEs "
        "are far below Table II's; the calibrated section fits a diagonal intensity to the optimal layouts' "
        "absolute RMSEs and predicts the sub-optimal column from it, the out-of-sample test of the linear model.",
        "* **H2 vs H∞**: the paper gives neither the H∞ weights nor γ, so the claim is not testable as specified; "
        "with the LQR's weights γ* = 1/(κ√(4N)) and every H∞ gain only redesigns yaw (H∞ section), and an H∞ "
        "design with weights of its own is reported beside it.",
        "",
    ]
    return "\n".join(lines) + "\n"
