"""Uncertain-payload options for ``evaluate`` / ``optimize``, and the ``size`` and ``robust-check`` commands."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .cli import add_problem_options, build_problem, default_plot_path
from .errors import ParameterError

__all__ = ["register", "add_uncertainty_options", "uncertainty_from_args"]


def add_uncertainty_options(p, with_gain: bool = True) -> None:
    """The ``--mass-range``, ``--com-radius``/``--com-box``, ``--inertia-scale``, ``--gain`` options."""
    g = p.add_argument_group(
        "uncertain payload",
        "a region of payloads around the nominal one (also read from the payload TOML's [uncertainty] table; "
        "flags override it)",
    )
    g.add_argument(
        "--mass-range", metavar="LO,HI", help="payload mass range in kg, containing the nominal mass, e.g. 0.816,1.224"
    )
    com = g.add_mutually_exclusive_group()
    com.add_argument(
        "--com-radius",
        metavar="R",
        type=float,
        help="centre-of-mass offset disk radius about the nominal centre of mass, m",
    )
    com.add_argument(
        "--com-box",
        metavar="XLO,XHI,YLO,YHI",
        help="centre-of-mass offset box about the nominal centre of mass, m (must contain 0)",
    )
    g.add_argument(
        "--inertia-scale",
        metavar="LO,HI",
        help="range of the factor on the payload inertia about its centre of mass (contains 1)",
    )
    if with_gain:
        g.add_argument(
            "--gain",
            choices=("fixed", "rescheduled"),
            default="fixed",
            help="fixed: the nominal LQR gain flies every payload (default); "
            "rescheduled: gain and hover thrust recomputed per payload",
        )
        g.add_argument(
            "--scenario-samples",
            type=int,
            default=0,
            metavar="K",
            help="random scenarios added to the region's corners before the worst-case search (default 0)",
        )
        g.add_argument(
            "--no-refine",
            action="store_true",
            help="worst case over the corners (and samples) only, without the local search in the region",
        )


def uncertainty_from_args(args, problem):
    """An :class:`Uncertainty` from the payload file's table and the flags, or ``None`` when neither gives one."""
    from .uncertainty import UNCERTAINTY_KEYS, Uncertainty, load_uncertainty_table, parse_number_list

    table = dict(load_uncertainty_table(args.payload) or {})
    source = f"[uncertainty] of {args.payload!r}"
    unknown = set(table) - set(UNCERTAINTY_KEYS)
    if unknown:
        from .errors import PayloadFileError

        raise PayloadFileError(f"{source}: unknown key(s) {sorted(unknown)}; valid keys are {list(UNCERTAINTY_KEYS)}")
    if getattr(args, "mass_range", None) is not None:
        table["mass"] = parse_number_list(args.mass_range, 2, "--mass-range", "0.8,1.2")
    if getattr(args, "com_radius", None) is not None:
        table.pop("com_box", None)
        table["com_radius"] = args.com_radius
    if getattr(args, "com_box", None) is not None:
        x0, x1, y0, y1 = parse_number_list(args.com_box, 4, "--com-box", "-0.05,0.05,-0.02,0.02")
        table.pop("com_radius", None)
        table["com_box"] = [[x0, x1], [y0, y1]]
    if getattr(args, "inertia_scale", None) is not None:
        table["inertia_scale"] = parse_number_list(args.inertia_scale, 2, "--inertia-scale", "0.9,1.1")
    if not table:
        return None
    unc = Uncertainty.from_table(table, source)
    return unc.check_nominal(problem.payload)


def _check_count(name: str, value: int) -> int:
    if value < 0:
        raise ParameterError(f"{name} must be a non-negative integer, got {value}")
    return value


def robust_evaluate(args, problem, theta, unc):
    """Worst case of ``theta`` under the uncertainty ``unc`` (``None`` without one)."""
    from .robust import ScenarioEvaluator

    if unc is None:
        return None
    evaluator = ScenarioEvaluator(problem, unc, args.gain)
    return evaluator.worst_case(
        theta,
        refine=not args.no_refine,
        samples=_check_count("--scenario-samples", args.scenario_samples),
        seed=getattr(args, "seed", 0) or 0,
        dense_check=_check_count("--dense-check", getattr(args, "dense_check", 0)),
    )


