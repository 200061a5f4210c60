"""CasADi Callbacks of the pipeline: ``CostCallback`` (θ -> margin, J*) and their error-forwarding base."""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .. import interrupts
from ..errors import CodesignError
from .backends import get_backend

if TYPE_CHECKING:  # pragma: no cover
    from .problem import Problem

__all__ = ["ErrorForwardingCallback", "CostCallback"]


class ErrorForwardingCallback(ca.Callback):
    """A ``casadi.Callback`` whose calls re-raise the package error kept in ``last_error``.

    CasADi turns an exception raised inside ``eval`` into a generic ``RuntimeError``;
    subclasses store the package error in :attr:`last_error` before raising, and
    :meth:`__call__` re-raises it with its own type.
    """

    last_error: CodesignError | None = None

    def __call__(self, *args, **kwargs):
        self.last_error = None
        try:
            return super().__call__(*args, **kwargs)
        except RuntimeError:
            interrupts.check()  # Ctrl-C inside eval arrives as a RuntimeError
            if self.last_error is not None:
                raise self.last_error from None
            raise


class CostCallback(ErrorForwardingCallback):
    """The numeric pipeline as a CasADi function ``theta (N×1) -> (margin, J*)``.

    Formulations call it through CasADi (``cb(theta)`` or inside an ``MX`` graph).
    Package errors raised inside are kept in :attr:`last_error`; :meth:`__call__`
    re-raises them with their own type instead of CasADi's generic ``RuntimeError``.

    Attributes
    ----------
    n_evaluations : int
        Number of pipeline evaluations so far.
    """

    def __init__(self, problem: Problem, backend: str = "python", name: str = "codesign_cost", opts=None):
        ca.Callback.__init__(self)
        get_backend(backend)
        self.problem = problem
        self.backend = backend
        self.n_evaluations = 0
        self.last_error: CodesignError | None = None
        self.construct(name, dict(opts or {}))

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 2

    def get_name_in(self, i):
        return "theta"

    def get_name_out(self, i):
        return ("margin", "h2_cost")[i]

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.problem.n_modules, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, 1)

    def eval(self, arg):
        interrupts.check()  # after a stop signal every evaluation fails, so IPOPT stops too
        self.n_evaluations += 1
        theta = np.asarray(arg[0]).ravel()
        try:
            margin, h2 = self.problem.cost(theta, self.backend, wrap=True)
        except CodesignError as exc:
            self.last_error = exc
            raise
        return [margin, h2]
