"""Many modules on the pallet: margin, cost evaluations and wall time of every formulation.

Usage::

    python benchmarks/many_modules.py [--modules 8,12,16] [--starts 4] [--clearance 0.30]
                                      [--kkt-max-modules 8] [--out benchmarks/results]

The ``pallet`` preset (1.2 m x 0.8 m, 3 kg) with the default rod (0.20 m): its
module-centre curve is 5.26 m long, so the default clearance (0.533 m, rotor disks
never overlap) fits at most 9 modules.  For N = 8, 12, 16 on the same payload the
clearance is lowered to 0.30 m for every N (16 x 0.30 = 4.8 m fits); neighbouring
rotor disks may then overlap in plan view.  Writes ``many_modules.json`` and
``many_modules.md`` (atomically); ratios are from one run on one machine.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from casadi_codesign import (  # noqa: E402
    Problem,
    formulations,  # noqa: E402
    load_payload,
)
from casadi_codesign.files import atomic_write_bytes, write_json_atomic  # noqa: E402
from casadi_codesign.threads import single_threaded_blas  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modules", default="8,12,16")
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--clearance", type=float, default=0.30)
    ap.add_argument("--formulations", default=None, help="comma-separated subset (default all)")
    ap.add_argument("--kkt-max-modules", type=int, default=8, help="run ipopt-kkt only up to this N (it has 8N QPs)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    args = ap.parse_args(argv)
    payload, _ = load_payload("pallet")
    rows = []
    for n in [int(v) for v in args.modules.split(",")]:
        problem = Problem(payload, n, clearance=args.clearance)
        for name in args.formulations.split(",") if args.formulations else formulations.names():
            if name == "ipopt-kkt" and n > args.kkt_max_modules:
                continue
            t0 = time.perf_counter()
            with single_threaded_blas():
                d = formulations.solve(problem, name, starts=args.starts, seed=args.seed)
            row = {
                "modules": n,
                "formulation": name,
                "margin": d.margin,
                "margin_qp": d.evaluation.margin_qp,
                "evaluations": d.evaluations,
                "wall_time": time.perf_counter() - t0,
                "status": d.status,
                "spacing_violation": problem.spacing_violation(d.theta),
                "min_centre_distance": float(problem.module_distances(d.theta).min()),
                "theta_deg": np.degrees(d.theta).round(4).tolist(),
                "start_margins": [s.margin for s in d.starts],
            }
            rows.append(row)
            print(
                f"N={n:2d} {name:18s} margin {d.margin:.8f} evals {d.evaluations:6d} "
                f"wall {row['wall_time']:7.1f} s  {d.status}",
                flush=True,
            )
    out = Path(args.out)
    meta = {"payload": "pallet", "clearance": args.clearance, "starts": args.starts, "seed": args.seed}
    write_json_atomic(out / "many_modules.json", {"settings": meta, "rows": rows})
    lines = [
        f"# Many modules on the pallet (clearance {args.clearance} m, {args.starts} starts, seed {args.seed})",
        "",
        "| N | formulation | margin | evaluations | wall [s] | status |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['modules']} | {r['formulation']} | {r['margin']:.8f} | {r['evaluations']} | "
            f"{r['wall_time']:.1f} | {r['status']} |"
        )
    atomic_write_bytes(out / "many_modules.md", ("\n".join(lines) + "\n").encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
