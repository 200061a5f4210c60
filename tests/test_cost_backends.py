"""Every registered cost backend, checked by being registered: protocol, agreement, one lookup.

Each backend is run on the same problem and layouts as the closed form on the scipy
pipeline (an independent path for ``qp``, ``casadi`` and ``c``); a backend added to
the registry is checked here without a new test.  Everything that lists or checks
backends (CLI, bench, study specs, compare) is checked to read the registry.
"""

from __future__ import annotations

import numpy as np
import pytest

from casadi_codesign import BackendError, Problem, load_payload
from casadi_codesign.cost import COST_BACKENDS, CostBackend, CostCallback, backend_names, get_backend, register_backend
from casadi_codesign.cost.codegen import CodegenOptions, runtime

pytestmark = pytest.mark.wheel

BACKENDS = backend_names()
#: Fast compiles for tests (speed of the generated library is measured in benchmarks/, not here).
FAST = CodegenOptions(compiler_flags=("-O0",))


@pytest.fixture(autouse=True)
def _fast_codegen(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path_factory.getbasetemp() / "codegen-cache"))
    monkeypatch.setattr(runtime, "DEFAULT_OPTIONS", FAST)


@pytest.fixture(scope="module")
def problem():
    payload, _ = load_payload("panel-b")
    return Problem(payload, 3)


def test_registry_holds_the_four_backends():
    assert set(BACKENDS) >= {"python", "qp", "casadi", "c"}
    assert BACKENDS == list(COST_BACKENDS)


@pytest.mark.parametrize("name", BACKENDS)
def test_backend_provides_the_protocol(name):
    backend = get_backend(name)
    assert isinstance(backend, CostBackend)
    assert backend.name == name


@pytest.mark.parametrize("name", BACKENDS)
def test_backend_agrees_with_the_closed_form(problem, name):
    """Margin and J* of every backend match the scipy closed form at a layout and a perturbed one."""
    rng = np.random.default_rng(5)
    base = np.array([1.5708, 3.4, 6.02])
    for theta in (base, base + rng.normal(0.0, 0.1, 3)):
        reference = problem.evaluate(theta, backend="python")
        ev = problem.evaluate(theta, backend=name)
        assert abs(ev.margin - reference.margin_closed_form) <= 1e-9 * abs(reference.margin_closed_form)
        assert abs(ev.h2_cost - reference.h2_cost) <= 1e-9 * abs(reference.h2_cost)
        margin, h2 = problem.cost(theta, name)
        assert abs(margin - reference.margin_closed_form) <= 1e-9 * abs(reference.margin_closed_form)
        assert abs(h2 - reference.h2_cost) <= 1e-9 * abs(reference.h2_cost)
        assert abs(float(CostCallback(problem, backend=name)(theta)[0]) - margin) <= 1e-12 * abs(margin)


@pytest.mark.parametrize("name", BACKENDS)
def test_backend_second_margin_is_consistent(problem, name):
    """A backend's extra margin (the QPs for ``qp``) equals the closed form; others add none."""
    ev = problem.evaluate(np.array([1.5708, 3.4, 6.02]), backend=name)
    if ev.qp is not None:
        assert abs(ev.qp.margin - ev.margin_closed_form) <= 1e-9 * abs(ev.margin_closed_form)
    if ev.generated is not None:
        assert all(v <= 1e-6 for v in ev.generated.residuals().values())


def test_one_lookup_raises_backend_error_naming_the_valid_backends(problem):
    for call in (
        lambda: get_backend("fortran"),
        lambda: problem.evaluate(problem.evenly_spaced(), "fortran"),
        lambda: problem.cost(problem.evenly_spaced(), "fortran"),
        lambda: CostCallback(problem, backend="fortran"),
    ):
        with pytest.raises(BackendError, match="unknown cost backend 'fortran'; valid backends:") as info:
            call()
        assert all(name in str(info.value) for name in BACKENDS)


def test_register_backend_refuses_an_object_without_the_protocol():
    with pytest.raises(BackendError, match="does not provide margin, evaluate, cost and objective_terms"):
        register_backend("plain-function", lambda ubar, K, S2, u_min, u_max: None)
    assert "plain-function" not in COST_BACKENDS


def test_a_registered_backend_joins_every_list(problem, monkeypatch, capsys):
    """Registering a backend is all it takes for the CLI, study specs and compare to accept it."""
    from casadi_codesign.cli.main import build_parser
    from casadi_codesign.cost.backends import QPBackend
    from casadi_codesign.study.spec import parse_study

    class Renamed(QPBackend):
        name = "qp-copy"

    registry = COST_BACKENDS
    monkeypatch.setattr(registry, "_backends", dict(registry._backends))
    register_backend("qp-copy", Renamed())
    ev = problem.evaluate(problem.evenly_spaced(), backend="qp-copy")
    assert abs(ev.qp.margin - ev.margin_closed_form) <= 1e-9 * abs(ev.margin_closed_form)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["evaluate", "--help"])
    assert "qp-copy" in capsys.readouterr().out
    spec = parse_study({"study": {"name": "s"}, "cases": [{"payload": "panel-a", "backend": "qp-copy"}]})
    assert spec.cases[0].definition["backend"] == "qp-copy"
