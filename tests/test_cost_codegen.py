"""The generated cost (casadi and c backends) against the scipy pipeline, the cache, the errors."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import warnings
from dataclasses import replace

import numpy as np
import pytest

from casadi_codesign import (
    COST_BACKENDS,
    BackendError,
    CostCallback,
    InfeasibleHover,
    Problem,
    RiccatiError,
    load_payload,
)
from casadi_codesign.cost import codegen
from casadi_codesign.cost.codegen import CodegenOptions, build, runtime
from casadi_codesign.cost.codegen.numbers import number_vector

#: Fast compiles for tests (speed of the library is measured in benchmarks/, not here).
FAST = {"compiler_flags": ("-O0",)}
RTOL = 1e-9


def rel(a, b):
    return abs(a - b) / abs(b)


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path_factory.getbasetemp() / "codegen-cache"))
    monkeypatch.setattr(runtime, "DEFAULT_OPTIONS", CodegenOptions(**FAST))


@pytest.fixture(scope="module")
def panel():
    return load_payload("panel-a")[0]


def _random_layouts(n: int, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    return [rng.uniform(0.0, 2 * np.pi, n) for _ in range(count)]


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 7, 8])
def test_generated_c_equals_python_backend(panel, n, tmp_path):
    """Margin, J*, hover thrust and every facet distance of the C library match scipy to 1e-9."""
    problem = Problem(panel, n, clearance=0.0)
    cc = codegen.compiled_cost(problem, "c", options=CodegenOptions(**FAST), out_dir=tmp_path / f"n{n}")
    rng = np.random.default_rng(100 + n)
    checked = 0
    for theta in _random_layouts(n, 4, rng):
        try:
            ev = problem.evaluate(theta, backend="python")
        except (InfeasibleHover, RiccatiError) as exc:
            with pytest.raises(type(exc)), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                cc.cost(theta)
            continue
        res = cc.evaluate(theta)
        assert not res.fallback
        assert rel(res.margin, ev.margin_closed_form) <= RTOL
        assert rel(res.h2_cost, ev.h2_cost) <= RTOL
        np.testing.assert_allclose(res.ubar, ev.ubar, rtol=RTOL, atol=0)
        sig = np.sqrt(np.diag(ev.Sigma_u))
        np.testing.assert_allclose(res.sigma, sig, rtol=RTOL, atol=0)
        finite = np.isfinite(ev.closed_form.facet_distances)
        np.testing.assert_allclose(res.facet_distances[finite], ev.closed_form.facet_distances[finite], rtol=RTOL)
        assert res.margin_result().rotor == ev.closed_form.rotor
        assert res.care_residual < 1e-12 and res.lyapunov_residual < 1e-12
        # The fast path returns the same numbers.
        m, h2 = cc.cost(theta)
        assert (m, h2) == (res.margin, res.h2_cost)
        checked += 1
    assert checked >= 2
    assert cc.fallbacks == 0


def test_casadi_backend_and_gradient_match_finite_differences(panel):
    """The symbolic function (CasADi VM) equals scipy; its gradient equals central differences."""
    problem = Problem(panel, 4, clearance=0.0)
    cc = codegen.compiled_cost(problem, "casadi", options=CodegenOptions(gradient=True))
    rng = np.random.default_rng(7)
    for theta in _random_layouts(4, 3, rng):
        ev = problem.evaluate(theta, backend="python")
        g = cc.gradient(theta)
        assert rel(g.margin, ev.margin_closed_form) <= RTOL
        assert rel(g.h2_cost, ev.h2_cost) <= RTOL
        h = 1e-6
        fd_m = np.empty(4)
        fd_j = np.empty(4)
        for i, e in enumerate(np.eye(4)):
            plus, minus = problem.evaluate(theta + h * e), problem.evaluate(theta - h * e)
            fd_m[i] = (plus.margin_closed_form - minus.margin_closed_form) / (2 * h)
            fd_j[i] = (plus.h2_cost - minus.h2_cost) / (2 * h)
        # Finite differences of the scipy pipeline are good to about 1e-7 relative.
        np.testing.assert_allclose(g.margin_gradient, fd_m, rtol=1e-5, atol=1e-7 * np.abs(fd_m).max())
        np.testing.assert_allclose(g.h2_gradient, fd_j, rtol=1e-5, atol=1e-7 * np.abs(fd_j).max())


def test_generated_c_gradient(panel, tmp_path):
    """The compiled gradient equals the symbolic one (same graph, generated as C)."""
    problem = Problem(panel, 3, clearance=0.0)
    opts = CodegenOptions(gradient=True, **FAST)
    c = codegen.compiled_cost(problem, "c", options=opts, out_dir=tmp_path / "grad")
    sym = codegen.compiled_cost(problem, "casadi", options=opts)
    theta = np.array([0.3, 2.2, 4.4])
    gc, gs = c.gradient(theta), sym.gradient(theta)
    np.testing.assert_allclose(gc.margin_gradient, gs.margin_gradient, rtol=1e-9, atol=0)
    np.testing.assert_allclose(gc.h2_gradient, gs.h2_gradient, rtol=1e-9, atol=0)
    h = 1e-6
    fd = [(problem.cost(theta + h * e)[0] - problem.cost(theta - h * e)[0]) / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(gc.margin_gradient, fd, rtol=1e-5)
    # ctypes path and casadi.external path of the same library agree exactly.
    ext_cost, _, _ = c.artifact.load()
    out = ext_cost(theta, c.parameter)
    assert float(out[0]) == c.evaluate(theta).margin


def test_cache_is_keyed_by_shape_and_a_new_mass_reuses_the_library(panel, tmp_path):
    problem = Problem(panel, 2, clearance=0.0)
    opts = CodegenOptions(**FAST)
    out = tmp_path / "lib"
    first = codegen.generate_library(problem, out_dir=out, options=opts)
    assert not first.reused and first.library.exists()
    meta = json.loads(first.metadata.read_text())
    assert meta["hash"] == first.hash and meta["compiled"] is True
    mtime = first.library.stat().st_mtime_ns
    count = build.COMPILE_COUNT

    again = codegen.generate_library(Problem(panel, 2, clearance=0.0), out_dir=out, options=opts)
    assert again.reused and again.hash == first.hash
    assert build.COMPILE_COUNT == count
    assert again.library.stat().st_mtime_ns == mtime

    # Another mass is the same shape: the same library, called with the heavier problem's numbers.
    heavier = Problem(panel.with_mass(1.5), 2, clearance=0.0)
    same = codegen.generate_library(heavier, out_dir=out, options=opts)
    assert same.reused and same.hash == first.hash and build.COMPILE_COUNT == count
    fn, grad, spacing = same.load_direct()
    cc = codegen.CompiledCost(heavier, fn, grad, same.options, "c", artifact=same, spacing=spacing)
    theta = np.array([0.5, 3.9])
    assert rel(cc.cost(theta)[0], heavier.evaluate(theta).margin_closed_form) <= RTOL
    assert rel(cc.cost(theta)[0], problem.evaluate(theta).margin_closed_form) > 1e-3  # not the first problem's

    # Another shape (module count) is another library.
    wider = Problem(panel, 3, clearance=0.0)
    changed = codegen.generate_library(wider, out_dir=tmp_path / "lib3", options=opts)
    assert not changed.reused and changed.hash != first.hash
    assert build.COMPILE_COUNT == count + 1
    assert json.loads(changed.metadata.read_text())["hash"] == changed.hash

    # Options are part of the key, the shift is not (it is one of the numbers).
    resolved = opts.resolve(problem)
    assert codegen.library_hash(problem, CodegenOptions(riccati_iterations=8, **FAST).resolve(problem)) != first.hash
    assert codegen.library_hash(problem, replace(resolved, shift=2 * resolved.shift)) == first.hash


def test_missing_compiler_is_a_clear_error(panel, tmp_path, monkeypatch):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path / "empty-bin"))
    with pytest.raises(BackendError, match="no C compiler found.*install"):
        codegen.find_compiler()
    problem = Problem(panel, 2, clearance=0.0)
    with pytest.raises(BackendError, match="apt-get install gcc"):
        codegen.generate_library(problem, out_dir=tmp_path / "nocc", options=CodegenOptions(**FAST))
    assert not (tmp_path / "nocc" / "codesign_cost.c").exists()
    # The symbolic backend needs no compiler.
    assert math.isfinite(codegen.compiled_cost(problem, "casadi").cost([0.5, 3.9])[0])


def test_non_converged_solve_falls_back_to_scipy(panel):
    """Too few doubling steps: the residual check rejects the number and scipy's is returned."""
    problem = Problem(panel, 3, clearance=0.0)
    cc = codegen.compiled_cost(problem, "casadi", options=CodegenOptions(riccati_iterations=1, lyapunov_iterations=1))
    theta = np.array([0.2, 2.3, 4.1])
    raw = cc.cost_function(theta)
    assert float(raw[2]) > 1e-6  # the CARE residual exposes the truncation
    with pytest.warns(RuntimeWarning, match="did not converge"):
        m, h2 = cc.cost(theta)
    ev = problem.evaluate(theta)
    assert (m, h2) == (ev.margin_closed_form, ev.h2_cost)
    assert cc.fallbacks == 1
    res = cc.evaluate(theta)
    assert res.fallback and res.margin == ev.margin_closed_form
    with pytest.raises(BackendError, match="built without a gradient"):
        cc.gradient(theta)


