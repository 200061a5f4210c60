r"""The co-design problem and the evaluation of one layout: Weights, Problem, Evaluation.

For a layout :math:`\theta` (Algorithm 1 of the paper, one pass of the loop):

1. mass properties and rotor positions of the assembly (CasADi, :mod:`casadi_codesign.vehicle.rigid_body`);
2. ``A``, ``B(θ)``, ``B_d(θ)`` by ``casadi.jacobian`` at hover, and the hover thrust
   :math:`\bar u(\theta)`, the **minimum-norm** solution of :math:`M(\theta)\bar u = b(\theta)`
   (all rotors share the load as evenly as the torque balance allows);
3. LQR: ``S1``, ``K*`` from the CARE, :math:`J^* = \mathrm{tr}(B_d^T S_1 B_d)`;
4. ``S2`` from the Lyapunov equation of :math:`A - BK^*`, :math:`\Sigma_u = K^* S_2 K^{*T}`;
5. the saturation margin (:mod:`.margin`), by a registered **cost backend**
   (:mod:`.backends`): ``"python"`` (closed form) or ``"qp"`` (the paper's 8N QPs,
   qpsolvers + Clarabel); ``"casadi"`` and ``"c"`` run the whole map θ → (margin, J*) as
   one generated function instead (:mod:`.codegen`), the scipy values kept alongside in
   ``evaluate``.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from ..control.lqr import CovarianceSolution, LQRSolution, closed_loop_covariance, controllability_defect, lqr
from ..errors import InfeasibleHover, ParameterError, RiccatiError
from ..payload.geometry import Payload
from ..vehicle.actuation import DEFAULT_ACTUATION, check_actuation, command_names
from ..vehicle.keepout import ClearanceReport, clearance_report
from ..vehicle.rigid_body import RigidBodyModel
from ..vehicle.thrust_module import ThrustModule, rotor_label
from .backends import DEFAULT_BACKEND, GeneratedResult, get_backend
from .batch import cost_batch as _cost_batch
from .layout_checks import LayoutChecks
from .margin import MarginResult, closed_form_margin
from .record import problem_record
from .tolerances import HOVER_TOLERANCE
from .weights import Weights

__all__ = ["Weights", "Problem", "Evaluation", "canonical_theta", "DISTURBANCE_AXES"]

#: Disturbance channels in the order of ``d = [f_d, t_d]`` (:mod:`casadi_codesign.vehicle.rigid_body`).
DISTURBANCE_AXES = ("fx", "fy", "fz", "tx", "ty", "tz")

_WRENCH_AXES = ("total thrust", "roll torque", "pitch torque", "yaw torque")

#: Relative tolerance (plus :data:`AGREEMENT_ATOL` standard deviations) within which two
#: internal paths to one margin (closed form, 8N QPs, generated code) must agree; beyond
#: it the evaluation says so (:meth:`Evaluation.disagreements`).
AGREEMENT_RTOL = 1e-6
AGREEMENT_ATOL = 1e-9


def canonical_theta(theta) -> np.ndarray:
    """Angles wrapped to ``[0, 2π)`` and sorted: one representative per permutation class."""
    return np.sort(np.mod(np.asarray(theta, dtype=float), 2 * np.pi))


@dataclass(eq=False)
class Evaluation:
    """Every intermediate of one pass of the pipeline for one layout (SI units).

    ``B`` is the input matrix of the rotor thrusts the controller can command (``B P`` under
    an actuation other than ``"rotors"``, :mod:`casadi_codesign.vehicle.actuation`; ``P G = G``
    so ``B G`` is the same with either); ``K``, ``ubar`` and ``Sigma_u`` are rotor thrusts'.
    ``margin`` is the backend's value; ``margin_closed_form`` is always present and
    ``margin_qp`` when the QP backend ran.  ``hover_feasible`` is ``False`` when the
    hover thrust leaves the box (the margin is then negative, never clipped);
    ``buildable`` when the keep-out geometry holds (payload clearance and module
    spacing, :mod:`casadi_codesign.vehicle.keepout`); ``feasible`` is both.
    """

    problem: Problem
    theta: np.ndarray
    backend: str
    ubar: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Bd: np.ndarray
    lqr: LQRSolution
    covariance: CovarianceSolution
    Sigma_u: np.ndarray
    closed_form: MarginResult
    qp: MarginResult | None
    module_centres: np.ndarray
    rotor_positions: np.ndarray
    com: np.ndarray
    inertia: np.ndarray
    hover_residual: float
    clearance: ClearanceReport | None = None
    seconds: float = 0.0
    #: Result of a generated-cost backend (``"casadi"``, ``"c"``; :class:`.codegen.CostResult`).
    generated: GeneratedResult | None = None
    #: ``G`` (4N × m): rotor thrusts from the controller's commands, ``u = G v``; ``None`` under
    #: ``"rotors"`` (:mod:`casadi_codesign.vehicle.actuation`).  ``lqr`` is then the Riccati
    #: solution in ``v`` (``B_v = B G``, ``R_v = Gᵀ R G``).
    allocation: np.ndarray | None = None

    @property
    def K(self) -> np.ndarray:
        """The rotor-thrust gain (4N × 12), ``u' = -K x'``: ``G K_v`` under an allocation."""
        return self.lqr.K if self.allocation is None else self.allocation @ self.lqr.K

    @property
    def command_gain(self) -> np.ndarray:
        """The gain of the controller's own commands ``v`` (m × 12): ``K`` itself under ``"rotors"``."""
        return self.lqr.K

    @property
    def actuation(self) -> str:
        return self.problem.actuation

    @property
    def S1(self) -> np.ndarray:
        return self.lqr.S1

    @property
    def S2(self) -> np.ndarray:
        return self.covariance.S2

    @property
    def h2_cost(self) -> float:
        r""":math:`J^* = \mathrm{tr}(B_d^T S_1 B_d)`."""
        return float(np.trace(self.Bd.T @ self.lqr.S1 @ self.Bd))

    @property
    def margin_closed_form(self) -> float:
        return self.closed_form.margin

    @property
    def margin_qp(self) -> float | None:
        return None if self.qp is None else self.qp.margin

    @property
    def margin(self) -> float:
        if self.generated is not None:
            return self.generated.margin
        return self.qp.margin if self.backend == "qp" and self.qp is not None else self.closed_form.margin

    @property
    def hover_feasible(self) -> bool:
        """Hover thrust inside the rotor limits."""
        m = self.problem.module
        return bool(np.all(self.ubar >= m.thrust_min) and np.all(self.ubar <= m.thrust_max))

    @property
    def buildable(self) -> bool:
        """Payload clearance and module spacing both hold (:mod:`.keepout`)."""
        return self.clearance.buildable

    @property
    def payload_clearance(self) -> float:
        """Least module-disk-to-outline distance minus the rotor gap, m (negative: overlap)."""
        return self.clearance.payload_clearance

    @property
    def feasible(self) -> bool:
        """Every constraint holds: hover thrust inside the limits and the layout buildable."""
        return self.hover_feasible and self.buildable

    def binding_variance_share(self) -> dict:
        r"""Share of the binding rotor's thrust variance contributed by each disturbance axis.

        The Lyapunov equation is linear in :math:`B_d B_d^T = \sum_a b_a b_a^T` (columns
        :math:`b_a` of ``B_d``, unit intensity), so :math:`S_2 = \sum_a S_2^{(a)}` with
        :math:`A_f S_2^{(a)} + S_2^{(a)} A_f^T + b_a b_a^T = 0`, and the binding rotor
        ``k`` has :math:`\Sigma_u[k,k] = \sum_a (K S_2^{(a)} K^T)_{kk}`.  Returns
        ``{fx, fy, fz, tx, ty, tz}``, summing to 1.
        """
        k = self.closed_form.rotor
        Af = self.A - self.B @ self.K
        parts = []
        for a in range(self.Bd.shape[1]):
            b = self.Bd[:, a : a + 1]
            S2a = closed_loop_covariance(Af, b, np.eye(1)).S2
            parts.append(float(self.K[k] @ S2a @ self.K[k]))
        total = sum(parts)
        return {ax: (p / total if total > 0 else float("nan")) for ax, p in zip(DISTURBANCE_AXES, parts)}

    @property
    def mass(self) -> float:
        return self.problem.model.total_mass

    def residuals(self) -> dict:
        """Relative residuals of every equation solved for this layout."""
        out = {
            "care": self.lqr.residual(),
            "lyapunov": self.covariance.residual(),
            "hover": self.hover_residual,
        }
        if self.qp is not None:
            out["qp_max_primal"] = self.qp.max_primal_residual
            out["qp_vs_closed_form"] = (
                abs(self.qp.margin - self.closed_form.margin) / max(abs(self.closed_form.margin), 1e-300)
                if math.isfinite(self.qp.margin)
                else float("nan")
            )
        if self.generated is not None:
            for key, value in self.generated.residuals().items():
                out[f"generated_{key}"] = value
            out["generated_vs_closed_form"] = abs(self.generated.margin - self.closed_form.margin) / max(
                abs(self.closed_form.margin), 1e-300
            )
        return out

    def disagreements(self) -> list[str]:
        """One sentence per pair of internal paths whose margins differ beyond the tolerance.

        Compared with the closed form: the 8N QPs (when run) and the generated code
        (when run); within :data:`AGREEMENT_RTOL` relative plus :data:`AGREEMENT_ATOL`.
        Empty when everything agrees (then :attr:`consistent` is ``True``).
        """
        cf = self.closed_form.margin
        out = []
        others = []
        if self.qp is not None:
            others.append(("the 8N QPs", self.qp.margin))
        if self.generated is not None and not getattr(self.generated, "fallback", False):
            others.append((f"the generated code ({self.backend})", self.generated.margin))
        for what, value in others:
            if value == cf:
                continue
            if not (math.isfinite(value) and math.isfinite(cf)) or abs(value - cf) > (
                AGREEMENT_RTOL * max(abs(value), abs(cf)) + AGREEMENT_ATOL
            ):
                out.append(
                    f"margin from {what} {value:.9g} differs from the closed form {cf:.9g} by more than "
                    f"{AGREEMENT_RTOL:g} relative: the result is not reliable (badly scaled problem?)"
                )
        return out

    @property
    def consistent(self) -> bool:
        """Every internal path agrees on the margin (see :meth:`disagreements`)."""
        return not self.disagreements()

    def to_dict(self, matrices: bool = True) -> dict:
        """JSON-ready record; matrices as nested lists in the state order of :mod:`casadi_codesign.vehicle.rigid_body`."""
        prob = self.problem
        n_u = prob.n_inputs
        poses = prob.mount_poses(self.theta)
        d = {
            "payload": prob.payload.name,
            "modules": prob.n_modules,
            "theta": self.theta.tolist(),
            "theta_deg": np.degrees(self.theta).tolist(),
            "backend": self.backend,
            "margin": self.margin,
            "margin_closed_form": self.margin_closed_form,
            "margin_qp": self.margin_qp,
            "h2_cost": self.h2_cost,
            "mass": self.mass,
            "feasible": self.feasible,
            "hover_feasible": self.hover_feasible,
            "buildable": self.buildable,
            "payload_clearance": self.payload_clearance,
            "spacing_clearance": self.clearance.to_dict()["spacing_clearance"],
            "violations": [v.to_dict() for v in self.clearance.violations],
            # 0-based index into the 4N rotors (rotor k % 4 of module k // 4); "binding_rotor" is the
            # same index under its name of earlier versions, kept for one version.
            "binding_rotor_index": self.closed_form.rotor,
            "binding_rotor_label": rotor_label(self.closed_form.rotor),
            "binding_rotor": self.closed_form.rotor,
            "binding_bound": self.closed_form.bound,
            "binding_variance_share": self.binding_variance_share(),
            "hover_thrust": self.ubar.tolist(),
            "com": self.com.tolist(),
            "module_centres": self.module_centres[:2].T.tolist(),
            "mount": prob.module.mount,
            "actuation": prob.actuation,
            "attachment_points": poses.feet.tolist(),
            "rod_directions": poses.rod_yaw.tolist(),
            "rod_length": prob.module.rod_length,
            "rotor_positions": self.rotor_positions[:2].T.tolist(),
            "payload_outline": prob.payload.outline.tolist(),
            "propeller_radius": prob.module.propeller_radius,
            "hub_radius": prob.module.hub_radius,
            "rotor_gap": prob.module.rotor_gap,
            "clearance": prob.clearance,
            "spacing_violation": prob.spacing_violation(self.theta),
            "closed_loop_stability_margin": self.lqr.stability_margin,
            "residuals": self.residuals(),
            "consistent": self.consistent,
            "disagreements": self.disagreements(),
            "outline_cleaning": list(prob.payload.cleaning),
            "seconds": self.seconds,
            # everything needed to rebuild the problem: the record is a design file (--design)
            "problem": problem_record(prob),
        }
        if self.qp is not None:
            d["qp_statuses"] = sorted(set(self.qp.statuses))
        if self.generated is not None:
            d["generated"] = self.generated.to_dict()
        if matrices:
            d["matrices"] = {
                "A": self.A.tolist(),
                "B": self.B.tolist(),
                "Bd": self.Bd.tolist(),
                "C": prob.weights.C(n_u).tolist(),
                "D": prob.weights.D(n_u).tolist(),
                "K": self.K.tolist(),
                "S1": self.S1.tolist(),
                "S2": self.S2.tolist(),
                "Sigma_u": self.Sigma_u.tolist(),
                "ubar": self.ubar.tolist(),
                "u_min": [prob.module.thrust_min] * n_u,
                "u_max": [prob.module.thrust_max] * n_u,
            }
            if self.allocation is not None:
                d["matrices"]["allocation"] = self.allocation.tolist()
                d["matrices"]["command_gain"] = self.command_gain.tolist()
                d["matrices"]["commands"] = command_names(prob.actuation, prob.n_modules)
        return d


