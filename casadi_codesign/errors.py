"""Exception hierarchy of casadi-codesign.

Every error the package raises on purpose is a :class:`CodesignError`.  The
concrete classes also subclass the matching builtin, so ``except ValueError``
keeps working for callers that do not know this package.  Messages name the
offending value, what was expected, and how to fix it.
"""

from __future__ import annotations


class CodesignError(Exception):
    """Base class of every error raised by casadi-codesign."""


class ParameterError(CodesignError, ValueError):
    """A parameter has the wrong value, type or shape."""


class GeometryError(CodesignError, ValueError):
    """A payload outline or mesh cannot be used (self-intersecting, open, ...)."""


class PayloadFileError(CodesignError, ValueError):
    """A payload TOML or mesh file cannot be read or has unknown keys."""


class InfeasibleHover(CodesignError):
    """No thrust vector inside the rotor limits holds the assembly in hover."""


class RiccatiError(CodesignError, ArithmeticError):
    """The control Riccati/Lyapunov equations have no stabilizing solution."""


class SolverError(CodesignError, RuntimeError):
    """A numerical solver (QP, NLP, ...) failed; the message names its status."""


class BackendError(CodesignError, RuntimeError):
    """A cost backend is unknown or cannot run on this machine."""


class StudyFileError(CodesignError, ValueError):
    """A study file has an unknown key, a wrong type, or cannot be read (message names file, table, line)."""


class StudyDatabaseError(CodesignError, OSError):
    """A study database cannot be created, written, or belongs to another study definition."""


class ExecutorError(CodesignError, RuntimeError):
    """A study executor cannot start (unknown name, unreachable Dask scheduler, ...)."""


class OutputError(CodesignError, OSError):
    """An output file cannot be written (not a regular file, an input of the command, a full disk, ...); the message names the path."""


class DesignFileError(CodesignError, ValueError):
    """A design file cannot be read, or no longer matches the problem it was computed for."""
