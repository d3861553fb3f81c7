"""Helpers shared by the command modules: JSON output, project loading, bundle options."""
from __future__ import annotations

import argparse
import math
import os
import sys

from ..errors import InputError
from ..options import range_text
from ..io.jsonio import json_default, write_json  # noqa: F401  (the one JSON converter / writer)
from ..report.text import table  # noqa: F401  (re-exported for the command modules and scripts)

__all__ = ["table", "write_json", "json_default", "load_project", "require_image", "require_pair", "fmt_sigma0",
           "parse_selfcal", "given", "progress_printer", "bundle_default", "add_bundle_arguments", "bundle_options",
           "orient_bundle", "real", "integer", "nonempty", "POSITIVE", "NONNEGATIVE", "FINITE", "POSITIVE_INT",
           "NONNEGATIVE_INT", "FRACTION", "text", "id_list", "real_list", "arg_error", "guard_outputs",
           "guard_photo_folders", "add_in_place_argument", "stage_error", "add_function_tolerance_argument"]


# ================================================================ argument types (argparse type=)
def arg_error(option: str, problem: str) -> InputError:
    """The error of a bad command-line value: ``<command line>: <option>: <problem>`` (exit 2)."""
    return InputError("<command line>", None, option, problem)


def real(lo=None, hi=None, *, lo_open: bool = False, hi_open: bool = False):
    """An argparse ``type=``: a finite number (never NaN or ±inf) in ``[lo, hi]`` (open ends with
    ``lo_open`` / ``hi_open``); a bad value is the one-line argparse error naming the option."""
    rng = range_text(lo, hi, lo_open, hi_open)

    def parse(value: str) -> float:
        try:
            x = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
        bad = not math.isfinite(x) or (lo is not None and (x <= lo if lo_open else x < lo)) or \
            (hi is not None and (x >= hi if hi_open else x > hi))
        if bad:
            raise argparse.ArgumentTypeError(f"{value!r}: expected a finite number{' ' + rng if rng else ''}")
        return x
    parse.__name__ = "number"
    return parse


