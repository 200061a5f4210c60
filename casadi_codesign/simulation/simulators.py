r"""Closed-loop simulation of the assembled rigid body (nonlinear and linearised).

The plant is the CasADi model of :mod:`casadi_codesign.vehicle.rigid_body` (``RigidBodyModel.dynamics``), the
controller the layout's gain ``K`` (H2 by default, or any gain such as the H∞ one of
:mod:`casadi_codesign.control.hinf`) plus the hover feedforward:

.. math:: u_\text{cmd}(t_k) = \bar u - K\,(x(t_k) - x_\text{ref}(t_k)), \qquad
          u(t) = \operatorname{clip}(u_\text{cmd}(t_k), u_l, u_h),\; t \in [t_k, t_k + \Delta)

(the yaw error is wrapped to :math:`(-\pi, \pi]`).  With integral action (``lqi``) the command
is :math:`\bar u - K_x (x - x_\text{ref}) - K_i \xi`, :math:`\xi_{k+1} = \xi_k + \Delta E (x - x_\text{ref})(t_k)`
on the position and yaw errors, held while a rotor is clipped (no wind-up).  The command is computed at the
controller rate :math:`1/\Delta` and held (zero-order hold); every rotor is clipped to
its thrust limits separately, and both the commanded and the applied thrusts are
recorded.  Between controller instants the state is integrated with ``substeps``
classical Runge–Kutta (RK4) steps of size :math:`h = \Delta/\text{substeps}`.

Noise discretisation
--------------------
The disturbance :math:`d = [f_d, t_d]` of the model is white noise of intensity
:math:`W` (6×6, in the units of the problem's disturbance model: accelerations for
``"unit"``, N and N·m for ``"physical"``), the process of the paper's Lyapunov
equation :math:`A_f S_2 + S_2 A_f^T + B_d W B_d^T = 0`.  The nonlinear simulator holds
``d`` constant over each RK4 step and draws it from :math:`\mathcal N(0, W/h)`: a
piecewise-constant process with the same integrated intensity (its covariance over
``h`` integrates to :math:`W`), so the stationary covariance approaches ``S_2`` as
:math:`h \to 0` (error of order :math:`h` times the closed-loop bandwidth).  The
linearised simulator (:func:`simulate_linear`) is *exact*: it propagates the
continuous closed loop :math:`\dot x = A_f x + B_d w` over a step with
:math:`\Phi = e^{A_f h}` and adds Gaussian noise of covariance
:math:`Q_h = \int_0^h e^{A_f s} B_d W B_d^T e^{A_f^T s}\,ds` (Van Loan's matrix
exponential), so its stationary covariance is ``S_2`` for any step.

Wind
----
:class:`Wind` is a mean horizontal wind plus gusts (a first-order Gauss–Markov
process per world axis) that acts through drag (see its docstring for the model,
coefficients and their sources).  The drag wrench is applied through the model's
*physical* disturbance channel (force at ``O`` in world axes, torque in body axes):
``dynamics`` is affine in ``d``, so the wind's contribution is
``f_phys(x, u, w) - f_phys(x, u, 0)`` whatever the noise model.

Added mass
----------
:class:`AddedMass` attaches a point mass at a given instant and place: from then on
the *plant* has the new mass, centre of mass and inertia (a second
``RigidBodyModel`` whose payload includes the point mass); the controller keeps the
gain and feedforward of the original design, as in the paper's experiment.

Lags
----
``ClosedLoop(..., actuators=ActuatorDynamics(...))`` adds a first-order motor thrust lag, a transport
delay on the commands and state-estimate noise (:mod:`.actuators`); without it (the default) none of them.

Divergence
----------
A run stops with ``status="diverged"`` when the state becomes non-finite, roll or
pitch exceed ``max_attitude`` (80° by default), or the position error exceeds
``max_position_error``.  The records then end at the last sample that passed the
checks: outputs never contain NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..checks import check_seed
from ..control.lqr import closed_loop_covariance, integral_closed_loop
from ..errors import ParameterError
from ..vehicle.rigid_body import NX, RigidBodyModel, rotation_matrix
from .actuators import ActuatorDynamics, actuated_step_function
from .arguments import finite_number
from .disturbances import AddedMass, Wind
from .memory import check_memory
from .noise import intensity_matrix, mahalanobis_to_saturation, noise_factor, van_loan
from .references import SimulationOptions
from .summary import run_summary

__all__ = [
    "RMSE_CHANNELS",
    "ClosedLoop",
    "LinearSimulation",
    "SimulationResult",
    "drag_function",
    "drag_wrench",
    "simulate",
    "simulate_linear",
]

#: Index of each RMSE channel in the state.
RMSE_CHANNELS = {"x": 0, "y": 1, "z": 2, "roll": 6, "pitch": 7, "yaw": 8}


# ---------------------------------------------------------------------- results
@dataclass(eq=False)
class SimulationResult:
    r"""One simulated run, sampled at the controller instants.

    Attributes
    ----------
    time : ndarray, shape (n,)
        Controller instants, s.
    state : ndarray, shape (n, 12)
        State at those instants (order of :data:`STATE_NAMES`).
    reference : ndarray, shape (n, 12)
        Reference state.
    thrust_command, thrust_applied : ndarray, shape (n, 4N)
        Commanded thrust (before clipping) and the clipped thrust held over the next
        period, N.
    mahalanobis : ndarray, shape (n,)
        :func:`mahalanobis_to_saturation` of the commanded thrust with the controller's
        predicted per-rotor standard deviations at intensity
        ``options.mahalanobis_intensity`` (``W = s I``, default the nominal intensity), so at
        hover it equals the design margin divided by ``√s``.
    status : str
        ``"ok"`` or ``"diverged"``.
    message : str
        Why a run diverged (empty when ``ok``).
    """

    time: np.ndarray
    state: np.ndarray
    reference: np.ndarray
    thrust_command: np.ndarray
    thrust_applied: np.ndarray
    mahalanobis: np.ndarray
    status: str
    message: str
    options: SimulationOptions
    controller: str
    u_min: float
    u_max: float
    predicted_covariance: np.ndarray | None = None
    diverged_at: float | None = None
    wind_velocity: np.ndarray | None = None

    @property
    def error(self) -> np.ndarray:
        """``state - reference`` with the yaw error wrapped to (-π, π], shape (n, 12)."""
        e = self.state - self.reference
        e[:, 8] = np.angle(np.exp(1j * e[:, 8]))
        return e

    def _window(self, start_time: float) -> np.ndarray:
        return self.time >= start_time - 1e-12

    def rmse(self, start_time: float = 0.0, remove_mean: bool = False) -> dict:
        """RMSE of x, y, z (m) and roll, pitch, yaw (rad) from ``start_time`` on; ``remove_mean``
        subtracts each channel's mean error first (what is left once a constant offset is set aside)."""
        e = self.error[self._window(start_time)]
        if e.shape[0] == 0:
            return {k: float("nan") for k in RMSE_CHANNELS}
        if remove_mean:
            e = e - e.mean(axis=0)
        return {k: float(np.sqrt(np.mean(e[:, i] ** 2))) for k, i in RMSE_CHANNELS.items()}

    @property
    def saturation_fraction(self) -> float:
        """Fraction of controller periods in which at least one rotor command is outside its limits."""
        if self.thrust_command.shape[0] == 0:
            return 0.0
        out = (self.thrust_command < self.u_min) | (self.thrust_command > self.u_max)
        return float(np.mean(np.any(out, axis=1)))

    @property
    def min_mahalanobis(self) -> float:
        return float(np.min(self.mahalanobis)) if self.mahalanobis.size else float("nan")

    def empirical_covariance(self, start_time: float = 0.0) -> np.ndarray:
        """Sample covariance of ``state - reference`` from ``start_time`` on, shape (12, 12)."""
        e = self.error[self._window(start_time)]
        if e.shape[0] < 2:
            raise ParameterError(f"too few samples after t={start_time} s to estimate a covariance; run longer")
        return np.cov(e, rowvar=False)

    def module_thrust(self) -> np.ndarray:
        """Applied thrust summed per module, shape (n, N), N."""
        n = self.thrust_applied.shape[1] // 4
        return self.thrust_applied.reshape(-1, n, 4).sum(axis=2)

    def summary(self, start_time: float = 0.0) -> dict:
        """JSON-ready summary (no time series; see :func:`.summary.run_summary`: null metrics when diverged)."""

        return run_summary(self, start_time)


