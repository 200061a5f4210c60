r"""How the controller's commands reach the rotors: the actuation modes and their allocation.

The paper's controller commands every rotor (``"rotors"``, the default).  Its Sec. III
names an alternative for stock autopilots, "commanding a specific total thrust for each
quadcopter", and calls it strictly suboptimal.  The modes:

``"rotors"``
    the input is the rotor thrusts themselves, ``u ∈ R^{4N}``;
``"module-thrust"``
    the input is ``v = (T_1 … T_N, τ) ∈ R^{N+3}``: each module's collective thrust
    ``T_i`` (N) and one body torque ``τ`` (N·m, body axes) shared by all modules.  Module
    ``i``'s own mixer ``W_i`` realises ``T_i`` at its centre and its equal share ``τ/N``
    of the torque: what an assembly of stock autopilots fed thrust-and-torque set-points
    with a common torque command can do;
``"module-wrench"``
    the input is an independent ``(T_i, τ_i)`` per module, ``v ∈ R^{4N}``: an invertible
    mixer per module, so exactly as good as ``"rotors"`` (a check of the machinery);
``"module-collective"``
    the input is ``v = (T_1 … T_N, τ_z) ∈ R^{N+1}``: the collective thrusts and one shared
    yaw torque only; the modules' mixers make no roll or pitch torque about their centres,
    so the assembly rolls and pitches by differential module thrust alone (the literal
    "a total thrust for each quadcopter", with the yaw torque it needs to be controllable).

``"module-thrust"`` is **not** suboptimal in this model: with :math:`R = r^2 I` the optimal
rotor gain is :math:`K = M^T B_w^T S_1 / r^2` (``B = B_w M``, the thrusts enter only
through the wrench), the least-norm allocation of a body wrench, and
:math:`M^T z` gives rotor ``k`` of module ``i`` the thrust
:math:`(z_1 + z_2 c_{iy} - z_3 c_{ix}) + (z_2\,\delta y_k - z_3\,\delta x_k + z_4\kappa s_k)`:
a per-module collective part plus the same torque-mixer output in every module, which is
exactly what a collective thrust per module and a shared torque command realise (each
module's rotor offsets and spins sum to zero).  So ``"module-thrust"`` equals ``"rotors"``
(margin, J*, gain) at every layout; ``"module-collective"`` takes the roll/pitch share away
and is strictly worse.

In every mode the rotor thrusts are ``u = G(θ) v``.  Module ``i``'s mixer is the inverse
of the 4 × 4 map from its rotor thrusts to its collective thrust and its torque about its
own centre in body axes, rows ``1``, ``(r_j − c_i)_y``, ``−(r_j − c_i)_x``, ``κ s_j``
(rotor offsets ``r_j − c_i``, yaw drag ``κ``, spins ``s_j``; the same rows as the
assembly's wrench map :attr:`.RigidBodyModel.wrench_map` about ``O``), so
``G_i = W_i`` for ``"module-wrench"`` and ``G = [blockdiag(W_i e_1) | (W_i [0; I_3]/N)_i]``
for ``"module-thrust"``.

The LQR is designed on ``B G`` with the same ``C`` and the same rotor-effort weight,
:math:`R_v = G^T R G` (both modes pay for the same rotor thrusts), giving
:math:`K_u = G K_v`; the rotor covariance is :math:`G \Sigma_v G^T` and the margin is
taken over the same 8N facets of the rotor thrusts.  The hover thrust is the least-norm
rotor thrust the allocation can command: :math:`\bar u = G\bar v` with
:math:`\bar v = \arg\min \|G v\|` subject to :math:`M G v = b`.

With :math:`R = r^2 I` (:class:`~casadi_codesign.cost.weights.Weights`) all of this is
the ``"rotors"`` pipeline with :math:`M` and :math:`B` replaced by :math:`M P` and
:math:`B P`, :math:`P = G (G^T G)^{-1} G^T` the orthogonal projector onto the rotor
thrusts the allocation can command: :math:`K_u = R^{-1}(BP)^T S_1`,
:math:`(BP)R^{-1}(BP)^T = B_v R_v^{-1} B_v^T`, and the least-norm hover thrust of
:math:`MP` lies in the range of :math:`P`.  That is how the symbolic model carries the
mode (:meth:`.RigidBodyModel.wrench_map`, ``linearization`` and every expression the
generated code is built from are the *commanded* ones), while the scipy pipeline
(:meth:`.Problem.evaluate`) solves the Riccati equation in ``v`` itself: two ways to one
number, compared wherever a generated backend runs.  :func:`project` forms ``X P``
without the ``4N × 4N`` matrix ``P``: per module for ``"module-wrench"``, as a per-module
collective part plus one shared 3 × 3 (1 × 1) solve for ``"module-thrust"``
(``"module-collective"``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import ParameterError

__all__ = ["ACTUATIONS", "DEFAULT_ACTUATION", "check_actuation", "command_names", "Allocation"]

#: Actuation modes (module docstring).
ACTUATIONS = ("rotors", "module-thrust", "module-wrench", "module-collective")
DEFAULT_ACTUATION = "rotors"
#: The shared torque axes of the modes with a collective thrust per module.
_SHARED = {"module-thrust": ("x", "y", "z"), "module-collective": ("z",)}


def check_actuation(actuation) -> str:
    """``actuation`` if it is one of :data:`ACTUATIONS`, else :class:`ParameterError` naming them."""
    if actuation not in ACTUATIONS:
        raise ParameterError(
            f"actuation must be one of {', '.join(ACTUATIONS)}, got {actuation!r}: rotors = every rotor "
            "commanded (the paper's controller), module-thrust = a collective thrust per module and one "
            "shared body torque (stock autopilots), module-wrench = thrust and torque per module, "
            "module-collective = collective thrusts and a shared yaw torque only"
        )
    return actuation


def command_names(actuation: str, n_modules: int) -> list[str]:
    """Names (with units) of the controller's commands ``v`` in order."""
    if actuation == "rotors":
        return [f"module {i + 1} rotor {j + 1} thrust [N]" for i in range(n_modules) for j in range(4)]
    if actuation in _SHARED:
        return [f"module {i + 1} thrust [N]" for i in range(n_modules)] + [
            f"torque {a} [N m]" for a in _SHARED[actuation]
        ]
    return [
        name
        for i in range(n_modules)
        for name in (f"module {i + 1} thrust [N]", *(f"module {i + 1} torque {a} [N m]" for a in ("x", "y", "z")))
    ]