def test_uncontrollable_problem_raises_the_scipy_error(panel):
    """Rotors without yaw drag cannot control yaw: the generated path defers to scipy's RiccatiError."""
    from dataclasses import replace

    from casadi_codesign import ThrustModule

    problem = Problem(panel, 2, module=replace(ThrustModule(), yaw_drag=0.0), clearance=0.0)
    theta = np.array([0.5, 3.9])
    with pytest.raises(RiccatiError, match="yaw"):
        problem.evaluate(theta)
    cc = codegen.compiled_cost(problem, "casadi")
    raw = cc.cost_function(theta)
    assert not float(raw[2]) <= 1e-9  # not converged (large or NaN), so never returned as a number
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(RiccatiError, match="yaw"):
            cc.cost(theta)


def test_problem_backends_and_callback(panel):
    """evaluate/cost/CostCallback with backend='casadi' and 'c' keep the Evaluation semantics."""
    problem = Problem(panel, 4)
    theta = problem.evenly_spaced() + np.array([0.0, 0.1, -0.05, 0.02])
    art = codegen.compiled_cost(problem, "c").artifact  # default options, default cache directory (tmp)
    assert art.directory == codegen.cache_root() / art.hash[:16]
    ref = problem.evaluate(theta, backend="python")
    for backend in ("casadi", "c"):
        ev = problem.evaluate(theta, backend=backend)
        assert ev.backend == backend and ev.generated is not None
        assert rel(ev.margin, ref.margin) <= RTOL and ev.margin == ev.generated.margin
        assert ev.margin_closed_form == ref.margin_closed_form
        res = ev.residuals()
        assert res["generated_care"] < 1e-12 and res["generated_vs_closed_form"] <= RTOL
        d = ev.to_dict(matrices=False)
        assert d["generated"]["backend"] == backend and d["margin"] == ev.margin
        m, h2 = problem.cost(theta, backend)
        assert rel(m, ref.margin) <= RTOL and rel(h2, ref.h2_cost) <= RTOL
        cb = CostCallback(problem, backend=backend)
        out = cb(theta)
        assert rel(float(out[0]), ref.margin) <= RTOL and rel(float(out[1]), ref.h2_cost) <= RTOL
        # Nelder–Mead's one-call objective terms: margin and the module spacing violation.
        crowded = np.array([0.0, 0.3, 2.0, 4.0])
        m, spacing = COST_BACKENDS[backend].objective_terms(problem, crowded)
        expected = problem.spacing_violation(crowded)
        assert expected > 0.1 and rel(spacing, expected) <= 1e-12
        assert rel(m, problem.evaluate(crowded).margin_closed_form) <= RTOL


