"""Camera calibration from chessboard images (Zhang-style planar target, solved by our bundle).

Pipeline
--------
1. :func:`find_chessboard_corners`: ``cv2.findChessboardCorners`` + ``cv2.cornerSubPix``; the
   corners are returned in **our** pixel convention (centre of the top-left pixel at
   ``(0.5, 0.5)``, docs/conventions.md), i.e. OpenCV's coordinates + 0.5.
2. Initial interior orientation: ``cx, cy`` = image centre and ``f`` from Zhang's closed form
   with a known principal point and square pixels (two equations per board homography,
   least squares for ``1/f²``); fallback ``max(W, H)``.
3. An engine :class:`~engine.project.Project`: one camera, the board corners as *fixed* control
   points in the board frame (``Z = 0``, ids ``r{row}c{col}``, X along the columns, Y along
   the rows, in units of ``square_size``), one image per view, initial EO per view from
   :func:`engine.orientation.resection.resection` (planar control → homography initial values) on the
   photo coordinates of the initial camera.
4. :func:`engine.adjustment.bundle.bundle_adjust` with self-calibration (datum = the fixed board).

With ``f, cx, cy, k1, k2, p1, p2, b1`` estimated this is the same model and the same
objective as ``cv2.calibrateCamera(..., flags=cv2.CALIB_FIX_K3)`` (``fx = f + b1``,
``fy = f``, ``cx_ours = cx_cv + 0.5``).

OpenCV is used only for the corner detection (it is imported lazily there).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .bundle import BundleOptions, bundle_adjust
from ..geometry.camera import Camera
from ..errors import DegenerateGeometryError, InputError, TooFewPointsError
from ..geometry import guards
from ..project import Image, ObjectPoint, Observation, Project
from ..orientation.resection import resection

__all__ = ["find_chessboard_corners", "calibrate_chessboard", "CalibrationResult",
           "board_points", "zhang_focal"]

DEFAULT_SELF_CALIBRATE = ("f", "cx", "cy", "k1", "k2", "p1", "p2", "b1")


def _load_gray(image):
    import cv2

    if isinstance(image, np.ndarray):
        a = image
        if a.ndim == 3:
            a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
        if a.dtype != np.uint8:
            a = np.clip(a, 0, 255).astype(np.uint8)
        return a
    a = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE)
    if a is None:
        raise FileNotFoundError(f"cannot read image {image!r}")
    return a


def find_chessboard_corners(image, pattern=(9, 6), subpix_window: int = 11):
    """Inner chessboard corners of one image, ``(cols·rows, 2)`` in our pixel convention, or None.

    ``image`` is a path or a greyscale / BGR array; ``pattern = (cols, rows)`` inner corners.
    The order is OpenCV's: row by row, ``cols`` corners per row (index ``r·cols + c``).
    """
    import cv2

    g = _load_gray(image)
    ok, corners = cv2.findChessboardCorners(
        g, tuple(int(p) for p in pattern),
        flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok or corners is None:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    corners = cv2.cornerSubPix(g, corners, (subpix_window, subpix_window), (-1, -1), crit)
    return corners.reshape(-1, 2).astype(float) + 0.5


def board_points(pattern, square_size: float = 1.0):
    """Ids ``r{row}c{col}`` and board-frame coordinates ``(N, 3)`` (Z = 0) in OpenCV's order."""
    cols, rows = int(pattern[0]), int(pattern[1])
    ids, XYZ = [], []
    for r in range(rows):
        for c in range(cols):
            ids.append(f"r{r}c{c}")
            XYZ.append((c * square_size, r * square_size, 0.0))
    return ids, np.array(XYZ, float)


def _homography(src, dst):
    """Normalised DLT homography ``dst ~ H·src`` for (N, 2) arrays."""
    def norm(p):
        m = p.mean(axis=0)
        s = math.sqrt(2) / max(np.mean(np.linalg.norm(p - m, axis=1)), 1e-300)
        return np.array([[s, 0, -s * m[0]], [0, s, -s * m[1]], [0, 0, 1.0]])

    Ts, Td = norm(src), norm(dst)
    a = (np.c_[src, np.ones(len(src))] @ Ts.T)
    b = (np.c_[dst, np.ones(len(dst))] @ Td.T)
    A = []
    for (x, y, _), (u, v, _) in zip(a, b):
        A.append([-x, -y, -1, 0, 0, 0, u * x, u * y, u])
        A.append([0, 0, 0, -x, -y, -1, v * x, v * y, v])
    A = np.array(A)
    if not np.all(np.isfinite(A)):
        return np.full((3, 3), np.nan)  # the caller checks (zhang_focal: undetermined)
    H = np.linalg.svd(A)[2][-1].reshape(3, 3)
    H = np.linalg.inv(Td) @ H @ Ts
    with np.errstate(divide="ignore", invalid="ignore"):
        return H / H[2, 2]


