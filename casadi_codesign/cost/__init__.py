"""The cost of a layout: the problem, its evaluation, the saturation margin and the cost backends.

:mod:`.problem` holds :class:`Weights`, :class:`Problem` (payload, modules, weights,
disturbance model) and :class:`Evaluation` (every intermediate of one pass θ → margin,
J*); :mod:`.margin` the closed-form and QP saturation margins; :mod:`.backends` the
:class:`CostBackend` protocol and the one registry of backends; :mod:`.callbacks` the
CasADi Callbacks formulations call; :mod:`.derivatives` exact sensitivities of the
margin; :mod:`.design` the result type of a formulation; :mod:`.codegen` the generated
cost (symbolic maths, build cache, runtime), loaded only when a generated backend is
used; :mod:`.benchmark` the timing of the backends against each other.
"""

from .backends import COST_BACKENDS, DEFAULT_BACKEND, CostBackend, backend_names, get_backend, register_backend
from .callbacks import CostCallback, ErrorForwardingCallback
from .design import Design, StartResult, buildable_status
from .margin import SIGMA_FLOOR, MarginResult, closed_form_margin, input_covariance_factor, qp_margin
from .problem import Evaluation, Problem, Weights, canonical_theta
from .tolerances import HOVER_TOLERANCE, SPACING_TOLERANCE

__all__ = [
    "COST_BACKENDS",
    "DEFAULT_BACKEND",
    "HOVER_TOLERANCE",
    "SIGMA_FLOOR",
    "SPACING_TOLERANCE",
    "CostBackend",
    "CostCallback",
    "Design",
    "ErrorForwardingCallback",
    "Evaluation",
    "MarginResult",
    "Problem",
    "StartResult",
    "Weights",
    "backend_names",
    "buildable_status",
    "canonical_theta",
    "closed_form_margin",
    "get_backend",
    "input_covariance_factor",
    "qp_margin",
    "register_backend",
]
