"""Command-line interface: ``casadi-codesign COMMAND [options]``.

Every command has ``--help``; errors of the package are printed in one or two lines
on stderr and the command exits with status 2 (no traceback).
"""

from __future__ import annotations

import argparse
import sys

from ..errors import CodesignError
from . import bench, codegen, compare, evaluate, export, optimize, robust_check, simulate, size, study

#: Modules that add sub-commands, in ``--help`` order: each has ``register(subparsers)``.
COMMAND_MODULES = (optimize, evaluate, simulate, study, codegen, bench, compare, size, robust_check, export)


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line (with a pointer to ``--help``), exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="casadi-codesign",
        description="Layout and LQR co-design of N quadcopters rigidly attached around a payload.",
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"casadi-codesign {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in COMMAND_MODULES:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the exit status (2 for errors, 130/143 when stopped by SIGINT/SIGTERM)."""
    from .. import interrupts

    with interrupts.signals_stop():
        try:
            return _main(argv)
        except KeyboardInterrupt:  # a stop signal while parsing or reporting
            print(f"casadi-codesign: {interrupts.describe()}", file=sys.stderr)
            return interrupts.exit_status()


def _main(argv: list[str] | None) -> int:
    from .. import interrupts

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        if exc.code == 2:  # a usage error, already printed as one line
            return 2
        raise  # --help, --version
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    import contextlib
    import faulthandler
    import warnings

    from ..threads import single_threaded_blas

    # A crash in native code (a solver, a loaded library) must not end the process silently.
    if not faulthandler.is_enabled():
        faulthandler.enable(all_threads=False)

    # Warnings of the package (a rebuilt cache, a scipy fallback) as one plain line each.
    warnings.formatwarning = lambda message, category, *a, **k: f"casadi-codesign: warning: {message}\n"

    summary_to_stderr = contextlib.nullcontext()
    if getattr(args, "json", None) == "-":
        # --json -: the JSON is the only thing on standard output; the summary goes to stderr.
        args.json_stream = sys.stdout
        summary_to_stderr = contextlib.redirect_stdout(sys.stderr)
    try:
        try:
            # The pipeline works on 12x12..24x24 matrices: threaded BLAS only adds overhead
            # (several times slower on a loaded machine), so the CLI runs BLAS on one thread.
            with single_threaded_blas(), summary_to_stderr, interrupts.quiet_interrupt_warnings():
                status = int(args.func(args) or 0)
            # A stop signal whose exception was swallowed on the way (inside a destructor) still stops.
            interrupts.check()
            return status
        except Exception:
            # CasADi reports an interrupt inside a Python callback as a RuntimeError (or a
            # solver failure): a received stop signal turns it back into Interrupted.
            interrupts.check()
            raise
    except CodesignError as exc:
        print(f"casadi-codesign {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"casadi-codesign {args.command}: {interrupts.describe()}", file=sys.stderr)
        return interrupts.exit_status()
    except OSError as exc:
        print(f"casadi-codesign {args.command}: error: {_os_error_text(exc)}", file=sys.stderr)
        return 2


def _os_error_text(exc: OSError) -> str:
    """An operating-system error in plain words, naming the path (no ``[Errno N]``)."""
    what = exc.strerror or str(exc)
    if exc.filename is not None:
        return f"cannot use {str(exc.filename)!r}: {what.lower()}"
    return what


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
