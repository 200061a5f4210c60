"""Running the generated cost: ``CompiledCost`` (checked on every call), ``compiled_cost`` and the backends.

:class:`CompiledCost` checks the CARE and Lyapunov residuals, the stability certificate
and the hover residual of every call; a layout that fails them is re-evaluated on the
scipy path of the problem (``"python"`` backend), counted in :attr:`CompiledCost.fallbacks`.
:class:`GeneratedBackend` is the :class:`~casadi_codesign.cost.backends.CostBackend` of
the ``"casadi"`` and ``"c"`` backends, which the registry creates on first lookup.
The functions are built (``"casadi"``) or compiled and loaded (``"c"``) once per shape of
problem (:mod:`.numbers`) and called with each problem's numbers ``p``
(:attr:`CompiledCost.parameter`).
"""

from __future__ import annotations

import math
import warnings
import weakref
from dataclasses import dataclass, replace
from pathlib import Path

import casadi as ca
import numpy as np

from ...errors import BackendError
from ..margin import MarginResult
from ..tolerances import HOVER_TOLERANCE
from .build import CodegenArtifact, cache_root, library_hash, load_verified
from .clearance import payload_clearance_function
from .numbers import number_vector
from .symbolic import CodegenOptions, build_cost_functions

__all__ = ["DEFAULT_OPTIONS", "CompiledCost", "CostResult", "GeneratedBackend", "compiled_cost"]


# --------------------------------------------------------------------------- results
@dataclass
class CostResult:
    """One evaluation of the generated cost (SI units; margin in standard deviations).

    ``fallback`` is ``True`` when the residual checks failed and the numbers come from
    the scipy path instead.
    """

    margin: float
    h2_cost: float
    care_residual: float
    lyapunov_residual: float
    stability_defect: float
    hover_residual: float
    facet_distances: np.ndarray
    ubar: np.ndarray
    sigma: np.ndarray
    backend: str
    fallback: bool = False
    margin_gradient: np.ndarray | None = None
    h2_gradient: np.ndarray | None = None

    def residuals(self) -> dict:
        return {
            "care": self.care_residual,
            "lyapunov": self.lyapunov_residual,
            "stability_defect": self.stability_defect,
            "hover": self.hover_residual,
        }

    def margin_result(self) -> MarginResult:
        j = int(np.argmin(self.facet_distances))
        return MarginResult(
            self.margin, j // 2, ("lower", "upper")[j % 2], self.facet_distances, f"codegen-{self.backend}"
        )

    def to_dict(self) -> dict:
        d = {
            "backend": self.backend,
            "margin": self.margin,
            "h2_cost": self.h2_cost,
            "fallback": self.fallback,
            "residuals": self.residuals(),
        }
        if self.margin_gradient is not None:
            d["margin_gradient"] = self.margin_gradient.tolist()
            d["h2_gradient"] = self.h2_gradient.tolist()
        return d