def apply_com_offset(args, problem):
    """``problem`` with the payload's centre of mass moved by ``--com-offset DX,DY`` (m)."""
    from .uncertainty import Scenario, parse_number_list, perturbed_payload

    if getattr(args, "com_offset", None) is None:
        return problem
    dx, dy = parse_number_list(args.com_offset, 2, "--com-offset", "0.03,-0.01")
    sc = Scenario(problem.payload.mass, (dx, dy))
    return replace(problem, payload=perturbed_payload(problem.payload, sc))


def cmd_optimize_robust(args, problem) -> int:
    """``optimize --robust``: robust and nominal optimum under the same uncertainty."""
    from formulations.robust import solve_robust

    from .io import write_json_atomic
    from .plot import plot_layout
    from .robust import robust_summary_lines

    unc = uncertainty_from_args(args, problem)
    if unc is None:
        raise ParameterError(
            "--robust needs an uncertainty: --mass-range, --com-radius/--com-box, --inertia-scale, "
            "or an [uncertainty] table in the payload TOML"
        )
    rd = solve_robust(
        problem,
        unc,
        args.gain,
        formulation=args.formulation,
        starts=args.starts,
        seed=args.seed,
        rounds=args.robust_rounds,
        refine=not args.no_refine,
        samples=_check_count("--scenario-samples", args.scenario_samples),
        progress=not args.quiet,
    )
    from .commands_core import summary_lines

    lines = summary_lines(
        rd.robust.evaluation,
        f"robust layout ({rd.robust.formulation}, {args.starts} starts, seed {args.seed}, {args.gain} gain)",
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
    print("\n".join(lines))
    if not args.no_plot:
        path = plot_layout(
            rd.robust.evaluation, args.plot or default_plot_path(f"{problem.payload.name}-robust-layout")
        )
        print(f"  layout plot    {path}")
    if args.json:
        print(f"  json           {write_json_atomic(args.json, rd.to_dict(matrices=True))}")
    return 0


def register(sub) -> None:
    import formulations

    s = sub.add_parser(
        "size",
        help="how many modules a payload needs, and how heavy a payload N modules carry",
        description="For N = min..max modules: the best layout's margin at noise intensity W, the largest payload "
        "mass meeting the target margin (bisection, layout re-optimised) and the largest that can "
        "hover; the smallest N meeting the target. With uncertainty flags: worst-case margins.",
    )
    add_problem_options(s, with_backend=False)
    s.add_argument(
        "--target-margin",
        type=float,
        required=True,
        metavar="M",
        help="required margin, standard deviations at --noise-intensity",
    )
    s.add_argument(
        "--noise-intensity",
        type=float,
        default=1.0,
        metavar="W",
        help="disturbance intensity W (W = w I; margins scale as 1/sqrt(W)); default 1",
    )
    s.add_argument("--max-modules", type=int, default=8, metavar="K", help="largest module count tried (default 8)")
    s.add_argument("--min-modules", type=int, default=2, help="smallest module count tried (default 2)")
    s.add_argument(
        "--formulation",
        default="ipopt-closed-form",
        help=f"optimiser: {', '.join(formulations.names())} (default ipopt-closed-form; "
        "robust sizing uses nelder-mead)",
    )
    s.add_argument("--starts", type=int, default=4, help="starts of the optimisation at the nominal mass (default 4)")
    s.add_argument("--seed", type=int, default=0, help="seed of the random starts (default 0)")
    s.add_argument(
        "--mass-tolerance",
        type=float,
        default=0.01,
        help="relative width at which the mass bisections stop (default 0.01)",
    )
    add_uncertainty_options(s)
    s.add_argument("--json", metavar="PATH", help="write {rows: [...], smallest_modules} as JSON")
    s.add_argument("--plot", metavar="PATH", help="PNG of margin and max mass against N (default ./<payload>-size.png)")
    s.add_argument("--no-plot", action="store_true", help="do not draw the PNG")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_size)

    c = sub.add_parser(
        "robust-check",
        help="fly the robust and the nominal optimum on sampled perturbed payloads (nonlinear simulator)",
        description="Optimise the nominal and the robust layout, then simulate both with the nominal controller "
        "on payloads drawn from the uncertainty region; report saturation fraction and divergences.",
    )
    add_problem_options(c, with_backend=False)
    add_uncertainty_options(c)
    c.add_argument("--payloads", type=int, default=8, help="sampled perturbed payloads per layout (default 8)")
    c.add_argument("--duration", type=float, default=10.0, help="simulated time per run, s (default 10)")
    c.add_argument(
        "--noise-intensity",
        type=float,
        default=None,
        metavar="W",
        help="disturbance intensity of the runs (default the simulator's nominal 0.01)",
    )
    c.add_argument("--starts", type=int, default=4, help="starts of both optimisations (default 4)")
    c.add_argument("--seed", type=int, default=0, help="seed of starts, payload samples and noise (default 0)")
    c.add_argument("--json", metavar="PATH", help="write the report as JSON")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=cmd_robust_check)


