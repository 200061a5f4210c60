"""``casadi-codesign evaluate``: every intermediate of one layout θ."""

from __future__ import annotations

from .common import (
    add_backend_option,
    add_problem_options,
    add_theta_options,
    check_outputs,
    design_lines,
    problem_and_theta,
    summary_lines,
)


def register(sub) -> None:
    e = sub.add_parser(
        "evaluate",
        help="score one layout",
        description="Evaluate one layout: --theta (radians), --theta-deg (degrees), or the problem "
        "and theta of a design file written by optimize --json (--design FILE.json).",
    )
    add_problem_options(e, with_backend=False)
    add_theta_options(e.add_argument_group("layout"))
    c = e.add_argument_group("cost")
    add_backend_option(c, default_note="python: the closed form, checked by the 8N QPs")
    o = e.add_argument_group("output")
    o.add_argument(
        "--json",
        metavar="PATH",
        help="write the full result as JSON, a design file for --design (default: not written)",
    )
    o.add_argument("--plot", metavar="PATH", help="draw the layout to this PNG (default: no plot)")
    e.set_defaults(func=cmd_evaluate)


def cmd_evaluate(args) -> int:
    from ..files import write_json_atomic
    from ..plots.layout import plot_layout

    check_outputs(args, ("json", "plot"))
    problem, theta, loaded = problem_and_theta(args)
    ev = problem.evaluate(theta, backend=args.backend if args.backend != "python" else "qp")
    print("\n".join(summary_lines(ev, "layout evaluation") + design_lines(loaded, theta, ev.margin_closed_form)))
    if args.plot:
        print(f"  layout plot    {plot_layout(ev, args.plot)}")
    if args.json:
        print(f"  json           {write_json_atomic(args.json, ev.to_dict())}")
    return 0
