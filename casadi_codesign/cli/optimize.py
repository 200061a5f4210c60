"""``casadi-codesign optimize``: the layout with the largest saturation margin, by a registered formulation."""

from __future__ import annotations

from ..checks import check_output_file
from ..errors import ParameterError
from .common import (
    add_backend_option,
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
        "when the search converged to a feasible, buildable layout, 1 when no start "
        "found one or the search ran out of its budget (the result is still printed "
        "and written), 2 on bad input. --json writes a "
        "design file that evaluate, simulate, codegen and compare read with --design.",
    )
    add_problem_options(p, with_backend=False, with_design=False)
    from .. import formulations

    s = p.add_argument_group("search")
    s.add_argument(
        "--formulation",
        default=formulations.DEFAULT,
        help=f"solver formulation: {', '.join(formulations.names())} (default {formulations.DEFAULT})",
    )
    s.add_argument("--starts", type=count_arg, default=8, help="number of multi-start local searches (default 8)")
    s.add_argument(
        "--budget",
        type=count_arg,
        default=None,
        metavar="N",
        help="budget of each local search: cost evaluations for nelder-mead (default 400 x modules), "
        "IPOPT iterations for the ipopt formulations (default 500); a search that runs out says "
        "so in its status",
    )
    s.add_argument("--seed", type=seed_arg, default=0, help="seed of the random starts (default 0)")
    add_backend_option(s)
    o = p.add_argument_group("output")
    o.add_argument(
        "--json",
        metavar="PATH",
        help="write the full result as JSON, a design file for --design (default: not written)",
    )
    o.add_argument("--plot", metavar="PATH", help="layout PNG (default ./<payload>-layout.png)")
    o.add_argument("--no-plot", action="store_true", help="do not draw the layout")
    o.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_optimize)


def cmd_optimize(args) -> int:
    from .. import formulations
    from ..files import write_json_atomic
    from ..plots.layout import plot_layout

    check_outputs(args, ("json", "plot"))
    if not args.no_plot and not args.plot:
        check_output_file(default_plot_path("payload"), "default layout plot (--plot, or --no-plot)")
    problem = build_problem(args)
    budget = {}
    if args.budget is not None:
        if args.budget < 1:
            raise ParameterError(f"--budget must be a positive integer, got {args.budget}")
        budget = {"max_evaluations" if args.formulation == "nelder-mead" else "max_iter": args.budget}
    design = formulations.solve(
        problem,
        args.formulation,
        starts=args.starts,
        seed=args.seed,
        backend=args.backend,
        progress=not args.quiet,
        **budget,
    )
    ev = design.evaluation
    lines = summary_lines(ev, f"optimized layout ({design.formulation}, {args.starts} starts, seed {args.seed})")
    compiled = (
        f" (plus {design.compile_time:.1f} s building the {design.backend} cost's generated code before it)"
        if design.compile_time >= 0.05
        else ""
    )
    lines.append(f"  search         {design.evaluations} cost evaluations in {design.wall_time:.2f} s{compiled}")
    lines.append(f"  status         {design.status}")
    others = [n for n in formulations.names() if n != design.formulation]
    lines.append(
        f"  formulation    {design.formulation} ({formulations.path_of(design)}); "
        f"others: --formulation {'|'.join(others)}"
    )
    if design.message:
        lines.append(f"  message        {design.message}")
    if design.budget_stopped:
        lines.append("  WARNING        the search ran out of its budget: this layout may fall short of the best one")
    print("\n".join(lines))
    if not args.no_plot:
        path = plot_layout(ev, args.plot or default_plot_path(problem.payload.name))
        print(f"  layout plot    {path}")
    if args.json:
        print(f"  json           {write_json_atomic(args.json, design.to_dict())}")
    if not design.ok:
        import sys

        print(
            f"casadi-codesign optimize: {design.status}" + (f": {design.message}" if design.message else ""),
            file=sys.stderr,
        )
        return 1
    return 0
