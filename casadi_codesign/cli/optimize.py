"""``casadi-codesign optimize``: the layout with the largest saturation margin, by a registered formulation."""

from __future__ import annotations

import argparse
import math

import numpy as np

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
    write_json_output,
    write_outputs,
)
from .uncertainty import add_uncertainty_options


class _HelpFormatter(argparse.HelpFormatter):
    """Wrapped description and options; the epilog (each formulation's options, one a line) as written."""

    def _fill_text(self, text, width, indent):
        if text.startswith(_EPILOG_HEAD):
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


_EPILOG_HEAD = "formulations and their options"


def _budget_help(formulations) -> str:
    """``--budget``: what one unit is for each formulation, from their records."""
    by_unit: dict[tuple[str, str], list[str]] = {}
    for spec in formulations.specs():
        if spec.budget is not None:
            by_unit.setdefault((spec.budget.unit, spec.budget.default), []).append(spec.name)
    parts = [f"{unit} for {', '.join(names)} (default {default})" for (unit, default), names in by_unit.items()]
    return "budget of each local search: " + "; ".join(parts) + "; a search that runs out says so in its status"


def register(sub) -> None:
    from .. import formulations
    from ..formulations.robust import ROBUST_DEFAULT, robust_names

    hessian = [s.name for s in formulations.specs() if s.supports_hessian]
    p = sub.add_parser(
        "optimize",
        help="find the buildable layout with the largest saturation margin",
        description="Optimize the attachment angles of the modules and the LQR controller, "
        "keeping every rotor off the payload and the modules apart. Exit status 0 "
        "when the search converged to a feasible, buildable layout, 1 when no start "
        "found one or the search ran out of its budget (the result is still printed "
        "and written), 2 on bad input. --json writes a "
        "design file that evaluate, simulate, codegen and compare read with --design.",
        epilog=f"{_EPILOG_HEAD} (Python API: formulations.solve(problem, name, **options)):\n"
        + formulations.options_help(),
        formatter_class=_HelpFormatter,
    )
    add_problem_options(p, with_backend=False, with_design=False)

    s = p.add_argument_group("search")
    s.add_argument(
        "--formulation",
        default=None,
        help=f"solver formulation: {', '.join(formulations.names())} (default {formulations.DEFAULT}; "
        f"{ROBUST_DEFAULT} with --robust)",
    )
    s.add_argument("--starts", type=count_arg, default=8, help="number of multi-start local searches (default 8)")
    s.add_argument(
        "--budget",
        type=count_arg,
        default=None,
        metavar="N",
        help=_budget_help(formulations),
    )
    s.add_argument("--seed", type=seed_arg, default=0, help="seed of the random starts (default 0)")
    s.add_argument(
        "--hessian",
        choices=("lbfgs", "exact"),
        default=None,
        help=f"Hessian of the Lagrangian for {', '.join(hessian)}: IPOPT's L-BFGS approximation (default) or "
        "exact second derivatives (its generated NLP takes longer to build)",
    )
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
    s.add_argument(
        "--robust",
        action="store_true",
        help="maximise the worst-case margin over the uncertain payload and report it next to the "
        f"nominal optimum under the same uncertainty (--formulation {' or '.join(robust_names())}; "
        f"default {ROBUST_DEFAULT})",
    )
    s.add_argument(
        "--robust-rounds",
        type=count_arg,
        default=4,
        help="largest number of scenario-exchange rounds of --robust (default 4)",
    )
    add_uncertainty_options(p)
    p.set_defaults(func=cmd_optimize)


def _hessian_option(args, spec) -> dict:
    """``{"hessian": ...}`` when ``--hessian`` is given to a formulation whose record supports it; refused for others."""
    if args.hessian is None:
        return {}
    if not spec.supports_hessian:
        from .. import formulations

        which = ", ".join(s.name for s in formulations.specs() if s.supports_hessian)
        raise ParameterError(f"--hessian applies to {which} only, not {spec.name}; drop --hessian")
    return {"hessian": args.hessian}


def _budget_option(args, spec) -> dict:
    """``{budget option: N}`` for ``--budget N`` (the option the formulation's record names)."""
    if args.budget is None:
        return {}
    if args.budget < 1:
        raise ParameterError(f"--budget must be a positive integer, got {args.budget}")
    if spec.budget is None:
        raise ParameterError(f"formulation {spec.name} has no per-search budget; drop --budget")
    return {spec.budget.option: args.budget}


