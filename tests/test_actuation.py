"""Actuation modes: the controller commands rotors, module thrusts and a shared torque, or a wrench per module.

Checked against computations that do not use the package's allocation: each module's mixer
and the allocation built here from the rotor positions alone, the Riccati and Lyapunov
equations solved here with scipy in the commands ``v``, and the generated code (the
projector form ``B P``) against the scipy pipeline (the Riccati equation in ``v``).
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg

from casadi_codesign import Problem, load_payload
from casadi_codesign.cli.main import main
from casadi_codesign.cost.codegen.numbers import shape_hash
from casadi_codesign.cost.codegen.symbolic import CodegenOptions
from casadi_codesign.cost.record import problem_record
from casadi_codesign.design_file import load_design
from casadi_codesign.errors import ParameterError
from casadi_codesign.study.layouts import random_buildable_layouts
from casadi_codesign.vehicle.actuation import ACTUATIONS

MODES = ("module-thrust", "module-wrench", "module-collective")


@pytest.fixture(scope="module")
def problems():
    """``{preset: {actuation: Problem}}`` for two presets."""
    out = {}
    for name in ("panel-a", "panel-b"):
        payload, n = load_payload(name)
        out[name] = {a: Problem(payload, n, actuation=a) for a in ACTUATIONS}
    return out


def _layouts(problem, seed, count=2):
    return [problem.evenly_spaced(), *random_buildable_layouts(problem, count, seed)]


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def _hand_allocation(ev, mode):
    """``G`` from the rotor positions, module centres, spins and yaw drag alone (module by module)."""
    prob = ev.problem
    n, kappa, spins = prob.n_modules, prob.module.yaw_drag, np.asarray(prob.module.spin, float)
    mixers = []
    for i in range(n):
        d = ev.rotor_positions[:2, 4 * i : 4 * i + 4] - ev.module_centres[:2, i : i + 1]
        local = np.vstack([np.ones(4), d[1], -d[0], kappa * spins])  # thrust; torque about the module centre
        mixers.append(np.linalg.inv(local))
    if mode == "module-wrench":
        return scipy.linalg.block_diag(*mixers)
    axes = [1, 2, 3] if mode == "module-thrust" else [3]
    collective = scipy.linalg.block_diag(*[W[:, :1] for W in mixers])
    shared = np.vstack([W[:, axes] / n for W in mixers])
    return np.hstack([collective, shared])


def _independent_pipeline(ev, G):
    """Margin, J*, rotor gain and hover thrust from the rotor geometry and ``G`` with scipy."""
    prob = ev.problem
    n_u = prob.n_inputs
    rotors = ev.rotor_positions
    M = np.vstack(
        [np.ones(n_u), rotors[1], -rotors[0], prob.module.yaw_drag * np.tile(prob.module.spin, prob.n_modules)]
    )
    m, g = ev.mass, prob.model.gravity
    b = m * g * np.array([1.0, ev.com[1], -ev.com[0], 0.0])
    P = G @ np.linalg.pinv(G)
    ubar = np.linalg.pinv(M @ P) @ b  # least-norm rotor thrust the commands can give
    R = prob.weights.input**2 * np.eye(n_u)
    Bv, Rv = ev.B @ G, G.T @ R @ G  # ev.B is B P, and P G = G
    S1 = scipy.linalg.solve_continuous_are(ev.A, Bv, prob.Q, Rv)
    K = G @ np.linalg.solve(Rv, Bv.T @ S1)
    S2 = scipy.linalg.solve_continuous_lyapunov(ev.A - ev.B @ K, -ev.Bd @ ev.Bd.T)
    sigma = np.sqrt(np.diag(K @ S2 @ K.T))
    margin = float(np.min(np.minimum(ubar - prob.u_min, prob.u_max - ubar) / sigma))
    return margin, float(np.trace(ev.Bd.T @ S1 @ ev.Bd)), K, ubar


@pytest.mark.parametrize("preset", ["panel-a", "panel-b"])
@pytest.mark.parametrize("mode", MODES)
def test_pipeline_equals_an_independent_computation_in_the_commands(problems, preset, mode):
    prob = problems[preset][mode]
    for th in _layouts(prob, seed=3):
        ev = prob.evaluate(th)
        G = _hand_allocation(ev, mode)
        # the same allocation up to the columns' order and scale: the same range (projectors)
        assert _rel(ev.allocation @ np.linalg.pinv(ev.allocation), G @ np.linalg.pinv(G)) < 1e-12
        if mode != "module-wrench":
            assert _rel(ev.allocation, G) < 1e-12
        margin, h2, K, ubar = _independent_pipeline(ev, G)
        assert abs(ev.margin - margin) <= 1e-9 * abs(margin)
        assert abs(ev.h2_cost - h2) <= 1e-9 * h2
        assert _rel(ev.K, K) < 1e-8 and _rel(ev.ubar, ubar) < 1e-10
        # commands: K = G K_v and ubar = G v̄ exactly; the hover wrench is met
        assert _rel(ev.allocation @ ev.command_gain, ev.K) < 1e-12
        assert ev.residuals()["hover"] < 1e-12 and ev.residuals()["care"] < 1e-10


@pytest.mark.parametrize("preset", ["panel-a", "panel-b", "panel-c", "pallet"])
def test_module_wrench_equals_rotors(preset):
    """An invertible mixer per module changes nothing: margin, J*, K, ū to 1e-10."""
    payload, n = load_payload(preset)
    rot, wre = Problem(payload, n), Problem(payload, n, actuation="module-wrench")
    for th in _layouts(rot, seed=5):
        a, b = rot.evaluate(th), wre.evaluate(th)
        assert abs(a.margin - b.margin) <= 1e-10 * abs(a.margin)
        assert abs(a.h2_cost - b.h2_cost) <= 1e-10 * a.h2_cost
        assert _rel(b.K, a.K) < 1e-10 and _rel(b.ubar, a.ubar) < 1e-10
        assert b.command_gain.shape == (rot.n_inputs, 12)


@pytest.mark.parametrize("preset", ["panel-a", "panel-b"])
def test_module_thrust_equals_rotors_because_the_optimal_gain_is_a_wrench_allocation(problems, preset):
    """With R = r² I the rotors' LQR gain K = Mᵀ(...) already lies in the range of the module-thrust allocation."""
    rot, mt = problems[preset]["rotors"], problems[preset]["module-thrust"]
    for th in _layouts(rot, seed=7, count=3):
        a, b = rot.evaluate(th), mt.evaluate(th)
        G = b.allocation
        assert np.linalg.matrix_rank(G) == rot.n_modules + 3 < rot.n_inputs  # a real restriction of the inputs
        assert _rel(G @ np.linalg.lstsq(G, a.K, rcond=None)[0], a.K) < 1e-11
        assert abs(a.h2_cost - b.h2_cost) <= 1e-9 * a.h2_cost
        assert abs(a.margin - b.margin) <= 1e-9 * abs(a.margin)