class CompiledCost:
    """A problem's generated cost, callable from Python (the ``casadi`` or ``c`` backend).

    The functions are those of the problem's shape (:mod:`.numbers`): they take the
    numbers ``p`` as their second input, and every call passes this problem's
    (:attr:`parameter`), so one library or one set of CasADi functions serves every
    problem of a shape.

    Parameters
    ----------
    problem : Problem
    cost, gradient : casadi.Function or ctypes_call.GeneratedFunction
        Either the symbolic functions (``backend="casadi"``, CasADi's virtual machine)
        or the ones loaded from the compiled library (``backend="c"``), both of (θ, p).
    options : CodegenOptions
        Options resolved for ``problem`` (the tolerance is read from here, the shift
        of ``p`` too).

    Attributes
    ----------
    parameter : numpy.ndarray
        ``p`` of the problem (:func:`.numbers.number_vector` with the resolved shift).
    calls, fallbacks : int
        Evaluations so far and how many of them fell back to the scipy path.
    """

    def __init__(
        self,
        problem,
        cost: ca.Function,
        gradient: ca.Function | None,
        options: CodegenOptions,
        backend: str,
        artifact: CodegenArtifact | None = None,
        spacing: ca.Function | None = None,
        payload_clearance: ca.Function | None = None,
    ):
        self._problem_ref = weakref.ref(problem)
        self.n_modules = problem.n_modules
        options = options.resolve(problem)  # a no-op for resolved options; p needs the shift
        self.parameter = number_vector(problem, options.shift)
        #: The cost as called (θ alone; the numbers held), and the function it calls: the
        #: library's GeneratedFunction bound to ``parameter``, or the CasADi function of (θ, p).
        self.cost_function = _with_numbers(cost, self.parameter)
        self.gradient_function = _with_numbers(gradient, self.parameter)
        # Buffers of this cost's own: the shape's functions are shared by every problem of it.
        self.spacing_function = _own(spacing)
        self.payload_clearance_function = _own(payload_clearance)
        self.options = options
        self.backend = backend
        self.artifact = artifact
        self.calls = 0
        self.fallbacks = 0
        self._tol = options.tolerance
        self._warned = False

    @property
    def problem(self):
        p = self._problem_ref()
        if p is None:
            raise BackendError("the problem of this compiled cost no longer exists")
        return p

    @staticmethod
    def _outputs(fn, th) -> list[np.ndarray]:
        out = fn(th)
        if isinstance(out, (list, tuple)) and out and isinstance(out[0], np.ndarray):
            return out  # GeneratedFunction: flat numpy buffers
        if not isinstance(out, (list, tuple)):
            out = [out]
        return [np.asarray(v.full() if hasattr(v, "full") else v, dtype=float).ravel(order="F") for v in out]

    def converged(self, care, lyap, stab, hover):
        """Whether the generated values are accepted: the residual checks of every call.

        Works elementwise on arrays (``Problem.cost_batch``) as on floats; NaN fails.
        The Lyapunov error is about stability_defect², so the defect is held to √tolerance.
        """
        tol = self._tol
        return (
            (np.asarray(care) <= tol)
            & (np.asarray(lyap) <= tol)
            & (np.asarray(stab) <= math.sqrt(tol))
            & (np.asarray(hover) <= HOVER_TOLERANCE)
        )

    def _converged(self, care, lyap, stab, hover) -> bool:
        # converged() for four floats, without numpy's overhead (called on every evaluation).
        tol = self._tol
        return bool(care <= tol and lyap <= tol and stab <= math.sqrt(tol) and hover <= HOVER_TOLERANCE)

    def _fallback(self, th: np.ndarray, why: str):
        self.fallbacks += 1
        if not self._warned:
            self._warned = True
            warnings.warn(
                f"generated cost ({self.backend}) did not converge at theta={th.tolist()} ({why}); "
                f"using the scipy pipeline for such layouts (counted in CompiledCost.fallbacks)",
                RuntimeWarning,
                stacklevel=3,
            )
        return self.problem.evaluate(th, backend="python", wrap=True)

    def cost(self, theta) -> tuple[float, float]:
        """``(margin, J*)``: the fast path used by :meth:`.Problem.cost`."""
        self.calls += 1
        th = np.asarray(theta, dtype=float).reshape(-1)
        if th.size != self.n_modules or not np.all(np.isfinite(th)):
            th = self.problem.model.check_theta(th)
        out = self._outputs(self.cost_function, th)
        margin, h2, care, lyap, stab, hover = (float(v[0]) for v in out[:6])
        if self._converged(care, lyap, stab, hover):
            return margin, h2
        ev = self._fallback(
            th, f"residuals care {care:.1e}, lyapunov {lyap:.1e}, stability {stab:.1e}, hover {hover:.1e}"
        )
        return ev.margin, ev.h2_cost

    def margin(self, theta: np.ndarray) -> float:
        """The residual-checked margin alone, for search loops.

        ``theta`` must already be a finite float array of shape (N,) (not re-checked:
        this is the call a derivative-free search makes tens of thousands of times).
        A layout that fails the residual checks is re-evaluated on the scipy path as
        in :meth:`cost`.
        """
        self.calls += 1
        out = self._outputs(self.cost_function, theta)
        care, lyap, stab, hover = out[2][0], out[3][0], out[4][0], out[5][0]
        if self._converged(care, lyap, stab, hover):
            return float(out[0][0])
        th = np.array(theta, dtype=float)
        return self._fallback(
            th, f"residuals care {care:.1e}, lyapunov {lyap:.1e}, stability {stab:.1e}, hover {hover:.1e}"
        ).margin

    def objective_terms(self, theta) -> tuple[float, float]:
        """``(margin, spacing violation in m)``: what Nelder–Mead needs per step."""
        self.calls += 1
        th = np.asarray(theta, dtype=float).reshape(-1)
        if th.size != self.n_modules or not np.all(np.isfinite(th)):
            th = self.problem.model.check_theta(th)
        out = self._outputs(self.cost_function, th)
        care, lyap, stab, hover = (float(v[0]) for v in out[2:6])
        if self._converged(care, lyap, stab, hover):
            margin = float(out[0][0])
            if self.spacing_function is None:
                return margin, self.problem.spacing_violation(th)
            return margin, float(self._outputs(self.spacing_function, th)[0][0])
        ev = self._fallback(
            th, f"residuals care {care:.1e}, lyapunov {lyap:.1e}, stability {stab:.1e}, hover {hover:.1e}"
        )
        return ev.margin, self.problem.spacing_violation(th)

    def payload_clearance(self, theta) -> tuple[float, np.ndarray]:
        """``(payload clearance, part clearances (N, 5))`` in metres, from the generated function.

        The values of :meth:`.Problem.clearance_report` (``payload_clearance``,
        ``part_clearances``: rotors 1–4 and hub of each module) computed without shapely
        (:mod:`.clearance`); negative where a disk overlaps the payload or its gap.
        """
        if self.payload_clearance_function is None:
            raise BackendError("this compiled cost has no payload clearance function (a library of an older format)")
        th = self.problem.model.check_theta(theta)
        least, parts = self._outputs(self.payload_clearance_function, th)[:2]
        return float(least[0]), np.array(parts).reshape(self.n_modules, 5)

    def evaluate(self, theta) -> CostResult:
        """Every output of the generated function for one layout (residual-checked)."""
        self.calls += 1
        th = self.problem.model.check_theta(theta)
        out = self._outputs(self.cost_function, th)
        scal = [float(v[0]) for v in out[:6]]
        dist, ubar, sigma = (np.array(v) for v in out[6:9])
        res = CostResult(*scal, dist, ubar, sigma, self.backend)
        if self._converged(*scal[2:6]):
            return res
        ev = self._fallback(th, ", ".join(f"{k} {v:.1e}" for k, v in res.residuals().items()))
        cf = ev.closed_form
        return CostResult(
            ev.margin_closed_form,
            ev.h2_cost,
            ev.lqr.residual(),
            ev.covariance.residual(),
            0.0,
            ev.hover_residual,
            cf.facet_distances,
            ev.ubar,
            np.sqrt(np.clip(np.diag(ev.Sigma_u), 0, None)),
            self.backend,
            fallback=True,
        )

    def gradient(self, theta) -> CostResult:
        """Margin, J* and their gradients in θ (1/rad); raises if not converged.

        The margin gradient is the gradient of the active term of the minimum over the
        8N facets (the margin is not differentiable where two terms tie).
        """
        if self.gradient_function is None:
            raise BackendError("this compiled cost was built without a gradient: use CodegenOptions(gradient=True)")
        self.calls += 1
        th = self.problem.model.check_theta(theta)
        out = self._outputs(self.gradient_function, th)
        margin, h2 = float(out[0][0]), float(out[1][0])
        gm, gh = (np.array(v) for v in out[2:4])
        care, lyap, stab, hover = (float(v[0]) for v in out[4:8])
        if not self._converged(care, lyap, stab, hover):
            raise BackendError(
                f"generated gradient did not converge at theta={th.tolist()} (care {care:.1e}, lyapunov "
                f"{lyap:.1e}, stability {stab:.1e}, hover {hover:.1e}); use the scipy pipeline or more iterations"
            )
        return CostResult(
            margin,
            h2,
            care,
            lyap,
            stab,
            hover,
            np.empty(0),
            np.empty(0),
            np.empty(0),
            self.backend,
            margin_gradient=gm,
            h2_gradient=gh,
        )

    def batch(self, thetas: np.ndarray, threads: int = 1, chunk: int = 256) -> tuple[np.ndarray, int]:
        """The library's ``<name>_batch`` at ``thetas`` (M × N) with this problem's numbers (``"c"`` only).

        See :class:`.ctypes_call.BatchFunction`: ``(outputs (M, 6), errors)``, not residual-checked.
        """
        batch = getattr(self.cost_function, "batch", None)
        if batch is None:
            raise BackendError(f"the {self.backend!r} generated cost has no batch entry point (the 'c' backend has)")
        return batch(thetas, self.parameter, threads=threads, chunk=chunk)

    # The pipeline's margin-backend signature: no extra margin computation.
    def __call__(self, ubar, K, S2, u_min, u_max):
        return None