def cmd_optimize(args) -> int:
    from .. import formulations
    from ..plots.layout import plot_layout

    check_outputs(args, ("json", "plot"))
    if not args.no_plot and args.plot is None:
        check_output_file(default_plot_path("payload"), "default layout plot (--plot, or --no-plot)")
    problem = build_problem(args)
    if not args.no_plot and args.plot is None:
        name = problem.payload.name + ("-robust" if args.robust else "")
        check_outputs(args, ("json",), extra={"the default layout plot": default_plot_path(name)})
    if args.robust:
        from ..formulations.robust import ROBUST_DEFAULT

        if args.hessian is not None:
            raise ParameterError("--hessian does not apply to --robust; drop --hessian")
        args.formulation = args.formulation or ROBUST_DEFAULT
        return cmd_optimize_robust(args, problem)
    args.formulation = args.formulation or formulations.DEFAULT
    spec = formulations.get(args.formulation)
    # A first run never waits for a compiler: interpreted now, compiled in the background for the next run.
    from ..cost.codegen import background as cg_background

    with cg_background.preferred("background"):
        design = formulations.solve(
            problem,
            args.formulation,
            starts=args.starts,
            seed=args.seed,
            backend=args.backend,
            progress=not args.quiet,
            **_budget_option(args, spec),
            **_hessian_option(args, spec),
        )
    ev = design.evaluation
    lines = summary_lines(
        ev, f"optimized layout ({design.formulation}, {plural(args.starts, 'start')}, seed {args.seed})"
    )
    compiled = (
        f" (plus {design.compile_time:.1f} s building {_built_code(design)} before it)"
        if design.compile_time >= 0.05
        else ""
    )
    lines.append(
        f"  search         {plural(design.evaluations, 'cost evaluation')} in {design.wall_time:.2f} s{compiled}"
    )
    note = backend_note(args, spec)
    if note:
        lines.append(note)
    lines.append(f"  status         {design.status}")
    others = [n for n in formulations.names() if n != design.formulation]
    lines.append(
        f"  formulation    {design.formulation} ({formulations.path_of(design)}); "
        f"others: --formulation {'|'.join(others)}"
    )
    if "background_compile" in design.extras:
        lines.append(f"  compiled code  {_background_line(design.extras['background_compile'])}")
    if design.message:
        lines.append(f"  message        {design.message}")
    if design.budget_stopped:
        lines.append("  WARNING        the search ran out of its budget: this layout may fall short of the best one")
    print("\n".join(lines))
    outputs = []
    if not args.no_plot:
        outputs.append(("layout plot", lambda: plot_layout(ev, args.plot or default_plot_path(problem.payload.name))))
    if args.json is not None:
        outputs.append(("json", lambda: write_json_output(args, design.to_dict())))
    write_outputs(outputs)
    if not design.ok:
        import sys

        print(
            f"casadi-codesign optimize: {design.status}" + (f": {design.message}" if design.message else ""),
            file=sys.stderr,
        )
        return 1
    return 0


def _background_line(bg: dict) -> str:
    """What the summary says about the background build of a shape with nothing cached yet."""
    ran = "none cached for this shape yet, so this run used the interpreted NLP; "
    if bg.get("started"):
        return ran + f"a compiled version is being built in the background (pid {bg['pid']}, log {bg['log']})"
    if "another process" in bg.get("reason", ""):
        return ran + "a compiled version is being built by another process"
    return ran + f"no compiled version is being built: {bg.get('reason')}"


def _built_code(design) -> str:
    """What was generated (or loaded) before the search: the formulation's NLP, the cost's code, its functions."""
    from ..cost.backends import get_backend

    nlp = design.info.nlp_library
    if nlp is None and "background_compile" in design.extras:
        return f"the interpreted NLP of {design.formulation}"
    if nlp is not None:
        return f"the generated NLP of {design.formulation}" + (" (cached: loading only)" if nlp.reused else "")
    if getattr(get_backend(design.backend), "compiled", None) is not None:
        return f"the {design.backend} cost's generated code and the search's CasADi functions"
    return "the search's CasADi functions (keep-out penalty)"


def plural(count: int, word: str) -> str:
    """``"1 start"``, ``"8 starts"``."""
    return f"{count} {word}" if count == 1 else f"{count} {word}s"


def backend_note(args, spec) -> str | None:
    """What ``--backend`` changed for formulation ``spec`` (a line), or ``None`` when it was not given."""
    from ..cost.backends import DEFAULT_BACKEND

    if args.backend == DEFAULT_BACKEND or args.backend not in spec.paths:
        return None
    given, default = spec.paths[args.backend], spec.paths.get(DEFAULT_BACKEND)
    if given == default:
        return (
            f"  backend        --backend {args.backend} changed nothing in the search: {spec.name} computes through "
            f"{given} with backend {DEFAULT_BACKEND} too"
            + (" (its own generated NLP)" if spec.codegen is not None else "")
        )
    return f"  backend        --backend {args.backend}: the search computed through {given} (default: {default})"


