"""The design record of an export bundle: ``design.json`` and ``design.yaml`` (one content, two syntaxes).

:func:`design_record` gathers, for one evaluated layout, everything a flight-stack integrator
needs (geometry, mass properties, state and input conventions, the gain, hover thrust, mixer,
noise model and predicted rotor spread), each value in SI units named under ``units``.
docs/export.md explains every field.  :func:`yaml_text` writes the same record as YAML: loading
it (``yaml.safe_load``) gives exactly the JSON's content.
"""

from __future__ import annotations

import numpy as np

from ..cost.record import problem_record
from ..files import to_jsonable
from ..simulation.noise import nominal_intensity
from ..vehicle.actuation import command_names
from ..vehicle.rigid_body import STATE_NAMES
from .assembly import Assembly, assembly_of

__all__ = ["EXPORT_FORMAT", "STATE_UNITS", "WRENCH_AXES", "design_record", "yaml_text"]

#: Value of ``format`` in ``design.json``/``design.yaml``.
EXPORT_FORMAT = "casadi-codesign export 1"
#: Unit of each state, in the order of :data:`~casadi_codesign.vehicle.rigid_body.STATE_NAMES`.
STATE_UNITS = ("m", "m", "m", "m/s", "m/s", "m/s", "rad", "rad", "rad", "rad/s", "rad/s", "rad/s")
#: Rows of the wrench map ``M`` (``wrench = M u``) and columns of the mixer.
WRENCH_AXES = ("total_thrust", "roll_torque", "pitch_torque", "yaw_torque")
#: Meaning of each state, for the record.
_STATE_TEXT = (
    "world position of O (payload outline centroid), m",
    "world velocity of O, m/s",
    "roll, pitch, yaw: Z-Y-X Euler angles, R = Rz(yaw) Ry(pitch) Rx(roll) maps body to world, rad",
    "body angular velocity in body axes (p, q, r), rad/s",
)
_DISTURBANCE_TEXT = {
    "physical": "d = [f_d (world force at O, N), t_d (body torque, N m)]",
    "unit": "d = [f_d (added world acceleration of O, m/s^2), t_d (added body angular acceleration, rad/s^2)]",
}


def _rotor_entries(asm: Assembly, ubar: np.ndarray, sigma: np.ndarray, s_nominal: float) -> list[dict]:
    out = []
    for k in range(asm.n_rotors):
        out.append(
            {
                "index": k,
                "module": int(asm.rotor_module[k]),
                "position": asm.rotor_positions[k],
                "axis": [0.0, 0.0, 1.0],
                "spin": int(asm.spin[k]),
                "yaw_drag": asm.yaw_drag,
                "thrust_min": asm.thrust_min,
                "thrust_max": asm.thrust_max,
                "hover_thrust": float(ubar[k]),
                "thrust_std_unit_intensity": float(sigma[k]),
                "thrust_std_nominal": float(sigma[k] * np.sqrt(s_nominal)),
            }
        )
    return out


def _module_entries(asm: Assembly) -> list[dict]:
    return [
        {
            "index": i,
            "attachment_angle": float(asm.theta[i]),
            "attachment_point": asm.attachment_points[i],
            "rod_direction": float(asm.rod_directions[i]),
            "centre": asm.module_centres[i],
            "yaw": float(asm.module_yaw[i]),
            "mass": asm.module_mass,
            "principal_inertia": asm.module_inertia,
            "rotors": [int(k) for k in np.flatnonzero(asm.rotor_module == i)],
        }
        for i in range(asm.n_modules)
    ]


def _units() -> dict:
    return {
        "length": "m",
        "mass": "kg",
        "inertia": "kg m^2",
        "angle": "rad",
        "force": "N",
        "torque": "N m",
        "time": "s",
        "yaw_drag": "m (reaction torque per unit thrust, N m / N)",
        "gain": "N per state unit (u in N, x in the units of state.units)",
        "noise_intensity": "(disturbance unit)^2 s, white noise of spectral density W",
    }


def _actuation_entry(evaluation) -> dict:
    """How the controller's commands reach the rotors (:mod:`casadi_codesign.vehicle.actuation`)."""
    prob = evaluation.problem
    entry = {"mode": prob.actuation, "commands": command_names(prob.actuation, prob.n_modules)}
    if evaluation.allocation is None:
        entry["meaning"] = "the controller commands every rotor thrust: v = u, K_v = K"
        return entry
    entry.update(
        {
            "meaning": "rotor thrusts u = G v from the controller's commands v; the LQR was designed on B G "
            "with R_v = G^T R G, and K = G K_v",
            "rotors_from_commands": evaluation.allocation,
            "command_gain": evaluation.command_gain,
            "command_hover": np.linalg.lstsq(evaluation.allocation, evaluation.ubar, rcond=None)[0],
        }
    )
    return entry


