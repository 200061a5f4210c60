"""Command-line interface: ``casadi-codesign COMMAND [options]``.

Every command has ``--help``; errors of the package are printed in one or two lines
on stderr and the command exits with status 2 (no traceback).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

import numpy as np

from .errors import CodesignError, ParameterError

#: Modules that add sub-commands: each has ``register(subparsers)``.
COMMAND_MODULES = (
    "casadi_codesign.commands_core",
    "casadi_codesign.commands_simulate",
    "casadi_codesign.commands_study",
    "casadi_codesign.commands_codegen",
    "casadi_codesign.commands_compare",
)


def add_problem_options(p: argparse.ArgumentParser, with_backend: bool = True) -> None:
    """Options that define a problem (shared by every command)."""
    g = p.add_argument_group("problem")
    g.add_argument("--payload", default="panel-a",
                   help="preset name (panel-a, panel-b, panel-c, pallet), payload TOML, or mesh file "
                        "(STL/OBJ/PLY, with --mass); default panel-a")
    g.add_argument("--modules", "-n", type=int, default=None,
                   help="number of quadcopter modules (default: the preset's or file's, else 4)")
    g.add_argument("--mass", type=float, default=None, help="payload mass in kg (required for a mesh)")
    g.add_argument("--disturbance", choices=("unit", "physical"), default="unit",
                   help="disturbance model: paper's unit B_d (default) or physical force/torque")
    g.add_argument("--clearance", type=float, default=None,
                   help="least distance between module centres in metres (default: 2 x rotor footprint radius)")
    g.add_argument("--rod-length", type=float, default=None, help="rod length from outline to module centre, m")
    g.add_argument("--thrust-max", type=float, default=None, help="upper rotor thrust limit u_h, N")
    g.add_argument("--thrust-min", type=float, default=None, help="lower rotor thrust limit u_l, N")
    g.add_argument("--yaw-drag", type=float, default=None, help="rotor torque/thrust ratio, m")
    g.add_argument("--orientation", choices=("aligned", "radial"), default=None,
                   help="module frame orientation relative to the payload")
    if with_backend:
        from .pipeline import COST_BACKENDS

        g.add_argument("--backend", default="python",
                       help=f"cost backend: {', '.join(sorted(COST_BACKENDS))} (default python = closed form)")


def build_problem(args):
    """A :class:`Problem` from parsed problem options."""
    from dataclasses import replace

    from .io import load_payload
    from .pipeline import Problem
    from .vehicle import ThrustModule

    payload, modules = load_payload(args.payload, args.mass)
    n = args.modules if args.modules is not None else (modules or 4)
    overrides = {
        k: v for k, v in {
            "rod_length": args.rod_length, "thrust_max": args.thrust_max, "thrust_min": args.thrust_min,
            "yaw_drag": args.yaw_drag, "orientation": args.orientation,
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


def default_plot_path(stem: str) -> Path:
    return Path.cwd() / f"{stem}.png"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="casadi-codesign",
        description="Layout and LQR co-design of N quadcopters rigidly attached around a payload.",
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"casadi-codesign {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from .threads import single_threaded_blas

    try:
        # The pipeline works on 12x12..24x24 matrices: threaded BLAS only adds overhead
        # (several times slower on a loaded machine), so the CLI runs BLAS on one thread.
        with single_threaded_blas():
            return int(args.func(args) or 0)
    except CodesignError as exc:
        print(f"casadi-codesign {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"casadi-codesign {args.command}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"casadi-codesign {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
