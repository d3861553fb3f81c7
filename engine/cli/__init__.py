"""The ``pglab`` command line: argparse and printing only, one module per area of commands.

:func:`main` (in :mod:`engine.cli.app`) builds the parser from the explicit table of command
modules and is the one place where engine errors become exit codes.
"""
from __future__ import annotations

__all__ = ["main"]


def main(argv=None) -> int:
    """``pglab`` (see :func:`engine.cli.app.main`)."""
    from .app import main as run
    return run(argv)
