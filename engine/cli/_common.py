"""Helpers shared by the command modules: JSON output, project loading, bundle options."""
from __future__ import annotations

import os
import sys

from ..errors import InputError
from ..io.jsonio import json_default, write_json  # noqa: F401  (the one JSON converter / writer)
from ..report.text import table  # noqa: F401  (re-exported for the command modules and scripts)

__all__ = ["table", "write_json", "json_default", "load_project", "require_image", "fmt_sigma0", "parse_selfcal",
           "given", "progress_printer", "bundle_default", "add_bundle_arguments", "bundle_options", "orient_bundle"]


def fmt_sigma0(s):
    return "-" if s is None else f"{s:.4f}"


def load_project(path):
    from ..io.project_csv import read_project
    return read_project(path)


def require_image(project, image_id, path):
    if image_id not in project.images:
        raise InputError(os.path.join(path, "images.csv"), None, "image", f"unknown image '{image_id}'")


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


def add_bundle_arguments(p) -> None:
    """The bundle adjustment options of ``adjust`` and ``report`` (read by :func:`bundle_options`);
    defaults and choices are those of :class:`engine.adjustment.bundle.BundleOptions`."""
    from ..adjustment.bundle.options import Datum, RobustLoss
    from ..options import choices
    default = bundle_default
    p.add_argument("--self-calibrate", default=",".join(default("self_calibrate")), metavar="f,cx,cy,k1,...",
                   help="IO parameters to estimate")
    p.add_argument("--robust", default=str(default("robust")), choices=choices(RobustLoss))
    p.add_argument("--snoop", action="store_true", help="Baarda data snooping (w-test) report")
    p.add_argument("--remove-blunders", action="store_true",
                   help=f"remove the worst |w| > {default('w_critical')} and re-adjust")
    p.add_argument("--datum", default=str(default("datum")), choices=choices(Datum),
                   help="auto (control, else GNSS), control, gnss, free (inner constraints), fixed_image, "
                        "none (no parameter precision)")
    p.add_argument("--fixed-image", default=default("fixed_image"), help="image held fixed for --datum fixed_image")
    p.add_argument("--sigma-px", type=float, default=default("image_sigma_px"),
                   help="σ of image points without their own σ")


def bundle_options(a):
    """``BundleOptions`` from the arguments of :func:`add_bundle_arguments` (no progress: the
    command passes ``progress_printer(a.progress)`` to the workflow)."""
    from ..adjustment.bundle.options import BundleOptions
    return BundleOptions(self_calibrate=parse_selfcal(a.self_calibrate), robust=a.robust,
                         snoop=a.snoop or a.remove_blunders, remove_blunders=a.remove_blunders, datum=a.datum,
                         fixed_image=a.fixed_image, image_sigma_px=a.sigma_px)


def orient_bundle(a):
    """Load ``a.project`` and run the bundle method of :func:`engine.workflows.orient.orient_project`
    with the options of :func:`add_bundle_arguments`; returns ``(project, OrientationResult)``."""
    from ..workflows.orient import OrientMethod, OrientOptions, orient_project
    p = load_project(a.project)
    res = orient_project(p, OrientMethod.BUNDLE, OrientOptions(bundle=bundle_options(a)),
                         progress=progress_printer(a.progress))
    return p, res