def test_module_collective_never_beats_rotors_on_j_star():
    """Fewer commands can only cost more: J* above the rotors' at every layout tested (strictly, here)."""
    for name in ("panel-a", "pallet"):
        payload, n = load_payload(name)
        rot, col = Problem(payload, n), Problem(payload, n, actuation="module-collective")
        layouts = random_buildable_layouts(rot, 8, 11)
        assert len(layouts) == 8
        for th in layouts:
            a, b = rot.evaluate(th), col.evaluate(th)
            assert b.h2_cost > a.h2_cost * (1 + 1e-9)
            # the rotors' gain is not realisable with these commands
            G = b.allocation
            assert _rel(G @ np.linalg.lstsq(G, a.K, rcond=None)[0], a.K) > 1e-4


@pytest.mark.parametrize("mode", ["module-thrust", "module-collective"])
def test_generated_projector_form_matches_the_riccati_equation_in_the_commands(problems, mode):
    prob = problems["panel-b"][mode]
    for th in _layouts(prob, seed=13):
        ev = prob.evaluate(th, backend="casadi")
        assert ev.generated is not None and not ev.generated.fallback
        assert ev.disagreements() == []
        assert abs(ev.generated.margin - ev.margin_closed_form) <= 1e-9 * abs(ev.margin_closed_form)
        assert abs(ev.generated.h2_cost - ev.h2_cost) <= 1e-9 * ev.h2_cost


