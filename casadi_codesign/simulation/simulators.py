r"""Closed-loop simulation of the assembled rigid body (nonlinear and linearised).

The plant is the CasADi model of :mod:`.model` (``RigidBodyModel.dynamics``), the
controller the layout's gain ``K`` (H2 by default, or any gain such as the H∞ one of
:mod:`.hinf`) plus the hover feedforward:

.. math:: u_\text{cmd}(t_k) = \bar u - K\,(x(t_k) - x_\text{ref}(t_k)), \qquad
          u(t) = \operatorname{clip}(u_\text{cmd}(t_k), u_l, u_h),\; t \in [t_k, t_k + \Delta)

(the yaw error is wrapped to :math:`(-\pi, \pi]`).  The command is computed at the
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

Divergence
----------
A run stops with ``status="diverged"`` when the state becomes non-finite, roll or
pitch exceed ``max_attitude`` (80° by default), or the position error exceeds
``max_position_error``.  The records then end at the last sample that passed the
checks: outputs never contain NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.linalg

from .control import closed_loop_covariance
from .errors import ParameterError
from .geometry import Payload
from .model import NX, RigidBodyModel, rotation_matrix

__all__ = [
    "Wind",
    "AddedMass",
    "Hover",
    "Step",
    "Circle",
    "SimulationOptions",
    "SimulationResult",
    "ClosedLoop",
    "simulate",
    "simulate_linear",
    "LinearSimulation",
    "noise_factor",
    "van_loan",
    "mahalanobis_to_saturation",
    "STATE_NAMES",
    "SCENARIOS",
    "NOMINAL_INTENSITY",
    "scenario_options",
    "default_added_mass_position",
    "step_metrics",
    "added_mass_metrics",
    "tracking_metrics",
    "intensity_matrix",
]

#: Names of the 12 states in the order of :mod:`.model`.
STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r")
#: Index of each RMSE channel in the state.
RMSE_CHANNELS = {"x": 0, "y": 1, "z": 2, "roll": 6, "pitch": 7, "yaw": 8}
#: Standard air density at sea level and 15 °C, kg/m³ (ISA).
AIR_DENSITY = 1.225
#: Nominal noise intensity ``W = 0.01 I`` (per channel 0.1² (m/s²)²·s in the unit
#: model, (rad/s²)²·s for the torque channels).  A modelling choice, not a fit to flight data: at this level the optimal layouts
#: of the presets sit about three standard deviations from saturation (their margins at
#: unit intensity are 0.30–0.35; the margin scales with ``1/√W``).
NOMINAL_INTENSITY = 0.01


def _finite(name: str, value, unit: str, low: float | None = None, strict: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number ({unit}), got {value!r}") from None
    if not math.isfinite(v) or (low is not None and (v <= low if strict else v < low)):
        bound = "" if low is None else (f" > {low}" if strict else f" >= {low}")
        raise ParameterError(f"{name} must be a finite number{bound} ({unit}), got {value!r}")
    return v


def _vector3(name: str, value, unit: str) -> tuple[float, float, float]:
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be three numbers ({unit}), got {value!r}") from None
    if v.size != 3 or not np.all(np.isfinite(v)):
        raise ParameterError(f"{name} must be three finite numbers ({unit}), got {value!r}")
    return tuple(float(c) for c in v)


# ---------------------------------------------------------------------- scenario pieces
@dataclass(frozen=True)
class Wind:
    r"""Mean horizontal wind plus gusts, acting as drag on the payload, the modules and the rotors.

    Wind velocity (world frame): :math:`v_w(t) = s\,[\cos\psi_w, \sin\psi_w, 0] + g(t)`, with
    each gust component a Gauss–Markov process :math:`\dot g = -g/\tau + \sigma\sqrt{2/\tau}\,\xi`
    (stationary standard deviation ``gust_std``, correlation time ``gust_time_constant``),
    sampled exactly at the controller rate and held in between.

    Drag at a point ``r`` of the body (body frame, from ``O``) uses the relative air
    velocity :math:`v_r = R^T v_w - (R^T \dot p + \omega \times r)` in body axes:

    * **bluff-body drag** on the payload (at ``O``) and on each module frame (at its
      centre), per body axis: :math:`F_i = \tfrac12 \rho C_d A_i |v_{r,i}| v_{r,i}`;
    * **rotor drag** (blade flapping and induced drag) at each rotor ``k``, in the rotor
      plane: :math:`F_k = c_r\, u_k\, [v_{r,x}, v_{r,y}, 0]`, proportional to the rotor's
      applied thrust :math:`u_k`.

    The payload areas are its side areas (thickness × extent of the outline along the
    other horizontal axis) and its plan area.

    Attributes
    ----------
    speed : float
        Mean wind speed, m/s (the paper's experiment: 1 m/s).
    direction : float
        Direction the wind blows towards, rad from world ``x`` (0: along ``+x``).
    gust_std : float
        0.3 m/s: gust standard deviation per axis.  Estimate: a fan-driven indoor flow
        of 1 m/s has a turbulence intensity of tens of percent.
    gust_time_constant : float
        0.5 s: gust correlation time.  Estimate: a 0.5 m eddy advected at 1 m/s.
    air_density : float
        1.225 kg/m³ (ISA sea level).
    payload_drag_coefficient : float
        1.17: flat plate normal to the flow (Hoerner, *Fluid-Dynamic Drag*, 1965, ch. 3),
        used for every axis of the payload.
    module_drag_coefficient : float
        1.0: bluff body.  Estimate.
    module_side_area : float
        0.012 m²: side area of a module (330 mm frame of about 35 mm profile plus
        battery).  Estimate.
    module_top_area : float
        0.05 m²: plan area of a module frame (arms, body, battery, not the rotor
        disks).  Estimate.
    rotor_drag : float
        0.04 s/m: rotor drag per newton of thrust per m/s of airspeed.  Estimate from the
        lumped linear drag of small quadrotors, 0.3–0.5 m/s² per m/s at hover
        (Faessler, Franchi, Scaramuzza, RA-L 2018, "Differential flatness of quadrotor
        dynamics subject to rotor drag"): a coefficient ``d`` (1/s) at hover thrust
        ``m g`` is ``c_r = d/g``, 0.4/9.81 ≈ 0.04 s/m.
    """

    speed: float = 1.0
    direction: float = 0.0
    gust_std: float = 0.3
    gust_time_constant: float = 0.5
    air_density: float = AIR_DENSITY
    payload_drag_coefficient: float = 1.17
    module_drag_coefficient: float = 1.0
    module_side_area: float = 0.012
    module_top_area: float = 0.05
    rotor_drag: float = 0.04

    def __post_init__(self) -> None:
        _finite("Wind.speed", self.speed, "m/s", 0.0)
        _finite("Wind.direction", self.direction, "rad")
        _finite("Wind.gust_std", self.gust_std, "m/s", 0.0)
        _finite("Wind.gust_time_constant", self.gust_time_constant, "s", 0.0, strict=True)
        _finite("Wind.air_density", self.air_density, "kg/m³", 0.0)
        for name in ("payload_drag_coefficient", "module_drag_coefficient"):
            _finite(f"Wind.{name}", getattr(self, name), "dimensionless", 0.0)
        for name in ("module_side_area", "module_top_area"):
            _finite(f"Wind.{name}", getattr(self, name), "m²", 0.0)
        _finite("Wind.rotor_drag", self.rotor_drag, "s/m", 0.0)

    def mean_velocity(self) -> np.ndarray:
        """Mean wind velocity in the world frame, m/s."""
        return self.speed * np.array([math.cos(self.direction), math.sin(self.direction), 0.0])

    def sample(self, n: int, period: float, rng: np.random.Generator) -> np.ndarray:
        """Wind velocity at ``n`` controller instants ``period`` apart, shape (n, 3), m/s.

        The gust process starts in its stationary distribution and is sampled exactly:
        :math:`g_{k+1} = a g_k + \\sigma\\sqrt{1-a^2}\\,\\xi_k`, :math:`a = e^{-\\Delta/\\tau}`.
        """
        from scipy.signal import lfilter

        a = math.exp(-period / self.gust_time_constant)
        xi = rng.standard_normal((n, 3))
        b = self.gust_std * math.sqrt(1.0 - a * a)
        if b == 0.0:  # no gusts
            return np.tile(self.mean_velocity(), (n, 1))
        xi[0] *= self.gust_std / b  # so that g_0 = gust_std * xi_0 (stationary start)
        g = lfilter([b], [1.0, -a], xi, axis=0)
        return self.mean_velocity() + g


@dataclass(frozen=True)
class AddedMass:
    """A point mass attached to the payload during flight.

    Attributes
    ----------
    mass : float
        Added mass, kg (the paper: about 10 % of the total on panel A, 7 % on B).
    position : tuple of 3 floats
        Where it is attached, payload frame (origin ``O``), m; negative ``z`` is below
        the mid-plane.
    time : float
        Attachment instant, s (rounded up to the next controller instant).
    """

    mass: float
    position: tuple = (0.0, 0.0, 0.0)
    time: float = 2.0

    def __post_init__(self) -> None:
        _finite("AddedMass.mass", self.mass, "kg", 0.0, strict=True)
        object.__setattr__(self, "position", _vector3("AddedMass.position", self.position, "m"))
        _finite("AddedMass.time", self.time, "s", 0.0)

    def payload_with_mass(self, payload: Payload) -> Payload:
        """The payload with the point mass: new mass, centre of mass, inertia (parallel axes)."""
        m0, m1 = payload.mass, self.mass
        r1 = np.asarray(self.position)
        mass = m0 + m1
        com = (m0 * payload.com + m1 * r1) / mass

        def parallel(m, d):
            return m * (d @ d * np.eye(3) - np.outer(d, d))

        inertia = payload.inertia + parallel(m0, payload.com - com) + parallel(m1, r1 - com)
        return Payload(
            f"{payload.name}+{m1:g}kg", payload.outline.copy(), mass, com, inertia,
            payload.thickness, payload.origin.copy(), payload.source,
        )


@dataclass(frozen=True)
class Hover:
    """Hold a fixed position (world frame, m) with zero attitude."""

    position: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _vector3("Hover.position", self.position, "m"))

    def states(self, t: np.ndarray) -> np.ndarray:
        """Reference states at times ``t`` (s), shape (len(t), 12)."""
        ref = np.zeros((len(t), NX))
        ref[:, 0:3] = self.position
        return ref


@dataclass(frozen=True)
class Step:
    """Hover at ``start`` (m), then at ``time`` (s) the position reference jumps by ``offset`` (m)."""

    offset: tuple = (1.0, 0.0, 0.0)
    time: float = 1.0
    start: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "offset", _vector3("Step.offset", self.offset, "m"))
        object.__setattr__(self, "start", _vector3("Step.start", self.start, "m"))
        _finite("Step.time", self.time, "s", 0.0)

    def states(self, t: np.ndarray) -> np.ndarray:
        ref = np.zeros((len(t), NX))
        ref[:, 0:3] = self.start
        ref[t >= self.time, 0:3] += self.offset
        return ref


@dataclass(frozen=True)
class Circle:
    r"""Horizontal circle of ``diameter`` (m) at ``height`` (m), flown at ``speed`` (m/s).

    The reference starts at :math:`(r, 0, z)` (where the vehicle starts hovering) and
    runs counter-clockwise about :math:`(0, 0, z)`; the speed ramps up linearly over
    ``ramp_time`` (s) so the reference velocity is continuous.  Reference position and
    velocity are fed to the LQR (no acceleration feedforward); yaw stays 0.
    """

    diameter: float = 2.0
    speed: float = 0.5
    height: float = 2.0
    ramp_time: float = 2.0

    def __post_init__(self) -> None:
        _finite("Circle.diameter", self.diameter, "m", 0.0, strict=True)
        _finite("Circle.speed", self.speed, "m/s", 0.0)
        _finite("Circle.height", self.height, "m")
        _finite("Circle.ramp_time", self.ramp_time, "s", 0.0)

    def states(self, t: np.ndarray) -> np.ndarray:
        r, v, tr = self.diameter / 2, self.speed, self.ramp_time
        t = np.asarray(t, dtype=float)
        if tr > 0:
            speed = v * np.clip(t / tr, 0.0, 1.0)
            arc = np.where(t < tr, v * t * t / (2 * tr), v * (tr / 2 + (t - tr)))
        else:
            speed = np.full_like(t, v)
            arc = v * t
        phi = arc / r
        ref = np.zeros((len(t), NX))
        ref[:, 0] = r * np.cos(phi)
        ref[:, 1] = r * np.sin(phi)
        ref[:, 2] = self.height
        ref[:, 3] = -speed * np.sin(phi)
        ref[:, 4] = speed * np.cos(phi)
        return ref


_REFERENCES = (Hover, Step, Circle)


@dataclass(frozen=True)
class SimulationOptions:
    """What to simulate and how (SI units).

    Attributes
    ----------
    duration : float
        Simulated time, s.
    control_period : float
        0.005 s: controller period Δ (200 Hz, zero-order hold).
    substeps : int
        RK4 steps per controller period.
    noise_intensity : float or array (6, 6)
        White-noise intensity ``W`` of the disturbance ``d``; a number ``s`` means
        ``s I``.  Units of the problem's disturbance model squared times seconds.
    seed : int
        Seed of ``numpy.random.default_rng`` streams (noise and gusts are independent
        streams spawned from it, so adding wind leaves the noise realisation unchanged).
    reference : Hover, Step or Circle
        Reference trajectory; the run starts at the reference state at ``t = 0``.
    wind : Wind, optional
    added_mass : AddedMass, optional
    max_attitude : float
        Roll or pitch beyond this ends the run as diverged, rad (80°).
    max_position_error : float
        Position error beyond this ends the run as diverged, m.
    chunk : int
        Controller periods integrated per CasADi call (``mapaccum``); divergence is
        detected sample by sample inside each chunk.
    mahalanobis_intensity : float
        Intensity ``s`` (``W = s I``) whose predicted rotor standard deviations measure
        the recorded distance to saturation (default :data:`NOMINAL_INTENSITY`, for
        every run, so runs with different noise are on one scale; at hover the distance
        is then the design margin divided by ``√s``).
    """

    duration: float = 15.0
    control_period: float = 0.005
    substeps: int = 1
    noise_intensity: object = 0.01
    seed: int = 0
    reference: object = field(default_factory=Hover)
    wind: Wind | None = None
    added_mass: AddedMass | None = None
    max_attitude: float = math.radians(80.0)
    max_position_error: float = 10.0
    chunk: int = 400
    mahalanobis_intensity: float = NOMINAL_INTENSITY

    def __post_init__(self) -> None:
        _finite("SimulationOptions.mahalanobis_intensity", self.mahalanobis_intensity, "", 0.0, strict=True)
        _finite("SimulationOptions.duration", self.duration, "s", 0.0, strict=True)
        _finite("SimulationOptions.control_period", self.control_period, "s", 0.0, strict=True)
        if self.control_period > self.duration:
            raise ParameterError(
                f"control_period {self.control_period} s exceeds the duration {self.duration} s; "
                "shorten the period or lengthen the run"
            )
        for name in ("substeps", "chunk"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ParameterError(f"SimulationOptions.{name} must be a positive integer, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ParameterError(f"SimulationOptions.seed must be a non-negative integer, got {self.seed!r}")
        W = intensity_matrix(self.noise_intensity)
        object.__setattr__(self, "noise_intensity", W)
        if not isinstance(self.reference, _REFERENCES):
            raise ParameterError(
                f"SimulationOptions.reference must be Hover, Step or Circle, got {type(self.reference).__name__}"
            )
        if self.wind is not None and not isinstance(self.wind, Wind):
            raise ParameterError(f"SimulationOptions.wind must be a Wind or None, got {self.wind!r}")
        if self.added_mass is not None and not isinstance(self.added_mass, AddedMass):
            raise ParameterError(f"SimulationOptions.added_mass must be an AddedMass or None, got {self.added_mass!r}")
        _finite("SimulationOptions.max_attitude", self.max_attitude, "rad", 0.0, strict=True)
        if self.max_attitude >= math.pi / 2:
            raise ParameterError(
                f"max_attitude must be below 90° (Euler angles are singular there), got {math.degrees(self.max_attitude):.1f}°"
            )
        _finite("SimulationOptions.max_position_error", self.max_position_error, "m", 0.0, strict=True)

    @property
    def steps(self) -> int:
        """Number of controller periods."""
        return int(round(self.duration / self.control_period))


def intensity_matrix(value) -> np.ndarray:
    """``W`` as a symmetric positive semidefinite 6×6 array (a number ``s`` means ``s I``)."""
    try:
        W = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"noise intensity must be a number or a 6x6 matrix, got {value!r}") from None
    if W.ndim == 0:
        if not math.isfinite(float(W)) or W < 0:
            raise ParameterError(f"noise intensity must be a finite number >= 0, got {float(W)!r}")
        return float(W) * np.eye(6)
    if W.shape != (6, 6) or not np.all(np.isfinite(W)):
        raise ParameterError(f"noise intensity must be a number or a finite 6x6 matrix; got shape {W.shape}")
    if np.linalg.norm(W - W.T) > 1e-12 * max(1.0, np.linalg.norm(W)):
        raise ParameterError("noise intensity matrix must be symmetric")
    if np.linalg.eigvalsh(W).min() < -1e-12 * max(1.0, np.linalg.norm(W)):
        raise ParameterError("noise intensity matrix must be positive semidefinite")
    return 0.5 * (W + W.T)


def noise_factor(W: np.ndarray) -> np.ndarray:
    """A factor ``L`` with ``L Lᵀ = W``: Cholesky (unique, so scaling ``W`` scales the noise
    exactly), or a symmetric eigenvalue factor when ``W`` is singular."""
    try:
        return np.linalg.cholesky(W)
    except np.linalg.LinAlgError:
        pass
    w, V = np.linalg.eigh(W)
    return V * np.sqrt(np.clip(w, 0.0, None))


def van_loan(Af: np.ndarray, BdWBdT: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Exact discretisation of :math:`\dot x = A_f x + B_d w`: ``(Φ, Q_h)``.

    :math:`\Phi = e^{A_f h}`, :math:`Q_h = \int_0^h e^{A_f s} B_d W B_d^T e^{A_f^T s} ds`,
    from :math:`\exp\left(h\begin{bmatrix}-A_f & B_dWB_d^T\\ 0 & A_f^T\end{bmatrix}\right) =
    \begin{bmatrix}\cdot & F_{12}\\ 0 & F_{22}\end{bmatrix}`: :math:`\Phi = F_{22}^T`,
    :math:`Q_h = \Phi F_{12}` (Van Loan, IEEE TAC 1978).
    """
    n = Af.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -Af
    M[:n, n:] = BdWBdT
    M[n:, n:] = Af.T
    F = scipy.linalg.expm(M * h)
    Phi = F[n:, n:].T
    Qh = Phi @ F[:n, n:]
    return Phi, 0.5 * (Qh + Qh.T)


def mahalanobis_to_saturation(thrust: np.ndarray, sigma: np.ndarray, u_min: float, u_max: float) -> np.ndarray:
    r"""Least Mahalanobis distance from thrust vectors to the saturation facets.

    The closed form of :mod:`.margin` with the current thrust in place of :math:`\bar u`:
    :math:`\min_k \min(u_k - u_l, u_h - u_k)/\sigma_k` (negative when a rotor is outside
    its limits).  ``thrust`` has shape (n, 4N), ``sigma`` (4N,); returns shape (n,).
    Rotors with ``sigma_k = 0`` never reach a facet and are skipped.
    """
    thrust = np.atleast_2d(thrust)
    slack = np.minimum(thrust - u_min, u_max - thrust)
    live = sigma > 1e-14
    if not np.any(live):
        return np.full(thrust.shape[0], np.inf)
    return np.min(slack[:, live] / sigma[live], axis=1)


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
        ``options.mahalanobis_intensity`` (``W = s I``, default the nominal 0.01), so at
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

    def rmse(self, start_time: float = 0.0) -> dict:
        """Root-mean-square error of x, y, z (m) and roll, pitch, yaw (rad) from ``start_time`` on."""
        e = self.error[self._window(start_time)]
        if e.shape[0] == 0:
            return {k: float("nan") for k in RMSE_CHANNELS}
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
            raise ParameterError(
                f"too few samples after t={start_time} s to estimate a covariance; run longer"
            )
        return np.cov(e, rowvar=False)

    def module_thrust(self) -> np.ndarray:
        """Applied thrust summed per module, shape (n, N), N."""
        n = self.thrust_applied.shape[1] // 4
        return self.thrust_applied.reshape(-1, n, 4).sum(axis=2)

    def summary(self, start_time: float = 0.0) -> dict:
        """JSON-ready summary (no time series)."""
        d = {
            "status": self.status,
            "message": self.message,
            "controller": self.controller,
            "duration": float(self.time[-1] + self.options.control_period) if self.time.size else 0.0,
            "samples": int(self.time.size),
            "diverged_at": self.diverged_at,
            "rmse": self.rmse(start_time),
            "saturation_fraction": self.saturation_fraction,
            "min_mahalanobis": self.min_mahalanobis,
            "max_abs_attitude_deg": float(np.degrees(np.max(np.abs(self.state[:, 6:8])))) if self.time.size else 0.0,
        }
        return d


# ---------------------------------------------------------------------- the closed loop
def _drag_wrench(model: RigidBodyModel, theta: np.ndarray, wind: Wind, x, u, v_wind):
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

    elements = [(np.zeros(3), wind.payload_drag_coefficient, [pay.thickness * ext[1], pay.thickness * ext[0], pay.area])]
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
        Label of the gain in the results (``"h2"``, ``"hinf"``, ...).
    """

    def __init__(self, evaluation, gain: np.ndarray | None = None, controller: str | None = None):
        self.evaluation = evaluation
        self.problem = evaluation.problem
        self.theta = np.asarray(evaluation.theta, dtype=float)
        n_u = self.problem.n_inputs
        K = evaluation.K if gain is None else np.asarray(gain, dtype=float)
        if K.shape != (n_u, NX) or not np.all(np.isfinite(K)):
            raise ParameterError(f"gain must be a finite {n_u}x{NX} matrix, got shape {K.shape}")
        self.K = K
        self.controller = controller or ("h2" if gain is None else "custom")
        self.ubar = np.asarray(evaluation.ubar, dtype=float)
        Af = evaluation.A - evaluation.B @ K
        if np.max(np.linalg.eigvals(Af).real) >= 0:
            raise ParameterError("the gain does not stabilize the linearised plant (max Re eig(A - B K) >= 0)")
        self.Af = Af
        #: Predicted closed-loop state covariance at unit intensity, and rotor σ (unit intensity).
        self.S2_unit = closed_loop_covariance(Af, evaluation.Bd).S2
        self.sigma_unit = np.sqrt(np.clip(np.diag(K @ self.S2_unit @ K.T), 0.0, None))
        self._plants: dict = {}
        self._steps: dict = {}

    def predicted_covariance(self, W) -> np.ndarray:
        """Stationary covariance of the linearised closed loop for intensity ``W`` (Lyapunov)."""
        return closed_loop_covariance(self.Af, self.evaluation.Bd, intensity_matrix(W)).S2

    def _plant(self, added: AddedMass | None) -> _Plant:
        key = None if added is None else (added.mass, added.position)
        if key not in self._plants:
            prob = self.problem
            payload = prob.payload if added is None else added.payload_with_mass(prob.payload)
            if added is None:
                noise = prob.model
            else:
                noise = RigidBodyModel(payload, prob.module, prob.n_modules, prob.disturbance, prob.model.gravity)
            physical = noise if noise.disturbance == "physical" else RigidBodyModel(
                payload, prob.module, prob.n_modules, "physical", prob.model.gravity
            )
            self._plants[key] = _Plant(noise, physical)
        return self._plants[key]

    def step_function(self, period: float, substeps: int, wind: Wind | None, added: AddedMass | None) -> ca.Function:
        """CasADi ``(x, x_ref, noise 6×substeps, wind 3) -> (x_next, u_cmd, u_applied)`` over one period."""
        key = (period, substeps, wind, None if added is None else (added.mass, added.position))
        if key in self._steps:
            return self._steps[key]
        plant = self._plant(added)
        u_min, u_max = self.problem.u_min, self.problem.u_max
        x = ca.SX.sym("x", NX)
        x_ref = ca.SX.sym("x_ref", NX)
        noise = ca.SX.sym("noise", 6, substeps)
        v_wind = ca.SX.sym("v_wind", 3)
        err = x - x_ref
        yaw_err = ca.atan2(ca.sin(err[8]), ca.cos(err[8]))
        err = ca.vertcat(err[0:8], yaw_err, err[9:12])
        u_cmd = ca.DM(self.ubar) - ca.mtimes(ca.DM(self.K), err)
        u = ca.fmin(ca.fmax(u_cmd, u_min), u_max)
        theta = ca.DM(self.theta)
        zero6 = ca.DM.zeros(6)

        def rhs(xs, d):
            xdot = plant.noise_model.dynamics(xs, u, d, theta)
            if wind is not None:
                f_w, t_w = _drag_wrench(plant.physical_model, self.theta, wind, xs, u, v_wind)
                w = ca.vertcat(f_w, t_w)
                xdot = xdot + plant.physical_model.dynamics(xs, u, w, theta) - plant.physical_model.dynamics(
                    xs, u, zero6, theta
                )
            return xdot

        h = period / substeps
        xs = x
        for j in range(substeps):
            d = noise[:, j]
            k1 = rhs(xs, d)
            k2 = rhs(xs + 0.5 * h * k1, d)
            k3 = rhs(xs + 0.5 * h * k2, d)
            k4 = rhs(xs + h * k3, d)
            xs = xs + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        fn = ca.Function(
            "closed_loop_step", [x, x_ref, noise, v_wind], [xs, u_cmd, u],
            ["x", "x_ref", "noise", "v_wind"], ["x_next", "u_cmd", "u"],
        )
        self._steps[key] = fn
        return fn

    # ------------------------------------------------------------------ runs
    def run(self, options: SimulationOptions | None = None, progress: bool = False,
            initial_state: np.ndarray | None = None) -> SimulationResult:
        """Simulate one run (see the module docstring)."""
        opt = options or SimulationOptions()
        n, dt, sub = opt.steps, opt.control_period, opt.substeps
        h = dt / sub
        t = np.arange(n) * dt
        ref = opt.reference.states(np.append(t, n * dt))
        noise_seq, gust_seq = np.random.SeedSequence(opt.seed).spawn(2)
        L = noise_factor(opt.noise_intensity) / math.sqrt(h)
        noise = (np.random.default_rng(noise_seq).standard_normal((n * sub, 6)) @ L.T).T  # 6 x n*sub
        wind_v = (
            opt.wind.sample(n, dt, np.random.default_rng(gust_seq)) if opt.wind is not None else np.zeros((n, 3))
        )
        attach = n
        if opt.added_mass is not None:
            attach = min(n, int(math.ceil(opt.added_mass.time / dt - 1e-9)))
        x = ref[0].copy() if initial_state is None else np.asarray(initial_state, dtype=float).reshape(NX).copy()
        n_u = self.problem.n_inputs
        X = np.empty((n + 1, NX))
        Uc = np.empty((n, n_u))
        Ua = np.empty((n, n_u))
        X[0] = x
        status, message, diverged_at = "ok", "", None
        done = 0
        bounds = [(0, attach), (attach, n)]
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n, desc="simulate", unit="step", leave=False, mininterval=0.5)
        try:
            for lo, hi in bounds:
                if hi <= lo or status != "ok":
                    continue
                step = self.step_function(dt, sub, opt.wind, opt.added_mass if lo >= attach and attach < n else None)
                k = lo
                while k < hi and status == "ok":
                    m = min(opt.chunk, hi - k)
                    fn = self._accum(step, m)
                    Xn, Uc_m, Ua_m = fn(x, ref[k:k + m].T, noise[:, k * sub:(k + m) * sub], wind_v[k:k + m].T)
                    Xn, Uc_m, Ua_m = np.asarray(Xn).T, np.asarray(Uc_m).T, np.asarray(Ua_m).T
                    bad, why = self._first_bad(Xn, ref[k + 1:k + m + 1], opt)
                    keep = m if bad is None else bad
                    X[k + 1:k + 1 + keep] = Xn[:keep]
                    Uc[k:k + keep] = Uc_m[:keep]
                    Ua[k:k + keep] = Ua_m[:keep]
                    if bad is not None:
                        # Sample k + bad is the last good state; its command produced the bad one.
                        keep_u = bad + 1 if np.all(np.isfinite(Uc_m[bad])) else bad
                        Uc[k:k + keep_u] = Uc_m[:keep_u]
                        Ua[k:k + keep_u] = Ua_m[:keep_u]
                        done = k + keep_u
                        status, message = "diverged", why
                        diverged_at = float((k + bad + 1) * dt)
                        message = f"{why} at t={diverged_at:.3f} s"
                    else:
                        done = k + m
                        x = Xn[-1]
                    if bar is not None:
                        bar.update(m)
                    k += m
        finally:
            if bar is not None:
                bar.close()
        if status == "ok":
            done = n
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
            wind_velocity=wind_v[:done] if opt.wind is not None else None,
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


def simulate(evaluation, options: SimulationOptions | None = None, gain: np.ndarray | None = None,
             controller: str | None = None, progress: bool = False) -> SimulationResult:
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


def simulate_linear(evaluation, duration: float, step: float = 0.05, intensity=1.0, runs: int = 1,
                    seed: int = 0, gain: np.ndarray | None = None, record_thrust: bool = False,
                    initial_state: np.ndarray | None = None) -> LinearSimulation:
    r"""Exact-discretisation simulation of the linearised closed loop :math:`\dot x = (A - BK)x + B_d w`.

    ``runs`` independent runs (one ``numpy.random.default_rng(seed)`` stream) start at
    ``initial_state`` (default: hover, ``x = 0``) and are propagated with
    :func:`van_loan`'s ``Φ`` and ``Q_h``; the samples have exactly the distribution of
    the continuous process at the sampling instants, for any ``step``.  No saturation:
    this is the model behind the paper's prediction.  ``thrust_command`` (runs, n, 4N)
    is ``ū - K x`` when ``record_thrust``.
    """
    _finite("duration", duration, "s", 0.0, strict=True)
    _finite("step", step, "s", 0.0, strict=True)
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise ParameterError(f"runs must be a positive integer, got {runs!r}")
    K = evaluation.K if gain is None else np.asarray(gain, dtype=float)
    Af = evaluation.A - evaluation.B @ K
    W = intensity_matrix(intensity)
    Bd = evaluation.Bd
    Phi, Qh = van_loan(Af, Bd @ W @ Bd.T, step)
    G = noise_factor(Qh)
    n = int(round(duration / step))
    rng = np.random.default_rng(seed)
    x = np.zeros((runs, NX)) if initial_state is None else np.tile(np.asarray(initial_state, float), (runs, 1))
    out = np.empty((runs, n, NX))
    for k in range(n):
        out[:, k] = x
        x = x @ Phi.T + rng.standard_normal((runs, NX)) @ G.T
    thrust = (evaluation.ubar - out @ K.T) if record_thrust else None
    return LinearSimulation(np.arange(n) * step, out, thrust, Phi, Qh)





# ---------------------------------------------------------------------- scenarios and metrics
#: Scenario names of :func:`scenario_options` (and of ``casadi-codesign simulate``).
SCENARIOS = ("hover", "wind", "step", "added-mass", "circle")
_DEFAULT_DURATION = {"hover": 60.0, "wind": 60.0, "step": 10.0, "added-mass": 12.0}


def default_added_mass_position(payload: Payload) -> tuple[float, float, float]:
    """Two thirds of the way from ``O`` to the outline along 45°, 2 cm under the panel (m)."""
    from .geometry import ray_exit_distance

    r = float(ray_exit_distance(math.pi / 4, payload.outline)[0]) * 2.0 / 3.0
    c = r / math.sqrt(2.0)
    return (c, c, -(payload.thickness / 2 + 0.02))


def scenario_options(name: str, evaluation, *, duration: float | None = None, seed: int = 0,
                     noise_intensity=NOMINAL_INTENSITY, control_period: float = 0.005,
                     wind: Wind | None = None, step_offset=(1.0, 0.0, 0.0), step_time: float = 1.0,
                     added_mass: float | None = None, added_mass_fraction: float = 0.10,
                     added_mass_position=None, added_mass_time: float = 2.0,
                     circle: Circle | None = None) -> SimulationOptions:
    """Options of a named scenario: ``hover``, ``wind`` (1 m/s plus gusts), ``step`` (1 m in x),
    ``added-mass`` (``added_mass`` kg, default ``added_mass_fraction`` of the total mass) or
    ``circle`` (2 m diameter, 0.5 m/s, z = 2 m; default duration one lap plus the ramp)."""
    if name not in SCENARIOS:
        raise ParameterError(f"unknown scenario {name!r}; scenarios are {', '.join(SCENARIOS)}")
    kw = dict(seed=seed, noise_intensity=noise_intensity, control_period=control_period)
    if name == "wind":
        kw["wind"] = wind or Wind()
    elif wind is not None:
        kw["wind"] = wind
    if name == "step":
        kw["reference"] = Step(offset=step_offset, time=step_time)
    if name == "added-mass":
        mass = added_mass if added_mass is not None else added_mass_fraction * evaluation.mass
        pos = added_mass_position if added_mass_position is not None else default_added_mass_position(
            evaluation.problem.payload
        )
        kw["added_mass"] = AddedMass(mass=mass, position=pos, time=added_mass_time)
    if name == "circle":
        c = circle or Circle()
        kw["reference"] = c
        lap = math.pi * c.diameter / c.speed if c.speed > 0 else 10.0
        default = lap + c.ramp_time / 2 + 2.0
    else:
        default = _DEFAULT_DURATION[name]
    return SimulationOptions(duration=default if duration is None else duration, **kw)


def step_metrics(result: SimulationResult, axis: int = 0, band: float = 0.05) -> dict:
    """Overshoot (% of the step), settling time into ``band`` of the step (s), 10–90 % rise time (s).

    ``settling_time`` is ``None`` when the response is still outside the band at the end.
    """
    ref = result.options.reference
    if not isinstance(ref, Step):
        raise ParameterError("step_metrics needs a run with a Step reference")
    a = ref.offset[axis]
    if a == 0:
        raise ParameterError(f"the step has no component along axis {axis}")
    after = result.time >= ref.time - 1e-12
    t = result.time[after] - ref.time
    y = (result.state[after, axis] - ref.start[axis]) / a
    if y.size == 0:
        return {"overshoot_percent": None, "settling_time": None, "rise_time": None}
    outside = np.flatnonzero(np.abs(y - 1.0) > band)
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == y.size - 1:
        settling = None
    else:
        settling = float(t[outside[-1] + 1])
    r10, r90 = np.flatnonzero(y >= 0.1), np.flatnonzero(y >= 0.9)
    rise = float(t[r90[0]] - t[r10[0]]) if r10.size and r90.size else None
    return {
        "overshoot_percent": float(max(0.0, 100.0 * (np.max(y) - 1.0))),
        "settling_time": settling,
        "rise_time": rise,
        "band": band,
    }


def added_mass_metrics(result: SimulationResult, settle_fraction: float = 0.2) -> dict:
    """Peak deviation, recovery time, module thrusts before/after and the Mahalanobis minimum.

    Steady state after attachment is the mean over the last ``settle_fraction`` of the
    run; ``recovery_time`` is when the position comes (and stays) within 10 % of the peak
    deviation of that steady state (s after attachment, ``None`` if it never does).
    """
    am = result.options.added_mass
    if am is None:
        raise ParameterError("added_mass_metrics needs a run with an AddedMass")
    t = result.time
    after = t >= am.time - 1e-12
    if not np.any(after):
        raise ParameterError("the run ended before the mass was attached")
    before = ~after
    e = result.error
    dev = np.linalg.norm(e[:, 0:3], axis=1)
    tail = after & (t >= t[-1] - settle_fraction * (t[-1] - am.time))
    p_ss = e[tail, 0:3].mean(axis=0)
    peak = float(dev[after].max())
    far = np.flatnonzero(np.linalg.norm(e[after, 0:3] - p_ss, axis=1) > 0.1 * max(peak, 1e-12))
    ta = t[after] - am.time
    if far.size == 0:
        recovery = 0.0
    elif far[-1] == ta.size - 1:
        recovery = None
    else:
        recovery = float(ta[far[-1] + 1])
    thrust = result.module_thrust()
    out = {
        "added_mass": am.mass,
        "position": list(am.position),
        "peak_position_deviation": peak,
        "peak_attitude_deviation_deg": float(np.degrees(np.max(np.abs(e[after, 6:8])))),
        "steady_state_offset": p_ss.tolist(),
        "recovery_time": recovery,
        "module_thrust_after": thrust[tail].mean(axis=0).tolist(),
        "module_thrust_spread_after": float(np.ptp(thrust[tail].mean(axis=0))),
        "peak_module_thrust": float(thrust[after].max()),
        "min_mahalanobis_after": float(result.mahalanobis[after].min()),
    }
    if np.any(before):
        out["module_thrust_before"] = thrust[before].mean(axis=0).tolist()
        out["module_thrust_spread_before"] = float(np.ptp(thrust[before].mean(axis=0)))
    return out


def tracking_metrics(result: SimulationResult) -> dict:
    """Position tracking error of a Circle run: RMS and maximum, whole run and after the ramp (m)."""
    ref = result.options.reference
    if not isinstance(ref, Circle):
        raise ParameterError("tracking_metrics needs a run with a Circle reference")
    e = result.error
    dist = np.linalg.norm(e[:, 0:3], axis=1)
    horiz = np.linalg.norm(e[:, 0:2], axis=1)
    late = result.time >= ref.ramp_time
    radius = np.linalg.norm(result.state[:, 0:2], axis=1)
    out = {
        "rms_error": float(np.sqrt(np.mean(dist**2))) if dist.size else None,
        "max_error": float(dist.max()) if dist.size else None,
        "rms_error_after_ramp": float(np.sqrt(np.mean(dist[late] ** 2))) if np.any(late) else None,
        "rms_horizontal_error_after_ramp": float(np.sqrt(np.mean(horiz[late] ** 2))) if np.any(late) else None,
        "mean_radius_after_ramp": float(radius[late].mean()) if np.any(late) else None,
        "reference_radius": ref.diameter / 2,
    }
    return out
