r"""The shape/number split of a problem: what fixes the generated code, and what is passed to it at each call.

A generated NLP (:mod:`formulations.nlp_library`) is compiled once per **shape** and
called with the **numbers** as its parameter vector ``p``:

shape (the cache key, :func:`shape_record`)
    the payload outline (and its cleaning), the module count, the module's geometry
    (arm length, propeller, rod length, mount, mount height, orientation, yaw offset,
    spin directions, rotor gap), the keep-out clearance, the disturbance model, the
    actuation mode (when not ``"rotors"``), the formulation and its options, the doubling iteration counts and the compiler flags;

numbers (``p``, :func:`number_vector`, :data:`NUMBER_LAYOUT`)
    the payload's mass, centre of mass and inertia, the module's mass, inertia and
    yaw-drag coefficient (:meth:`.RigidBodyModel.numbers_parametric`), the thrust limits,
    the input weight ``r``, the state weight ``Q`` (12 × 12, column-major: any
    :class:`~casadi_codesign.cost.weights.Weights`, ``state_output`` rows included) and the
    doubling shift γ (chosen from the numbers, :meth:`.CodegenOptions.resolve`).

The rod length changes the mount's piecewise expressions (which piece of the outline's
parallel curve a module sits on), so it stays part of the shape.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from ...vehicle.rigid_body import N_MODEL_NUMBERS, NX

__all__ = ["NUMBER_LAYOUT", "N_NUMBERS", "Numbers", "graph_numbers", "number_vector", "shape_hash", "shape_record"]

#: The entries of ``p``, in order: (name, size, unit).
NUMBER_LAYOUT = (
    ("payload_mass", 1, "kg"),
    ("payload_com", 3, "m"),
    ("payload_inertia", 9, "kg·m², column-major"),
    ("module_mass", 1, "kg"),
    ("module_inertia", 3, "kg·m²"),
    ("yaw_drag", 1, "m"),
    ("thrust_min", 1, "N"),
    ("thrust_max", 1, "N"),
    ("input_weight", 1, "1/N"),
    ("shift", 1, "1/s"),
    ("state_weight", NX * NX, "Q, column-major"),
)
#: Length of ``p``.
N_NUMBERS = sum(size for _, size, _ in NUMBER_LAYOUT)

_PAYLOAD_NUMBERS = ("name", "source", "mass", "com", "inertia", "thickness", "area")
_MODULE_NUMBERS = ("frame_mass", "battery_mass", "mass", "inertia", "yaw_drag", "thrust_min", "thrust_max")


def shape_record(problem) -> dict:
    """:meth:`.Problem.describe` without its numbers (module docstring): what the generated code's shape depends on."""
    d = problem.describe()
    return {
        "payload": {k: v for k, v in d["payload"].items() if k not in _PAYLOAD_NUMBERS},
        "modules": d["modules"],
        "module": {k: v for k, v in d["module"].items() if k not in _MODULE_NUMBERS},
        "disturbance": d["disturbance"],
        "clearance": d["clearance"],
        **({"actuation": d["actuation"]} if "actuation" in d else {}),
    }


def number_vector(problem, shift: float) -> np.ndarray:
    """``p`` of ``problem`` (:data:`NUMBER_LAYOUT`) with the doubling shift ``shift`` (1/s)."""
    return np.concatenate(
        [
            problem.model.model_numbers(),
            [problem.u_min, problem.u_max, float(problem.weights.input), float(shift)],
            np.asarray(problem.Q, dtype=float).ravel(order="F"),
        ]
    )


@dataclass(frozen=True)
class Numbers:
    """Named slices of a number vector ``p`` (SX or MX), for building the parametric graphs."""

    p: object

    @cached_property
    def model(self):
        """The model's 18 numbers (:meth:`.RigidBodyModel.numbers_parametric`)."""
        return self.p[:N_MODEL_NUMBERS]

    @property
    def u_min(self):
        return self.p[N_MODEL_NUMBERS]

    @property
    def u_max(self):
        return self.p[N_MODEL_NUMBERS + 1]

    @property
    def r(self):
        """The input weight ``r`` (``R = r² I``)."""
        return self.p[N_MODEL_NUMBERS + 2]

    @property
    def shift(self):
        return self.p[N_MODEL_NUMBERS + 3]

    @property
    def Q(self):
        start = N_MODEL_NUMBERS + 4
        return ca.reshape(self.p[start : start + NX * NX], NX, NX)

    @staticmethod
    def symbols(kind=ca.SX) -> Numbers:
        return Numbers(kind.sym("p", N_NUMBERS))


def graph_numbers(problem, shift: float, numbers: Numbers | None):
    """``(Q, r, u_min, u_max, γ)`` of a graph: the problem's values, or the slices of ``numbers`` (parametric)."""
    if numbers is None:
        return ca.DM(problem.Q), float(problem.weights.input), problem.u_min, problem.u_max, shift
    return numbers.Q, numbers.r, numbers.u_min, numbers.u_max, numbers.shift


def shape_hash(problem, options) -> str:
    """SHA-256 of the shape of ``problem``'s generated code (:func:`shape_record`) under the resolved ``options``.

    The key of :func:`.build.problem_hash` with the problem's numbers and the doubling shift
    left out (they are the runtime parameters ``p``): problems that differ only in numbers
    share it.
    """
    import hashlib
    import json
    import platform
    from dataclasses import asdict, replace

    from .build import LIBRARY_FORMAT, is_portable
    from .symbolic import CODEGEN_FORMAT

    key = {
        "shape": shape_record(problem),
        "options": asdict(replace(options, shift=None)),
        "numbers": [name for name, _, _ in NUMBER_LAYOUT],
        "casadi": ca.__version__,
        "format": CODEGEN_FORMAT,
        "library_format": LIBRARY_FORMAT,
        "machine": platform.machine(),
    }
    if not is_portable(options.compiler_flags):
        key["host"] = platform.node()
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()
