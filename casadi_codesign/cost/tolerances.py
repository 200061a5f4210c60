"""Tolerances of the cost pipeline's checks, shared by every backend and formulation."""

__all__ = ["HOVER_TOLERANCE", "SPACING_TOLERANCE"]

#: Largest accepted relative residual ‖M(θ)ū − b(θ)‖ / ‖b(θ)‖ of the hover thrust (dimensionless;
#: both the scipy and the generated pipeline check it).
HOVER_TOLERANCE = 1e-8

#: Largest summed module overlap ``Problem.spacing_violation`` accepted as "no overlap", m.
SPACING_TOLERANCE = 1e-6
