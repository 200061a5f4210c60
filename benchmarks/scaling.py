"""The scaling study: optimizer time, evaluations and build time of every formulation against N.

Usage::

    python benchmarks/scaling.py [--modules 4,8,16,32,64] [--starts 4] [--seed 0]
                                 [--formulations nelder-mead,ipopt-closed-form,...] [--out benchmarks/results]

On the ``platform`` preset (a 24-gon 11.2 m across) with its mass scaled to N
(30 kg × N / 64; see :func:`casadi_codesign.benchmark.scaling_payload`), at the default
clearance.  Writes ``scaling.json``, ``scaling.md`` and ``scaling.png`` (atomically) to
``--out``; every number is from one run on one machine (the load average is recorded:
compare ratios).  Rows beyond a formulation's size cap
(:data:`casadi_codesign.benchmark.SCALING_CAPS`) are skipped with the reason.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from casadi_codesign import benchmark  # noqa: E402
from casadi_codesign.files import atomic_write_bytes, write_json_atomic  # noqa: E402
from casadi_codesign.plots.scaling import plot_scaling  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--modules",
        default=",".join(map(str, benchmark.SCALING_NS)),
        help="comma-separated module counts (default %(default)s)",
    )
    ap.add_argument(
        "--starts",
        type=int,
        default=benchmark.SCALING_STARTS,
        help="multi-start searches per row (default %(default)s)",
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of starts and random layouts (default %(default)s)")
    ap.add_argument(
        "--formulations",
        default=",".join(benchmark.SCALING_FORMULATIONS),
        help="comma-separated formulations (default %(default)s)",
    )
    ap.add_argument("--out", default="benchmarks/results", help="output folder (default %(default)s)")
    ap.add_argument("--name", default="scaling", help="stem of the output files (default %(default)s)")
    ap.add_argument(
        "--cap",
        action="append",
        default=[],
        metavar="FORMULATION=N[:REASON]",
        help="run FORMULATION only up to N modules (repeatable; overrides the default caps)",
    )
    ap.add_argument(
        "--from",
        dest="base",
        metavar="JSON",
        help="measure nothing: start from this earlier scaling JSON (with --merge, combine runs)",
    )
    ap.add_argument(
        "--rebaseline",
        action="store_true",
        help="draw and score every N's random baseline again (margins only, after --from/--merge)",
    )
    ap.add_argument(
        "--merge",
        action="append",
        default=[],
        metavar="JSON",
        help="add the rows of an earlier scaling JSON of other module counts or formulations "
        "(replacing rows skipped here); nothing is measured again",
    )
    args = ap.parse_args(argv)
    ns = [int(v) for v in args.modules.split(",") if v.strip()]
    names = [v.strip() for v in args.formulations.split(",") if v.strip()]
    caps = dict(benchmark.SCALING_CAPS)
    for text in args.cap:
        name, _, rest = text.partition("=")
        limit, _, reason = rest.partition(":")
        caps[name.strip()] = (int(limit), reason.strip() or "capped on the command line")
    if args.base:
        result = json.loads(Path(args.base).read_text())
    else:
        partial = Path(args.out) / f"{args.name}.partial.json"
        result = benchmark.run_scaling(
            ns=ns,
            formulations=names,
            seed=args.seed,
            starts=args.starts,
            caps=caps,
            progress=lambda text: print(text, file=sys.stderr, flush=True),
            on_update=lambda r: write_json_atomic(partial, r),
        )
        partial.unlink(missing_ok=True)
    for path in args.merge:
        result = benchmark.merge_scaling(result, json.loads(Path(path).read_text()))
    if args.rebaseline:
        result = benchmark.rebaseline_scaling(result)
    result["target"] = benchmark.scaling_target(result)
    out = Path(args.out)
    write_json_atomic(out / f"{args.name}.json", result)
    md = benchmark.scaling_markdown(result)
    t = result["target"]
    if t["value"] is not None:
        met = t["value"] <= t["threshold"] and t["quality_met"]
        md += f"\n{t['target']}: {t['value']:.1f} s, {'met' if met else 'not met'} ({t['absolute']}).\n"
    atomic_write_bytes(out / f"{args.name}.md", md.encode())
    plot_scaling(result, out / f"{args.name}.png")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
