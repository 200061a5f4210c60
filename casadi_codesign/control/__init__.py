"""Controllers of the linearised assembly: LQR with its Lyapunov covariance, and H∞ state feedback.

:mod:`.lqr` solves the control Riccati equation (``K*``, ``S1``) and the closed-loop
Lyapunov equation (``S2``), each result carrying its residual, and the LQR with
integral action (``lqi``); :mod:`.hinf` the H∞
Riccati equation used as the robust baseline of the paper's experiments.
"""

from .hinf import HinfSolution, hinf_design_gain, hinf_norm, hinf_riccati, hinf_state_feedback
from .lqr import (
    INTEGRAL_WEIGHT,
    INTEGRATED_STATES,
    CovarianceSolution,
    LQISolution,
    LQRSolution,
    closed_loop_covariance,
    controllability_defect,
    lqi,
    lqi_design_gain,
    lqr,
)

__all__ = [
    "INTEGRAL_WEIGHT",
    "INTEGRATED_STATES",
    "CovarianceSolution",
    "HinfSolution",
    "LQISolution",
    "LQRSolution",
    "closed_loop_covariance",
    "controllability_defect",
    "hinf_design_gain",
    "hinf_norm",
    "hinf_riccati",
    "hinf_state_feedback",
    "lqi",
    "lqi_design_gain",
    "lqr",
]