def integer(lo=None, hi=None):
    """An argparse ``type=``: an integer in ``[lo, hi]``."""
    rng = range_text(lo, hi, False, False)

    def parse(value: str) -> int:
        try:
            x = int(value.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{value!r} is not an integer") from None
        if (lo is not None and x < lo) or (hi is not None and x > hi):
            raise argparse.ArgumentTypeError(f"{value!r}: expected an integer {rng}")
        return x
    parse.__name__ = "integer"
    return parse


#: the common argparse types
FINITE = real()
POSITIVE = real(0, lo_open=True)
NONNEGATIVE = real(0)
FRACTION = real(0, 1, hi_open=True)
POSITIVE_INT = integer(1)
NONNEGATIVE_INT = integer(0)


def text(value: str) -> str:
    """An argparse ``type=``: a non-empty text without control characters (ids, names)."""
    if not value.strip():
        raise argparse.ArgumentTypeError("empty value")
    if any(ord(c) < 32 for c in value):
        raise argparse.ArgumentTypeError(f"{value!r} contains control characters")
    return value


def nonempty(value: str) -> str:
    """An argparse ``type=``: a path or text that is not empty (the type of every option without
    its own, set by :func:`engine.cli.app.build_parser`)."""
    if not value.strip():
        raise argparse.ArgumentTypeError("empty value")
    if "\0" in value:
        raise argparse.ArgumentTypeError(f"{value!r} contains a NUL character")
    return value


def id_list(value: str) -> tuple:
    """An argparse ``type=``: comma-separated ids (blanks dropped, at least one)."""
    ids = tuple(s.strip() for s in value.split(",") if s.strip())
    if not ids:
        raise argparse.ArgumentTypeError(f"{value!r}: expected comma-separated ids")
    return tuple(text(i) for i in ids)


def real_list(n: int | None = None, lo=None, *, lo_open: bool = False, increasing: bool = False):
    """An argparse ``type=``: ``n`` comma-separated finite numbers (any count ≥ 1 when ``n`` is
    None), each ≥ ``lo`` (> with ``lo_open``), strictly increasing with ``increasing``."""
    one = real(lo, lo_open=lo_open)

    def parse(value: str) -> tuple:
        parts = [s for s in value.split(",")]
        if (n is not None and len(parts) != n) or not value.strip():
            raise argparse.ArgumentTypeError(f"{value!r}: expected {n or 'comma-separated'} numbers")
        xs = tuple(one(s) for s in parts)
        if increasing and any(b <= a for a, b in zip(xs, xs[1:])):
            raise argparse.ArgumentTypeError(f"{value!r}: expected increasing numbers (min < max)")
        return xs
    parse.__name__ = "numbers"
    return parse


def stage_error(e: InputError, flags: dict, owners=None) -> InputError:
    """An option error of an engine options object (``<… options>: field: problem``) as the
    error of its command-line flag (``flags[field]``, default ``--field``); other errors (naming
    a file) stay as they are."""
    if not (e.file.startswith("<") and e.file.endswith(">")) or e.file == "<command line>":
        return e
    if owners is not None and e.file not in owners:
        return e
    return arg_error(flags.get(e.field, "--" + str(e.field).replace("_", "-")), e.problem)


# ============================================================================ output folders
def add_in_place_argument(p) -> None:
    """``--in-place``: allow ``--out`` to be (or lie inside) an input folder and to replace input files."""
    p.add_argument("--in-place", action="store_true",
                   help="allow --out to be an input folder (its files are replaced); implies --overwrite there")


def _is_dir_empty(path) -> bool:
    try:
        return not any(True for _ in os.scandir(path))
    except OSError:
        return True


def _check_parents(path: str, opt: str) -> None:
    """The nearest existing parent of ``path`` must be a folder (``x.csv/out`` cannot be made)."""
    parent = os.path.dirname(os.path.abspath(path))
    while parent and not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if parent and not os.path.isdir(parent):
        raise arg_error(opt, f"{path!r}: {parent!r} is a file, not a folder")


def guard_outputs(a, *, folders=(), files=(), inputs=(), project_out: bool = False) -> None:
    """Check the outputs of a command before any work (docs/data_safety.md).

    Parameters
    ----------
    a : argparse.Namespace
        ``a.overwrite`` (every command) and ``a.in_place`` (commands with ``--in-place``).
    folders : sequence of (path, option)
        Output folders: must not be an existing file; a non-empty one needs ``--overwrite``.
    files : sequence of (path, option)
        Output files: must not be a folder; an existing one needs ``--overwrite``.
    inputs : sequence of paths
        Input files and folders: an output file equal to an input file or replacing a file at the
        top of an input folder, or an output folder equal to an input folder (for ``project_out``
        commands also one inside it), needs ``--in-place``.

    Raises
    ------
    InputError
        ``<command line>: <option>: <problem>`` (exit 2).
    """
    from ..io.names import inside
    overwrite = getattr(a, "overwrite", False)
    in_place = getattr(a, "in_place", False)
    ins = [os.fspath(p) for p in inputs if p]
    for path, opt in folders:
        if not path:
            continue
        path = os.fspath(path)
        if os.path.exists(path) and not os.path.isdir(path):
            raise arg_error(opt, f"{path!r} is an existing file, expected a folder")
        _check_parents(path, opt)
        for src in ins:
            if os.path.isdir(src) and (os.path.realpath(src) == os.path.realpath(path)
                                       or (project_out and inside(src, path))):
                if not in_place:
                    raise arg_error(opt, f"{path!r} is (inside) the input {src!r}: its files would be replaced; "
                                         "give --in-place to allow it")
        if os.path.isdir(path) and not _is_dir_empty(path) and not (overwrite or in_place):
            raise arg_error(opt, f"folder {path!r} is not empty: give --overwrite to write into it "
                                 "(files the command does not write are kept)")
    for path, opt in files:
        if not path:
            continue
        path = os.fspath(path)
        if os.path.isdir(path) or path.endswith(("/", os.sep)):
            raise arg_error(opt, f"{path!r} is a folder, expected a file path")
        _check_parents(path, opt)
        for src in ins:
            if not os.path.exists(path) or in_place:
                continue
            if os.path.isfile(src) and os.path.samefile(src, path):
                raise arg_error(opt, f"{path!r} is the input {src!r}; give --in-place to replace it")
            if os.path.isdir(src) and os.path.samefile(src, os.path.dirname(os.path.abspath(path))):
                raise arg_error(opt, f"{path!r} is a file of the input folder {src!r}; give --in-place to replace it")
        if os.path.exists(path) and not (overwrite or in_place):
            raise arg_error(opt, f"{path!r} exists: give --overwrite to replace it")


def fmt_sigma0(s):
    return "-" if s is None else f"{s:.4f}"


def load_project(path):
    from ..io.project_csv import read_project
    return read_project(path)


def require_image(project, image_id, path):
    if image_id not in project.images:
        raise InputError(os.path.join(path, "images.csv"), None, "image", f"unknown image '{image_id}'")


def require_pair(project, left, right, path):
    """``--left`` / ``--right``: two different images of the project (else exit 2)."""
    if left == right:
        raise arg_error("--right", f"{right!r} is also --left: a pair needs two different images")
    for iid in (left, right):
        require_image(project, iid, path)


def parse_selfcal(text):
    """``--self-calibrate f,cx,k1`` → ``("f", "cx", "k1")`` (:func:`engine.workflows.orient.parse_self_calibrate`)."""
    from ..workflows.orient import parse_self_calibrate
    return parse_self_calibrate(text, "--self-calibrate")


def given(**kw) -> dict:
    """The keyword arguments that were given (not None): an option left out keeps the engine
    function's own default."""
    return {k: v for k, v in kw.items() if v is not None}


def progress_printer(enabled):
    if not enabled:
        return None

    def cb(fraction, message):
        print(f"  [{fraction * 100:5.1f} %] {message}", file=sys.stderr, flush=True)
        return True
    return cb


def bundle_default(name: str):
    """The default of field ``name`` of :class:`engine.adjustment.bundle.BundleOptions` (the
    command-line defaults are taken from there)."""
    from ..adjustment.bundle.options import BundleOptions
    from ..options import option_default
    return option_default(BundleOptions, name)


#: accepted range of ``--sigma-px`` [px]: beyond it the weights 1/σ² under- or overflow float64
SIGMA_PX_RANGE = (1e-6, 1e4)


def add_bundle_arguments(p) -> None:
    """The bundle adjustment options of ``adjust`` and ``report`` (read by :func:`bundle_options`);
    defaults and choices are those of :class:`engine.adjustment.bundle.BundleOptions`."""
    from ..adjustment.bundle.options import Datum, RobustLoss
    from ..options import choices
    default = bundle_default
    p.add_argument("--self-calibrate", default=",".join(default("self_calibrate")), metavar="f,cx,cy,k1,...",
                   type=str,
                   help="IO parameters to estimate")
    p.add_argument("--robust", default=str(default("robust")), choices=choices(RobustLoss))
    p.add_argument("--snoop", action="store_true", help="Baarda data snooping (w-test) report")
    p.add_argument("--remove-blunders", action="store_true",
                   help=f"remove the worst |w| > {default('w_critical')} and re-adjust")
    p.add_argument("--datum", default=str(default("datum")), choices=choices(Datum),
                   help="auto (control, else GNSS), control, gnss, free (inner constraints), fixed_image, "
                        "none (no parameter precision)")
    p.add_argument("--fixed-image", default=default("fixed_image"), type=text,
                   help="image held fixed for --datum fixed_image")
    p.add_argument("--sigma-px", type=real(SIGMA_PX_RANGE[0], SIGMA_PX_RANGE[1]), default=default("image_sigma_px"),
                   help=f"σ of image points without their own σ [px], {SIGMA_PX_RANGE[0]:g} to {SIGMA_PX_RANGE[1]:g}")
    add_function_tolerance_argument(p)


def add_function_tolerance_argument(p) -> None:
    """``--function-tolerance`` (:attr:`BundleOptions.function_tolerance`, of ``adjust``,
    ``report`` and ``bal``)."""
    p.add_argument("--function-tolerance", type=NONNEGATIVE, default=bundle_default("function_tolerance"),
                   metavar="REL",
                   help=f"stop when the relative cost change of an accepted step is below REL (Ceres's "
                        f"function tolerance, e.g. 1e-8); default: the engine's rule (tol "
                        f"{bundle_default('tol'):g}, or every step below 1000·tol)")


def bundle_options(a):
    """``BundleOptions`` from the arguments of :func:`add_bundle_arguments` (no progress: the
    command passes ``progress_printer(a.progress)`` to the workflow)."""
    from ..adjustment.bundle.options import BundleOptions
    return BundleOptions(self_calibrate=parse_selfcal(a.self_calibrate), robust=a.robust,
                         snoop=a.snoop or a.remove_blunders, remove_blunders=a.remove_blunders, datum=a.datum,
                         fixed_image=a.fixed_image, image_sigma_px=a.sigma_px,
                         function_tolerance=a.function_tolerance)


def orient_bundle(a):
    """Load ``a.project`` and run the bundle method of :func:`engine.workflows.orient.orient_project`
    with the options of :func:`add_bundle_arguments`; returns ``(project, OrientationResult)``."""
    from ..workflows.orient import OrientMethod, OrientOptions, orient_project
    p = load_project(a.project)
    res = orient_project(p, OrientMethod.BUNDLE, OrientOptions(bundle=bundle_options(a)),
                         progress=progress_printer(a.progress))
    return p, res


def guard_photo_folders(a, project, out, option: str = "--out") -> None:
    """:func:`guard_outputs` of the output folder ``out`` against the folders of the project's
    photos (inputs too: an orthophoto or depth map must not land among the photos without
    ``--in-place``); call it after the project is read, before the long work."""
    from ..workflows.photos import photo_path
    dirs = set()
    for iid in project.images:
        try:
            dirs.add(os.path.dirname(photo_path(project, iid, getattr(a, "image_dir", None))))
        except InputError:
            continue
    guard_outputs(a, folders=[(out, option)], inputs=sorted(dirs))