def zhang_focal(board_xy_list, uv_list, cx, cy):
    """Closed-form f (px) from plane homographies with known principal point and square pixels.

    For ``H = K [r1 r2 t]`` with ``K = diag(f, f, 1)`` after moving the principal point to the
    origin: ``h1ᵀω h2 = 0`` and ``h1ᵀω h1 = h2ᵀω h2`` with ``ω = diag(1/f², 1/f², 1)``, two
    linear equations in ``1/f²`` per view (Zhang 2000).  Returns None when undetermined.
    """
    A, b = [], []
    for XY, uv in zip(board_xy_list, uv_list):
        if not (np.all(np.isfinite(XY)) and np.all(np.isfinite(uv))):
            return None
        H = _homography(np.asarray(XY, float), np.asarray(uv, float) - [cx, cy])
        if not np.all(np.isfinite(H)):
            return None
        h1, h2 = H[:, 0], H[:, 1]
        A.append(h1[0] * h2[0] + h1[1] * h2[1]); b.append(-h1[2] * h2[2])
        A.append(h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2); b.append(-(h1[2] ** 2 - h2[2] ** 2))
    A, b = np.array(A), np.array(b)
    den = float(A @ A)
    if den <= 0:
        return None
    w = float(A @ b) / den  # 1/f²
    if not np.isfinite(w) or w <= 0:
        return None
    return 1.0 / math.sqrt(w)


@dataclass
class CalibrationResult:
    """Chessboard calibration: the adjusted camera and its precision.

    ``camera`` is the adjusted :class:`Camera`; ``std`` the standard deviations of the
    estimated parameters (px or dimensionless), ``fx = f + b1``, ``fy = f`` (OpenCV's K);
    ``rms_px`` the RMS reprojection error over all corners (√ mean (vx² + vy²)),
    ``image_rms`` per view; ``views_used`` / ``views_rejected`` (no corners found or the
    resection failed, with the reason); ``bundle`` the full :class:`BundleResult`.
    """

    camera: Camera
    std: dict
    fx: float
    fy: float
    std_fx: float | None
    std_fy: float | None
    rms_px: float
    image_rms: dict
    sigma0: float | None
    views_used: list
    views_rejected: list
    n_corners: int
    pattern: tuple
    square_size: float
    initial_f: float
    corners: dict = field(default_factory=dict)  # view id → (N, 2) detected corners (our px)
    bundle: object = None
    correlation: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "camera": self.camera.to_dict(), "std": dict(self.std),
            "fx": self.fx, "fy": self.fy, "std_fx": self.std_fx, "std_fy": self.std_fy,
            "cx": self.camera.cx, "cy": self.camera.cy,
            "rms_px": self.rms_px, "image_rms": dict(self.image_rms), "sigma0": self.sigma0,
            "views_used": list(self.views_used), "views_rejected": list(self.views_rejected),
            "n_corners": self.n_corners, "pattern": list(self.pattern), "square_size": self.square_size,
            "initial_f": self.initial_f, "correlation": self.correlation,
            "warnings": list(self.bundle.warnings) if self.bundle is not None else [],
        }


def _view_id(img, k):
    if isinstance(img, (str, bytes)) or hasattr(img, "__fspath__"):
        import os

        return os.path.splitext(os.path.basename(os.fspath(img)))[0]
    return f"view{k:02d}"


