"""``casadi-codesign evaluate``: every intermediate of one layout θ."""

from __future__ import annotations

from .common import (
    add_backend_option,
    add_problem_options,
    add_theta_options,
    check_outputs,
    design_lines,
    problem_and_theta,
    seed_arg,
    summary_lines,
    write_json_output,
    write_outputs,
)
from .uncertainty import add_uncertainty_options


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
    add_uncertainty_options(e)
    e.add_argument(
        "--com-offset",
        metavar="DX,DY",
        help="evaluate the payload with its centre of mass moved by DX,DY metres (plan view); "
        "write --com-offset=-0.03,0.01 when DX is negative (default: no offset)",
    )
    e.add_argument(
        "--dense-check",
        type=int,
        default=64,
        metavar="K",
        help="with an uncertainty: worst margin of K random scenarios shown next to the search's "
        "(default 64, 0 to skip)",
    )
    e.add_argument("--seed", type=seed_arg, default=0, help="seed of the scenario samples (default 0)")
    e.set_defaults(func=cmd_evaluate)


def cmd_evaluate(args) -> int:
    from ..plots.layout import plot_layout
    from .uncertainty import apply_com_offset, robust_evaluate, uncertainty_from_args

    check_outputs(args, ("json", "plot"))
    problem, theta, loaded = problem_and_theta(args)
    problem = apply_com_offset(args, problem)
    uncertainty = uncertainty_from_args(args, problem)
    ev = problem.evaluate(theta, backend=args.backend if args.backend != "python" else "qp")
    # A moved centre of mass is another problem than the design file's: its recorded margin does not apply.
    checked = loaded if not getattr(args, "com_offset", None) else None
    print("\n".join(summary_lines(ev, "layout evaluation") + design_lines(checked, theta, ev.margin_closed_form)))
    rob = robust_evaluate(args, problem, ev.theta, uncertainty)
    if rob is not None:
        from ..cost.robust import robust_summary_lines

        print("\n".join(robust_summary_lines(rob)))
    outputs = []
    if args.plot is not None:
        outputs.append(("layout plot", lambda: plot_layout(ev, args.plot)))
    if args.json is not None:
        record = ev.to_dict()
        if rob is not None:
            record["robust"] = rob.to_dict()
        outputs.append(("json", lambda: write_json_output(args, record)))
    write_outputs(outputs)
    return 0
