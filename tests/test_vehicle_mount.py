"""The mount: module poses on the parallel curve (normal) or the ray (ray), checked against shapely.

Independent references: shapely's point–polygon distances and nearest points (the
normal mount's centre is exactly the rod length from the payload, its foot the nearest
point), the ray–outline crossing of :func:`ray_exit_distance`, central finite
differences of the CasADi expressions, and the analytic clearance bound of the
buildable-by-construction argument (:mod:`casadi_codesign.vehicle.mount`).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import shapely
import shapely.ops

from casadi_codesign import Payload, Problem, load_payload
from casadi_codesign.errors import ParameterError
from casadi_codesign.payload.geometry import ray_exit_distance
from casadi_codesign.vehicle import ThrustModule
from casadi_codesign.vehicle.mount import mount_breakpoints, mount_function, mount_poses

from _polygons import random_polygon

PRESETS = ("panel-a", "panel-b", "panel-c", "pallet", "platform")


def random_convex(rng: np.random.Generator, vertices: int = 7) -> Payload:
    """The convex hull of random points, about 0.4–1 m across."""
    pts = rng.uniform(-0.5, 0.5, (vertices * 3, 2)) * rng.uniform(0.4, 1.0, 2)
    hull = shapely.MultiPoint(pts).convex_hull
    return Payload.from_polygon(np.asarray(hull.exterior.coords), 0.01, 1.0, name="random-convex")


def _angle_diff(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


@pytest.mark.wheel
@pytest.mark.parametrize("name", PRESETS)
def test_normal_mount_centre_is_rod_length_from_the_payload(name):
    payload, _ = load_payload(name)
    rod = 0.25
    theta = np.linspace(0.0, 2 * np.pi, 1440, endpoint=False)
    poses = mount_poses(theta, payload.outline, rod, "normal")
    poly = shapely.Polygon(payload.outline)
    centre_dist = np.array([poly.distance(shapely.Point(c)) for c in poses.centres])
    np.testing.assert_allclose(centre_dist, rod, rtol=0, atol=1e-12)
    # The centre is on the ray at theta, the foot on the outline, the rod of length L from the foot.
    np.testing.assert_allclose(_angle_diff(np.arctan2(poses.centres[:, 1], poses.centres[:, 0]), theta), 0, atol=1e-12)
    foot_dist = np.array([poly.exterior.distance(shapely.Point(f)) for f in poses.feet])
    np.testing.assert_allclose(foot_dist, 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(poses.centres - poses.feet, axis=1), rod, rtol=1e-12)
    rod_dir = np.arctan2(*(poses.centres - poses.feet).T[::-1])
    np.testing.assert_allclose(_angle_diff(rod_dir, poses.rod_yaw), 0, atol=1e-9)
    # The foot is the nearest point of the payload (shapely), where that is unique.
    nearest = np.array(
        [np.asarray(shapely.ops.nearest_points(poly.exterior, shapely.Point(c))[0].coords[0]) for c in poses.centres]
    )
    np.testing.assert_allclose(nearest, poses.feet, atol=1e-9)
    # The outermost crossing: no point of the ray beyond the centre is within L of the payload.
    beyond = poses.centres * (1 + 1e-6)
    assert min(poly.distance(shapely.Point(c)) for c in beyond) > rod


def test_normal_mount_is_the_outer_boundary_of_the_buffer():
    """Against shapely's buffer of the payload by the rod: the centre lies on its outer ring."""
    for name in ("panel-b", "panel-c"):
        payload, _ = load_payload(name)
        grown = shapely.Polygon(payload.outline).buffer(0.25, quad_segs=2048)
        ring = shapely.Polygon(grown.exterior)
        theta = np.linspace(0.0, 2 * np.pi, 720, endpoint=False)
        poses = mount_poses(theta, payload.outline, 0.25)
        d = np.array([ring.exterior.distance(shapely.Point(c)) for c in poses.centres])
        assert d.max() < 1e-6  # the buffer's arcs are polygons: 1 - cos(pi / 4096) of 0.25 m


