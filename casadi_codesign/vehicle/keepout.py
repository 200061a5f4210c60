r"""Keep-out geometry: can a layout be built?  Payload clearance and module spacing (plan view).

A module, seen from above, is its four **rotor disks** (radius the propeller radius
:math:`r_p`, centred on the rotor axes), its four **arms** (segments from the module
centre to the rotor axes) and its **hub**, the frame body: a disk of radius
:math:`r_h = \max(0, a - r_p)` about the module centre (``a`` the arm length).  The
hub radius is chosen so that the hub and the rotor disk of an arm together cover that
arm (:math:`r_h + r_p \ge a`); a module's plan view is then exactly the union of its
five disks, and every distance below is a distance between disks and the outline.

**Payload clearance** of a layout (metres)

.. math:: c_P(\theta) = \min_{\text{disks } D} \big(\operatorname{sd}(x_D, \Gamma) - r_D\big) - g,

the least distance between any module disk and the payload's outline :math:`\Gamma`
(the plan view of the payload: the prism's footprint with its notches, a mesh's
mid-plane section), minus the gap ``g = ThrustModule.rotor_gap``; ``sd`` is the
signed distance to the region enclosed by :math:`\Gamma` (negative inside), so
:math:`c_P < 0` when a disk overlaps the payload or comes closer than the gap.

**Module spacing**: module centres at least ``Problem.clearance`` apart (default
:math:`2 (a + r_p) + g`: the circles covering two modules' rotor disks, plus the gap),
so rotor disks of different modules never overlap.

Constraint form for the optimizers
----------------------------------
For the formulations the payload clearance is written as **one smooth constraint per
(disk, outline edge) pair**,

.. math:: \|x_D - \Pi_e(x_D)\|^2 - (r_D + g)^2 \ge 0, \qquad
          \Pi_e(x) = a_e + \operatorname{clip}\!\Big(\tfrac{(x - a_e)\cdot e}{e\cdot e}, 0, 1\Big)\, e ,

the squared distance from the disk centre to the edge segment (continuously
differentiable in :math:`x_D`: the gradient of a squared distance to a convex set is
:math:`2 (x - \Pi(x))`; the rotor and module centres are CasADi functions of θ in
:mod:`.model`).  All of them holding is equivalent to :math:`c_P \ge 0`: they say no
disk comes within the gap of the outline; the module centre lies outside the payload
by construction (it is ``rod_length`` beyond the outermost crossing of its ray) and
the union of a module's disks is connected, so no disk can sit inside the payload
either.  No sign test is needed, which keeps the form smooth.  IPOPT takes these as
ordinary inequality constraints (``5 N × n_edges`` of them); Nelder–Mead takes the
exact L1 penalty :math:`\sum \max(0, r_D + g - \operatorname{dist})` in metres.

The exact value reported with every result (:func:`clearance_report`) is computed
independently with shapely (signed point–polygon distances).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "BUILDABLE_TOL",
    "ClearanceReport",
    "Violation",
    "clearance_report",
    "disk_centres",
    "disk_radii",
    "edge_distances",
    "keepout_penalty",
    "keepout_constraints",
    "part_clearances",
]

#: Numerical tolerance (m) below zero at which a clearance still counts as met: 10 nm,
#: far below any manufacturing tolerance and above IPOPT's constraint tolerance
#: (1e-10 on squared distances, i.e. about 1e-9 m).
BUILDABLE_TOL = 1e-8

_PART_NAMES = ("rotor 1", "rotor 2", "rotor 3", "rotor 4", "hub")


def disk_radii(module) -> np.ndarray:
    """Radii (m) of a module's five disks: four rotor disks, then the hub."""
    rp = module.propeller_diameter / 2
    return np.array([rp, rp, rp, rp, module.hub_radius])


def disk_centres(module_centres: np.ndarray, rotor_positions: np.ndarray) -> np.ndarray:
    """Disk centres, shape (N, 5, 2): each module's four rotor axes, then its centre (m)."""
    n = module_centres.shape[0]
    return np.concatenate([rotor_positions.reshape(n, 4, 2), module_centres[:, None, :]], axis=1)


def edge_distances(points: np.ndarray, outline: np.ndarray) -> np.ndarray:
    """Unsigned distance (m) from each point (shape (..., 2)) to the closed polygon's boundary."""
    pts = np.asarray(points, dtype=float)
    flat = pts.reshape(-1, 2)
    a = outline
    e = np.roll(outline, -1, axis=0) - outline
    d = flat[:, None, :] - a[None]
    t = np.clip((d * e[None]).sum(-1) / (e * e).sum(-1)[None], 0.0, 1.0)
    q = d - t[..., None] * e[None]
    return np.sqrt((q * q).sum(-1)).min(axis=1).reshape(pts.shape[:-1])


def keepout_penalty(
    outline: np.ndarray, module_centres: np.ndarray, rotor_positions: np.ndarray, module, buffer: float = 0.0
) -> float:
    r"""Exact L1 penalty :math:`\sum_D \max(0, r_D + g + b - \operatorname{dist}(x_D, \Gamma))` (m).

    Zero exactly when the payload clearance is at least ``buffer`` ``b`` (m; module docstring).
    """
    dist = edge_distances(disk_centres(module_centres, rotor_positions), outline)
    need = disk_radii(module)[None, :] + module.rotor_gap + buffer
    return float(np.clip(need - dist, 0.0, None).sum())


