r"""A code-generatable cost: the whole map θ → (margin, J*, residuals[, gradient]) in CasADi.

The scipy pipeline (:meth:`.Problem.evaluate`) cannot be turned into C: the Riccati
and Lyapunov solvers are LAPACK Schur methods.  This module writes the same map with
CasADi operations only (products, sums, divisions, square roots, ``fmin``), so that
``casadi.CodeGenerator`` emits plain C for it, which is compiled into a shared library,
cached by a hash of the problem's shape and loaded back (staged like acados: make
consistent → generate → write metadata → compile → load).  The problem's numbers (masses,
inertias, thrust limits, weights, the doubling shift: :mod:`.numbers`) are the function's
second input ``p``, so one library serves every problem of a shape.

Structure that is exploited
---------------------------
With :math:`R = D^TD = r^2 I` the Riccati equation sees :math:`B(\theta)` only through
:math:`G = B R^{-1} B^T` (12×12, rank ≤ 4), so the Riccati and Lyapunov solves are the
same size for every N.  After them, per rotor ``k`` (column :math:`b_k` of ``B``)

.. math:: \sigma_k^2 = \Sigma_u[k,k] = b_k^T\,(S_1 S_2 S_1)\,b_k / r^4, \qquad
          J^* = \mathrm{tr}(B_d^T S_1 B_d),

and the margin is the closed form :math:`\min_k \min(\bar u_k - u_l, u_h - \bar u_k)/\sigma_k`
(see :mod:`casadi_codesign.cost.margin`), a minimum over 8N terms.  Only the hover thrust
:math:`\bar u = M^T (M M^T)^{-1} b` (a 4×4 solve), ``B`` and the 8N distances grow with N.

Riccati: structure-preserving doubling (SDA)
--------------------------------------------
For :math:`A^TX + XA - XGX + Q = 0` and a shift :math:`\gamma > 0`, with
:math:`A_\gamma = A - \gamma I` and :math:`W = A_\gamma^T + Q A_\gamma^{-1} G`
(Chu, Fan & Lin, *Linear Algebra Appl.* 396, 2005):

.. math:: E_0 = I + 2\gamma W^{-T},\quad G_0 = 2\gamma A_\gamma^{-1} G W^{-1},\quad
          H_0 = 2\gamma W^{-1} Q A_\gamma^{-1},

.. math:: E_{k+1} = E_k (I + G_kH_k)^{-1} E_k,\quad
          G_{k+1} = G_k + E_k (I + G_kH_k)^{-1} G_k E_k^T,\quad
          H_{k+1} = H_k + E_k^T H_k (I + G_kH_k)^{-1} E_k,

and :math:`H_k \to S_1` with error :math:`O(\rho^{2^{k+1}})`, where
:math:`\rho = \max_\lambda |(\lambda+\gamma)/(\lambda-\gamma)| < 1` over the closed-loop
eigenvalues.  Every step inverts one 12×12 matrix with eigenvalues ≥ 1
(:math:`G_k, H_k \succeq 0`), by Gaussian elimination written out in CasADi operations.

Lyapunov: Cayley transform and Smith doubling
---------------------------------------------
:math:`A_f S_2 + S_2 A_f^T + C = 0` (:math:`C = B_d B_d^T`, :math:`A_f = A - G S_1`) is,
with :math:`M_\gamma = (A_f - \gamma I)^{-1}`, the Stein equation
:math:`S_2 = \Phi S_2 \Phi^T + \Psi`, :math:`\Phi = I + 2\gamma M_\gamma`,
:math:`\Psi = 2\gamma M_\gamma C M_\gamma^T`, solved by
:math:`Y_{k+1} = Y_k + \Phi_k Y_k \Phi_k^T`, :math:`\Phi_{k+1} = \Phi_k^2`.  The
spectral radius of :math:`\Phi` is the same ρ.  :math:`\|\Phi_k\|_F \to 0` if and only if
:math:`A_f` is Hurwitz, so its final value is returned as a stability certificate.

Choices
-------
The iteration counts are fixed when the function is built (they are part of the cache
key); ``γ`` is an entry of ``p``, chosen for each problem when it is resolved
(:meth:`CodegenOptions.resolve`), so problems of one shape share the library: by default γ is the geometric mean of the smallest and largest
closed-loop eigenvalue magnitudes at the evenly spaced reference layout (computed with
scipy), and the iteration count is the least ``k`` (at least 3) with
:math:`\bar\rho^{\,2^{k+1}} \le 10^{-12}` for :math:`\bar\rho = \rho_\text{ref} +
(1-\rho_\text{ref})/3`, a safety margin for layouts whose closed loop is slower than the
reference (``panel-a``: γ ≈ 2.2 /s, ρ ≈ 0.67, 6 iterations each).

Never a silent wrong number
---------------------------
The function outputs the relative CARE and Lyapunov residuals (same definitions as
:mod:`casadi_codesign.control.lqr`), the stability certificate and the hover residual.
:class:`CompiledCost` checks them on every call; a layout whose residuals exceed
:attr:`CodegenOptions.tolerance` (or are not finite) is re-evaluated on the scipy path
(``"python"`` backend), which either returns the right number or raises the package
error (uncontrollable layout, hover impossible).  Such fallbacks are counted in
:attr:`CompiledCost.fallbacks` and warned about once.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from ...errors import CodesignError, ParameterError
from ...vehicle.rigid_body import NX, RigidBodyModel
from ..margin import SIGMA_FLOOR
from .formats import CODEGEN_FORMAT
from .numbers import N_NUMBERS, Numbers, graph_numbers, number_vector

__all__ = [
    "CODEGEN_FORMAT",
    "SCALAR_OUTPUTS",
    "CodegenOptions",
    "CostFunctions",
    "build_cost_functions",
    "frobenius",
    "kernels",
    "problem_sx",
    "riccati_mx",
    "solve_sx",
    "symmetrized",
    "wrench_front_sx",
]

#: Names of the scalar outputs of the cost function, in order.
SCALAR_OUTPUTS = (
    "margin",
    "h2_cost",
    "care_residual",
    "lyapunov_residual",
    "stability_defect",
    "hover_residual",
)
N_COST_OUTPUTS = len(SCALAR_OUTPUTS) + 3
N_GRAD_OUTPUTS = 8


# --------------------------------------------------------------------------- options
def default_compiler_flags() -> tuple:
    import platform

    return ("-O3", "-march=native") if platform.machine().lower() in ("x86_64", "amd64") else ("-O3",)


@dataclass(frozen=True)
class CodegenOptions:
    """How the code-generatable cost is built and compiled.

    Attributes
    ----------
    shift : float or None
        Cayley shift γ (1/s) of the doubling iterations; ``None``: from the reference
        layout (module docstring).
    riccati_iterations : int or None
        Number of SDA steps; ``None``: from the reference layout.
    lyapunov_iterations : int or None
        Number of Smith doubling steps; ``None``: same rule as the Riccati.
    gradient : bool
        Also build ``<name>_grad``: θ → margin, J*, ∂margin/∂θ, ∂J*/∂θ (reverse-mode AD
        through the iterations; the margin gradient is that of the active term of the min).
    tolerance : float
        Largest accepted relative CARE / Lyapunov residual (and √tolerance for the
        stability defect, whose square bounds the Smith truncation error); above it, or
        not finite, the layout is re-evaluated on the scipy path.
    compiler_flags : tuple of str
        Flags passed to the C compiler besides ``-shared -fPIC``; default ``-O3`` and, on
        x86-64, ``-march=native`` (about 25 % faster here through fused multiply-adds;
        the library is cached per machine).  Tests use ``("-O0",)`` to compile quickly.
    name : str
        Name of the generated C function (and file stem).
    """

    shift: float | None = None
    riccati_iterations: int | None = None
    lyapunov_iterations: int | None = None
    gradient: bool = False
    tolerance: float = 1e-9
    compiler_flags: tuple = field(default_factory=lambda: default_compiler_flags())
    name: str = "codesign_cost"

    def __post_init__(self) -> None:
        if self.shift is not None and not (
            isinstance(self.shift, (int, float)) and math.isfinite(self.shift) and self.shift > 0
        ):
            raise ParameterError(f"CodegenOptions.shift must be a positive number (1/s) or None, got {self.shift!r}")
        for key in ("riccati_iterations", "lyapunov_iterations"):
            v = getattr(self, key)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 40):
                raise ParameterError(f"CodegenOptions.{key} must be an integer in 1..40 or None, got {v!r}")
        if not (isinstance(self.tolerance, (int, float)) and 0 < self.tolerance < 1):
            raise ParameterError(f"CodegenOptions.tolerance must be in (0, 1), got {self.tolerance!r}")
        flags = tuple(self.compiler_flags)
        if not all(isinstance(f, str) for f in flags):
            raise ParameterError(f"CodegenOptions.compiler_flags must be strings, got {self.compiler_flags!r}")
        object.__setattr__(self, "compiler_flags", flags)
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise ParameterError(f"CodegenOptions.name must be a C identifier, got {self.name!r}")

    @property
    def resolved(self) -> bool:
        return None not in (self.shift, self.riccati_iterations, self.lyapunov_iterations)

    def resolve(self, problem) -> CodegenOptions:
        """Fill ``None`` fields from the reference layout of ``problem`` (module docstring)."""
        if self.resolved:
            return self
        gamma, rho = _reference_shift(problem, self.shift)
        rho_bar = rho + (1.0 - rho) / 3.0
        k = max(3, math.ceil(math.log2(math.log(1e-12) / math.log(rho_bar))) - 1)
        return replace(
            self,
            shift=float(gamma),
            riccati_iterations=self.riccati_iterations or min(k, 40),
            lyapunov_iterations=self.lyapunov_iterations or min(k, 40),
        )


def _reference_shift(problem, shift: float | None) -> tuple[float, float]:
    """``(γ, ρ)`` from the closed loop at the evenly spaced layout (scipy pipeline)."""
    try:
        ev = problem.evaluate(problem.evenly_spaced(), backend="python")
        lam = ev.lqr.closed_loop_eigenvalues
    except CodesignError:
        # No usable reference: a moderate default; the residual checks guard the result.
        g = shift or 2.0
        return g, 0.9
    mags = np.abs(lam)
    g = shift or float(np.sqrt(mags.min() * mags.max()))
    rho = float(np.max(np.abs((lam + g) / (lam - g))))
    return g, min(rho, 0.99)


# --------------------------------------------------------------------------- SX kernels
def solve_sx(M: ca.SX, R: ca.SX) -> ca.SX:
    """``M⁻¹ R`` by Gaussian elimination without pivoting, written out in SX.

    Used on ``I + G H`` (eigenvalues ≥ 1) and shifted stable matrices; a failure shows
    up in the residual outputs, never silently.
    """
    n = M.shape[0]
    a = [[M[i, j] for j in range(n)] for i in range(n)]
    b = [[R[i, j] for j in range(R.shape[1])] for i in range(n)]
    m = R.shape[1]
    for k in range(n):
        inv_p = 1.0 / a[k][k]
        for i in range(k + 1, n):
            f = a[i][k] * inv_p
            for j in range(k + 1, n):
                a[i][j] = a[i][j] - f * a[k][j]
            for j in range(m):
                b[i][j] = b[i][j] - f * b[k][j]
    x = [[None] * m for _ in range(n)]
    for i in reversed(range(n)):
        inv_d = 1.0 / a[i][i]
        for j in range(m):
            s = b[i][j]
            for c in range(i + 1, n):
                s = s - a[i][c] * x[c][j]
            x[i][j] = s * inv_d
    return ca.vertcat(*[ca.horzcat(*row) for row in x])


def symmetrized(X):
    """``(X + Xᵀ) / 2``."""
    return 0.5 * (X + X.T)


def frobenius(X):
    """Frobenius norm of ``X``."""
    return ca.sqrt(ca.sumsqr(X))


def kernels() -> dict[str, ca.Function]:
    """Small fixed-size (12-state) SX kernels called many times by the top-level MX graph.

    Keeping each kernel small keeps the generated C compact (it is emitted once and
    called in a loop-free sequence), fast to compile, and cache-resident when run.
    """
    n = NX
    a = ca.SX.sym("a", n, n)
    b = ca.SX.sym("b", n, n)
    b2 = ca.SX.sym("b", n, 2 * n)

    def upper_mirrored(L, R):
        # L @ R when the product is symmetric in exact arithmetic: only i <= j is computed.
        out = ca.SX(n, n)
        for i in range(n):
            for j in range(i, n):
                v = ca.dot(L[i, :].T, R[:, j])
                out[i, j] = v
                out[j, i] = v
        return out

    return {
        "mm": ca.Function("k_mm", [a, b], [ca.mtimes(a, b)]),
        "mtm": ca.Function("k_mtm", [a, b], [ca.mtimes(a.T, b)]),
        "sym_mmt": ca.Function("k_sym_mmt", [a, b], [upper_mirrored(a, b.T)]),
        "sym_mtm": ca.Function("k_sym_mtm", [a, b], [upper_mirrored(a.T, b)]),
        "solve": ca.Function("k_solve", [a, b], [solve_sx(a, b)]),
        "solve2": ca.Function("k_solve2", [a, b2], [solve_sx(a, b2)]),
    }


def riccati_mx(k, A, G, Q, gamma: float, iterations: int):
    """SDA (module docstring): returns the Riccati solution X and the relative CARE residual."""
    n = NX
    eye = ca.DM.eye(n)
    Ag = A - gamma * eye
    AgiG = k["solve"](Ag, G)
    W = Ag.T + k["mm"](Q, AgiG)
    Wi = k["solve"](W, eye)
    AgiT_Q = k["solve"](Ag.T, Q)  # A_γ^{-T} Q, so Q A_γ^{-1} = (A_γ^{-T} Q)^T
    E = eye + 2 * gamma * Wi.T
    Gk = symmetrized(2 * gamma * k["mm"](AgiG, Wi))
    Hk = symmetrized(2 * gamma * k["mtm"](Wi.T, AgiT_Q.T))
    for _ in range(iterations):
        T = k["solve2"](eye + k["mm"](Gk, Hk), ca.horzcat(E, Gk))
        TE, TG = T[:, :n], T[:, n:]
        E, Gk, Hk = k["mm"](E, TE), Gk + k["sym_mmt"](k["mm"](E, TG), E), Hk + k["sym_mtm"](E, k["mm"](Hk, TE))
    X = Hk
    AtX = k["mtm"](A, X)
    XGX = k["sym_mtm"](X, k["mm"](G, X))
    care = frobenius(AtX + AtX.T - XGX + Q) / (2 * frobenius(AtX) + frobenius(XGX) + frobenius(Q))
    return X, care


def _lyapunov_mx(k, Af, C, gamma: float, iterations: int):
    """Cayley + Smith doubling (module docstring): S2, relative residual, stability defect."""
    eye = ca.DM.eye(NX)
    Mg = k["solve"](Af - gamma * eye, eye)
    Phi = eye + 2 * gamma * Mg
    Y = 2 * gamma * k["sym_mmt"](k["mm"](Mg, C), Mg)
    for _ in range(iterations):
        Phi, Y = k["mm"](Phi, Phi), Y + k["sym_mmt"](k["mm"](Phi, Y), Phi)
    AS = k["mm"](Af, Y)
    lyap = frobenius(AS + AS.T + C) / (2 * frobenius(AS) + frobenius(C))
    return Y, lyap, frobenius(Phi)


def problem_sx(problem, numbers=None) -> ca.Function:
    """θ → (A, G, Bd, B, ū, hover residual): the N-dependent front of the pipeline (SX).

    With ``numbers`` (SX :class:`.numbers.Numbers`): ``(θ, p)`` → the same, the problem's
    numbers the parameters ``p`` instead of its values.
    """
    model = problem.model
    if numbers is None:
        theta, u, ex = model.symbols["theta"], model.symbols["u"], model.expressions
    else:
        ex = model.numbers_parametric(numbers.model)["written"]
        theta, u = ex["theta"], ex["u"]
    M, b = ex["M"], ex["b"]
    ubar = ca.mtimes(M.T, ca.solve(ca.mtimes(M, M.T), b))
    hover = frobenius(ca.mtimes(M, ubar) - b) / frobenius(b)
    A = ca.substitute(ex["A"], u, ubar)
    B = ca.substitute(ex["B"], u, ubar)
    Bd = ca.substitute(ex["Bd"], u, ubar)
    r2 = (problem.weights.input if numbers is None else numbers.r) ** 2
    G = symmetrized(ca.mtimes(B, B.T) / r2)
    names = ["A", "G", "Bd", "B", "ubar", "hover"]
    if numbers is None:
        return ca.Function("front", [theta], [A, G, Bd, B, ubar, hover], ["theta"], names)
    return ca.Function("front", [theta, numbers.p], [A, G, Bd, B, ubar, hover], ["theta", "p"], names)


def wrench_front_sx(problem, compact: bool = True, numbers=None) -> ca.Function | None:
    r"""θ → (A, G, B_d, B_w, M, ū, hover residual) through the 12×4 wrench Jacobian (size O(N)).

    The rotor thrusts enter the dynamics only through the wrench :math:`w = M(\theta) u`
    (:mod:`casadi_codesign.vehicle.rigid_body`), so :math:`B = B_w M` with
    :math:`B_w = \partial \dot x/\partial w` (12×4), and :math:`A`, :math:`B_d` at
    hover depend on ``ū`` only through :math:`M\bar u = b`.  Both are read off the
    first module: with its 4×4 mixer :math:`M_1` (invertible and of the same
    determinant at every angle: a translation and a turn of one X quad),
    :math:`u^* = [M_1^{-1} b; 0]` has the hover wrench, :math:`B_w = B(u^*)_{:,1..4}
    M_1^{-1}`, and :math:`G = B_w (M M^T) B_w^T / r^2`.  Nothing of size 12 × 4N is
    formed, so the function grows like the 4N columns of ``M`` and ``ū``
    (:func:`problem_sx` writes ``B`` out, 6 × 4N nonzeros feeding a 12 × 12 × 4N
    product, and was most of the generated C at N = 64).

    ``compact`` (default): the pose of each module (its reach and rod direction, a test
    against every piece of the mount's curve, :mod:`casadi_codesign.vehicle.mount`) is one
    SX kernel mapped over the modules (a loop
    in the generated C) and enters the front as an input, instead of being written out
    N times; on many-edged outlines it was most of the front (24-gon at N = 64: 55,103
    SX instructions written out, 16,553 with the kernel) and what made the C slow to
    compile.  The result is then an MX function calling the kernel map and the SX core
    ``front_wrench_core`` (θ, reach, rod_yaw); with ``compact=False``, one SX function of θ.

    With ``numbers`` (SX :class:`.numbers.Numbers`) every function takes the problem's
    numbers as a last input ``p`` instead of their values (the pose kernel, geometry
    only, does not).

    ``None`` when the model does not have this structure (checked numerically against
    :func:`problem_sx` at two layouts, relative 1e-9, at the problem's own numbers) or
    the mixer is singular; the caller then uses :func:`problem_sx`.
    """
    model = problem.model
    if numbers is not None:
        ex = model.numbers_parametric(numbers.model)["reach" if compact else "written"]
        theta, u = ex["theta"], ex["u"]
        reach, rod_yaw = (ex["reach"], ex["rod_yaw"]) if compact else (None, None)
    elif compact:
        ex = model.reach_parametric()
        theta, reach, rod_yaw, u = ex["theta"], ex["reach"], ex["rod_yaw"], ex["u"]
    else:
        theta, reach, rod_yaw, u, ex = model.symbols["theta"], None, None, model.symbols["u"], model.expressions
    M, b = ex["M"], ex["b"]
    n_u = problem.n_inputs
    M1 = M[:, :4]
    M1_inv = ca.inv(M1)
    u_star = ca.vertcat(ca.mtimes(M1_inv, b), ca.SX.zeros(n_u - 4))
    A = ca.substitute(ex["A"], u, u_star)
    Bd = ca.substitute(ex["Bd"], u, u_star)
    Bw = ca.mtimes(ca.substitute(ex["B"][:, :4], u, u_star), M1_inv)
    MMt = symmetrized(ca.mtimes(M, M.T))
    ubar = ca.mtimes(M.T, ca.solve(MMt, b))
    hover = frobenius(ca.mtimes(M, ubar) - b) / frobenius(b)
    r2 = (problem.weights.input if numbers is None else numbers.r) ** 2
    G = symmetrized(ca.mtimes([Bw, MMt, Bw.T]) / r2)
    names = ["A", "G", "Bd", "Bw", "M", "ubar", "hover"]
    outputs = [A, G, Bd, Bw, ca.densify(M), ubar, hover]
    extra, extra_names = ([], []) if numbers is None else ([numbers.p], ["p"])
    if reach is None:
        f = ca.Function("front_wrench", [theta, *extra], outputs, ["theta", *extra_names], names)
    else:
        core = ca.Function(
            "front_wrench_core",
            [theta, reach, rod_yaw, *extra],
            outputs,
            ["theta", "reach", "rod_yaw", *extra_names],
            names,
        )
        th = ca.MX.sym("theta", problem.n_modules)
        p = [ca.MX.sym("p", numbers.p.shape[0])] if numbers is not None else []
        r, y = model.pose_function().map(problem.n_modules, "serial")(th.T)
        f = ca.Function("front_wrench", [th, *p], core(th, r.T, y.T, *p), ["theta", *extra_names], names)
    # The structure is the model's, not assumed: compare with the written-out front.
    ref = problem_sx(problem)
    own = [] if numbers is None else [number_vector(problem, 1.0)]  # the shift does not enter the front
    rng = np.random.default_rng(0)
    for th in (problem.evenly_spaced(), problem.evenly_spaced() + rng.uniform(-0.3, 0.3, problem.n_modules)):
        if abs(float(np.linalg.det(M1_eval := model.wrench_map(th)[0].full()[:, :4]))) < 1e-9 * max(
            1.0, float(np.abs(M1_eval).max()) ** 4
        ):
            return None
        got = dict(zip(names, (o.full() for o in f(th, *own))))
        want = dict(zip(ref.name_out(), (o.full() for o in ref(th))))
        pairs = [
            ("A", got["A"], want["A"]),
            ("G", got["G"], want["G"]),
            ("Bd", got["Bd"], want["Bd"]),
            ("B", got["Bw"] @ got["M"], want["B"]),
            ("ubar", got["ubar"], want["ubar"]),
        ]
        for _, x, y in pairs:
            if not np.allclose(x, y, rtol=1e-9, atol=1e-9 * max(1.0, float(np.abs(y).max()))):
                return None
    return f


def _spacing_sx(problem, name: str) -> ca.Function:
    """θ → Σ_{i<j} max(0, clearance − |c_i − c_j|), as :meth:`.Problem.spacing_violation` (m).

    A separate function: its N(N−1)/2 pairs would otherwise dominate the cost at large N.
    The pairs are one small SX kernel mapped over the pair list (a loop in the generated
    C): written out, the 2016 pairs of N = 64 took longer to compile than everything else.
    """
    n = problem.n_modules
    theta = ca.MX.sym("theta", n)
    if n < 2:
        return ca.Function(f"{name}_spacing", [theta], [ca.MX(1, 1)], ["theta"], ["spacing_violation"])
    # A module's centre depends on its own angle only: the one-module model's centre, mapped.
    one = RigidBodyModel(problem.payload, problem.module, 1, problem.disturbance)
    angle = ca.SX.sym("angle")
    centre = ca.Function("k_module_centre", [angle], [one.geometry(angle)[0][:2]])
    ci, cj = ca.SX.sym("ci", 2), ca.SX.sym("cj", 2)
    pair = ca.Function("k_pair_overlap", [ci, cj], [ca.fmax(0, problem.clearance - ca.norm_2(ci - cj))])
    first, second = np.triu_indices(n, 1)
    c = centre.map(n, "serial")(theta.T)
    overlap = pair.map(first.size, "serial")(c[:, first.tolist()], c[:, second.tolist()])
    return ca.Function(f"{name}_spacing", [theta], [ca.sum2(overlap)], ["theta"], ["spacing_violation"])


def _rotor_kernel(n_rows: int) -> ca.Function:
    """One rotor's two facet distances and σ: ``(P_c, c_k, ū_k, u_min, u_max) → (d_lower, d_upper, σ_k)`` (SX).

    ``σ_k² = c_kᵀ P_c c_k``: ``c_k`` is the rotor's column of ``M`` and ``P_c = B_wᵀ P B_w``
    (structured front), or its column of ``B`` on the structurally nonzero rows and ``P``
    on those rows.
    """
    P = ca.SX.sym("P", n_rows, n_rows)
    c = ca.SX.sym("c", n_rows)
    u, lo, hi = ca.SX.sym("u"), ca.SX.sym("u_min"), ca.SX.sym("u_max")
    sigma = ca.sqrt(ca.fmax(ca.dot(c, ca.mtimes(P, c)), 0))
    dist = [
        ca.if_else(sigma > SIGMA_FLOOR, slack / sigma, ca.if_else(slack >= 0, ca.inf, -ca.inf))
        for slack in (u - lo, hi - u)
    ]
    return ca.Function("k_rotor_facets", [P, c, u, lo, hi], [*dist, sigma])


def _margin_mx(problem, P_columns, X, Bd, columns, ubar, u_min, u_max):
    """Facet distances (8N), margin, J*, σ (4N) (MX).

    ``σ_k² = c_kᵀ P_c c_k`` for the k-th column ``c_k`` of ``columns`` (see
    :func:`_rotor_kernel`); one per-rotor kernel mapped over the 4N rotors, so the
    generated C holds one copy of it whatever N.  Facets are ordered like
    :attr:`.MarginResult.facet_distances` (rotor k lower, rotor k upper).  The thrust
    limits ``u_min``, ``u_max`` (N) are the same for every rotor (broadcast by the map).
    """
    rotor = _rotor_kernel(columns.shape[0]).map(problem.n_inputs, "serial")
    lower, upper, sigma = rotor(P_columns, columns, ubar.T, u_min, u_max)
    dist = ca.vec(ca.vertcat(lower, upper))
    h2 = ca.trace(ca.mtimes([Bd.T, X, Bd]))
    return dist, ca.mmin(dist), h2, sigma.T


@dataclass
class CostFunctions:
    """The CasADi functions of the code-generatable cost.

    ``cost``: (θ (N), p) → margin, h2_cost, care_residual, lyapunov_residual,
    stability_defect, hover_residual, facet_distances (8N, ordered like
    :attr:`.MarginResult.facet_distances`), ubar (4N), sigma (4N); ``p`` the problem's
    numbers (:data:`.numbers.NUMBER_LAYOUT`, :func:`.numbers.number_vector`).
    ``spacing``: θ → spacing violation (m, :meth:`.Problem.spacing_violation`; geometry
    only, no ``p``).
    ``gradient`` (optional): (θ, p) → margin, h2_cost, margin_gradient (N), h2_gradient (N),
    then the four residuals.
    ``numbers``: ``p`` of the problem the functions were built for (any problem of the
    same shape, :func:`.numbers.shape_hash`, may pass its own).
    """

    cost: ca.Function
    gradient: ca.Function | None
    spacing: ca.Function
    options: CodegenOptions
    build_seconds: float = 0.0
    numbers: np.ndarray | None = None

    def functions(self) -> list[ca.Function]:
        return [f for f in (self.cost, self.gradient, self.spacing) if f is not None]


def build_cost_functions(problem, options: CodegenOptions | None = None, structured: bool = True) -> CostFunctions:
    """Build the symbolic (θ, p) → (margin, J*, residuals[, gradient]) functions of ``problem``'s shape.

    The numbers of the problem (payload and module mass properties, yaw drag, thrust
    limits, weights and the doubling shift γ: :mod:`.numbers`) are the input ``p``, so the
    functions serve every problem of the same shape (:func:`.numbers.shape_hash`), each
    called with its own ``number_vector(problem, options.resolve(problem).shift)``.
    ``structured`` (default) forms ``G`` and the 4N rotor variances through the 12×4
    wrench Jacobian (:func:`wrench_front_sx`), which keeps the generated C nearly the
    same size for every N; ``False`` (or a model without that structure) writes ``B``
    out (:func:`problem_sx`).  Both give the same values to rounding.
    """
    t0 = time.perf_counter()
    opts = (options or CodegenOptions()).resolve(problem)
    N = problem.n_modules
    k = kernels()
    sx_numbers = Numbers.symbols(ca.SX)
    theta = ca.MX.sym("theta", N)
    p = ca.MX.sym("p", N_NUMBERS)
    Q, r, u_min, u_max, gamma = graph_numbers(problem, opts.shift, Numbers(p))
    wrench = wrench_front_sx(problem, numbers=sx_numbers) if structured else None
    if wrench is not None:
        A, G, Bd, Bw, M, ubar, hover = wrench(theta, p)
        # σ_k² = b_kᵀ P b_k with b_k = B_w m_k: the rotor kernel sees Bwᵀ P Bw (4×4) and m_k.
        left, columns = Bw, M
    else:
        front = problem_sx(problem, sx_numbers)
        A, G, Bd, B, ubar, hover = front(theta, p)
        rows = sorted({int(r) for r in front.sparsity_out("B").row()})
        left, columns = ca.DM.eye(NX)[:, rows], B[rows, :]
    X, care = riccati_mx(k, A, G, Q, gamma, opts.riccati_iterations)
    Af = A - k["mm"](G, X)
    C = ca.mtimes(Bd, Bd.T)
    S2, lyap, stability = _lyapunov_mx(k, Af, C, gamma, opts.lyapunov_iterations)
    P = k["sym_mtm"](X, k["mm"](S2, X)) / r**4
    P_columns = symmetrized(ca.mtimes([left.T, P, left]))
    dist, margin, h2, sigma = _margin_mx(problem, P_columns, X, Bd, columns, ubar, u_min, u_max)
    name = opts.name
    cost = ca.Function(
        name,
        [theta, p],
        [margin, h2, care, lyap, stability, hover, dist, ubar, sigma],
        ["theta", "p"],
        [*SCALAR_OUTPUTS, "facet_distances", "ubar", "sigma"],
    )
    grad = None
    if opts.gradient:
        grad = ca.Function(
            f"{name}_grad",
            [theta, p],
            [margin, h2, ca.gradient(margin, theta), ca.gradient(h2, theta), care, lyap, stability, hover],
            ["theta", "p"],
            [
                "margin",
                "h2_cost",
                "margin_gradient",
                "h2_gradient",
                "care_residual",
                "lyapunov_residual",
                "stability_defect",
                "hover_residual",
            ],
        )
    numbers = number_vector(problem, opts.shift)
    return CostFunctions(cost, grad, _spacing_sx(problem, name), opts, time.perf_counter() - t0, numbers)
