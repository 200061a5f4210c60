r"""The lags and imperfections real vehicles have, for the nonlinear simulator (off unless asked for).

:class:`ActuatorDynamics` adds to :class:`~casadi_codesign.simulation.ClosedLoop` three effects the
linear design model leaves out:

* **Motor thrust lag.**  Each rotor's thrust :math:`T` follows its set-point :math:`u_\text{sp}` as a
  first-order system, :math:`\dot T = (u_\text{sp} - T)/\tau`.  The set-point is held over a controller
  period, so the thrust is integrated exactly: :math:`T(t_k + s) = u_\text{sp} + (T_k - u_\text{sp})
  e^{-s/\tau}`, evaluated at every RK4 stage; the plant sees :math:`T`, never the set-point.
* **Transport delay.**  The clipped command computed at :math:`t_k` reaches the motors at
  :math:`t_k + \delta`, :math:`\delta` a whole number of controller periods (a shift register of past
  commands in the state; the motors hold the hover thrust until the first command arrives).
* **State-estimate noise.**  The controller sees :math:`\hat x_k = x_k + n_k`, :math:`n_k \sim
  \mathcal N(0, \operatorname{diag}(\sigma^2))` independent per controller instant (white at the controller
  rate), from its own random stream, so the disturbance realisation is unchanged.

Records: ``thrust_command`` is the controller's command at :math:`t_k` (before clipping and delay, as without
lags) and ``thrust_applied`` the rotors' thrust :math:`T_k` at :math:`t_k` (with τ = 0 the set-point held
over the period, as without lags).  With :class:`ActuatorDynamics`
left out (the default) the simulator is unchanged, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import ParameterError
from ..vehicle.rigid_body import NX
from .arguments import finite_number

__all__ = ["TYPICAL_ESTIMATE_NOISE", "ActuatorDynamics", "actuated_step_function", "motor_thrust"]

#: Typical standard deviations of a motion-capture-plus-IMU state estimate, per state group: position 1 mm,
#: velocity 0.01 m/s, attitude 0.005 rad (0.3°), body rate 0.01 rad/s.  Orders of magnitude, not a
#: measurement: sub-millimetre marker noise of indoor motion-capture systems as their vendors specify it,
#: velocity from differentiated positions, attitude from the rigid-body fit of a few markers over a body
#: of about 1.5 m, and the white noise of MEMS gyroscopes at a few hundred Hz.
TYPICAL_ESTIMATE_NOISE = (0.001, 0.01, 0.005, 0.01)


def motor_thrust(thrust, setpoint, elapsed, time_constant):
    """First-order response: thrust ``elapsed`` s after ``thrust`` under a held ``setpoint`` (N; numpy or
    CasADi)."""
    decay = math.exp(-elapsed / time_constant) if time_constant > 0 else 0.0
    return setpoint + (thrust - setpoint) * decay


@dataclass(frozen=True)
class ActuatorDynamics:
    """Motor lag, command delay and estimate noise (SI units; each off at 0).

    Attributes
    ----------
    motor_time_constant : float
        τ, s (default 0.03).  Small brushless motor–propeller units of 2–3 kg-class multirotors are typically
        reported at 20–50 ms (thrust step tests on motor test benches, and the first-order motor models of
        quadrotor system-identification work); the paper's vehicle was not measured, so treat it as a range.
    delay : float
        δ, s (default 0.015): the transport delay of the commands, from the state estimate to the motors
        (motion-capture frame, network, flight controller and ESC update), typically 10–20 ms in indoor
        flight arenas.  Must be a whole number of controller periods.
    estimate_noise : tuple of 4 floats
        Standard deviations of the state estimate's noise for position (m), velocity (m/s), attitude (rad)
        and body rate (rad/s); default none.  :data:`TYPICAL_ESTIMATE_NOISE` gives typical values.
    """

    motor_time_constant: float = 0.03
    delay: float = 0.015
    estimate_noise: tuple = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        finite_number("ActuatorDynamics.motor_time_constant", self.motor_time_constant, "s", 0.0)
        finite_number("ActuatorDynamics.delay", self.delay, "s", 0.0)
        noise = tuple(float(v) for v in np.asarray(self.estimate_noise, dtype=float).reshape(-1))
        if len(noise) != 4 or not all(math.isfinite(v) and v >= 0 for v in noise):
            raise ParameterError(f"estimate_noise must be 4 non-negative numbers, got {self.estimate_noise!r}")
        object.__setattr__(self, "estimate_noise", noise)

    def delay_periods(self, period: float) -> int:
        """The delay in controller periods (refused unless it is a whole number of them)."""
        d = self.delay / period
        if abs(d - round(d)) > 1e-6:
            raise ParameterError(
                f"the command delay {self.delay:g} s is not a whole number of controller periods ({period:g} s)"
            )
        return int(round(d))

    @property
    def estimate_std(self) -> np.ndarray:
        """Per-state standard deviation of the estimate noise, shape (12,)."""
        return np.repeat(np.asarray(self.estimate_noise, dtype=float), 3)

    def initial_state(self, ubar: np.ndarray, period: float) -> np.ndarray:
        """Rotor thrusts and the delay register at the start: hover thrust everywhere."""
        return np.tile(np.asarray(ubar, dtype=float), 1 + self.delay_periods(period))

    def estimate_samples(self, steps: int, substeps: int, rng: np.random.Generator) -> np.ndarray:
        """Estimate noise laid out like the disturbance samples (12, steps·substeps): one draw per controller
        instant, in the first substep's column."""
        out = np.zeros((NX, steps * substeps))
        if np.any(self.estimate_std > 0):
            out[:, ::substeps] = (rng.standard_normal((steps, NX)) * self.estimate_std).T
        return out