@pytest.mark.parametrize("name", PRESETS)
def test_ray_mount_is_the_exit_distance_plus_the_rod(name):
    payload, _ = load_payload(name)
    theta = np.linspace(0.0, 2 * np.pi, 721)
    poses = mount_poses(theta, payload.outline, 0.3, "ray")
    np.testing.assert_allclose(poses.reach, ray_exit_distance(theta, payload.outline) + 0.3, rtol=1e-14)
    np.testing.assert_array_equal(poses.rod_yaw, theta)


@pytest.mark.parametrize("mount", ["normal", "ray"])
def test_symbolic_pose_equals_numpy(mount):
    rng = np.random.default_rng(3)
    for payload in [load_payload(n)[0] for n in PRESETS] + [random_polygon(rng), random_convex(rng)]:
        theta = rng.uniform(-2 * np.pi, 2 * np.pi, 400)
        f = mount_function(payload.outline, 0.25, mount)
        reach, yaw = (o.full().ravel() for o in f.map(theta.size)(theta.reshape(1, -1)))
        poses = mount_poses(theta, payload.outline, 0.25, mount)
        np.testing.assert_allclose(reach, poses.reach, rtol=1e-13)
        assert _angle_diff(yaw, poses.rod_yaw).max() < 1e-12


def _clearance_grid(problem, step_deg=0.1):
    phi = np.radians(np.arange(0.0, 360.0, step_deg))
    return phi, problem.single_module_clearance(phi)[1]


@pytest.mark.parametrize("name", ["panel-a", "platform", "pallet"])
def test_one_module_clears_convex_presets_at_every_angle(name):
    payload, n = load_payload(name)
    problem = Problem(payload, n or 4)
    phi, clear = _clearance_grid(problem)
    # The argument of the module docstring: clearance >= L - straight_edge_rod at every angle.
    bound = problem.module.rod_length - problem.module.straight_edge_rod()
    assert clear.min() >= bound - 1e-12, (np.degrees(phi[np.argmin(clear)]), clear.min())
    # ... and it is attained on a straight edge (the bound is tight, not vacuous).
    assert clear.min() <= bound + 1e-9


def test_one_module_clears_random_convex_polygons_at_every_angle():
    rng = np.random.default_rng(11)
    for _ in range(6):
        payload = random_convex(rng, int(rng.integers(3, 12)))
        problem = Problem(payload, 4)
        phi, clear = _clearance_grid(problem)
        bound = problem.module.rod_length - problem.module.straight_edge_rod()
        assert clear.min() >= bound - 1e-12
        # Yet the ray mount excludes angles on the same outline (the rods tilt off the edges).
        ray = Problem(payload, 4, module=ThrustModule(mount="ray"))
        assert (ray.single_module_clearance(phi)[1] < 0).any()


def test_shorter_rod_than_the_straight_edge_rod_is_not_buildable_on_an_edge():
    """The bound is also necessary: below it a module square to an edge hits the payload."""
    payload, _ = load_payload("panel-a")
    module = ThrustModule(rod_length=0.2)  # < 0.2382 m
    problem = Problem(payload, 4, module=module)
    phi, clear = _clearance_grid(problem, 1.0)
    np.testing.assert_allclose(clear.min(), 0.2 - module.straight_edge_rod(), atol=1e-12)


@pytest.mark.parametrize("name", ["panel-b", "panel-c"])
def test_concave_presets_exclude_only_angles_near_their_concave_corners(name):
    payload, n = load_payload(name)
    problem = Problem(payload, n or 4)
    phi, clear = _clearance_grid(problem)
    bad = clear < 0
    assert bad.mean() < 0.1
    if name == "panel-b":  # its notch is wider than two rods: modules near it still reach the payload
        assert bad.any()
    if not bad.any():
        return
    v = payload.outline
    e_prev, e_next = v - np.roll(v, 1, axis=0), np.roll(v, -1, axis=0) - v
    concave = v[e_prev[:, 0] * e_next[:, 1] - e_prev[:, 1] * e_next[:, 0] < 0]
    centres = problem.mount_poses(phi[bad]).centres
    near = np.linalg.norm(centres[:, None, :] - concave[None], axis=-1).min(axis=1)
    # Within the rod plus a module's footprint of a concave vertex.
    assert near.max() <= problem.module.rod_length + problem.module.footprint_radius + problem.module.rotor_gap


