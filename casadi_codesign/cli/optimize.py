"""Core sub-commands: ``optimize`` and ``evaluate``."""

from __future__ import annotations

import numpy as np

from .cli import add_problem_options, build_problem, default_plot_path, parse_theta
from .commands_robust import add_uncertainty_options


def register(sub) -> None:
    p = sub.add_parser("optimize", help="find the layout with the largest saturation margin",
                       description="Optimize the attachment angles of the modules and the LQR controller.")
    add_problem_options(p)
    import formulations

    p.add_argument("--formulation", default=formulations.DEFAULT,
                   help=f"solver formulation: {', '.join(formulations.names())} (default {formulations.DEFAULT})")
    p.add_argument("--starts", type=int, default=8, help="number of multi-start local searches (default 8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random starts (default 0)")
    p.add_argument("--json", metavar="PATH", help="write the full result as JSON")
    p.add_argument("--plot", metavar="PATH", help="layout PNG (default ./<payload>-layout.png)")
    p.add_argument("--no-plot", action="store_true", help="do not draw the layout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--robust", action="store_true",
                   help="maximise the worst-case margin over the uncertain payload (nelder-mead) and report it "
                        "next to the nominal optimum under the same uncertainty")
    p.add_argument("--robust-rounds", type=int, default=4,
                   help="largest number of scenario-exchange rounds of --robust (default 4)")
    add_uncertainty_options(p)
    p.set_defaults(func=cmd_optimize)

    e = sub.add_parser("evaluate", help="score one layout", description="Evaluate one layout theta (radians).")
    add_problem_options(e)
    e.add_argument("--theta", required=True, help="comma-separated attachment angles in radians, e.g. 0.1,1.7,3.2")
    e.add_argument("--json", metavar="PATH", help="write the full result as JSON")
    e.add_argument("--plot", metavar="PATH", help="also draw the layout to this PNG")
    e.add_argument("--com-offset", metavar="DX,DY",
                   help="evaluate the payload with its centre of mass moved by DX,DY metres (plan view)")
    add_uncertainty_options(e)
    e.add_argument("--dense-check", type=int, default=64, metavar="K",
                   help="with an uncertainty: worst margin of K random scenarios shown next to the search's "
                        "(default 64, 0 to skip)")
    e.add_argument("--seed", type=int, default=0, help="seed of the scenario samples (default 0)")
    e.set_defaults(func=cmd_evaluate)


def summary_lines(ev, header: str) -> list[str]:
    prob = ev.problem
    lines = [header]
    lines.append(f"  payload        {prob.payload.name} ({prob.payload.mass:.3f} kg), {prob.n_modules} modules, "
                 f"total mass {ev.mass:.3f} kg")
    lines.append("  angles [deg]   " + ", ".join(f"{a:.2f}" for a in np.degrees(ev.theta)))
    lines.append("  angles [rad]   " + ",".join(f"{a:.6f}" for a in ev.theta))
    lines.append(f"  margin         {ev.margin_closed_form:.6f} (closed form)"
                 + (f", {ev.margin_qp:.6f} (8N QPs)" if ev.margin_qp is not None else ""))
    gen = getattr(ev, "generated", None)
    if gen is not None:
        lines.append(f"  {'margin (' + ev.backend + ')':<15}{gen.margin:.6f} (generated code"
                     + (", scipy fallback)" if gen.fallback else f"), J* {gen.h2_cost:.6g}"))
    lines.append(f"  H2 cost J*     {ev.h2_cost:.6g}")
    lines.append(f"  feasible       {'yes' if ev.feasible else 'NO: hover thrust outside the rotor limits'}"
                 f"; binding rotor {ev.closed_form.rotor + 1} ({ev.closed_form.bound} limit)")
    lines.append(f"  spacing        min centre distance {prob.module_distances(ev.theta).min():.3f} m "
                 f"(clearance {prob.clearance:.3f} m)" if prob.n_modules > 1 else "  spacing        single module")
    for i in range(prob.n_modules):
        u = ev.ubar[4 * i : 4 * i + 4]
        lines.append(f"  hover thrust {i + 1:<2d} " + " ".join(f"{v:6.3f}" for v in u) + " N")
    res = ev.residuals()
    lines.append("  residuals      " + ", ".join(f"{k} {v:.1e}" for k, v in res.items()))
    return lines


def cmd_optimize(args) -> int:
    import formulations

    from .io import write_json_atomic
    from .plot import plot_layout

    problem = build_problem(args)
    if args.robust:
        from .commands_robust import cmd_optimize_robust

        return cmd_optimize_robust(args, problem)
    design = formulations.solve(problem, args.formulation, starts=args.starts, seed=args.seed,
                                backend=args.backend, progress=not args.quiet)
    ev = design.evaluation
    lines = summary_lines(ev, f"optimized layout ({design.formulation}, {args.starts} starts, seed {args.seed})")
    lines.append(f"  search         {design.evaluations} cost evaluations in {design.wall_time:.2f} s, "
                 f"status {design.status}")
    print("\n".join(lines))
    if not args.no_plot:
        path = plot_layout(ev, args.plot or default_plot_path(f"{problem.payload.name}-layout"))
        print(f"  layout plot    {path}")
    if args.json:
        print(f"  json           {write_json_atomic(args.json, design.to_dict())}")
    return 0


def cmd_evaluate(args) -> int:
    from .commands_robust import apply_com_offset, robust_evaluate, uncertainty_from_args
    from .io import write_json_atomic
    from .plot import plot_layout

    problem = apply_com_offset(args, build_problem(args))
    uncertainty = uncertainty_from_args(args, problem)
    ev = problem.evaluate(parse_theta(args.theta), backend=args.backend if args.backend != "python" else "qp")
    print("\n".join(summary_lines(ev, "layout evaluation")))
    rob = robust_evaluate(args, problem, ev.theta, uncertainty)
    if rob is not None:
        from .robust import robust_summary_lines

        print("\n".join(robust_summary_lines(rob)))
    if args.plot:
        print(f"  layout plot    {plot_layout(ev, args.plot)}")
    if args.json:
        record = ev.to_dict()
        if rob is not None:
            record["robust"] = rob.to_dict()
        print(f"  json           {write_json_atomic(args.json, record)}")
    return 0
