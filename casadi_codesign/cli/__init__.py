"""Command-line interface ``casadi-codesign COMMAND``: one module per command group.

:mod:`.main` builds the parser from the command modules (``optimize``/``evaluate``,
``simulate``, ``study``, ``codegen``/``bench``, ``compare``), each imported explicitly and
each with a ``register(subparsers)`` function; :mod:`.common` holds the problem options
that every command shares.  Commands never import each other.
"""

from .main import build_parser, main

__all__ = ["build_parser", "main"]
