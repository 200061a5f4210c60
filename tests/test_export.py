"""The export bundle: files written from a design file, read back by third-party parsers and checked by hand.

* ``assembly.urdf`` is parsed by urdf-parser-py: the links' masses, centres of mass and inertias,
  placed by chaining the parsed joints here and summed, give the package's total mass,
  centre of mass and inertia about ``O`` (from its CasADi model) to 1e-9; rotor frames sit at the
  package's rotor positions.
* ``assembly.xml`` is loaded by MuJoCo: mass, centre of mass, inertia, rotor sites, actuator
  gears and limits, and MuJoCo's own accelerations at random states and thrusts equal the
  package's nonlinear model.
* ``design.yaml`` and ``design.json`` hold one content; the mixer, hover wrench, rotor spread and
  inertia about ``O`` are recomputed here from their definitions; ``design.json`` is itself a design file.
* Bad inputs and outputs fail with the package's errors, exit status 2, and nothing written.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from casadi_codesign.cli.main import main
from casadi_codesign.design_file import load_design
from casadi_codesign.errors import DesignFileError, OutputError, ParameterError
from casadi_codesign.export import BUNDLE_FILES, export_design

DESIGNS = {
    # panel-b: non-convex outline, centre of mass off O, three modules on the parallel curve.
    "panel-b": ["--payload", "panel-b", "--theta-deg", "90,194.8,345.2"],
    # panel-a with aligned modules on the ray mount, a yaw offset-free but asymmetric layout.
    "panel-a-aligned": [
        "--payload",
        "panel-a",
        "--orientation",
        "aligned",
        "--mount",
        "ray",
        "--theta-deg",
        "10,100,200,290",
    ],
}


def _about_origin(J_com, mass, com):
    c = np.asarray(com, dtype=float)
    return np.asarray(J_com) + mass * (c @ c * np.eye(3) - np.outer(c, c))


@pytest.fixture(scope="module", params=sorted(DESIGNS))
def bundle(request, tmp_path_factory):
    """``(loaded design, its evaluation, bundle folder)``: evaluate --json, then export through the CLI."""
    folder = tmp_path_factory.mktemp(request.param)
    design = folder / "design-in.json"
    assert main(["evaluate", *DESIGNS[request.param], "--json", str(design)]) == 0
    out = folder / "bundle"
    assert main(["export", "--design", str(design), "--out", str(out)]) == 0
    loaded = load_design(design)
    return loaded, loaded.problem.evaluate(loaded.theta), out


def test_bundle_has_every_file_and_yaml_equals_json(bundle):
    import yaml

    _, _, out = bundle
    assert sorted(p.name for p in out.iterdir()) == sorted(BUNDLE_FILES.values())
    data = json.loads((out / "design.json").read_text())
    assert yaml.safe_load((out / "design.yaml").read_text()) == data
    assert data["files"] == {"urdf": "assembly.urdf", "mjcf": "assembly.xml"}


def _pose(origin) -> np.ndarray:
    """4x4 transform of a URDF ``<origin xyz rpy>``: ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (the URDF convention)."""
    r, p, y = origin.rpy if origin is not None else (0.0, 0.0, 0.0)
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry @ Rx
    T[:3, 3] = origin.xyz if origin is not None else (0.0, 0.0, 0.0)
    return T


def _link_poses(robot) -> dict:
    """Pose of every link in the root link's frame, by chaining the fixed joints' origins."""
    poses = {robot.get_root(): np.eye(4)}
    pending = list(robot.joints)
    while pending:
        joint = next(j for j in pending if j.parent in poses)
        assert joint.type == "fixed"
        poses[joint.child] = poses[joint.parent] @ _pose(joint.origin)
        pending.remove(joint)
    return poses


def _urdf(path):
    from urdf_parser_py.urdf import URDF

    return URDF.from_xml_string(path.read_text())


def _urdf_mass_properties(robot):
    """``(mass, com, inertia about O)`` of the links of a parsed URDF, summed here (parallel axes)."""
    poses = _link_poses(robot)
    mass, first, J_O = 0.0, np.zeros(3), np.zeros((3, 3))
    for link in robot.links:
        if link.inertial is None or link.inertial.mass == 0:
            continue
        T = poses[link.name] @ _pose(link.inertial.origin)  # the link's inertial frame in body axes
        R, p = T[:3, :3], T[:3, 3]
        i = link.inertial.inertia
        J = np.array([[i.ixx, i.ixy, i.ixz], [i.ixy, i.iyy, i.iyz], [i.ixz, i.iyz, i.izz]])
        m = link.inertial.mass
        mass += m
        first += m * p
        J_O += _about_origin(R @ J @ R.T, m, p)
    return mass, first / mass, J_O, poses


def test_urdf_read_back_gives_the_package_mass_properties(bundle):
    """urdf-parser-py's links and joints, chained and summed here: mass, com, inertia about O, rotors to 1e-9."""
    _, ev, out = bundle
    robot = _urdf(out / "assembly.urdf")
    assert robot.get_root() == "body"
    mass, com, J_O, poses = _urdf_mass_properties(robot)
    assert abs(mass - ev.mass) <= 1e-9 * ev.mass
    np.testing.assert_allclose(com, ev.com, rtol=0, atol=1e-9)
    expected = _about_origin(ev.inertia, ev.mass, ev.com)
    assert np.max(np.abs(J_O - expected)) <= 1e-9 * np.max(np.abs(expected))
    rotors = np.array([poses[f"rotor_{k}"][:3, 3] for k in range(ev.problem.n_inputs)])
    np.testing.assert_allclose(rotors, ev.rotor_positions.T, rtol=0, atol=1e-9)
    # Each rotor frame's z is the thrust axis: body z (no tilted rotors).
    for k in range(ev.problem.n_inputs):
        np.testing.assert_allclose(poses[f"rotor_{k}"][:3, 2], [0, 0, 1], atol=1e-12)


