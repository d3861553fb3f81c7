"""Named errors of the engine.

Every error the engine raises on purpose derives from :class:`PglabError`, and each family
carries the exit code the command line returns for it (``exit_code``; :mod:`engine.cli` catches
``PglabError`` once, at its edge):

* :class:`InputError` (exit code 2): bad input.  Its message always has the form
  ``file:line: field: problem`` so that a user can go straight to the offending cell.
* :class:`DegenerateGeometryError` (exit code 3): the input is well formed but the geometry
  cannot determine the unknowns (coplanar DLT control, too few points, parallel rays,
  critical surface, missing datum).  The engine raises these instead of returning NaN.
* :class:`Cancelled` (exit code 130, as for Ctrl-C): a progress callback asked to stop
  (:mod:`engine.progress`); nothing was written.
"""
from __future__ import annotations


class PglabError(Exception):
    """Base class of every error the engine raises on purpose."""

    #: exit code of the command line for this family of errors
    exit_code = 1


class InputError(PglabError, ValueError):
    """Malformed input: reported as ``file:line: field: problem``.

    Parameters
    ----------
    file : str
        File name (or ``"<input>"`` when the data did not come from a file).
    line : int or None
        1-based line number in that file (None when the problem is not tied to a line,
        e.g. a missing file or a missing header column is reported at line 1).
    field : str
        Column / key name.
    problem : str
        What is wrong, in plain words.
    """

    exit_code = 2

    def __init__(self, file: str, line: int | None, field: str, problem: str):
        self.file = str(file)
        self.line = line
        self.field = field
        self.problem = problem
        loc = f"{self.file}:{line}" if line is not None else self.file
        super().__init__(f"{loc}: {field}: {problem}")


class DegenerateGeometryError(PglabError, ArithmeticError):
    """The configuration cannot determine the unknowns (never silently NaN)."""

    exit_code = 3


class TooFewPointsError(DegenerateGeometryError):
    """Fewer observations than the method needs."""


class CoplanarControlError(DegenerateGeometryError):
    """DLT (or another 3D projective fit) with coplanar or nearly coplanar control (seed 664-667)."""


class CollinearPointsError(DegenerateGeometryError):
    """Points (nearly) on one line: a similarity/affine/projective fit is undetermined."""


class ParallelRaysError(DegenerateGeometryError):
    """Intersection with (nearly) parallel rays: the point is undetermined along the rays."""


class CriticalSurfaceError(DegenerateGeometryError):
    """Critical (danger) surface / cylinder configuration (seed 538-575)."""


class DatumError(DegenerateGeometryError):
    """Missing or insufficient datum: the normal matrix is singular."""


class ConvergenceError(DegenerateGeometryError):
    """An iterative adjustment did not converge (diverging or oscillating)."""


class IllConditionedError(DegenerateGeometryError):
    """Numbers a floating-point solution cannot carry: a non-finite or out-of-range input or
    weight (1/σ²), a non-finite or (numerically) singular system, or a non-finite solution.
    The message names the camera parameter, image or point involved (bounds:
    :mod:`engine.geometry.guards`)."""


class Cancelled(PglabError):
    """A long operation was stopped by its progress callback (see :mod:`engine.progress`)."""

    exit_code = 130
