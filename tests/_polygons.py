"""Random payload outlines shared by the tests (seeded)."""

from __future__ import annotations

import numpy as np

from casadi_codesign import Payload


def random_polygon(rng: np.random.Generator, vertices: int = 6, mass: float = 0.9) -> Payload:
    """A star-shaped random polygon about 0.6–0.9 m across, radii 0.28–0.45 m."""
    ang = np.sort(rng.uniform(0.0, 2 * np.pi, vertices))
    while np.min(np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))) < 0.4:
        ang = np.sort(rng.uniform(0.0, 2 * np.pi, vertices))
    r = rng.uniform(0.28, 0.45, vertices)
    pts = np.column_stack([r * np.cos(ang), r * np.sin(ang)])
    return Payload.from_polygon(pts, 0.01, mass, name="random-polygon")


def away_from_vertices(payload: Payload, theta: np.ndarray, gap: float = 1e-3, rod: float = 0.25) -> bool:
    """True when no angle is within ``gap`` rad of a kink of the pipeline, for either mount.

    The kinks are the mounts' breakpoints (:func:`casadi_codesign.vehicle.mount.mount_breakpoints`):
    the vertex directions (ray mount) and the ends of the shifted edges at rod length ``rod`` (normal).
    """
    from casadi_codesign.vehicle.mount import mount_breakpoints

    breaks = np.concatenate([mount_breakpoints(payload.outline, rod, m) for m in ("ray", "normal")])
    d = np.angle(np.exp(1j * (np.asarray(theta)[:, None] - breaks[None, :])))
    return bool(np.min(np.abs(d)) > gap)
