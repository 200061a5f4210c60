"""Sub-command ``simulate``: fly one layout in the nonlinear closed-loop simulator."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError
from .common import (
    add_problem_options,
    add_theta_options,
    check_outputs,
    count_arg,
    design_lines,
    problem_and_theta,
    seed_arg,
    write_json_output,
    write_outputs,
)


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
    from ..simulation.mujoco_engine import ENGINES

    p = sub.add_parser(
        "simulate",
        help="fly a layout in the nonlinear closed-loop simulator",
        description="Simulate one layout (--theta radians, --theta-deg degrees, or --design FILE.json from "
        "optimize --json) in closed loop: full nonlinear rigid-body model, per-rotor thrust "
        "saturation, LQR (or H-infinity) gain plus hover feedforward, seeded white-noise "
        "disturbances, optional wind, added mass, reference step or circle.",
    )
    add_problem_options(p, with_backend=False)
    add_theta_options(p.add_argument_group("layout"))
    f = p.add_argument_group("flight")
    f.add_argument("--scenario", choices=SCENARIOS, default="hover", help="what to fly (default hover)")
    f.add_argument(
        "--duration",
        type=float,
        default=None,
        help="simulated time, s (default: hover/wind 60, step 10, added-mass 12, circle one lap + 3)",
    )
    f.add_argument("--seed", type=seed_arg, default=0, help="noise and gust seed (default 0)")
    f.add_argument(
        "--noise-intensity",
        type=float,
        default=None,
        help=f"white-noise intensity s of W = s I, in the disturbance model's units squared times s "
        f"(default: nominal, {NOMINAL_INTENSITY} N^2 s and (N m)^2 s for physical, "
        f"{NOMINAL_INTENSITY_UNIT} (m/s^2)^2 s and (rad/s^2)^2 s for unit; 0 for none)",
    )
    f.add_argument(
        "--engine",
        choices=ENGINES,
        default="package",
        help="plant: the package's CasADi rigid-body model (package, default) or the exported MJCF flown "
        "in MuJoCo (mujoco; needs pip install 'casadi-codesign[flight]'; no wind)",
    )
    f.add_argument("--control-rate", type=float, default=200.0, help="controller rate, Hz (default 200)")
    f.add_argument("--substeps", type=count_arg, default=1, help="RK4 steps per controller period (default 1)")
    f.add_argument(
        "--controller",
        choices=("lqr", "lqi", "hinf", "h2"),
        default="lqr",
        help="feedback: the design's LQR (lqr, default; h2 is a synonym), the LQR with "
        "integrators on x, y, z and yaw (lqi, same weights plus --integral-weight), "
        "or H-infinity state feedback (hinf)",
    )
    f.add_argument(
        "--integral-weight",
        type=float,
        default=None,
        help="lqi: integral weight kappa in 1/s, the integrators weighted like the position "
        "and yaw errors times kappa (default 0.5)",
    )
    f.add_argument(
        "--gamma-factor",
        type=float,
        default=1.1,
        help="with --controller hinf: gamma as a multiple of the least feasible gamma (default 1.1)",
    )
    f.add_argument(
        "--burn-in",
        type=float,
        default=5.0,
        help="hover and wind scenarios: time skipped before the empirical covariance, s (default 5)",
    )
    w = p.add_argument_group("wind (scenario wind, or any scenario with --wind-speed)")
    w.add_argument(
        "--wind-speed",
        type=float,
        default=None,
        help="mean wind speed, m/s (default: 1 in the wind scenario, no wind otherwise)",
    )
    w.add_argument(
        "--wind-direction",
        type=float,
        default=0.0,
        help="direction the wind blows to, degrees from the payload x axis (default 0)",
    )
    w.add_argument("--gust-std", type=float, default=0.3, help="gust standard deviation per axis, m/s (default 0.3)")
    s = p.add_argument_group("step, added mass, circle")
    s.add_argument("--step", type=float, default=1.0, help="step scenario: step along x, m (default 1)")
    s.add_argument("--step-time", type=float, default=1.0, help="step scenario: step instant, s (default 1)")
    s.add_argument(
        "--added-mass",
        type=float,
        default=None,
        help="added-mass scenario: added point mass, kg (default: --added-mass-fraction of the total)",
    )
    s.add_argument(
        "--added-mass-fraction",
        type=float,
        default=0.10,
        help="added-mass scenario: the added mass as a fraction of the total mass when --added-mass "
        "is not given (default 0.10)",
    )
    s.add_argument(
        "--added-mass-position",
        default=None,
        help="added-mass scenario: x,y,z in the payload frame, m (default: 2/3 of the way to the "
        "outline at 45°, 2 cm below)",
    )
    s.add_argument(
        "--added-mass-time", type=float, default=2.0, help="added-mass scenario: attachment instant, s (default 2)"
    )
    s.add_argument("--circle-diameter", type=float, default=2.0, help="circle scenario: diameter, m (default 2)")
    s.add_argument("--circle-speed", type=float, default=0.5, help="circle scenario: speed, m/s (default 0.5)")
    s.add_argument("--circle-height", type=float, default=2.0, help="circle scenario: height, m (default 2)")
    o = p.add_argument_group("output")
    o.add_argument("--json", metavar="PATH", help="write the summary (and covariances) as JSON (default: not written)")
    o.add_argument(
        "--csv",
        metavar="PATH",
        help="write the time series (t, state, reference, thrusts) as CSV (default: not written)",
    )
    o.add_argument(
        "--plot",
        metavar="PATH",
        help="time-series PNG: errors, every rotor's thrust against its limits, distance to saturation "
        "(default: no plot)",
    )
    o.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_simulate)


def run_from_args(args):
    """``(evaluation, result, record)`` for parsed ``simulate`` options (used by the CLI and tests)."""
    from ..control.hinf import hinf_design_gain
    from ..control.lqr import INTEGRAL_WEIGHT, lqi_design_gain
    from ..simulation import (
        Circle,
        Wind,
        added_mass_metrics,
        mahalanobis_to_saturation,
        scenario_options,
        steady_offset,
        step_metrics,
        tracking_metrics,
    )
    from ..simulation.monte_carlo import predicted_saturation
    from ..simulation.mujoco_engine import closed_loop_class

    if not (math.isfinite(args.control_rate) and args.control_rate > 0):
        raise ParameterError(f"--control-rate must be a positive number of Hz, got {args.control_rate}")
    check_outputs(args, ("json", "plot", "csv"))
    from ..angles import check_degrees

    check_degrees([args.wind_direction], "--wind-direction")
    problem, theta, loaded = problem_and_theta(args)
    evaluation = problem.evaluate(theta)
    wind = None
    if args.scenario == "wind" or args.wind_speed is not None:
        wind = Wind(
            speed=1.0 if args.wind_speed is None else args.wind_speed,
            direction=math.radians(args.wind_direction),
            gust_std=args.gust_std,
        )
    pos = _triple(args.added_mass_position, "--added-mass-position") if args.added_mass_position else None
    opts = scenario_options(
        args.scenario,
        evaluation,
        duration=args.duration,
        seed=args.seed,
        noise_intensity=args.noise_intensity,
        control_period=1.0 / args.control_rate,
        wind=wind,
        step_offset=(args.step, 0.0, 0.0),
        step_time=args.step_time,
        added_mass=args.added_mass,
        added_mass_fraction=args.added_mass_fraction,
        added_mass_position=pos,
        added_mass_time=args.added_mass_time,
        circle=Circle(args.circle_diameter, args.circle_speed, args.circle_height),
    )
    from dataclasses import replace

    opts = replace(opts, substeps=args.substeps)
    gain, integral, record_extra = None, None, {}
    controller = "lqr" if args.controller == "h2" else args.controller
    if args.integral_weight is not None and controller != "lqi":
        raise ParameterError("--integral-weight applies to --controller lqi only")
    if controller == "lqi":
        kappa = INTEGRAL_WEIGHT if args.integral_weight is None else args.integral_weight
        integral = lqi_design_gain(evaluation, kappa)
        record_extra["lqi"] = {
            "integral_weight": kappa,
            "integrated_states": ["x", "y", "z", "yaw"],
            "riccati_residual": integral.residual(),
        }
    if controller == "hinf":
        best, used = hinf_design_gain(evaluation, args.gamma_factor)
        gain = used.K
        record_extra["hinf"] = {
            "gamma_least": best.gamma,
            "gamma_infeasible": best.gamma_infeasible,
            "gamma_used": used.gamma,
            "iterations": best.iterations,
            "riccati_residual": used.residual(),
        }
    loop = closed_loop_class(args.engine)(evaluation, gain, controller, integral=integral)
    result = loop.run(opts, progress=not args.quiet)
    record = {
        "scenario": args.scenario,
        "engine": args.engine,
        "payload": problem.payload.name,
        "modules": problem.n_modules,
        "theta": evaluation.theta.tolist(),
        "seed": args.seed,
        "noise_intensity": float(opts.noise_intensity[0, 0]),
        "control_rate": args.control_rate,
        "design_margin": evaluation.margin_closed_form,
        "mahalanobis_intensity": opts.mahalanobis_intensity,
        "hover_mahalanobis": float(
            mahalanobis_to_saturation(
                evaluation.ubar, loop.sigma_unit * math.sqrt(opts.mahalanobis_intensity), problem.u_min, problem.u_max
            )[0]
        ),
        **result.summary(),
        **record_extra,
    }
    if loaded is not None:
        record["design_file"] = str(loaded.path)
        record["design_note"] = design_lines(loaded, theta, evaluation.margin_closed_form)[1:]
    W = opts.noise_intensity
    S2 = result.predicted_covariance
    pred = predicted_saturation(
        evaluation.ubar,
        loop.augmented_gain,
        loop.predicted_augmented_covariance(W),
        problem.u_min,
        problem.u_max,
        seed=args.seed,
    )
    record["predicted_saturation"] = pred.to_dict()
    record["predicted_margin"] = (
        float(evaluation.margin_closed_form / math.sqrt(W[0, 0])) if W[0, 0] > 0 and controller == "lqr" else None
    )
    if args.scenario in ("hover", "wind"):
        if result.time.size and result.time[-1] > args.burn_in:
            record["empirical_covariance"] = result.empirical_covariance(args.burn_in).tolist()
        else:
            record["empirical_covariance"] = None
        record["predicted_covariance"] = S2.tolist()
        record["covariance_burn_in"] = args.burn_in
        record["state_order"] = ["x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r"]
        record["rmse_about_mean"] = None if result.status == "diverged" else result.rmse(remove_mean=True)
        if args.scenario == "wind":
            record.update(steady_offset(result))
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
    from ..simulation.metrics import STATE_UNITS
    from ..vehicle.rigid_body import STATE_NAMES

    n_u = result.thrust_command.shape[1]
    states = [f"{s} [{u}]" for s, u in zip(STATE_NAMES, STATE_UNITS)]
    header = (
        ["t [s]"]
        + states
        + [f"ref_{s}" for s in states]
        + [f"u_cmd_{k + 1} [N]" for k in range(n_u)]
        + [f"u_{k + 1} [N]" for k in range(n_u)]
        + ["mahalanobis [std devs]"]
    )
    data = np.column_stack(
        [result.time, result.state, result.reference, result.thrust_command, result.thrust_applied, result.mahalanobis]
    )
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", header=",".join(header), comments="", fmt="%.9g")
    return str(atomic_write_bytes(path, buf.getvalue().encode()))


def _metric_lines(record: dict, result) -> list[str]:
    """RMSE, saturation and Mahalanobis lines; a diverged run says so instead of showing numbers."""
    predicted = f"predicted {100 * record['predicted_saturation']['monte_carlo']:.2f} % for the Gaussian input"
    if result.status == "diverged":
        before = record.get("before_divergence")
        lines = [f"  metrics        none: the run diverged at t={result.diverged_at:.3f} s (null in JSON; {predicted})"]
        if before is not None:
            rm = before["rmse"]
            lines.append(
                f"  before it      {before['samples']} steps: RMSE "
                + ", ".join(f"{k} {rm[k]:.4f}" for k in ("x", "y", "z", "roll", "pitch", "yaw"))
                + f" (m, rad), saturation {100 * before['saturation_fraction']:.2f} %, "
                f"max attitude {before['max_abs_attitude_deg']:.1f}°"
            )
        return lines
    rm = record["rmse"]
    return [
        "  RMSE           "
        + ", ".join(f"{k} {rm[k]:.4f} m" for k in ("x", "y", "z"))
        + ", "
        + ", ".join(f"{k} {rm[k]:.4f} rad" for k in ("roll", "pitch", "yaw")),
        f"  saturation     {100 * result.saturation_fraction:.2f} % of steps with a rotor outside its limits "
        f"({predicted})",
        f"  Mahalanobis    min {result.min_mahalanobis:.4f} std devs over time at intensity "
        f"W = {result.options.mahalanobis_intensity:g} I (hover value {record['hover_mahalanobis']:.4f} std devs)",
    ]


def cmd_simulate(args) -> int:
    from ..simulation.metrics import METRIC_UNITS

    evaluation, result, record = run_from_args(args)
    lines = [
        f"simulation: {args.scenario}, {record['payload']}, {record['modules']} modules, controller {record['controller']}, "
        f"seed {args.seed}",
        "  angles [deg]   " + ", ".join(f"{a:.2f}" for a in np.degrees(evaluation.theta)),
        *([f"  design file    {record['design_file']}"] + record["design_note"] if "design_file" in record else []),
        f"  design margin  {record['design_margin']:.6f} std devs at unit intensity W = I (closed form); "
        f"{record['design_margin'] / math.sqrt(record['noise_intensity']):.6f} std devs at the run's "
        f"W = {record['noise_intensity']:g} I"
        if record["noise_intensity"] > 0
        else f"  design margin  {record['design_margin']:.6f} std devs at unit intensity W = I (closed form)",
        f"  status         {result.status}" + (f" ({result.message})" if result.message else ""),
        f"  simulated      {record['duration']:.2f} s, {record['samples']} controller steps",
        *_metric_lines(record, result),
    ]
    for key in ("step", "added_mass", "tracking"):
        if key in record:
            lines.append(
                f"  {key:<14} "
                + ", ".join(
                    (f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}")
                    + (f" {METRIC_UNITS[k]}" if k in METRIC_UNITS and v is not None else "")
                    for k, v in record[key].items()
                    if not isinstance(v, list)
                )
            )
    print("\n".join(lines))
    outputs = []
    if args.plot is not None:
        from ..plots.simulation import plot_run

        title = (
            f"{record['payload']}, {record['modules']} modules: {args.scenario} scenario, "
            f"{args.controller} controller, seed {args.seed}"
        )
        outputs.append(("plot", lambda: plot_run(result, args.plot, title)))
    if args.csv is not None:
        outputs.append(("csv", lambda: _write_csv(args.csv, result)))
    if args.json is not None:
        outputs.append(("json", lambda: write_json_output(args, record)))
    write_outputs(outputs)
    return 0