# ---------------------------------------------------------------------- the closed loop
def drag_function(model: RigidBodyModel, theta: np.ndarray, wind: Wind) -> ca.Function:
    """``(x, u, v_wind) → (force, torque)``: the drag of :func:`drag_wrench` as one CasADi function.

    ``x`` the 12 states, ``u`` the applied rotor thrusts (N), ``v_wind`` the wind velocity
    (world, m/s); the force is in world axes at ``O`` (N), the torque in body axes about
    ``O`` (N·m): the ``"physical"`` disturbance channel.  Used by engines that apply the
    drag themselves (:mod:`.mujoco_engine`).
    """
    x, u, v = ca.SX.sym("x", NX), ca.SX.sym("u", model.n_inputs), ca.SX.sym("v_wind", 3)
    f, t = drag_wrench(model, theta, wind, x, u, v)
    return ca.Function("drag", [x, u, v], [f, t], ["x", "u", "v_wind"], ["force", "torque"])


def drag_wrench(model: RigidBodyModel, theta: np.ndarray, wind: Wind, x, u, v_wind):
    """Symbolic drag force (world, N) at ``O`` and torque (body, N·m) about ``O``."""
    pay = model.payload
    centres, rotors = (z.full() for z in model.geometry(theta)[:2])
    R = rotation_matrix(x[6:9])
    v_body = ca.mtimes(R.T, x[3:6])
    w_body = ca.mtimes(R.T, v_wind)
    omega = x[9:12]
    ext = np.ptp(pay.outline, axis=0)
    half_rho = 0.5 * wind.air_density
    force = ca.SX.zeros(3)
    torque = ca.SX.zeros(3)

    def bluff(point, cd, areas):
        rel = w_body - v_body - ca.cross(omega, ca.DM(point))
        f = half_rho * cd * ca.DM(areas) * ca.fabs(rel) * rel
        return f, ca.cross(ca.DM(point), f)

    elements = [
        (np.zeros(3), wind.payload_drag_coefficient, [pay.thickness * ext[1], pay.thickness * ext[0], pay.area])
    ]
    side, top = wind.module_side_area, wind.module_top_area
    elements += [(centres[:, i], wind.module_drag_coefficient, [side, side, top]) for i in range(centres.shape[1])]
    for point, cd, areas in elements:
        f, t = bluff(point, cd, areas)
        force, torque = force + f, torque + t
    for k in range(rotors.shape[1]):
        point = rotors[:, k]
        rel = w_body - v_body - ca.cross(omega, ca.DM(point))
        f = wind.rotor_drag * u[k] * ca.vertcat(rel[0], rel[1], 0)
        force, torque = force + f, torque + ca.cross(ca.DM(point), f)
    return ca.mtimes(R, force), torque


