r"""Check a robust layout in simulation: fly it and the nominal optimum on perturbed payloads.

Both layouts fly with their **nominal** controller (gain and feedforward thrust designed at
the nominal payload) on payloads drawn from the uncertainty region, in the nonlinear
simulator (:class:`~casadi_codesign.simulation.simulators.ClosedLoop`, white-noise disturbance).  The plant is the
perturbed payload's model; the controller does not know it.  Per layout the report gives
the mean and largest saturation fraction (share of controller periods with a rotor command
outside its limits), the number of runs with any saturation, the divergence count, and the
predicted margin of each sampled payload at the run's intensity (margin / √W), so the
prediction and the flights can be compared run by run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..cost.problem import Evaluation, Problem
from ..cost.robust import ScenarioEvaluator
from ..payload.uncertainty import Scenario, Uncertainty, perturbed_payload
from ..vehicle.rigid_body import RigidBodyModel
from .noise import nominal_intensity
from .references import SimulationOptions
from .simulators import ClosedLoop

__all__ = ["PerturbedClosedLoop", "fly_scenarios", "robust_simulation_check", "RobustCheck", "check_lines"]


@dataclass(eq=False)
class PerturbedPlant:
    """CasADi models of a perturbed assembly: the noise channel and the physical wrench channel."""

    noise_model: RigidBodyModel
    physical_model: RigidBodyModel


class PerturbedClosedLoop(ClosedLoop):
    """The nominal design's controller (``K``, ``ū``) flying the plant of another payload.

    Parameters
    ----------
    evaluation : Evaluation
        Nominal design (controller).
    plant_payload : Payload
        Payload of the simulated plant (e.g. :func:`~casadi_codesign.payload.uncertainty.perturbed_payload`).
    """

    def __init__(self, evaluation: Evaluation, plant_payload):
        super().__init__(evaluation)
        self.plant_payload = plant_payload

    def _plant(self, added):
        key = ("perturbed", None if added is None else (added.mass, added.position))
        if key not in self._plants:
            prob = self.problem
            payload = self.plant_payload if added is None else added.payload_with_mass(self.plant_payload)
            noise = RigidBodyModel(payload, prob.module, prob.n_modules, prob.disturbance, prob.model.gravity)
            physical = (
                noise
                if noise.disturbance == "physical"
                else RigidBodyModel(payload, prob.module, prob.n_modules, "physical", prob.model.gravity)
            )
            self._plants[key] = PerturbedPlant(noise, physical)
        return self._plants[key]


def fly_scenarios(
    evaluation: Evaluation, scenarios: list[Scenario], options: SimulationOptions, predicted: list[float] | None = None
) -> dict:
    """Simulate ``evaluation``'s nominal controller on each scenario's plant; per-layout statistics."""
    runs = []
    for i, sc in enumerate(scenarios):
        payload = perturbed_payload(evaluation.problem.payload, sc)
        cl = PerturbedClosedLoop(evaluation, payload)
        res = cl.run(SimulationOptions(**{**_options_dict(options), "seed": options.seed + i}))
        runs.append(
            {
                **sc.to_dict(),
                "status": res.status,
                "saturation_fraction": res.saturation_fraction,
                "diverged_at": res.diverged_at,
                "message": res.message,
                "predicted_margin": None if predicted is None or not math.isfinite(predicted[i]) else predicted[i],
            }
        )
    fractions = np.array([r["saturation_fraction"] for r in runs])
    return {
        "theta": evaluation.theta.tolist(),
        "runs": runs,
        "mean_saturation_fraction": float(fractions.mean()) if fractions.size else 0.0,
        "max_saturation_fraction": float(fractions.max()) if fractions.size else 0.0,
        "runs_saturated": int(np.sum(fractions > 0)),
        "diverged": int(sum(r["status"] == "diverged" for r in runs)),
    }


def _options_dict(opt: SimulationOptions) -> dict:
    return {k: getattr(opt, k) for k in opt.__dataclass_fields__}


@dataclass(eq=False)
class RobustCheck:
    """Result of :func:`robust_simulation_check` (JSON-ready by :meth:`to_dict`)."""

    gain: str
    uncertainty: Uncertainty
    noise_intensity: float
    duration: float
    scenarios: list[Scenario]
    layouts: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "gain": self.gain,
            "uncertainty": self.uncertainty.to_dict(),
            "noise_intensity": self.noise_intensity,
            "duration": self.duration,
            "payloads": [s.to_dict() for s in self.scenarios],
            "layouts": self.layouts,
            "note": "predicted_margin: the layout's margin for that payload (fixed nominal gain) at the runs' "
            "intensity, standard deviations; null means -inf (unstable)",
        }


def robust_simulation_check(
    problem: Problem,
    uncertainty: Uncertainty,
    gain: str = "fixed",
    payloads: int = 8,
    duration: float = 10.0,
    noise_intensity: float | None = None,
    starts: int = 4,
    seed: int = 0,
    refine: bool = True,
    progress: bool = False,
    robust_design=None,
) -> RobustCheck:
    """Optimise nominal and robust layouts, then fly both on ``payloads`` sampled perturbed payloads.

    The sampled payloads always include the region's worst corner for the robust layout
    (the binding scenario), then uniform draws (``numpy.random.default_rng(seed)``).
    ``robust_design`` (a :class:`formulations.robust.RobustDesign`) skips the optimisation.
    """
    from ..formulations.robust import solve_robust

    W = nominal_intensity(problem.disturbance) if noise_intensity is None else float(noise_intensity)
    rd = robust_design or solve_robust(
        problem, uncertainty, gain, starts=starts, seed=seed, refine=refine, progress=progress
    )
    rng = np.random.default_rng(seed)
    scenarios = [rd.robust_evaluation.worst.scenario, rd.nominal_evaluation.worst.scenario]
    scenarios += uncertainty.sample(problem.payload, max(0, payloads - len(scenarios)), rng)
    scenarios = scenarios[:payloads]
    options = SimulationOptions(duration=duration, noise_intensity=W, seed=seed)
    # The simulated controller is the nominal one: predictions use the fixed gain whatever ``gain`` is.
    evaluator = ScenarioEvaluator(problem, uncertainty, "fixed")
    check = RobustCheck(gain, uncertainty, W, duration, scenarios)
    for label, design in (("robust", rd.robust), ("nominal", rd.nominal)):
        predicted = [r.margin / math.sqrt(W) for r in evaluator.evaluate_all(design.theta, scenarios)]
        ev = problem.evaluate(design.theta)
        check.layouts[label] = fly_scenarios(ev, scenarios, options, predicted)
        check.layouts[label]["worst_margin"] = (
            rd.robust_evaluation if label == "robust" else rd.nominal_evaluation
        ).worst_margin
    return check


def check_lines(check: RobustCheck) -> list[str]:
    lines = [
        f"simulation check: nominal controller on {len(check.scenarios)} perturbed payloads, "
        f"{check.duration:g} s each at intensity {check.noise_intensity:g}"
    ]
    for label, d in check.layouts.items():
        preds = [r["predicted_margin"] for r in d["runs"]]
        worst_pred = min((p for p in preds if p is not None), default=float("nan"))
        lines.append(f"  {label:8s} angles [deg] " + ", ".join(f"{a:.1f}" for a in np.degrees(d["theta"])))
        lines.append(
            f"           saturation mean {d['mean_saturation_fraction']:.4f}, max "
            f"{d['max_saturation_fraction']:.4f}, {d['runs_saturated']} run(s) saturated, "
            f"{d['diverged']} diverged; least predicted margin over these payloads {worst_pred:.3f} sd"
        )
    return lines