def design_record(evaluation, source: dict | None = None) -> dict:
    """The export record of an evaluated layout (module docstring; fields in docs/export.md).

    ``source`` (optional) is stored as given under ``source`` (where the design came from).
    """
    prob = evaluation.problem
    asm = assembly_of(evaluation)
    M, b = (z.full() for z in prob.model.rotor_wrench_map(asm.theta))
    mixer = np.linalg.pinv(M)
    s_nominal = nominal_intensity(prob.disturbance)
    sigma = np.sqrt(np.clip(np.diag(evaluation.Sigma_u), 0.0, None))
    n_u = prob.n_inputs
    record = {
        "format": EXPORT_FORMAT,
        "source": dict(source or {}),
        # A design file too: load_design (and --design) reads the problem and theta back.
        "theta": asm.theta,
        "problem": problem_record(prob),
        "units": _units(),
        "frame": {
            "origin": "O: centroid of the payload outline",
            "axes": "x, y in the payload mid-plane, z up; gravity along -z of the world",
            "gravity": asm.gravity,
        },
        "layout": {
            "theta": asm.theta,
            "theta_deg": np.degrees(asm.theta),
            "margin": evaluation.margin_closed_form,
            "h2_cost": evaluation.h2_cost,
            "feasible": bool(evaluation.feasible),
            "buildable": bool(evaluation.buildable),
        },
        "payload": {
            "name": asm.name,
            "outline": asm.payload_outline,
            "thickness": asm.payload_thickness,
            "mass": asm.payload_mass,
            "com": asm.payload_com,
            "inertia_about_com": asm.payload_inertia,
        },
        "modules": _module_entries(asm),
        "rotors": _rotor_entries(asm, evaluation.ubar, sigma, s_nominal),
        "mass_properties": {
            "mass": asm.mass,
            "com": asm.com,
            "inertia_about_com": asm.inertia_com,
            "inertia_about_origin": asm.inertia_origin,
        },
        "state": {
            "order": list(STATE_NAMES),
            "units": list(STATE_UNITS),
            "meaning": list(_STATE_TEXT),
        },
        "input": {"order": [f"u_{k}" for k in range(n_u)], "unit": "N", "meaning": "rotor thrusts, index of rotors"},
        "control": {
            "law": "u = clip(ubar - K (x - x_ref), thrust_min, thrust_max), yaw error wrapped to (-pi, pi]",
            "K": evaluation.K,
            "ubar": evaluation.ubar,
            "C": prob.weights.C(n_u),
            "D": prob.weights.D(n_u),
        },
        "mixer": {
            "wrench_axes": list(WRENCH_AXES),
            "wrench_map": M,
            "hover_wrench": b.ravel(),
            "rotors_from_wrench": mixer,
        },
        "actuation": _actuation_entry(evaluation),
        "linear_model": {"A": evaluation.A, "B": evaluation.B, "Bd": evaluation.Bd},
        "noise": {
            "disturbance_model": prob.disturbance,
            "channels": ["fx", "fy", "fz", "tx", "ty", "tz"],
            "meaning": _DISTURBANCE_TEXT[prob.disturbance],
            "nominal_intensity": s_nominal,
        },
        "prediction": {
            "S2_unit_intensity": evaluation.S2,
            "Sigma_u_unit_intensity": evaluation.Sigma_u,
            "thrust_std_unit_intensity": sigma,
            "thrust_std_nominal": sigma * np.sqrt(s_nominal),
            "margin_unit_intensity": evaluation.margin_closed_form,
            "margin_nominal": evaluation.margin_closed_form / np.sqrt(s_nominal),
        },
    }
    return to_jsonable(record)


_YAML_HEADER = """\
# casadi-codesign export: one layout of N modules around a payload, flown as one rigid body.
# SI units throughout (see 'units'); body frame: origin O at the payload outline's centroid,
# x, y in its mid-plane, z up.  Every field is explained in docs/export.md of casadi-codesign.
"""


def yaml_text(record: dict) -> str:
    """``record`` (JSON-ready) as YAML: block mappings, numeric rows in flow style, a comment header."""
    import yaml

    class _Dumper(yaml.SafeDumper):
        pass

    def _list(dumper, data):
        flow = all(isinstance(v, (int, float, bool)) or v is None for v in data)
        return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)

    _Dumper.add_representer(list, _list)
    body = yaml.dump(record, Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=1_000_000)
    return _YAML_HEADER + body
