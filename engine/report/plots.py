"""Figures of the adjustment report (matplotlib, Agg), shared by the HTML and PDF reports.

Every ``*_png`` function returns the PNG bytes of one figure; the matching ``*_figure``
function returns the :class:`matplotlib.figure.Figure` (the PDF report saves those as
vectors).  matplotlib is imported inside the functions only, and figures are drawn with the
object-oriented API on an explicit Agg canvas (``FigureCanvasAgg``): pyplot and its global
state are never touched, so the functions are safe in Blender and in worker threads.

Figure sizes are fixed (inches at :data:`DPI`), independent of the data:

* :func:`residual_vectors_png` — image residuals ``v = computed − observed`` as scaled
  arrows over the image frame, one panel per image (pixel frame, v down).
* :func:`layout_png` — projection centres with viewing directions and points by role, in
  top (X-Y), front (X-Z) and side (Y-Z) views.
* :func:`error_ellipses_png` — standard error ellipses of the adjusted points from their
  covariances, exaggerated, in the view plane of the points (top view for aerial blocks).
* :func:`normalized_residuals_png` — histogram of Baarda's normalised residuals ``w`` (data
  snooping, seed 930-963 bundle statistics) with the N(0, 1) density and the critical value.
* :func:`io_correlation_png` — heatmap of the correlation matrix of the self-calibrated
  interior-orientation parameters (|ρ| > 0.9 framed).

Without matplotlib (a Blender whose extension was installed without its wheels, a bare
Python) :func:`plot_library_missing` gives the reason and the HTML report is written without
figures, with a note saying so (:func:`engine.report.html.html_report`).

Inputs are an :class:`engine.project.Project` (for the image sizes, the measured pixel
coordinates and their σ) and a bundle result, either :class:`engine.adjustment.bundle.BundleResult` or
its ``to_dict()`` (a ``result.json`` of ``pglab adjust --json``).
"""
from __future__ import annotations

import io
import math

import numpy as np

from ..adjustment.bundle import W_TEST_CRITICAL
from .text import result_dict

__all__ = ["DPI", "residual_vectors_png", "residual_vectors_figure", "layout_png", "layout_figure",
           "error_ellipses_png", "error_ellipses_figure", "normalized_residuals_png", "normalized_residuals_figure",
           "io_correlation_png", "io_correlation_figure", "figure_png", "nice_number", "ROLE_STYLE",
           "plot_library_missing"]

#: resolution of the PNG figures [dots per inch]
DPI = 90
#: marker, colour and label of the point roles in every plot
ROLE_STYLE = {"tie": ("o", "#8c8c8c", "tie"), "control": ("^", "#d62728", "control"),
              "check": ("s", "#1f77b4", "check")}
#: largest number of points drawn in the layout / ellipse plots (a fixed random subset beyond)
MAX_PLOT_POINTS = 20000


# ----------------------------------------------------------------------------- helpers
def plot_library_missing() -> str | None:
    """None when the figures can be drawn (matplotlib and its Agg canvas import), else why not.

    Returns
    -------
    str or None
        The import error's message, e.g. ``"No module named 'matplotlib'"`` (also when
        matplotlib is there but one of its own dependencies, kiwisolver, Pillow …, is not).
    """
    import importlib

    try:
        for name in ("matplotlib.figure", "matplotlib.backends.backend_agg"):
            importlib.import_module(name)
    except ImportError as e:
        return str(e) or type(e).__name__
    return None


