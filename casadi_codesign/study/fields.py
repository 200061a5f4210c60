"""Fields of a study case: the checker and description of each, and the package defaults written into a definition."""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

from ..vehicle.actuation import ACTUATIONS
from ..vehicle.mount import MOUNTS
from ..vehicle.rigid_body import DISTURBANCE_MODELS

__all__ = [
    "BASELINE_BACKENDS",
    "CASE_FIELDS",
    "FIELD_DEFAULTS",
    "ROBUST_MODES",
    "ROBUST_OPTION_KEYS",
    "STUDY_UNCERTAINTY_KEYS",
    "WEIGHT_KEYS",
    "check_int",
    "check_str",
]

WEIGHT_KEYS = ("position_xy", "position_z", "yaw", "input", "state_output")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_str(v, what):
    if not isinstance(v, str) or not v:
        raise ValueError(f"{what} must be a non-empty string, got {v!r} ({type(v).__name__})")
    return v


def check_int(v, what, low=None):
    if not isinstance(v, int) or isinstance(v, bool):
        raise ValueError(f"{what} must be an integer, got {v!r} ({type(v).__name__})")
    if low is not None and v < low:
        raise ValueError(f"{what} must be >= {low}, got {v}")
    return v


def _check_float(v, what, positive=False, nonneg=False):
    if not _is_number(v):
        raise ValueError(f"{what} must be a finite number, got {v!r} ({type(v).__name__})")
    if positive and v <= 0:
        raise ValueError(f"{what} must be positive, got {v}")
    if nonneg and v < 0:
        raise ValueError(f"{what} must be non-negative, got {v}")
    return float(v)


def _module_fields() -> dict[str, Any]:
    from ..vehicle.thrust_module import ThrustModule

    return {f.name: f.default for f in dataclasses.fields(ThrustModule)}


def _check_module(v, what):
    if not isinstance(v, dict):
        raise ValueError(f"{what} must be a table of ThrustModule parameters, got {v!r}")
    valid = _module_fields()
    out = {}
    for k, x in v.items():
        if k not in valid:
            raise ValueError(f"unknown key {k!r} in {what}; valid keys: {', '.join(valid)}")
        default = valid[k]
        if isinstance(default, str):
            out[k] = check_str(x, f"{what}.{k}")
        elif isinstance(default, tuple):
            if not isinstance(x, list) or len(x) != len(default) or not all(_is_number(e) for e in x):
                raise ValueError(f"{what}.{k} must be a list of {len(default)} numbers, got {x!r}")
            out[k] = [type(d)(e) for d, e in zip(default, x)]
        else:
            out[k] = _check_float(x, f"{what}.{k}")
    return out


def _check_weights(v, what):
    if not isinstance(v, dict):
        raise ValueError(f"{what} must be a table like {{ position_xy = 0.5, yaw = 50 }}, got {v!r}")
    out = {}
    for k, x in v.items():
        if k not in WEIGHT_KEYS:
            raise ValueError(f"unknown key {k!r} in {what}; valid keys: {', '.join(WEIGHT_KEYS)}")
        if k == "state_output":
            if not isinstance(x, list) or not all(isinstance(r, list) and all(_is_number(e) for e in r) for r in x):
                raise ValueError(f"{what}.state_output must be a list of rows of 12 numbers, got {x!r}")
            out[k] = [[float(e) for e in r] for r in x]
        else:
            out[k] = _check_float(x, f"{what}.{k}")
    return out


def _check_disturbance(v, what):
    if v not in DISTURBANCE_MODELS:
        raise ValueError(f"{what} must be one of {', '.join(DISTURBANCE_MODELS)}, got {v!r}")
    return v


def _check_formulation(v, what):
    from .. import formulations

    check_str(v, what)
    if v not in formulations.FORMULATIONS:
        raise ValueError(f"unknown {what} {v!r}; valid formulations: {', '.join(formulations.names())}")
    return v


def _check_backend(v, what):
    from ..cost.backends import backend_names

    check_str(v, what)
    if v not in backend_names():
        raise ValueError(f"unknown {what} {v!r}; valid backends: {', '.join(sorted(backend_names()))}")
    return v


