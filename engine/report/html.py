"""The adjustment report as one self-contained HTML file (and optionally a PDF).

Shared by the CLI (``pglab report``), the main job on the embedded sample and the Blender
add-on.  The input is the project and the bundle result (:class:`engine.adjustment.bundle.BundleResult`
or its ``to_dict()`` / ``result.json``).  Contents (issue 8, "The report"):

* project summary — cameras, images, points by role, observations;
* adjustment summary — σ0 a posteriori (unit weight), redundancy r = n − u (+ datum defect),
  iterations and convergence reason, datum, self-calibrated parameters (the bundle block
  adjustment bookkeeping of seed 930-963, reduced normal equations seed 672-731);
* interior orientation with σ and the correlation matrix (|ρ| > 0.9 highlighted);
* exterior orientation per image: X0 [m], ω φ κ [deg], σ of X0 in mm and of the angles in
  arc-seconds (or mgon) — the units of the accuracy tables of seed 1093-1110 — and the RMS of
  the image residuals;
* control-point residuals (adjusted − given) and check-point errors (intersected − given)
  with RMSE X / Y / Z / 3D;
* data snooping: suspected blunders (Baarda's w-test) and removed observations;
* plots (:mod:`engine.report.plots`, embedded as base64 PNG): residual vectors per image,
  camera/point layout, point error ellipses, histogram of normalised residuals, IO
  correlation heatmap.  Without matplotlib the report is written all the same, without the
  figures: a note under the title says why and what to install, and each left-out figure
  leaves a one-line note in its section (:data:`NO_PLOTS_NOTE`);
* optional accuracy against a ground truth and caller-supplied ``extra_sections`` (dense
  cloud, mesh, orthophoto statistics of the pipeline).

Number formats are the text report's (:func:`engine.report.text.bundle_report_text`): σ0 with
:data:`FMT_SIGMA0`; coordinates in metres with 4 decimals; residuals, RMSE and σ of
positions in millimetres with :data:`FMT_MM`.  Every string that comes from the data (ids,
file names, warnings, titles) is escaped with :func:`html.escape`.
"""
from __future__ import annotations

import base64
import datetime
import html
import math
import os
from dataclasses import dataclass

import numpy as np

from ..adjustment.bundle import W_TEST_CRITICAL
from ..io.jsonio import dumps as json_text
from ..measurement.project_frame import has_scale
from .text import result_dict, table
from .plots import residual_rows

__all__ = ["write_html_report", "html_report", "write_pdf_report", "report_sections", "FMT_SIGMA0", "FMT_MM",
           "rmse_3d", "NO_PLOTS_NOTE"]

#: format of σ0 (the same as :func:`engine.report.text.bundle_report_text` and ``pglab adjust``)
FMT_SIGMA0 = ".4f"
#: format of lengths shown in millimetres (residuals, RMSE, σ of positions)
FMT_MM = ".3f"
#: format of coordinates in metres
FMT_M = ".4f"
#: |ρ| above which an IO correlation is highlighted (the bundle's warning threshold)
CORR_WARN = 0.9
#: the note of a report written without its figures ({reason}: the import error)
NO_PLOTS_NOTE = ("The figures of this report are left out: the plot library could not be loaded ({reason}). "
                 "The tables are complete. To get the figures, install matplotlib into the Python that writes "
                 "the report (pip install matplotlib; in Blender, install the Photogrammetry Lab package built "
                 "for your platform, which ships it).")
ARCSEC_PER_DEG = 3600.0
MGON_PER_DEG = 400.0 / 360.0 * 1000.0


# ----------------------------------------------------------------------------- building blocks
@dataclass
class Cell:
    """A table cell with an optional CSS class (``"hi"`` = highlighted)."""

    text: str
    cls: str | None = None

    def __str__(self):
        return self.text + (" *" if self.cls == "hi" else "")


def _fmt(v, spec):
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return format(v, spec) if math.isfinite(v) else str(v)
    return str(v)


def _mm(v):
    return "-" if v is None else _fmt(float(v) * 1000.0, FMT_MM)


def rmse_3d(rmse):
    """√(RMSE_X² + RMSE_Y² + RMSE_Z²) of a per-axis RMSE list (None axes skipped); None if empty."""
    if not rmse:
        return None
    vals = [float(x) for x in rmse if x is not None]
    return math.sqrt(sum(x * x for x in vals)) if vals else None


def _rmse(rows):
    A = np.array([[np.nan if x is None else float(x) for x in r] for r in rows], float).reshape(-1, 3)
    if len(A) == 0:
        return None
    with np.errstate(invalid="ignore"):
        out = np.sqrt(np.nanmean(A ** 2, axis=0))
    return [None if not np.isfinite(x) else float(x) for x in out]


def _norm3(a, b, c):
    vals = [x for x in (a, b, c) if x is not None]
    return math.sqrt(sum(x * x for x in vals)) if vals else None


