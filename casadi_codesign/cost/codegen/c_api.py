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
"""

from __future__ import annotations

from pathlib import Path

from .artifacts import embedded_hash_source
from .ctypes_call import batch_header, batch_source

__all__ = ["append_c_api", "hash_function", "numbers_header", "numbers_source"]

#: Entries of ``p`` at most this long have their default values written in the header's comment.
_LISTED = 9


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
        default = ", ".join(f"{v:.10g}" for v in values[lo : lo + size]) if size <= _LISTED else f"{size} values"
        lines.append(f"     {where:<14} {entry['name']} ({entry['unit']}); default {default}")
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
    body = ",\n".join("  " + ", ".join(_literal(v) for v in values[i : i + 6]) for i in range(0, len(values), 6))
    return (
        f"\n/* The numbers p of the problem this library was generated for (see {name}.h). */\n"
        f"static const casadi_real {name}_default_numbers_data[{len(values)}] = {{\n{body}\n}};\n"
        f"CASADI_SYMBOL_EXPORT const casadi_real *{name}_default_numbers(void) {{\n"
        f"  return {name}_default_numbers_data;\n}}\n"
    )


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