@dataclass(eq=False)
class _Plant:
    """CasADi models of one plant configuration (noise channel and physical wrench channel)."""

    noise_model: RigidBodyModel
    physical_model: RigidBodyModel


class ClosedLoop:
    """The nonlinear closed loop of one design: plant models, gain, feedforward, step functions.

    Parameters
    ----------
    evaluation : Evaluation
        The design (``Problem.evaluate(theta)``): layout, ``ubar``, ``A``, ``B``, ``Bd``, ``K``.
    gain : ndarray (4N, 12), optional
        Feedback gain; defaults to the design's LQR (H2) gain.
    controller : str
        Label of the gain in the results (``"lqr"``, ``"lqi"``, ``"hinf"``, ...).
    integral : LQISolution, optional
        Integral action (:func:`casadi_codesign.control.lqi_design_gain`), in place of ``gain``.
    actuators : ActuatorDynamics, optional
        Motor lag, command delay and state-estimate noise (:mod:`.actuators`); none by default.
    """

    def __init__(self, evaluation, gain=None, controller: str | None = None, integral=None, actuators=None):
        if actuators is not None and not isinstance(actuators, ActuatorDynamics):
            raise ParameterError(f"actuators must be an ActuatorDynamics or None, got {actuators!r}")
        self.actuators = actuators
        self.evaluation = evaluation
        self.problem = evaluation.problem
        self.theta = np.asarray(evaluation.theta, dtype=float)
        n_u = self.problem.n_inputs
        if integral is not None and gain is not None:
            raise ParameterError("give either a gain or an integral-action controller, not both")
        gain = integral.K_state if integral is not None else gain
        K = evaluation.K if gain is None else np.asarray(gain, dtype=float)
        if K.shape != (n_u, NX) or not np.all(np.isfinite(K)):
            raise ParameterError(f"gain must be a finite {n_u}x{NX} matrix, got shape {K.shape}")
        self.K = K
        self.integrated = () if integral is None else tuple(integral.integrated)
        self.K_integral = np.zeros((n_u, 0)) if integral is None else np.asarray(integral.K_integral, dtype=float)
        self.controller = controller or ("lqi" if integral is not None else "lqr" if gain is None else "custom")
        self.ubar = np.asarray(evaluation.ubar, dtype=float)
        self.augmented_gain = Ka = np.hstack([K, self.K_integral])
        self.Af, self._Bd = integral_closed_loop(
            evaluation.A, evaluation.B, evaluation.Bd, K, self.K_integral, self.integrated
        )
        if np.max(np.linalg.eigvals(self.Af).real) >= 0:
            raise ParameterError("the gain does not stabilize the linearised plant (max Re eig(A - B K) >= 0)")
        #: Predicted state covariance (12×12 plant block) and rotor σ at unit intensity.
        S2a = closed_loop_covariance(self.Af, self._Bd).S2
        self.S2_unit = S2a[:NX, :NX]
        self.sigma_unit = np.sqrt(np.clip(np.diag(Ka @ S2a @ Ka.T), 0.0, None))
        self._plants: dict = {}
        self._steps: dict = {}

    def predicted_covariance(self, W) -> np.ndarray:
        """Stationary covariance of the linearised closed loop for intensity ``W`` (Lyapunov)."""
        return self.predicted_augmented_covariance(W)[:NX, :NX]

    def predicted_augmented_covariance(self, W) -> np.ndarray:
        """Stationary covariance of the plant state and the integrators, (12 + n_i) square (Lyapunov)."""
        return closed_loop_covariance(self.Af, self._Bd, intensity_matrix(W)).S2

    def _plant(self, added: AddedMass | None) -> _Plant:
        key = None if added is None else (added.mass, added.position)
        if key not in self._plants:
            prob = self.problem
            payload = prob.payload if added is None else added.payload_with_mass(prob.payload)
            if added is None:
                noise = prob.model
            else:
                noise = RigidBodyModel(payload, prob.module, prob.n_modules, prob.disturbance, prob.model.gravity)
            physical = (
                noise
                if noise.disturbance == "physical"
                else RigidBodyModel(payload, prob.module, prob.n_modules, "physical", prob.model.gravity)
            )
            self._plants[key] = _Plant(noise, physical)
        return self._plants[key]

    def result(self, t, X, ref, Uc, Ua, done, status, message, opt, diverged_at, wind_v=None) -> SimulationResult:
        """The :class:`SimulationResult` of the first ``done`` controller periods of a run (any engine)."""
        cmd = Uc[:done]
        return SimulationResult(
            time=t[:done],
            state=X[:done],
            reference=ref[:done],
            thrust_command=cmd,
            thrust_applied=Ua[:done],
            mahalanobis=mahalanobis_to_saturation(
                cmd, self.sigma_unit * math.sqrt(opt.mahalanobis_intensity), self.problem.u_min, self.problem.u_max
            ),
            status=status,
            message=message,
            options=opt,
            controller=self.controller,
            u_min=self.problem.u_min,
            u_max=self.problem.u_max,
            predicted_covariance=self.predicted_covariance(opt.noise_intensity),
            diverged_at=diverged_at,
            wind_velocity=None if wind_v is None else wind_v[:done],
        )

    def _rhs(self, plant: _Plant, wind: Wind | None, u, v_wind):
        """The plant's ``rhs(x, d)`` under thrust ``u``: rigid body, noise ``d`` and, with ``wind``, drag."""
        theta = ca.DM(self.theta)
        zero6 = ca.DM.zeros(6)

        def rhs(xs, d):
            xdot = plant.noise_model.dynamics(xs, u, d, theta)
            if wind is not None:
                f_w, t_w = drag_wrench(plant.physical_model, self.theta, wind, xs, u, v_wind)
                w = ca.vertcat(f_w, t_w)
                xdot = (
                    xdot
                    + plant.physical_model.dynamics(xs, u, w, theta)
                    - plant.physical_model.dynamics(xs, u, zero6, theta)
                )
            return xdot

        return rhs

    def step_function(self, period: float, substeps: int, wind: Wind | None, added: AddedMass | None) -> ca.Function:
        """CasADi ``(x, x_ref, noise 6×substeps, wind 3) -> (x_next, u_cmd, u_applied)`` over one period
        (``x`` followed by the integrator states with integral action)."""
        key = (period, substeps, wind, None if added is None else (added.mass, added.position))
        if key in self._steps:
            return self._steps[key]
        plant = self._plant(added)
        if self.actuators is not None:
            self._steps[key] = actuated_step_function(self, plant, period, substeps, wind, self._rhs)
            return self._steps[key]
        u_min, u_max = self.problem.u_min, self.problem.u_max
        n_i = len(self.integrated)
        xa = ca.SX.sym("x", NX + n_i)
        x, xi = xa[:NX], xa[NX:]
        x_ref = ca.SX.sym("x_ref", NX)
        noise = ca.SX.sym("noise", 6, substeps)
        v_wind = ca.SX.sym("v_wind", 3)
        err = x - x_ref
        yaw_err = ca.atan2(ca.sin(err[8]), ca.cos(err[8]))
        err = ca.vertcat(err[0:8], yaw_err, err[9:12])
        u_cmd = ca.DM(self.ubar) - ca.mtimes(ca.DM(self.K), err) - ca.mtimes(ca.DM(self.K_integral), xi)
        u = ca.fmin(ca.fmax(u_cmd, u_min), u_max)
        rhs = self._rhs(plant, wind, u, v_wind)
        h = period / substeps
        xs = x
        for j in range(substeps):
            d = noise[:, j]
            k1 = rhs(xs, d)
            k2 = rhs(xs + 0.5 * h * k1, d)
            k3 = rhs(xs + 0.5 * h * k2, d)
            k4 = rhs(xs + h * k3, d)
            xs = xs + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        if n_i:
            clipped = ca.mmax(ca.fabs(u_cmd - u)) > 0
            xi_next = ca.if_else(clipped, xi, xi + period * err[list(self.integrated)])
            xs = ca.vertcat(xs, xi_next)
        fn = ca.Function(
            "closed_loop_step",
            [xa, x_ref, noise, v_wind],
            [xs, u_cmd, u],
            ["x", "x_ref", "noise", "v_wind"],
            ["x_next", "u_cmd", "u"],
        )
        self._steps[key] = fn
        return fn

    # ------------------------------------------------------------------ runs
    def run(
        self, options: SimulationOptions | None = None, progress: bool = False, initial_state: np.ndarray | None = None
    ) -> SimulationResult:
        """Simulate one run (see the module docstring)."""
        opt = options or SimulationOptions()
        check_memory(
            opt.memory_estimate(self.problem.n_inputs),
            f"{opt.steps:,} controller steps ({opt.duration:g} s at {1 / opt.control_period:g} Hz, "
            f"{opt.substeps} RK4 substep(s))",
            "shorten --duration or lower --control-rate / --substeps",
        )
        n, dt, sub = opt.steps, opt.control_period, opt.substeps
        h = dt / sub
        t = np.arange(n) * dt
        ref = opt.reference.states(np.append(t, n * dt))
        noise_seq, gust_seq = np.random.SeedSequence(opt.seed).spawn(2)
        L = noise_factor(opt.noise_intensity) / math.sqrt(h)
        noise = (np.random.default_rng(noise_seq).standard_normal((n * sub, 6)) @ L.T).T  # 6 x n*sub
        wind_v = opt.wind.sample(n, dt, np.random.default_rng(gust_seq)) if opt.wind is not None else np.zeros((n, 3))
        attach = n
        if opt.added_mass is not None:
            attach = min(n, int(math.ceil(opt.added_mass.time / dt - 1e-9)))
        x = ref[0].copy() if initial_state is None else np.asarray(initial_state, dtype=float).reshape(NX).copy()
        x = np.concatenate([x, np.zeros(len(self.integrated))])  # integrators start at zero
        if self.actuators is not None:
            x = np.concatenate([x, self.actuators.initial_state(self.ubar, dt)])
            estimate_rng = np.random.default_rng(np.random.SeedSequence(opt.seed).spawn(3)[2])
            noise = np.vstack([noise, self.actuators.estimate_samples(n, sub, estimate_rng)])
        n_u = self.problem.n_inputs
        X = np.empty((n + 1, NX))
        Uc = np.empty((n, n_u))
        Ua = np.empty((n, n_u))
        X[0] = x[:NX]
        status, message, diverged_at = "ok", "", None
        done = 0
        bounds = [(0, attach), (attach, n)]
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n, desc="simulate", unit="step", leave=False, disable=None, mininterval=0.5)
        try:
            for lo, hi in bounds:
                if hi <= lo or status != "ok":
                    continue
                step = self.step_function(dt, sub, opt.wind, opt.added_mass if lo >= attach and attach < n else None)
                k = lo
                while k < hi and status == "ok":
                    m = min(opt.chunk, hi - k)
                    fn = self._accum(step, m)
                    Xn, Uc_m, Ua_m = fn(x, ref[k : k + m].T, noise[:, k * sub : (k + m) * sub], wind_v[k : k + m].T)
                    Xn, Uc_m, Ua_m = np.asarray(Xn).T, np.asarray(Uc_m).T, np.asarray(Ua_m).T
                    Xa_last, Xn = Xn[-1], Xn[:, :NX]
                    bad, why = self._first_bad(Xn, ref[k + 1 : k + m + 1], opt)
                    keep = m if bad is None else bad
                    X[k + 1 : k + 1 + keep] = Xn[:keep]
                    Uc[k : k + keep] = Uc_m[:keep]
                    Ua[k : k + keep] = Ua_m[:keep]
                    if bad is not None:
                        # Sample k + bad is the last good state; its command produced the bad one.
                        keep_u = bad + 1 if np.all(np.isfinite(Uc_m[bad])) else bad
                        Uc[k : k + keep_u] = Uc_m[:keep_u]
                        Ua[k : k + keep_u] = Ua_m[:keep_u]
                        done = k + keep_u
                        status, message = "diverged", why
                        diverged_at = float((k + bad + 1) * dt)
                        message = f"{why} at t={diverged_at:.3f} s"
                    else:
                        done = k + m
                        x = Xa_last
                    if bar is not None:
                        bar.update(m)
                    k += m
        finally:
            if bar is not None:
                bar.close()
        if status == "ok":
            done = n
        return self.result(
            t, X, ref, Uc, Ua, done, status, message, opt, diverged_at, wind_v if opt.wind is not None else None
        )

    def _accum(self, step: ca.Function, m: int) -> ca.Function:
        key = (id(step), m)
        if key not in self._steps:
            self._steps[key] = step.mapaccum(m)
        return self._steps[key]

    @staticmethod
    def _first_bad(Xn: np.ndarray, ref: np.ndarray, opt: SimulationOptions):
        finite = np.all(np.isfinite(Xn), axis=1)
        with np.errstate(invalid="ignore"):
            att = np.max(np.abs(Xn[:, 6:8]), axis=1) > opt.max_attitude
            pos = np.linalg.norm(Xn[:, 0:3] - ref[:, 0:3], axis=1) > opt.max_position_error
        checks = [
            (~finite, "the state became non-finite"),
            (att & finite, f"roll or pitch exceeded {math.degrees(opt.max_attitude):.0f}°"),
            (pos & finite, f"the position error exceeded {opt.max_position_error:g} m"),
        ]
        first, why = None, ""
        for mask, reason in checks:
            idx = np.flatnonzero(mask)
            if idx.size and (first is None or idx[0] < first):
                first, why = int(idx[0]), reason
        return first, why