def test_generated_nlp_and_callbacks_agree_under_module_collective(tmp_path, monkeypatch):
    from casadi_codesign import formulations

    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path))
    payload, n = load_payload("panel-b")
    prob = Problem(payload, n, actuation="module-collective")
    fast = CodegenOptions(compiler_flags=("-O0",))
    gen = formulations.solve(prob, "ipopt-closed-form", starts=2, seed=0, codegen_options=fast)
    cb = formulations.solve(prob, "ipopt-closed-form-callback", starts=2, seed=0)
    assert abs(gen.margin - cb.margin) <= 1e-6 * cb.margin
    assert all(d.evaluation.buildable and d.problem.actuation == "module-collective" for d in (gen, cb))
    # a better margin than the rotors' optimum flown with collective commands (the layout moves)
    rotors_opt = formulations.solve(Problem(payload, n), "ipopt-closed-form-callback", starts=2, seed=0)
    assert gen.margin > prob.evaluate(rotors_opt.theta).margin


def test_problem_records_and_shape_keys_carry_the_actuation(problems):
    rot, col = problems["panel-b"]["rotors"], problems["panel-b"]["module-collective"]
    assert "actuation" not in rot.describe()  # rotors problems keep the hashes of earlier versions
    assert col.describe()["actuation"] == "module-collective"
    assert problem_record(rot)["actuation"] == "rotors" and problem_record(col)["actuation"] == "module-collective"
    opts = CodegenOptions().resolve(rot)
    assert shape_hash(rot, opts) != shape_hash(col, opts)
    with pytest.raises(ParameterError, match="actuation must be one of rotors, module-thrust"):
        Problem(rot.payload, 3, actuation="module_thrust")


def test_design_files_keep_the_actuation(tmp_path, capsys):
    path = tmp_path / "ev.json"
    argv = ["evaluate", "--payload", "panel-b", "--theta", "1.5708,3.4,6.02", "--actuation", "module-collective"]
    assert main([*argv, "--json", str(path)]) == 0
    out = capsys.readouterr().out
    assert "actuation      module-collective: 4 commands v" in out
    data = json.loads(path.read_text())
    assert data["actuation"] == "module-collective" and data["problem"]["actuation"] == "module-collective"
    G = np.array(data["matrices"]["allocation"])
    assert G.shape == (12, 4) and len(data["matrices"]["commands"]) == 4
    assert _rel(G @ np.array(data["matrices"]["command_gain"]), np.array(data["matrices"]["K"])) < 1e-12
    loaded = load_design(path)
    assert loaded.problem.actuation == "module-collective"
    assert loaded.problem.evaluate(loaded.theta).margin == pytest.approx(data["margin"], rel=1e-12)
    # a file of a version without the option is a rotors design
    del data["problem"]["actuation"]
    data["problem"]["description"].pop("actuation")
    old = tmp_path / "old.json"
    old.write_text(json.dumps(data))
    assert load_design(old).problem.actuation == "rotors"


def test_cli_refuses_an_unknown_actuation(capsys):
    assert main(["evaluate", "--payload", "panel-b", "--theta", "1.5708,3.4,6.02", "--actuation", "thrust"]) == 2
    assert "invalid choice: 'thrust'" in capsys.readouterr().err