class _Fig:
    """A figure block: ``make()`` returns a matplotlib Figure (drawn lazily)."""

    def __init__(self, title, make, caption=""):
        self.title, self.make, self.caption = title, make, caption


def _tbl(headers, rows, caption=None, max_rows=None, note_more="rows"):
    more = 0
    if max_rows is not None and len(rows) > max_rows:
        more = len(rows) - max_rows
        rows = rows[:max_rows]
    return ("table", list(headers), rows, caption, f"… {more} more {note_more} in the JSON result" if more else None)


# ----------------------------------------------------------------------------- sections
#: what the report says of a block without a known scale (no control, no GNSS, no scale bar)
UNSCALED_NOTE = ("unscaled: the block has no control point, GNSS position or scale bar, so its scale is "
                 "arbitrary; every length, coordinate and σ in metres below is in the block's own unit")


def _scale_text(project) -> str:
    if project is None:
        return "-"
    if not has_scale(project):
        return "unscaled (free network without control, GNSS or scale bars)"
    return "known (control, GNSS positions or scale bars)"


def report_sections(project, result, *, truth=None, extra_sections=None, angle_std_unit="arcsec",
                    max_rows=500, w_critical=W_TEST_CRITICAL, plots=True, max_residual_images=24):
    """The report as a list of sections ``{"id", "title", "blocks"}``.

    Blocks: ``("kv", [(key, value)])``, ``("table", headers, rows, caption, note)``,
    ``("warn", [text])``, ``("p", text)``, ``("html", raw)``, ``("png", bytes, caption)``
    and :class:`_Fig` figures.  Used by :func:`html_report` and :func:`write_pdf_report`.
    """
    from . import plots as rp

    d = result_dict(result)
    if angle_std_unit not in ("arcsec", "mgon"):
        raise ValueError("angle_std_unit must be 'arcsec' or 'mgon'")
    S = []

    def sec(sid, stitle, blocks):
        S.append({"id": sid, "title": stitle, "blocks": blocks})

    # ---- project
    blocks = []
    if project is not None:
        s = project.summary()
        n_adj = len(d.get("images") or {})
        kv = [("project folder", project.path or "-"), ("cameras", s["cameras"]),
              ("images (adjusted / in the project)", f"{n_adj} / {s['images']}"),
              ("points: control / check / tie", f"{s['control']} / {s['check']} / {s['tie']}"),
              ("image observations (points measured in photos)", s["observations"]),
              ("distances (scale bars)", s["distances"])]
        blocks.append(("kv", kv))
        rows = []
        for cid, c in project.cameras.items():
            rc = (d.get("cameras") or {}).get(cid) or {}  # adjusted IO of the result first
            f, cx, cy = (float(rc.get(k, getattr(c, k))) for k in ("f", "cx", "cy"))
            rows.append([cid, c.width, c.height, _fmt(f, ".3f"), _fmt(cx, ".3f"), _fmt(cy, ".3f"),
                         _fmt(c.pixel_size_mm, ".5g") if c.pixel_size_mm else "-",
                         _fmt(f * c.pixel_size_mm, ".3f") if c.pixel_size_mm else "-"])
        blocks.append(_tbl(["camera", "width [px]", "height [px]", "f [px]", "cx [px]", "cy [px]", "pixel [mm]",
                            "f [mm]"], rows, "Cameras (values after the adjustment)"))
    else:
        blocks.append(("p", "No project given: the report shows the adjustment result only."))
    sec("project", "Project", blocks)

    # ---- adjustment summary
    cams = d.get("cameras") or {}
    selfcal = [f"{cid}: {', '.join(c.get('estimated') or [])}" for cid, c in cams.items() if c.get("estimated")]
    s0 = d.get("sigma0")
    kv = [("σ0 a posteriori (unit weight)", _fmt(s0, FMT_SIGMA0)),
          ("redundancy r", d.get("redundancy")),
          ("observations n / unknowns u", f"{d.get('n_observations')} / {d.get('n_unknowns')}"),
          ("iterations", d.get("iterations")),
          ("converged", f"{_fmt(d.get('converged'), '')} ({d.get('reason', '-')})"),
          ("datum", d.get("datum")),
          ("scale", _scale_text(project)),
          ("self-calibrated parameters", "; ".join(selfcal) if selfcal else "none (interior orientation held)"),
          ("cost ½ vᵀPv initial / final", f"{_fmt(d.get('initial_cost'), '.6g')} / {_fmt(d.get('final_cost'), '.6g')}"),
          ("computing time [s]", _fmt(d.get("seconds"), ".2f")),
          ("suspected blunders (|w| > %g)" % w_critical, len(d.get("blunders") or [])),
          ("observations removed by data snooping", len(d.get("removed") or []))]
    blocks = [("kv", kv)]
    warn = ([UNSCALED_NOTE] if project is not None and not has_scale(project) else []) + list(d.get("warnings") or [])
    if warn:
        blocks.append(("warn", warn))
    pw = d.get("parameter_warnings") or []  # structured (engine.adjustment.bundle.diagnostics)
    if pw:
        blocks.append(_tbl(["warning", "parameters", "values", "σ", "ρ"],
                           [[w["kind"], ", ".join(w["parameters"]), ", ".join(_fmt(v, ".4g") for v in w["values"]),
                             ", ".join(_fmt(v, ".4g") for v in w["sigmas"]), _fmt(w.get("correlation"), "+.3f")]
                            for w in pw], "Warnings on the calibration parameters (|ρ| > 0.95; |value| < σ)"))
    sec("adjustment", "Adjustment", blocks)

    # ---- interior orientation
    blocks = []
    rows = []
    for cid, c in cams.items():
        std = c.get("std") or {}
        est = c.get("estimated") or []
        for name in ("f", "cx", "cy", "k1", "k2", "k3", "p1", "p2", "b1", "b2"):
            if name in c and (name in est or c[name] != 0.0):
                rows.append([cid, name, _fmt(c[name], ".6g"), _fmt(std.get(name), ".4g"),
                             "estimated" if name in est else "fixed"])
    blocks.append(_tbl(["camera", "parameter", "value", "std", ""], rows,
                       "f, cx, cy, b1, b2 in pixels; k1 k2 k3 p1 p2 on normalised coordinates (docs/conventions.md)"))
    corr = d.get("io_correlation") or {}
    for cid, cc in corr.items():
        names = list(cc.get("params") or [])
        M = np.asarray(cc.get("matrix") or [], float).reshape(len(names), len(names))
        crow = []
        for i, ni in enumerate(names):
            r = [ni]
            for j in range(len(names)):
                t = _fmt(M[i, j], "+.3f") if i != j else "1"
                r.append(Cell(t, "hi") if (i != j and abs(M[i, j]) > CORR_WARN) else t)
            crow.append(r)
        blocks.append(_tbl(["ρ"] + names, crow, f"Correlations of the self-calibrated parameters of camera {cid} "
                                                 f"(highlighted: |ρ| > {CORR_WARN:g})"))
    if plots and corr:
        blocks.append(_Fig("IO correlations", lambda: rp.io_correlation_figure(d, threshold=CORR_WARN),
                           f"Correlation matrix of the self-calibrated parameters; framed: |ρ| > {CORR_WARN:g}."))
    hw = [w for w in d.get("warnings") or [] if "correlation" in w]
    if hw:
        blocks.append(("warn", hw))
    sec("interior", "Interior orientation", blocks)

    # ---- exterior orientation
    ang_k, ang_u, ang_f = ((ARCSEC_PER_DEG, "″", ".1f") if angle_std_unit == "arcsec" else (MGON_PER_DEG, " mgon", ".2f"))
    rows = []
    rms = d.get("image_rms") or {}
    for iid, e in (d.get("images") or {}).items():
        def sa(k):
            v = e.get(k)
            return "-" if v is None else _fmt(v * ang_k, ang_f)
        r_ = rms.get(iid) or {}
        rows.append([iid, _fmt(e["X0"], FMT_M), _fmt(e["Y0"], FMT_M), _fmt(e["Z0"], FMT_M),
                     _fmt(e["omega_deg"], ".5f"), _fmt(e["phi_deg"], ".5f"), _fmt(e["kappa_deg"], ".5f"),
                     _mm(e.get("sX0")), _mm(e.get("sY0")), _mm(e.get("sZ0")),
                     sa("somega_deg"), sa("sphi_deg"), sa("skappa_deg"), _fmt(r_.get("rms_px"), ".3f"),
                     _fmt(r_.get("n"), "")])
    blocks = [_tbl(["image", "X0 [m]", "Y0 [m]", "Z0 [m]", "ω [°]", "φ [°]", "κ [°]", "σX0 [mm]", "σY0 [mm]",
                    "σZ0 [mm]", f"σω [{ang_u.strip()}]", f"σφ [{ang_u.strip()}]", f"σκ [{ang_u.strip()}]",
                    "RMS v [px]", "points"], rows,
                   "ω-φ-κ: R = Rx(ω)·Ry(φ)·Rz(κ) = world_from_photo; RMS of the image residuals √(mean(vx²+vy²))",
                   max_rows, "images")]
    sec("exterior", "Exterior orientation", blocks)

    # ---- image residuals
    blocks = []
    res = d.get("residuals") or []
    if res:
        vv = np.array([[r["vx"], r["vy"]] for r in res], float)
        kv = [("image observations in the adjustment", len(res)),
              ("RMS vx / vy [px]", f"{_fmt(float(np.sqrt(np.mean(vv[:, 0] ** 2))), '.3f')} / "
                                   f"{_fmt(float(np.sqrt(np.mean(vv[:, 1] ** 2))), '.3f')}"),
              ("largest |v| [px]", _fmt(float(np.max(np.hypot(vv[:, 0], vv[:, 1]))), ".3f"))]
        blocks.append(("kv", kv))
        if plots and project is not None:
            joined = residual_rows(project, d)
            have = [i for i in (d.get("images") or {}) if any(r["image"] == i and o is not None for r, o in joined)]
            if have:
                if len(have) > max_residual_images:  # the worst images first
                    have = sorted(have, key=lambda i: -((rms.get(i) or {}).get("rms_px") or 0.0))[:max_residual_images]
                    blocks.append(("p", f"Residual vectors of the {max_residual_images} images with the largest RMS."))
                for k in range(0, len(have), 12):
                    chunk = have[k:k + 12]
                    blocks.append(_Fig(f"Residual vectors {k // 12 + 1}",
                                       (lambda c=chunk: rp.residual_vectors_figure(project, d, c, w_critical=w_critical)),
                                       "Residuals v = computed − observed at the measured points, over the image "
                                       "frame (pixel frame, v down), exaggerated by the stated factor."))
        if plots:
            blocks.append(_Fig("Normalised residuals", lambda: rp.normalized_residuals_figure(
                project, d, w_critical=w_critical),
                "Histogram of the normalised residuals with the standard normal density."))
        big = sorted(res, key=lambda r: -math.hypot(r["vx"], r["vy"]))[:20]
        rows = [[r["image"], r["point"], _fmt(r["vx"], ".3f"), _fmt(r["vy"], ".3f"),
                 _fmt(math.hypot(r["vx"], r["vy"]), ".3f"), _fmt(r.get("wx"), ".2f"), _fmt(r.get("wy"), ".2f")]
                for r in big]
        blocks.append(_tbl(["image", "point", "vx [px]", "vy [px]", "|v| [px]", "wx", "wy"], rows,
                           "The 20 largest image residuals"))
    else:
        blocks.append(("p", "The result has no image residuals."))
    sec("residuals", "Image residuals", blocks)

    # ---- control and check points
    pts = d.get("points") or {}
    ctrl = d.get("control") or {}
    ctrl_res = ctrl.get("residuals") if isinstance(ctrl, dict) else ctrl
    ctrl_rmse = ctrl.get("rmse") if isinstance(ctrl, dict) else d.get("control_rmse")
    blocks = []
    if ctrl_res:
        rows = []
        for c in ctrl_res:
            p = pts.get(c["point"], {})
            rows.append([c["point"], _mm(c.get("vX")), _mm(c.get("vY")), _mm(c.get("vZ")),
                         _mm(_norm3(c.get("vX"), c.get("vY"), c.get("vZ"))), _mm(p.get("sX")), _mm(p.get("sY")),
                         _mm(p.get("sZ")), "fixed" if c.get("fixed") else "weighted"])
        if ctrl_rmse:
            rows.append([Cell("RMSE", "b"), *[Cell(_mm(x), "b") for x in ctrl_rmse], Cell(_mm(rmse_3d(ctrl_rmse)), "b"),
                         "", "", "", f"{sum(1 for c in ctrl_res if not c.get('fixed'))} weighted"])
        blocks.append(_tbl(["point", "vX [mm]", "vY [mm]", "vZ [mm]", "|v| [mm]", "σX [mm]", "σY [mm]", "σZ [mm]", ""],
                           rows, "Control points: adjusted − given (RMSE over the weighted points)", max_rows + 1,
                           "points"))
        blocks.append(("kv", [("control RMSE X / Y / Z / 3D [mm]", _rmse_line(ctrl_rmse))]))
    else:
        blocks.append(("p", "No control point in the adjustment."))
    sec("control", "Control points", blocks)

    chk = d.get("check") or {}
    chk_res = chk.get("residuals") if isinstance(chk, dict) else chk
    chk_rmse = chk.get("rmse") if isinstance(chk, dict) else d.get("check_rmse")
    blocks = []
    if chk_res:
        rows = [[c["point"], c.get("rays"), _mm(c.get("dX")), _mm(c.get("dY")), _mm(c.get("dZ")),
                 _mm(_norm3(c.get("dX"), c.get("dY"), c.get("dZ")))] for c in chk_res]
        if chk_rmse:
            rows.append([Cell("RMSE", "b"), "", *[Cell(_mm(x), "b") for x in chk_rmse], Cell(_mm(rmse_3d(chk_rmse)), "b")])
        blocks.append(_tbl(["point", "rays", "dX [mm]", "dY [mm]", "dZ [mm]", "|d| [mm]"], rows,
                           "Check points (not in the adjustment): intersected with the adjusted orientation − given",
                           max_rows + 1, "points"))
        blocks.append(("kv", [("check RMSE X / Y / Z / 3D [mm]", _rmse_line(chk_rmse))]))
    else:
        blocks.append(("p", "No check point was intersected."))
    sec("check", "Check points", blocks)

    # ---- data snooping
    blocks = []
    bl = d.get("blunders") or []
    rm = d.get("removed") or []
    snooped = any("wx" in r for r in res)
    if not snooped and not rm:
        blocks.append(("p", "Data snooping was not run (pglab adjust/report --snoop)."))
    else:
        blocks.append(("p", f"Baarda's w-test: w = v / σ_v of each image coordinate (a priori σ0 = 1); critical "
                            f"value {w_critical:g} (α0 = 0.1 %, two-sided)."))
        rows = [[b["image"], b["point"], Cell(_fmt(b["w"], "+.2f"), "hi"), _fmt(b.get("line"), "")]
                for b in bl]
        blocks.append(_tbl(["image", "point", "w", "line"], rows,
                           f"Suspected blunders: {len(bl)}" if bl else "Suspected blunders: none", max_rows,
                           "observations"))
        if rm:
            rows = [[b["image"], b["point"], _fmt(b["w"], "+.2f"), _fmt(b.get("line"), "")] for b in rm]
            blocks.append(_tbl(["image", "point", "w", "line"], rows,
                               f"Observations removed one by one (worst |w| first): {len(rm)}"))
    sec("snooping", "Data snooping", blocks)

    # ---- object points
    blocks = []
    if plots and (d.get("images") or pts):
        blocks.append(_Fig("Layout", lambda: rp.layout_figure(project, d),
                           "Projection centres (black, with viewing directions) and points by role."))
    ids_c, X_c, _ = rp.point_covariances(d)
    if plots and len(ids_c):
        blocks.append(_Fig("Error ellipses", lambda: rp.error_ellipses_figure(d, project=project),
                           "Standard (1σ) error ellipses of the adjusted points, exaggerated (factor in the legend)."))
    if pts:
        by_role = {}
        for pid, p in pts.items():
            by_role.setdefault(p.get("role", "tie"), []).append(p)
        rows = []
        for role, lst in by_role.items():
            S3 = np.array([[p.get("sX", np.nan), p.get("sY", np.nan), p.get("sZ", np.nan)] for p in lst], float)
            ok = np.all(np.isfinite(S3), axis=1)
            rows.append([role, len(lst), int(ok.sum()),
                         *[_mm(float(np.sqrt(np.mean(S3[ok, a] ** 2)))) if ok.any() else "-" for a in range(3)],
                         *[_mm(float(np.max(S3[ok, a]))) if ok.any() else "-" for a in range(3)]])
        blocks.append(_tbl(["role", "points", "with σ", "RMS σX [mm]", "RMS σY [mm]", "RMS σZ [mm]", "max σX [mm]",
                            "max σY [mm]", "max σZ [mm]"], rows, "Precision of the adjusted points"))
        order = {"control": 0, "check": 1, "tie": 2}
        items = sorted(pts.items(), key=lambda kv_: order.get(kv_[1].get("role", "tie"), 3))
        rows = [[pid, p.get("role", "tie"), _fmt(p["X"], FMT_M), _fmt(p["Y"], FMT_M), _fmt(p["Z"], FMT_M),
                 _mm(p.get("sX")), _mm(p.get("sY")), _mm(p.get("sZ")), "fixed" if p.get("fixed") else ""]
                for pid, p in items]
        blocks.append(_tbl(["point", "role", "X [m]", "Y [m]", "Z [m]", "σX [mm]", "σY [mm]", "σZ [mm]", ""], rows,
                           "Adjusted object points", max_rows, "points"))
    sec("points", "Object points", blocks)

    # ---- truth
    if truth:
        sec("truth", "Accuracy against the truth", _truth_blocks(d, truth, max_rows))

    # ---- extra sections of the caller
    for k, item in enumerate(extra_sections or []):
        t, content = item
        sec(f"extra{k + 1}", str(t), _extra_blocks(content))
    return S


