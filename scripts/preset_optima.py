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

    Uniform draws carried onto buildable angles (:func:`~casadi_codesign.formulations.start_windows.buildable_draws`),
    kept when their keep-out penalty vanishes; the best one that is buildable by the exact
    check is returned.
    """
    from casadi_codesign.formulations.start_windows import buildable_draws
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
    args = ap.parse_args(argv)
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


if __name__ == "__main__":
    sys.exit(main())
