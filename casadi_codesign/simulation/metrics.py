"""Metrics of simulated runs: step response, added-mass recovery, tracking error, steady offset."""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError
from .arguments import finite_number
from .references import Circle, Step
from .simulators import SimulationResult

__all__ = ["METRIC_UNITS", "STATE_UNITS", "added_mass_metrics", "steady_offset", "step_metrics", "tracking_metrics"]

#: Unit of each metric of :func:`step_metrics`, :func:`added_mass_metrics` and
#: :func:`tracking_metrics` (printed after the value by ``simulate``).
METRIC_UNITS = {
    "steady_offset": "m",
    "steady_offset_xyz": "m",
    "overshoot_percent": "%",
    "settling_time": "s",
    "rise_time": "s",
    "band": "relative",
    "added_mass": "kg",
    "position": "m",
    "peak_position_deviation": "m",
    "peak_attitude_deviation_deg": "deg",
    "steady_state_offset": "m",
    "recovery_time": "s",
    "module_thrust_after": "N",
    "module_thrust_spread_after": "N",
    "peak_module_thrust": "N",
    "module_thrust_spread_before": "N",
    "min_mahalanobis_after": "std devs at the run's W",
    "rms_error": "m",
    "max_error": "m",
    "rms_error_after_ramp": "m",
    "rms_horizontal_error_after_ramp": "m",
    "mean_radius_after_ramp": "m",
    "reference_radius": "m",
}

#: Units of the twelve states (:data:`casadi_codesign.vehicle.rigid_body.STATE_NAMES`).
STATE_UNITS = ("m", "m", "m", "m/s", "m/s", "m/s", "rad", "rad", "rad", "rad/s", "rad/s", "rad/s")


def steady_offset(result: SimulationResult, fraction: float = 0.1) -> dict:
    """Mean position error over the last ``fraction`` of the run (m): ``steady_offset`` is its
    norm, ``steady_offset_xyz`` the vector (world axes).  Zero-mean noise averages out, so
    what remains is the offset a constant disturbance leaves (removed by integral action)."""
    finite_number("fraction", fraction, "", 0.0, strict=True)
    if result.time.size == 0:
        return {"steady_offset": None, "steady_offset_xyz": None}
    t = result.time
    tail = t >= t[-1] - fraction * (t[-1] - t[0]) - 1e-12
    mean = result.error[tail, 0:3].mean(axis=0)
    return {"steady_offset": float(np.linalg.norm(mean)), "steady_offset_xyz": mean.tolist()}


def step_metrics(result: SimulationResult, axis: int = 0, band: float = 0.05) -> dict:
    """Overshoot (% of the step), settling time into ``band`` of the step (s), 10–90 % rise time (s),
    and :func:`steady_offset`.

    ``settling_time`` is ``None`` when the response is still outside the band at the end.
    """
    ref = result.options.reference
    if not isinstance(ref, Step):
        raise ParameterError("step_metrics needs a run with a Step reference")
    a = ref.offset[axis]
    if a == 0:
        raise ParameterError(f"the step has no component along axis {axis}")
    after = result.time >= ref.time - 1e-12
    t = result.time[after] - ref.time
    y = (result.state[after, axis] - ref.start[axis]) / a
    if y.size == 0:
        return {"overshoot_percent": None, "settling_time": None, "rise_time": None, **steady_offset(result)}
    outside = np.flatnonzero(np.abs(y - 1.0) > band)
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == y.size - 1:
        settling = None
    else:
        settling = float(t[outside[-1] + 1])
    r10, r90 = np.flatnonzero(y >= 0.1), np.flatnonzero(y >= 0.9)
    rise = float(t[r90[0]] - t[r10[0]]) if r10.size and r90.size else None
    return {
        "overshoot_percent": float(max(0.0, 100.0 * (np.max(y) - 1.0))),
        "settling_time": settling,
        "rise_time": rise,
        "band": band,
        **steady_offset(result),
    }


def added_mass_metrics(result: SimulationResult, settle_fraction: float = 0.2) -> dict:
    """Peak deviation, recovery time, module thrusts before/after, the Mahalanobis minimum and
    :func:`steady_offset` (last tenth of the run).

    Steady state after attachment is the mean over the last ``settle_fraction`` of the
    run; ``recovery_time`` is when the position comes (and stays) within 10 % of the peak
    deviation of that steady state (s after attachment, ``None`` if it never does).
    """
    am = result.options.added_mass
    if am is None:
        raise ParameterError("added_mass_metrics needs a run with an AddedMass")
    t = result.time
    after = t >= am.time - 1e-12
    if not np.any(after):
        raise ParameterError("the run ended before the mass was attached")
    before = ~after
    e = result.error
    dev = np.linalg.norm(e[:, 0:3], axis=1)
    tail = after & (t >= t[-1] - settle_fraction * (t[-1] - am.time))
    p_ss = e[tail, 0:3].mean(axis=0)
    peak = float(dev[after].max())
    far = np.flatnonzero(np.linalg.norm(e[after, 0:3] - p_ss, axis=1) > 0.1 * max(peak, 1e-12))
    ta = t[after] - am.time
    if far.size == 0:
        recovery = 0.0
    elif far[-1] == ta.size - 1:
        recovery = None
    else:
        recovery = float(ta[far[-1] + 1])
    thrust = result.module_thrust()
    out = {
        "added_mass": am.mass,
        "position": list(am.position),
        "peak_position_deviation": peak,
        "peak_attitude_deviation_deg": float(np.degrees(np.max(np.abs(e[after, 6:8])))),
        "steady_state_offset": p_ss.tolist(),
        "recovery_time": recovery,
        "module_thrust_after": thrust[tail].mean(axis=0).tolist(),
        "module_thrust_spread_after": float(np.ptp(thrust[tail].mean(axis=0))),
        "peak_module_thrust": float(thrust[after].max()),
        "min_mahalanobis_after": float(result.mahalanobis[after].min()),
        **steady_offset(result),
    }
    if np.any(before):
        out["module_thrust_before"] = thrust[before].mean(axis=0).tolist()
        out["module_thrust_spread_before"] = float(np.ptp(thrust[before].mean(axis=0)))
    return out


def tracking_metrics(result: SimulationResult) -> dict:
    """Position tracking error of a Circle run: RMS and maximum, whole run and after the ramp (m)."""
    ref = result.options.reference
    if not isinstance(ref, Circle):
        raise ParameterError("tracking_metrics needs a run with a Circle reference")
    e = result.error
    dist = np.linalg.norm(e[:, 0:3], axis=1)
    horiz = np.linalg.norm(e[:, 0:2], axis=1)
    late = result.time >= ref.ramp_time
    radius = np.linalg.norm(result.state[:, 0:2], axis=1)
    out = {
        "rms_error": float(np.sqrt(np.mean(dist**2))) if dist.size else None,
        "max_error": float(dist.max()) if dist.size else None,
        "rms_error_after_ramp": float(np.sqrt(np.mean(dist[late] ** 2))) if np.any(late) else None,
        "rms_horizontal_error_after_ramp": float(np.sqrt(np.mean(horiz[late] ** 2))) if np.any(late) else None,
        "mean_radius_after_ramp": float(radius[late].mean()) if np.any(late) else None,
        "reference_radius": ref.diameter / 2,
    }
    return out
