"""Wall time of one study on the serial, processes and Dask executors, and a check that they agree.

Usage::

    python benchmarks/study_executors.py [STUDY.toml] [--workers 2] [--out benchmarks/results]

Each executor runs the whole study into its own temporary database; the script
writes ``study_executors.json`` and ``study_executors.md`` (wall times, ratios to
serial measured in this run, and whether every case's θ, margin, J* and K* are
identical to the serial run).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

from casadi_codesign.files import atomic_write_bytes, write_json_atomic
from casadi_codesign.study import Study

FIELDS = ("status", "theta", "margin", "h2_cost", "K", "evaluations", "error")


def main() -> None:
    root = Path(__file__).resolve().parents[1]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", nargs="?", default=str(root / "studies" / "quick.toml"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(root / "benchmarks" / "results"))
    args = ap.parse_args()
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for executor in ("serial", "processes", "dask"):
            study = Study.from_file(args.study, database=Path(tmp) / f"{executor}.sqlite")
            t0 = time.perf_counter()
            summary = study.run(executor=executor, workers=args.workers, progress=False)
            wall = time.perf_counter() - t0
            with study.results() as res:
                rows = {r["key"]: {f: r[f] for f in FIELDS} for r in res.rows()}
            runs[executor] = {"wall_time": wall, "cases": summary.total, "rows": rows}
            print(f"{executor:<10s} {wall:7.2f} s  ({summary.done} done, {summary.failed} failed)", flush=True)
    serial = runs["serial"]
    result = {
        "study": args.study,
        "workers": args.workers,
        "machine": platform.platform(),
        "executors": {
            name: {
                "wall_time": r["wall_time"],
                "ratio_to_serial": r["wall_time"] / serial["wall_time"],
                "identical_to_serial": r["rows"] == serial["rows"],
                "cases": r["cases"],
            }
            for name, r in runs.items()
        },
    }
    out = Path(args.out)
    write_json_atomic(out / "study_executors.json", result)
    lines = [
        f"# Study executors on `{Path(args.study).name}` ({args.workers} workers)",
        "",
        "| executor | wall time [s] | ratio to serial | identical to serial |",
        "|---|---|---|---|",
    ]
    for name, r in result["executors"].items():
        lines.append(f"| {name} | {r['wall_time']:.2f} | {r['ratio_to_serial']:.2f} | {r['identical_to_serial']} |")
    atomic_write_bytes(out / "study_executors.md", ("\n".join(lines) + "\n").encode())
    print(json.dumps(result["executors"], indent=2))


if __name__ == "__main__":
    main()