def test_the_check_can_fail(bundle, tmp_path):
    """A URDF with one module's mass changed by 1e-6 kg, or one module turned by 1e-6 rad, is caught."""
    _, ev, out = bundle
    text = (out / "assembly.urdf").read_text()
    mq = ev.problem.module.mass
    heavier = text.replace(f'<mass value="{mq!r}"/>', f'<mass value="{mq + 1e-6!r}"/>', 1)
    assert heavier != text
    (tmp_path / "heavier.urdf").write_text(heavier)
    mass, *_ = _urdf_mass_properties(_urdf(tmp_path / "heavier.urdf"))
    assert abs(mass - ev.mass) > 1e-9 * ev.mass
    robot = _urdf(out / "assembly.urdf")
    joint = robot.joint_map["module_0_joint"]
    joint.origin.rpy = [0.0, 0.0, joint.origin.rpy[2] + 1e-6]
    poses = _link_poses(robot)
    assert np.max(np.abs(poses["rotor_0"][:3, 3] - ev.rotor_positions[:, 0])) > 1e-9


def test_design_record_recomputed_from_definitions(bundle):
    """Rotors, gain, hover thrust, mixer, spread and inertia about O, each recomputed from its definition."""
    _, ev, out = bundle
    data = json.loads((out / "design.json").read_text())
    prob, g = ev.problem, ev.problem.model.gravity
    rotors = data["rotors"]
    pos = np.array([r["position"] for r in rotors])
    spin = np.array([r["spin"] for r in rotors], dtype=float)
    np.testing.assert_array_equal(pos, ev.rotor_positions.T)
    assert set(spin) == {-1.0, 1.0} and all(r["yaw_drag"] == prob.module.yaw_drag for r in rotors)
    assert all(r["thrust_min"] == prob.u_min and r["thrust_max"] == prob.u_max for r in rotors)
    # Modules: rotors at arm length from their centre, and the centres at rod length from their attachment points.
    for mod in data["modules"]:
        centre = np.array(mod["centre"])
        for k in mod["rotors"]:
            assert abs(np.linalg.norm(pos[k, :2] - centre[:2]) - prob.module.arm_length) < 1e-12
        assert abs(np.linalg.norm(centre[:2] - np.array(mod["attachment_point"])) - prob.module.rod_length) < 1e-9
    # Wrench map from its definition: [sum u; y u; -x u; kappa s u].
    M = np.vstack([np.ones(len(rotors)), pos[:, 1], -pos[:, 0], prob.module.yaw_drag * spin])
    mixer = np.array(data["mixer"]["rotors_from_wrench"])
    np.testing.assert_allclose(np.array(data["mixer"]["wrench_map"]), M, rtol=0, atol=1e-15)
    np.testing.assert_allclose(M @ mixer, np.eye(4), atol=1e-12)
    c = np.array(data["mass_properties"]["com"])
    hover = ev.mass * g * np.array([1.0, c[1], -c[0], 0.0])
    np.testing.assert_allclose(mixer @ hover, data["control"]["ubar"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(data["control"]["ubar"], ev.ubar, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.array(data["control"]["K"]), ev.K)
    sigma = np.sqrt(np.diag(ev.K @ ev.S2 @ ev.K.T))
    np.testing.assert_allclose(data["prediction"]["thrust_std_unit_intensity"], sigma, rtol=1e-9)
    s = data["noise"]["nominal_intensity"]
    np.testing.assert_allclose([r["thrust_std_nominal"] for r in rotors], sigma * np.sqrt(s), rtol=1e-9)
    J_O = np.array(data["mass_properties"]["inertia_about_origin"])
    np.testing.assert_allclose(J_O, _about_origin(ev.inertia, ev.mass, ev.com), rtol=1e-12, atol=1e-15)
    assert data["state"]["order"] == ["x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r"]
    assert len(data["state"]["units"]) == 12


def test_bundle_design_json_is_a_design_file(bundle):
    loaded, ev, out = bundle
    again = load_design(out / "design.json")
    np.testing.assert_array_equal(again.theta, loaded.theta)
    assert again.problem.describe() == loaded.problem.describe()
    assert again.check_margin(ev.margin_closed_form) is None


def test_mjcf_loads_with_the_package_mass_properties_and_actuators(bundle):
    mujoco = pytest.importorskip("mujoco")
    _, ev, out = bundle
    model = mujoco.MjModel.from_xml_path(str(out / "assembly.xml"))
    body = model.body("assembly").id
    assert abs(model.body_mass[body] - ev.mass) <= 1e-12 * ev.mass
    np.testing.assert_allclose(model.body_ipos[body], ev.com, rtol=0, atol=1e-12)
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, model.body_iquat[body])
    R = R.reshape(3, 3)
    J = R @ np.diag(model.body_inertia[body]) @ R.T
    assert np.max(np.abs(J - ev.inertia)) <= 1e-9 * np.max(np.abs(ev.inertia))
    n_u = ev.problem.n_inputs
    assert model.nu == n_u
    spins = ev.problem.model.spins
    for k in range(n_u):
        np.testing.assert_allclose(model.site(f"rotor_{k}").pos, ev.rotor_positions[:, k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            model.actuator(f"rotor_{k}").gear, [0, 0, 1, 0, 0, ev.problem.module.yaw_drag * spins[k]], atol=1e-15
        )
        np.testing.assert_allclose(model.actuator(f"rotor_{k}").ctrlrange, [ev.problem.u_min, ev.problem.u_max])


def test_mjcf_accelerations_equal_the_package_model(bundle):
    """MuJoCo's qacc at random states and thrusts equals the package's dynamics (p̈ of O, body ω̇)."""
    mujoco = pytest.importorskip("mujoco")
    from casadi_codesign.simulation.mujoco_engine import rpy_to_quaternion

    _, ev, out = bundle
    model = mujoco.MjModel.from_xml_path(str(out / "assembly.xml"))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(7)
    prob = ev.problem
    for _ in range(5):
        x = np.concatenate([rng.normal(size=3), rng.normal(size=3), rng.uniform(-0.5, 0.5, 3), rng.normal(size=3)])
        u = rng.uniform(prob.u_min, prob.u_max, prob.n_inputs)
        data.qpos[:3], data.qpos[3:7] = x[:3], rpy_to_quaternion(x[6:9])
        data.qvel[:3], data.qvel[3:6] = x[3:6], x[9:12]
        data.ctrl[:] = u
        mujoco.mj_forward(model, data)
        xdot = prob.model.dynamics(x, u, np.zeros(6), ev.theta).full().ravel()
        np.testing.assert_allclose(data.qacc[:3], xdot[3:6], rtol=0, atol=1e-9)
        np.testing.assert_allclose(data.qacc[3:6], xdot[9:12], rtol=0, atol=1e-9)


# ---------------------------------------------------------------------- errors and outputs
@pytest.fixture(scope="module")
def design_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("design") / "d.json"
    assert main(["evaluate", "--payload", "panel-a", "--theta-deg", "0,90,180,270", "--json", str(path)]) == 0
    return path


def test_cli_errors_are_one_line_and_status_2(design_file, tmp_path, capsys):
    cases = [
        (["--design", str(tmp_path / "missing.json"), "--out", str(tmp_path / "a")], "missing.json"),
        (["--design", str(design_file), "--out", str(design_file)], "is a file, not a folder"),
        (["--design", str(design_file), "--out", str(tmp_path / "b"), "--timestep", "-1"], "--timestep"),
    ]
    for argv, needle in cases:
        capsys.readouterr()
        assert main(["export", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and len(err.splitlines()) <= 2, err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_design_file_is_never_overwritten(design_file, tmp_path, capsys):
    folder = tmp_path / "here"
    folder.mkdir()
    target = folder / "design.json"
    target.write_bytes(design_file.read_bytes())
    before = target.read_bytes()
    assert main(["export", "--design", str(target), "--out", str(folder)]) == 2
    assert "is the file given as --design" in capsys.readouterr().err
    assert target.read_bytes() == before and sorted(p.name for p in folder.iterdir()) == ["design.json"]


def test_python_errors_name_the_value():
    with pytest.raises(ParameterError, match="cannot export a int"):
        export_design(3, "/nonexistent-never-written")
    with pytest.raises(DesignFileError):
        export_design("/nonexistent/file.json", "/nonexistent-never-written")


def test_a_failed_write_leaves_no_partial_bundle(design_file, tmp_path, monkeypatch):
    """The URDF cannot be written: the files written before it are removed (new) or restored (replaced)."""
    from casadi_codesign.export import bundle as bundle_module

    out = tmp_path / "bundle"
    out.mkdir()
    (out / "design.yaml").write_text("old yaml\n")
    real = bundle_module.atomic_write_bytes

    def failing(path, data):
        if str(path).endswith(".urdf"):
            raise OutputError(f"cannot write {str(path)!r}: no space left on device")
        return real(path, data)

    monkeypatch.setattr(bundle_module, "atomic_write_bytes", failing)
    with pytest.raises(OutputError, match="assembly.urdf"):
        export_design(design_file, out)
    assert sorted(p.name for p in out.iterdir()) == ["design.yaml"]
    assert (out / "design.yaml").read_text() == "old yaml\n"


def test_export_json_summary(design_file, tmp_path):
    out, summary = tmp_path / "b", tmp_path / "s.json"
    assert main(["export", "--design", str(design_file), "--out", str(out), "--json", str(summary)]) == 0
    files = json.loads(summary.read_text())["files"]
    assert {k: v.rsplit("/", 1)[1] for k, v in files.items()} == BUNDLE_FILES


def test_every_field_of_the_record_is_documented(bundle):
    """docs/export.md names every key of design.json (top level, tables, module and rotor entries)."""
    from pathlib import Path

    _, _, out = bundle
    doc = (Path(__file__).resolve().parents[1] / "docs" / "export.md").read_text()
    data = json.loads((out / "design.json").read_text())
    keys = set(data) | set(data["modules"][0]) | set(data["rotors"][0])
    for key, value in data.items():
        if isinstance(value, dict) and key not in ("problem", "source"):
            keys |= set(value)
    keys |= set(data["source"])
    missing = sorted(k for k in keys if f"`{k}`" not in doc)
    assert not missing, f"docs/export.md does not explain {missing}"
