"""casadi-codesign: layout and control co-design of cooperative aerial transport.

N quadcopters rigidly attached around a payload fly as one rigid body with 4N thrust
inputs.  The package finds the attachment angles θ and the LQR controller that keep
the closed loop furthest from rotor saturation under white-noise wrench disturbances
(Bosio et al., "Automated layout and control co-design of robust multi-UAV
transportation systems").

Quick use::

    from casadi_codesign import Problem, load_payload
    from casadi_codesign import formulations

    payload, n = load_payload("panel-a")
    problem = Problem(payload, n)
    design = formulations.solve(problem, "nelder-mead", starts=8, seed=0)
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: Where each public name lives.  The names are imported on first use (PEP 562), so that
#: ``import casadi_codesign`` is cheap: the command line installs its signal handlers
#: before anything heavy (CasADi, scipy) is loaded.
_EXPORTS = {
    **dict.fromkeys(
        ("COST_BACKENDS", "CostCallback", "Design", "Evaluation", "Problem", "Weights", "canonical_theta"), "cost"
    ),
    **dict.fromkeys(
        (
            "BackendError",
            "CodesignError",
            "DesignFileError",
            "GeometryError",
            "InfeasibleHover",
            "ParameterError",
            "PayloadFileError",
            "RiccatiError",
            "SolverError",
        ),
        "errors",
    ),
    **dict.fromkeys(("Payload", "load_payload", "preset", "preset_names"), "payload"),
    **dict.fromkeys(("LayoutBatchChecks", "check_layouts"), "cost.layout_batch"),
    "random_buildable_layouts": "study.layouts",
    **dict.fromkeys(("LoadedDesign", "load_design"), "design_file"),
    **dict.fromkeys(("RigidBodyModel", "ThrustModule"), "vehicle"),
    "ACTUATIONS": "vehicle.actuation",
}

#: Sub-packages reachable as attributes (``casadi_codesign.cost``) before they are imported.
_SUBPACKAGES = ("cost", "payload", "vehicle", "control", "simulation", "study", "plots", "cli", "formulations")


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    if name in _SUBPACKAGES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))


__all__ = [
    "ACTUATIONS",
    "BackendError",
    "CodesignError",
    "COST_BACKENDS",
    "CostCallback",
    "Design",
    "DesignFileError",
    "Evaluation",
    "GeometryError",
    "InfeasibleHover",
    "LayoutBatchChecks",
    "LoadedDesign",
    "ParameterError",
    "Payload",
    "PayloadFileError",
    "Problem",
    "RiccatiError",
    "RigidBodyModel",
    "SolverError",
    "ThrustModule",
    "Weights",
    "canonical_theta",
    "check_layouts",
    "load_design",
    "load_payload",
    "preset",
    "preset_names",
    "random_buildable_layouts",
]
