"""``casadi-codesign robust-check``: the robust and the nominal optimum flown on perturbed payloads."""

from __future__ import annotations

from ..errors import ParameterError
from .common import add_problem_options, build_problem, check_outputs, write_json_output, write_outputs
from .uncertainty import add_uncertainty_options, uncertainty_from_args


def register(sub) -> None:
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
        help="disturbance intensity of the runs (default the nominal intensity of the disturbance model: 0.004 force/torque, 0.01 unit)",
    )
    c.add_argument("--starts", type=int, default=4, help="starts of both optimisations (default 4)")
    c.add_argument("--seed", type=int, default=0, help="seed of starts, payload samples and noise (default 0)")
    c.add_argument("--json", metavar="PATH", help="write the report as JSON")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=cmd_robust_check)


def cmd_robust_check(args) -> int:
    from ..simulation.robust_check import check_lines, robust_simulation_check

    check_outputs(args, ("json",))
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
    if args.json is not None:
        write_outputs([("json", lambda: write_json_output(args, report.to_dict()))])
    return 0