def test_nelder_mead_on_c_backend_matches_python(panel):
    """Same search, same evaluations, same best layout on the C and python backends (2 starts)."""
    from casadi_codesign import formulations

    problem = Problem(panel, 3)
    kw = {"starts": 2, "seed": 1, "max_evaluations": 150, "check_backend": "python"}
    dc = formulations.solve(problem, "nelder-mead", backend="c", **kw)
    dp = formulations.solve(problem, "nelder-mead", backend="python", **kw)
    assert dc.evaluations == dp.evaluations
    np.testing.assert_allclose(dc.theta, dp.theta, rtol=0, atol=1e-6)
    assert rel(dc.margin, dp.margin) <= 1e-8


def _cli(*args, env=None):
    return subprocess.run(
        [sys.executable, "-m", "casadi_codesign.cli", *args], capture_output=True, text=True, env=env, timeout=600
    )


def test_codegen_command_writes_and_reuses(tmp_path, monkeypatch):
    # An empty cache of its own: --out copies a build the cache already holds (reused), and this one must compile.
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path / "cache"))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.getcwd(), os.environ.get("PYTHONPATH", "")]))
    out = tmp_path / "gen"
    r = _cli(
        "codegen",
        "--payload",
        "panel-b",
        "--out",
        str(out),
        "--cflags=-O0",
        "--json",
        str(tmp_path / "c.json"),
        env=env,
    )
    assert r.returncode == 0, r.stderr
    for name in ("codesign_cost.c", "codesign_cost.h", "metadata.json", "libcodesign_cost.so"):
        assert (out / name).exists()
    rec = json.loads((tmp_path / "c.json").read_text())
    assert rec["reused"] is False
    assert rel(rec["check"]["margin_c"], rec["check"]["margin_python"]) <= RTOL
    # Another mass is the same shape: not recompiled; its numbers beside the library, its check against scipy.
    args = ("codegen", "--payload", "panel-b", "--mass", "0.75", "--out", str(out), "--cflags=-O0")
    r2 = _cli(*args, "--json", str(tmp_path / "c2.json"), env=env)
    assert r2.returncode == 0 and "reused: same shape" in r2.stdout
    rec2 = json.loads((tmp_path / "c2.json").read_text())
    assert rec2["hash"] == rec["hash"] and rec2["reused"] is True and rec2["numbers"]["values"][0] == 0.75
    assert rel(rec2["check"]["margin_c"], rec2["check"]["margin_python"]) <= RTOL
    assert rel(rec2["check"]["margin_c"], rec["check"]["margin_c"]) > 1e-3
    header = (out / "codesign_cost_numbers.h").read_text()
    assert rec2["numbers_header"] == str(out / "codesign_cost_numbers.h") and "{\n  0.75, " in header
    r3 = _cli("evaluate", "--payload", "panel-b", "--theta", "1.5708,3.4,6.02", "--backend", "casadi", env=env)
    assert r3.returncode == 0 and "margin (casadi)" in r3.stdout
    bad = _cli("evaluate", "--payload", "panel-b", "--theta", "1.5708,3.4,6.02", "--backend", "fortran", env=env)
    assert bad.returncode == 2 and "unknown cost backend 'fortran'" in bad.stderr
    # An empty cache: --out copies a build the cache holds, which needs no compiler.
    nocc = dict(env, PATH=str(tmp_path / "nothing"), CC="", CASADI_CODESIGN_CACHE=str(tmp_path / "empty-cache"))
    r4 = _cli("codegen", "--payload", "panel-a", "--modules", "2", "--out", str(tmp_path / "x"), env=nocc)
    assert r4.returncode == 2 and "no C compiler found" in r4.stderr and "Traceback" not in r4.stderr


