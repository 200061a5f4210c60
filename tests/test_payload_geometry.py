"""Payload outlines, meshes, attachment rays and payload files."""

import numpy as np
import pytest
import trimesh

from casadi_codesign import Payload, load_payload
from casadi_codesign.payload.geometry import polygon_area_moments, ray_exit_distance


def test_winding_does_not_matter():
    v = np.array([[0, 0], [0.8, 0], [0.8, 0.6], [0.3, 0.6], [0, 0.3]])
    a = Payload.from_polygon(v, 0.01, 1.2)
    b = Payload.from_polygon(v[::-1], 0.01, 1.2)
    assert np.allclose(a.inertia, b.inertia) and np.allclose(a.outline, b.outline)


def test_polygon_moments_of_rectangle():
    w, h = 0.8, 0.6
    area, c, (iy2, ix2, ixy) = polygon_area_moments(np.array([[0, 0], [w, 0], [w, h], [0, h]]))
    assert area == pytest.approx(w * h) and np.allclose(c, [w / 2, h / 2])
    assert iy2 == pytest.approx(w * h**3 / 12) and ix2 == pytest.approx(h * w**3 / 12) and abs(ixy) < 1e-15


def test_outermost_crossing_on_a_t_shape():
    # A T whose centroid lies in the stem: a ray towards the bar's underside crosses the outline 3 times.
    t = Payload.from_polygon(
        [[-0.3, 0.3], [0.3, 0.3], [0.3, 0.4], [-0.3, 0.4]]
        and [[-0.05, 0], [0.05, 0], [0.05, 0.3], [0.3, 0.3], [0.3, 0.4], [-0.3, 0.4], [-0.3, 0.3], [-0.05, 0.3]],
        0.01,
        1.0,
    )
    cy = t.origin[1]
    # Ray at 30° above the x-axis from O: exits the stem at x = 0.05, re-enters under the bar, exits at its top or side.
    theta = np.radians(30.0)
    d = ray_exit_distance(theta, t.outline)[0]
    point = d * np.array([np.cos(theta), np.sin(theta)]) + t.origin
    # Outermost crossing lies on the bar (y between 0.3 and 0.4), not on the stem.
    assert 0.3 - 1e-9 <= point[1] <= 0.4 + 1e-9 and point[0] > 0.05
    assert cy < 0.3


def test_mesh_payload_matches_prism(tmp_path):
    box = trimesh.creation.box(extents=(0.8, 0.6, 0.01))
    box.apply_translation([3.0, -1.0, 0.5])
    prism = Payload.from_polygon([[0, 0], [0.8, 0], [0.8, 0.6], [0, 0.6]], 0.01, 1.2)
    theta = np.linspace(0, 2 * np.pi, 13)
    # STL and PLY files as trimesh writes them store float32 vertices: agreement to ~1e-7.
    for suffix, rtol in ((".ply", 1e-6), (".stl", 1e-6), (".obj", 1e-6)):
        path = tmp_path / f"box{suffix}"
        box.export(path)
        mesh_payload = Payload.from_mesh(path, 1.2)
        assert np.allclose(mesh_payload.inertia, prism.inertia, rtol=rtol, atol=rtol * 1e-3)
        assert np.allclose(mesh_payload.com, 0, atol=rtol)
        assert mesh_payload.area == pytest.approx(prism.area, rel=rtol)
        assert np.allclose(mesh_payload.attachment_points(theta), prism.attachment_points(theta), atol=rtol)


def test_payload_toml_and_mesh_toml(tmp_path):
    f = tmp_path / "pallet.toml"
    f.write_text(
        '[payload]\nname = "pallet"\nvertices = [[0.0, 0.0], [0.8, 0.0], [0.8, 0.6], [0.0, 0.6]]\n'
        "thickness = 0.01\nmass = 1.2\n"
    )
    payload, modules = load_payload(f)
    assert payload.name == "pallet" and payload.mass == 1.2 and modules is None
    trimesh.creation.box(extents=(0.8, 0.6, 0.01)).export(tmp_path / "part.stl")
    g = tmp_path / "part.toml"
    g.write_text('[payload]\nmesh = "part.stl"\nmass = 1.2\nmodules = 3\n')
    mesh_payload, modules = load_payload(g)
    assert modules == 3 and np.allclose(mesh_payload.inertia, payload.inertia, rtol=1e-6)


def test_preset_masses_and_shapes():
    for name, mass, n in (("panel-a", 1.02, 4), ("panel-b", 0.71, 3), ("panel-c", 0.76, 3)):
        payload, modules = load_payload(name)
        assert payload.mass == mass and modules == n
    a, _ = load_payload("panel-a")
    for name in ("panel-b", "panel-c"):
        p, _ = load_payload(name)
        # Same material as the square within 1 %.
        assert abs(p.mass / p.area - a.mass / a.area) <= 0.01 * a.mass / a.area
