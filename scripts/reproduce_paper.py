#!/usr/bin/env python3
"""The paper's flight experiments in silico (Bosio et al., Sec. IV), claim by claim.

Writes to ``--out`` (default ``./paper-results``): ``report.md`` (opening with the
findings table: every claim the paper makes about its experiments, the paper's
statement, the value predicted by the linear model's covariance S2 where it applies,
the simulated value with its standard error across independent seeds, and a verdict),
one CSV per table, PNG figures and ``results.json`` (``findings``, ``sensitivity``,
``layouts``, ``calibration``, ``identified_suboptimal``, ``lags`` and every table).  The default run takes about a quarter of an hour on two cores
(see the timings at the top of ``report.md``); ``--quick`` about two minutes, and its
numbers are not for comparison.

Choices (see ``report.md`` for the numbers):

* **Disturbance model.**  Both readings of the paper's ``B_d``: ``physical`` (a force
  and a torque at O, through the mass and the inertia J(θ): the paper's definition of
  d and its "B_d depends on θ through the inertia") is the main one; ``unit`` (unit
  accelerations, the paper's literal ``B_d(4,1) = … = 1``) is reported beside it.
  Each reading has its own optimal layouts.
* **Layouts.**  Optimal: ``formulations.solve(problem, "nelder-mead", starts, seed)``.
  Sub-optimal (the paper's layout figure is empty): first by rule, every one buildable
  (rotor keep-out and spacing).  Panel A: of the two symmetric candidates "modules at
  the corners" and "modules at the edge midpoints", the one with the smaller margin.
  Panel B, the paper's "symmetric layout": the buildable layout mirror-symmetric about
  the notch axis (one module at 90° or 270°, the other two at ± 60°…175°, 5° steps)
  with the largest margin.  Panel C: the buildable evenly spaced layout whose first
  angle is closest to 45°.  Then, for A and B, the layout identified from Table II's
  sub-optimal column (below) replaces the rule's where it matches clearly better; the
  report says which.
* **Noise.**  White noise ``W = s I`` at the package's nominal intensity for the
  reading (``casadi_codesign.simulation.NOMINAL_INTENSITY``) in the flights.  Beside
  it, a diagonal intensity fitted by non-negative least squares to the optimal
  layouts' absolute RMSEs of Table II (and III), which predicts the sub-optimal column
  out of sample, and with which the sub-optimal layouts are identified
  (``casadi_codesign.paper.calibration``, ``casadi_codesign.paper.identify``).
* **Controllers** at 200 Hz, zero-order hold, rotors clipped; RK4 at the same step.
  ``lqr``: the design's H2 gain (hover, circle, the step).  ``lqi``: the same weights
  plus integrators on x, y, z and yaw (``casadi_codesign.control.lqi_design_gain``),
  for the wind and added-mass experiments, where a constant disturbance would otherwise
  leave a layout-independent offset; the step is reported with both.
* **Statistics.**  Each configuration is flown with seeds ``0 … runs-1`` (independent
  noise and gust streams); the sub-optimal and optimal layouts see the same seeds, so
  the % improvement is a paired ratio of means, ``100 (1 - mean(opt)/mean(sub))``, with
  its standard error by the delta method from the per-seed values (stored in
  ``results.json``).  The step and added-mass experiments are noise-free, so their
  numbers are deterministic (standard error 0); the added mass is also flown with noise
  over the seeds to count divergences.
* **H2 vs H∞** (panel B, optimal layout): γ* by γ-iteration, with its closed form
  1/(κ√(4N)); H∞ gains at 1.01, 1.1 and 1.5 γ* with the LQR's weights, and one with
  position and attitude weights of its own; ten-minute hovers at the nominal noise.
  The paper gives neither weights nor γ: those claims are "not testable as specified".
* **Lags.**  The claims beyond the model rerun with a motor lag, a command delay and
  state-estimate noise (``casadi_codesign.simulation.ActuatorDynamics``).
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from casadi_codesign.paper import first_line, run  # noqa: E402
from casadi_codesign.paper import parse as _parse  # noqa: E402

__all__ = ["first_line", "main", "parse"]


def parse(argv=None):
    """The options (``--help`` lists them) with every budget of the run's setting filled in."""
    return _parse(argv, description=__doc__.split("\n")[0])


def main(argv=None) -> int:
    """Runs every experiment (:mod:`casadi_codesign.paper`) into ``--out``; 0 when the report is written."""
    run(parse(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
