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

from .cost import COST_BACKENDS, CostCallback, Design, Evaluation, Problem, Weights, canonical_theta
from .errors import (
    BackendError,
    CodesignError,
    DesignFileError,
    GeometryError,
    InfeasibleHover,
    ParameterError,
    PayloadFileError,
    RiccatiError,
    SolverError,
)
from .payload import Payload, load_payload, preset, preset_names
from .vehicle import RigidBodyModel, ThrustModule

__version__ = "0.1.0"

__all__ = [
    "BackendError",
    "CodesignError",
    "COST_BACKENDS",
    "CostCallback",
    "Design",
    "DesignFileError",
    "Evaluation",
    "GeometryError",
    "InfeasibleHover",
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
    "load_payload",
    "preset",
    "preset_names",
]