def test_centre_is_c1_across_the_arc_edge_transitions():
    """θ → centre is C¹ on a convex outline (AD derivative equal on both sides of every breakpoint)."""
    payload, _ = load_payload("pallet")
    rod = 0.25
    angle = ca.SX.sym("a")
    reach, yaw = mount_function(payload.outline, rod)(angle)
    centre = reach * ca.vertcat(ca.cos(angle), ca.sin(angle))
    f = ca.Function("c", [angle], [centre, ca.jacobian(centre, angle), ca.jacobian(yaw, angle)])
    breaks = mount_breakpoints(payload.outline, rod)
    assert breaks.size == 2 * len(payload.outline)  # both ends of every shifted edge
    jumps = []
    for b in breaks:
        left, right = f(b - 1e-9), f(b + 1e-9)
        np.testing.assert_allclose(left[0].full(), right[0].full(), atol=1e-8)
        np.testing.assert_allclose(left[1].full(), right[1].full(), rtol=1e-6, atol=1e-7)
        jumps.append(abs(float(left[2]) - float(right[2])))
    # The rod direction turns on the arcs only: its derivative jumps at each transition (a kink, not C¹).
    assert min(jumps) > 0.1


def test_model_derivatives_match_finite_differences_on_edges_and_arcs():
    """∂B/∂θ and ∂Bd/∂θ by CasADi AD against central differences, with modules on edges and on arcs."""
    payload, _ = load_payload("panel-a")
    problem = Problem(payload, 3)
    model = problem.model
    th = model.symbols["theta"]
    B = ca.substitute(model.expressions["B"], model.symbols["u"], ca.DM.ones(12) * 2.9)
    Bd = model.expressions["Bd"]
    f = ca.Function("f", [th], [ca.vec(B), ca.vec(Bd)])
    jf = ca.Function("jf", [th], [ca.jacobian(ca.vec(B), th), ca.jacobian(ca.vec(Bd), th)])
    breaks = mount_breakpoints(payload.outline, 0.25)
    # One module inside an arc cell, one on an edge, one near (not at) a transition.
    mids = 0.5 * (breaks + np.roll(breaks, -1) + 2 * np.pi * (np.arange(breaks.size) == breaks.size - 1))
    on_arc = mount_poses(mids, payload.outline, 0.25).piece >= len(payload.outline)
    arc_mid, edge_mid = mids[on_arc][0], mids[~on_arc][0]
    theta = np.array([arc_mid, edge_mid + 0.01, breaks[3] + 1e-3])
    h = 1e-6
    for out in range(2):
        fd = np.column_stack(
            [
                (f(theta + h * np.eye(3)[k])[out].full() - f(theta - h * np.eye(3)[k])[out].full()).ravel() / (2 * h)
                for k in range(3)
            ]
        )
        ad = jf(theta)[out].full()
        np.testing.assert_allclose(ad, fd, rtol=1e-6, atol=1e-7 * max(1.0, np.abs(ad).max()))


def test_mount_is_validated_and_recorded():
    with pytest.raises(ParameterError, match="mount must be one of"):
        ThrustModule(mount="square")
    payload, _ = load_payload("panel-b")
    ev = Problem(payload, 3).evaluate(np.radians([90.0, 210.0, 330.0]))
    d = ev.to_dict(matrices=False)
    assert d["mount"] == "normal" and d["problem"]["module"]["mount"] == "normal"
    feet, centres = np.asarray(d["attachment_points"]), np.asarray(d["module_centres"])
    poly = shapely.Polygon(d["payload_outline"])
    # From the JSON alone: feet on the outline, rods of the recorded length square to the outline.
    assert max(poly.exterior.distance(shapely.Point(f)) for f in feet) < 1e-12
    np.testing.assert_allclose(np.linalg.norm(centres - feet, axis=1), d["rod_length"], rtol=1e-12)
    for c in centres:
        assert abs(poly.distance(shapely.Point(c)) - d["rod_length"]) < 1e-12
