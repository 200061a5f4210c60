"""``casadi-codesign codegen``: generated C for the cost θ, p → (margin, J*), compiled and cached by shape."""

from __future__ import annotations

from ..errors import ParameterError
from .common import (
    add_problem_options,
    check_outputs,
    count_arg,
    design_lines,
    problem_and_theta,
    write_json_output,
    write_outputs,
)


def register(sub) -> None:
    p = sub.add_parser(
        "codegen",
        help="generate and compile C for the cost theta -> margin, J*",
        description="Write C source and header for the cost of one problem (theta -> margin, J*, residuals"
        "[, gradient]) and compile it into a shared library with the system C compiler. "
        "The library is keyed by the problem's shape (outline, module count and geometry, clearance, "
        "disturbance model, options): its numbers (masses, inertias, thrust limits, weights) are its input p, "
        "so a problem of an unchanged shape is not recompiled. The default flags tune the library to this "
        "CPU (-march=native on x86-64); --portable builds one that runs on other machines. The library is checked against scipy "
        "at the evenly spaced layout, or at the design's theta with --design FILE.json.",
    )
    add_problem_options(p, with_backend=False)
    g = p.add_argument_group("generated code")
    g.add_argument(
        "--out",
        metavar="DIR",
        help="directory of the artifacts, copied from the cache (compiled into it first if it lacks "
        "them; default: the cache itself, $CASADI_CODESIGN_CACHE or ~/.cache/casadi-codesign/<hash>), "
        "and <name>_numbers.h, this problem's numbers p for a C program",
    )
    g.add_argument("--gradient", action="store_true", help="also generate <name>_grad (dmargin/dtheta, dJ*/dtheta)")
    g.add_argument(
        "--iterations",
        type=count_arg,
        default=None,
        help="Riccati and Lyapunov doubling steps (default: chosen from the reference layout)",
    )
    g.add_argument(
        "--shift", type=float, default=None, help="Cayley shift gamma, 1/s (default: chosen from the reference layout)"
    )
    g.add_argument(
        "--cflags",
        default=None,
        help="compiler flags besides -shared -fPIC, written --cflags='-O2 -g' (default: -O3, plus "
        "-march=native on x86-64; recorded in metadata.json)",
    )
    g.add_argument(
        "--portable",
        action="store_true",
        help="a library that runs on any machine of this architecture: no -march=native (default "
        "flags -O3; refused with --cflags that tune for this CPU)",
    )
    g.add_argument("--name", default="codesign_cost", help="name of the C function (default codesign_cost)")
    g.add_argument("--force", action="store_true", help="regenerate and recompile even if the cache matches")
    g.add_argument(
        "--formulation",
        choices=codegen_names(),
        default=None,
        help="also generate and compile that formulation's NLP (objective, constraints, Jacobian) "
        "next to the cost, as optimize would on first use (default: the cost only)",
    )
    g.add_argument(
        "--json",
        metavar="PATH",
        help="write the artifact record (paths, hash, timings, check) as JSON (default: not written)",
    )
    p.set_defaults(func=cmd_codegen)


def codegen_names() -> tuple[str, ...]:
    """Formulations whose record can generate and compile their NLP (:attr:`.FormulationSpec.codegen`)."""
    from .. import formulations

    return tuple(spec.name for spec in formulations.specs() if spec.codegen is not None)


def compiler_flags(cflags: str | None, portable: bool) -> dict:
    """``CodegenOptions`` keyword for ``--cflags``/``--portable`` (empty: the default flags)."""
    from ..cost import codegen

    flags = tuple(cflags.split()) if cflags else None
    if portable and flags is not None and not codegen.is_portable(flags):
        native = [f for f in flags if not codegen.is_portable([f])]
        raise ParameterError(
            f"--portable asks for a library that runs on other machines, but --cflags has {' '.join(native)}, "
            "which tunes it to this CPU: drop those flags or --portable"
        )
    if flags is None and portable:
        flags = codegen.PORTABLE_FLAGS
    return {} if flags is None else {"compiler_flags": flags}


def cache_line(cache: dict) -> str:
    """What ``codegen --out`` did with the cache (:func:`.export.export_library`), for its output."""
    where = cache["directory"]
    if cache["compiled"]:
        return f"{where} (compiled into the cache, then copied to --out)"
    if cache["copied"] == "to out":
        return f"{where} (copied from the cache: unchanged problem, not recompiled)"
    if cache["copied"] == "to cache":
        return f"{where} (--out already held this build; copied into the cache)"
    return f"{where} (--out already held this build, and so does the cache)"


