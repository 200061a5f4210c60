"""The vehicle: a thrust module (quadcopter on a rod) and the rigid-body model of the assembly.

:mod:`.thrust_module` holds :class:`ThrustModule`, the physical parameters of one
module (mass, rotor geometry, thrust limits, units and sources in its docstring);
:mod:`.rigid_body` holds :class:`RigidBodyModel`, the CasADi model of payload plus N
modules at attachment angles θ: mass properties, wrench map, dynamics and their
linearisation at hover; :mod:`.keepout` decides whether a layout can be built (rotor
disks clear of the payload, modules apart).
"""

from .keepout import BUILDABLE_TOL, ClearanceReport, Violation, clearance_report
from .rigid_body import DISTURBANCE_MODELS, NX, RigidBodyModel, rotation_matrix
from .thrust_module import GRAVITY, ORIENTATIONS, ThrustModule

__all__ = [
    "BUILDABLE_TOL",
    "ClearanceReport",
    "DISTURBANCE_MODELS",
    "GRAVITY",
    "NX",
    "ORIENTATIONS",
    "RigidBodyModel",
    "ThrustModule",
    "Violation",
    "clearance_report",
    "rotation_matrix",
]
