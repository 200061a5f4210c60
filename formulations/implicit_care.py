r"""The doubling values of the CARE and Lyapunov equation as MX graphs, and their implicit first derivatives.

Written once for the generated NLPs of ``ipopt-closed-form`` (:mod:`.symbolic_nlp`,
:mod:`.closed_form_adjoint`) and ``ipopt-kkt`` (:mod:`.symbolic_kkt`).
:func:`doubling_core` solves the CARE (structure-preserving doubling) and the closed-loop
Lyapunov equation (Cayley + Smith series) of one layout's matrices;
:func:`front_with_jacobians` gives those matrices and their Jacobians in θ; and
:func:`care_direction` differentiates both equations in one direction θ_i by the
implicit-function theorem,

.. math:: A_f^T dX + dX A_f + dA^TX + X dA - X\,dG\,X = 0, \qquad
          A_f dS_2 + dS_2 A_f^T + dA_f S_2 + S_2 dA_f^T + dC = 0,

with :math:`dA_f = dA - dG X - G dX` and :math:`dG = (dB B^T + B dB^T)/r^2`, both solved by
the Smith series (:func:`smith_series`) with the Cayley factors already formed for
:math:`S_2`: linear series, no derivative taken through a doubling step.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from casadi_codesign.cost.codegen import symbolic as cg_sym
from casadi_codesign.cost.codegen.numbers import Numbers
from casadi_codesign.vehicle.rigid_body import NX

__all__ = ["CareDirection", "care_direction", "doubling_core", "front_with_jacobians", "smith_series"]


def smith_series(k, Mg, phis, W, gamma: float, transpose: bool):
    """``Y`` with ``Aᵀ Y + Y A + W = 0`` (``transpose=True``) or ``A Y + Y Aᵀ + W = 0``: Cayley + Smith.

    ``Mg = (A − γI)⁻¹`` and ``phis = [Φ, Φ², Φ⁴, …]`` (``Φ = I + 2γ Mg``) are given; the
    series is linear in ``W`` (symmetric).
    """
    if transpose:
        Y = 2 * gamma * k["sym_mtm"](Mg, k["mm"](W, Mg))
        for P in phis:
            Y = Y + k["sym_mtm"](P, k["mm"](Y, P))
    else:
        Y = 2 * gamma * k["sym_mmt"](k["mm"](Mg, W), Mg)
        for P in phis:
            Y = Y + k["sym_mmt"](k["mm"](P, Y), P)
    return Y


def doubling_core(k, A, G, Q, C, opts, gamma=None):
    """The doubling solves of the generated cost on one layout's matrices, as MX.

    The CARE solution ``X`` by structure-preserving doubling (residual ``care``), the
    closed loop ``Af``, the Cayley factor ``Mg`` and its squarings ``phis`` (the first
    ``ric_phis`` and ``lyap_phis`` of them; ``stability`` the norm of the Lyapunov count's),
    the Lyapunov solution ``S2`` by the Smith series (residual ``lyap``) and ``S2 X``.
    Returns ``(X, care, Af, Mg, phis, stability, ric_phis, lyap_phis, S2, lyap, S2X)``.
    ``gamma`` (optional, MX): the shift as a parameter of the graph instead of ``opts.shift``.
    """
    gamma = opts.shift if gamma is None else gamma
    eye = ca.DM.eye(NX)
    X, care = cg_sym.riccati_mx(k, A, G, Q, gamma, opts.riccati_iterations)
    Af = A - k["mm"](G, X)
    Mg = k["solve"](Af - gamma * eye, eye)
    phis = [eye + 2 * gamma * Mg]
    for _ in range(max(opts.riccati_iterations, opts.lyapunov_iterations)):
        phis.append(k["mm"](phis[-1], phis[-1]))
    stability = cg_sym.frobenius(phis[opts.lyapunov_iterations])
    ric_phis, lyap_phis = phis[: opts.riccati_iterations], phis[: opts.lyapunov_iterations]
    S2 = smith_series(k, Mg, lyap_phis, C, gamma, transpose=False)
    AS = k["mm"](Af, S2)
    lyap = cg_sym.frobenius(AS + AS.T + C) / (2 * cg_sym.frobenius(AS) + cg_sym.frobenius(C))
    S2X = k["mm"](S2, X)
    return X, care, Af, Mg, phis, stability, ric_phis, lyap_phis, S2, lyap, S2X


def front_with_jacobians(problem, parametric: bool = False) -> ca.Function:
    """θ → A, G, B, ū, C = B_d B_dᵀ, hover residual and the Jacobians of A, B, ū, C in θ (SX).

    The Jacobian of ``G = B Bᵀ / r²`` is formed from that of ``B`` by the caller (a third of
    the generated code otherwise).  ``parametric``: ``(θ, p)`` → the same, with the problem's
    numbers the parameters ``p`` (:mod:`casadi_codesign.cost.codegen.numbers`).
    """
    theta = ca.SX.sym("theta", problem.n_modules)
    numbers = Numbers.symbols() if parametric else None
    front = cg_sym.problem_sx(problem, numbers)
    inputs = [theta] if numbers is None else [theta, numbers.p]
    A, G, Bd, B, ubar, hover = front(*inputs)
    C = ca.mtimes(Bd, Bd.T)
    jacs = [ca.jacobian(ca.vec(z), theta) for z in (A, B, ubar, C)]
    return ca.Function("front_jac", inputs, [A, G, B, ubar, C, hover, *jacs])


@dataclass(frozen=True)
class CareDirection:
    """Implicit first derivatives in one direction θ_i (MX): model ``dA``, ``dB``, ``dG``, ``dC``; ``dX``, ``dAf``, ``dS2``."""

    dA: ca.MX
    dB: ca.MX
    dG: ca.MX
    dC: ca.MX
    dX: ca.MX
    dAf: ca.MX
    dS2: ca.MX


def care_direction(k, i: int, jacobians, B, G, X, S2, Mg, ric_phis, lyap_phis, gamma: float, r2: float):
    """:class:`CareDirection` of direction θ_i (module docstring).

    ``jacobians = (JA, JB, JC)`` of :func:`front_with_jacobians`; ``X``, ``S2``, ``Mg``,
    ``ric_phis``, ``lyap_phis`` from :func:`doubling_core` (shift ``gamma``); ``r2`` the
    squared input weight.
    """
    JA, JB, JC = jacobians
    m = B.shape[1]
    dA = ca.reshape(JA[:, i], NX, NX)
    dB = ca.reshape(JB[:, i], NX, m)
    dBBt = ca.mtimes(dB, B.T)
    dG = (dBBt + dBBt.T) / r2
    dC = ca.reshape(JC[:, i], NX, NX)
    dAtX = k["mtm"](dA, X)
    dR1 = dAtX + dAtX.T - k["sym_mtm"](X, k["mm"](dG, X))
    dX = smith_series(k, Mg, ric_phis, dR1, gamma, transpose=True)
    dAf = dA - k["mm"](dG, X) - k["mm"](G, dX)
    dAS = k["mm"](dAf, S2)
    dS2 = smith_series(k, Mg, lyap_phis, dAS + dAS.T + dC, gamma, transpose=False)
    return CareDirection(dA, dB, dG, dC, dX, dAf, dS2)
