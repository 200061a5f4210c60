"""The CasADi model: Jacobians vs finite differences, hover equilibrium, physics of an offset centre of mass."""

import numpy as np
import pytest

from casadi_codesign import Payload, Problem, ThrustModule, load_payload
from casadi_codesign.vehicle.mount import mount_poses
from casadi_codesign.vehicle.rigid_body import RigidBodyModel, rotation_matrix


def _fd_jacobian(f, x0, h=1e-6):
    cols = []
    for i in range(x0.size):
        e = np.zeros_like(x0)
        e[i] = h
        cols.append((f(x0 + e) - f(x0 - e)) / (2 * h))
    return np.column_stack(cols)


@pytest.mark.parametrize(
    "name,theta",
    [
        ("panel-a", [0.3, 1.9, 3.0, 5.1]),  # asymmetric: centre of mass off O
        ("panel-b", [0.5, 2.0, 4.0]),
        ("panel-c", [0.2, 2.5, 4.4]),
    ],
)
@pytest.mark.parametrize("disturbance", ["unit", "physical"])
def test_jacobians_match_central_differences(name, theta, disturbance):
    payload, n = load_payload(name)
    prob = Problem(payload, n, disturbance=disturbance)
    th = np.array(theta)
    ubar, _ = prob.hover_thrust(th)
    A, B, Bd = (z.full() for z in prob.model.linearization(th, ubar))
    x0, d0 = np.zeros(12), np.zeros(6)
    f = prob.model.dynamics

    def fx(x):
        return f(x, ubar, d0, th).full().ravel()

    A_fd = _fd_jacobian(fx, x0)
    B_fd = _fd_jacobian(lambda u: f(x0, u, d0, th).full().ravel(), ubar)
    Bd_fd = _fd_jacobian(lambda d: f(x0, ubar, d, th).full().ravel(), d0)
    for J, J_fd in ((A, A_fd), (B, B_fd), (Bd, Bd_fd)):
        assert np.max(np.abs(J - J_fd)) <= 1e-7 * max(1.0, np.max(np.abs(J_fd)))
    com = prob.model.geometry(th)[2].full().ravel()
    assert np.linalg.norm(com[:2]) > 1e-3  # the layouts above really are asymmetric


def test_hover_is_an_equilibrium_and_unit_disturbance_is_the_papers():
    payload, n = load_payload("panel-c")
    prob = Problem(payload, n, disturbance="unit")
    th = np.array([0.2, 2.5, 4.4])
    ubar, res = prob.hover_thrust(th)
    xdot = prob.model.dynamics(np.zeros(12), ubar, np.zeros(6), th).full().ravel()
    assert np.max(np.abs(xdot)) <= 1e-12 and res <= 1e-12
    Bd = prob.model.linearization(th, ubar)[2].full()
    expected = np.zeros((12, 6))
    for row, col in ((3, 0), (4, 1), (5, 2), (9, 3), (10, 4), (11, 5)):
        expected[row, col] = 1.0
    assert np.array_equal(Bd, expected)


def test_symmetric_layout_input_matrix_is_analytic():
    """At a symmetric layout c = 0: z-acceleration 1/m per rotor, omega-dot = J^-1 [y, -x, kappa s]."""
    payload, n = load_payload("panel-a")
    prob = Problem(payload, n)
    th = np.pi / 4 + np.arange(4) * np.pi / 2
    ubar, _ = prob.hover_thrust(th)
    A, B, _ = (z.full() for z in prob.model.linearization(th, ubar))
    centres, rotors, com, J, mass = prob.model.geometry(th)
    rotors = rotors.full()
    assert np.allclose(com.full(), 0, atol=1e-14)
    m = prob.model.total_mass
    assert np.allclose(B[5], 1.0 / m, rtol=1e-12)
    torque_map = np.vstack([rotors[1], -rotors[0], prob.module.yaw_drag * prob.model.spins])
    assert np.allclose(B[9:12], np.linalg.solve(J.full(), torque_map), rtol=1e-10, atol=1e-12)
    # Gravity coupling of a hovering rigid body (paper eq. 1 linearized): xdd = g pitch, ydd = -g roll.
    assert A[3, 7] == pytest.approx(9.81) and A[4, 6] == pytest.approx(-9.81)
    assert m == pytest.approx(payload.mass + 4 * prob.module.mass)