def _problem_options(problem) -> dict:
    """Every field of ``problem`` but the payload and the module count (sizing varies those)."""
    from dataclasses import fields

    return {
        f.name: getattr(problem, f.name) for f in fields(problem) if f.init and f.name not in ("payload", "n_modules")
    }


def cmd_size(args) -> int:
    from .io import write_json_atomic
    from .sizing import plot_sizing, size, sizing_lines

    args.modules = args.modules or 2  # the problem options only define the payload and module type here
    problem = _nominal_problem(args)
    unc = uncertainty_from_args(args, problem)
    result = size(
        problem.payload,
        args.target_margin,
        noise_intensity=args.noise_intensity,
        max_modules=args.max_modules,
        min_modules=args.min_modules,
        problem_options=_problem_options(problem),
        formulation=args.formulation,
        starts=args.starts,
        seed=args.seed,
        uncertainty=unc,
        gain=args.gain,
        mass_tolerance=args.mass_tolerance,
        robust_options={
            "refine": not args.no_refine,
            "samples": _check_count("--scenario-samples", args.scenario_samples),
        },
        progress=not args.quiet,
    )
    print("\n".join(sizing_lines(result)))
    print(f"  time           {result.wall_time:.1f} s")
    if not args.no_plot:
        print(f"  plot           {plot_sizing(result, args.plot or default_plot_path(f'{problem.payload.name}-size'))}")
    if args.json:
        print(f"  json           {write_json_atomic(args.json, result.to_dict())}")
    return 0


def _nominal_problem(args):
    """The problem of the options, with a module count that fits (sizing tries its own counts)."""
    from .errors import InfeasibleHover

    try:
        return build_problem(args)
    except InfeasibleHover:
        args.modules = args.max_modules
        return build_problem(args)


def cmd_robust_check(args) -> int:
    from .io import write_json_atomic
    from .robust_check import check_lines, robust_simulation_check

    problem = build_problem(args)
    unc = uncertainty_from_args(args, problem)
    if unc is None:
        raise ParameterError(
            "robust-check needs an uncertainty: --mass-range, --com-radius/--com-box, "
            "--inertia-scale, or an [uncertainty] table in the payload TOML"
        )
    report = robust_simulation_check(
        problem,
        unc,
        gain=args.gain,
        payloads=args.payloads,
        duration=args.duration,
        noise_intensity=args.noise_intensity,
        starts=args.starts,
        seed=args.seed,
        refine=not args.no_refine,
        progress=not args.quiet,
    )
    print("\n".join(check_lines(report)))
    if args.json:
        print(f"  json           {write_json_atomic(args.json, report.to_dict())}")
    return 0