def actuated_step_function(loop, plant, period: float, substeps: int, wind, rhs_of) -> ca.Function:
    """The closed loop's step over one period with the lags of ``loop.actuators``.

    Same signature as :meth:`ClosedLoop.step_function`'s function, ``(x, x_ref, noise, v_wind) -> (x_next,
    u_cmd, u)``, with the state extended by the rotor thrusts and the delay register and ``noise`` by the
    12 rows of estimate noise; ``rhs_of(plant, wind, thrust, v_wind)`` gives the plant's ``rhs(x, d)``.
    """
    act = loop.actuators
    n_u, n_i = loop.problem.n_inputs, len(loop.integrated)
    n_d = act.delay_periods(period)
    u_min, u_max = loop.problem.u_min, loop.problem.u_max
    xa = ca.SX.sym("x", NX + n_i + n_u * (1 + n_d))
    x, xi = xa[:NX], xa[NX : NX + n_i]
    thrust = xa[NX + n_i : NX + n_i + n_u]
    register = [xa[NX + n_i + n_u * (1 + k) : NX + n_i + n_u * (2 + k)] for k in range(n_d)]
    x_ref = ca.SX.sym("x_ref", NX)
    noise = ca.SX.sym("noise", 6 + NX, substeps)
    v_wind = ca.SX.sym("v_wind", 3)
    err = x + noise[6:, 0] - x_ref
    err = ca.vertcat(err[0:8], ca.atan2(ca.sin(err[8]), ca.cos(err[8])), err[9:12])
    u_cmd = ca.DM(loop.ubar) - ca.mtimes(ca.DM(loop.K), err) - ca.mtimes(ca.DM(loop.K_integral), xi)
    u_clip = ca.fmin(ca.fmax(u_cmd, u_min), u_max)
    setpoint = register[0] if n_d else u_clip
    tau = act.motor_time_constant
    h = period / substeps
    xs = x
    applied = motor_thrust(thrust, setpoint, 0.0, tau)  # the thrust at t_k (the set-point itself when τ = 0)
    for j in range(substeps):
        start = j * h
        t0, t_half, t1 = (motor_thrust(thrust, setpoint, start + s, tau) for s in (0.0, 0.5 * h, h))
        d = noise[:6, j]
        k1 = rhs_of(plant, wind, t0, v_wind)(xs, d)
        k2 = rhs_of(plant, wind, t_half, v_wind)(xs + 0.5 * h * k1, d)
        k3 = rhs_of(plant, wind, t_half, v_wind)(xs + 0.5 * h * k2, d)
        k4 = rhs_of(plant, wind, t1, v_wind)(xs + h * k3, d)
        xs = xs + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    parts = [xs]
    if n_i:
        clipped = ca.mmax(ca.fabs(u_cmd - u_clip)) > 0
        parts.append(ca.if_else(clipped, xi, xi + period * err[list(loop.integrated)]))
    parts.append(motor_thrust(thrust, setpoint, period, tau))
    parts += register[1:] + ([u_clip] if n_d else [])
    return ca.Function(
        "closed_loop_step_lagged",
        [xa, x_ref, noise, v_wind],
        [ca.vertcat(*parts), u_cmd, applied],
        ["x", "x_ref", "noise", "v_wind"],
        ["x_next", "u_cmd", "u"],
    )
