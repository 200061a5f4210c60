r"""Symbolic rigid-body model of the payload–module assembly (CasADi).

The assembly is one rigid body (paper eq. 1).  Everything that depends on the
layout — attachment points, mass, centre of mass, inertia, rotor positions — is a
CasADi ``SX`` expression of the symbolic angles :math:`\theta \in \mathbb{R}^N`.
The linear matrices of paper eq. 2 are ``casadi.jacobian`` of the nonlinear
dynamics at hover; none is written by hand.

State, input, disturbance
-------------------------
``x = [p (3), v (3), (roll, pitch, yaw) (3), omega (3)]``

* ``p`` is the world position of the **reference point** ``O`` (the centroid of the
  payload outline, the origin of the payload frame), ``v = dp/dt``;
* roll–pitch–yaw are Z-Y-X Euler angles, ``R = Rz(yaw) Ry(pitch) Rx(roll)`` maps body
  to world;
* ``omega`` is the body angular velocity in body axes.

``u`` (4N): rotor thrusts in newtons, module by module, rotors in the order of
:attr:`ThrustModule.rotor_angles`.  ``d = [f_d (3), t_d (3)]``: disturbance wrench at ``O``.

Offset centre of mass
---------------------
The centre of mass ``c(θ)`` (body frame, relative to ``O``) moves with the layout.
The equations are written at the centre of mass and mapped back to ``O``:

.. math::

    J_c \dot\omega = \tau_O - c \times F_b - \omega \times J_c \omega, \qquad
    \ddot p = R\,(F_b/m + \Delta) - R(\dot\omega \times c + \omega \times (\omega \times c)),

where :math:`F_b = (0, 0, \sum u) + R^T f_d` is the body-frame force on the body
except gravity, :math:`\Delta = R^T g` brings gravity in, :math:`\tau_O` is the torque
of thrusts, rotor drag and ``t_d`` about ``O``, and :math:`J_c` the inertia about the
centre of mass.  Gravity acts at ``c``, so at hover the rotor torques about ``O``
must balance :math:`c \times m g`; the hover wrench is
:math:`b(\theta) = m g\,[1, c_y, -c_x, 0]`.  ``A`` does not depend on ``θ``, even with
``c ≠ 0`` (measured: equal across layouts to 1e-14): at hover the thrust and gravity
moments about the centre of mass cancel, so the gravity coupling drops out of the
linearization; θ enters through ``B(θ)`` and ``B_d(θ)``.

Disturbance models
------------------
``"physical"`` (default): ``f_d`` is a world-frame force (N) and ``t_d`` a body-frame
torque (N·m) applied at ``O``, entering through mass and inertia as above.  This is the
paper's definition of the disturbance ("a force f_d and a torque t_d applied at the
origin of the body frame") and the only reading under which :math:`B_d(\theta)`
depends on θ "through the inertia of the system", as the paper says it does.

``"unit"``: ``f_d`` and ``t_d`` enter directly as accelerations,
:math:`\ddot p \mathrel{+}= f_d`, :math:`\dot\omega \mathrel{+}= t_d`, giving the paper's
literal ``B_d(4,1)=B_d(5,2)=B_d(6,3)=B_d(10,4)=B_d(11,5)=B_d(12,6)=1`` (a constant
:math:`B_d`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..errors import ParameterError
from ..payload.geometry import Payload
from .actuation import DEFAULT_ACTUATION, Allocation, check_actuation
from .mount import mount_function, mount_pose_sx
from .thrust_module import GRAVITY, ThrustModule

__all__ = ["RigidBodyModel", "DISTURBANCE_MODELS", "NX", "STATE_NAMES", "exit_distance_function", "rotation_matrix"]

DISTURBANCE_MODELS = ("physical", "unit")
NX, ND = 12, 6
#: Names of the 12 states in the order of :class:`RigidBodyModel`.
STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r")
#: Largest accepted ``|theta|`` (rad): 16 turns.  Angles are periodic, so anything
#: beyond a few turns is a unit or input mistake (and far beyond it, cos/sin lose all
#: precision and degrees overflow).
MAX_ABS_ANGLE = 32 * np.pi
#: Size of the number vector of :meth:`RigidBodyModel.numbers_parametric`.
N_MODEL_NUMBERS = 18


def rotation_matrix(rpy):
    """Body-to-world rotation ``Rz(yaw) Ry(pitch) Rx(roll)`` for a CasADi or numpy triple."""
    phi, th, psi = rpy[0], rpy[1], rpy[2]
    cf, sf, ct, st, cp, sp = ca.cos(phi), ca.sin(phi), ca.cos(th), ca.sin(th), ca.cos(psi), ca.sin(psi)
    return ca.vertcat(
        ca.horzcat(cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
        ca.horzcat(sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
        ca.horzcat(-st, ct * sf, ct * cf),
    )


def _euler_rates(rpy, omega):
    """Roll–pitch–yaw rates from the body angular velocity (Z-Y-X convention)."""
    phi, th = rpy[0], rpy[1]
    cf, sf, ct, tt = ca.cos(phi), ca.sin(phi), ca.cos(th), ca.tan(th)
    return ca.vertcat(
        omega[0] + sf * tt * omega[1] + cf * tt * omega[2],
        cf * omega[1] - sf * omega[2],
        (sf * omega[1] + cf * omega[2]) / ct,
    )


def _skew_outer(v):
    """``|v|² I - v vᵀ`` (parallel-axis term) for a CasADi 3-vector."""
    return ca.dot(v, v) * ca.SX.eye(3) - ca.mtimes(v, v.T)


def exit_distance_function(outline: np.ndarray) -> ca.Function:
    """``angle (rad) → distance (m)`` from the payload origin to ``outline`` along that ray, one SX function.

    The outermost ray–outline crossing (:func:`~casadi_codesign.payload.geometry.ray_exit_distance`):
    the ``"ray"`` mount's reach less the rod.
    """
    angle = ca.SX.sym("angle")
    reach, _ = mount_pose_sx(angle, np.asarray(outline, dtype=float), 0.0, "ray")
    return ca.Function("k_exit_distance", [angle], [reach])


@dataclass(eq=False)
class RigidBodyModel:
    """CasADi model of ``payload`` carried by ``n_modules`` copies of ``module``.

    Attributes (CasADi functions, all built once)
    ---------------------------------------------
    geometry : Function ``theta -> (module_centres 3xN, rotor_positions 3x4N, com 3x1, inertia_com 3x3, mass)``
    wrench_map : Function ``theta -> (M 4x4N, b 4x1)``: ``M u`` is [total thrust; torque about O] of the
        rotor thrusts the controller commands, ``b`` the hover wrench.  Under an ``actuation`` other than
        ``"rotors"`` this is ``M P`` (:mod:`.actuation`): the commanded wrench map.
    rotor_wrench_map : Function ``theta -> (M 4x4N, b 4x1)``: the rotors' own wrench map (any actuation).
    linearization : Function ``(theta, u) -> (A 12x12, B 12x4N, Bd 12x6)`` at ``x = 0, d = 0``; ``B`` is
        ``B P`` under an actuation other than ``"rotors"`` (the input matrix of the commandable thrusts).
    allocation : Function ``theta -> G (4N x m)`` (``None`` under ``"rotors"``): rotor thrusts ``u = G v``
        from the controller's commands ``v`` (:mod:`.actuation`).
    dynamics : Function ``(x, u, d, theta) -> xdot``: the nonlinear model of the rotor thrusts ``u``
        (physical: any actuation).
    """

    payload: Payload
    module: ThrustModule
    n_modules: int
    disturbance: str = "physical"
    gravity: float = GRAVITY
    actuation: str = DEFAULT_ACTUATION
    theta: ca.SX = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if isinstance(self.n_modules, bool) or not isinstance(self.n_modules, (int, np.integer)):
            raise ParameterError(f"the number of modules must be an integer, got {self.n_modules!r}")
        if self.n_modules < 1:
            raise ParameterError(f"the number of modules must be at least 1, got {self.n_modules}")
        self.n_modules = int(self.n_modules)
        if self.disturbance not in DISTURBANCE_MODELS:
            raise ParameterError(f"disturbance model must be one of {DISTURBANCE_MODELS}, got {self.disturbance!r}")
        check_actuation(self.actuation)
        self._build()

    @property
    def n_inputs(self) -> int:
        return 4 * self.n_modules

    # ------------------------------------------------------------------ build
    def _assemble(self, theta, x, u, d, m_p, com_p, J_p, pose=None, module_numbers=None) -> dict:
        """Geometry, mass properties, wrench map and dynamics for payload mass ``m_p``, centre of mass
        ``com_p`` (3) and inertia ``J_p`` (3x3): numbers (the model's own payload) or CasADi symbols.

        ``pose`` (optional): ``(reach, rod_yaw)``, N symbols each: each module centre's distance
        from ``O`` along its ray (m) and its rod's direction (rad); default the mount's
        expressions of θ (:meth:`pose`, :mod:`.mount`).  ``module_numbers`` (optional):
        ``(mass, inertia diagonal (3), yaw drag)`` of the module as CasADi symbols instead of its values."""
        N, mod = self.n_modules, self.module
        centres, rotors, spins, inertias, offsets = [], [], [], [], []
        m_q, I_diag, yaw_drag = (mod.mass, mod.inertia, mod.yaw_drag) if module_numbers is None else module_numbers
        Iq = ca.diag(ca.SX(I_diag)) if module_numbers is not None else ca.SX(np.diag(mod.inertia))
        for i in range(N):
            th = theta[i]
            reach_i, rod_yaw_i = self.pose(th) if pose is None else (pose[0][i], pose[1][i])
            centre = ca.vertcat(reach_i * ca.cos(th), reach_i * ca.sin(th), mod.mount_height)
            yaw = (rod_yaw_i if mod.orientation == "radial" else 0.0) + mod.yaw_offset
            cy, sy = ca.cos(yaw), ca.sin(yaw)
            Rz = ca.vertcat(ca.horzcat(cy, -sy, 0), ca.horzcat(sy, cy, 0), ca.horzcat(0, 0, 1))
            inertias.append(ca.mtimes([Rz, Iq, Rz.T]))
            centres.append(centre)
            offsets.append([])
            for alpha, s in zip(mod.rotor_angles, mod.spin):
                dx, dy = mod.arm_length * ca.cos(yaw + alpha), mod.arm_length * ca.sin(yaw + alpha)
                rotors.append(centre + ca.vertcat(dx, dy, 0))
                offsets[-1].append((dx, dy))
                spins.append(s)
        centres_m = ca.horzcat(*centres)
        rotors_m = ca.horzcat(*rotors)

        mass = m_p + N * m_q
        com = (m_p * com_p + m_q * ca.sum2(centres_m)) / mass
        dp = com_p - com
        J_c = J_p + m_p * _skew_outer(dp)
        for centre, Ii in zip(centres, inertias):
            J_c = J_c + Ii + m_q * _skew_outer(centre - com)

        spins_v = ca.DM(spins).T
        M = ca.vertcat(ca.DM.ones(1, 4 * N), rotors_m[1, :], -rotors_m[0, :], yaw_drag * spins_v)
        hover_wrench = mass * self.gravity * ca.vertcat(1, com[1], -com[0], 0)
        allocation = None
        M_cmd = M
        if self.actuation != "rotors":
            allocation = Allocation(self.actuation, offsets, yaw_drag, mod.spin)
            M_cmd = allocation.project(M)

        def rigid_body(wrench):  # nonlinear dynamics under a wrench about O (module docstring)
            v, rpy, omega = x[3:6], x[6:9], x[9:12]
            R = rotation_matrix(rpy)
            f_d, t_d = d[0:3], d[3:6]
            F_b = ca.vertcat(0, 0, wrench[0])
            tau_O = wrench[1:4]
            if self.disturbance == "physical":
                F_b = F_b + ca.mtimes(R.T, f_d)
                tau_O = tau_O + t_d
            gravity_b = ca.mtimes(R.T, ca.DM([0, 0, -self.gravity]))
            omega_dot = ca.solve(J_c, tau_O - ca.cross(com, F_b) - ca.cross(omega, ca.mtimes(J_c, omega)))
            acc_b = F_b / mass + gravity_b - ca.cross(omega_dot, com) - ca.cross(omega, ca.cross(omega, com))
            p_ddot = ca.mtimes(R, acc_b)
            if self.disturbance == "unit":
                p_ddot = p_ddot + f_d
                omega_dot = omega_dot + t_d
            return ca.vertcat(v, p_ddot, _euler_rates(rpy, omega), omega_dot)

        # The linear model is of the commanded thrusts (M P u); the plant's own dynamics of the rotors' (M u).
        xdot = rigid_body(ca.mtimes(M_cmd, u))
        return {
            "xdot": xdot,
            "rigid_body": rigid_body,  # wrench -> xdot: the plant's own dynamics of the rotors' M u (_build)
            "allocation": allocation,
            "M_rotors": M,
            "M": M_cmd,
            "b": hover_wrench,
            "centres": centres_m,
            "rotors": rotors_m,
            "com": com,
            "inertia_com": J_c,
            "mass": mass,
            "spins": spins,
        }

    def _build(self) -> None:
        N, pay = self.n_modules, self.payload
        theta = ca.SX.sym("theta", N)
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", 4 * N)
        d = ca.SX.sym("d", ND)
        self.theta = theta

        e = self._assemble(theta, x, u, d, pay.mass, ca.DM(pay.com), ca.SX(pay.inertia))
        xdot, M, hover_wrench, centres_m, rotors_m = e["xdot"], e["M"], e["b"], e["centres"], e["rotors"]
        com, J_c, mass, spins = e["com"], e["inertia_com"], e["mass"], e["spins"]

        self.dynamics = ca.Function(
            "dynamics",
            [x, u, d, theta],
            [xdot if e["allocation"] is None else e["rigid_body"](ca.mtimes(e["M_rotors"], u))],
            ["x", "u", "d", "theta"],
            ["xdot"],
        )
        A = ca.substitute(ca.jacobian(xdot, x), ca.vertcat(x, d), ca.DM.zeros(NX + ND))
        B = ca.substitute(ca.jacobian(xdot, u), ca.vertcat(x, d), ca.DM.zeros(NX + ND))
        Bd = ca.substitute(ca.jacobian(xdot, d), ca.vertcat(x, d), ca.DM.zeros(NX + ND))
        self.linearization = ca.Function("linearization", [theta, u], [A, B, Bd], ["theta", "u"], ["A", "B", "Bd"])
        self.wrench_map = ca.Function("wrench_map", [theta], [M, hover_wrench], ["theta"], ["M", "b"])
        self.rotor_wrench_map = (
            self.wrench_map
            if e["allocation"] is None
            else ca.Function("rotor_wrench_map", [theta], [e["M_rotors"], hover_wrench], ["theta"], ["M", "b"])
        )
        self.allocation = (
            None
            if e["allocation"] is None
            else ca.Function("allocation", [theta], [e["allocation"].G], ["theta"], ["G"])
        )
        self.geometry = ca.Function(
            "geometry",
            [theta],
            [centres_m, rotors_m, com, J_c, ca.SX(mass)],
            ["theta"],
            ["module_centres", "rotor_positions", "com", "inertia_com", "mass"],
        )
        self.total_mass = float(mass)
        self.spins = np.array(spins, dtype=float)
        # Symbolic pieces kept for formulations that stay symbolic (IPOPT, codegen).
        self.symbols = {"x": x, "u": u, "d": d, "theta": theta}
        self.expressions = {
            "xdot": xdot,
            "A": A,
            "B": B,
            "Bd": Bd,
            "M": M,
            "b": hover_wrench,
            "com": com,
            "inertia_com": J_c,
            "mass": ca.SX(mass),
        }

    def payload_parametric(self) -> dict:
        """The linear model with the payload's mass properties as parameters (built once, then cached).

        Returns ``{"theta", "u", "p", "A", "B", "Bd", "M", "b"}``: CasADi ``SX`` symbols and
        expressions at ``x = 0, d = 0`` like :attr:`expressions`, with the payload mass (kg),
        centre of mass (3, m, payload frame) and inertia about it (3 × 3 kg·m², column-major)
        stacked in ``p`` (13) instead of this model's payload values (:meth:`payload_parameters`).
        Outline, modules and layout are this model's.  One build serves every perturbed payload
        of the same outline (uncertain-payload scenarios), instead of one model per payload.
        """
        cached = getattr(self, "_parametric", None)
        if cached is not None:
            return cached
        N = self.n_modules
        theta = ca.SX.sym("theta", N)
        x, u, d = ca.SX.sym("x", NX), ca.SX.sym("u", 4 * N), ca.SX.sym("d", ND)
        p = ca.SX.sym("p", 13)
        e = self._assemble(theta, x, u, d, p[0], p[1:4], ca.reshape(p[4:13], 3, 3))
        zero = ca.DM.zeros(NX + ND)
        out = {"theta": theta, "u": u, "p": p, "M": e["M"], "b": e["b"]}
        for name, var in (("A", x), ("B", u), ("Bd", d)):
            out[name] = ca.substitute(ca.jacobian(e["xdot"], var), ca.vertcat(x, d), zero)
        self._parametric = out
        return out

    def numbers_parametric(self, p: ca.SX) -> dict:
        """The linear model with its numbers the symbols ``p`` (:data:`N_MODEL_NUMBERS`; built once, then cached).

        ``p`` stacks the payload's mass properties (:meth:`payload_parameters`, 13) and the
        module's mass (kg), inertia diagonal (3, kg·m²) and yaw-drag coefficient (m): what
        changes the numbers of the generated code but not its shape.  Returns
        ``{"written": {...}, "reach": {...}}``: the dicts of :attr:`expressions` (with
        ``theta``, ``u``) and of :meth:`reach_parametric`, in the symbols ``p`` as well.
        """
        cached = getattr(self, "_numbers", None)
        if cached is not None and cached[0] is p:
            return cached[1]
        N = self.n_modules
        theta, reach, rod_yaw = ca.SX.sym("theta", N), ca.SX.sym("reach", N), ca.SX.sym("rod_yaw", N)
        x, u, d = ca.SX.sym("x", NX), ca.SX.sym("u", 4 * N), ca.SX.sym("d", ND)
        zero = ca.DM.zeros(NX + ND)
        pay, mod = (p[0], p[1:4], ca.reshape(p[4:13], 3, 3)), (p[13], p[14:17], p[17])
        out = {}
        for key, pose in (("written", None), ("reach", (reach, rod_yaw))):
            e = self._assemble(theta, x, u, d, *pay, pose=pose, module_numbers=mod)
            part = {"theta": theta, "u": u, "M": e["M"], "b": e["b"]}
            if pose is not None:
                part.update({"reach": reach, "rod_yaw": rod_yaw})
            for name, var in (("A", x), ("B", u), ("Bd", d)):
                part[name] = ca.substitute(ca.jacobian(e["xdot"], var), ca.vertcat(x, d), zero)
            out[key] = part
        self._numbers = (p, out)
        return out

    def model_numbers(self) -> np.ndarray:
        """``p`` of :meth:`numbers_parametric` for this model's payload and module."""
        mod = self.module
        return np.concatenate(
            [self.payload_parameters(self.payload), [mod.mass], np.asarray(mod.inertia, float), [mod.yaw_drag]]
        )

    def reach_parametric(self) -> dict:
        """The linear model with each module's pose free symbols (built once, then cached).

        Returns ``{"theta", "reach", "rod_yaw", "u", "A", "B", "Bd", "M", "b", "module_centres",
        "rotor_positions"}``: CasADi ``SX`` like :attr:`expressions`, with the distance of
        module ``i``'s centre from ``O`` along its ray (m) and its rod's direction (rad)
        (:meth:`pose`) the symbols ``reach[i]`` and ``rod_yaw[i]`` instead of their piecewise
        expressions over the outline's pieces.  The model is then a small expression of
        ``(θ, reach, rod_yaw)`` (the outline enters only through :meth:`pose`, one angle at a
        time, e.g. one mapped :meth:`pose_function` kernel): the form the generated cost's
        compact front and the adjoint derivatives of the symbolic IPOPT formulation are built on.
        """
        cached = getattr(self, "_reach_parametric", None)
        if cached is not None:
            return cached
        N, pay = self.n_modules, self.payload
        theta, reach, rod_yaw = ca.SX.sym("theta", N), ca.SX.sym("reach", N), ca.SX.sym("rod_yaw", N)
        x, u, d = ca.SX.sym("x", NX), ca.SX.sym("u", 4 * N), ca.SX.sym("d", ND)
        e = self._assemble(theta, x, u, d, pay.mass, ca.DM(pay.com), ca.SX(pay.inertia), pose=(reach, rod_yaw))
        zero = ca.DM.zeros(NX + ND)
        out = {
            "theta": theta,
            "reach": reach,
            "rod_yaw": rod_yaw,
            "u": u,
            "M": e["M"],
            "b": e["b"],
            "module_centres": e["centres"],
            "rotor_positions": e["rotors"],
        }
        for name, var in (("A", x), ("B", u), ("Bd", d)):
            out[name] = ca.substitute(ca.jacobian(e["xdot"], var), ca.vertcat(x, d), zero)
        self._reach_parametric = out
        return out

    def pose(self, angle):
        """``(reach, rod_yaw)`` of a module at attachment angle ``angle`` (rad, CasADi ``SX``):
        its centre's distance from ``O`` along the ray (m) and its rod's direction (rad), by the
        module's mount (:func:`.mount.mount_pose_sx`)."""
        mod = self.module
        return mount_pose_sx(angle, self.payload.outline, mod.rod_length, mod.mount)

    def reach(self, angle):
        """Distance (m) from ``O`` of a module centre at attachment angle ``angle`` (rad, CasADi ``SX``)."""
        return self.pose(angle)[0]

    def pose_function(self) -> ca.Function:
        """``angle → (reach, rod_yaw)`` of one module as one SX function (:func:`.mount.mount_function`)."""
        mod = self.module
        return mount_function(self.payload.outline, mod.rod_length, mod.mount)

    @staticmethod
    def payload_parameters(payload: Payload) -> np.ndarray:
        """``p`` of :meth:`payload_parametric` for ``payload``: mass, centre of mass, inertia (column-major)."""
        com = np.asarray(payload.com, float).ravel()
        return np.concatenate([[payload.mass], com, np.asarray(payload.inertia, float).ravel(order="F")])

    # ------------------------------------------------------------------ helpers
    def check_theta(self, theta) -> np.ndarray:
        """Return ``theta`` as a float array of length N or raise :class:`ParameterError`.

        ``theta`` must be real numbers (no booleans, no complex values) in a flat
        sequence or an array of shape (N,) (or (N, 1), CasADi's column vectors).
        """
        raw = np.asarray(theta)
        if raw.dtype.kind not in "iuf" and raw.dtype != object:
            raise ParameterError(
                f"theta must be {self.n_modules} real angles in radians, got {raw.dtype.name} values {theta!r}"
            )
        if raw.dtype == object and any(
            isinstance(t, (bool, np.bool_, complex, np.complexfloating)) for t in raw.reshape(-1)
        ):
            raise ParameterError(f"theta must be {self.n_modules} real angles in radians, got {theta!r}")
        if raw.ndim > 2 or (raw.ndim == 2 and 1 not in raw.shape):
            raise ParameterError(
                f"theta must be a flat list of {self.n_modules} angles in radians, got an array of shape {raw.shape}"
            )
        try:
            th = np.asarray(raw, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ParameterError(f"theta must be {self.n_modules} angles in radians, got {theta!r}") from None
        if th.size != self.n_modules:
            raise ParameterError(
                f"theta has {th.size} angle(s) but the problem has {self.n_modules} module(s); "
                f"give exactly {self.n_modules} comma-separated radians"
            )
        if not np.all(np.isfinite(th)):
            raise ParameterError(f"theta must be finite radians, got {th.tolist()}")
        if np.any(np.abs(th) > MAX_ABS_ANGLE):
            bad = float(th[np.argmax(np.abs(th))])
            raise ParameterError(
                f"theta = {bad:.6g} rad is {abs(bad) / (2 * np.pi):.3g} turns: attachment angles are radians "
                f"within ±{MAX_ABS_ANGLE:.0f} rad (±{MAX_ABS_ANGLE / (2 * np.pi):.0f} turns); wrap it to [0, 2π) "
                "or check whether it was given in degrees"
            )
        return th