class LqrDesign(NamedTuple):
    """:meth:`Problem.lqr_design`: ``ubar, hover_residual, A, B, Bd, lqr, K`` (rotor gain) and ``allocation``."""

    ubar: np.ndarray
    hover_residual: float
    A: np.ndarray
    B: np.ndarray
    Bd: np.ndarray
    lqr: LQRSolution
    K: np.ndarray
    allocation: np.ndarray | None


@dataclass(eq=False)
class Problem(LayoutChecks):
    """One co-design problem: a payload, N modules of one type, weights, a disturbance model.

    ``actuation`` says what the controller commands (:mod:`casadi_codesign.vehicle.actuation`):
    every rotor (``"rotors"``, the default), a collective thrust per module and a shared
    torque (``"module-thrust"``), a thrust and torque per module (``"module-wrench"``), or
    collective thrusts and a shared yaw torque (``"module-collective"``).

    Raises
    ------
    InfeasibleHover
        When the total weight exceeds ``4N·u_h`` (or is below ``4N·u_l``): no layout
        can hover, whatever ``θ``.
    """

    payload: Payload
    n_modules: int
    module: ThrustModule = field(default_factory=ThrustModule)
    weights: Weights = field(default_factory=Weights)
    disturbance: str = "physical"
    clearance: float | None = None
    #: How the controller's commands reach the rotors (:mod:`casadi_codesign.vehicle.actuation`).
    actuation: str = DEFAULT_ACTUATION

    def __post_init__(self) -> None:
        if not isinstance(self.payload, Payload):
            raise ParameterError(f"payload must be a Payload, got {type(self.payload).__name__}")
        check_actuation(self.actuation)
        self.model = RigidBodyModel(
            self.payload, self.module, self.n_modules, self.disturbance, actuation=self.actuation
        )
        self.n_modules = self.model.n_modules
        if self.clearance is None:
            self.clearance = 2.0 * self.module.footprint_radius + self.module.rotor_gap
        if not (isinstance(self.clearance, (int, float)) and math.isfinite(self.clearance) and self.clearance >= 0):
            raise ParameterError(f"module clearance must be a non-negative distance in metres, got {self.clearance!r}")
        self.clearance = float(self.clearance)
        self._check_room()
        weight = self.model.total_mass * self.model.gravity
        n_u = self.n_inputs
        cap_hi, cap_lo = n_u * self.module.thrust_max, n_u * self.module.thrust_min
        if weight > cap_hi:
            need = (
                math.ceil(
                    (self.payload.mass * self.model.gravity)
                    / (4 * self.module.thrust_max - self.module.mass * self.model.gravity)
                )
                if 4 * self.module.thrust_max > self.module.mass * self.model.gravity
                else None
            )
            hint = f"use at least {need} modules" if need else "the modules cannot even lift themselves"
            raise InfeasibleHover(
                f"no layout can hover: the total weight {weight:.2f} N ({self.model.total_mass:.3f} kg) "
                f"exceeds the thrust of {n_u} rotors at u_h={self.module.thrust_max} N ({cap_hi:.2f} N); "
                f"{hint}, a lighter payload, or stronger rotors"
            )
        if weight < cap_lo:
            raise InfeasibleHover(
                f"no layout can hover: the total weight {weight:.2f} N is below the minimum thrust of "
                f"{n_u} rotors at u_l={self.module.thrust_min} N ({cap_lo:.2f} N); lower thrust_min"
            )
        self._C = self.weights.C(n_u)
        self._D = self.weights.D(n_u)
        self._Q = self._C.T @ self._C
        self._R = self._D.T @ self._D
        self._N = self._C.T @ self._D
        if np.linalg.norm(self._N) > 0:
            raise ParameterError("C and D must have orthogonal column blocks (CᵀD = 0)")

    @property
    def Q(self) -> np.ndarray:
        """LQR state weight ``Q = Cᵀ C`` (12 × 12) of the performance output."""
        return self._Q

    @property
    def R(self) -> np.ndarray:
        """LQR input weight ``R = Dᵀ D`` (4N × 4N) of the performance output."""
        return self._R

    @property
    def n_inputs(self) -> int:
        return 4 * self.n_modules

    @property
    def u_min(self) -> float:
        return self.module.thrust_min

    @property
    def u_max(self) -> float:
        return self.module.thrust_max

    def describe(self) -> dict:
        """Everything that defines the problem, JSON-ready (used for hashing and records).

        ``actuation`` appears only when it is not ``"rotors"``, so problems, caches and
        design files of versions without the option keep their hashes.
        """
        d = {
            "payload": self.payload.describe(),
            "modules": self.n_modules,
            "module": self.module.describe(),
            "weights": asdict(self.weights),
            "disturbance": self.disturbance,
            "clearance": self.clearance,
        }
        if self.actuation != DEFAULT_ACTUATION:
            d["actuation"] = self.actuation
        return d

    # ------------------------------------------------------------------ pipeline
    def allocation(self, theta) -> np.ndarray | None:
        """``G(θ)`` (4N × m), rotor thrusts from the controller's commands; ``None`` under ``"rotors"``."""
        if self.model.allocation is None:
            return None
        return self.model.allocation(self.model.check_theta(theta)).full()

    def hover_thrust(self, theta) -> tuple[np.ndarray, float]:
        """Minimum-norm hover thrust ``ū`` (N) and its relative wrench residual.

        Under an allocation ``G``: the least-norm rotor thrust ``ū = G v̄`` the commands can
        give, :math:`\bar v = \arg\\min \\|Gv\\|` subject to :math:`M G v = b`, solved in ``v``
        (:mod:`casadi_codesign.vehicle.actuation`).
        """
        th = self.model.check_theta(theta)
        M, b = self.model.rotor_wrench_map(th)
        M, b = M.full(), b.full().ravel()
        G = self.allocation(th)
        if G is None:
            ubar, *_ = np.linalg.lstsq(M, b, rcond=None)
        else:
            L = np.linalg.cholesky(G.T @ G)  # v = L⁻ᵀ w: min |w| subject to (M G L⁻ᵀ) w = b
            Mw = np.linalg.solve(L, (M @ G).T).T
            w, *_ = np.linalg.lstsq(Mw, b, rcond=None)
            ubar = G @ np.linalg.solve(L.T, w)
        res = float(np.linalg.norm(M @ ubar - b) / np.linalg.norm(b))
        if res > HOVER_TOLERANCE:
            raise InfeasibleHover(
                f"the rotors of layout theta={th.tolist()} cannot balance gravity about the centre of mass "
                f"(wrench residual {res:.2g}); move modules apart"
            )
        return ubar, res

    def diagnose_uncontrollable(self, th: np.ndarray) -> str:
        """Why the layout ``th`` gives no stabilizing LQR gain, in words (for error messages)."""
        M = self.model.wrench_map(th)[0].full()  # the commanded wrench map: what the controller can reach
        U, s, _ = np.linalg.svd(M)
        if s[-1] <= 1e-9 * s[0]:
            axis = _WRENCH_AXES[int(np.argmax(np.abs(U[:, -1])))]
            hint = (
                "; the yaw-drag coefficient is 0, so rotors make no yaw torque: set ThrustModule.yaw_drag > 0"
                if axis == "yaw torque" and self.module.yaw_drag == 0
                else ""
            )
            return f"the rotors cannot produce {axis} (wrench map rank {int((s > 1e-9 * s[0]).sum())} < 4){hint}"
        return "(A, B) is not stabilizable"

    def evaluate(self, theta: ArrayLike, backend: str = DEFAULT_BACKEND, *, wrap: bool = False) -> Evaluation:
        """Run the pipeline for one layout ``theta`` (radians, length N) with a cost backend.

        Any ``|θ| > 2π`` is refused (:class:`ParameterError`; degrees given as radians,
        the command line's ``--theta`` check) unless ``wrap=True``, which accepts angles
        beyond one turn on purpose (:meth:`check_theta`).
        """
        t0 = time.perf_counter()
        backend_impl = get_backend(backend)
        th = self.check_theta(theta, wrap)
        design = self.lqr_design(th)
        ubar, hover_res, A, B, Bd, sol, K, _ = design
        cov = closed_loop_covariance(A - B @ K, Bd)
        Sigma_u = K @ cov.S2 @ K.T
        Sigma_u = 0.5 * (Sigma_u + Sigma_u.T)
        closed = closed_form_margin(ubar, Sigma_u, self.u_min, self.u_max)
        qp = backend_impl.margin(ubar, K, cov.S2, self.u_min, self.u_max)
        # Generated-cost backends (codegen) evaluate theta themselves; the scipy values stay alongside.
        generated = backend_impl.evaluate(self, th)
        centres, rotors, com, J_c, _ = self.model.geometry(th)
        report = clearance_report(
            self.payload.outline, centres.full()[:2].T, rotors.full()[:2].T, self.module, self.clearance
        )
        return Evaluation(
            problem=self,
            theta=th,
            backend=backend,
            ubar=ubar,
            A=A,
            B=B,
            Bd=Bd,
            lqr=sol,
            covariance=cov,
            Sigma_u=Sigma_u,
            closed_form=closed,
            qp=qp,
            module_centres=centres.full(),
            rotor_positions=rotors.full(),
            com=com.full().ravel(),
            inertia=J_c.full(),
            hover_residual=hover_res,
            clearance=report,
            seconds=time.perf_counter() - t0,
            generated=generated,
            allocation=design.allocation,
        )

    def lqr_design(self, theta) -> LqrDesign:
        """Hover thrust, linear model and LQR gain of a layout (steps 2–3 of the pipeline), scipy.

        Under an allocation ``G`` the Riccati equation is solved in the commands ``v``:
        ``B_v = B G``, ``R_v = Gᵀ R G``, and ``K = G K_v`` (:mod:`casadi_codesign.vehicle.actuation`).
        Raises :class:`InfeasibleHover`, or :class:`RiccatiError` saying why no gain stabilizes.
        """
        th = self.model.check_theta(theta)
        ubar, hover_res = self.hover_thrust(th)
        A, B, Bd = (z.full() for z in self.model.linearization(th, ubar))
        G = self.allocation(th)
        Bv, Rv = (B, self._R) if G is None else (B @ G, G.T @ self._R @ G)
        try:
            sol = lqr(A, Bv, self._Q, Rv)
        except RiccatiError as exc:
            if controllability_defect(A, Bv).size:
                raise RiccatiError(
                    f"the control Riccati equation has no stabilizing solution: {self.diagnose_uncontrollable(th)}"
                ) from exc
            raise
        K = sol.K if G is None else G @ sol.K
        return LqrDesign(ubar, hover_res, A, B, Bd, sol, K, G)

    def cost(self, theta: ArrayLike, backend: str = DEFAULT_BACKEND, *, wrap: bool = False) -> tuple[float, float]:
        """``(margin, J*)`` of a layout: the two outputs of :class:`CostCallback`.

        Backends with a fast path (the generated ``"casadi"`` and ``"c"`` costs) skip the
        scipy pipeline here.  ``theta`` as in :meth:`evaluate` (searches, whose iterates
        may leave one turn, pass ``wrap=True``).
        """
        if not wrap:
            self.check_theta(theta)
        fast = get_backend(backend).cost(self, theta)
        if fast is not None:
            return fast
        ev = self.evaluate(theta, backend, wrap=True)
        return ev.margin, ev.h2_cost

    cost_batch = _cost_batch  # margins, J*, statuses of many layouts: batch.cost_batch(self, thetas, ...)

    def evenly_spaced(self, offset: float = math.pi / 4) -> np.ndarray:
        """Modules at equal angles starting at ``offset`` rad: a simple reference layout.

        Module ``k`` is at ``offset + 2πk/N``, less one turn where that passes 2π (from
        N = 9 with the default offset), so the layout passes :meth:`check_theta` as it is.
        """
        theta = offset + 2 * np.pi * np.arange(self.n_modules) / self.n_modules
        return np.where(theta > 2 * np.pi, theta - 2 * np.pi, theta)
