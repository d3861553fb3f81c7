"""``pglab report``: the adjustment report (HTML, optionally PDF) of a project folder.

Either adjusts the project (the options of ``pglab adjust``) and reports the result, or
reports an existing result written by ``pglab adjust --json`` (``--result``; a
``run_sample`` ``result.json`` with the bundle under ``"bundle"`` is accepted too).  The
project folder is still read in that case: it gives the image sizes and the measured image
coordinates for the residual plots and the counts of the summary.
"""
from __future__ import annotations

import os

from ..errors import InputError
from ..io.jsonio import read_json

__all__ = ["add_commands", "cmd_report", "load_result_json"]


def load_result_json(path: str) -> dict:
    """Read a bundle result JSON (``pglab adjust --json``, also one written before the image angles
    had ``_deg`` keys) as ``BundleResult.to_dict()``; InputError if it is not one."""
    from ..report.text import result_dict

    d = read_json(path, "required file is missing", allow_nan=True)  # NaN: results written before strict JSON
    if isinstance(d, dict):
        d = result_dict(d)
    need = ("sigma0", "redundancy", "images", "cameras", "residuals")
    if not isinstance(d, dict) or any(k not in d for k in need):
        missing = [k for k in need if not isinstance(d, dict) or k not in d]
        raise InputError(path, None, "result", f"not a bundle result (pglab adjust --json): missing {missing}")
    return d


def _load_truth(path):
    if not path:
        return None
    t = read_json(path, "required file is missing")
    if not isinstance(t, dict) or not ("images" in t or "points" in t):
        raise InputError(path, None, "truth", "expected a JSON object with 'images' and/or 'points'")
    return t


def cmd_report(a):
    from ._common import guard_outputs, load_project as _load_project, orient_bundle as _orient_bundle
    from ..report.html import FMT_SIGMA0, rmse_3d, write_html_report, write_pdf_report

    guard_outputs(a, files=[(a.out, "--out"), (a.pdf, "--pdf")], inputs=[a.project, a.result, a.truth])

    if a.result:
        p = _load_project(a.project)
        d = load_result_json(a.result)
        print(f"reporting the result {a.result}")
    else:  # the bundle method of the orientation workflow
        p, res = _orient_bundle(a)
        d = res.bundle.to_dict()
    truth = _load_truth(a.truth)
    kw = dict(title=a.title, truth=truth, angle_std_unit=a.angle_unit, plots=not a.no_plots)
    html_path = write_html_report(a.out, p, d, **kw)
    out = {"html": os.path.abspath(html_path)}
    if a.pdf:
        out["pdf"] = os.path.abspath(write_pdf_report(a.pdf, p, d, **kw))
    s0 = d.get("sigma0")
    chk = (d.get("check") or {}).get("rmse") if isinstance(d.get("check"), dict) else None
    line = f"sigma0 {'-' if s0 is None else format(s0, FMT_SIGMA0)}   redundancy {d.get('redundancy')}"
    if chk:
        c3 = rmse_3d(chk)
        line += f"   check RMSE 3D {'-' if c3 is None else f'{c3 * 1000:.3f}'} mm"
    print(line)
    for k, v in out.items():
        print(f"{k} report written to {v}")
    res = dict(d)
    res["report"] = out
    return res


def add_commands(add):
    """Register ``report`` (see :mod:`engine.cli.app`)."""
    from ._common import add_bundle_arguments as _add_bundle_arguments
    p = add("report", cmd_report, "adjustment report (self-contained HTML, optional PDF) of a project")
    p.add_argument("project")
    p.add_argument("--out", required=True, metavar="REPORT.html",
                   help="HTML file to write (an existing one needs --overwrite)")
    p.add_argument("--pdf", metavar="REPORT.pdf", help="also write the report as PDF")
    p.add_argument("--result", metavar="RESULT.json",
                   help="report this result of 'pglab adjust --json' instead of adjusting the project")
    p.add_argument("--truth", metavar="TRUTH.json", help="ground truth (images X0/opk_deg, points XYZ) to compare with")
    p.add_argument("--title", help="report title")
    p.add_argument("--angle-unit", default="arcsec", choices=["arcsec", "mgon"], help="unit of the σ of ω φ κ")
    p.add_argument("--no-plots", action="store_true", help="tables only (faster)")
    _add_bundle_arguments(p)
    p.add_argument("--progress", action="store_true", help="print progress lines on stderr")
    return p
