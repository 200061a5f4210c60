r"""``ipopt-closed-form`` as one CasADi graph: exact derivatives, generated C, no Python in the loop.

The reduced epigraph of :mod:`formulations.ipopt_epigraph` (maximize ``t`` over the
layout θ and ``t``) is written as a CasADi expression graph of θ and ``t`` and handed
to ``nlpsol("ipopt")``; its functions (objective, constraints, their Jacobian) are
generated as C, compiled, cached by the hash of :func:`casadi_codesign.codegen.problem_hash`
and loaded back into ``nlpsol``.  Without a C compiler the same graph runs in CasADi's
virtual machine.

Constraints (smooth, no square root)
    For every rotor ``k`` and side ``a`` with thrust slack :math:`s_{k,a}(\theta)`
    (:math:`\bar u_k - u_l` or :math:`u_h - \bar u_k`):

    .. math:: s_{k,a} \ge 0, \qquad s_{k,a}^2 - t^2\,\sigma_k^2(\theta) \ge 0, \qquad t \ge 0,

    with :math:`\sigma_k^2 = b_k^T S_1 S_2 S_1 b_k / r^4` (:mod:`casadi_codesign.codegen`);
    together they say :math:`t \le \min_{k,a} s_{k,a}/\sigma_k`, the closed-form margin.
    The module spacing rows are those of the callback formulation.

Implicit derivatives inside the graph
    The Riccati solution is first computed by the structure-preserving doubling of
    :mod:`casadi_codesign.codegen` and frozen (``casadi.stop_diff``: no derivative flows
    through the doubling steps), then corrected by one Newton step on the CARE residual

    .. math:: X = X_0 + \Delta,\qquad A_f^T\Delta + \Delta A_f + R(X_0, \theta) = 0,
              \qquad R = A^TX_0 + X_0A - X_0GX_0 + Q ,

    whose Lyapunov operator is solved by Cayley + Smith doubling with coefficients of the
    frozen :math:`A_f = A - G X_0`.  The correction is ≈ 0 in value, but its derivative is
    :math:`dX = -\mathcal L^{-1} \partial_\theta R`, the implicit-function derivative of
    the CARE.  The Lyapunov solution :math:`S_2` is treated the same way.  First
    derivatives are therefore exact (to the doubling's truncation error ρ^(2^k), the same
    as the value's), and CasADi's AD only differentiates a linear Smith series and the
    small θ-dependent model, never the doubling itself.  Second derivatives of this
    graph are not those of the problem (the frozen operators drop curvature), so IPOPT
    approximates the Hessian by L-BFGS.

Fixed iterations, checked
    The doubling iteration counts come from the evenly spaced layout
    (:class:`casadi_codesign.codegen.CodegenOptions`).  At every start's optimum the
    CARE and Lyapunov residuals are recomputed on the scipy path and the margin is
    compared with the NLP's ``t``; a disagreement beyond :data:`CHECK_TOLERANCE` makes
    the start re-solve with the callback formulation (exact derivatives on the scipy
    pipeline), recorded in ``Design.extras["fixed_iteration_check"]``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import casadi as ca
import numpy as np

from casadi_codesign import codegen
from casadi_codesign.errors import BackendError, ParameterError
from casadi_codesign.io import atomic_write_bytes, write_json_atomic

__all__ = [
    "SymbolicNLP",
    "build_closed_form_nlp",
    "nlp_library",
    "nlp_compiler_flags",
    "solve",
    "CHECK_TOLERANCE",
    "NLP_FORMAT",
]

#: Bump when the generated NLP changes meaning (part of the cache key).
NLP_FORMAT = 2

#: Forms of the margin rows: ``"sqrt"`` ``s − tσ ≥ 0`` (8N rows; σ > 0 whenever the
#: disturbance reaches every rotor), ``"squared"`` ``s ≥ 0, s² − t²σ² ≥ 0`` (16N rows, no root).
ROW_FORMS = ("sqrt", "squared")

#: Largest relative disagreement between the NLP's margin and the scipy path's at an optimum.
CHECK_TOLERANCE = 1e-6


def _smith(k, Mg, phis, W, gamma: float, transpose: bool):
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


def _front_with_jacobians(problem) -> ca.Function:
    """θ → A, G, B, ū, C = B_d B_dᵀ, hover residual and the Jacobians of A, B, ū, C in θ (SX).

    The Jacobian of ``G = B Bᵀ / r²`` is formed from that of ``B`` by the caller (a third of
    the generated code otherwise).
    """
    theta = ca.SX.sym("theta", problem.n_modules)
    A, G, Bd, B, ubar, hover = codegen._problem_sx(problem)(theta)
    C = ca.mtimes(Bd, Bd.T)
    jacs = [ca.jacobian(ca.vec(z), theta) for z in (A, B, ubar, C)]
    return ca.Function("front_jac", [theta], [A, G, B, ubar, C, hover, *jacs])


class SymbolicNLP:
    r"""The closed-form epigraph NLP of one problem as CasADi functions (module docstring).

    Values: the doubling of :mod:`casadi_codesign.codegen`.  First derivatives: the
    implicit-function theorem on the CARE and Lyapunov equations, in direction
    :math:`\theta_i` (:math:`dA, dG, dC` from CasADi's AD of the model):

    .. math:: A_f^T dX + dX A_f + dA^TX + X dA - X\,dG\,X = 0, \qquad
              A_f dS_2 + dS_2 A_f^T + dA_f S_2 + S_2 dA_f^T + dC = 0,

    with :math:`dA_f = dA - dG X - G dX`, both solved by the Cayley + Smith series of
    :math:`A_f` already formed for :math:`S_2` (N pairs of linear series, no
    differentiation through a doubling step), then
    :math:`d\sigma_k^2 = 2 b_k^T P\,db_k + b_k^T dP\,b_k` with
    :math:`dP = (dX S_2 X + X dS_2 X + X S_2 dX)/r^4`.

    Attributes
    ----------
    functions : dict of casadi.Function
        ``nlp_f``, ``nlp_g``, ``nlp_grad_f``, ``nlp_jac_g``, ``nlp_grad`` with the
        signatures ``nlpsol`` loads from a generated library; ``x = [θ (N, rad); t]``.
    check : casadi.Function
        ``(x, p)`` → margin, care_residual, lyapunov_residual, stability_defect, hover_residual.
    lbg, ubg : numpy.ndarray
        Constraint bounds: rows ``[s² − t²σ² (8N); s (8N); spacing]`` are all ``≥ 0``.
    options : CodegenOptions
        The resolved doubling options (shift, iteration counts).
    """

    def __init__(self, problem, options: codegen.CodegenOptions | None = None, form: str = "sqrt"):
        from .ipopt_epigraph import _spacing

        if form not in ROW_FORMS:
            raise ParameterError(f"row form must be one of {ROW_FORMS}, got {form!r}")
        self.form = form

        t0 = time.perf_counter()
        self.options = (options or codegen.DEFAULT_OPTIONS).resolve(problem)
        opts = self.options
        gamma = opts.shift
        n = problem.n_modules
        m = 4 * n
        nx = codegen._NX
        eye = ca.DM.eye(nx)
        k = codegen._kernels()
        fj = _front_with_jacobians(problem)
        Q = ca.DM(problem._Q)
        r4 = problem.weights.input**4
        x = ca.MX.sym("x", n + 1)
        p = ca.MX.sym("p", 0, 1)
        theta, t = x[:n], x[n]
        A, G, B, ubar, C, hover, JA, JB, Ju, JC = fj(theta)
        r2 = problem.weights.input**2
        X, care = codegen._riccati_mx(k, A, G, Q, gamma, opts.riccati_iterations)
        Af = A - k["mm"](G, X)
        Mg = k["solve"](Af - gamma * eye, eye)
        phis = [eye + 2 * gamma * Mg]
        for _ in range(max(opts.riccati_iterations, opts.lyapunov_iterations)):
            phis.append(k["mm"](phis[-1], phis[-1]))
        stability = codegen._fro(phis[opts.lyapunov_iterations])
        ric_phis, lyap_phis = phis[: opts.riccati_iterations], phis[: opts.lyapunov_iterations]
        S2 = _smith(k, Mg, lyap_phis, C, gamma, transpose=False)
        AS = k["mm"](Af, S2)
        lyap = codegen._fro(AS + AS.T + C) / (2 * codegen._fro(AS) + codegen._fro(C))
        S2X = k["mm"](S2, X)
        P = k["sym_mtm"](X, S2X) / r4
        PB = ca.mtimes(P, B)
        sigma2 = ca.sum1(B * PB).T  # (4N)
        lower, upper = ubar - problem.u_min, problem.u_max - ubar
        # Facet order of MarginResult.facet_distances: rotor k lower, rotor k upper.
        slack = ca.vec(ca.horzcat(lower, upper).T)
        sig2_rows = ca.vec(ca.horzcat(sigma2, sigma2).T)
        sigma_rows = ca.sqrt(sig2_rows)
        if form == "squared":
            margin_rows = ca.vertcat(slack**2 - t**2 * sig2_rows, slack)
        else:
            margin_rows = slack - t * sigma_rows
        th_sx = ca.SX.sym("theta", n)
        sp_sx = _spacing(problem, th_sx)
        if sp_sx.shape[0] == 0:
            sp_sx = ca.SX(0, 1)
        spacing, spacing_jac = ca.Function("spacing_jac", [th_sx], [sp_sx, ca.jacobian(sp_sx, th_sx)])(theta)
        g = ca.vertcat(margin_rows, spacing)
        # Implicit first derivatives, one θ direction at a time (class docstring).
        dsig2 = []
        for i in range(n):
            dA = ca.reshape(JA[:, i], nx, nx)
            dB = ca.reshape(JB[:, i], nx, m)
            dBBt = ca.mtimes(dB, B.T)
            dG = (dBBt + dBBt.T) / r2
            dC = ca.reshape(JC[:, i], nx, nx)
            dAtX = k["mtm"](dA, X)
            dR1 = dAtX + dAtX.T - k["sym_mtm"](X, k["mm"](dG, X))
            dX = _smith(k, Mg, ric_phis, dR1, gamma, transpose=True)
            dAf = dA - k["mm"](dG, X) - k["mm"](G, dX)
            dAS = k["mm"](dAf, S2)
            dS2 = _smith(k, Mg, lyap_phis, dAS + dAS.T + dC, gamma, transpose=False)
            T1 = k["mtm"](dX, S2X)
            dP = (T1 + T1.T + k["sym_mtm"](X, k["mm"](dS2, X))) / r4
            dsig2.append(2 * ca.sum1(B * ca.mtimes(P, dB)).T + ca.sum1(B * ca.mtimes(dP, B)).T)
        dsig2 = ca.horzcat(*dsig2)  # (4N, N)
        E = np.zeros((2 * m, m))  # facet j -> rotor j // 2
        E[np.arange(2 * m), np.repeat(np.arange(m), 2)] = 1.0
        sign = np.tile([1.0, -1.0], m)[:, None]
        dslack = ca.mtimes(ca.DM(E * sign), Ju)  # (8N, N)
        dsig2_rows = ca.mtimes(ca.DM(E), dsig2)
        if form == "squared":
            J_rows = ca.vertcat(
                ca.horzcat(2 * slack * dslack - t**2 * dsig2_rows, -2 * t * sig2_rows),
                ca.horzcat(dslack, ca.MX(2 * m, 1)),
            )
        else:
            J_rows = ca.horzcat(dslack - t * dsig2_rows / (2 * sigma_rows), -sigma_rows)
        J_spacing = ca.horzcat(spacing_jac, ca.MX(spacing.shape[0], 1))
        jac = ca.vertcat(J_rows, J_spacing)
        f = -t
        grad_f = ca.DM(np.r_[np.zeros(n), -1.0])
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", g.shape[0])
        self.functions = {
            "nlp_f": ca.Function("nlp_f", [x, p], [f], ["x", "p"], ["f"]),
            "nlp_g": ca.Function("nlp_g", [x, p], [g], ["x", "p"], ["g"]),
            "nlp_grad_f": ca.Function("nlp_grad_f", [x, p], [f, grad_f], ["x", "p"], ["f", "grad_f_x"]),
            "nlp_jac_g": ca.Function("nlp_jac_g", [x, p], [g, jac], ["x", "p"], ["g", "jac_g_x"]),
            "nlp_grad": ca.Function(
                "nlp_grad",
                [x, p, lam_f, lam_g],
                [f, g, lam_f * grad_f + ca.mtimes(jac.T, lam_g), ca.MX(0, 1)],
                ["x", "p", "lam_f", "lam_g"],
                ["f", "g", "grad_gamma_x", "grad_gamma_p"],
            ),
        }
        self.functions["nlp"] = ca.Function("nlp", [x, p], [f, g], ["x", "p"], ["f", "g"])
        sigma = ca.sqrt(ca.fmax(sigma2, 0))
        dist = ca.vec(ca.horzcat(lower / sigma, upper / sigma).T)
        self.check = ca.Function(
            "nlp_check",
            [x, p],
            [ca.mmin(dist), care, lyap, stability, hover],
            ["x", "p"],
            ["margin", "care_residual", "lyapunov_residual", "stability_defect", "hover_residual"],
        )
        self.functions["nlp_check"] = self.check
        self.lbg = np.zeros(g.shape[0])
        self.ubg = np.full(g.shape[0], np.inf)
        self.n_modules = n
        self.build_seconds = time.perf_counter() - t0

    def check_at(self, theta) -> dict:
        """This graph's margin and residuals at the layout ``theta`` (rad)."""
        out = self.check(np.r_[np.asarray(theta, dtype=float), 0.0], np.zeros(0))
        return dict(zip(self.check.name_out(), (float(v) for v in out)))

    def solver(self, name: str, options: dict) -> ca.Function:
        """``nlpsol`` on CasADi's virtual machine (no compiler needed)."""
        fns = self.functions
        x = ca.MX.sym("x", self.n_modules + 1)
        nlp = {"x": x, "f": fns["nlp_f"](x, ca.DM(0, 1)), "g": fns["nlp_g"](x, ca.DM(0, 1))}
        opts = dict(options)
        opts.update({"jac_g": fns["nlp_jac_g"], "grad_f": fns["nlp_grad_f"]})
        return ca.nlpsol(name, "ipopt", nlp, opts)


def build_closed_form_nlp(problem, options: codegen.CodegenOptions | None = None) -> SymbolicNLP:
    """The symbolic closed-form epigraph NLP of ``problem`` (see :class:`SymbolicNLP`)."""
    return SymbolicNLP(problem, options)


#: Options of the generated NLP's IPOPT solver: L-BFGS Hessian (module docstring).
IPOPT_OPTIONS = {"hessian_approximation": "limited-memory"}


def nlp_compiler_flags(options: codegen.CodegenOptions) -> tuple:
    """Compiler flags of the NLP library: the cost's, with ``-O3`` lowered to ``-O1``.

    Measured on panel-a: ``-O1`` compiles about 4× faster than ``-O3`` (10 s against 47 s on a
    loaded 2-core machine) and the 16-start solve is about 5 % slower, since IPOPT's own
    work dominates; build time counts against the first run of a command.
    """
    return tuple("-O1" if f == "-O3" else f for f in options.compiler_flags)


def _nlp_key(problem, options: codegen.CodegenOptions, formulation: str, form: str) -> str:
    import hashlib

    base = codegen.problem_hash(problem, options)
    key = {
        "cost": base,
        "formulation": formulation,
        "form": form,
        "nlp_format": NLP_FORMAT,
        "flags": nlp_compiler_flags(options),
    }
    text = json.dumps(key, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


#: Number of NLP compilations done by this process (tests check the cache with it).
NLP_COMPILE_COUNT = 0


def nlp_library(
    problem,
    formulation: str = "ipopt-closed-form",
    options: codegen.CodegenOptions | None = None,
    form: str = "sqrt",
    out_dir: str | Path | None = None,
    force: bool = False,
    nlp: SymbolicNLP | None = None,
) -> dict:
    """Generate C for the NLP functions, compile it, cache it; return its metadata.

    Staged like :func:`casadi_codesign.codegen.generate_library`: resolve → hash → reuse
    when ``out_dir`` (default ``cache_root()/<hash[:16]>``) holds a library with this hash
    → build the graph → ``nlpsol(...).generate_dependencies`` → compile → metadata.
    The returned dict has ``library`` (path), ``hash``, ``reused``, ``generate_seconds``,
    ``compile_seconds``.

    Raises
    ------
    BackendError
        No C compiler, or the compiler failed.
    """
    global NLP_COMPILE_COUNT
    opts = (options or codegen.DEFAULT_OPTIONS).resolve(problem)
    digest = _nlp_key(problem, opts, formulation, form)
    directory = Path(out_dir) if out_dir is not None else codegen.cache_root() / digest[:16]
    stem = "codesign_nlp_" + formulation.replace("-", "_") + ("" if form == "sqrt" else f"_{form}")
    library = directory / f"lib{stem}{codegen._library_suffix()}"
    meta_path = directory / f"{stem}.json"
    if not force and meta_path.exists() and library.exists():
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            meta = {}
        if meta.get("hash") == digest and meta.get("compiled"):
            return {**meta, "library": str(library), "reused": True}
    compiler = codegen.find_compiler()
    directory.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    nlp = nlp or SymbolicNLP(problem, opts, form=form)
    source = directory / f"{stem}.c"
    tmp_dir = Path(tempfile.mkdtemp(prefix=".gen-", dir=directory))
    try:
        cg = ca.CodeGenerator(f"{stem}.c")
        for fn in nlp.functions.values():
            cg.add(fn)
        cg.generate(str(tmp_dir) + os.sep)
        atomic_write_bytes(source, (tmp_dir / f"{stem}.c").read_bytes())
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    gen_s = time.perf_counter() - t0
    meta = {
        "hash": digest,
        "formulation": formulation,
        "casadi": ca.__version__,
        "nlp_format": NLP_FORMAT,
        "options": asdict(opts),
        "problem": problem.describe(),
        "compiled": False,
        "generate_seconds": gen_s,
        "source": source.name,
    }
    write_json_atomic(meta_path, meta)
    tmp_lib = directory / f".{library.name}.{os.getpid()}.tmp"
    cmd = [compiler, "-shared", "-fPIC", *nlp_compiler_flags(opts), "-o", str(tmp_lib), str(source), "-lm"]
    t1 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as exc:
        raise BackendError(f"cannot run the C compiler {compiler!r}: {exc}") from exc
    if proc.returncode != 0:
        tmp_lib.unlink(missing_ok=True)
        raise BackendError(f"compiling the generated NLP failed ({' '.join(cmd)}):\n{proc.stderr.strip()[-2000:]}")
    os.replace(tmp_lib, library)
    NLP_COMPILE_COUNT += 1
    meta.update(
        {"compiled": True, "compiler": cmd, "compile_seconds": time.perf_counter() - t1, "library": library.name}
    )
    write_json_atomic(meta_path, meta)
    return {**meta, "library": str(library), "reused": False}


# --------------------------------------------------------------------------- formulation
class _Engine:
    """Margins for the multi-start driver from the NLP's own graph, residual-checked.

    A layout whose doubling residuals exceed the tolerance is re-evaluated on the scipy
    path (counted in :attr:`fallbacks`).
    """

    def __init__(self, problem, check, tolerance: float):
        self.problem = problem
        self._check = check
        self._tol = tolerance
        self.n_evaluations = 0
        self.fallbacks = 0

    def raw(self, theta) -> dict:
        out = self._check(np.r_[np.asarray(theta, dtype=float), 0.0], np.zeros(0))
        return dict(
            zip(
                ("margin", "care_residual", "lyapunov_residual", "stability_defect", "hover_residual"),
                (float(v) for v in out),
            )
        )

    def converged(self, vals: dict) -> bool:
        tol = self._tol
        return bool(
            vals["care_residual"] <= tol
            and vals["lyapunov_residual"] <= tol
            and vals["stability_defect"] <= tol**0.5
            and vals["hover_residual"] <= 1e-8
            and np.isfinite(vals["margin"])
        )

    def __call__(self, theta):
        from types import SimpleNamespace

        self.n_evaluations += 1
        vals = self.raw(theta)
        if self.converged(vals):
            return SimpleNamespace(margin=vals["margin"])
        self.fallbacks += 1
        return SimpleNamespace(margin=self.problem.evaluate(theta, backend="python").margin)


class _CountedSolver:
    """An ``nlpsol`` whose function evaluations are added to the engine's count."""

    def __init__(self, solver: ca.Function, engine: _Engine):
        self._solver = solver
        self._engine = engine

    def __call__(self, **kwargs):
        out = self._solver(**kwargs)
        st = self._solver.stats()
        self._engine.n_evaluations += int(st.get("n_call_nlp_g", 0)) + int(st.get("n_call_nlp_jac_g", 0))
        return out

    def stats(self):
        return self._solver.stats()


#: How each ``path`` value is described in results.
PATHS = {"c": "generated C", "casadi": "interpreted CasADi"}


class _SymbolicBuilder:
    """Builder of :func:`formulations.ipopt_epigraph._solve_starts` for the symbolic NLP."""

    name = "ipopt-closed-form"
    # Same IPOPT options as the callback formulation (the monotone barrier update is ~15 % faster
    # on panel-a but reaches a worse local optimum on panel-b).
    ipopt_defaults = {"hessian_approximation": "limited-memory"}
    needs_hover_feasible_start = False
    free_phases: tuple = ()

    def __init__(
        self, problem, path: str, options: codegen.CodegenOptions | None, form: str, out_dir: str | Path | None = None
    ):
        t0 = time.perf_counter()
        self.problem = problem
        self.form = form
        self.options = (options or codegen.DEFAULT_OPTIONS).resolve(problem)
        self.library_info = None
        self.path = path
        if path == "c":
            try:
                self.library_info = nlp_library(problem, options=self.options, form=form, out_dir=out_dir)
            except BackendError as exc:
                if "no C compiler" not in str(exc):
                    raise
                self.path = "casadi"  # no compiler: the same graph on CasADi's virtual machine
                self.no_compiler = str(exc)
        if self.path == "c":
            lib = self.library_info["library"]
            try:
                check = ca.external("nlp_check", lib)
                n_g = ca.external("nlp_g", lib).size1_out(0)
            except RuntimeError as exc:
                raise BackendError(
                    f"cannot load the generated NLP {lib}: {exc}; delete its directory to rebuild"
                ) from exc
            self.nlp = None
        else:
            self.nlp = SymbolicNLP(problem, self.options, form=form)
            check, n_g = self.nlp.check, self.nlp.lbg.size
        self.n_g = n_g
        self.engine = _Engine(problem, check, self.options.tolerance)
        self.setup_seconds = time.perf_counter() - t0

    def build(self, second_order=None):
        n = self.problem.n_modules
        lbw = np.full(n + 1, -np.inf)
        if self.form == "squared":
            lbw[n] = 0.0
        return None, None, None, np.zeros(self.n_g), np.full(self.n_g, np.inf), lbw, np.full(n + 1, np.inf)

    def make_solver(self, name: str, options: dict):
        if self.path == "c":
            solver = ca.nlpsol(name, "ipopt", self.library_info["library"], options)
        else:
            solver = self.nlp.solver(name, options)
        return _CountedSolver(solver, self.engine)

    def initial(self, theta0):
        m = self.engine(theta0).margin
        t0 = m - 1e-3 * abs(m)
        if self.form == "squared":
            t0 = max(t0, 0.0)
        return np.concatenate([theta0, [t0]])

    def theta_of(self, w):
        return w[: self.problem.n_modules]

    def t_of(self, w):
        return float(w[self.problem.n_modules])


def _fixed_iteration_check(problem, builder: _SymbolicBuilder, design, tolerance: float = CHECK_TOLERANCE):
    """Recompute every start's optimum on the scipy path; re-solve disagreeing starts (module docstring)."""
    from casadi_codesign.errors import CodesignError
    from casadi_codesign.pipeline import canonical_theta

    rows, seen = [], {}
    worst = {"margin_relative_difference": 0.0, "care_residual": 0.0, "lyapunov_residual": 0.0}
    failed = []
    for i, r in enumerate(design.starts):
        if not np.isfinite(r.margin):
            continue
        key = tuple(np.round(canonical_theta(r.theta), 9))
        if key in seen:
            ok = seen[key]
        else:
            vals = builder.engine.raw(r.theta)
            try:
                ev = problem.evaluate(r.theta, backend="python")
                ref = ev.margin
                rel = abs(vals["margin"] - ref) / max(abs(ref), 1e-12)
            except CodesignError:
                ref, rel = float("nan"), float("inf")
            ok = bool(rel <= tolerance and builder.engine.converged(vals))
            worst["margin_relative_difference"] = max(worst["margin_relative_difference"], rel)
            worst["care_residual"] = max(worst["care_residual"], vals["care_residual"])
            worst["lyapunov_residual"] = max(worst["lyapunov_residual"], vals["lyapunov_residual"])
            seen[key] = ok
            rows.append(
                {
                    "start": i,
                    "margin_nlp": vals["margin"],
                    "margin_scipy": ref,
                    "relative_difference": rel,
                    **{k: vals[k] for k in ("care_residual", "lyapunov_residual", "stability_defect")},
                    "ok": ok,
                }
            )
        if not ok:
            failed.append(i)
    report = {
        "tolerance": tolerance,
        "checked_layouts": len(rows),
        **worst,
        "ok": not failed,
        "resolved_with": None,
        "failed_starts": failed,
        "layouts": rows,
    }
    return report


def solve(
    problem,
    backend: str = "c",
    form: str = "sqrt",
    codegen_options: codegen.CodegenOptions | None = None,
    out_dir: str | Path | None = None,
    **options,
):
    """Multi-start IPOPT on the symbolic closed-form epigraph (module docstring).

    Parameters
    ----------
    backend : str
        ``"casadi"``: the graph on CasADi's virtual machine, nothing compiled; any other
        cost backend (``"c"``, ``"python"``, ``"qp"``): generated C, compiled on first use
        (about 10 s) and cached, or interpreted CasADi when no C compiler is found.
        ``Design.extras["path"]`` says which ran.
    form : {"sqrt", "squared"}
        Form of the margin rows (:data:`ROW_FORMS`).
    codegen_options : CodegenOptions, optional
        Doubling shift and iteration counts (default: from the evenly spaced layout).
    out_dir : path, optional
        Directory of the generated NLP (default: the cache).
    **options
        As :func:`formulations.ipopt_epigraph.solve_closed_form` (``starts``, ``seed``,
        ``theta0``, ``max_iter``, ``ipopt_options``, ``progress``, ``check_backend``).

    Returns
    -------
    Design
        ``extras["path"]`` (generated C / interpreted CasADi), ``extras["nlp_library"]``
        (hash, reused, generate and compile seconds), ``extras["fixed_iteration_check"]``.
        When the check fails at some start's optimum, the run is repeated with
        ``ipopt-closed-form-callback`` (scipy pipeline, exact derivatives) and that
        design is returned, with the failed check kept in its extras.
    """
    from casadi_codesign.threads import single_threaded_blas

    from .ipopt_epigraph import _solve_starts, solve_closed_form

    path = "casadi" if backend == "casadi" else "c"
    builder = _SymbolicBuilder(problem, path, codegen_options, form, out_dir=out_dir)
    t0 = time.perf_counter()  # optimizer time: the build (extras "setup_seconds") is reported apart
    with single_threaded_blas():
        design = _solve_starts(
            "ipopt-closed-form", problem, backend=backend, builder_factory=lambda _p: builder, **options
        )
    check = _fixed_iteration_check(problem, builder, design)
    info = {
        "path": PATHS[builder.path],
        "hessian": "L-BFGS (limited-memory)",
        "derivatives": "implicit-function first derivatives in the graph",
        "row_form": form,
        "setup_seconds": builder.setup_seconds,
        "engine_fallbacks": builder.engine.fallbacks,
        "nlp_library": None
        if builder.library_info is None
        else {
            k: builder.library_info.get(k) for k in ("hash", "reused", "generate_seconds", "compile_seconds", "library")
        },
        "fixed_iteration_check": check,
    }
    if getattr(builder, "no_compiler", None):
        info["no_compiler"] = builder.no_compiler
    design.extras.update(info)
    design.wall_time = time.perf_counter() - t0
    if check["ok"]:
        return design
    fallback = solve_closed_form(problem, backend=backend, **options)
    check["resolved_with"] = "ipopt-closed-form-callback"
    fallback.extras.update({**info, "path": "python callback (after a failed fixed-iteration check)"})
    fallback.formulation = "ipopt-closed-form"
    fallback.status = f"{fallback.status} (fixed-iteration check failed: re-solved with ipopt-closed-form-callback)"
    fallback.wall_time = time.perf_counter() - t0
    return fallback