def _check_options(v, what):
    if not isinstance(v, dict):
        raise ValueError(f"{what} must be a table of formulation options, got {v!r}")
    for k in ("starts", "seed", "backend", "progress"):
        if k in v:
            raise ValueError(f"{what}.{k} is a case field, not a formulation option: set {k} = ... directly")
    return copy.deepcopy(v)


#: Robust modes of a case: none, worst-case evaluation of the nominal optimum, robust optimisation.
ROBUST_MODES = ("none", "evaluate", "optimize")
#: Keys of a case's ``uncertainty`` table: the payload file's ``[uncertainty]`` keys, plus
#: ``mass_scale`` (the mass range as factors on the case's mass, e.g. ``[0.8, 1.2]``).
STUDY_UNCERTAINTY_KEYS = ("mass", "mass_scale", "com_box", "com_radius", "inertia_scale")
#: Options of robust cases, by mode: worst-case search (evaluate) and exchange method (optimize).
ROBUST_OPTION_KEYS = {
    "evaluate": ("refine", "samples", "dense_check"),
    "optimize": ("rounds", "tol", "refine", "samples", "max_evaluations", "max_iter"),
}
#: Cost backends a random-search baseline may use (``Problem.cost_batch``).
BASELINE_BACKENDS = ("casadi", "c", "python")


def _check_uncertainty(v, what):
    from ..errors import CodesignError
    from ..payload.uncertainty import Uncertainty

    if not isinstance(v, dict):
        raise ValueError(f"{what} must be a table like {{ mass_scale = [0.8, 1.2], com_radius = 0.05 }}, got {v!r}")
    unknown = sorted(set(v) - set(STUDY_UNCERTAINTY_KEYS))
    if unknown:
        raise ValueError(f"unknown key(s) {unknown} in {what}; valid keys: {', '.join(STUDY_UNCERTAINTY_KEYS)}")
    if "mass" in v and "mass_scale" in v:
        raise ValueError(f"{what} gives both mass (kg) and mass_scale (factors on the case's mass): keep one of them")
    table = copy.deepcopy(v)
    try:
        # Ranges, boxes and radii are checked by the Uncertainty itself (the mass against a
        # case's mass later, when the case is expanded).
        Uncertainty(
            mass=table.get("mass"),
            com_box=table.get("com_box"),
            com_radius=table.get("com_radius"),
            inertia_scale=table.get("inertia_scale"),
        )
    except CodesignError as exc:
        raise ValueError(str(exc) if str(exc).startswith("uncertainty") else f"{what}: {exc}") from None
    if "mass_scale" in table:
        ms = table["mass_scale"]
        if not (isinstance(ms, list) and len(ms) == 2 and all(_is_number(e) for e in ms)):
            raise ValueError(f"{what}.mass_scale must be [lo, hi], factors on the case's mass, got {ms!r}")
        if not 0 < ms[0] <= 1.0 <= ms[1]:
            raise ValueError(
                f"{what}.mass_scale {ms!r} must satisfy 0 < lo <= 1 <= hi (factors on the case's mass, "
                "e.g. [0.8, 1.2] for +-20 %)"
            )
        table["mass_scale"] = [float(ms[0]), float(ms[1])]
    return table


def _check_choice(choices):
    def check(v, what):
        if v not in choices:
            raise ValueError(f"{what} must be one of {', '.join(map(repr, choices))}, got {v!r}")
        return v

    return check


def _check_robust_options(v, what):
    if not isinstance(v, dict):
        raise ValueError(f"{what} must be a table like {{ rounds = 2, refine = false }}, got {v!r}")
    valid = sorted({k for keys in ROBUST_OPTION_KEYS.values() for k in keys})
    out = {}
    for k, x in v.items():
        if k not in valid:
            raise ValueError(f"unknown key {k!r} in {what}; valid keys: {', '.join(valid)}")
        if k == "refine":
            if not isinstance(x, bool):
                raise ValueError(f"{what}.refine must be true or false, got {x!r}")
            out[k] = x
        elif k == "tol":
            out[k] = _check_float(x, f"{what}.tol", positive=True)
        elif k in ("rounds", "max_evaluations", "max_iter"):
            out[k] = check_int(x, f"{what}.{k}", 1)
        else:
            out[k] = check_int(x, f"{what}.{k}", 0)
    return out


