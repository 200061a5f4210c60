"""The large ``platform`` preset: 64 default modules fit around it and can lift it."""

import math

import numpy as np

from casadi_codesign import Problem, load_payload
from casadi_codesign.payload.presets import PRESETS
from casadi_codesign.vehicle.thrust_module import GRAVITY, ThrustModule

from conftest import rel_close


def test_platform_inertia_is_that_of_a_regular_24_gon_plate():
    payload, modules = load_payload("platform")
    spec = PRESETS["platform"]
    k, radius = 24, 5.6
    assert modules == 64 and payload.mass == 30.0
    # Uniform regular k-gon of circumradius R: I_z = m R² (1 + 2 cos²(π/k)) / 6 (analytic).
    i_z = payload.mass * radius**2 * (1 + 2 * math.cos(math.pi / k) ** 2) / 6
    i_xy = i_z / 2 + payload.mass * spec.thickness**2 / 12
    assert rel_close(payload.inertia[2, 2], i_z, 1e-9)
    assert rel_close(payload.inertia[0, 0], i_xy, 1e-9) and rel_close(payload.inertia[1, 1], i_xy, 1e-9)
    assert np.allclose(payload.com[:2], 0.0, atol=1e-12)


def test_64_default_modules_fit_and_lift_the_platform():
    payload, modules = load_payload("platform")
    problem = Problem(payload, modules)  # the up-front room and hover checks pass
    module = ThrustModule()
    weight = (payload.mass + modules * module.mass) * GRAVITY
    assert weight < 4 * modules * module.thrust_max  # 898 N of 1106 N
    fits, theta = problem.greedy_fit()
    assert fits >= 64
    layout = np.sort(theta)[:64]
    report = problem.clearance_report(layout)
    assert report.buildable and report.payload_clearance >= 0
    # Independent spacing check from the plan view alone.
    centres, _ = problem.plan_view(layout)
    d = np.linalg.norm(centres[:, None] - centres[None], axis=-1)[np.triu_indices(64, 1)]
    assert d.min() >= problem.clearance - 1e-12
    ev = problem.evaluate(layout)
    assert ev.hover_feasible and ev.margin > 0
