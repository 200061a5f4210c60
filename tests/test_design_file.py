"""Design files: the JSON ``optimize`` writes rebuilds its problem and drives the other commands."""

from __future__ import annotations

import json

import numpy as np
import pytest

from casadi_codesign import DesignFileError, Payload, Problem, ThrustModule, load_payload
from casadi_codesign.cli import main
from casadi_codesign.design_file import load_design

from conftest import rel_close

PALLET = """\
[payload]
name = "crate"
vertices = [[0.0, 0.0], [0.9, 0.0], [0.9, 0.6], [0.0, 0.6]]
thickness = 0.01
mass = 1.1
modules = 4
"""


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path_factory.getbasetemp() / "design-cache"))


def _json(path):
    return json.loads(path.read_text())


def test_optimize_design_drives_evaluate_simulate_codegen(tmp_path, capsys):
    a = tmp_path / "a.json"
    assert (
        main(
            [
                "optimize",
                "--payload",
                "panel-b",
                "--thrust-max",
                "5.0",
                "--starts",
                "1",
                "--no-plot",
                "--quiet",
                "--json",
                str(a),
            ]
        )
        == 0
    )
    opt = _json(a)
    theta, margin = np.array(opt["theta"]), opt["margin"]
    assert opt["problem"]["payload"] == {"preset": "panel-b"}
    # Independent rebuild of the same problem by hand: the design's theta has the recorded margin.
    payload, n = load_payload("panel-b")
    by_hand = Problem(payload, n, module=ThrustModule(thrust_max=5.0)).evaluate(theta)
    assert rel_close(by_hand.margin_closed_form, margin, 1e-12)

    e = tmp_path / "e.json"
    assert main(["evaluate", "--design", str(a), "--json", str(e)]) == 0
    ev = _json(e)
    assert ev["theta"] == opt["theta"]
    assert rel_close(ev["margin_closed_form"], margin, 1e-12) and rel_close(ev["margin_qp"], margin, 1e-7)
    assert "design file" in capsys.readouterr().out

    s = tmp_path / "s.json"
    assert (
        main(
            ["simulate", "--design", str(a), "--duration", "0.5", "--noise-intensity", "0", "--quiet", "--json", str(s)]
        )
        == 0
    )
    sim = _json(s)
    assert sim["theta"] == opt["theta"] and rel_close(sim["design_margin"], margin, 1e-12)
    assert sim["design_file"] == str(a) and sim["design_note"] == []

    c = tmp_path / "c.json"
    assert main(["codegen", "--design", str(a), "--cflags=-O0", "--out", str(tmp_path / "gen"), "--json", str(c)]) == 0
    gen = _json(c)
    assert gen["check"]["theta"] == opt["theta"]
    assert rel_close(gen["check"]["margin_c"], margin, 1e-9) and rel_close(gen["check"]["margin_python"], margin, 1e-12)
    assert "compiling the generated cost" in capsys.readouterr().err

    # The evaluate JSON is a design file too, and --theta overrides the design's layout on the same problem.
    # Writing it over the design it reads is refused (the output would destroy the input).
    assert main(["evaluate", "--design", str(e), "--theta-deg", "90,195,345", "--json", str(e)]) == 2
    assert "--design" in capsys.readouterr().err
    e2 = tmp_path / "e2.json"
    assert main(["evaluate", "--design", str(e), "--theta-deg", "90,195,345", "--json", str(e2)]) == 0
    assert rel_close(
        _json(e2)["margin"],
        Problem(payload, n, module=ThrustModule(thrust_max=5.0))
        .evaluate(np.radians([90, 195, 345]), backend="qp")
        .margin,
        1e-12,
    )


