"""``pglab`` command-line interface (also ``python -m engine``): the parser and the error edge.

The commands live in one module per area (argparse and printing only; the work is the
engine's); :data:`COMMAND_MODULES` is the explicit table of them, each defining
``add_commands(add)`` where ``add(name, fn, help) -> argparse parser``.

Exit codes: 0 success; 2 bad input (``file:line: field: problem`` on stderr, or a one-line
argument error); 3 degenerate geometry (the named error); 130 cancelled (Ctrl-C).  Every
engine error reaches the user through :func:`main`, the one place that catches them
(``PglabError.exit_code``).  ``--json FILE`` writes machine-readable results (strict JSON); the
terminal gets a readable table.  A closed output pipe (``pglab info P | head -1``) ends quietly.
Every command has ``--overwrite`` (existing outputs, non-empty output folders); the output rules
are checked before any work (:func:`engine.cli._common.guard_outputs`, docs/data_safety.md).
"""
from __future__ import annotations

import argparse
import os
import sys

from ..errors import Cancelled, DegenerateGeometryError, InputError, PglabError
from . import adjust, dense, epipolar, measure, mesh, orient, ortho, plan, project, report, sfm, transforms
from ._common import guard_outputs, nonempty, write_json

__all__ = ["main", "build_parser", "COMMAND_MODULES", "EXIT_OK", "EXIT_INPUT", "EXIT_GEOMETRY", "EXIT_CANCELLED"]

EXIT_OK, EXIT_INPUT, EXIT_GEOMETRY, EXIT_CANCELLED = 0, 2, 3, 130

#: the command modules, in the order of ``pglab --help``
COMMAND_MODULES = (project, orient, transforms, adjust, epipolar, measure, sfm, plan, dense, mesh, ortho, report)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``pglab adjust: error: …``, exit 2) instead of usage + error."""

    def error(self, message):
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="pglab", description="Photogrammetry Lab engine command line")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def add(name, fn, help_):
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(func=fn)
        p.add_argument("--json", metavar="FILE", help="write machine-readable results to FILE (strict JSON: "
                                                      "NaN and infinity as null)")
        p.add_argument("--overwrite", action="store_true",
                       help="replace existing output files and write into a non-empty output folder "
                            "(files the command does not write are kept)")
        return p

    for mod in COMMAND_MODULES:
        mod.add_commands(add)
    for parser in sub.choices.values():  # every option without its own type: a path or text, not empty
        for act in parser._actions:
            if act.type is None and act.choices is None and act.nargs is None \
                    and not isinstance(act, argparse._StoreConstAction):
                act.type = nonempty
    return ap


def _quiet_stdout() -> None:
    """After a closed pipe: point stdout at /dev/null so that the interpreter's final flush is silent."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def main(argv=None) -> int:
    """Run one ``pglab`` command; returns its exit code (never raises for engine errors)."""
    ap = build_parser()
    try:
        a = ap.parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or a one-line argument error (2)
        return e.code if isinstance(e.code, int) else EXIT_INPUT
    try:
        guard_outputs(a, files=[(a.json, "--json")])  # before any work
        result = a.func(a)
        if a.json:
            write_json(a.json, result, strict=True)
        sys.stdout.flush()
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_OK
    except KeyboardInterrupt:
        print("pglab: cancelled", file=sys.stderr)
        return EXIT_CANCELLED
    except InputError as e:
        print(f"pglab: error: {e}", file=sys.stderr)
        return e.exit_code
    except Cancelled as e:
        print(f"pglab: {e}", file=sys.stderr)
        return e.exit_code
    except (DegenerateGeometryError, PglabError) as e:
        print(f"pglab: {type(e).__name__}: {e}", file=sys.stderr)
        return e.exit_code
    except FileNotFoundError as e:
        print(f"pglab: error: {e.filename}: file not found", file=sys.stderr)
        return EXIT_INPUT
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