def _rk4(f, x, h, steps):
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_offset_centre_of_mass_conserves_momentum_in_free_flight():
    """No gravity, no thrust: the centre of mass (not O) drifts uniformly and the world angular momentum is constant.

    This checks the O <-> centre-of-mass mapping of the dynamics independently of the
    equations used to build them.
    """
    payload, _ = load_payload("panel-c")
    model = RigidBodyModel(payload, ThrustModule(), 3, gravity=0.0)
    th = np.array([0.2, 2.5, 4.4])
    _, _, com, J, _ = model.geometry(th)
    com, J = com.full().ravel(), J.full()
    assert np.linalg.norm(com[:2]) > 0.01
    x0 = np.zeros(12)
    x0[3:6] = [0.1, -0.2, 0.05]
    x0[6:9] = [0.1, -0.05, 0.3]
    x0[9:12] = [0.4, -0.3, 0.8]
    u0, d0 = np.zeros(12), np.zeros(6)

    def f(x):
        return model.dynamics(x, u0, d0, th).full().ravel()

    def com_and_momentum(x):
        R = np.array(rotation_matrix(x[6:9]))
        return x[0:3] + R @ com, R @ J @ x[9:12]

    c0, L0 = com_and_momentum(x0)
    h, steps = 1e-3, 2000
    x1 = _rk4(f, x0, h, steps)
    c1, L1 = com_and_momentum(x1)
    # COM velocity at t=0 from x0: v_O + R (omega x c)
    R0 = np.array(rotation_matrix(x0[6:9]))
    v_c = x0[3:6] + R0 @ np.cross(x0[9:12], com)
    assert np.allclose(c1, c0 + v_c * h * steps, atol=1e-8)
    assert np.allclose(L1, L0, atol=1e-9 * np.linalg.norm(L0) + 1e-12)


def test_prism_inertia_matches_trimesh_extrusion():
    import shapely
    import trimesh

    payload, _ = load_payload("panel-b")
    mesh = trimesh.creation.extrude_polygon(shapely.Polygon(payload.outline), payload.thickness)
    mesh.density = payload.mass / mesh.volume
    assert np.allclose(mesh.center_mass[:2], 0, atol=1e-12)
    assert np.allclose(mesh.moment_inertia, payload.inertia, rtol=1e-9, atol=1e-12)


def test_radial_orientation_turns_modules_with_their_rods():
    """Radial modules have their x axis along the rod: the edge normal (normal mount), the ray (ray mount)."""
    payload, _ = load_payload("panel-a")
    for mount in ("normal", "ray"):
        model = RigidBodyModel(payload, ThrustModule(orientation="radial", mount=mount), 1)
        for t in (0.0, 0.3, 0.7, 2.0):
            centres, rotors, *_ = model.geometry(np.array([t]))
            first = rotors.full()[:2, 0] - centres.full()[:2, 0]
            angle = np.arctan2(first[1], first[0])
            if mount == "ray":
                rod = t
            else:  # panel-a's edges are axis-aligned: the rod is the edge normal, or the corner's bisector side
                foot = mount_poses(t, payload.outline, 0.25).feet[0]
                rod = np.arctan2(*(centres.full()[:2, 0] - foot)[::-1])
                if abs(np.angle(np.exp(1j * t))) < np.pi / 8:  # on the right edge: the normal is +x
                    assert np.isclose(rod, 0.0, atol=1e-12)
            assert np.isclose(np.angle(np.exp(1j * (angle - rod - np.pi / 4))), 0, atol=1e-12)


def test_payload_frame_origin_is_outline_centroid():
    p = Payload.from_polygon([[10, 10], [11, 10], [11, 12], [10, 12]], 0.01, 1.0)
    assert np.allclose(p.origin, [10.5, 11.0])
    assert np.allclose(p.outline.mean(axis=0), 0)


def test_state_matrix_does_not_depend_on_the_layout(panel_problems):
    """A is the same at every layout, offset centre of mass included (the model docstring's claim)."""
    prob = panel_problems["panel-c"]
    mats = []
    for th in (np.array([0.2, 2.5, 4.4]), np.array([1.0, 1.9, 5.5]), np.array([0.7, 3.3, 3.9])):
        ubar, _ = prob.hover_thrust(th)
        assert np.linalg.norm(prob.model.geometry(th)[2].full()) > 1e-3  # centre of mass off O
        mats.append(prob.model.linearization(th, ubar)[0].full())
    for A in mats[1:]:
        assert np.max(np.abs(A - mats[0])) <= 1e-12 * np.max(np.abs(mats[0]))
