r"""The assembly of one design as parts: payload, modules and rotors, with their frames (numpy, SI units).

Every exported file (``design.yaml``, ``assembly.urdf``, ``assembly.xml``) is written from one
:class:`Assembly`, built from an :class:`~casadi_codesign.cost.problem.Evaluation`:

* the **body frame** is the payload frame of :mod:`casadi_codesign.vehicle.rigid_body`: origin
  ``O`` at the centroid of the payload outline, ``x``/``y`` in the payload mid-plane, ``z`` up;
* the payload is a rigid part of mass :math:`m_p`, centre of mass :math:`c_p` and inertia
  :math:`J_p` about :math:`c_p` (payload axes);
* module ``i`` is a rigid part of mass :math:`m_q` at its centre :math:`r_i`, its frame turned by
  :math:`\psi_i` about ``z`` (the rod direction for radial modules, plus the yaw offset), its
  principal inertia :math:`\mathrm{diag}(I_q)` about its centre in its own axes;
* rotor ``k`` (module by module, rotors in the order of :attr:`ThrustModule.rotor_angles`) sits
  at ``arm_length`` from its module centre at angle :math:`\psi_i + \alpha_j`, pushes along
  body ``+z`` with thrust :math:`u_k \in [u_l, u_h]` and makes the yaw reaction torque
  :math:`\kappa\, s_k\, u_k` about ``+z`` (spin sign :math:`s_k = \pm 1`).

The totals (mass, centre of mass, inertia about it) are the package's own
(:meth:`RigidBodyModel.geometry`, kept on the evaluation); :meth:`Assembly.summed_mass_properties`
recomputes them from the parts, and the two agree to rounding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Assembly", "assembly_of", "inertia_about_point"]


def inertia_about_point(inertia_com: np.ndarray, mass: float, com: np.ndarray, point: np.ndarray) -> np.ndarray:
    r"""Inertia about ``point`` of a body with ``inertia_com`` about its centre of mass ``com`` (parallel axes).

    :math:`J_P = J_c + m\,(|d|^2 I - d d^T)`, :math:`d = c - P`.
    """
    d = np.asarray(com, dtype=float) - np.asarray(point, dtype=float)
    return np.asarray(inertia_com, dtype=float) + mass * (d @ d * np.eye(3) - np.outer(d, d))


@dataclass(frozen=True)
class Assembly:
    """The parts of one design in the body frame (module docstring), SI units.

    Attributes
    ----------
    name : str
        Payload name.
    theta : ndarray (N,)
        Attachment angles, rad.
    payload_mass : float
        kg.
    payload_com : ndarray (3,)
        Payload centre of mass, m.
    payload_inertia : ndarray (3, 3)
        Payload inertia about its centre of mass, payload axes, kg·m².
    payload_outline : ndarray (n, 2)
        Outline vertices (counter-clockwise), m.
    payload_thickness : float
        m.
    module_mass : float
        Mass of one module, kg.
    module_inertia : ndarray (3,)
        Principal inertia of one module about its centre, module axes, kg·m².
    module_centres : ndarray (N, 3)
        m.
    module_yaw : ndarray (N,)
        Yaw of each module frame about ``z``, rad.
    attachment_points : ndarray (N, 2)
        Each rod's foot on the outline, m.
    rod_directions : ndarray (N,)
        Direction of each rod (foot to centre), rad.
    rotor_local : ndarray (4, 3)
        Rotor positions in a module frame, m (the same for every module).
    rotor_positions : ndarray (4N, 3)
        m.
    spin : ndarray (4N,)
        Yaw reaction sign of each rotor, +1 or -1.
    yaw_drag : float
        Torque-to-thrust ratio κ, m.
    thrust_min, thrust_max : float
        Thrust limits of every rotor, N.
    arm_length, propeller_radius : float
        m.
    mass : float
        Total mass, kg.
    com : ndarray (3,)
        Total centre of mass, m.
    inertia_com : ndarray (3, 3)
        Total inertia about the centre of mass, body axes, kg·m².
    gravity : float
        m/s².
    """

    name: str
    theta: np.ndarray
    payload_mass: float
    payload_com: np.ndarray
    payload_inertia: np.ndarray
    payload_outline: np.ndarray
    payload_thickness: float
    module_mass: float
    module_inertia: np.ndarray
    module_centres: np.ndarray
    module_yaw: np.ndarray
    attachment_points: np.ndarray
    rod_directions: np.ndarray
    rotor_local: np.ndarray
    rotor_positions: np.ndarray
    spin: np.ndarray
    yaw_drag: float
    thrust_min: float
    thrust_max: float
    arm_length: float
    propeller_radius: float
    mass: float
    com: np.ndarray
    inertia_com: np.ndarray
    gravity: float

    @property
    def n_modules(self) -> int:
        return int(self.module_centres.shape[0])

    @property
    def n_rotors(self) -> int:
        return int(self.rotor_positions.shape[0])

    @property
    def inertia_origin(self) -> np.ndarray:
        """Total inertia about ``O``, body axes, kg·m²."""
        return inertia_about_point(self.inertia_com, self.mass, self.com, np.zeros(3))

    @property
    def rotor_module(self) -> np.ndarray:
        """Index (0-based) of the module of each rotor, shape (4N,)."""
        return np.repeat(np.arange(self.n_modules), self.rotor_local.shape[0])

    def module_rotation(self, i: int) -> np.ndarray:
        """Rotation of module ``i``'s frame into the body frame (about ``z`` by its yaw), 3×3."""
        c, s = np.cos(self.module_yaw[i]), np.sin(self.module_yaw[i])
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def summed_mass_properties(self) -> tuple[float, np.ndarray, np.ndarray]:
        """``(mass, com, inertia about com)`` summed from the parts (parallel axes), for checks."""
        masses = [self.payload_mass] + [self.module_mass] * self.n_modules
        points = [self.payload_com] + list(self.module_centres)
        own = [self.payload_inertia] + [
            self.module_rotation(i) @ np.diag(self.module_inertia) @ self.module_rotation(i).T
            for i in range(self.n_modules)
        ]
        mass = float(sum(masses))
        com = sum(m * p for m, p in zip(masses, points)) / mass
        inertia = sum(inertia_about_point(J, m, p, com) for J, m, p in zip(own, masses, points))
        return mass, com, inertia