def _rmse_line(rmse):
    if not rmse:
        return "-"
    return " / ".join(_mm(x) for x in list(rmse) + [rmse_3d(rmse)])


def _truth_blocks(d, truth, max_rows):
    from ..geometry.rotation import matrix_from_opk, rotvec_from_matrix

    blocks = []
    timg = truth.get("images") or {}
    rows, dpos, dang = [], [], []
    for iid, e in (d.get("images") or {}).items():
        t = timg.get(iid)
        if not t or t.get("X0") is None:
            continue
        dx = np.array([e["X0"], e["Y0"], e["Z0"]], float) - np.asarray(t["X0"], float)
        ang = None
        opk_t = np.radians(t["opk_deg"]) if t.get("opk_deg") is not None else (
            np.asarray(t["opk"], float) if t.get("opk") is not None else None)
        if opk_t is not None:
            Ra = matrix_from_opk(*np.radians([e["omega_deg"], e["phi_deg"], e["kappa_deg"]]))
            ang = float(np.degrees(np.linalg.norm(rotvec_from_matrix(Ra.T @ matrix_from_opk(*opk_t))))) * ARCSEC_PER_DEG
            dang.append(ang)
        dpos.append(dx)
        rows.append([iid, _mm(dx[0]), _mm(dx[1]), _mm(dx[2]), _mm(float(np.linalg.norm(dx))), _fmt(ang, ".1f")])
    if rows:
        P = np.array(dpos)
        r = np.sqrt(np.mean(P ** 2, axis=0))
        rows.append([Cell("RMSE", "b"), *[Cell(_mm(x), "b") for x in r], Cell(_mm(float(np.linalg.norm(r))), "b"),
                     Cell(_fmt(float(np.sqrt(np.mean(np.square(dang)))), ".1f"), "b") if dang else "-"])
        blocks.append(_tbl(["image", "dX0 [mm]", "dY0 [mm]", "dZ0 [mm]", "|d| [mm]", "attitude error [″]"], rows,
                           "Projection centres and attitudes: adjusted − truth", max_rows + 1, "images"))
    tpts = truth.get("points") or {}
    pts = d.get("points") or {}
    chk = d.get("check") or {}
    chk_res = {c["point"]: c for c in ((chk.get("residuals") if isinstance(chk, dict) else chk) or [])}
    rows, diffs = [], {}
    for pid, t in tpts.items():
        XYZ = t.get("XYZ") if isinstance(t, dict) else t
        if XYZ is None:
            continue
        if pid in pts:
            p = pts[pid]
            est, role, how = [p["X"], p["Y"], p["Z"]], p.get("role", "tie"), "adjusted"
        elif pid in chk_res:
            c = chk_res[pid]
            est, role, how = [c["X"], c["Y"], c["Z"]], "check", "intersected"
        else:
            continue
        dx = np.asarray(est, float) - np.asarray(XYZ, float)
        diffs.setdefault(role, []).append(dx)
        rows.append([pid, role, how, _mm(dx[0]), _mm(dx[1]), _mm(dx[2]), _mm(float(np.linalg.norm(dx)))])
    if rows:
        blocks.append(_tbl(["point", "role", "", "dX [mm]", "dY [mm]", "dZ [mm]", "|d| [mm]"], rows,
                           "Object points: estimated − truth", max_rows, "points"))
        rr = []
        for role, lst in diffs.items():
            r = np.sqrt(np.mean(np.array(lst) ** 2, axis=0))
            rr.append([role, len(lst), *[_mm(x) for x in r], _mm(float(np.linalg.norm(r)))])
        blocks.append(_tbl(["role", "points", "RMSE X [mm]", "RMSE Y [mm]", "RMSE Z [mm]", "RMSE 3D [mm]"], rr,
                           "RMSE against the truth by role"))
    if not blocks:
        blocks.append(("p", "The truth has no image or point matching the result."))
    return blocks


