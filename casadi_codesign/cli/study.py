"""``casadi-codesign study run|status|export|report``: scripted optimization studies."""

from __future__ import annotations

import sys
from pathlib import Path

from ..checks import check_distinct_paths
from ..errors import ParameterError
from .common import check_outputs, count_arg, write_json_output, write_outputs


def _target_help() -> str:
    return "study TOML file, or its SQLite database (.sqlite, .sqlite3 or .db)"


def register(sub) -> None:
    p = sub.add_parser(
        "study",
        help="run and inspect optimization studies (sweeps in a TOML file)",
        description="Declarative sweeps of co-design problems with resumable SQLite results. "
        "See the README section 'Studies' for the file format.",
    )
    ssub = p.add_subparsers(dest="study_command", metavar="ACTION")

    r = ssub.add_parser(
        "run",
        help="run the missing cases of a study",
        description="Run every case of the study that is not yet in its database. Killing the "
        "runner loses no finished case; running the command again resumes.",
    )
    r.add_argument("file", help="study TOML file")
    r.add_argument(
        "--executor",
        default="processes",
        choices=("serial", "processes", "dask"),
        help="where cases run (default processes); results are identical on all three",
    )
    r.add_argument("--workers", type=count_arg, default=None, help="worker processes (default: available CPUs)")
    r.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="address of a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (with --executor dask; "
        "default: a LocalCluster)",
    )
    r.add_argument(
        "--connect-timeout",
        type=float,
        default=5.0,
        help="with --scheduler: time to reach the scheduler, s (default 5)",
    )
    r.add_argument(
        "--database",
        metavar="PATH",
        default=None,
        help="SQLite file (default: [study] database, else the study file with .sqlite)",
    )
    r.add_argument("--retry-failed", action="store_true", help="also rerun cases recorded as failed")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--json", metavar="PATH", help="write the run summary as JSON (default: not written)")
    r.set_defaults(func=cmd_run)

    s = ssub.add_parser("status", help="count the cases by status", description="Count the cases by status.")
    s.add_argument("file", help=_target_help())
    s.add_argument(
        "--database",
        metavar="PATH",
        default=None,
        help="SQLite file of the study (default: [study] database, else the study file with .sqlite)",
    )
    s.add_argument("--json", metavar="PATH", help="write the counts as JSON (default: not written)")
    s.set_defaults(func=cmd_status)

    e = ssub.add_parser(
        "export",
        help="write one row per case as CSV or Parquet",
        description="Write one row per case (key, status, margin, J*, theta, K, definition, ...).",
    )
    e.add_argument("file", help=_target_help())
    e.add_argument(
        "--database",
        metavar="PATH",
        default=None,
        help="SQLite file of the study (default: [study] database, else the study file with .sqlite)",
    )
    fmt = e.add_mutually_exclusive_group()
    fmt.add_argument("--csv", metavar="PATH", help="CSV file to write")
    fmt.add_argument("--parquet", metavar="PATH", help="Parquet file to write (needs pandas and pyarrow)")
    e.add_argument(
        "--json",
        metavar="PATH",
        help="write what was exported as JSON; alone (no --csv/--parquet), the rows themselves "
        "(one object per case, 0-based indices, SI units)",
    )
    e.set_defaults(func=cmd_export)

    rp = ssub.add_parser(
        "report",
        help="plots and a markdown summary of a study",
        description="Write margin-vs-mass and margin-vs-module-count plots, a gallery of the best "
        "layouts and summary.md to a folder.",
    )
    rp.add_argument("file", help=_target_help())
    rp.add_argument(
        "--database",
        metavar="PATH",
        default=None,
        help="SQLite file of the study (default: [study] database, else the study file with .sqlite)",
    )
    rp.add_argument("--out", metavar="DIR", default=None, help="report folder (default: <study>-report next to it)")
    rp.add_argument("--json", metavar="PATH", help="write the report summary as JSON (default: not written)")
    rp.set_defaults(func=cmd_report)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _is_database(path: str) -> bool:
    return Path(path).suffix.lower() in (".sqlite", ".sqlite3", ".db")


def _open(args):
    """``(StudyResults, default report folder)`` for a study file or a database path."""
    from ..study import Study, load_results

    if _is_database(args.file) and args.database is None:
        db = Path(args.file)
        return load_results(db), db.with_name(db.stem + "-report")
    study = Study.from_file(args.file, database=args.database)
    base = Path(args.file)
    return study.results(), base.with_name(base.stem + "-report")


def _write_json(args, data) -> None:
    write_outputs([("json", lambda: write_json_output(args, data))])


def _counts_text(c: dict) -> str:
    stopped, other = c.get("budget_stopped", 0), c.get("other_done", 0)
    parts = [f"{c.get('converged', c['done'])} converged"]
    if stopped:
        parts.append(f"{stopped} stopped by their evaluation budget")
    if other:
        parts.append(f"{other} neither (infeasible or not converged)")
    done = f"{c['done']} done ({', '.join(parts)})" if stopped or other else f"{c['done']} done"
    return f"{done}, {c['failed']} failed, {c['pending']} pending"


