"""``casadi-codesign evaluate``: every intermediate of one layout θ."""

from __future__ import annotations

from .common import add_problem_options, build_problem, check_outputs, parse_theta, summary_lines
from .uncertainty import add_uncertainty_options


def register(sub) -> None:
    e = sub.add_parser("evaluate", help="score one layout", description="Evaluate one layout theta (radians).")
    add_problem_options(e)
    e.add_argument("--theta", required=True, help="comma-separated attachment angles in radians, e.g. 0.1,1.7,3.2")
    e.add_argument("--json", metavar="PATH", help="write the full result as JSON")
    e.add_argument("--plot", metavar="PATH", help="also draw the layout to this PNG")
    e.add_argument(
        "--com-offset",
        metavar="DX,DY",
        help="evaluate the payload with its centre of mass moved by DX,DY metres (plan view); "
        "write --com-offset=-0.03,0.01 when DX is negative",
    )
    add_uncertainty_options(e)
    e.add_argument(
        "--dense-check",
        type=int,
        default=64,
        metavar="K",
        help="with an uncertainty: worst margin of K random scenarios shown next to the search's "
        "(default 64, 0 to skip)",
    )
    e.add_argument("--seed", type=int, default=0, help="seed of the scenario samples (default 0)")
    e.set_defaults(func=cmd_evaluate)


def cmd_evaluate(args) -> int:
    from ..files import write_json_atomic
    from ..plots.layout import plot_layout
    from .uncertainty import apply_com_offset, robust_evaluate, uncertainty_from_args

    check_outputs(args, ("json", "plot"))
    problem = apply_com_offset(args, build_problem(args))
    uncertainty = uncertainty_from_args(args, problem)
    ev = problem.evaluate(parse_theta(args.theta), backend=args.backend if args.backend != "python" else "qp")
    print("\n".join(summary_lines(ev, "layout evaluation")))
    rob = robust_evaluate(args, problem, ev.theta, uncertainty)
    if rob is not None:
        from ..cost.robust import robust_summary_lines

        print("\n".join(robust_summary_lines(rob)))
    if args.plot:
        print(f"  layout plot    {plot_layout(ev, args.plot)}")
    if args.json:
        record = ev.to_dict()
        if rob is not None:
            record["robust"] = rob.to_dict()
        print(f"  json           {write_json_atomic(args.json, record)}")
    return 0
