"""Keep-out geometry: every layout the optimizers call ok can be built, checked from the JSON alone.

The independent check (:func:`independent_check`) uses only the JSON fields
``payload_outline``, ``rotor_positions``, ``module_centres``, ``propeller_radius`` and
``rotor_gap``, and shapely: rotor disks as buffered points, arms as segments.  It does
not call the package's clearance code.
"""

from __future__ import annotations

import json
import math

import casadi as ca
import numpy as np
import pytest
import scipy.linalg
import shapely

from casadi_codesign import Payload, Problem, formulations, load_payload
from casadi_codesign.cli.main import main
from casadi_codesign.errors import ParameterError
from casadi_codesign.files import to_jsonable
from casadi_codesign.vehicle import ThrustModule
from casadi_codesign.vehicle.keepout import keepout_constraints

TOL = 1e-7  # m: the independent check's tolerance (shapely's buffer polygons are exact to ~1e-9 at 1024 segments)


def independent_check(data: dict) -> dict:
    """Clearances (m) computed from the JSON alone: disks and arms against the outline, disks against each other."""
    outline = shapely.Polygon(data["payload_outline"])
    rotors = np.asarray(data["rotor_positions"])
    centres = np.asarray(data["module_centres"])
    r = data["propeller_radius"]
    gap = data["rotor_gap"]
    n = len(centres)
    assert rotors.shape == (4 * n, 2)
    to_payload = []
    for i in range(n):
        for j in range(4):
            p = rotors[4 * i + j]
            disk = shapely.Point(p).buffer(r, quad_segs=256)
            arm = shapely.LineString([centres[i], p])
            # Overlap counts as negative: depth of the rotor centre inside plus the radius.
            if disk.intersects(outline):
                to_payload.append(-max(r - outline.exterior.distance(shapely.Point(p)), 1e-12))
            else:
                to_payload.append(disk.distance(outline) - gap)
            to_payload.append(arm.distance(outline) - gap if not arm.intersects(outline) else -1.0)
    between = math.inf
    for i in range(n):
        for k in range(i + 1, n):
            for a in rotors[4 * i : 4 * i + 4]:
                for b in rotors[4 * k : 4 * k + 4]:
                    between = min(between, float(np.linalg.norm(a - b)) - 2 * r)
    return {"payload": min(to_payload), "between_modules": between}


def as_json(design_or_eval) -> dict:
    return json.loads(json.dumps(to_jsonable(design_or_eval.to_dict(matrices=True))))


def assert_buildable_from_json(data: dict) -> None:
    check = independent_check(data)
    assert check["payload"] >= -TOL, check
    assert check["between_modules"] >= -TOL, check
    # The package's exact clearance is never more optimistic than the independent one (its hub
    # disk is a cover of the arms' inner halves, so it can only be smaller).
    assert data["payload_clearance"] <= check["payload"] + TOL


def random_polygon(kind: str, rng: np.random.Generator) -> np.ndarray:
    """A random simple polygon (m): convex, concave (star-shaped) or a rectangle with a notch."""
    if kind == "convex":
        phi = np.sort(rng.uniform(0, 2 * np.pi, 7))
        pts = np.column_stack([rng.uniform(0.25, 0.4) * np.cos(phi), rng.uniform(0.2, 0.35) * np.sin(phi)])
        hull = shapely.MultiPoint(pts).convex_hull
        return np.asarray(hull.exterior.coords)[:-1]
    if kind == "concave":
        phi = np.linspace(0, 2 * np.pi, 9, endpoint=False) + rng.uniform(0, 0.3)
        rad = rng.uniform(0.15, 0.35, phi.size)
        return np.column_stack([rad * np.cos(phi), rad * np.sin(phi)])
    w, h = rng.uniform(0.4, 0.7), rng.uniform(0.35, 0.6)
    nw, nd = rng.uniform(0.1, 0.4) * w, rng.uniform(0.2, 0.5) * h
    x0 = rng.uniform(0.1 * w, 0.9 * w - nw)
    return np.array([(0, 0), (w, 0), (w, h), (x0 + nw, h), (x0 + nw, h - nd), (x0, h - nd), (x0, h), (0, h)])


