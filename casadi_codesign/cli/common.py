"""Options and helpers shared by the command modules: the problem options and their parsing."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from ..checks import (
    check_count,
    check_distinct_paths,
    check_output_dir,
    check_output_file,
    check_seed,
    plot_format,
    safe_slug,
)
from ..errors import CodesignError, OutputError, ParameterError
from ..vehicle.actuation import ACTUATIONS
from ..vehicle.mount import MOUNTS
from ..vehicle.rigid_body import DISTURBANCE_MODELS
from ..vehicle.thrust_module import ORIENTATIONS, rotor_label

#: ``dest`` of every option that defines the problem (refused next to ``--design``).
PROBLEM_OPTIONS = (
    "payload",
    "modules",
    "mass",
    "disturbance",
    "clearance",
    "rod_length",
    "rotor_gap",
    "thrust_max",
    "thrust_min",
    "yaw_drag",
    "orientation",
    "mount",
    "actuation",
)


def seed_arg(text: str) -> int:
    """argparse type of ``--seed``: a non-negative integer."""
    try:
        return check_seed(int(text))
    except (ValueError, ParameterError):
        raise argparse.ArgumentTypeError(f"must be a non-negative integer like 0 or 42, got {text!r}") from None


def count_arg(text: str) -> int:
    """argparse type of counts (``--modules``, ``--starts``, ...): an integer >= 1."""
    try:
        return check_count(int(text), "count")
    except (ValueError, ParameterError):
        raise argparse.ArgumentTypeError(f"must be a positive integer like 1 or 4, got {text!r}") from None


#: ``dest`` of the options that name input files (an output may not be one of them).
INPUT_OPTIONS = ("payload", "design", "file")

#: What ``--json -`` writes to: the JSON goes to standard output, the summary to stderr.
STDOUT_PATH = "-"


def _flag(key: str) -> str:
    return "FILE" if key == "file" else f"--{key.replace('_', '-')}"


def check_outputs(
    args,
    files: tuple = ("json", "plot", "csv"),
    dirs: tuple = (),
    inputs: tuple = INPUT_OPTIONS,
    extra: dict | None = None,
) -> None:
    """Check every output path given in ``args`` before any computation (plain-words errors).

    ``files`` and ``dirs`` name the ``args`` attributes holding file and folder paths;
    unset ones (``None``) are skipped, an empty one is refused.  ``--json -`` means
    standard output; a ``--plot`` must name its format by its suffix (``.png``,
    ``.pdf``, ``.svg``).  No output may be one of the input files named by ``inputs``
    (attributes of ``args``) or another output; ``extra`` adds outputs that are not
    options (``{"default layout plot": path}``).
    """
    outputs = {}
    for key in files:
        value = getattr(args, key, None)
        if value is None:
            continue
        if value == STDOUT_PATH:
            if key != "json":
                raise ParameterError(f"{_flag(key)}: '-' (standard output) is accepted by --json only; give a file")
            continue
        check_output_file(value, _flag(key))
        if key == "plot":
            plot_format(value, "--plot")
        outputs[_flag(key)] = value
    for what, value in (extra or {}).items():
        check_output_file(value, what)
        outputs[what] = value
    for key in dirs:
        value = getattr(args, key, None)
        if value is not None:
            check_output_dir(value, _flag(key))
    named = {_flag(k): getattr(args, k, None) for k in inputs}
    check_distinct_paths(outputs, {k: v for k, v in named.items() if v and Path(v).expanduser().is_file()})


def write_json_output(args, data) -> str:
    """Write ``data`` to ``args.json``: a file (atomically), or standard output for ``-``; returns where."""
    from ..files import json_text, write_json_atomic

    if args.json == STDOUT_PATH:
        stream = getattr(args, "json_stream", None) or sys.stdout
        stream.write(json_text(data))
        stream.flush()
        return "standard output"
    return str(write_json_atomic(args.json, data))


def write_outputs(items) -> None:
    """Write each output independently and print ``  label  where`` for each one written.

    ``items`` are ``(label, write)`` pairs, ``write()`` returning where it wrote.  A
    failing output does not stop the others; afterwards one :class:`OutputError`
    names every output that failed (each message names its path).
    """
    failures = []
    for label, write in items:
        try:
            where = write()
        except CodesignError as exc:
            failures.append(str(exc))
            continue
        print(f"  {label:<14} {where}")
    if failures:
        raise OutputError("; ".join(failures))


def add_problem_options(
    p: argparse.ArgumentParser, with_backend: bool = True, with_design: bool = True, with_modules: bool = True
) -> None:
    """Options that define a problem (shared by every command), and ``--design FILE.json``.

    ``with_modules=False`` leaves out ``--modules`` (commands that choose the module counts themselves).
    """
    from ..vehicle.thrust_module import ThrustModule

    m = ThrustModule()
    g = p.add_argument_group("problem")
    if with_design:
        g.add_argument(
            "--design",
            metavar="FILE.json",
            default=None,
            help="the JSON written by optimize --json (or evaluate --json): payload, modules, module "
            "parameters, weights, disturbance model and theta; refused if its payload file changed. "
            "The problem options below cannot be combined with it",
        )
    g.add_argument(
        "--payload",
        default=None,
        help="preset name (panel-a, panel-b, panel-c, pallet, platform), payload TOML, or mesh file "
        "(STL/OBJ/PLY, with --mass) (default: panel-a)",
    )
    if with_modules:
        g.add_argument(
            "--modules",
            "-n",
            type=count_arg,
            default=None,
            help="number of quadcopter modules (default: the preset's or file's, else 4)",
        )
    g.add_argument(
        "--mass",
        type=float,
        default=None,
        help="payload mass, kg (default: the preset's or file's; required for a mesh)",
    )
    g.add_argument(
        "--disturbance",
        choices=DISTURBANCE_MODELS,
        default=None,
        help="disturbance model: physical = force (N) and torque (N m) at O through mass and "
        "inertia, B_d(theta) (default, the paper's definition); unit = the paper's literal "
        "constant B_d of unit accelerations (m/s^2, rad/s^2)",
    )
    g.add_argument(
        "--clearance",
        type=float,
        default=None,
        help="least distance between module centres, m (default: 2 x rotor footprint radius + rotor "
        f"gap = {2 * m.footprint_radius + m.rotor_gap:.3f} m)",
    )
    g.add_argument(
        "--rod-length",
        type=float,
        default=None,
        help=f"rod length from outline to module centre, m (default {m.rod_length:g})",
    )
    g.add_argument(
        "--rotor-gap",
        type=float,
        default=None,
        help=f"least plan-view gap between propeller disks and the payload, m (default {m.rotor_gap:g})",
    )
    g.add_argument(
        "--thrust-max", type=float, default=None, help=f"upper rotor thrust limit u_h, N (default {m.thrust_max:g})"
    )
    g.add_argument(
        "--thrust-min", type=float, default=None, help=f"lower rotor thrust limit u_l, N (default {m.thrust_min:g})"
    )
    g.add_argument(
        "--yaw-drag", type=float, default=None, help=f"rotor torque/thrust ratio, m (default {m.yaw_drag:g})"
    )
    g.add_argument(
        "--orientation",
        choices=ORIENTATIONS,
        default=None,
        help=f"module frame orientation relative to the payload (default {m.orientation}"
        + (": x axis along the rod)" if m.orientation == "radial" else ")"),
    )
    g.add_argument(
        "--mount",
        choices=MOUNTS,
        default=None,
        help=f"where a module sits for its angle (default {m.mount}): normal = on the payload's "
        "parallel curve at the rod length, rod square to the edge (from the vertex at a corner); "
        "ray = rod along the ray from the payload's centroid, rod length beyond the outline",
    )
    g.add_argument(
        "--actuation",
        choices=ACTUATIONS,
        default=None,
        help="how the controller's commands reach the rotors (default rotors: every rotor commanded, the "
        "paper's controller); module-thrust = a collective thrust per module plus one shared body torque "
        "(stock autopilots); module-wrench = thrust and torque per module; module-collective = "
        "collective thrusts and a shared yaw torque only",
    )
    if with_backend:
        add_backend_option(p)


def add_backend_option(p, default_note: str | None = None) -> None:
    """``--backend`` (the cost backend), in the group of solver options ``p`` (a parser or group)."""
    from ..cost.backends import DEFAULT_BACKEND, backend_names

    note = default_note or f"{DEFAULT_BACKEND}: the closed form on scipy"
    p.add_argument(
        "--backend",
        default=DEFAULT_BACKEND,
        help=f"cost backend: {', '.join(sorted(backend_names()))} (default {note}); c compiles "
        "generated C on first use (roughly 10 s at N = 4, cached afterwards)",
    )


def add_theta_options(p: argparse.ArgumentParser, what: str = "the layout") -> None:
    """``--theta`` (radians) and ``--theta-deg`` (degrees), one of them unless ``--design`` gives theta."""
    g = p.add_mutually_exclusive_group()  # p: a parser or an argument group
    g.add_argument(
        "--theta",
        metavar="RAD,...",
        default=None,
        help=f"attachment angles of {what}, comma-separated radians, e.g. 0.1,1.7,3.2 "
        "(values beyond 2 pi are refused as likely degrees); default: the --design file's theta",
    )
    g.add_argument(
        "--theta-deg",
        metavar="DEG,...",
        default=None,
        help=f"attachment angles of {what}, comma-separated degrees, e.g. 90,195,345",
    )


def build_problem(args):
    """A :class:`Problem` from parsed problem options (or from ``--design``)."""
    return problem_and_theta(args, need_theta=False)[0]


def _explicit_problem_options(args) -> list[str]:
    return [f"--{k.replace('_', '-')}" for k in PROBLEM_OPTIONS if getattr(args, k, None) is not None]


def problem_and_theta(args, need_theta: bool = True):
    """``(problem, theta or None, loaded design or None)`` from parsed options.

    ``--design FILE`` gives the problem and theta; ``--theta``/``--theta-deg`` override
    theta.  Problem options next to ``--design`` are refused (the design fixes them).
    """
    from dataclasses import replace

    from ..cost.problem import Problem
    from ..payload.loading import load_payload
    from ..vehicle.thrust_module import ThrustModule

    loaded = None
    design = getattr(args, "design", None)
    if design is not None:
        explicit = _explicit_problem_options(args)
        if explicit:
            raise ParameterError(
                f"{', '.join(explicit)} cannot be combined with --design: the design file fixes the problem; "
                "drop them, or leave out --design and give the whole problem"
            )
        from ..design_file import load_design

        loaded = load_design(design)
        problem = loaded.problem
    else:
        payload, modules = load_payload(args.payload or "panel-a", args.mass)
        n = args.modules if args.modules is not None else (4 if modules is None else modules)
        overrides = {
            k: v
            for k, v in {
                "rod_length": args.rod_length,
                "thrust_max": args.thrust_max,
                "thrust_min": args.thrust_min,
                "yaw_drag": args.yaw_drag,
                "orientation": args.orientation,
                "mount": getattr(args, "mount", None),
                "rotor_gap": getattr(args, "rotor_gap", None),
            }.items()
            if v is not None
        }
        module = replace(ThrustModule(), **overrides) if overrides else ThrustModule()
        extra = {} if args.disturbance is None else {"disturbance": args.disturbance}
        if getattr(args, "actuation", None) is not None:
            extra["actuation"] = args.actuation
        problem = Problem(payload, n, module=module, clearance=args.clearance, **extra)
    theta = None
    if getattr(args, "theta", None) is not None:
        theta = parse_theta(args.theta)
    elif getattr(args, "theta_deg", None) is not None:
        theta = parse_theta(args.theta_deg, degrees=True)
    elif loaded is not None:
        theta = loaded.theta
    elif need_theta:
        raise ParameterError("give the layout: --theta RAD,... (radians), --theta-deg DEG,... or --design FILE.json")
    return problem, theta, loaded


def parse_theta(text: str, degrees: bool = False) -> np.ndarray:
    """``"0.1,1.7,3.2"`` -> array of radians (``degrees=True``: ``"90,195,345"`` read as degrees).

    Non-finite values are refused, and so is a radian value beyond 2π (likely degrees).
    """
    from ..angles import parse_angle_list

    return parse_angle_list(text, "--theta-deg" if degrees else "--theta", degrees=degrees)


def design_lines(loaded, theta, margin: float) -> list[str]:
    """Summary lines naming the design file and, at its own theta, checking its recorded margin."""
    if loaded is None:
        return []
    same = theta is loaded.theta or np.array_equal(np.asarray(theta), loaded.theta)
    lines = [f"  design file    {loaded.path}" + ("" if same else " (problem only: theta given on the command line)")]
    note = loaded.check_margin(margin) if same else None
    if note:
        lines.append(f"  WARNING        {note}")
    return lines


def default_plot_path(name: str, suffix: str = "-layout.png") -> Path:
    """``./<slug of name><suffix>``: a default output file always directly in the working directory.

    ``name`` (a payload name from a file) is reduced to a safe slug
    (:func:`~casadi_codesign.checks.safe_slug`), so ``"../x"``, ``"/etc/x"`` or ``"a/b"``
    never leave the working directory or create folders.
    """
    return Path.cwd() / f"{safe_slug(name)}{suffix}"


def layout_angle_texts(ev) -> tuple[str, str]:
    """Degrees and radians of ``ev.theta`` printed so that, retyped, they give the same layout.

    Enough decimals that ``--theta-deg``/``--theta`` of the printed text is buildable
    when ``ev`` is and has its closed-form margin to
    :data:`~casadi_codesign.angles.RETYPE_RTOL` (:func:`~casadi_codesign.angles.retypable_angles`).
    """
    from ..angles import RETYPE_RTOL, retypable_angles
    from ..errors import CodesignError

    prob, margin = ev.problem, ev.margin_closed_form

    def same(theta) -> bool:
        try:
            m = prob.cost(theta, "python")[0]
        except CodesignError:
            return False
        if abs(m - margin) > RETYPE_RTOL * max(abs(margin), 1e-12):
            return False
        return prob.buildable(theta) or not ev.buildable

    return retypable_angles(ev.theta, same)


def margin_lines(ev) -> list[str]:
    """The margin at unit intensity (closed form, 8N QPs) and at the nominal intensity ``W``, each labelled."""
    from ..simulation.noise import nominal_intensity

    w = nominal_intensity(ev.problem.disturbance)
    qp = f", {ev.margin_qp:.6f} (8N QPs)" if ev.margin_qp is not None else ""
    return [
        f"  margin         {ev.margin_closed_form:.6f} std devs at unit intensity W = I (closed form){qp}",
        f"  margin at W    {ev.margin_closed_form / math.sqrt(w):.6f} std devs at the nominal W = {w:g} I "
        f"({ev.problem.disturbance} disturbance; margins scale as 1/sqrt(W))",
    ]


def clearance_text(clearance: float, prob) -> str:
    """The payload clearance in words that match its sign (m in, text in mm)."""
    gap = 1000 * prob.module.rotor_gap
    mm = 1000 * clearance
    if mm >= 0:
        return f"payload clearance {mm:.1f} mm to spare beyond the {gap:.0f} mm rotor gap"
    if mm + gap >= 0:
        return (
            f"payload clearance {mm:.1f} mm: a module disk comes within {mm + gap:.1f} mm of the payload, "
            f"inside the {gap:.0f} mm rotor gap"
        )
    return f"payload clearance {mm:.1f} mm: a module disk overlaps the payload by {-(mm + gap):.1f} mm"


def summary_lines(ev, header: str) -> list[str]:
    """The printed summary of an evaluation (``optimize`` and ``evaluate``): one line per quantity."""
    prob = ev.problem
    lines = [header]
    lines.append(
        f"  payload        {prob.payload.name} ({prob.payload.mass:.3f} kg), {prob.n_modules} modules, "
        f"total mass {ev.mass:.3f} kg"
    )
    if prob.actuation != "rotors":
        m = ev.command_gain.shape[0]
        lines.append(f"  actuation      {prob.actuation}: {m} commands v, rotor thrusts u = G v (LQR designed on B G)")
    deg_text, rad_text = layout_angle_texts(ev)
    lines.append("  angles [deg]   " + deg_text)
    lines.append("  angles [rad]   " + rad_text)
    lines.extend(margin_lines(ev))
    gen = getattr(ev, "generated", None)
    if gen is not None:
        lines.append(
            f"  {'margin (' + ev.backend + ')':<15}{gen.margin:.6f} std devs at unit intensity (generated code"
            + (
                ", scipy fallback)"
                if gen.fallback
                else f"), J* {gen.h2_cost:.6g} [weighted output, per unit intensity]"
            )
        )
    lines.append(f"  H2 cost J*     {ev.h2_cost:.6g} [weighted output, per unit intensity]")
    why = [
        w
        for w, bad in (
            ("hover thrust outside the rotor limits", not ev.hover_feasible),
            ("not buildable", not ev.buildable),
        )
        if bad
    ]
    lines.append(
        f"  feasible       {'yes' if ev.feasible else 'NO: ' + ', '.join(why)}"
        f"; binding rotor: {rotor_label(ev.closed_form.rotor)} ({ev.closed_form.bound} limit)"
    )
    share = ev.binding_variance_share()
    lines.append(
        "  binding var.   "
        + ", ".join(f"{k} {100 * v:.1f}%" for k, v in share.items())
        + " (share of the binding rotor's thrust variance per disturbance axis)"
    )
    lines.append(f"  buildable      {'yes' if ev.buildable else 'NO'}; {clearance_text(ev.payload_clearance, prob)}")
    lines.append(
        f"  spacing        min centre distance {prob.module_distances(ev.theta).min():.3f} m "
        f"(clearance {prob.clearance:.3f} m)"
        if prob.n_modules > 1
        else "  spacing        single module"
    )
    for v in ev.clearance.violations:
        lines.append(f"  violation      {v.describe()}")
    for i in range(prob.n_modules):
        u = ev.ubar[4 * i : 4 * i + 4]
        lines.append(f"  hover thrust {i + 1:<2d} " + " ".join(f"{v:6.3f}" for v in u) + " N")
    res = ev.residuals()
    lines.append("  residuals [relative]  " + ", ".join(f"{k} {v:.1e}" for k, v in res.items()))
    for note in prob.payload.cleaning:
        lines.append(f"  outline        {note}")
    for warning in ev.disagreements():
        lines.append(f"  WARNING        {warning}")
    return lines
