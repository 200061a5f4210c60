r"""The payload clearance of a layout as a code-generatable function θ → c_P (m).

The exact keep-out check of the package (:func:`casadi_codesign.vehicle.keepout.clearance_report`)
uses shapely; this module writes the same number with CasADi operations, so that the
generated library can tell a buildable layout from one that is not without Python:

.. math:: c_P(\theta) = \min_{i, D} \big(\operatorname{sd}(x_{iD}, \Gamma) - r_D\big) - g,

over the five disks ``D`` of every module ``i`` (four rotor disks of the propeller
radius, the hub disk), with ``sd`` the signed distance to the region enclosed by the
outline :math:`\Gamma` (negative inside) and ``g`` the rotor gap.  The unsigned
distance is the least point–segment distance over the outline's edges (exact, like
shapely's); its sign comes from the even–odd crossing rule (a horizontal ray from the
disk centre, counted against every edge that is not horizontal), which is what
``shapely.contains_xy`` decides for a simple polygon.  The edges are constants, so
the crossing abscissa of an edge is one multiply-add in the generated C.

A module's disks depend on its own angle only: the per-module part is one SX kernel
(``k_module_payload_clearance``, angle → five clearances) mapped over the modules, a
loop in the generated C, as the spacing function does for its pairs.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ...vehicle.keepout import disk_radii
from ...vehicle.rigid_body import RigidBodyModel

__all__ = ["payload_clearance_function", "signed_outline_distance"]


def signed_outline_distance(point: ca.SX, outline: np.ndarray) -> ca.SX:
    """Signed distance (m) from ``point`` (2 × 1 SX) to the closed polygon ``outline`` (n × 2), negative inside."""
    px, py = point[0], point[1]
    starts = np.asarray(outline, dtype=float)
    edges = np.roll(starts, -1, axis=0) - starts
    squared, crossings = [], 0
    for (ax, ay), (ex, ey) in zip(starts, edges):
        dx, dy = px - ax, py - ay
        t = ca.fmin(ca.fmax((dx * ex + dy * ey) / float(ex * ex + ey * ey), 0.0), 1.0)
        qx, qy = dx - t * ex, dy - t * ey
        squared.append(qx * qx + qy * qy)
        if ey != 0.0:
            # The edge straddles the horizontal through the point, to the point's right.
            straddles = (py < ay) != (py < ay + ey)
            right = px < ax + (py - ay) * float(ex / ey)
            crossings = crossings + ca.logic_and(straddles, right)
    distance = ca.sqrt(ca.mmin(ca.vertcat(*squared)))
    inside = ca.fmod(crossings, 2) == 1
    return ca.if_else(inside, -distance, distance)


def payload_clearance_function(problem, name: str) -> ca.Function:
    """``<name>_payload_clearance``: θ (N, rad) → (payload_clearance (m), part_clearances 5 × N (m)).

    ``payload_clearance`` is :meth:`.Problem.payload_clearance`; column ``i`` of
    ``part_clearances`` holds module ``i``'s rotors 1–4 and hub, like row ``i`` of
    :attr:`.ClearanceReport.part_clearances` (column-major, so the same memory layout as
    that N × 5 array in row-major order).
    """
    module = problem.module
    one = RigidBodyModel(problem.payload, module, 1, problem.disturbance)
    angle = ca.SX.sym("angle")
    centre, rotors = one.geometry(angle)[:2]
    points = [rotors[:2, j] for j in range(4)] + [centre[:2, 0]]
    need = disk_radii(module) + module.rotor_gap
    parts = [signed_outline_distance(p, problem.payload.outline) - float(r) for p, r in zip(points, need)]
    kernel = ca.Function("k_module_payload_clearance", [angle], [ca.vertcat(*parts)])
    theta = ca.MX.sym("theta", problem.n_modules)
    per_module = kernel.map(problem.n_modules, "serial")(theta.T)
    return ca.Function(
        f"{name}_payload_clearance",
        [theta],
        [ca.mmin(per_module), per_module],
        ["theta"],
        ["payload_clearance", "part_clearances"],
    )