def _check_baseline(v, what):
    if isinstance(v, int) and not isinstance(v, bool):
        v = {"layouts": v}
    if not isinstance(v, dict):
        raise ValueError(
            f'{what} must be a number of layouts (e.g. 64) or a table {{ layouts = 64, backend = "casadi" }}, got {v!r}'
        )
    unknown = sorted(set(v) - {"layouts", "backend"})
    if unknown:
        raise ValueError(f"unknown key(s) {unknown} in {what}; valid keys: layouts, backend")
    layouts = check_int(v.get("layouts", 64), f"{what}.layouts", 1)
    backend = v.get("backend", "casadi")
    if backend not in BASELINE_BACKENDS:
        raise ValueError(f"{what}.backend must be one of {', '.join(BASELINE_BACKENDS)}, got {backend!r}")
    return {"layouts": layouts, "backend": backend}


#: Case fields: name -> (checker, description).  Used for validation and for the README.
CASE_FIELDS: dict[str, tuple] = {
    "payload": (check_str, "preset name (panel-a, ...) or payload file (.toml, mesh) relative to the study file"),
    "modules": (lambda v, w: check_int(v, w, 1), "number of modules N (default: the payload's, else 4)"),
    "mass": (lambda v, w: _check_float(v, w, positive=True), "payload mass, kg (default: the payload's)"),
    "thrust_min": (lambda v, w: _check_float(v, w), "lower rotor thrust u_l, N"),
    "thrust_max": (lambda v, w: _check_float(v, w), "upper rotor thrust u_h, N"),
    "mount": (
        _check_choice(MOUNTS),
        "where a module sits for its angle: normal (rod square to the payload's edge, default) or ray",
    ),
    "module": (_check_module, "other ThrustModule parameters, e.g. { rod_length = 0.3 }"),
    "weights": (_check_weights, "H2 weights { position_xy, position_z, yaw, input }"),
    "disturbance": (_check_disturbance, "physical or unit"),
    "actuation": (
        _check_choice(ACTUATIONS),
        "how the controller's commands reach the rotors: rotors (default), module-thrust, module-wrench "
        "or module-collective (casadi_codesign.vehicle.actuation)",
    ),
    "clearance": (lambda v, w: _check_float(v, w, nonneg=True), "least module-centre distance, m"),
    "formulation": (_check_formulation, "name in casadi_codesign.formulations.FORMULATIONS"),
    "backend": (_check_backend, "cost backend in casadi_codesign.cost.COST_BACKENDS"),
    "starts": (lambda v, w: check_int(v, w, 1), "multi-start count"),
    "seed": (lambda v, w: check_int(v, w, 0), "seed of the starts (default: derived from the study seed)"),
    "options": (_check_options, "extra keyword options of the formulation, e.g. { xatol = 1e-4 }"),
    "uncertainty": (
        _check_uncertainty,
        "uncertain payload { mass = [lo, hi] kg or mass_scale = [0.8, 1.2], com_radius = r m or "
        "com_box = [[xlo, xhi], [ylo, yhi]] m, inertia_scale = [lo, hi] } (default: the payload file's "
        "[uncertainty] table, key by key)",
    ),
    "gain": (
        _check_choice(("fixed", "rescheduled")),
        "controller of robust cases: fixed (nominal gain) or rescheduled",
    ),
    "robust": (
        _check_choice(ROBUST_MODES),
        "none, evaluate (worst case of the nominal optimum) or optimize (maximise the worst case); default "
        "evaluate when an uncertainty is given",
    ),
    "robust_options": (
        _check_robust_options,
        "worst-case search { refine, samples, dense_check }; robust optimisation also { rounds, tol, max_evaluations }",
    ),
    "baseline": (
        _check_baseline,
        'random-search baseline: layouts scored by Problem.cost_batch, e.g. 64 or { layouts = 64, backend = "casadi" }',
    ),
}

#: Values used when neither [defaults] nor a case sets a field.
FIELD_DEFAULTS = {
    "payload": "panel-a",
    "disturbance": "physical",
    "formulation": "nelder-mead",
    "backend": "python",
    "starts": 4,
    "options": {},
}


# ---------------------------------------------------------------------- data
