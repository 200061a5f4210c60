"""The mount's SX pose replayed from its cached function against the expressions written out on the angle."""

import casadi as ca
import numpy as np
import pytest

from casadi_codesign import load_payload
from casadi_codesign.vehicle.mount import _pose_expressions, mount_pose_sx


@pytest.mark.parametrize("name", ["panel-a", "panel-b", "panel-c"])
@pytest.mark.parametrize(("rod", "mount"), [(0.25, "normal"), (0.25, "ray"), (0.0, "normal")])
def test_replayed_pose_has_the_written_out_values_and_derivatives(name, rod, mount):
    outline = load_payload(name)[0].outline
    a = ca.SX.sym("a")
    replayed = mount_pose_sx(2 * a, outline, rod, mount)  # on an expression of the symbol, as a model uses it
    again = mount_pose_sx(2 * a, outline, rod, mount)  # second call: from the cache
    ref = _pose_expressions(2 * a, np.asarray(outline, dtype=float), rod, mount)
    outs = [*replayed, *again, *ref, *(ca.jacobian(e, a) for e in (*replayed, *ref))]
    f = ca.Function("f", [a], outs)
    for angle in np.random.default_rng(0).uniform(0.0, np.pi, 40):
        v = [float(x) for x in f(angle)]
        assert v[0:2] == v[4:6] and v[2:4] == v[4:6]  # values to the bit
        assert v[6:8] == v[8:10]  # derivatives to the bit
