#!/usr/bin/env python3
"""The paper's flight experiments in silico (Bosio et al., Sec. IV), claim by claim.

Writes to ``--out`` (default ``./paper-results``): ``report.md`` (opening with the
findings table: every claim the paper makes about its experiments, the paper's
statement, the value predicted by the linear model's covariance S2 where it applies,
the simulated value with its standard error across independent seeds, and a verdict),
one CSV per table, PNG figures and ``results.json`` (``findings``, ``sensitivity``,
``layouts`` and every table).  The default run takes about a quarter of an hour on two cores
(see the timings at the top of ``report.md``); ``--quick`` about two minutes, and its
numbers are not for comparison.

Choices (see ``report.md`` for the numbers):

* **Disturbance model.**  Both readings of the paper's ``B_d``: ``physical`` (a force
  and a torque at O, through the mass and the inertia J(θ): the paper's definition of
  d and its "B_d depends on θ through the inertia") is the main one; ``unit`` (unit
  accelerations, the paper's literal ``B_d(4,1) = … = 1``) is reported beside it.
  Each reading has its own optimal layouts.
* **Layouts.**  Optimal: ``formulations.solve(problem, "nelder-mead", starts, seed)``.
  Sub-optimal (the paper's layout figure is empty, so these are rules, not fits):
  every sub-optimal layout is buildable (rotor keep-out and spacing, where the package
  checks them).  Panel A: of the two symmetric candidates "modules at the corners" and
  "modules at the edge midpoints", the one with the smaller margin (the other is the
  optimum or next to it).  Panel B, the paper's "symmetric layout": the buildable
  layout mirror-symmetric about the notch axis (one module on the axis, at 90° or 270°,
  the other two at ± 60°…175° from it, 5° steps) with the largest margin, i.e. the
  best a designer restricted to symmetric layouts could do.  Panel C: the buildable
  evenly spaced layout whose first angle is closest to 45°.  The sensitivity section
  shows how the predicted improvements change with these choices.
* **Noise.**  White noise ``W = s I`` at the package's nominal intensity for the
  reading (``casadi_codesign.simulation.NOMINAL_INTENSITY``); not fitted to the paper's
  RMSE.  Predicted % improvements are ratios of S2 entries, independent of ``s``.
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
* **H2 vs H∞** (panel B, optimal layout): γ* by γ-iteration, H∞ gains at 1.01, 1.1 and
  1.5 γ*; ten-minute hovers at the nominal noise, several seeds.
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