def test_bench_command_smoke(tmp_path):
    """The benchmark machinery writes JSON (evaluation {backend: {N: s}}, optimization rows), markdown, PNG."""
    from casadi_codesign.bench_report import write_report
    from casadi_codesign.benchmark import run_benchmark

    report = run_benchmark(quick=True, ns=[2, 3], backends=("qp", "python", "c"), optimization=False, progress=False)
    paths = write_report(report, tmp_path)
    data = json.loads(paths["json"].read_text())
    assert set(data["evaluation"]) == {"qp", "python", "c"}
    assert set(data["evaluation"]["c"]) == {"2", "3"}
    assert all(v > 0 for per_n in data["evaluation"].values() for v in per_n.values())
    assert data["optimization"] == []
    assert data["agreement"]["2"]["c"]["margin"] <= RTOL
    assert paths["plot"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| N |" in paths["markdown"].read_text()
    assert {t["target"] for t in data["targets"]}  # targets are reported, not asserted


def test_compiler_failure_is_a_clear_error(panel, tmp_path):
    problem = Problem(panel, 2, clearance=0.0)
    with pytest.raises(BackendError, match="compiling the generated cost failed.*no-such-flag"):
        codegen.generate_library(
            problem, out_dir=tmp_path / "bad", options=CodegenOptions(compiler_flags=("-fno-such-flag",))
        )
    assert not list((tmp_path / "bad").glob("*.so")) and not list((tmp_path / "bad").glob(".*tmp"))


def test_options_validate_themselves():
    with pytest.raises(ValueError, match="riccati_iterations"):
        CodegenOptions(riccati_iterations=0)
    with pytest.raises(ValueError, match="shift"):
        CodegenOptions(shift=-1.0)
    with pytest.raises(ValueError, match="C identifier"):
        CodegenOptions(name="my-cost")


def test_build_estimate_scales_the_nearest_earlier_build(tmp_path, capsys):
    from casadi_codesign.cost.codegen.build import BUILD_SECONDS_FALLBACK, estimate_build_seconds

    a, b = BUILD_SECONDS_FALLBACK
    assert estimate_build_seconds(4, tmp_path) == a + b * 4  # empty cache: the model alone
    for n, seconds in ((3, 9.0), (16, 40.0)):
        (tmp_path / f"lib{n}").mkdir()
        (tmp_path / f"lib{n}" / "metadata.json").write_text(
            json.dumps({"problem": {"modules": n}, "generate_seconds": seconds / 3, "compile_seconds": 2 * seconds / 3})
        )
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "metadata.json").write_text("{not json")
    # N = 4 is nearest to the 9 s build at N = 3, scaled by the affine model
    assert abs(estimate_build_seconds(4, tmp_path) - 9.0 * (a + 4 * b) / (a + 3 * b)) <= 1e-12
    assert abs(estimate_build_seconds(20, tmp_path) - 40.0 * (a + 20 * b) / (a + 16 * b)) <= 1e-12