def assembly_of(evaluation) -> Assembly:
    """The :class:`Assembly` of an evaluated layout (``Problem.evaluate(theta)``)."""
    prob = evaluation.problem
    mod, pay = prob.module, prob.payload
    theta = np.asarray(evaluation.theta, dtype=float)
    poses = prob.mount_poses(theta)
    rod_yaw = np.asarray(poses.rod_yaw, dtype=float)
    module_yaw = (rod_yaw if mod.orientation == "radial" else np.zeros_like(rod_yaw)) + mod.yaw_offset
    alpha = np.asarray(mod.rotor_angles, dtype=float)
    rotor_local = np.column_stack([mod.arm_length * np.cos(alpha), mod.arm_length * np.sin(alpha), np.zeros(4)])
    return Assembly(
        name=pay.name,
        theta=theta.copy(),
        payload_mass=float(pay.mass),
        payload_com=np.asarray(pay.com, dtype=float).copy(),
        payload_inertia=np.asarray(pay.inertia, dtype=float).copy(),
        payload_outline=np.asarray(pay.outline, dtype=float).copy(),
        payload_thickness=float(pay.thickness),
        module_mass=float(mod.mass),
        module_inertia=np.asarray(mod.inertia, dtype=float),
        module_centres=np.asarray(evaluation.module_centres, dtype=float).T.copy(),
        module_yaw=module_yaw,
        attachment_points=np.asarray(poses.feet, dtype=float).copy(),
        rod_directions=rod_yaw,
        rotor_local=rotor_local,
        rotor_positions=np.asarray(evaluation.rotor_positions, dtype=float).T.copy(),
        spin=np.asarray(prob.model.spins, dtype=float).copy(),
        yaw_drag=float(mod.yaw_drag),
        thrust_min=float(mod.thrust_min),
        thrust_max=float(mod.thrust_max),
        arm_length=float(mod.arm_length),
        propeller_radius=float(mod.propeller_radius),
        mass=float(evaluation.mass),
        com=np.asarray(evaluation.com, dtype=float).copy(),
        inertia_com=np.asarray(evaluation.inertia, dtype=float).copy(),
        gravity=float(prob.model.gravity),
    )