def _with_numbers(fn, p: np.ndarray):
    """``fn`` of (θ, p) as a function of θ with ``p`` held (None stays None)."""
    if fn is None:
        return None
    if hasattr(fn, "bind"):  # ctypes_call.GeneratedFunction: p written once into its own input buffer
        return fn.bind(1, p)
    return _HeldNumbers(fn, p)


def _own(fn):
    """``fn`` with output buffers of its own (a library's GeneratedFunction), else ``fn``."""
    return fn.copy() if hasattr(fn, "copy") and hasattr(fn, "bind") else fn


class _HeldNumbers:
    """A CasADi function of (θ, p) called with θ alone; ``function`` is the function itself (for ``map``)."""

    def __init__(self, function: ca.Function, p: np.ndarray):
        self.function = function
        self.parameter = ca.DM(p)

    def __call__(self, theta):
        return self.function(theta, self.parameter)


# --------------------------------------------------------------------------- backends
_COMPILED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
#: Functions of each shape built or loaded in this process: ``(backend, hash, library folder,
#: options without the shift) → (artifact or None, functions)``, shared by the problems of that shape.
_SHAPES: dict = {}
_SHAPES_LIMIT = 64


#: Options used when none are given (``Problem.evaluate(theta, backend="c")`` and friends).
DEFAULT_OPTIONS = CodegenOptions()


