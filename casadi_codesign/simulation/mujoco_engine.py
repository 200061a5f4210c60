r"""The closed loop flown in MuJoCo: an independent physics engine under the package's controller.

:class:`MujocoClosedLoop` is a :class:`~.simulators.ClosedLoop` whose plant is the exported MJCF
model (:func:`casadi_codesign.export.mjcf_text`: one free rigid body with the design's mass
properties, one motor per rotor making its thrust and yaw reaction) integrated by MuJoCo's
RK4, instead of the package's CasADi model.  Everything else is the package simulator's:

* the state fed back is built from MuJoCo's: position of the body frame ``O``
  (``qpos[0:3]``), its world velocity (``qvel[0:3]``), the roll–pitch–yaw of the quaternion
  ``qpos[3:7]`` (Z-Y-X, yaw unwrapped along the run) and the body angular velocity
  (``qvel[3:6]``), the model's frames;
* the command :math:`\bar u - K (x - x_\text{ref})` (yaw error wrapped, integral action as in
  the package) at the controller rate, each rotor clipped at its limits, held over the period;
* the white-noise disturbance is the very sequence the package's simulator draws for the
  same seed (:class:`~.references.SimulationOptions`), held over each integration step and
  applied as MuJoCo's ``xfrc_applied`` (a world wrench at the centre of mass): for the
  ``"physical"`` model the force ``f_d`` at ``O`` and the body torque ``t_d``; for ``"unit"``
  the wrench that adds ``f_d`` to the acceleration of ``O`` and ``t_d`` to the angular
  acceleration, as the package's model does;
* an added mass swaps in the MJCF of the assembly with the mass attached, at the same state.

Differences that remain: MuJoCo integrates the attitude as a quaternion, the package as Euler
angles (both RK4 at the same step, so trajectories agree to the integration error), and the
disturbance torque is held constant in world axes over a step (the package: in body axes),
a difference of order ``h·|ω|`` of a noise sample.  Wind: the package's gust sequence for the
same seed and its drag model (:func:`.simulators.drag_function`: bluff-body drag of payload and
modules, rotor drag), evaluated at the state at the start of each integration step and held
over it (the package evaluates it at every Runge–Kutta stage).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..errors import BackendError, ParameterError
from ..vehicle.rigid_body import NX, RigidBodyModel
from .memory import check_memory
from .noise import noise_factor
from .references import SimulationOptions
from .simulators import ClosedLoop, SimulationResult, drag_function

__all__ = [
    "ENGINES",
    "MujocoClosedLoop",
    "closed_loop_class",
    "import_mujoco",
    "quaternion_to_rpy",
    "rpy_to_quaternion",
]

#: Plants a closed loop can fly on: the package's CasADi model, or the exported MJCF in MuJoCo.
ENGINES = ("package", "mujoco")


def import_mujoco():
    """The ``mujoco`` module, or :class:`BackendError` saying how to install it."""
    try:
        import mujoco
    except ImportError:
        raise BackendError(
            "the MuJoCo engine needs the mujoco package, which is not installed: "
            "pip install 'casadi-codesign[flight]' (or pip install mujoco), or use --engine package"
        ) from None
    return mujoco


def quaternion_to_rpy(q) -> np.ndarray:
    """Z-Y-X roll, pitch, yaw (rad) of a unit quaternion ``(w, x, y, z)``: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def rpy_to_quaternion(rpy) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of Z-Y-X roll, pitch, yaw (rad)."""
    cr, sr = math.cos(rpy[0] / 2), math.sin(rpy[0] / 2)
    cp, sp = math.cos(rpy[1] / 2), math.sin(rpy[1] / 2)
    cy, sy = math.cos(rpy[2] / 2), math.sin(rpy[2] / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def _cross(a, b) -> np.ndarray:
    """``a × b`` of two 3-vectors (cheaper than ``numpy.cross`` at this size)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _looks_bad(x: np.ndarray, x_ref: np.ndarray, opt: SimulationOptions) -> bool:
    """Whether a sample may fail a divergence check (then :meth:`ClosedLoop._first_bad` says which)."""
    if not np.all(np.isfinite(x)):
        return True
    if max(abs(x[6]), abs(x[7])) > opt.max_attitude:
        return True
    e = x[0:3] - x_ref[0:3]
    return math.sqrt(e @ e) > opt.max_position_error