def test_compare_actuations_reports_the_table(tmp_path, capsys):
    path = tmp_path / "cmp.json"
    argv = ["compare", "--payload", "panel-b", "--actuations", "rotors,module-wrench,module-collective"]
    argv += ["--formulations", "ipopt-closed-form-callback", "--starts", "2", "--quiet", "--json", str(path)]
    rc = main(argv)
    out = capsys.readouterr().out
    data = json.loads(path.read_text())
    assert rc == 0 and data["ok"] and data["reference"] == "rotors"
    rows = {r["actuation"]: r for r in data["runs"]}
    assert "rotors layout [σ]" in out and "module-collective" in out
    ref = rows["rotors"]
    assert rows["module-wrench"]["reference_layout_margin"] == pytest.approx(ref["margin"], rel=1e-10)
    col = rows["module-collective"]
    payload, n = load_payload("panel-b")
    flown = Problem(payload, n, actuation="module-collective").evaluate(np.array(ref["theta"]))
    assert col["reference_layout_margin"] == pytest.approx(flown.margin, rel=1e-12)
    assert col["h2_cost"] >= ref["h2_cost"] * (1 - 1e-9)
    assert col["moved"] == (col["margin"] - flown.margin > 1e-6 * col["margin"])


def test_simulated_commands_are_what_the_allocation_can_give(problems):
    from casadi_codesign.simulation.references import SimulationOptions, Step
    from casadi_codesign.simulation.simulators import simulate

    prob = problems["panel-b"]["module-collective"]
    ev = prob.evaluate(prob.evenly_spaced())
    res = simulate(ev, SimulationOptions(duration=2.0, noise_intensity=0.0, reference=Step((0.3, 0.0, 0.0), 0.1)))
    dev = res.thrust_command - ev.ubar  # (time, 4N)
    G = ev.allocation
    assert np.abs(dev).max() > 1e-3  # the step moves the rotors
    assert _rel(dev @ np.linalg.pinv(G).T @ G.T, dev) < 1e-9


def test_export_carries_the_commands(problems, tmp_path):
    from casadi_codesign.export import export_design

    prob = problems["panel-b"]["module-thrust"]
    ev = prob.evaluate(prob.evenly_spaced())
    files = export_design(ev, tmp_path / "bundle")
    rec = json.loads(files["json"].read_text())["actuation"]
    G = np.array(rec["rotors_from_commands"])
    assert rec["mode"] == "module-thrust" and len(rec["commands"]) == prob.n_modules + 3
    assert _rel(G @ np.array(rec["command_hover"]), ev.ubar) < 1e-12
    assert _rel(G @ np.array(rec["command_gain"]), ev.K) < 1e-12


def test_study_cases_take_the_actuation(tmp_path):
    from casadi_codesign.errors import StudyFileError
    from casadi_codesign.study.execute import build_case_problem
    from casadi_codesign.study.spec import load_study_file

    good = tmp_path / "s.toml"
    good.write_text('[study]\nname = "a"\n[grid]\npayload = ["panel-b"]\nactuation = ["rotors", "module-thrust"]\n')
    study = load_study_file(good)
    defs = [c.definition for c in study.cases]
    assert "actuation" not in defs[0] and defs[1]["actuation"] == "module-thrust"
    payload, _ = load_payload("panel-b")
    assert build_case_problem(defs[1], payload).actuation == "module-thrust"
    bad = tmp_path / "b.toml"
    bad.write_text('[study]\nname = "b"\n[defaults]\nactuation = "thrust"\n')
    with pytest.raises(StudyFileError, match="actuation must be one of"):
        load_study_file(bad)


def test_fixed_gain_scenarios_respect_the_allocation(problems):
    """A heavier payload flown with the nominal gain: the steady thrust stays in the allocation's range."""
    from casadi_codesign.cost.robust import fixed_gain_scenario, scenario_problem
    from casadi_codesign.payload.uncertainty import Scenario

    prob = problems["panel-b"]["module-collective"]
    ev = prob.evaluate(prob.evenly_spaced())
    scen = Scenario(mass=prob.payload.mass * 1.2, com_offset=(0.02, -0.01), inertia_scale=1.1)
    perturbed = scenario_problem(prob, scen)
    res = fixed_gain_scenario(ev, perturbed.model, scen)
    assert res.stable and res.equilibrium_residual < 1e-10
    G = ev.allocation
    assert _rel(G @ np.linalg.lstsq(G, res.thrust, rcond=None)[0], res.thrust) < 1e-10
    assert replace(prob, actuation="rotors").actuation == "rotors"