def _extra_blocks(content):
    if isinstance(content, str):
        return [("html", content)]
    if isinstance(content, (bytes, bytearray)):
        return [("png", bytes(content), "")]
    if isinstance(content, dict) and "headers" in content and "rows" in content:
        rows = [[_fmt(v, ".6g") for v in r] for r in content["rows"]]
        return [_tbl([str(h) for h in content["headers"]], rows, content.get("caption"))]
    if isinstance(content, dict):
        return [("kv", [(str(k), _kv_value(v)) for k, v in content.items()])]
    if isinstance(content, (list, tuple)) and all(isinstance(r, dict) for r in content):
        keys = list(dict.fromkeys(k for r in content for k in r))
        return [_tbl([str(k) for k in keys], [[_kv_value(r.get(k)) for k in keys] for r in content])]
    raise TypeError(f"extra section content must be HTML text, PNG bytes, a dict or a list of dicts, "
                    f"got {type(content).__name__}")


def _kv_value(v):
    if isinstance(v, (dict, list, tuple)):
        return json_text(v)
    return _fmt(v, ".6g")


# ----------------------------------------------------------------------------- HTML
_CSS = """
body{font-family:-apple-system,"Segoe UI",Helvetica,Arial,sans-serif;margin:24px auto;max-width:1280px;
color:#222;font-size:14px;line-height:1.4}
h1{font-size:22px;margin-bottom:4px}h2{font-size:18px;border-bottom:2px solid #3a6aa8;padding-bottom:3px;
margin-top:32px}
.meta{color:#666;font-size:12px}nav a{margin-right:12px}
table{border-collapse:collapse;margin:8px 0 14px 0;font-size:12.5px}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:right;white-space:nowrap}
th{background:#eef2f8}td:first-child,th:first-child{text-align:left}
table.kv td{text-align:left}table.kv td:first-child{background:#f6f6f6;font-weight:600}
caption{caption-side:top;text-align:left;font-weight:600;padding:4px 0;color:#333}
td.hi{background:#ffd4cc;font-weight:700;color:#a00}td.b{font-weight:700;background:#f3f3f3}
.warn{background:#fff6db;border-left:4px solid #e0a800;padding:6px 10px;margin:8px 0}
figure{margin:10px 0 18px 0}figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:12px;color:#555}.note{font-size:12px;color:#666}
.scroll{overflow-x:auto}
"""