def cmd_codegen(args) -> int:
    import platform

    from ..cost import codegen
    from ..cost.codegen.c_api import problem_line, write_numbers_header
    from ..cost.codegen.numbers import number_record

    check_outputs(args, ("json",), ("out",))
    problem, _, loaded = problem_and_theta(args, need_theta=False)
    opts = codegen.CodegenOptions(
        shift=args.shift,
        riccati_iterations=args.iterations,
        lyapunov_iterations=args.iterations,
        gradient=args.gradient,
        name=args.name,
        **compiler_flags(args.cflags, args.portable),
    )
    if args.out is None:
        art, (fn, grad, spacing) = codegen.load_verified(problem, options=opts, force=args.force)
    else:  # through the cache: an unchanged problem is copied from it, a new one compiled into it first
        art, (fn, grad, spacing) = codegen.load_exported(problem, args.out, options=opts, force=args.force)
    cost = codegen.CompiledCost(
        problem, fn, grad, art.options, "c", artifact=art, spacing=spacing, payload_clearance=fn.payload_clearance
    )
    numbers = number_record(problem, art.options.shift)
    numbers_header = None
    if args.out is not None:  # this problem's p beside the library, which serves every problem of its shape
        numbers_header = write_numbers_header(art.directory, art.options.name, numbers, problem_line(problem))
    at = loaded.theta if loaded is not None else problem.evenly_spaced()
    where = "the design file's layout" if loaded is not None else "the evenly spaced layout"
    check = cost.evaluate(at)
    ref = problem.evaluate(at, backend="python")
    clearance = cost.payload_clearance(at)[0]
    o = art.options
    lines = [
        f"generated cost for {problem.payload.name}, {problem.n_modules} modules "
        f"({'reused: same shape, not recompiled' if art.reused else f'generated in {art.generate_seconds:.2f} s, compiled in {art.compile_seconds:.2f} s'})",
        *([f"  rebuilt        {art.rebuilt}"] if art.rebuilt else []),
        *([f"  cache          {cache_line(art.extra['cache'])}"] if "cache" in art.extra else []),
        f"  source         {art.source}",
        f"  header         {art.header}",
        f"  library        {art.library}",
        f"  metadata       {art.metadata}",
        f"  hash           {art.hash[:16]}",
        f"  numbers        p: {cost.parameter.size} numbers of this problem (payload mass p[0] = "
        f"{cost.parameter[0]:.6g} kg, ...), input 1 of {o.name}; order and units in {art.header.name} and "
        f"metadata.json (numbers); "
        + (
            f"this problem's in {numbers_header}"
            if numbers_header is not None
            else f"the library's defaults (the problem it was first built for) from {o.name}_default_numbers()"
        ),
        f"  method         SDA Riccati {o.riccati_iterations} steps, Smith Lyapunov {o.lyapunov_iterations} steps, "
        f"shift {o.shift:.4g} 1/s",
        f"  flags          {' '.join(o.compiler_flags)} ("
        + (
            "portable: runs on any " + platform.machine() + " machine)"
            if codegen.is_portable(o.compiler_flags)
            else "tuned to this CPU: it may not run on another machine; --portable for one that does)"
        ),
        f"  check          margin {check.margin:.12g} (C) vs {ref.margin_closed_form:.12g} (scipy) at {where}; "
        "residuals " + ", ".join(f"{k} {v:.1e}" for k, v in check.residuals().items()),
        f"  clearance      payload clearance {clearance * 1000:.6g} mm (C) vs {ref.payload_clearance * 1000:.6g} mm "
        f"(shapely); spacing violation {float(spacing(at)[0][0]) * 1000:.6g} mm",
        *design_lines(loaded, at, ref.margin_closed_form),
    ]
    nlp = None
    if args.formulation:
        from .. import formulations

        out = args.out if args.out is None else art.directory
        nlp = formulations.get(args.formulation).codegen(problem, opts, out, args.force)
        how = (
            "reused, unchanged problem"
            if nlp["reused"]
            else f"generated in {nlp['generate_seconds']:.2f} s, compiled in {nlp['compile_seconds']:.2f} s"
        )
        lines.append(f"  nlp            {args.formulation}: {nlp['library']} ({how})")
    print("\n".join(lines))
    if args.json is not None:
        rec = art.to_dict()
        if "cache" in art.extra:
            rec["cache"] = art.extra["cache"]
        if nlp is not None:
            rec["nlp"] = nlp
        rec["numbers"] = numbers
        rec["numbers_header"] = None if numbers_header is None else str(numbers_header)
        rec["check"] = {
            "theta": at.tolist(),
            "margin_c": check.margin,
            "margin_python": ref.margin_closed_form,
            "h2_cost_c": check.h2_cost,
            "h2_cost_python": ref.h2_cost,
            "residuals": check.residuals(),
            "payload_clearance_c": clearance,
            "payload_clearance_python": ref.payload_clearance,
        }
        write_outputs([("json", lambda: write_json_output(args, rec))])
    return 0