class _Plant:
    """One MuJoCo model and data of the assembly (one payload configuration)."""

    def __init__(self, mujoco, asm, timestep: float, disturbance: str):
        from ..export.robot_files import mjcf_text

        self.mujoco = mujoco
        self.model = mujoco.MjModel.from_xml_string(mjcf_text(asm, timestep=timestep))
        self.data = mujoco.MjData(self.model)
        self.body = self.model.body("assembly").id
        self.com = np.asarray(asm.com, dtype=float)
        self.mass = float(asm.mass)
        self.inertia = np.asarray(asm.inertia_com, dtype=float)
        self.unit = disturbance == "unit"

    def set_state(self, x: np.ndarray) -> None:
        d = self.data
        d.qpos[0:3] = x[0:3]
        d.qpos[3:7] = rpy_to_quaternion(x[6:9])
        d.qvel[0:3] = x[3:6]
        d.qvel[3:6] = x[9:12]

    def state(self, previous_yaw: float | None) -> np.ndarray:
        d = self.data
        rpy = quaternion_to_rpy(d.qpos[3:7])
        if previous_yaw is not None:  # continuous yaw, as the package's Euler-angle state
            rpy[2] = previous_yaw + math.remainder(rpy[2] - previous_yaw, 2 * math.pi)
        return np.concatenate([d.qpos[0:3], d.qvel[0:3], rpy, d.qvel[3:6]])

    def apply_disturbance(self, dist: np.ndarray, physical: np.ndarray | None = None) -> None:
        """Set ``xfrc_applied`` (world force and torque at the centre of mass) for ``d = [f_d, t_d]``.

        ``physical`` (optional): one more wrench in the ``"physical"`` channel whatever the
        disturbance model, a world force at ``O`` and a body torque about it (the wind drag).
        """
        R = np.empty(9)
        self.mujoco.mju_quat2Mat(R, self.data.qpos[3:7])
        R = R.reshape(3, 3)
        f_d, t_d = dist[0:3], dist[3:6]
        lever = R @ self.com  # from O to the centre of mass, world axes
        if self.unit:
            force = self.mass * (f_d + R @ _cross(t_d, self.com))
            torque = R @ (self.inertia @ t_d)
        else:
            force = f_d
            torque = R @ t_d + _cross(-lever, f_d)
        if physical is not None:
            force = force + physical[0:3]
            torque = torque + R @ physical[3:6] + _cross(-lever, physical[0:3])
        self.data.xfrc_applied[self.body, 0:3] = force
        self.data.xfrc_applied[self.body, 3:6] = torque


