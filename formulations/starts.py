"""Seeded start layouts shared by the multi-start formulations."""

from __future__ import annotations

import numpy as np

from casadi_codesign.cost.problem import canonical_theta

__all__ = ["draw_starts"]


def draw_starts(n: int, starts: int, rng: np.random.Generator, first: np.ndarray) -> list[np.ndarray]:
    """``first`` (canonical) and up to ``starts - 1`` uniform random layouts of ``n`` angles in rad.

    Candidates closer than 1e-3 rad (every angle, wrapped) to a start already drawn are
    redrawn, at most ``100 * starts`` draws in all, so fewer starts may come back.
    """
    out = [canonical_theta(first)]
    tries = 0
    while len(out) < starts and tries < 100 * starts:
        tries += 1
        cand = canonical_theta(rng.uniform(0.0, 2 * np.pi, n))
        if all(np.max(np.abs(np.angle(np.exp(1j * (cand - o))))) > 1e-3 for o in out):
            out.append(cand)
    return out
