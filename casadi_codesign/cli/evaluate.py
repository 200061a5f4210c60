"""``casadi-codesign evaluate``: every intermediate of one layout θ."""

from __future__ import annotations

from .common import add_problem_options, build_problem, check_outputs, parse_theta, summary_lines


def register(sub) -> None:
    e = sub.add_parser("evaluate", help="score one layout", description="Evaluate one layout theta (radians).")
    add_problem_options(e)
    e.add_argument("--theta", required=True, help="comma-separated attachment angles in radians, e.g. 0.1,1.7,3.2")
    e.add_argument("--json", metavar="PATH", help="write the full result as JSON")
    e.add_argument("--plot", metavar="PATH", help="also draw the layout to this PNG")
    e.set_defaults(func=cmd_evaluate)


def cmd_evaluate(args) -> int:
    from ..files import write_json_atomic
    from ..plots.layout import plot_layout

    check_outputs(args, ("json", "plot"))
    problem = build_problem(args)
    ev = problem.evaluate(parse_theta(args.theta), backend=args.backend if args.backend != "python" else "qp")
    print("\n".join(summary_lines(ev, "layout evaluation")))
    if args.plot:
        print(f"  layout plot    {plot_layout(ev, args.plot)}")
    if args.json:
        print(f"  json           {write_json_atomic(args.json, ev.to_dict())}")
    return 0
