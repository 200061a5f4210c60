"""The C written around the generated cost's functions: problem hash, batch entry point, the numbers ``p``.

CasADi writes ``<name>.c`` and ``<name>.h`` for the functions themselves; this module
appends what makes the library usable from C without Python (:func:`append_c_api`):

* ``const char *<name>_problem_hash(void)``: the library's cache key (the hash of its
  shape, :func:`.numbers.shape_hash`), checked after loading;
* ``<name>_batch``: the cost at many layouts (:func:`.ctypes_call.batch_source`);
* ``<name>_N_NUMBERS`` and ``const casadi_real *<name>_default_numbers(void)``: the length
  of the numbers ``p`` (input 1 of ``<name>`` and ``<name>_grad``) and their values for
  the problem the library was generated for, with a comment in the header giving every
  entry's offset, name, unit and default value (:data:`.numbers.NUMBER_LAYOUT`).  A C
  program copies the defaults and changes an entry (``p[0]``, the payload mass) to
  evaluate another problem of the same shape.

The library is shared by every problem of a shape, so its defaults are those of the
problem it was first built for.  ``codegen --out DIR`` therefore also writes
``DIR/<name>_numbers.h`` (:func:`write_numbers_header`): ``<name>_numbers``, the numbers
of the problem ``codegen`` was asked for, for a C program to include.
"""

from __future__ import annotations

from pathlib import Path

from ...files import atomic_write_bytes
from .artifacts import embedded_hash_source
from .ctypes_call import batch_header, batch_source

__all__ = ["append_c_api", "hash_function", "numbers_header", "numbers_source", "problem_line", "write_numbers_header"]

#: Entries of ``p`` at most this long have their default values written in the header's comment.
_LISTED = 9


def problem_line(problem) -> str:
    """A problem named in the generated C's comments: payload, its mass, module count."""
    return f"{problem.payload.name}, payload {problem.payload.mass:.6g} kg, {problem.n_modules} modules"


def hash_function(name: str) -> str:
    """Name of the C function that returns the hash the library was generated for."""
    return f"{name}_problem_hash"


def _literal(value: float) -> str:
    """A C literal of ``value`` that reads back to the same double (17 significant digits)."""
    text = repr(float(value))
    return text if any(c in text for c in ".en") else text + ".0"


def numbers_header(name: str, record: dict, problem_line: str) -> str:
    """The header's declarations of the numbers ``p`` (record: :func:`.numbers.number_record`)."""
    values = record["values"]
    lines = [
        "",
        f"/* The numbers p of {name} and {name}_grad (their input 1, arg[1]) and of {name}_batch:",
        f"   {name}_N_NUMBERS reals, in this order (SI units):",
    ]
    for entry in record["layout"]:
        lo, size = entry["offset"], entry["size"]
        where = f"p[{lo}]" if size == 1 else f"p[{lo}..{lo + size - 1}]"
        listed = ", ".join(f"{v + 0.0:.10g}" for v in values[lo : lo + size])  # + 0.0: no "-0"
        default = listed if size <= _LISTED else f"{size} values"
        unit = entry["unit"].replace("·", " ").replace("²", "^2")  # ASCII in the C header
        lines.append(f"     {where:<14} {entry['name']} ({unit}); default {default}")
    lines += [
        f"   {name}_default_numbers() returns them for the problem the library was generated for",
        f"   ({problem_line}). Any problem of the same shape (outline, module count and geometry,",
        "   clearance, disturbance model) is evaluated by passing its own numbers: copy the defaults",
        "   and change the entries that differ. The shift is the doubling's Cayley shift gamma; the",
        "   default suits numbers near the defaults, and the residual outputs tell whether a call",
        "   converged (CARE, Lyapunov <= 1e-9, stability defect <= sqrt(1e-9), hover <= 1e-8). */",
        f"#define {name}_N_NUMBERS {len(values)}",
        f"const casadi_real *{name}_default_numbers(void);",
        "",
    ]
    return "\n".join(lines)


def numbers_source(name: str, record: dict) -> str:
    """C code of ``<name>_default_numbers`` (appended to the generated source)."""
    values = record["values"]
    body = _rows(values)
    return (
        f"\n/* The numbers p of the problem this library was generated for (see {name}.h). */\n"
        f"static const casadi_real {name}_default_numbers_data[{len(values)}] = {{\n{body}\n}};\n"
        f"CASADI_SYMBOL_EXPORT const casadi_real *{name}_default_numbers(void) {{\n"
        f"  return {name}_default_numbers_data;\n}}\n"
    )


def _rows(values) -> str:
    """The C initializer rows of ``values``, six a line."""
    return ",\n".join("  " + ", ".join(_literal(v) for v in values[i : i + 6]) for i in range(0, len(values), 6))


def write_numbers_header(folder: Path, name: str, record: dict, problem_line: str) -> Path:
    """Write ``folder/<name>_numbers.h`` atomically: ``<name>_numbers``, one problem's ``p``.

    ``record`` is :func:`.numbers.number_record` of the problem, ``problem_line`` names it.
    """
    values = record["values"]
    guard = f"{name.upper()}_NUMBERS_H"
    text = (
        f"/* {name}_numbers.h: the numbers p of {problem_line}, for {name}, {name}_grad and {name}_batch\n"
        f"   (written by casadi-codesign codegen; order and units in {name}.h and metadata.json). */\n"
        f'#ifndef {guard}\n#define {guard}\n\n#include "{name}.h"\n\n'
        f"static const casadi_real {name}_numbers[{name}_N_NUMBERS] = {{\n{_rows(values)}\n}};\n\n#endif\n"
    )
    return atomic_write_bytes(Path(folder) / f"{name}_numbers.h", text.encode())


def append_c_api(stage: Path, name: str, digest: str, cost, n_modules: int, record: dict, problem_line: str) -> None:
    """Append the problem hash, the batch entry point and the default numbers to ``stage/<name>.{c,h}``.

    ``cost`` is the CasADi cost function (its work sizes give the batch's pointer arrays).
    """
    with open(stage / f"{name}.c", "a") as fh:
        fh.write(embedded_hash_source(hash_function(name), digest))
        fh.write(batch_source(name, n_modules, cost.sz_arg(), cost.sz_res(), cost.n_out()))
        fh.write(numbers_source(name, record))
    with open(stage / f"{name}.h", "a") as fh:
        # After CasADi's extern "C" block has closed: C++ callers need a block of their own.
        fh.write('\n#ifdef __cplusplus\nextern "C" {\n#endif\n')
        fh.write(f"\nconst char *{hash_function(name)}(void);\n")
        fh.write(batch_header(name))
        fh.write(numbers_header(name, record, problem_line))
        fh.write('\n#ifdef __cplusplus\n} /* extern "C" */\n#endif\n')
