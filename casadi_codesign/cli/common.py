"""Options and helpers shared by the command modules: the problem options and their parsing."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..checks import check_count, check_output_dir, check_output_file, check_seed, safe_slug
from ..errors import ParameterError
from ..vehicle.rigid_body import DISTURBANCE_MODELS
from ..vehicle.thrust_module import ORIENTATIONS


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


def check_outputs(args, files: tuple = ("json", "plot", "csv"), dirs: tuple = ()) -> None:
    """Check every output path given in ``args`` before any computation (plain-words errors).

    ``files`` and ``dirs`` name the ``args`` attributes holding file and folder paths;
    unset ones are skipped.
    """
    for key in files:
        value = getattr(args, key, None)
        if value:
            check_output_file(value, f"--{key.replace('_', '-')}")
    for key in dirs:
        value = getattr(args, key, None)
        if value:
            check_output_dir(value, f"--{key.replace('_', '-')}")


def add_problem_options(p: argparse.ArgumentParser, with_backend: bool = True) -> None:
    """Options that define a problem (shared by every command)."""
    g = p.add_argument_group("problem")
    g.add_argument("--payload", default="panel-a",
                   help="preset name (panel-a, panel-b, panel-c, pallet), payload TOML, or mesh file "
                        "(STL/OBJ/PLY, with --mass); default panel-a")
    g.add_argument("--modules", "-n", type=count_arg, default=None,
                   help="number of quadcopter modules (default: the preset's or file's, else 4)")
    g.add_argument("--mass", type=float, default=None, help="payload mass in kg (required for a mesh)")
    g.add_argument("--disturbance", choices=DISTURBANCE_MODELS, default="physical",
                   help="disturbance model: physical = force (N) and torque (N m) at O through mass and "
                        "inertia, B_d(theta) (default, the paper's definition); unit = the paper's literal "
                        "constant B_d of unit accelerations")
    g.add_argument("--clearance", type=float, default=None,
                   help="least distance between module centres in metres "
                        "(default: 2 x rotor footprint radius + rotor gap = 0.553 m)")
    g.add_argument("--rod-length", type=float, default=None,
                   help="rod length from outline to module centre, m (default 0.25)")
    g.add_argument("--rotor-gap", type=float, default=None,
                   help="least plan-view gap between propeller disks and the payload, m (default 0.02)")
    g.add_argument("--thrust-max", type=float, default=None, help="upper rotor thrust limit u_h, N")
    g.add_argument("--thrust-min", type=float, default=None, help="lower rotor thrust limit u_l, N")
    g.add_argument("--yaw-drag", type=float, default=None, help="rotor torque/thrust ratio, m")
    g.add_argument("--orientation", choices=ORIENTATIONS, default=None,
                   help="module frame orientation relative to the payload (default radial: x axis along "
                        "the attachment ray)")
    if with_backend:
        from ..cost.backends import DEFAULT_BACKEND, backend_names

        g.add_argument("--backend", default=DEFAULT_BACKEND,
                       help=f"cost backend: {', '.join(sorted(backend_names()))} (default python = closed form)")


def build_problem(args):
    """A :class:`Problem` from parsed problem options."""
    from dataclasses import replace

    from ..cost.problem import Problem
    from ..payload.loading import load_payload
    from ..vehicle.thrust_module import ThrustModule

    payload, modules = load_payload(args.payload, args.mass)
    n = args.modules if args.modules is not None else (4 if modules is None else modules)
    overrides = {
        k: v for k, v in {
            "rod_length": args.rod_length, "thrust_max": args.thrust_max, "thrust_min": args.thrust_min,
            "yaw_drag": args.yaw_drag, "orientation": args.orientation,
            "rotor_gap": getattr(args, "rotor_gap", None),
        }.items() if v is not None
    }
    module = replace(ThrustModule(), **overrides) if overrides else ThrustModule()
    return Problem(payload, n, module=module, disturbance=args.disturbance, clearance=args.clearance)


def parse_theta(text: str) -> np.ndarray:
    """``"0.1,1.7,3.2"`` -> array of radians."""
    try:
        values = [float(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise ParameterError(f"--theta must be comma-separated radians like 0.1,1.7,3.2; got {text!r}") from None
    if not values:
        raise ParameterError("--theta is empty; give comma-separated radians like 0.1,1.7,3.2")
    return np.array(values)


def default_plot_path(name: str, suffix: str = "-layout.png") -> Path:
    """``./<slug of name><suffix>``: a default output file always directly in the working directory.

    ``name`` (a payload name from a file) is reduced to a safe slug
    (:func:`~casadi_codesign.checks.safe_slug`), so ``"../x"``, ``"/etc/x"`` or ``"a/b"``
    never leave the working directory or create folders.
    """
    return Path.cwd() / f"{safe_slug(name)}{suffix}"


def summary_lines(ev, header: str) -> list[str]:
    """The printed summary of an evaluation (``optimize`` and ``evaluate``): one line per quantity."""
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
    why = [w for w, bad in (("hover thrust outside the rotor limits", not ev.hover_feasible),
                            ("not buildable", not ev.buildable)) if bad]
    lines.append(f"  feasible       {'yes' if ev.feasible else 'NO: ' + ', '.join(why)}"
                 f"; binding rotor {ev.closed_form.rotor + 1} ({ev.closed_form.bound} limit)")
    share = ev.binding_variance_share()
    lines.append("  binding var.   " + ", ".join(f"{k} {100 * v:.1f}%" for k, v in share.items())
                 + " (share of the binding rotor's thrust variance per disturbance axis)")
    lines.append(f"  buildable      {'yes' if ev.buildable else 'NO'}; payload clearance "
                 f"{1000 * ev.payload_clearance:.1f} mm (beyond the {1000 * prob.module.rotor_gap:.0f} mm rotor gap)")
    lines.append(f"  spacing        min centre distance {prob.module_distances(ev.theta).min():.3f} m "
                 f"(clearance {prob.clearance:.3f} m)" if prob.n_modules > 1 else "  spacing        single module")
    for v in ev.clearance.violations:
        lines.append(f"  violation      {v.describe()}")
    for i in range(prob.n_modules):
        u = ev.ubar[4 * i : 4 * i + 4]
        lines.append(f"  hover thrust {i + 1:<2d} " + " ".join(f"{v:6.3f}" for v in u) + " N")
    res = ev.residuals()
    lines.append("  residuals      " + ", ".join(f"{k} {v:.1e}" for k, v in res.items()))
    for note in prob.payload.cleaning:
        lines.append(f"  outline        {note}")
    for warning in ev.disagreements():
        lines.append(f"  WARNING        {warning}")
    return lines