# ---------------------------------------------------------------------- the geometry itself
def test_default_rod_clears_a_straight_edge_and_is_derived_from_the_module():
    m = ThrustModule()
    assert m.straight_edge_rod() == pytest.approx(0.165 * math.cos(math.pi / 4) + 0.203 / 2 + 0.02, rel=1e-12)
    assert m.rod_length >= m.straight_edge_rod()
    # A module square to panel-a's edge (theta = 0) with exactly that rod clears by exactly the gap.
    payload, _ = load_payload("panel-a")
    prob = Problem(payload.with_mass(0.3), 1, module=ThrustModule(rod_length=m.straight_edge_rod()))
    data = as_json(prob.evaluate([0.0]))
    assert abs(independent_check(data)["payload"]) <= 1e-6
    assert abs(data["payload_clearance"]) <= 1e-9


def test_penalty_constraints_and_exact_clearance_agree_on_random_layouts():
    """Numpy penalty zero <=> CasADi constraint rows >= 0 <=> shapely clearance >= 0, on many layouts."""
    rng = np.random.default_rng(3)
    # Cases with angles where one module does not clear the payload: the ray mount, a rod shorter than
    # the straight-edge rod on the normal mount, and the notched panel-b on the default geometry.
    cases = (
        ("panel-a", ThrustModule(mount="ray")),
        ("panel-a", ThrustModule(rod_length=0.21)),
        ("panel-b", ThrustModule()),
        ("panel-c", ThrustModule(mount="ray")),
    )
    for name, module in cases:
        payload, n = load_payload(name)
        prob = Problem(payload, n, module=module)
        theta = ca.SX.sym("theta", n)
        geom = prob.model.geometry(theta)
        rows = ca.Function(
            "rows", [theta], [keepout_constraints(payload.outline, geom[0][:2, :], geom[1][:2, :], prob.module)]
        )
        agree = {True: 0, False: 0}
        _, fitting = prob.greedy_fit()
        for k in range(60):
            # Half near a buildable layout (mostly buildable), half uniform (mostly not).
            th = fitting[:n] + rng.normal(0, 0.03, n) if k % 2 else rng.uniform(0, 2 * np.pi, n)
            report = prob.clearance_report(th)
            exact_ok = report.payload_clearance >= 0
            assert (float(np.min(rows(th).full())) >= 0) == exact_ok
            assert (prob.keepout_penalty(th) == 0.0) == (exact_ok and report.spacing_clearance >= 0)
            agree[exact_ok] += 1
        assert agree[True] > 0 and agree[False] > 0  # both sides exercised


def test_constraint_jacobian_matches_finite_differences():
    payload, n = load_payload("panel-b")
    prob = Problem(payload, n)
    theta = ca.SX.sym("theta", n)
    geom = prob.model.geometry(theta)
    g = keepout_constraints(payload.outline, geom[0][:2, :], geom[1][:2, :], prob.module)
    jac = ca.Function("keepout_jacobian", [theta], [g, ca.jacobian(g, theta)])
    th = np.radians([31.0, 160.0, 262.0])  # away from outline vertex directions
    g0, J = (v.full() for v in jac(th))
    h = 1e-6
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        fd = (jac(th + e)[0].full() - jac(th - e)[0].full()) / (2 * h)
        assert np.max(np.abs(fd - J[:, i : i + 1])) <= 1e-6 * max(1.0, np.max(np.abs(J)))


