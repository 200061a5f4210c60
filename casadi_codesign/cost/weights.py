"""The weights of the H2 output (paper Sec. II-C): :class:`Weights`."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError

__all__ = ["Weights"]


@dataclass(frozen=True)
class Weights:
    r"""Weights of the H2 output :math:`z = C x' + D u'` (paper Sec. II-C).

    Defaults are the paper's: :math:`C(1,1)=C(2,2)=0.5`, :math:`C(3,3)=10`,
    :math:`C(4,9)=50`, :math:`D = [0_{4N\times 4};\; I_{4N}]^T`.

    Attributes
    ----------
    position_xy : float
        Weight on horizontal position of ``O`` (1/m).
    position_z : float
        Weight on height (1/m).
    yaw : float
        Weight on yaw (1/rad).
    input : float
        Scale ``r`` of the input block, ``D = [0; r I]`` so ``R = DᵀD = r² I`` (1/N).
    state_output : tuple of tuples, optional
        Replace the state block of ``C`` with these rows (each 12 entries, state
        order of :mod:`casadi_codesign.vehicle.rigid_body`).  The four scalar weights are then ignored.
    """

    position_xy: float = 0.5
    position_z: float = 10.0
    yaw: float = 50.0
    input: float = 1.0
    state_output: tuple | None = None

    def __post_init__(self) -> None:
        for name in ("position_xy", "position_z", "yaw"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"Weights.{name} must be a non-negative number, got {v!r}")
        if not (isinstance(self.input, (int, float)) and math.isfinite(self.input) and self.input > 0):
            raise ParameterError(
                f"Weights.input must be positive (R = input² I must be invertible), got {self.input!r}"
            )
        if self.state_output is not None:
            rows = np.asarray(self.state_output, dtype=float)
            if rows.ndim != 2 or rows.shape[1] != 12 or not np.all(np.isfinite(rows)):
                raise ParameterError(f"Weights.state_output must be rows of 12 finite numbers; got shape {rows.shape}")
            object.__setattr__(self, "state_output", tuple(map(tuple, rows.tolist())))

    def state_block(self) -> np.ndarray:
        """State rows of ``C`` (p × 12)."""
        if self.state_output is not None:
            return np.asarray(self.state_output, dtype=float)
        C = np.zeros((4, 12))
        C[0, 0] = C[1, 1] = self.position_xy
        C[2, 2] = self.position_z
        C[3, 8] = self.yaw
        return C

    def C(self, n_inputs: int) -> np.ndarray:
        """Full ``C``, shape (p + 4N, 12)."""
        Cs = self.state_block()
        return np.vstack([Cs, np.zeros((n_inputs, 12))])

    def D(self, n_inputs: int) -> np.ndarray:
        """Full ``D``, shape (p + 4N, 4N)."""
        p = self.state_block().shape[0]
        return np.vstack([np.zeros((p, n_inputs)), self.input * np.eye(n_inputs)])