@pytest.mark.parametrize("name, n", [("panel-c", 3), ("pallet", 6)])
def test_wrench_front_equals_the_written_out_front(name, n):
    """The structured graph (B = B_w M, 4N mapped rotor kernels) equals the one that writes B out, and scipy."""
    from casadi_codesign.cost.codegen import symbolic

    problem = Problem(load_payload(name)[0], n)  # default clearance: the spacing output is not trivially 0
    assert symbolic.wrench_front_sx(problem) is not None
    pair = (
        symbolic.build_cost_functions(problem, structured=True),
        symbolic.build_cost_functions(problem, structured=False),
    )
    rng = np.random.default_rng(7)
    for theta in _random_layouts(n, 3, rng):
        a, b = ([np.asarray(v.full()).ravel() for v in f.cost(theta, f.numbers)] for f in pair)
        for x, y in zip(a, b):
            finite = np.isfinite(y)
            assert np.array_equal(finite, np.isfinite(x))
            assert np.allclose(x[finite], y[finite], rtol=1e-10, atol=1e-13)
        ev = problem.evaluate(theta, backend="python")
        assert rel(float(a[0][0]), ev.margin_closed_form) < RTOL
        assert math.isclose(float(pair[0].spacing(theta)), problem.spacing_violation(theta), abs_tol=1e-12)