def calibrate_chessboard(images, pattern, square_size: float = 1.0,
                         self_calibrate=DEFAULT_SELF_CALIBRATE, progress=None,
                         image_size=None, sigma_px: float = 0.5, ids=None) -> CalibrationResult:
    """Calibrate one camera from chessboard views.

    Parameters
    ----------
    images : sequence of image paths / arrays, **or** of ``(N, 2)`` corner arrays already in
        our pixel convention (then ``image_size = (W, H)`` is required; None entries count as
        rejected views).  Useful for synthetic tests and for re-using detections.
    pattern : ``(cols, rows)`` inner corners.
    square_size : board square size (object unit; the result's EO is in this unit).
    self_calibrate : IO parameters to estimate (names of :data:`engine.geometry.camera.IO_PARAMS`).
    progress : optional ``callable(fraction, message) -> bool`` (False cancels), passed to the
        bundle adjustment.
    sigma_px : a priori σ of a corner (px); σ0 then reads against it.
    """
    images = list(images)
    cols, rows = int(pattern[0]), int(pattern[1])
    n_pts = cols * rows
    pids, XYZ = board_points(pattern, square_size)
    corners, rejected = {}, []
    W = H = None
    if image_size is not None:
        W, H = int(image_size[0]), int(image_size[1])
    for k, img in enumerate(images):
        vid = ids[k] if ids is not None else _view_id(img, k)
        if img is None:
            rejected.append({"view": vid, "reason": "no corners"})
            continue
        arr = np.asarray(img) if isinstance(img, np.ndarray) else None
        if arr is not None and arr.ndim == 2 and arr.shape == (n_pts, 2) and arr.dtype.kind == "f":
            uv = arr.astype(float)
        else:
            g = _load_gray(img)
            if W is None:
                H, W = g.shape[:2]
            uv = find_chessboard_corners(g, pattern)
            if progress is not None and progress(0.2 * (k + 1) / len(images), f"corners {vid}") is False:
                from ..errors import Cancelled

                raise Cancelled("calibration cancelled")
        if uv is None or len(uv) != n_pts:
            rejected.append({"view": vid, "reason": "no corners"})
            continue
        if not np.all(np.isfinite(uv)) or (W is not None and np.any(np.abs(uv - [W / 2.0, H / 2.0]) > 1.5 * max(W, H))):
            rejected.append({"view": vid, "reason": "corners not finite or far outside the frame"})
            continue
        corners[vid] = uv
    if W is None:
        raise InputError("<input>", None, "image_size", "required when corners are given instead of images")
    if not (W > 0 and H > 0):
        raise InputError("<input>", None, "image_size", f"must be positive, got {W} × {H}")
    guards.check_sigma([sigma_px], "chessboard corner", ["sigma_px"])
    if len(corners) < 3:
        raise TooFewPointsError(f"chessboard calibration needs ≥ 3 views with corners, got {len(corners)}")
    cx0, cy0 = W / 2.0, H / 2.0
    f0 = zhang_focal([XYZ[:, :2]] * len(corners), list(corners.values()), cx0, cy0)
    if f0 is None or not (0.05 * max(W, H) < f0 < 50 * max(W, H)):
        f0 = float(max(W, H))
    cam = Camera("cam", W, H, f0, cx0, cy0)
    proj = Project()
    proj.cameras["cam"] = cam
    for pid, X in zip(pids, XYZ):
        proj.points[pid] = ObjectPoint(pid, X.copy(), sigma=np.zeros(3), role="control")
    used = []
    for vid, uv in corners.items():
        try:
            rs = resection(cam.pixel_to_photo_corrected(uv), XYZ, cam.f, sigma=sigma_px)
        except (DegenerateGeometryError, TooFewPointsError, Exception) as e:  # noqa: BLE001
            rejected.append({"view": vid, "reason": f"resection failed: {e}"})
            continue
        proj.images[vid] = Image(vid, "cam", file=vid, X0=rs.X0, opk=rs.opk)
        for pid, p in zip(pids, uv):
            proj.observations.append(Observation(vid, pid, p.copy(), sigma=np.array([sigma_px, sigma_px])))
        used.append(vid)
    if len(used) < 3:
        raise TooFewPointsError(f"only {len(used)} view(s) could be oriented")
    opts = BundleOptions(self_calibrate=tuple(self_calibrate), datum="control", image_sigma_px=sigma_px,
                         progress=progress)
    res = bundle_adjust(proj, opts)
    c = res.cameras["cam"]
    adj = proj.cameras["cam"]
    adj = Camera("cam", W, H, *[c[n] for n in ("f", "cx", "cy", "k1", "k2", "k3", "p1", "p2", "b1", "b2")])
    std = dict(c.get("std", {}))
    corr = res.io_correlation.get("cam", {})
    std_fx = None
    if "f" in std:
        if "b1" in std and corr:
            i, j = corr["params"].index("f"), corr["params"].index("b1")
            rho = corr["matrix"][i][j]
            std_fx = math.sqrt(max(std["f"] ** 2 + std["b1"] ** 2 + 2 * rho * std["f"] * std["b1"], 0.0))
        else:
            std_fx = std["f"]
    v = np.array([[r["vx"], r["vy"]] for r in res.residuals])
    rms = float(np.sqrt(np.mean(np.sum(v ** 2, axis=1)))) if len(v) else float("nan")
    return CalibrationResult(
        camera=adj, std=std, fx=adj.f + adj.b1, fy=adj.f, std_fx=std_fx, std_fy=std.get("f"),
        rms_px=rms, image_rms={k: v["rms_px"] for k, v in res.image_rms.items()}, sigma0=res.sigma0,
        views_used=used, views_rejected=rejected, n_corners=len(v), pattern=(cols, rows),
        square_size=float(square_size), initial_f=float(f0), corners=corners, bundle=res, correlation=corr)