def _figure(size):
    from matplotlib.figure import Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    # whole pixels at DPI (matplotlib truncates size·dpi: 5.4 in · 90 would give 485 px)
    w, h = ((round(x * DPI) + 1e-3) / DPI for x in size)
    fig = Figure(figsize=(w, h), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def figure_png(fig) -> bytes:
    """PNG bytes of a figure (Agg canvas, fixed :data:`DPI`)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def nice_number(x: float) -> float:
    """The 1-2-5 number closest below-or-at ``x`` (for scale bars): 0.37 → 0.2, 7 → 5."""
    if not (x > 0 and math.isfinite(x)):
        return 1.0
    e = 10.0 ** math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * e <= x * (1 + 1e-9):
            return m * e
    return e


def _obs_lookup(project):
    """(image, point) → list of observations (in file order; duplicates kept)."""
    out = {}
    if project is None:
        return out
    for o in project.observations:
        out.setdefault((o.image, o.point), []).append(o)
    return out


def residual_rows(project, d):
    """Residual rows of the result joined with the measured observation.

    Returns a list of ``(row, observation or None)``; duplicated (image, point) pairs are
    matched in file order.
    """
    lookup = _obs_lookup(project)
    used = {}
    out = []
    for row in d.get("residuals") or []:
        key = (row["image"], row["point"])
        lst = lookup.get(key, [])
        n = used.get(key, 0)
        used[key] = n + 1
        out.append((row, lst[n] if n < len(lst) else (lst[-1] if lst else None)))
    return out


def _origin_and_extent(P):
    P = np.asarray(P, float).reshape(-1, 3)
    P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) == 0:
        return np.zeros(3), 1.0
    ext = float(np.max(P.max(axis=0) - P.min(axis=0)))
    ext = ext if ext > 0 else 1.0
    step = 10.0 ** math.floor(math.log10(ext))
    c = 0.5 * (P.min(axis=0) + P.max(axis=0))
    return np.round(c / step) * step, ext


def _axis_label(name, o):
    if o == 0:
        return f"{name} [m]"
    return f"{name} − {o:.10g} [m]"


def _points_by_role(project, d):
    """Object points of the result (adjusted) plus intersected check points: role → (N, 3)."""
    out = {"tie": [], "control": [], "check": []}
    ids = {"tie": [], "control": [], "check": []}
    for pid, p in (d.get("points") or {}).items():
        r = p.get("role", "tie")
        out.setdefault(r, []).append([p["X"], p["Y"], p["Z"]])
        ids.setdefault(r, []).append(pid)
    chk = d.get("check") or {}
    rows = chk.get("residuals") if isinstance(chk, dict) else chk
    seen = set()
    for c in rows or []:
        out["check"].append([c["X"], c["Y"], c["Z"]])
        ids["check"].append(c["point"])
        seen.add(c["point"])
    if project is not None:  # check points that could not be intersected: surveyed values
        for pid, p in project.points.items():
            if p.role == "check" and pid not in seen and pid not in (d.get("points") or {}) and p.XYZ is not None \
                    and np.all(np.isfinite(p.XYZ)):
                out["check"].append(list(p.XYZ))
                ids["check"].append(pid)
    return {k: np.array(v, float).reshape(-1, 3) for k, v in out.items()}, ids


def _subsample(P, n=MAX_PLOT_POINTS):
    if len(P) <= n:
        return P
    rng = np.random.default_rng(0)
    return P[np.sort(rng.choice(len(P), n, replace=False))]


def _camera_centres(d):
    ids, C, D = [], [], []
    from ..geometry.rotation import matrix_from_opk

    for iid, e in (d.get("images") or {}).items():
        ids.append(iid)
        C.append([e["X0"], e["Y0"], e["Z0"]])
        R = matrix_from_opk(*np.radians([e["omega_deg"], e["phi_deg"], e["kappa_deg"]]))
        D.append(R @ np.array([0.0, 0.0, -1.0]))  # the camera looks along −z of the photo frame
    return ids, np.array(C, float).reshape(-1, 3), np.array(D, float).reshape(-1, 3)


# ----------------------------------------------------------------------------- residual vectors
def residual_vectors_figure(project, result, image_ids=None, *, ncols=4, w_critical=W_TEST_CRITICAL):
    """Residual vectors of up to ``3 · ncols`` images (panels of 3 in × 2.6 in).

    Arrows start at the measured point and show ``v = computed − observed`` multiplied by one
    common scale, chosen so that the 95th percentile of |v| is 6 % of the largest image side;
    the key arrow gives the scale in pixels.  Observations with |w| > ``w_critical`` are red.
    """
    d = result_dict(result)
    rows = residual_rows(project, d)
    by_img = {}
    for row, o in rows:
        if o is None:
            continue
        by_img.setdefault(row["image"], []).append((row, o))
    if image_ids is None:
        image_ids = [i for i in (d.get("images") or {}) if i in by_img]
    image_ids = [i for i in image_ids if i in by_img][:3 * ncols]
    if not image_ids:
        raise ValueError("no image residuals with measured coordinates to plot")
    allv = np.array([math.hypot(r["vx"], r["vy"]) for i in image_ids for r, _ in by_img[i]])
    sizes = []
    for iid in image_ids:
        cam = project.camera_of(iid) if iid in project.images and project.images[iid].camera in project.cameras else None
        if cam is not None:
            sizes.append((cam.width, cam.height))
        else:
            uv = np.array([o.uv for _, o in by_img[iid]])
            sizes.append((float(uv[:, 0].max()) * 1.05, float(uv[:, 1].max()) * 1.05))
    side = max(max(s) for s in sizes)
    p95 = float(np.percentile(allv, 95)) if len(allv) else 1.0
    p95 = p95 if p95 > 0 else 1.0
    scale = 0.06 * side / p95  # pixels of drawing per pixel of residual
    ref = nice_number(p95)
    n = len(image_ids)
    nc = min(ncols, n)
    nr = int(math.ceil(n / nc))
    fig = _figure((3.0 * nc + 0.4, 2.6 * nr + 0.6))
    rms = d.get("image_rms") or {}
    for k, (iid, (W, H)) in enumerate(zip(image_ids, sizes)):
        ax = fig.add_subplot(nr, nc, k + 1)
        pts = by_img[iid]
        uv = np.array([o.uv for _, o in pts], float)
        v = np.array([[r["vx"], r["vy"]] for r, _ in pts], float)
        w = np.array([max(abs(r.get("wx", 0.0)), abs(r.get("wy", 0.0))) for r, _ in pts])
        bad = w > w_critical
        ax.plot([0, W, W, 0, 0], [0, 0, H, H, 0], color="0.4", lw=0.8)
        ax.plot(uv[:, 0], uv[:, 1], ".", color="0.3", ms=2)
        q = None
        for sel, col in ((~bad, "#1f4e9c"), (bad, "#d62728")):
            if np.any(sel):
                qq = ax.quiver(uv[sel, 0], uv[sel, 1], v[sel, 0], v[sel, 1], color=col, angles="xy",
                               scale_units="xy", scale=1.0 / scale, width=0.006, headwidth=3, headlength=4)
                q = q or qq
        if k == 0 and q is not None:
            ax.quiverkey(q, 0.80, 1.10, ref, f"{ref:g} px", labelpos="E", coordinates="axes",
                         fontproperties={"size": 7})
        ax.set_xlim(-0.03 * W, 1.03 * W)
        ax.set_ylim(1.03 * H, -0.03 * H)  # pixel frame: v down
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
        r_ = rms.get(iid, {}).get("rms_px")
        ax.set_title(f"{iid}  rms {r_:.3f} px  n {len(pts)}" if r_ is not None else iid, fontsize=7)
    fig.suptitle(f"Image residuals v = computed − observed (arrows × {scale:.3g}; red: |w| > {w_critical:g})",
                 fontsize=9)
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.06, top=1 - 0.55 / fig.get_figheight(), wspace=0.25,
                        hspace=0.38)
    return fig


def residual_vectors_png(project, result, image_ids=None, *, ncols=4, w_critical=W_TEST_CRITICAL) -> bytes:
    """PNG of :func:`residual_vectors_figure`."""
    return figure_png(residual_vectors_figure(project, result, image_ids, ncols=ncols, w_critical=w_critical))


# ----------------------------------------------------------------------------- layout
_VIEWS = {"top": (0, 1), "front": (0, 2), "side": (1, 2)}
_AXN = "XYZ"


def layout_figure(project, result):
    """Top (X-Y), front (X-Z) and side (Y-Z) views of the projection centres (with their
    viewing directions, 8 % of the block extent long) and the object points by role
    (12 in × 4.4 in)."""
    d = result_dict(result)
    pts, _ = _points_by_role(project, d)
    ids, C, D = _camera_centres(d)
    allp = np.vstack([C] + [p for p in pts.values()])
    if len(allp) == 0:
        raise ValueError("nothing to plot: no cameras and no points")
    o, ext = _origin_and_extent(allp)
    L = 0.08 * ext
    fig = _figure((12.0, 4.4))
    for k, (name, (a, b)) in enumerate(_VIEWS.items()):
        ax = fig.add_subplot(1, 3, k + 1)
        for role in ("tie", "check", "control"):
            P = _subsample(pts.get(role, np.zeros((0, 3))))
            if len(P):
                m, col, lab = ROLE_STYLE[role]
                ax.scatter(P[:, a] - o[a], P[:, b] - o[b], s=3 if role == "tie" else 22, marker=m, c=col,
                           label=f"{lab} ({len(pts[role])})", linewidths=0, zorder=2 if role == "tie" else 3)
        if len(C):
            ax.scatter(C[:, a] - o[a], C[:, b] - o[b], s=16, c="k", marker="o", label=f"cameras ({len(C)})", zorder=4)
            seg = np.stack([C, C + L * D], axis=1)
            for s_ in seg:
                ax.plot(s_[:, a] - o[a], s_[:, b] - o[b], color="k", lw=0.8, zorder=4)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(_axis_label(_AXN[a], o[a]), fontsize=8)
        ax.set_ylabel(_axis_label(_AXN[b], o[b]), fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_title(f"{name} view ({_AXN[a]}-{_AXN[b]})", fontsize=9)
        ax.grid(True, lw=0.3, alpha=0.5)
        if k == 0:
            ax.legend(fontsize=7, loc="best", markerscale=1.0)
    fig.suptitle("Camera and point layout (lines: viewing directions)", fontsize=10)
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.13, top=0.86, wspace=0.35)
    return fig


def layout_png(project, result) -> bytes:
    """PNG of :func:`layout_figure`."""
    return figure_png(layout_figure(project, result))


# ----------------------------------------------------------------------------- error ellipses
def point_covariances(d, axes=(0, 1)):
    """Ids, coordinates ``(N, 3)`` and 2×2 covariances ``(N, 2, 2)`` [m²] of the points with a
    precision, in the plane of ``axes``.  A point's ``"cov"`` (3×3) is used when the result
    has it; otherwise the σ per axis (no correlation)."""
    ids, X, Cs = [], [], []
    a, b = axes
    for pid, p in (d.get("points") or {}).items():
        if "cov" in p and p["cov"] is not None:
            C3 = np.asarray(p["cov"], float).reshape(3, 3)
        elif all(k in p for k in ("sX", "sY", "sZ")):
            C3 = np.diag(np.array([p["sX"], p["sY"], p["sZ"]], float) ** 2)
        else:
            continue
        if not np.all(np.isfinite(C3)):
            continue
        ids.append(pid)
        X.append([p["X"], p["Y"], p["Z"]])
        Cs.append(C3[np.ix_([a, b], [a, b])])
    return ids, np.array(X, float).reshape(-1, 3), np.array(Cs, float).reshape(-1, 2, 2)


def ellipse_axes(C2):
    """Semi-axes (major, minor) and angle of the major axis [deg, CCW from the first axis] of
    standard (1σ) error ellipses from 2×2 covariances ``(N, 2, 2)``."""
    C2 = np.asarray(C2, float).reshape(-1, 2, 2)
    sxx, syy, sxy = C2[:, 0, 0], C2[:, 1, 1], C2[:, 0, 1]
    mean = 0.5 * (sxx + syy)
    rad = np.sqrt(np.maximum((0.5 * (sxx - syy)) ** 2 + sxy ** 2, 0.0))
    a = np.sqrt(np.maximum(mean + rad, 0.0))
    b = np.sqrt(np.maximum(mean - rad, 0.0))
    ang = np.degrees(0.5 * np.arctan2(2 * sxy, sxx - syy))
    return a, b, ang


def _auto_view(P):
    if len(P) < 2:
        return "top"
    span = np.ptp(P, axis=0)
    thin = int(np.argmin(span))
    return {2: "top", 1: "front", 0: "side"}[thin]


def error_ellipses_figure(result, *, view="auto", project=None):
    """Standard error ellipses of the adjusted points (8 in × 6.4 in).

    ``view``: ``"top"`` (X-Y), ``"front"`` (X-Z), ``"side"`` (Y-Z) or ``"auto"`` (the plane
    across the smallest extent of the points: top for aerial blocks, front for a façade in the
    XZ plane).  The ellipses are exaggerated by one 1-2-5 factor so that the 95th percentile
    of the semi-major axes is ~3 % of the extent; the legend gives the factor and a reference
    ellipse.  Fixed points have no ellipse.
    """
    d = result_dict(result)
    _, X_all, _ = point_covariances(d)
    if len(X_all) == 0:
        raise ValueError("no point precision in the result (compute_covariance off, or all points fixed)")
    if view == "auto":
        view = _auto_view(X_all)
    if view not in _VIEWS:
        raise ValueError(f"unknown view '{view}' (expected auto, top, front or side)")
    a_, b_ = _VIEWS[view]
    ids, X, C2 = point_covariances(d, (a_, b_))
    roles = [d["points"][i].get("role", "tie") for i in ids]
    o, ext = _origin_and_extent(X)
    ext2 = float(max(np.ptp(X[:, a_]), np.ptp(X[:, b_]), 1e-9))
    A, B, ang = ellipse_axes(C2)
    p95 = float(np.percentile(A, 95)) if len(A) else 0.0
    k = nice_number(0.03 * ext2 / p95) if p95 > 0 else 1.0
    sel = np.arange(len(ids))
    if len(sel) > MAX_PLOT_POINTS:
        sel = np.sort(np.random.default_rng(0).choice(len(sel), MAX_PLOT_POINTS, replace=False))
    from matplotlib.collections import EllipseCollection

    fig = _figure((8.0, 6.4))
    ax = fig.add_subplot(1, 1, 1)
    xy = np.column_stack([X[sel, a_] - o[a_], X[sel, b_] - o[b_]])
    rl = np.array(roles)[sel]
    for role in ("tie", "check", "control"):
        m = rl == role
        if not np.any(m):
            continue
        _, col, lab = ROLE_STYLE[role]
        ec = EllipseCollection(2 * k * A[sel][m], 2 * k * B[sel][m], ang[sel][m], units="xy", offsets=xy[m],
                               offset_transform=ax.transData, facecolors="none", edgecolors=col, linewidths=0.8)
        ax.add_collection(ec)
        ax.plot(xy[m, 0], xy[m, 1], ".", color=col, ms=2, label=f"{lab} ({int(m.sum())})")
    # reference ellipse (circle) in the lower-left corner
    ref = nice_number(p95) if p95 > 0 else 0.001
    lo = xy.min(axis=0)
    hi = xy.max(axis=0)
    pad = 0.08 * ext2
    cref = np.array([lo[0] - pad * 0.2, lo[1] - pad * 0.9])
    ax.add_collection(EllipseCollection([2 * k * ref], [2 * k * ref], [0.0], units="xy", offsets=cref[None],
                                        offset_transform=ax.transData, facecolors="none", edgecolors="k",
                                        linewidths=1.0))
    ax.annotate(f"σ = {ref * 1000:g} mm", cref + [k * ref * 1.3, 0], fontsize=8, va="center")
    ax.set_xlim(lo[0] - pad - k * p95, hi[0] + pad + k * p95)
    ax.set_ylim(lo[1] - 1.6 * pad - k * ref, hi[1] + pad + k * p95)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(_axis_label(_AXN[a_], o[a_]), fontsize=8)
    ax.set_ylabel(_axis_label(_AXN[b_], o[b_]), fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=8, loc="upper right", title=f"ellipses × {k:g}", title_fontsize=8)
    ax.set_title(f"Standard error ellipses of the points, {view} view ({_AXN[a_]}-{_AXN[b_]}); "
                 f"median semi-major axis {np.median(A) * 1000:.3g} mm", fontsize=9)
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.09, top=0.93)
    return fig


def error_ellipses_png(result, *, view="auto", project=None) -> bytes:
    """PNG of :func:`error_ellipses_figure`."""
    return figure_png(error_ellipses_figure(result, view=view, project=project))


# ----------------------------------------------------------------------------- histogram
def normalized_residuals(project, result, image_sigma_px=1.0):
    """Normalised residuals (all x and y components) and whether they are Baarda's ``w``.

    With data snooping the result has ``wx, wy`` (``v / σ_v``, N(0, 1) without blunders);
    otherwise ``v / σ_obs`` (σ of the measurement; its spread is σ0·√(r/n), below 1).
    """
    d = result_dict(result)
    res = d.get("residuals") or []
    if res and all("wx" in r for r in res):
        return np.array([[r["wx"], r["wy"]] for r in res], float).ravel(), True
    out = []
    for row, o in residual_rows(project, d):
        s = o.sigma if (o is not None and o.sigma is not None) else (image_sigma_px, image_sigma_px)
        out.append([row["vx"] / s[0], row["vy"] / s[1]])
    return np.array(out, float).ravel(), False


def normalized_residuals_figure(project, result, *, w_critical=W_TEST_CRITICAL, image_sigma_px=1.0):
    """Histogram of the normalised residuals with the N(0, 1) density (8 in × 4.5 in)."""
    w, is_w = normalized_residuals(project, result, image_sigma_px)
    w = w[np.isfinite(w)]
    if len(w) == 0:
        raise ValueError("no residuals to plot")
    lim = max(5.0, min(float(np.max(np.abs(w))), 10.0))
    nb = int(np.clip(np.sqrt(len(w)) * 1.5, 20, 80))
    fig = _figure((8.0, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    clipped = np.clip(w, -lim, lim)
    ax.hist(clipped, bins=nb, range=(-lim, lim), density=True, color="#7fa7d9", edgecolor="#3a6aa8", lw=0.4,
            label=f"{'w (data snooping)' if is_w else 'v / σ'}  n = {len(w)}")
    x = np.linspace(-lim, lim, 400)
    ax.plot(x, np.exp(-0.5 * x ** 2) / math.sqrt(2 * math.pi), "k-", lw=1.2, label="N(0, 1)")
    n_out = int(np.sum(np.abs(w) > w_critical))
    if is_w:
        for s in (-1, 1):
            ax.axvline(s * w_critical, color="#d62728", ls="--", lw=1)
        ax.plot([], [], color="#d62728", ls="--", label=f"|w| = {w_critical:g}: {n_out} beyond")
    ax.set_xlim(-lim, lim)
    ax.set_xlabel("normalised residual (values beyond the axis are shown in the edge bins)", fontsize=8)
    ax.set_ylabel("density", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=8)
    ax.set_title(f"Normalised image residuals: mean {np.mean(w):+.3f}, std {np.std(w):.3f}", fontsize=9)
    fig.subplots_adjust(left=0.09, right=0.98, bottom=0.13, top=0.91)
    return fig


def normalized_residuals_png(project, result, *, w_critical=W_TEST_CRITICAL, image_sigma_px=1.0) -> bytes:
    """PNG of :func:`normalized_residuals_figure`."""
    return figure_png(normalized_residuals_figure(project, result, w_critical=w_critical,
                                                  image_sigma_px=image_sigma_px))


# ----------------------------------------------------------------------------- IO correlations
def io_correlation_figure(result, *, threshold=0.9, max_cameras=4):
    """Heatmaps of the IO correlation matrices of up to ``max_cameras`` cameras (panels of
    4.6 in × 4.2 in), values printed, |ρ| > ``threshold`` framed in black."""
    d = result_dict(result)
    corr = d.get("io_correlation") or {}
    cams = [c for c in corr if corr[c].get("params")][:max_cameras]
    if not cams:
        raise ValueError("no interior-orientation correlations (no self-calibration)")
    from matplotlib.patches import Rectangle

    fig = _figure((4.6 * len(cams) + 0.8, 4.2))
    im = None
    for k, cid in enumerate(cams):
        names = list(corr[cid]["params"])
        M = np.asarray(corr[cid]["matrix"], float)
        ax = fig.add_subplot(1, len(cams), k + 1)
        im = ax.imshow(M, vmin=-1, vmax=1, cmap="RdBu_r")
        n = len(names)
        fs = 8 if n <= 6 else 6
        for i in range(n):
            for j in range(n):
                ax.text(j, i, f"{M[i, j]:.2f}", ha="center", va="center", fontsize=fs,
                        color="w" if abs(M[i, j]) > 0.6 else "k")
                if i != j and abs(M[i, j]) > threshold:
                    ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="k", lw=2))
        ax.set_xticks(range(n), names, fontsize=8)
        ax.set_yticks(range(n), names, fontsize=8)
        ax.set_title(f"camera {cid}", fontsize=9)
    fig.colorbar(im, ax=fig.axes, shrink=0.8, label="correlation ρ")
    fig.suptitle(f"Correlations of the self-calibrated parameters (framed: |ρ| > {threshold:g})", fontsize=10)
    return fig


def io_correlation_png(result, *, threshold=0.9, max_cameras=4) -> bytes:
    """PNG of :func:`io_correlation_figure`."""
    return figure_png(io_correlation_figure(result, threshold=threshold, max_cameras=max_cameras))