def test_design_refuses_changed_or_missing_payload_file(tmp_path, capsys, monkeypatch):
    toml = tmp_path / "crate.toml"
    toml.write_text(PALLET)
    e = tmp_path / "e.json"
    monkeypatch.chdir(tmp_path)
    assert main(["evaluate", "--payload", "crate.toml", "--theta-deg", "45,135,225,315", "--json", str(e)]) == 0
    rec = _json(e)["problem"]["payload"]
    assert rec["path"] == str(toml.resolve()) and len(rec["sha256"]) == 64
    monkeypatch.chdir(tmp_path.parent)  # read back from elsewhere: the file is found by its recorded path
    assert main(["evaluate", "--design", str(e)]) == 0
    capsys.readouterr()

    toml.write_text(PALLET.replace("mass = 1.1", "mass = 1.3"))
    assert main(["evaluate", "--design", str(e)]) == 2
    err = capsys.readouterr().err
    assert "changed since the design was written" in err and str(toml.resolve()) in err
    assert len(err.strip().splitlines()) == 1

    toml.unlink()
    assert main(["simulate", "--design", str(e), "--duration", "0.1", "--quiet"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_design_refuses_problem_options_and_a_tampered_problem(tmp_path, capsys):
    e = tmp_path / "e.json"
    assert main(["evaluate", "--payload", "panel-c", "--theta", "0.7854,2.6705,5.1836", "--json", str(e)]) == 0
    capsys.readouterr()
    assert main(["evaluate", "--design", str(e), "--payload", "panel-a", "--rod-length", "0.3"]) == 2
    err = capsys.readouterr().err
    assert "--payload, --rod-length cannot be combined with --design" in err

    data = _json(e)
    data["problem"]["module"]["thrust_max"] = 6.0  # edited by hand: no longer the problem that was solved
    e.write_text(json.dumps(data))
    with pytest.raises(DesignFileError, match=r"module\.thrust_max: recorded 4\.32, now 6\.0"):
        load_design(e)
    (tmp_path / "x.json").write_text(json.dumps({"theta": [1, 2, 3]}))
    assert main(["codegen", "--design", str(tmp_path / "x.json")]) == 2
    assert "no 'problem' and 'theta' entries" in capsys.readouterr().err


def test_design_of_a_python_polygon_payload_round_trips(tmp_path):
    payload = Payload.from_polygon([[0, 0], [0.6, 0], [0.6, 0.4], [0.2, 0.5]], 0.01, 0.9, name="kite")
    problem = Problem(payload, 3, module=ThrustModule(rod_length=0.25), disturbance="physical")
    theta = np.array([0.3, 2.2, 4.1])
    ev = problem.evaluate(theta)
    path = tmp_path / "kite.json"
    path.write_text(json.dumps(ev.to_dict(matrices=False)))
    loaded = load_design(path)
    got, want = (json.loads(json.dumps(p.describe())) for p in (loaded.problem, problem))
    for key in ("outline", "inertia", "com"):
        np.testing.assert_allclose(got["payload"].pop(key), want["payload"].pop(key), rtol=1e-12, atol=1e-15)
    assert got == want
    np.testing.assert_array_equal(loaded.theta, theta)
    again = loaded.problem.evaluate(loaded.theta)
    assert loaded.check_margin(again.margin_closed_form) is None
    assert rel_close(again.h2_cost, ev.h2_cost, 1e-12)
    assert "differs" in loaded.check_margin(again.margin_closed_form * (1 + 1e-6))


def test_mount_is_recorded_and_files_without_it_are_the_ray_mount(tmp_path, capsys):
    """A design file records the mount; one written before the mount existed rebuilds on the ray mount."""
    ray = tmp_path / "ray.json"
    assert (
        main(["evaluate", "--payload", "panel-c", "--mount", "ray", "--theta-deg", "90,225,325", "--json", str(ray)])
        == 0
    )
    normal = tmp_path / "normal.json"
    assert main(["evaluate", "--payload", "panel-c", "--theta-deg", "90,225,325", "--json", str(normal)]) == 0
    capsys.readouterr()
    d_ray, d_normal = _json(ray), _json(normal)
    assert d_ray["mount"] == "ray" and d_normal["mount"] == "normal"
    assert d_ray["margin"] != d_normal["margin"]  # the two mounts put the modules elsewhere
    assert load_design(normal).problem.module.mount == "normal"
    # The same file as an earlier version wrote it: no mount anywhere in its problem entry.
    legacy = json.loads(ray.read_text())
    del legacy["problem"]["module"]["mount"]
    if "description" in legacy["problem"]:
        del legacy["problem"]["description"]["module"]["mount"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(legacy))
    loaded = load_design(old)
    assert loaded.problem.module.mount == "ray"
    assert rel_close(loaded.problem.evaluate(loaded.theta).margin, d_ray["margin"], 1e-12)


def test_ray_mount_reproduces_the_earlier_corner_optimum(capsys):
    """--mount ray: panel-a's optimum is the corners at the margin the ray mount always gave (0.264793)."""
    payload, n = load_payload("panel-a")
    ray = Problem(payload, n, module=ThrustModule(mount="ray"))
    corners = np.radians([45.0, 135.0, 225.0, 315.0])
    assert abs(ray.evaluate(corners).margin - 0.264793) < 5e-7
    from casadi_codesign import formulations

    d = formulations.solve(ray, "nelder-mead", starts=2, seed=0)
    assert d.ok and abs(d.margin - ray.evaluate(corners).margin) <= 1e-7 * d.margin
    assert np.max(np.abs(np.angle(np.exp(1j * (np.sort(np.mod(d.theta, 2 * np.pi)) - corners))))) < 1e-4
