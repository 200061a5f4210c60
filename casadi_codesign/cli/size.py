"""``casadi-codesign size``: how many modules a payload needs, and how heavy a payload N modules carry."""

from __future__ import annotations

from types import SimpleNamespace

from .common import (
    add_problem_options,
    build_problem,
    check_outputs,
    default_plot_path,
    write_json_output,
    write_outputs,
)
from .uncertainty import add_uncertainty_options, check_count


def register(sub) -> None:
    from .. import formulations
    from ..formulations.robust import ROBUST_DEFAULT

    s = sub.add_parser(
        "size",
        help="how many modules a payload needs, and how heavy a payload N modules carry",
        description="For N = min..max modules: the best layout's margin at noise intensity W, the largest payload "
        "mass meeting the target margin (bisection, layout re-optimised) and the largest that can "
        "hover; the smallest N meeting the target. With uncertainty flags: worst-case margins.",
    )
    add_problem_options(s, with_backend=False, with_modules=False)  # sizing tries its own module counts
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
        default=None,
        metavar="W",
        help="disturbance intensity W (W = w I; margins scale as 1/sqrt(W)); default the nominal intensity of "
        "the disturbance model (0.004 N²s and (N·m)²s force/torque, 0.01 unit)",
    )
    s.add_argument("--max-modules", type=int, default=8, metavar="K", help="largest module count tried (default 8)")
    s.add_argument("--min-modules", type=int, default=2, help="smallest module count tried (default 2)")
    s.add_argument(
        "--formulation",
        default="ipopt-closed-form",
        help=f"optimiser: {', '.join(formulations.names())} (default ipopt-closed-form: its generated NLP is "
        "compiled once per module count and reused for every mass of the bisection; robust sizing uses "
        f"{ROBUST_DEFAULT})",
    )
    s.add_argument("--starts", type=int, default=4, help="starts of the optimisation at the nominal mass (default 4)")
    s.add_argument("--seed", type=int, default=0, help="seed of the random starts (default 0)")
    s.add_argument(
        "--screen",
        type=int,
        default=48,
        metavar="K",
        help="random buildable layouts scored by Problem.cost_batch per module count; the best --seeds start "
        "Nelder-Mead searches next to the formulation's (default 48; 0: none)",
    )
    s.add_argument(
        "--seeds",
        type=int,
        default=2,
        metavar="S",
        help="searches started from the best screened random layouts and from the best layouts of the previous "
        "count with one module added (default 2 each)",
    )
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


def _problem_options(problem) -> dict:
    """Every field of ``problem`` but the payload and the module count (sizing varies those)."""
    from dataclasses import fields

    return {
        f.name: getattr(problem, f.name) for f in fields(problem) if f.init and f.name not in ("payload", "n_modules")
    }


def cmd_size(args) -> int:
    from ..checks import check_count as checked_count
    from ..plots.sizing import plot_sizing
    from ..simulation.noise import nominal_intensity
    from ..study.sizing import size, sizing_lines
    from .uncertainty import uncertainty_from_args

    def count(flag, value, low):
        return checked_count(value, flag, low)

    check_outputs(args, ("json", "plot"))
    payload, template = _template(args)
    plot_path = args.plot or default_plot_path(f"{payload.name}-size")
    if not args.no_plot and args.plot is None:
        check_outputs(args, ("json",), extra={"the default plot": plot_path})
    unc = uncertainty_from_args(args, SimpleNamespace(payload=payload))
    result = size(
        payload,
        args.target_margin,
        noise_intensity=args.noise_intensity
        if args.noise_intensity is not None
        else nominal_intensity(template.disturbance),
        max_modules=args.max_modules,
        min_modules=args.min_modules,
        problem_options=_problem_options(template),
        formulation=args.formulation,
        starts=args.starts,
        seed=args.seed,
        uncertainty=unc,
        gain=args.gain,
        mass_tolerance=args.mass_tolerance,
        screened=count("--screen", args.screen, 0),
        seeds=count("--seeds", args.seeds, 1),
        robust_options={
            "refine": not args.no_refine,
            "samples": check_count("--scenario-samples", args.scenario_samples),
        },
        progress=not args.quiet,
    )
    print("\n".join(sizing_lines(result)))
    print(f"  time           {result.wall_time:.1f} s")
    outputs = []
    if not args.no_plot:
        outputs.append(("plot", lambda: plot_sizing(result, plot_path)))
    if args.json is not None:
        outputs.append(("json", lambda: write_json_output(args, result.to_dict())))
    write_outputs(outputs)
    return 0


def _template(args):
    """The nominal payload, and a problem carrying every other option of the command line.

    The template has 2 modules and a 1 g payload so that it can be built whatever the
    payload's mass (sizing tries its own module counts and masses).
    """
    from types import SimpleNamespace

    from ..payload.loading import load_payload

    payload, _ = load_payload(args.payload, args.mass)
    light = SimpleNamespace(**{**vars(args), "modules": 2, "mass": min(payload.mass, 1e-3)})
    return payload, build_problem(light)
