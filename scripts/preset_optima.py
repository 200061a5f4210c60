#!/usr/bin/env python3
"""The presets' optima under both disturbance readings and both mounts, each checked two independent ways.

For every preset, disturbance reading (``physical``, ``unit``) and mount (``normal``,
``ray``) it runs the default ``optimize`` search (``ipopt-closed-form``, 8 starts, seed
0), Nelder–Mead with 8 starts (seed 0) and the best of ``--random`` random buildable
layouts scored with :meth:`~casadi_codesign.cost.Problem.cost_batch`, and prints one
markdown row per case: the default's margin and angles, its payload clearance and
which constraint is active at the optimum (``none``, ``spacing`` or ``keep-out``), and
the other two margins with the default's shortfall against the best of them
(``gap``; at most 1e-6 relative is "reached").

    python scripts/preset_optima.py                      # every preset, both readings and mounts
    python scripts/preset_optima.py --presets panel-a --mounts normal --json optima.json

It is also the reference of the search guarantee tested in
``tests/test_search_guarantee.py`` (:func:`optimum_row`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from casadi_codesign import Problem, ThrustModule, formulations, load_payload

#: Relative shortfall within which the default search "reached" the best known margin.
REACHED_RTOL = 1e-6
#: A clearance (m) at most this counts as an active constraint.
ACTIVE_TOL = 1e-6


def active_constraints(problem: Problem, theta) -> str:
    """``"none"``, ``"keep-out"``, ``"spacing"`` or both: which keep-out constraints hold with equality."""
    report = problem.clearance_report(theta)
    active = []
    if report.payload_clearance <= ACTIVE_TOL:
        active.append("keep-out")
    spacing = report.to_dict()["spacing_clearance"]
    if spacing is not None and spacing <= ACTIVE_TOL:
        active.append("spacing")
    return ", ".join(active) or "none"


def best_random(problem: Problem, count: int, seed: int = 0) -> tuple[float, np.ndarray | None]:
    """Best margin of ``count`` seeded random buildable layouts, scored in one ``cost_batch`` call.

    Uniform draws carried onto buildable angles (:func:`~casadi_codesign.formulations.smooth_cells.buildable_draws`),
    kept when their keep-out penalty vanishes; the best one that is buildable by the exact
    check is returned.
    """
    from casadi_codesign.formulations.smooth_cells import buildable_draws
    from casadi_codesign.formulations.starts import PlanGeometry
    from casadi_codesign.vehicle.keepout import BUILDABLE_TOL

    rng = np.random.default_rng(seed)
    layouts = buildable_draws(problem, rng.uniform(0.0, 2 * np.pi, (count, problem.n_modules)))
    layouts = layouts[np.all(np.isfinite(layouts), axis=1)]
    layouts = layouts[PlanGeometry(problem).penalty(layouts, -BUILDABLE_TOL) <= 0.0]
    if len(layouts) == 0:
        return float("nan"), None
    batch = problem.cost_batch(layouts, backend="c" if problem.n_modules <= 8 else "python")
    for k in np.argsort(-np.where(np.isfinite(batch.margins), batch.margins, -np.inf)):
        if np.isfinite(batch.margins[k]) and problem.buildable(layouts[k]):
            return float(batch.margins[k]), layouts[k]
    return float("nan"), None


def _shape_measures(problem: Problem, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area of the attachment-point polygon (m², points in angle order) and the spread of the
    module centres' distances to the assembly's centre of mass (std / mean) of each layout."""
    areas, spreads = [], []
    for th in np.atleast_2d(thetas):
        th = np.sort(np.mod(th, 2 * np.pi))
        feet = problem.mount_poses(th).feet
        x, y = feet[:, 0], feet[:, 1]
        areas.append(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
        centres, _, com = (v.full() for v in problem.model.geometry(th)[:3])
        d = np.linalg.norm(centres[:2].T - com[:2].T, axis=1)
        spreads.append(d.std() / d.mean())
    return np.array(areas), np.array(spreads)


def qualitative_row(problem: Problem, theta, layouts: int = 4096, seed: int = 0) -> dict:
    """The paper's qualitative statements at an optimum, against random buildable layouts.

    ``area_larger``: share of random buildable layouts whose attachment polygon is larger
    than the optimum's (0: the optimum's is the largest; "the area ... tends to be
    maximized"); ``spread_smaller``: share whose centre-of-mass distances are less spread
    (0: the most equal; "distances ... tend to be equalized"); ``mirror_gap_deg``: how far (deg) the layout is from its mirror image
    ``θ → π − θ`` up to permutation (panel B's notch axis; 0 for a mirror-symmetric layout).
    """
    from casadi_codesign.formulations.smooth_cells import buildable_draws

    rng = np.random.default_rng(seed)
    draws = buildable_draws(problem, rng.uniform(0.0, 2 * np.pi, (layouts, problem.n_modules)))
    draws = np.array([th for th in draws if np.all(np.isfinite(th)) and problem.buildable(th)])
    area, spread = (v[0] for v in _shape_measures(problem, theta))
    areas, spreads = _shape_measures(problem, draws)
    th = np.sort(np.mod(theta, 2 * np.pi))
    mirror = np.sort(np.mod(np.pi - th, 2 * np.pi))
    gap = min(np.abs(np.angle(np.exp(1j * (np.roll(mirror, k) - th)))).max() for k in range(th.size))
    return {
        "area": area,
        "area_larger": float((areas > area * (1 + 1e-9)).mean()),
        "com_distance_spread": spread,
        "spread_smaller": float((spreads < spread - 1e-9).mean()),
        "mirror_gap_deg": float(np.degrees(gap)),
        "random_layouts": int(len(draws)),
    }


def optimum_row(
    problem: Problem, random_layouts: int = 4096, starts: int = 8, seed: int = 0, nelder_mead: bool = True
) -> dict:
    """The default search, Nelder–Mead and the random baseline on ``problem`` (module docstring)."""
    t0 = time.perf_counter()
    default = formulations.solve(problem, formulations.DEFAULT, starts=starts, seed=seed)
    t_default = time.perf_counter() - t0
    nm = formulations.solve(problem, "nelder-mead", starts=starts, seed=seed) if nelder_mead else None
    rand, _ = best_random(problem, random_layouts, seed) if random_layouts else (float("nan"), None)
    others = [nm.margin if nm is not None and nm.ok else -np.inf, rand]
    best_other = max([v for v in others if np.isfinite(v)], default=default.margin)
    ev = problem.evaluate(default.theta)
    return {
        "margin": default.margin,
        "status": default.status,
        "theta_deg": np.degrees(np.mod(default.theta, 2 * np.pi)).tolist(),
        "payload_clearance": ev.payload_clearance,
        "active": active_constraints(problem, default.theta),
        "nelder_mead": nm.margin if nm is not None else float("nan"),
        "nelder_mead_status": nm.status if nm is not None else "not run",
        "random_best": rand,
        "random_layouts": random_layouts,
        "gap": (best_other - default.margin) / abs(best_other),
        "seconds": t_default,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="panel-a,panel-b,panel-c,pallet,platform")
    ap.add_argument("--disturbances", default="physical,unit")
    ap.add_argument("--mounts", default="normal,ray")
    ap.add_argument("--random", type=int, default=4096, help="random buildable layouts of the baseline (default 4096)")
    ap.add_argument(
        "--nm-max-modules",
        type=int,
        default=16,
        help="run Nelder-Mead only up to this many modules (default 16: the 64-module platform is left out)",
    )
    ap.add_argument("--json", default=None, help="also write every row to this JSON file")
    ap.add_argument(
        "--qualitative",
        default=None,
        metavar="ROWS.json",
        help="instead: the paper's qualitative statements at the optima of a --json file",
    )
    args = ap.parse_args(argv)
    if args.qualitative:
        return _qualitative_table(args.qualitative)
    rows = []
    print(
        "| preset | reading | mount | margin | θ* (deg) | payload clearance (mm) | active | Nelder–Mead 8 | "
        "best of random | gap | status |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.presets.split(","):
        payload, n = load_payload(name)
        for disturbance in args.disturbances.split(","):
            for mount in args.mounts.split(","):
                problem = Problem(payload, n or 4, module=ThrustModule(mount=mount), disturbance=disturbance)
                nm = problem.n_modules <= args.nm_max_modules
                row = {
                    "preset": name,
                    "disturbance": disturbance,
                    "mount": mount,
                    **optimum_row(problem, args.random, nelder_mead=nm),
                }
                rows.append(row)
                angles = ", ".join(f"{a:.2f}" for a in sorted(np.mod(np.round(row["theta_deg"], 2), 360.0)))
                print(
                    f"| {name} | {disturbance} | {mount} | {row['margin']:.6f} | {angles} | "
                    f"{1000 * row['payload_clearance']:.1f} | {row['active']} | {row['nelder_mead']:.6f} | "
                    f"{row['random_best']:.6f} | {row['gap']:.1e} | {row['status']} |",
                    flush=True,
                )
    if args.json:
        from casadi_codesign.files import write_json_atomic

        write_json_atomic(args.json, rows)
    worst = max(r["gap"] for r in rows)
    print(
        f"\nlargest shortfall of the default search: {worst:.2e} relative "
        f"({'reached' if worst <= REACHED_RTOL else 'NOT reached'} within {REACHED_RTOL:g})"
    )
    return 0 if worst <= REACHED_RTOL else 1


def _qualitative_table(path: str) -> int:
    rows = json.loads(open(path).read())
    print(
        "| preset | reading | mount | attachment area (m²) | share of random layouts with a larger one | "
        "CoM-distance spread (std/mean) | share less spread | mirror gap (deg) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        payload, n = load_payload(r["preset"])
        problem = Problem(payload, n or 4, module=ThrustModule(mount=r["mount"]), disturbance=r["disturbance"])
        q = qualitative_row(problem, np.radians(r["theta_deg"]), layouts=1024)
        print(
            f"| {r['preset']} | {r['disturbance']} | {r['mount']} | {q['area']:.4f} | {q['area_larger']:.3f} | "
            f"{q['com_distance_spread']:.4f} | {q['spread_smaller']:.3f} | {q['mirror_gap_deg']:.2f} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