def _shape_functions(problem, backend: str, opts: CodegenOptions, out_dir):
    """``(artifact, (cost, gradient, spacing, payload clearance), reused)`` of ``problem``'s shape.

    Built (``"casadi"``) or compiled and loaded (``"c"``) once per shape in this process;
    ``reused`` is whether this call took them from an earlier problem of the shape.
    """
    # The library's folder is part of the key (a cache folder switched by $CASADI_CODESIGN_CACHE is read anew).
    folder = str(out_dir if out_dir is not None else cache_root()) if backend == "c" else None
    key = (backend, library_hash(problem, opts), folder, replace(opts, shift=None))
    hit = _SHAPES.get(key)
    if hit is not None:
        return (*hit, True)
    if backend == "casadi":
        fns = build_cost_functions(problem, opts)
        entry = (None, (fns.cost, fns.gradient, fns.spacing, payload_clearance_function(problem, opts.name)))
    else:
        art, (cost, grad, spacing) = load_verified(problem, out_dir=out_dir, options=opts)
        entry = (art, (cost, grad, spacing, cost.payload_clearance))
    if len(_SHAPES) >= _SHAPES_LIMIT:
        _SHAPES.clear()
    _SHAPES[key] = entry
    return (*entry, False)


def compiled_cost(
    problem, backend: str = "c", options: CodegenOptions | None = None, out_dir: str | Path | None = None
) -> CompiledCost:
    """The generated cost of ``problem`` on ``backend`` (``"casadi"`` or ``"c"``), built once per shape.

    ``options`` default to :data:`DEFAULT_OPTIONS`.  The functions are those of the
    problem's shape (:func:`.build.library_hash`): built or loaded once per shape in this
    process, the C library taken from the cache when it holds one for this shape and these
    options, and called with this problem's numbers.  ``artifact.reused`` is true when
    this problem did not compile.
    """
    if backend not in ("casadi", "c"):
        raise BackendError(f"generated costs run on the 'casadi' or 'c' backend, not {backend!r}")
    options = options or DEFAULT_OPTIONS
    per_problem = _COMPILED.setdefault(problem, {})
    key = (backend, options, None if out_dir is None else str(out_dir))
    if key in per_problem:
        return per_problem[key]
    opts = options.resolve(problem)
    art, (cost, grad, spacing, clearance), shared = _shape_functions(problem, backend, opts, out_dir)
    if art is not None:
        art = replace(art, options=opts, reused=art.reused or shared, extra=dict(art.extra))
    cc = CompiledCost(problem, cost, grad, opts, backend, artifact=art, spacing=spacing, payload_clearance=clearance)
    per_problem[key] = cc
    return cc


class GeneratedBackend:
    """The :class:`~casadi_codesign.cost.backends.CostBackend` of a generated cost (``"casadi"`` or ``"c"``)."""

    def __init__(self, backend: str):
        self.backend = backend
        self.name = backend

    def margin(self, ubar, K, S2, u_min, u_max) -> MarginResult | None:
        return None

    def compiled(self, problem) -> CompiledCost:
        return compiled_cost(problem, self.backend)

    def cost(self, problem, theta) -> tuple[float, float]:
        return compiled_cost(problem, self.backend).cost(theta)

    def evaluate(self, problem, theta) -> CostResult:
        return compiled_cost(problem, self.backend).evaluate(theta)

    def objective_terms(self, problem, theta) -> tuple[float, float]:
        return compiled_cost(problem, self.backend).objective_terms(theta)