def test_compact_front_equals_the_written_out_exit_distances():
    """The ray–outline distance as one mapped kernel: same front as written out per module, size free of the edges."""
    from casadi_codesign.cost.codegen import symbolic
    from casadi_codesign.payload.geometry import ray_exit_distance
    from casadi_codesign.scaling_study import scaling_payload
    from casadi_codesign.vehicle.rigid_body import exit_distance_function

    problem = Problem(scaling_payload(6), 6)  # the 24-gon platform
    assert len(problem.payload.outline) == 24
    compact, written = symbolic.wrench_front_sx(problem), symbolic.wrench_front_sx(problem, compact=False)
    rng = np.random.default_rng(11)
    for theta in _random_layouts(6, 3, rng):
        for x, y in zip(compact(theta), written(theta)):
            x, y = np.asarray(x.full()), np.asarray(y.full())
            assert np.allclose(x, y, rtol=1e-12, atol=1e-12 * max(1.0, float(np.abs(y).max())))
        # and the exit distances are the payload's own (numpy geometry)
        r = exit_distance_function(problem.payload.outline).map(6)(theta.reshape(1, -1)).full().ravel()
        np.testing.assert_allclose(r, ray_exit_distance(theta, problem.payload.outline), rtol=1e-12)
    square = Problem(load_payload("panel-a")[0], 6, clearance=0.0)
    core = compact.find_function("front_wrench_core").n_instructions()
    core_square = symbolic.wrench_front_sx(square).find_function("front_wrench_core").n_instructions()
    assert core <= 1.1 * core_square  # 24 edges or 4: the same front
    assert written.n_instructions() > 2 * core  # written out, the edges were most of it


@pytest.mark.parametrize(
    "name, n, rod_length, mount",
    [("panel-b", 3, None, "normal"), ("panel-c", 3, 0.05, "normal"), ("panel-a", 4, 0.03, "ray")],
)
def test_generated_payload_clearance_equals_shapely(name, n, rod_length, mount, tmp_path):
    """The library's payload clearance is Problem.clearance_report's (shapely) to 1e-12 m, buildable or not.

    The short rods put rotor axes over the payload (disk centres inside the outline),
    where only a signed distance gives shapely's number.
    """
    from casadi_codesign import ThrustModule
    from casadi_codesign.vehicle.keepout import disk_radii

    if rod_length is None:
        module, spacing = ThrustModule(mount=mount), {}
    else:  # no room for the default spacing on the outline grown by a short rod
        module, spacing = ThrustModule(rod_length=rod_length, mount=mount), {"clearance": 0.0}
    problem = Problem(load_payload(name)[0], n, module=module, **spacing)
    c = codegen.compiled_cost(problem, "c", options=CodegenOptions(**FAST), out_dir=tmp_path / "lib")
    vm = codegen.compiled_cost(problem, "casadi")
    rng = np.random.default_rng(25)
    buildable = inside = 0
    for theta in _random_layouts(n, 40, rng):
        report = problem.clearance_report(theta)
        least, parts = c.payload_clearance(theta)
        assert abs(least - report.payload_clearance) <= 1e-12
        np.testing.assert_allclose(parts, report.part_clearances, rtol=0, atol=1e-12)
        assert vm.payload_clearance(theta)[0] == pytest.approx(least, abs=1e-15)
        buildable += report.payload_clearance >= 0
        inside += bool((report.part_clearances + disk_radii(module) + module.rotor_gap < 0).any())
    if rod_length is None:
        assert 0 < buildable < 40  # both kinds of layout
    else:
        assert buildable == 0 and inside > 0  # rotor axes over the payload
    meta = json.loads(c.artifact.metadata.read_text())
    assert [o["name"] for o in meta["function_outputs"]["codesign_cost_payload_clearance"]] == [
        "payload_clearance",
        "part_clearances",
    ]


