"""Core sub-commands: ``optimize`` and ``evaluate``."""

from __future__ import annotations

import numpy as np

from .cli import add_problem_options, build_problem, default_plot_path, parse_theta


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
    p.set_defaults(func=cmd_optimize)

    e = sub.add_parser("evaluate", help="score one layout", description="Evaluate one layout theta (radians).")
    add_problem_options(e)
    e.add_argument("--theta", required=True, help="comma-separated attachment angles in radians, e.g. 0.1,1.7,3.2")
    e.add_argument("--json", metavar="PATH", help="write the full result as JSON")
    e.add_argument("--plot", metavar="PATH", help="also draw the layout to this PNG")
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
    design = formulations.solve(problem, args.formulation, starts=args.starts, seed=args.seed,
                                backend=args.backend, progress=not args.quiet)
    ev = design.evaluation
    lines = summary_lines(ev, f"optimized layout ({design.formulation}, {args.starts} starts, seed {args.seed})")
    lines.append(f"  search         {design.evaluations} cost evaluations in {design.wall_time:.2f} s, "
                 f"status {design.status}")
    others = [n for n in formulations.names() if n != design.formulation]
    lines.append(f"  formulation    {design.formulation} ({formulations.path_of(design)}); "
                 f"others: --formulation {'|'.join(others)}")
    print("\n".join(lines))
    if not args.no_plot:
        path = plot_layout(ev, args.plot or default_plot_path(f"{problem.payload.name}-layout"))
        print(f"  layout plot    {path}")
    if args.json:
        print(f"  json           {write_json_atomic(args.json, design.to_dict())}")
    return 0


def cmd_evaluate(args) -> int:
    from .io import write_json_atomic
    from .plot import plot_layout

    problem = build_problem(args)
    ev = problem.evaluate(parse_theta(args.theta), backend=args.backend if args.backend != "python" else "qp")
    print("\n".join(summary_lines(ev, "layout evaluation")))
    if args.plot:
        print(f"  layout plot    {plot_layout(ev, args.plot)}")
    if args.json:
        print(f"  json           {write_json_atomic(args.json, ev.to_dict())}")
    return 0
