"""Sub-command ``simulate``: fly one layout in the nonlinear closed-loop simulator."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError
from .common import add_problem_options, build_problem, check_outputs, count_arg, parse_theta, seed_arg


def _triple(text: str, what: str) -> tuple[float, float, float]:
    try:
        v = [float(c) for c in text.replace(" ", "").split(",") if c]
    except ValueError:
        raise ParameterError(f"{what} must be three comma-separated numbers like 0.1,0.1,-0.02; got {text!r}") from None
    if len(v) != 3:
        raise ParameterError(f"{what} must be three comma-separated numbers like 0.1,0.1,-0.02; got {text!r}")
    return tuple(v)


def register(sub) -> None:
    from ..simulation import NOMINAL_INTENSITY, NOMINAL_INTENSITY_UNIT, SCENARIOS

    p = sub.add_parser(
        "simulate", help="fly a layout in the nonlinear closed-loop simulator",
        description="Simulate one layout theta (radians) in closed loop: full nonlinear rigid-body model, "
                    "per-rotor thrust saturation, LQR (or H-infinity) gain plus hover feedforward, seeded "
                    "white-noise disturbances, optional wind, added mass, reference step or circle.",
    )
    add_problem_options(p, with_backend=False)
    p.add_argument("--theta", required=True, help="comma-separated attachment angles in radians")
    p.add_argument("--scenario", choices=SCENARIOS, default="hover", help="what to fly (default hover)")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds (default: hover/wind 60, step 10, added-mass 12, circle one lap + 3)")
    p.add_argument("--seed", type=seed_arg, default=0, help="noise and gust seed (default 0)")
    p.add_argument("--noise-intensity", type=float, default=None,
                   help=f"white-noise intensity W = s*I of the disturbance, in the disturbance model's units "
                        f"squared times s (default: nominal, {NOMINAL_INTENSITY} N^2 s for physical, "
                        f"{NOMINAL_INTENSITY_UNIT} (m/s^2)^2 s for unit; 0 for none)")
    p.add_argument("--control-rate", type=float, default=200.0, help="controller rate in Hz (default 200)")
    p.add_argument("--substeps", type=count_arg, default=1, help="RK4 steps per controller period (default 1)")
    p.add_argument("--controller", choices=("h2", "hinf"), default="h2",
                   help="feedback gain: the design's LQR (h2, default) or H-infinity state feedback")
    p.add_argument("--gamma-factor", type=float, default=1.1,
                   help="H-infinity: gamma as a multiple of the least feasible gamma (default 1.1)")
    w = p.add_argument_group("wind (scenario wind, or any scenario with --wind-speed)")
    w.add_argument("--wind-speed", type=float, default=None, help="mean wind speed, m/s (wind scenario: 1)")
    w.add_argument("--wind-direction", type=float, default=0.0, help="direction the wind blows to, degrees from x")
    w.add_argument("--gust-std", type=float, default=0.3, help="gust standard deviation per axis, m/s (0.3)")
    s = p.add_argument_group("step, added mass, circle")
    s.add_argument("--step", type=float, default=1.0, help="step size along x, m (default 1)")
    s.add_argument("--step-time", type=float, default=1.0, help="step instant, s (default 1)")
    s.add_argument("--added-mass", type=float, default=None, help="added point mass, kg (default 10%% of total)")
    s.add_argument("--added-mass-fraction", type=float, default=0.10,
                   help="added mass as a fraction of the total mass when --added-mass is not given (0.10)")
    s.add_argument("--added-mass-position", default=None,
                   help="x,y,z in the payload frame, m (default: 2/3 of the way to the outline at 45°, 2 cm below)")
    s.add_argument("--added-mass-time", type=float, default=2.0, help="attachment instant, s (default 2)")
    s.add_argument("--circle-diameter", type=float, default=2.0, help="m (default 2)")
    s.add_argument("--circle-speed", type=float, default=0.5, help="m/s (default 0.5)")
    s.add_argument("--circle-height", type=float, default=2.0, help="m (default 2)")
    p.add_argument("--burn-in", type=float, default=5.0,
                   help="hover scenarios: seconds skipped before the empirical covariance (default 5)")
    p.add_argument("--json", metavar="PATH", help="write the summary (and covariances) as JSON")
    p.add_argument("--csv", metavar="PATH", help="write the time series (t, state, reference, thrusts) as CSV")
    p.add_argument("--plot", metavar="PATH", help="time-series PNG")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_simulate)


def run_from_args(args):
    """``(evaluation, result, record)`` for parsed ``simulate`` options (used by the CLI and tests)."""
    from ..control.hinf import hinf_design_gain
    from ..simulation import (
        Circle,
        ClosedLoop,
        Wind,
        added_mass_metrics,
        mahalanobis_to_saturation,
        scenario_options,
        step_metrics,
        tracking_metrics,
    )
    from ..simulation.monte_carlo import predicted_saturation

    if not (math.isfinite(args.control_rate) and args.control_rate > 0):
        raise ParameterError(f"--control-rate must be a positive number of Hz, got {args.control_rate}")
    check_outputs(args, ("json", "plot", "csv"))
    problem = build_problem(args)
    evaluation = problem.evaluate(parse_theta(args.theta))
    wind = None
    if args.scenario == "wind" or args.wind_speed is not None:
        wind = Wind(speed=1.0 if args.wind_speed is None else args.wind_speed,
                    direction=math.radians(args.wind_direction), gust_std=args.gust_std)
    pos = _triple(args.added_mass_position, "--added-mass-position") if args.added_mass_position else None
    opts = scenario_options(
        args.scenario, evaluation, duration=args.duration, seed=args.seed,
        noise_intensity=args.noise_intensity, control_period=1.0 / args.control_rate, wind=wind,
        step_offset=(args.step, 0.0, 0.0), step_time=args.step_time, added_mass=args.added_mass,
        added_mass_fraction=args.added_mass_fraction, added_mass_position=pos,
        added_mass_time=args.added_mass_time,
        circle=Circle(args.circle_diameter, args.circle_speed, args.circle_height),
    )
    from dataclasses import replace

    opts = replace(opts, substeps=args.substeps)
    gain, record_extra = None, {}
    if args.controller == "hinf":
        best, used = hinf_design_gain(evaluation, args.gamma_factor)
        gain = used.K
        record_extra["hinf"] = {
            "gamma_least": best.gamma, "gamma_infeasible": best.gamma_infeasible, "gamma_used": used.gamma,
            "iterations": best.iterations, "riccati_residual": used.residual(),
        }
    loop = ClosedLoop(evaluation, gain, args.controller)
    result = loop.run(opts, progress=not args.quiet)
    record = {
        "scenario": args.scenario,
        "payload": problem.payload.name,
        "modules": problem.n_modules,
        "theta": evaluation.theta.tolist(),
        "seed": args.seed,
        "noise_intensity": float(opts.noise_intensity[0, 0]),
        "control_rate": args.control_rate,
        "design_margin": evaluation.margin_closed_form,
        "mahalanobis_intensity": opts.mahalanobis_intensity,
        "hover_mahalanobis": float(
            mahalanobis_to_saturation(evaluation.ubar, loop.sigma_unit * math.sqrt(opts.mahalanobis_intensity),
                                      problem.u_min, problem.u_max)[0]
        ),
        **result.summary(),
        **record_extra,
    }
    W = opts.noise_intensity
    S2 = result.predicted_covariance
    pred = predicted_saturation(evaluation.ubar, loop.K, S2, problem.u_min, problem.u_max, seed=args.seed)
    record["predicted_saturation"] = pred.to_dict()
    record["predicted_margin"] = (
        float(evaluation.margin_closed_form / math.sqrt(W[0, 0])) if W[0, 0] > 0 and args.controller == "h2" else None
    )
    if args.scenario in ("hover", "wind"):
        if result.time.size and result.time[-1] > args.burn_in:
            record["empirical_covariance"] = result.empirical_covariance(args.burn_in).tolist()
        else:
            record["empirical_covariance"] = None
        record["predicted_covariance"] = S2.tolist()
        record["covariance_burn_in"] = args.burn_in
        record["state_order"] = ["x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r"]
    if result.status == "ok" or result.time.size:
        try:
            if args.scenario == "step":
                record["step"] = step_metrics(result)
            elif args.scenario == "added-mass":
                record["added_mass"] = added_mass_metrics(result)
            elif args.scenario == "circle":
                record["tracking"] = tracking_metrics(result)
        except ParameterError as exc:
            record["metrics_error"] = str(exc)
    return evaluation, result, record


def _write_csv(path, result) -> str:
    import io

    from ..files import atomic_write_bytes
    from ..vehicle.rigid_body import STATE_NAMES

    n_u = result.thrust_command.shape[1]
    header = (["t"] + list(STATE_NAMES) + [f"ref_{s}" for s in STATE_NAMES]
              + [f"u_cmd_{k + 1}" for k in range(n_u)] + [f"u_{k + 1}" for k in range(n_u)] + ["mahalanobis"])
    data = np.column_stack([result.time, result.state, result.reference, result.thrust_command,
                            result.thrust_applied, result.mahalanobis])
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", header=",".join(header), comments="", fmt="%.9g")
    return str(atomic_write_bytes(path, buf.getvalue().encode()))


def cmd_simulate(args) -> int:
    from ..files import write_json_atomic

    evaluation, result, record = run_from_args(args)
    rm = record["rmse"]
    lines = [
        f"simulation: {args.scenario}, {record['payload']}, {record['modules']} modules, controller {args.controller}, "
        f"seed {args.seed}",
        "  angles [deg]   " + ", ".join(f"{a:.2f}" for a in np.degrees(evaluation.theta)),
        f"  status         {result.status}" + (f" ({result.message})" if result.message else ""),
        f"  simulated      {record['duration']:.2f} s, {record['samples']} controller steps",
        "  RMSE           " + ", ".join(f"{k} {rm[k]:.4f} m" for k in ("x", "y", "z"))
        + ", " + ", ".join(f"{k} {rm[k]:.4f} rad" for k in ("roll", "pitch", "yaw")),
        f"  saturation     {100 * result.saturation_fraction:.2f} % of steps with a rotor outside its limits "
        f"(predicted {100 * record['predicted_saturation']['monte_carlo']:.2f} % for the Gaussian input)",
        f"  Mahalanobis    min {result.min_mahalanobis:.4f} over time, in standard deviations at intensity "
        f"{result.options.mahalanobis_intensity:g} (hover value {record['hover_mahalanobis']:.4f})",
    ]
    for key in ("step", "added_mass", "tracking"):
        if key in record:
            lines.append(f"  {key:<14} " + ", ".join(
                f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in record[key].items()
                if not isinstance(v, list)))
    print("\n".join(lines))
    if args.plot:
        from ..plots.simulation import plot_run

        title = f"{record['payload']}: {args.scenario}"
        print(f"  plot           {plot_run(result, args.plot, title)}")
    if args.csv:
        print(f"  csv            {_write_csv(args.csv, result)}")
    if args.json:
        print(f"  json           {write_json_atomic(args.json, record)}")
    return 0