def simulate(
    evaluation,
    options: SimulationOptions | None = None,
    gain: np.ndarray | None = None,
    controller: str | None = None,
    progress: bool = False,
) -> SimulationResult:
    """Nonlinear closed-loop run of a design (``Problem.evaluate(theta)``); see :class:`ClosedLoop`."""
    return ClosedLoop(evaluation, gain, controller).run(options, progress=progress)


# ---------------------------------------------------------------------- linearised simulator
@dataclass(eq=False)
class LinearSimulation:
    """Runs of the linearised closed loop: ``state`` has shape (runs, n, 12), deviations from hover."""

    time: np.ndarray
    state: np.ndarray
    thrust_command: np.ndarray | None
    Phi: np.ndarray
    Qh: np.ndarray

    def empirical_covariance(self, burn_in: float = 0.0) -> np.ndarray:
        """Covariance pooled over runs and time after ``burn_in`` s, about the known mean 0."""
        x = self.state[:, self.time >= burn_in - 1e-12, :].reshape(-1, NX)
        return x.T @ x / x.shape[0]


def simulate_linear(
    evaluation,
    duration: float,
    step: float = 0.05,
    intensity=1.0,
    runs: int = 1,
    seed: int = 0,
    gain: np.ndarray | None = None,
    record_thrust: bool = False,
    initial_state: np.ndarray | None = None,
) -> LinearSimulation:
    r"""Exact-discretisation simulation of the linearised closed loop :math:`\dot x = (A - BK)x + B_d w`.

    ``runs`` independent runs (one ``numpy.random.default_rng(seed)`` stream) start at
    ``initial_state`` (default: hover, ``x = 0``) and are propagated with
    :func:`van_loan`'s ``Φ`` and ``Q_h``; the samples have exactly the distribution of
    the continuous process at the sampling instants, for any ``step``.  No saturation:
    this is the model behind the paper's prediction.  ``thrust_command`` (runs, n, 4N)
    is ``ū - K x`` when ``record_thrust``.
    """
    finite_number("duration", duration, "s", 0.0, strict=True)
    finite_number("step", step, "s", 0.0, strict=True)
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise ParameterError(f"runs must be a positive integer, got {runs!r}")
    K = evaluation.K if gain is None else np.asarray(gain, dtype=float)
    Af = evaluation.A - evaluation.B @ K
    W = intensity_matrix(intensity)
    Bd = evaluation.Bd
    Phi, Qh = van_loan(Af, Bd @ W @ Bd.T, step)
    G = noise_factor(Qh)
    n = int(round(duration / step))
    check_memory(
        8 * (runs * (n + 1) * NX + 4 * runs * NX), f"{runs} runs of {n:,} steps", "use fewer runs or a shorter duration"
    )
    rng = np.random.default_rng(check_seed(seed))
    x = np.zeros((runs, NX)) if initial_state is None else np.tile(np.asarray(initial_state, float), (runs, 1))
    out = np.empty((runs, n, NX))
    for k in range(n):
        out[:, k] = x
        x = x @ Phi.T + rng.standard_normal((runs, NX)) @ G.T
    thrust = (evaluation.ubar - out @ K.T) if record_thrust else None
    return LinearSimulation(np.arange(n) * step, out, thrust, Phi, Qh)
