r"""The shape/number split of a problem: what fixes the generated code, and what is passed to it at each call.

The generated cost (:mod:`.symbolic`: the library of the ``"c"`` backend, of
``casadi-codesign codegen`` and of :meth:`.Problem.cost_batch`, and the functions of the
``"casadi"`` backend) and the generated NLP of ``ipopt-closed-form``
(:mod:`formulations.nlp_library`) are built once per **shape** and called with the
**numbers** as their parameter vector ``p``:

shape (the cache key, :func:`shape_record`)
    the payload outline (and its cleaning), the module count, the module's geometry
    (arm length, propeller, rod length, mount, mount height, orientation, yaw offset,
    spin directions, rotor gap), the keep-out clearance, the disturbance model, the
    formulation and its options, the doubling iteration counts and the compiler flags,
    and every entry of :meth:`.Problem.describe` that is not a number
    (:data:`NUMBER_FIELDS`; an entry a later version adds lands here by itself, as the
    actuation mode does when it is not ``"rotors"``);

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
from .formats import CODEGEN_FORMAT, LIBRARY_FORMAT
from .toolchain import is_portable

__all__ = [
    "NUMBER_FIELDS",
    "NUMBER_LAYOUT",
    "N_NUMBERS",
    "Numbers",
    "graph_numbers",
    "number_record",
    "number_vector",
    "shape_hash",
    "shape_record",
]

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
#: The entries of :meth:`.Problem.describe` that are numbers of ``p`` (or do not change the
#: code: the payload's name and source), by top-level key; ``None``: the whole entry.  Every
#: other entry, including any a later version adds to ``describe()``, is part of the shape.
NUMBER_FIELDS = {"payload": _PAYLOAD_NUMBERS, "module": _MODULE_NUMBERS, "weights": None}


def shape_record(problem) -> dict:
    """:meth:`.Problem.describe` without its numbers (:data:`NUMBER_FIELDS`): what the generated code's shape depends on.

    Derived by removing the numbers, not by listing the shape, so that an entry
    :meth:`.Problem.describe` gains (a new kind of module, an actuation mode) keys the
    code by itself.
    """
    shape = {}
    for key, value in problem.describe().items():
        if key not in NUMBER_FIELDS:
            shape[key] = value
        elif NUMBER_FIELDS[key] is not None:
            shape[key] = {k: v for k, v in value.items() if k not in NUMBER_FIELDS[key]}
    return shape


def number_record(problem, shift: float) -> dict:
    """``p`` of ``problem`` with its layout, JSON-ready: what a library's metadata and header record.

    ``{"layout": [{"name", "offset", "size", "unit"}, ...], "values": [...]}`` in the order
    of :data:`NUMBER_LAYOUT`.
    """
    layout, offset = [], 0
    for name, size, unit in NUMBER_LAYOUT:
        layout.append({"name": name, "offset": offset, "size": size, "unit": unit})
        offset += size
    return {"layout": layout, "values": number_vector(problem, shift).tolist()}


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

    The problem's description with its numbers and the doubling shift left out (they are
    the runtime parameters ``p``), the options, the CasADi version, the code formats and the
    machine: problems that differ only in numbers share it.  The key of every generated
    library (the cost's and the NLPs').
    """
    import hashlib
    import json
    import platform
    from dataclasses import asdict, replace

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