class MujocoClosedLoop(ClosedLoop):
    """:class:`~.simulators.ClosedLoop` with MuJoCo as the plant (module docstring); same results type."""

    engine = "mujoco"

    def __init__(self, evaluation, gain=None, controller: str | None = None, integral=None):
        self.mujoco = import_mujoco()
        super().__init__(evaluation, gain, controller, integral)
        self._mj_plants: dict = {}

    def plant(self, added, timestep: float) -> _Plant:
        """The MuJoCo plant of the design (``added=None``) or of the design with a mass attached."""
        from ..export.assembly import assembly_of

        key = (None if added is None else (added.mass, added.position), timestep)
        if key not in self._mj_plants:
            asm = assembly_of(self.evaluation)
            if added is not None:
                prob = self.problem
                model = RigidBodyModel(
                    added.payload_with_mass(prob.payload), prob.module, prob.n_modules, prob.disturbance
                )
                _, _, com, J_c, mass = model.geometry(self.theta)
                asm = replace(asm, mass=float(mass), com=com.full().ravel(), inertia_com=J_c.full())
            self._mj_plants[key] = _Plant(self.mujoco, asm, timestep, self.problem.disturbance)
        return self._mj_plants[key]

    def _command(self, x, x_ref, xi, period: float):
        err = x - x_ref
        err[8] = math.remainder(err[8], 2 * math.pi)
        u_cmd = self.ubar - self.K @ err - self.K_integral @ xi
        u = np.clip(u_cmd, self.problem.u_min, self.problem.u_max)
        if xi.size and not np.any(u_cmd != u):
            xi = xi + period * err[list(self.integrated)]
        return u_cmd, u, xi

    def run(
        self, options: SimulationOptions | None = None, progress: bool = False, initial_state: np.ndarray | None = None
    ) -> SimulationResult:
        """Fly one run in MuJoCo (see the module docstring); the records of :meth:`ClosedLoop.run`."""
        opt = options or SimulationOptions()
        check_memory(
            opt.memory_estimate(self.problem.n_inputs),
            f"{opt.steps:,} controller steps ({opt.duration:g} s at {1 / opt.control_period:g} Hz)",
            "shorten --duration or lower --control-rate / --substeps",
        )
        n, dt, sub = opt.steps, opt.control_period, opt.substeps
        h = dt / sub
        t = np.arange(n) * dt
        ref = opt.reference.states(np.append(t, n * dt))
        # The package simulator's noise sequence for this seed (ClosedLoop.run): the same draws.
        noise_seq, gust_seq = np.random.SeedSequence(opt.seed).spawn(2)
        L = noise_factor(opt.noise_intensity) / math.sqrt(h)
        noise = np.random.default_rng(noise_seq).standard_normal((n * sub, 6)) @ L.T
        wind_v, drag = None, None
        if opt.wind is not None:  # the package's gust sequence and drag model, applied at each step's start
            wind_v = opt.wind.sample(n, dt, np.random.default_rng(gust_seq))
            drag = drag_function(self.problem.model, self.theta, opt.wind)
        attach = n
        if opt.added_mass is not None:
            attach = min(n, int(math.ceil(opt.added_mass.time / dt - 1e-9)))
        x = ref[0].copy() if initial_state is None else np.asarray(initial_state, dtype=float).reshape(NX).copy()
        n_u = self.problem.n_inputs
        X, Uc, Ua = np.empty((n + 1, NX)), np.empty((n, n_u)), np.empty((n, n_u))
        X[0] = x
        plant = self.plant(None, h)
        plant.set_state(x)
        xi = np.zeros(len(self.integrated))
        status, message, diverged_at, done = "ok", "", None, n
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n, desc="simulate (MuJoCo)", unit="step", leave=False, disable=None, mininterval=0.5)
        try:
            for k in range(n):
                if k == attach and opt.added_mass is not None:
                    plant = self.plant(opt.added_mass, h)
                    plant.set_state(x)
                Uc[k], Ua[k], xi = self._command(x, ref[k], xi, dt)
                plant.data.ctrl[:] = Ua[k]
                for j in range(sub):
                    extra = None
                    if drag is not None:
                        x_now = x if j == 0 else plant.state(x[8])
                        f_w, t_w = drag(x_now, Ua[k], wind_v[k])
                        extra = np.concatenate([f_w.full().ravel(), t_w.full().ravel()])
                    plant.apply_disturbance(noise[k * sub + j], extra)
                    self.mujoco.mj_step(plant.model, plant.data)
                x = plant.state(x[8])
                X[k + 1] = x
                bad, why = (
                    self._first_bad(x[None, :], ref[k + 1 : k + 2], opt)
                    if _looks_bad(x, ref[k + 1], opt)
                    else (None, "")
                )
                if bad is not None:
                    status, diverged_at, done = "diverged", float((k + 1) * dt), k + 1
                    message = f"{why} at t={diverged_at:.3f} s"
                    break
                if bar is not None and k % 200 == 199:
                    bar.update(200)
        finally:
            if bar is not None:
                bar.close()
        return self.result(t, X, ref, Uc, Ua, done, status, message, opt, diverged_at, wind_v)


def closed_loop_class(engine: str):
    """The closed-loop class of an engine of :data:`ENGINES` (:class:`ClosedLoop` or :class:`MujocoClosedLoop`)."""
    classes = {"package": ClosedLoop, "mujoco": MujocoClosedLoop}
    if engine not in classes:
        raise ParameterError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    return classes[engine]