def keepout_constraints(outline: np.ndarray, module_centres, rotor_positions, module):
    """CasADi column of ``dist² − (r_D + g)²`` for every (disk, edge) pair (all must be ≥ 0).

    ``module_centres`` is 2 × N and ``rotor_positions`` 2 × 4N (CasADi ``SX``/``MX``, metres).
    """
    import casadi as ca

    n = module_centres.shape[1]
    radii = disk_radii(module) + module.rotor_gap
    a_all = outline
    e_all = np.roll(outline, -1, axis=0) - outline
    rows = []
    for i in range(n):
        points = [rotor_positions[:, 4 * i + j] for j in range(4)] + [module_centres[:, i]]
        for p, r in zip(points, radii):
            for a, e in zip(a_all, e_all):
                d = p - ca.DM(a)
                t = ca.fmin(ca.fmax(ca.dot(d, ca.DM(e)) / float(e @ e), 0.0), 1.0)
                q = d - t * ca.DM(e)
                rows.append(ca.dot(q, q) - r**2)
    return ca.vertcat(*rows)


@dataclass(frozen=True)
class Violation:
    """One unmet keep-out condition.

    ``kind`` is ``"payload"`` (a disk of ``module`` overlaps the payload or its gap) or
    ``"spacing"`` (modules ``module`` and ``other`` closer than the clearance);
    modules and rotors are numbered from 1; ``clearance`` is negative (m).
    """

    kind: str
    module: int
    part: str
    clearance: float
    other: int | None = None

    def describe(self) -> str:
        if self.kind == "payload":
            return (
                f"module {self.module} {self.part}: {-self.clearance * 1000:.1f} mm into the payload's "
                "keep-out (overlap or inside the gap)"
            )
        return (
            f"modules {self.module} and {self.other}: centres {-self.clearance * 1000:.1f} mm closer than the clearance"
        )

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "module": self.module,
            "part": self.part,
            "other_module": self.other,
            "clearance": self.clearance,
            "what": self.describe(),
        }


@dataclass(frozen=True)
class ClearanceReport:
    """Keep-out check of one layout (exact, shapely).

    Attributes
    ----------
    payload_clearance : float
        :math:`c_P` (m): least disk-to-outline distance minus the gap; negative when violated.
    part_clearances : ndarray, shape (N, 5)
        The same per module and disk (rotors 1–4, hub), m.
    spacing_clearance : float
        Least centre distance minus ``Problem.clearance`` (m; ``inf`` for one module).
    violations : list of Violation
    """

    payload_clearance: float
    part_clearances: np.ndarray
    spacing_clearance: float
    violations: list = field(default_factory=list)

    @property
    def buildable(self) -> bool:
        """Payload clearance and spacing both met (within :data:`BUILDABLE_TOL`)."""
        return not self.violations

    def to_dict(self) -> dict:
        return {
            "payload_clearance": self.payload_clearance,
            "spacing_clearance": self.spacing_clearance if math.isfinite(self.spacing_clearance) else None,
            "buildable": self.buildable,
            "violations": [v.to_dict() for v in self.violations],
        }


def part_clearances(outline: np.ndarray, module_centres: np.ndarray, rotor_positions: np.ndarray, module) -> np.ndarray:
    """Signed clearance (m) of every module disk, shape (N, 5): rotors 1–4, hub (exact, shapely).

    ``sd(x_D, Γ) − r_D − g``, with ``sd`` the signed distance to the payload region.
    """
    import shapely

    poly = shapely.Polygon(outline)
    centres = disk_centres(np.asarray(module_centres, float), np.asarray(rotor_positions, float))
    n = centres.shape[0]
    flat = centres.reshape(-1, 2)
    dist = shapely.distance(shapely.points(flat), poly.exterior)
    inside = shapely.contains_xy(poly, flat[:, 0], flat[:, 1])
    signed = np.where(inside, -dist, dist).reshape(n, 5)
    return signed - disk_radii(module)[None, :] - module.rotor_gap


def clearance_report(
    outline: np.ndarray, module_centres: np.ndarray, rotor_positions: np.ndarray, module, centre_clearance: float
) -> ClearanceReport:
    """Exact keep-out check with shapely (module docstring).

    Parameters
    ----------
    outline : ndarray, shape (n, 2)
        Payload outline, m.
    module_centres : ndarray, shape (N, 2)
    rotor_positions : ndarray, shape (4N, 2)
        Plan-view positions, m, same frame as the outline.
    module : ThrustModule
    centre_clearance : float
        Least allowed distance between module centres, m.
    """
    part = part_clearances(outline, module_centres, rotor_positions, module)
    n = part.shape[0]
    violations = []
    for i, k in zip(*np.nonzero(part < -BUILDABLE_TOL)):
        violations.append(Violation("payload", int(i) + 1, _PART_NAMES[k], float(part[i, k])))
    spacing = math.inf
    if n > 1:
        i_idx, j_idx = np.triu_indices(n, 1)
        gaps = np.linalg.norm(module_centres[i_idx] - module_centres[j_idx], axis=1) - centre_clearance
        spacing = float(gaps.min())
        for i, j, gp in zip(i_idx, j_idx, gaps):
            if gp < -BUILDABLE_TOL:
                violations.append(Violation("spacing", int(i) + 1, "centre", float(gp), other=int(j) + 1))
    return ClearanceReport(float(part.min()), part, spacing, violations)
