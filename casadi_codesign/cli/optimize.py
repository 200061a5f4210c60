"""``casadi-codesign optimize``: the layout with the largest saturation margin, by a registered formulation."""

from __future__ import annotations

from ..checks import check_output_file
from .common import (
    add_problem_options,
    build_problem,
    check_outputs,
    count_arg,
    default_plot_path,
    seed_arg,
    summary_lines,
)


def register(sub) -> None:
    p = sub.add_parser(
        "optimize",
        help="find the buildable layout with the largest saturation margin",
        description="Optimize the attachment angles of the modules and the LQR controller, "
        "keeping every rotor off the payload and the modules apart. Exit status 0 "
        "when a feasible, buildable layout was found, 1 when no start found one "
        "(the result is still printed and written), 2 on bad input.",
    )
    add_problem_options(p)
    from .. import formulations

    p.add_argument(
        "--formulation",
        default=formulations.DEFAULT,
        help=f"solver formulation: {', '.join(formulations.names())} (default {formulations.DEFAULT})",
    )
    p.add_argument("--starts", type=count_arg, default=8, help="number of multi-start local searches (default 8)")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the random starts (default 0)")
    p.add_argument("--json", metavar="PATH", help="write the full result as JSON")
    p.add_argument("--plot", metavar="PATH", help="layout PNG (default ./<payload>-layout.png)")
    p.add_argument("--no-plot", action="store_true", help="do not draw the layout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_optimize)


def cmd_optimize(args) -> int:
    from .. import formulations
    from ..files import write_json_atomic
    from ..plots.layout import plot_layout

    check_outputs(args, ("json", "plot"))
    if not args.no_plot and not args.plot:
        check_output_file(default_plot_path("payload"), "default layout plot (--plot, or --no-plot)")
    problem = build_problem(args)
    design = formulations.solve(
        problem, args.formulation, starts=args.starts, seed=args.seed, backend=args.backend, progress=not args.quiet
    )
    ev = design.evaluation
    lines = summary_lines(ev, f"optimized layout ({design.formulation}, {args.starts} starts, seed {args.seed})")
    lines.append(
        f"  search         {design.evaluations} cost evaluations in {design.wall_time:.2f} s, status {design.status}"
    )
    others = [n for n in formulations.names() if n != design.formulation]
    lines.append(
        f"  formulation    {design.formulation} ({formulations.path_of(design)}); "
        f"others: --formulation {'|'.join(others)}"
    )
    if design.message:
        lines.append(f"  message        {design.message}")
    print("\n".join(lines))
    if not args.no_plot:
        path = plot_layout(ev, args.plot or default_plot_path(problem.payload.name))
        print(f"  layout plot    {path}")
    if args.json:
        print(f"  json           {write_json_atomic(args.json, design.to_dict())}")
    if not design.ok:
        import sys

        print(f"casadi-codesign optimize: {design.status}: {design.message}", file=sys.stderr)
        return 1
    return 0