def cmd_run(args) -> int:
    from .. import interrupts
    from ..study import Study, load_results

    check_outputs(args, ("json", "database"))
    study = Study.from_file(args.file, database=args.database)
    check_distinct_paths({"--json": args.json}, {"the study database": study.database})
    n = len(study.cases)
    extra = f" ({study.spec.duplicates} duplicate definitions merged)" if study.spec.duplicates else ""
    print(f"study {study.name}: {n} cases{extra}, database {study.database}")
    try:
        summary = study.run(
            executor=args.executor,
            workers=args.workers,
            scheduler=args.scheduler,
            retry_failed=args.retry_failed,
            progress=not args.quiet,
            connect_timeout=args.connect_timeout,
        )
    except KeyboardInterrupt:
        try:
            counts = load_results(study.database).counts()
            saved = f"{counts['done'] + counts['failed']} of {counts['total']} cases are saved"
        except Exception:  # the message below must still be printed
            saved = "the cases finished so far are saved"
        print(
            f"casadi-codesign study run: {interrupts.describe()}; {saved}: run the same command to resume",
            file=sys.stderr,
        )
        return interrupts.exit_status()
    c = summary.counts
    print(
        f"  ran {summary.ran} case(s) on {summary.executor} in {summary.wall_time:.1f} s "
        f"({summary.done} done, {summary.failed} failed); skipped {summary.skipped} already saved"
    )
    print(f"  status         {_counts_text(c)} of {c['total']}")
    if c.get("budget_stopped"):
        print(
            f"  WARNING        {c['budget_stopped']} done case(s) stopped at their evaluation budget before "
            "converging (solver_status 'budget reached ...'): raise max_evaluations / max_iter in the study's "
            "options (a new definition: run it with another --database)"
        )
    if args.json is not None:
        _write_json(args, summary.to_dict())
    return 0


def cmd_status(args) -> int:
    from ..study import Study

    check_outputs(args, ("json",), inputs=("file", "database"))
    if not (_is_database(args.file) and args.database is None):
        study = Study.from_file(args.file, database=args.database)
        if not study.database.exists():
            n = len(study.cases)
            print(
                f"study {study.name}: {n} cases, 0 done, 0 failed, {n} pending (no database yet at "
                f"{study.database}: `casadi-codesign study run {args.file}` creates it)"
            )
            if args.json is not None:
                _write_json(
                    args,
                    {
                        "study": study.name,
                        "database": str(study.database),
                        "done": 0,
                        "failed": 0,
                        "pending": n,
                        "total": n,
                    },
                )
            return 0
    results, _ = _open(args)
    try:
        c = results.counts()
        print(f"study {results.name}: {c['total']} cases, {_counts_text(c)} (database {results.path})")
        stopped = [r for r in results.rows() if r["budget_stopped"]]
        for r in stopped[:10]:
            print(
                f"  budget-stopped {r['key']}  {r['payload']} N={r['modules']} m={r['mass']:.4g} kg: "
                f"margin {r['margin']:.6g}, {r['solver_status']}"
            )
        if len(stopped) > 10:
            print(f"  ... and {len(stopped) - 10} more budget-stopped cases (study export lists all)")
        failed = [r for r in results.rows() if r["status"] == "failed"]
        for r in failed[:10]:
            print(f"  failed {r['key']}  {r['payload']} N={r['modules']} m={r['mass']:.4g} kg: {r['error']}")
        if len(failed) > 10:
            print(f"  ... and {len(failed) - 10} more failed cases (study export lists all)")
        if args.json is not None:
            _write_json(args, {"study": results.name, "database": str(results.path), **c})
    finally:
        results.close()
    return 0


def cmd_export(args) -> int:
    check_outputs(args, ("json", "csv", "parquet"), inputs=("file", "database"))
    if args.csv is None and args.parquet is None and args.json is None:
        raise ParameterError("study export needs --csv PATH, --parquet PATH or --json PATH (the rows as JSON)")
    results, _ = _open(args)
    try:
        if args.csv is None and args.parquet is None:
            check_distinct_paths({"--json": args.json}, {"the study database": results.path})
            c = results.counts()
            print(f"exported {c['total']} cases of study {results.name} as JSON")
            _write_json(args, {"study": results.name, "counts": c, "rows": results.rows()})
            return 0
        csv = args.csv is not None
        target = args.csv if csv else args.parquet
        check_distinct_paths(
            {"--csv" if csv else "--parquet": target, "--json": args.json}, {"the study database": results.path}
        )
        path = results.export(target, "csv" if csv else "parquet")
        c = results.counts()
        print(f"exported {c['total']} cases of study {results.name} to {path}")
        if args.json is not None:
            _write_json(args, {"study": results.name, "path": str(path), "rows": c["total"], **c})
    finally:
        results.close()
    return 0


def cmd_report(args) -> int:
    check_outputs(args, ("json",), ("out",), inputs=("file", "database"))
    results, default_out = _open(args)
    try:
        summary = results.report(args.out or default_out)
        print(f"report of study {results.name} in {Path(summary['files']['summary']).parent}")
        for name, path in summary["files"].items():
            print(f"  {name:<18s} {path}")
        for note in summary["notes"]:
            print(f"  note: {note}")
        if args.json is not None:
            _write_json(args, summary)
    finally:
        results.close()
    return 0