def _e(s) -> str:
    return html.escape(str(s), quote=True)


def _html_table(headers, rows, caption, note, cls=None):
    cls_attr = f' class="{_e(cls)}"' if cls else ""
    out = [f'<div class="scroll"><table{cls_attr}>']
    if caption:
        out.append(f"<caption>{_e(caption)}</caption>")
    if headers:
        out.append("<thead><tr>" + "".join(f"<th>{_e(h)}</th>" for h in headers) + "</tr></thead>")
    out.append("<tbody>")
    for r in rows:
        cells = []
        for c in r:
            if isinstance(c, Cell):
                cells.append(f'<td class="{_e(c.cls)}">{_e(c.text)}</td>' if c.cls else f"<td>{_e(c.text)}</td>")
            else:
                cells.append(f"<td>{_e(c)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table></div>")
    if note:
        out.append(f'<p class="note">{_e(note)}</p>')
    return "".join(out)


def _png_tag(png: bytes, alt: str, caption: str = "") -> str:
    b64 = base64.b64encode(png).decode("ascii")
    cap = f"<figcaption>{_e(caption)}</figcaption>" if caption else ""
    return f'<figure><img alt="{_e(alt)}" src="data:image/png;base64,{b64}">{cap}</figure>'


def html_report(project, result, *, title=None, extra_sections=None, truth=None, **kw) -> str:
    """The report as an HTML document (str); keyword options as :func:`report_sections`.

    Without matplotlib the figures are left out and a note says so (:data:`NO_PLOTS_NOTE`)."""
    from .plots import figure_png, plot_library_missing

    d = result_dict(result)
    sections = report_sections(project, d, truth=truth, extra_sections=extra_sections, **kw)
    has_figs = any(isinstance(b, _Fig) for s in sections for b in s["blocks"])
    missing = plot_library_missing() if has_figs else None
    if title is None:
        name = os.path.basename(os.path.normpath(project.path)) if project is not None and project.path else ""
        title = f"Bundle adjustment report{' — ' + name if name else ''}"
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           '<meta name="viewport" content="width=device-width, initial-scale=1">',
           f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>",
           f"<h1>{_e(title)}</h1>",
           f'<p class="meta">Photogrammetry Lab · generated {_e(now)} · σ0 = {_e(_fmt(d.get("sigma0"), FMT_SIGMA0))} · '
           f'redundancy {_e(d.get("redundancy"))}</p>',
           "<nav>" + "".join(f'<a href="#{_e(s["id"])}">{_e(s["title"])}</a>' for s in sections) + "</nav>"]
    if missing:
        out.append(f'<div class="warn" id="no-plots">{_e(NO_PLOTS_NOTE.format(reason=missing))}</div>')
    for s in sections:
        out.append(f'<section id="{_e(s["id"])}"><h2>{_e(s["title"])}</h2>')
        for b in s["blocks"]:
            if isinstance(b, _Fig) and missing:
                out.append(f'<p class="note">Figure “{_e(b.title)}” left out (no plot library, see the note '
                           f'at the top).</p>')
                continue
            if isinstance(b, _Fig):
                fig = b.make()
                out.append(_png_tag(figure_png(fig), b.title, b.caption))
                continue
            kind = b[0]
            if kind == "kv":
                out.append(_html_table(None, [[k, v] for k, v in b[1]], None, None, "kv"))
            elif kind == "table":
                out.append(_html_table(b[1], b[2], b[3], b[4]))
            elif kind == "warn":
                out.append("".join(f'<div class="warn">warning: {_e(w)}</div>' for w in b[1]))
            elif kind == "p":
                out.append(f"<p>{_e(b[1])}</p>")
            elif kind == "html":
                out.append(b[1])  # caller-supplied HTML (trusted, not escaped)
            elif kind == "png":
                out.append(_png_tag(b[1], s["title"], b[2]))
        out.append("</section>")
    out.append("</body></html>\n")
    return "\n".join(out)