def test_portable_build_flags_are_chosen_and_recorded(panel, tmp_path):
    """--portable drops -march=native (refused with --cflags that tune for this CPU); metadata.json records the flags."""
    import platform

    from casadi_codesign.cli.codegen import compiler_flags
    from casadi_codesign.errors import ParameterError

    assert compiler_flags(None, False) == {}
    assert compiler_flags(None, True) == {"compiler_flags": codegen.PORTABLE_FLAGS}
    assert codegen.is_portable(codegen.PORTABLE_FLAGS)
    assert compiler_flags("-O2 -g", True) == {"compiler_flags": ("-O2", "-g")}
    with pytest.raises(ParameterError, match="--portable.*-march=native"):
        compiler_flags("-O2 -march=native", True)
    if platform.machine().lower() in ("x86_64", "amd64"):
        assert not codegen.is_portable(CodegenOptions().compiler_flags)  # the default is tuned to this CPU

    problem = Problem(panel, 2, clearance=0.0)
    native = codegen.generate_library(
        problem, tmp_path / "native", CodegenOptions(compiler_flags=("-O0", "-march=native"))
    )
    meta = json.loads(native.metadata.read_text())
    assert meta["compiler_flags"] == ["-O0", "-march=native"] and meta["portable"] is False
    assert meta["machine"] == platform.machine()

    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.getcwd(), os.environ.get("PYTHONPATH", "")]))
    out = tmp_path / "portable"
    args = ("codegen", "--payload", "panel-a", "--modules", "2", "--out", str(out), "--cflags=-O0", "--portable")
    r = _cli(*args, env=env)
    assert r.returncode == 0, r.stderr
    assert "-O0 (portable: runs on any" in r.stdout
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["compiler_flags"] == ["-O0"] and meta["portable"] is True
    assert "-march=native" not in meta["compiler"]
    bad = _cli(*args[:-2], "--cflags=-O0 -march=native", "--portable", env=env)
    assert bad.returncode == 2 and "tunes it to this CPU" in bad.stderr


def test_out_folder_reuses_and_fills_the_cache(panel, tmp_path, monkeypatch):
    """codegen --out: the same problem in a second folder is copied from the cache, not compiled again."""
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path / "cache"))  # empty: the first build compiles
    problem = Problem(panel, 2, clearance=0.0)
    opts = CodegenOptions(**FAST)
    count = build.COMPILE_COUNT
    first = codegen.export_library(problem, tmp_path / "a", options=opts)
    assert build.COMPILE_COUNT == count + 1 and not first.reused
    assert first.extra["cache"]["compiled"] and first.extra["cache"]["copied"] == "to out"
    cached = codegen.cache_root() / first.hash[:16]
    assert not first.verify() and (cached / first.library.name).read_bytes() == first.library.read_bytes()

    second = codegen.export_library(problem, tmp_path / "b", options=opts)
    assert build.COMPILE_COUNT == count + 1 and second.reused
    assert second.extra["cache"] == {"directory": str(cached), "compiled": False, "copied": "to out"}
    assert not second.verify() and second.library.read_bytes() == first.library.read_bytes()

    # A folder that already holds the build fills an empty cache; a damaged one is replaced from the cache.
    import shutil

    shutil.rmtree(cached)
    third = codegen.export_library(problem, tmp_path / "b", options=opts)
    assert third.reused and third.extra["cache"]["copied"] == "to cache" and (cached / "metadata.json").exists()
    second.library.write_bytes(b"\0" * 64)
    with pytest.warns(RuntimeWarning, match="replacing the generated cost.*libcodesign_cost"):
        fourth = codegen.export_library(problem, tmp_path / "b", options=opts)
    assert build.COMPILE_COUNT == count + 1 and not fourth.verify()
    cost, _, _ = codegen.load_exported(problem, tmp_path / "b", options=opts)[1]
    p = number_vector(problem, opts.resolve(problem).shift)
    assert rel(float(cost(np.array([0.5, 3.9]), p)[0][0]), problem.evaluate([0.5, 3.9]).margin_closed_form) <= RTOL

    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.getcwd(), os.environ.get("PYTHONPATH", "")]))
    args = ("codegen", "--payload", "panel-a", "--modules", "2", "--cflags=-O0", "--clearance", "0")
    r = _cli(*args, "--out", str(tmp_path / "c"), "--json", str(tmp_path / "c.json"), env=env)
    assert r.returncode == 0, r.stderr
    assert "copied from the cache: unchanged problem, not recompiled" in r.stdout
    assert "compiling the generated cost" not in r.stderr
    assert json.loads((tmp_path / "c.json").read_text())["cache"]["compiled"] is False
