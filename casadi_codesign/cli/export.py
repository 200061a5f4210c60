"""Sub-command ``export``: a design file as a bundle for flight stacks and simulators (YAML/JSON, URDF, MJCF)."""

from __future__ import annotations

import math

import numpy as np

from ..checks import check_output_dir
from ..errors import ParameterError
from .common import check_outputs, write_json_output, write_outputs


def register(sub) -> None:
    p = sub.add_parser(
        "export",
        help="write a design as design.yaml/json, assembly.urdf and assembly.xml (MuJoCo)",
        description="Write the export bundle of a design file (optimize --json, evaluate --json) into a folder: "
        "design.yaml and design.json (geometry, rotors, mass properties, state order and units, K, hover "
        "thrust, mixer, noise model, predicted rotor standard deviations), assembly.urdf (the assembly as "
        "links fixed to one body) and assembly.xml (a MuJoCo model with one actuator per rotor). "
        "Fields: docs/export.md.",
    )
    p.add_argument("--design", metavar="FILE.json", required=True, help="design file of optimize/evaluate --json")
    p.add_argument("--out", metavar="DIR", required=True, help="folder of the bundle (created when absent)")
    p.add_argument(
        "--timestep",
        type=float,
        default=None,
        help="integration step of the MuJoCo model, s (default 0.005, the 200 Hz controller period of simulate)",
    )
    p.add_argument(
        "--json", metavar="PATH", help="write the list of files and a summary as JSON (default: not written)"
    )
    p.set_defaults(func=cmd_export)


def cmd_export(args) -> int:
    from ..design_file import load_design
    from ..export import BUNDLE_FILES, export_design
    from ..export.robot_files import DEFAULT_TIMESTEP

    timestep = DEFAULT_TIMESTEP if args.timestep is None else args.timestep
    if not (math.isfinite(timestep) and timestep > 0):
        raise ParameterError(f"--timestep must be a positive number of seconds, got {args.timestep}")
    out = check_output_dir(args.out, "--out")
    check_outputs(
        args, ("json",), dirs=("out",), extra={f"bundle file {name}": out / name for name in BUNDLE_FILES.values()}
    )
    loaded = load_design(args.design)
    paths = export_design(loaded, out, timestep=timestep)
    prob = loaded.problem
    print(
        f"export: {prob.payload.name}, {prob.n_modules} modules, angles [deg] "
        + ", ".join(f"{a:.2f}" for a in np.degrees(loaded.theta))
    )
    for key, path in paths.items():
        print(f"  {BUNDLE_FILES[key]:<14} {path}")
    if args.json is not None:
        record = {
            "design_file": str(loaded.path),
            "out": str(out),
            "files": {key: str(path) for key, path in paths.items()},
            "timestep": timestep,
        }
        write_outputs([("json", lambda: write_json_output(args, record))])
    return 0