def test_coincident_modules_are_not_feasible(tmp_path, capsys):
    path = tmp_path / "ev.json"
    assert main(["evaluate", "--theta", "0,0,3.1416,3.1416", "--json", str(path)]) == 0
    out = capsys.readouterr().out
    data = json.loads(path.read_text())
    assert data["feasible"] is False and data["buildable"] is False
    assert {(v["kind"], v["module"], v["other_module"]) for v in data["violations"]} == {
        ("spacing", 1, 2),
        ("spacing", 3, 4),
    }
    assert "feasible       NO" in out and "modules 1 and 2" in out
    assert independent_check(data)["between_modules"] < 0  # the independent check sees it too


def test_binding_variance_share_sums_to_one_and_matches_an_independent_lyapunov(tmp_path):
    path = tmp_path / "ev.json"
    assert main(["evaluate", "--payload", "panel-b", "--theta", "0.875,3.23,4.81", "--json", str(path)]) == 0
    data = json.loads(path.read_text())
    share = data["binding_variance_share"]
    assert list(share) == ["fx", "fy", "fz", "tx", "ty", "tz"]
    assert abs(sum(share.values()) - 1.0) <= 1e-12
    mats = {k: np.asarray(v) for k, v in data["matrices"].items()}
    k = data["binding_rotor"]
    Af = mats["A"] - mats["B"] @ mats["K"]
    for a, axis in enumerate(share):
        b = mats["Bd"][:, a : a + 1]
        S2a = scipy.linalg.solve_continuous_lyapunov(Af, -b @ b.T)
        part = float(mats["K"][k] @ S2a @ mats["K"][k]) / float(mats["Sigma_u"][k, k])
        assert abs(part - share[axis]) <= 1e-8, axis
    assert share["tz"] > 0.9  # the margin is a yaw metric


# ---------------------------------------------------------------------- optimizers return buildable layouts
def _small(formulation: str) -> dict:
    """Budgets that keep the default run cheap (one start, loose simplex tolerance)."""
    if formulation == "nelder-mead":
        return {"starts": 1, "restarts": 0, "max_evaluations": 400, "xatol": 1e-3, "fatol": 1e-6}
    return {"starts": 1, "max_iter": 100}


@pytest.mark.parametrize(
    "name, formulation",
    [
        ("panel-a", "nelder-mead"),
        ("panel-b", "nelder-mead"),
        ("panel-c", "nelder-mead"),
        ("panel-a", "ipopt-closed-form"),
        ("panel-c", "ipopt-closed-form"),
        ("panel-c", "ipopt-closed-form-callback"),
    ],  # panel-b's IPOPT run: mirror test
)
def test_optimize_ok_layouts_on_presets_are_buildable_from_json(name, formulation):
    payload, n = load_payload(name)
    design = formulations.solve(Problem(payload, n), formulation, seed=1, **_small(formulation))
    data = as_json(design)
    assert data["status"].startswith("ok"), data["message"]
    assert data["buildable"] is True and data["feasible"] is True
    assert_buildable_from_json(data)


@pytest.mark.parametrize(
    "kind, formulation", [("convex", "ipopt-closed-form"), ("concave", "nelder-mead"), ("notched", "ipopt-closed-form")]
)
def test_optimize_ok_layouts_on_random_polygons_are_buildable_from_json(kind, formulation):
    rng = np.random.default_rng({"convex": 11, "concave": 12, "notched": 13}[kind])
    payload = Payload.from_polygon(random_polygon(kind, rng), 0.008, 0.7, name=kind)
    data = as_json(formulations.solve(Problem(payload, 3), formulation, seed=0, **_small(formulation)))
    assert data["status"].startswith("ok"), data["message"]
    assert_buildable_from_json(data)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("kind", ["convex", "concave", "notched", "panel-a", "panel-b", "panel-c", "pallet"])
