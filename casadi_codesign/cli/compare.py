"""Sub-command ``compare``: every formulation on one problem, and whether they agree."""

from __future__ import annotations

from ..errors import ParameterError
from .common import (
    add_problem_options,
    check_outputs,
    count_arg,
    design_lines,
    problem_and_theta,
    seed_arg,
    write_json_output,
    write_outputs,
)


def register(sub) -> None:
    from .. import formulations

    p = sub.add_parser(
        "compare",
        help="run every formulation on one problem and check that they agree",
        description=(
            "Run every formulation (" + ", ".join(formulations.names()) + ") on the same problem and starts, "
            "print best margin, angles, cost evaluations, wall time and status, and check agreement: best margins "
            "within 1e-6 relative and, at each optimum, every cost backend within 1e-9 relative. "
            "Exit status 1 when they disagree."
        ),
    )
    add_problem_options(p, with_backend=False)
    s = p.add_argument_group("search")
    s.add_argument(
        "--formulations", default=None, help=f"comma-separated subset (default all: {','.join(formulations.names())})"
    )
    s.add_argument(
        "--actuations",
        metavar="MODE,...",
        default=None,
        help="compare actuation modes instead of formulations, e.g. rotors,module-thrust,module-collective: "
        "one formulation (--formulations NAME, default the package's) under each mode, the first mode's "
        "optimum flown with every other, module-wrench checked equal to rotors",
    )
    s.add_argument("--starts", type=count_arg, default=4, help="multi-start local searches per formulation (default 4)")
    s.add_argument("--seed", type=seed_arg, default=0, help="seed of the random starts (default 0)")
    o = p.add_argument_group("output")
    o.add_argument("--json", metavar="PATH", help="write the comparison as JSON (default: not written)")
    o.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_compare)


def cmd_compare(args) -> int:
    from casadi_codesign.formulations.comparison import compare_formulations

    from .. import formulations

    names = None
    if args.formulations:
        names = [s.strip() for s in args.formulations.split(",") if s.strip()]
        unknown = [s for s in names if s not in formulations.names()]
        if unknown or not names:
            raise ParameterError(
                f"unknown formulation(s) {', '.join(unknown) or repr(args.formulations)}; "
                f"valid formulations: {', '.join(formulations.names())}"
            )
    if args.starts < 1:
        raise ParameterError(f"--starts must be a positive integer, got {args.starts}")
    check_outputs(args, ("json",))
    problem, _, loaded = problem_and_theta(args, need_theta=False)
    if args.actuations is not None:
        return _compare_actuations(args, problem, names)
    result = compare_formulations(problem, names, starts=args.starts, seed=args.seed, progress=not args.quiet)
    print(
        f"compare: payload {problem.payload.name}, {problem.n_modules} modules, clearance {problem.clearance:.3f} m, "
        f"{args.starts} starts, seed {args.seed}"
    )
    print(result.table())
    record = result.to_dict()
    if loaded is not None:
        ref = problem.evaluate(loaded.theta)
        record["design_file"] = {
            "path": str(loaded.path),
            "theta": loaded.theta.tolist(),
            "margin": ref.margin_closed_form,
            "recorded_margin": loaded.recorded_margin,
        }
        best = max((r.design.margin for r in result.runs if r.design is not None), default=float("nan"))
        print("\n".join(design_lines(loaded, loaded.theta, ref.margin_closed_form)))
        print(f"  design margin  {ref.margin_closed_form:.9g} at the design file's theta; best found here {best:.9g}")
    if args.json is not None:
        write_outputs([("json", lambda: write_json_output(args, record))])
    return 0 if result.agree else 1


def _compare_actuations(args, problem, names) -> int:
    from casadi_codesign.formulations.actuation_comparison import compare_actuations

    from .. import formulations

    modes = [s.strip() for s in args.actuations.split(",") if s.strip()]
    if names is not None and len(names) != 1:
        raise ParameterError(f"--actuations runs one formulation; give --formulations NAME, got {args.formulations!r}")
    formulation = names[0] if names else formulations.DEFAULT
    result = compare_actuations(
        problem, modes, formulation=formulation, starts=args.starts, seed=args.seed, progress=not args.quiet
    )
    print(
        f"compare actuations: payload {problem.payload.name}, {problem.n_modules} modules, {formulation}, "
        f"{args.starts} starts, seed {args.seed}"
    )
    print(result.table())
    if args.json is not None:
        write_outputs([("json", lambda: write_json_output(args, result.to_dict()))])
    return 0 if result.ok else 1