def write_html_report(path, project, result, *, title=None, extra_sections=None, truth=None, **kw) -> str:
    """Write the self-contained HTML report (inline CSS, plots as base64 PNG) atomically.

    Parameters
    ----------
    path : str
        Output ``.html`` file.
    project : engine.project.Project or None
        The adjusted project (image sizes and measured image coordinates for the residual
        plots, counts for the summary).
    result : engine.adjustment.bundle.BundleResult or dict
        The bundle result or its ``to_dict()`` (a ``pglab adjust --json`` file, loaded).
    title : str, optional
    extra_sections : list of (title, content), optional
        ``content`` is trusted HTML (str), PNG bytes, a ``{"headers", "rows"[, "caption"]}``
        table, a key → value dict, or a list of dicts (one row each); values are escaped.
    truth : dict, optional
        Ground truth as ``blend_samples/*/truth.json``: ``images: {id: {X0, opk_deg}}``,
        ``points: {id: {XYZ}}`` → an "Accuracy against the truth" section.
    **kw
        ``angle_std_unit`` ("arcsec" | "mgon"), ``max_rows``, ``w_critical``, ``plots``,
        ``max_residual_images`` (see :func:`report_sections`).

    Returns
    -------
    str
        The path written.
    """
    from ..io.atomic import write_files_atomically

    text = html_report(project, result, title=title, extra_sections=extra_sections, truth=truth, **kw)
    write_files_atomically({os.fspath(path): text})
    return os.fspath(path)