class Allocation:
    """The allocation ``G(θ)`` of one layout (CasADi ``SX``) and the product ``X P`` (module docstring).

    Parameters
    ----------
    actuation : str
        ``"module-thrust"``, ``"module-wrench"`` or ``"module-collective"`` (``"rotors"`` has no allocation).
    offsets : list of (SX, SX) lists
        Per module, its four rotors' plan offsets ``(dx, dy)`` from the module centre, body axes (m).
    yaw_drag : SX or float
        ``κ`` (m).
    spins : sequence of 4 ints
        Rotor spin signs of one module.
    """

    def __init__(self, actuation: str, offsets, yaw_drag, spins):
        if check_actuation(actuation) == "rotors":
            raise ParameterError("the rotors actuation has no allocation: u is the command itself")
        self.actuation = actuation
        n = len(offsets)
        self.n_modules = n
        mixers = []
        for rotor_offsets in offsets:
            local = ca.vertcat(
                ca.SX.ones(1, 4),
                ca.horzcat(*[dy for _, dy in rotor_offsets]),
                ca.horzcat(*[-dx for dx, _ in rotor_offsets]),
                yaw_drag * ca.SX(np.asarray(spins, dtype=float)).T,
            )
            mixers.append(ca.inv(local))  # W_i: (T_i, τ_i about its centre) -> its 4 rotor thrusts
        self.mixers = mixers
        if actuation == "module-wrench":
            self.blocks = mixers
            self.G = ca.diagcat(*mixers)
            self._block_projectors = [ca.mtimes([W, ca.inv(ca.mtimes(W.T, W)), W.T]) for W in mixers]
        else:
            axes = [1 + "xyz".index(a) for a in _SHARED[actuation]]
            collective = [W[:, 0] for W in mixers]
            shares = [ca.horzcat(*[W[:, a] for a in axes]) / n for W in mixers]
            self.G = ca.horzcat(ca.diagcat(*collective), ca.vertcat(*shares))
            self._collective = [c / ca.dot(c, c) for c in collective]
            self._collective_raw = collective
            # The shared torque columns less their collective part, module by module.
            self._perp = [
                S - ca.mtimes(c, ca.mtimes(cn.T, S)) for S, c, cn in zip(shares, collective, self._collective)
            ]
            k = len(axes)
            Z = sum((ca.mtimes(S.T, S) for S in self._perp), ca.SX.zeros(k, k))
            self._Z_inv = ca.inv(Z)

    @property
    def n_commands(self) -> int:
        return int(self.G.shape[1])

    def project(self, X):
        """``X P`` for ``X`` with 4N columns (``P``: the projector onto the range of ``G``)."""
        n = self.n_modules
        parts = [X[:, 4 * i : 4 * i + 4] for i in range(n)]
        if self.actuation == "module-wrench":
            return ca.horzcat(*[ca.mtimes(Xi, Pi) for Xi, Pi in zip(parts, self._block_projectors)])
        k = self._Z_inv.shape[0]
        XS = sum((ca.mtimes(Xi, S) for Xi, S in zip(parts, self._perp)), ca.SX.zeros(X.shape[0], k))
        XSZ = ca.mtimes(XS, self._Z_inv)
        cols = []
        for Xi, c, cn, S in zip(parts, self._collective_raw, self._collective, self._perp):
            cols.append(ca.mtimes(ca.mtimes(Xi, c), cn.T) + ca.mtimes(XSZ, S.T))
        return ca.horzcat(*cols)