def cmd_optimize_robust(args, problem) -> int:
    """``optimize --robust``: robust and nominal optimum under the same uncertainty."""
    from .. import formulations
    from ..cost.robust import robust_summary_lines
    from ..formulations.robust import solve_robust
    from ..plots.layout import layout_title, plot_layout
    from .uncertainty import check_count, uncertainty_from_args

    unc = uncertainty_from_args(args, problem)
    if unc is None:
        raise ParameterError(
            "--robust needs an uncertainty: --mass-range, --com-radius/--com-box, --inertia-scale, "
            "or an [uncertainty] table in the payload TOML"
        )
    budget = _budget_option(args, formulations.get(args.formulation))
    from ..cost.codegen import background as cg_background

    # As the nominal optimize: nothing waits for a compiler; what is not cached runs interpreted now.
    with cg_background.preferred("background"):
        rd = solve_robust(
            problem,
            unc,
            args.gain,
            formulation=args.formulation,
            **budget,
            starts=args.starts,
            seed=args.seed,
            rounds=args.robust_rounds,
            refine=not args.no_refine,
            samples=check_count("--scenario-samples", args.scenario_samples),
            progress=not args.quiet,
        )
    lines = summary_lines(
        rd.robust.evaluation,
        f"robust layout ({rd.robust.formulation}, {plural(args.starts, 'start')}, seed {args.seed}, {args.gain} gain)",
    )
    lines += robust_summary_lines(rd.robust_evaluation, "  robust layout under the uncertain payload")
    lines.append("  nominal optimum angles [deg] " + ", ".join(f"{a:.2f}" for a in np.degrees(rd.nominal.theta)))
    lines += robust_summary_lines(rd.nominal_evaluation, "  nominal optimum under the same uncertain payload")

    def fmt(m):
        return f"{m:.6f}" if math.isfinite(m) else "-inf"

    r, n = rd.robust_evaluation, rd.nominal_evaluation
    lines.append(
        f"  trade-off      robust layout: nominal {fmt(r.nominal_margin)}, worst {fmt(r.worst_margin)}; "
        f"nominal optimum: nominal {fmt(n.nominal_margin)}, worst {fmt(n.worst_margin)}"
    )
    lines.append(
        f"  exchange       {len(rd.rounds)} round(s), scenario-set bound {fmt(rd.upper_bound)}, "
        f"{'converged' if rd.converged else 'NOT converged (raise --robust-rounds)'}, {rd.wall_time:.1f} s"
    )
    round_paths = list(dict.fromkeys(r["path"] for r in rd.rounds if r.get("path")))
    lines.append(
        f"  paths          nominal optimum: {formulations.path_of(rd.nominal)}; "
        f"exchange rounds: {'; '.join(round_paths) or 'none'}"
    )
    builds = [rd.nominal.extras.get("background_compile")] + [r.get("background_compile") for r in rd.rounds]
    seen = set()
    for bg in builds:  # one line per library: the round that started its build, not the later ones
        if bg and (bg.get("log") or bg.get("reason")) not in seen:
            seen.add(bg.get("log") or bg.get("reason"))
            lines.append(f"  compiled code  {_background_line(bg)}")
    last = rd.rounds[-1].get("status", "") if rd.rounds else ""
    if last.startswith("no round result"):
        lines.append(f"  WARNING        exchange stopped: {last}")
    print("\n".join(lines))
    outputs = []
    if not args.no_plot:
        plot_path = args.plot or default_plot_path(f"{problem.payload.name}-robust")
        # The title gives the worst case over the uncertain payload beside the nominal margin.
        title = f"{layout_title(rd.robust.evaluation)}\nrobust layout: worst case {fmt(r.worst_margin)} σ " + (
            f"over the uncertain payload (nominal optimum's worst case {fmt(n.worst_margin)} σ)"
        )
        outputs.append(("layout plot", lambda: plot_layout(rd.robust.evaluation, plot_path, title=title)))
    if args.json is not None:
        outputs.append(("json", lambda: write_json_output(args, rd.to_dict(matrices=True))))
    write_outputs(outputs)
    if not problem.buildable(rd.robust.theta):
        import sys

        print(
            "casadi-codesign optimize: infeasible: no start found a buildable robust layout (see the violations above)",
            file=sys.stderr,
        )
        return 1
    return 0