# ----------------------------------------------------------------------------- PDF
def _html_to_text(s):
    from html.parser import HTMLParser

    class P(HTMLParser):
        def __init__(self):
            super().__init__()
            self.out = []

        def handle_data(self, data):
            self.out.append(data)

        def handle_starttag(self, tag, attrs):
            if tag in ("br", "p", "tr", "div", "li", "h1", "h2", "h3", "table"):
                self.out.append("\n")

        def handle_endtag(self, tag):
            if tag in ("td", "th"):
                self.out.append("  ")

    p = P()
    p.feed(s)
    return "\n".join(x.rstrip() for x in "".join(p.out).splitlines() if x.strip())


def write_pdf_report(path, project, result, *, title=None, extra_sections=None, truth=None, **kw) -> str:
    """The same report as a PDF (A4 pages of monospaced tables + the figures, vector), written
    with matplotlib's PdfPages to a temporary file renamed into place.  Returns the path.

    Raises :class:`engine.errors.InputError` (field ``pdf``, with what to install) when
    matplotlib cannot be imported; nothing is written then."""
    import secrets

    from .plots import _figure, plot_library_missing

    missing = plot_library_missing()
    if missing:
        from ..errors import InputError
        raise InputError(os.fspath(path), None, "pdf", f"the PDF report is drawn with matplotlib, which cannot be "
                         f"loaded ({missing}): install matplotlib (pip install matplotlib), or write the HTML "
                         f"report only, which works without it (its figures are left out)")
    from matplotlib.backends.backend_pdf import PdfPages

    d = result_dict(result)
    sections = report_sections(project, d, truth=truth, extra_sections=extra_sections, **kw)
    if title is None:
        title = "Bundle adjustment report"
    lines_per_page, width = 100, 150
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    tmp = os.path.join(folder, f".{os.path.basename(path)}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with PdfPages(tmp) as pdf:
            buf = [title, "=" * len(title), f"sigma0 = {_fmt(d.get('sigma0'), FMT_SIGMA0)}", ""]

            def flush():
                buf[:] = [ln if len(ln) <= width else ln[:width - 1] + "…" for ln in buf]
                while buf:
                    page, rest = buf[:lines_per_page], buf[lines_per_page:]
                    fig = _figure((8.27, 11.69))
                    fig.text(0.04, 0.975, "\n".join(page), family="monospace", fontsize=5.6, va="top", ha="left")
                    pdf.savefig(fig)
                    buf[:] = rest

            for s in sections:
                buf.extend(["", s["title"], "-" * len(s["title"])])
                for b in s["blocks"]:
                    if isinstance(b, _Fig):
                        flush()
                        pdf.savefig(b.make())
                        continue
                    kind = b[0]
                    if kind == "kv":
                        w = max(len(str(k)) for k, _ in b[1]) if b[1] else 0
                        buf.extend(f"  {str(k).ljust(w)}  {v}" for k, v in b[1])
                    elif kind == "table":
                        if b[3]:
                            buf.append(str(b[3]))
                        rows = [[str(c) for c in r] for r in b[2]]
                        buf.extend(table(rows, b[1]).splitlines())
                        if b[4]:
                            buf.append(b[4])
                    elif kind == "warn":
                        buf.extend(f"  warning: {w}" for w in b[1])
                    elif kind == "p":
                        buf.append(str(b[1]))
                    elif kind == "html":
                        buf.extend(_html_to_text(b[1]).splitlines())
                    elif kind == "png":
                        flush()
                        from io import BytesIO

                        from matplotlib.image import imread

                        img = imread(BytesIO(b[1]), format="png")
                        fig = _figure((8.27, 11.69 * 0.5))
                        ax = fig.add_axes([0.02, 0.02, 0.96, 0.9])
                        ax.imshow(img)
                        ax.set_axis_off()
                        ax.set_title(s["title"], fontsize=9)
                        pdf.savefig(fig)
                buf.append("")
            flush()
            info = pdf.infodict()
            info["Title"] = title
            info["Creator"] = "Photogrammetry Lab"
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path
