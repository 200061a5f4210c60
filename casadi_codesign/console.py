"""The ``casadi-codesign`` console script: stop-signal handlers first, then the command line.

The handlers (:mod:`casadi_codesign.interrupts`) are installed before the command
modules, CasADi and scipy are imported, so Ctrl-C or SIGTERM while the package loads
ends the command like one later on: one line and exit status 130 (143 for SIGTERM),
no traceback.
"""

from __future__ import annotations

import sys

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Run ``casadi-codesign`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    from . import interrupts

    with interrupts.signals_stop():
        try:
            from .cli.main import main as run
        except KeyboardInterrupt:
            print(f"casadi-codesign: {interrupts.describe()}", file=sys.stderr)
            return interrupts.exit_status()
        return run(argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
