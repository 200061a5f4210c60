"""``casadi-codesign bench``: time the cost backends and whole optimizations."""

from __future__ import annotations

from ..benchmark import BACKENDS
from .common import STDOUT_PATH, check_outputs, seed_arg, write_json_output, write_outputs


def register(sub) -> None:
    b = sub.add_parser(
        "bench",
        help="time the cost backends and whole optimizations",
        description=f"Performance suite: seconds per cost evaluation for each backend ({', '.join(BACKENDS)}) "
        "at N = 2, 3, 4, 8, 16, 32, 64, whole optimizations (panel-a, 16 starts) and the scaling study "
        "(every formulation against N on the platform preset); writes bench.json, bench.md, bench.png "
        "and bench_scaling.png.",
    )
    b.add_argument(
        "--quick",
        action="store_true",
        help="N = 2, 4, 16, 64, qp only up to N = 8, optimization on C only (about a minute), "
        "scaling study up to N = 16 (several more minutes; --no-scaling skips it)",
    )
    b.add_argument("--json", metavar="PATH", help="JSON report path (default DIR/bench.json)")
    b.add_argument("--out", metavar="DIR", default="out/benchmarks", help="output directory (default out/benchmarks)")
    b.add_argument("--modules", default=None, help="comma-separated N values (default by mode)")
    b.add_argument("--backends", default=None, help=f"comma-separated backends (default {','.join(BACKENDS)})")
    b.add_argument(
        "--no-optimization", action="store_true", help="skip the whole-optimization rows (and the scaling study)"
    )
    b.add_argument(
        "--no-scaling",
        action="store_true",
        help="skip the scaling study (every formulation at N = 4, 8, 16, 32, 64 on the platform "
        "preset, 2 starts; N up to 16 with --quick; tens of minutes in full)",
    )
    b.add_argument(
        "--no-compile-once",
        action="store_true",
        help="skip the compile_once rows (first command with an empty cache, mass sweep, robust design and "
        "sizing on the generated NLP against their earlier paths; several minutes; skipped with --quick)",
    )
    b.add_argument("--seed", type=seed_arg, default=0, help="seed of the perturbed layouts (default 0)")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=cmd_bench)


def _int_list(text: str | None):
    from ..errors import ParameterError

    if text is None:
        return None
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ParameterError(f"--modules must be comma-separated integers like 2,4,8; got {text!r}") from None
    if not values or min(values) < 1:
        raise ParameterError(f"--modules must be comma-separated positive integers like 2,4,8; got {text!r}")
    return values


def cmd_bench(args) -> int:
    from ..bench_report import markdown, write_report
    from ..benchmark import run_benchmark

    check_outputs(args, ("json",), ("out",))
    backends = tuple(b.strip() for b in args.backends.split(",")) if args.backends else BACKENDS
    report = run_benchmark(
        quick=args.quick,
        ns=_int_list(args.modules),
        backends=backends,
        optimization=not args.no_optimization,
        seed=args.seed,
        progress=not args.quiet,
        scaling=not (args.no_optimization or args.no_scaling),
        compile_once=False if (args.no_compile_once or args.no_optimization or args.quick) else None,
    )
    to_stdout = args.json == STDOUT_PATH
    paths = write_report(report, args.out, None if to_stdout else args.json)
    print(markdown(report))
    for k, v in paths.items():
        print(f"{k:<10} {v}")
    if to_stdout:
        write_outputs([("json", lambda: write_json_output(args, report))])
    return 0