@pytest.mark.parametrize("formulation", ["nelder-mead", "ipopt-closed-form", "ipopt-kkt"])
def test_every_ok_layout_is_buildable_from_json(kind, seed, formulation):
    """Presets and random polygons, every formulation, several seeds: status ok implies buildable."""
    if kind in ("panel-a", "panel-b", "panel-c", "pallet"):
        payload, n = load_payload(kind)
    else:
        rng = np.random.default_rng(100 + seed)
        payload, n = Payload.from_polygon(random_polygon(kind, rng), 0.008, 0.7, name=kind), 3
    data = as_json(formulations.solve(Problem(payload, n), formulation, starts=3, seed=seed))
    if data["status"].startswith("ok"):
        assert_buildable_from_json(data)
    else:
        assert data["status"] == "infeasible" and data["message"]
        assert not data["feasible"]


def test_no_buildable_layout_says_so_and_exits_nonzero(tmp_path, capsys):
    """Six modules on panel-a pass the length bound but cannot be built: status, message, exit 1."""
    path = tmp_path / "opt.json"
    rc = main(
        [
            "optimize",
            "--payload",
            "panel-a",
            "--modules",
            "6",
            "--starts",
            "1",
            "--formulation",
            "ipopt-closed-form",
            "--json",
            str(path),
            "--no-plot",
            "--quiet",
        ]
    )
    captured = capsys.readouterr()
    data = json.loads(path.read_text())
    assert rc == 1
    assert data["status"] == "infeasible" and data["buildable"] is False
    assert "greedy placement" in data["message"] and "fits 5" in data["message"]
    assert "infeasible" in captured.err
    assert independent_check(data)["payload"] < 0 or independent_check(data)["between_modules"] < 0


def test_room_check_names_a_module_count_that_does_fit():
    payload, _ = load_payload("panel-a")
    with pytest.raises(ParameterError, match=r"too small for 8 modules") as info:
        Problem(payload, 8)
    fits = int(str(info.value).split("fits ")[1].split()[0])
    prob = Problem(payload, fits)
    count, theta = prob.greedy_fit()
    assert count == fits
    assert_buildable_from_json(as_json(prob.evaluate(theta)))


# ---------------------------------------------------------------------- panel B, default model
def _mirror(theta):
    """Panel B's mirror x -> -x maps theta to pi - theta (a symmetry of the problem)."""
    return np.sort(np.mod(np.pi - np.asarray(theta), 2 * np.pi))


def _set_distance(a, b):
    d = np.abs(np.angle(np.exp(1j * (np.sort(a)[:, None] - np.sort(b)[None, :]))))
    return float(d.min(axis=1).max())


def test_panel_b_default_optimum_is_not_mirror_symmetric():
    payload, n = load_payload("panel-b")
    prob = Problem(payload, n)
    design = formulations.solve(prob, "ipopt-closed-form", starts=1, seed=0)
    data = as_json(design)
    assert design.ok, design.message
    assert_buildable_from_json(data)
    theta = design.theta
    mirrored = _mirror(theta)
    # The mirror image is a layout of the same margin (so the mirror is a symmetry here) ...
    assert abs(prob.evaluate(mirrored).margin_closed_form - design.margin) <= 1e-9 * design.margin
    # ... but a different layout: the optimum comes as a mirror pair.
    assert _set_distance(theta, mirrored) > math.radians(5)
    # And every buildable mirror-symmetric layout (one module on the axis, at 90° or 270°, and a
    # pair at phi and pi - phi) on a 2° grid is worse than the optimum the search returned.
    phi = np.radians(np.arange(-89.0, 90.0, 2.0))
    fits = prob.single_module_clearance(phi)[1] >= 0  # both of a mirrored pair clear iff one does
    best_sym = -math.inf
    for axis in (np.pi / 2, 3 * np.pi / 2):
        for p in phi[fits]:
            th = np.array([axis, p, np.pi - p])
            if prob.buildable(th):
                ev = prob.evaluate(th)
                if ev.feasible:
                    best_sym = max(best_sym, ev.margin_closed_form)
    assert math.isfinite(best_sym)
    assert best_sym < design.margin - 1e-3
