"""COLMAP text models (``cameras.txt``, ``images.txt``, ``points3D.txt``): read and write.

COLMAP conventions
------------------
* ``images.txt``: per image two lines, ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` and
  ``POINTS2D[] as (X, Y, POINT3D_ID)``.  ``(q, t)`` is **cam_from_world** (``x_cam = R_cw X +
  t``) in COLMAP's camera frame: x right, y down, z forward (looking along +z).
  A 2D point with ``POINT3D_ID = -1`` is a feature without a 3D point.
* ``points3D.txt``: ``POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, POINT2D_IDX)``.
* ``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``.
* Pixels: origin at the top-left *corner*, centre of the top-left pixel ``(0.5, 0.5)`` — the
  same as ours, so 2D coordinates and principal points copy unchanged.
* ``#`` comment lines and blank lines are skipped, except that the line after an image
  line is always its POINTS2D line (empty for an image without 2D points), as in COLMAP.
* ``rigs.txt`` / ``frames.txt`` (COLMAP ≥ 3.12) are ignored: ``images.txt`` holds each image's
  full cam_from_world pose.

Mapping to the engine
---------------------
* Our photo frame is COLMAP's camera frame with y and z reversed: ``photo_from_cam = F =
  diag(1, −1, −1)``.  Hence ``world_from_photo R = (F R_cw)ᵀ = R_cwᵀ F`` and
  ``X0 = −R_cwᵀ t``; writing inverts this (``R_cw = F Rᵀ``, ``t = −R_cw X0``).
* Our distortion model (Brown, OpenCV convention, normalised coordinates y down, then
  ``u = cx + (f + b1) x_d + b2 y_d``, ``v = cy + f y_d``) *is* COLMAP's ``OPENCV`` with
  ``fx = f + b1``, ``fy = f``.  Camera models read:

  ==================  =================================  ===============================
  COLMAP model        parameters                         engine Camera
  ==================  =================================  ===============================
  SIMPLE_PINHOLE      f, cx, cy                          f, cx, cy
  PINHOLE             fx, fy, cx, cy                     f = fy, b1 = fx − fy
  SIMPLE_RADIAL       f, cx, cy, k                       k1 = k
  RADIAL              f, cx, cy, k1, k2                  k1, k2
  OPENCV              fx, fy, cx, cy, k1, k2, p1, p2     f = fy, b1 = fx − fy, k1 k2 p1 p2
  FULL_OPENCV         … p1, p2, k3, k4, k5, k6           as OPENCV + k3, only if k4..k6 = 0
  ==================  =================================  ===============================

  Other models (fisheye, FOV, thin prism, …) raise :class:`~engine.errors.InputError`.
  The writer picks the simplest of these models that holds the camera exactly; ``b2``
  (shear) has no COLMAP equivalent.  ``b1 = fx − fy`` is exact in floating point (Sterbenz),
  and ``f + b1`` reproduces ``fx`` bit for bit, so projections are unchanged.
* Ids: an image's id and ``file`` are its COLMAP ``NAME``; cameras and points get the COLMAP
  ids as text (``"1"``, ``"2"``, …).  Every 3D point becomes a tie point with its XYZ; its
  observations are the 2D points that refer to it.
"""
from __future__ import annotations

import os

import numpy as np

from ..geometry.camera import Camera
from ..errors import InputError
from ..project import Image, ObjectPoint, Observation, Project
from ..geometry.rotation import matrix_from_quaternion, opk_from_matrix, quaternion_from_matrix
from . import limits
from .bal import _atomic_write, _float_problem, _fmt, _is_float_token, _is_int_token, _read_text

__all__ = ["read_colmap_text", "write_colmap_text", "COLMAP_MODELS"]

CAMERAS, IMAGES, POINTS3D = "cameras.txt", "images.txt", "points3D.txt"

#: Readable COLMAP camera models and their parameter names.
COLMAP_MODELS = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
    "FULL_OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
}
_OTHER_MODELS = ("SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "OPENCV_FISHEYE", "FOV",
                 "THIN_PRISM_FISHEYE", "RAD_TAN_THIN_PRISM_FISHEYE", "SIMPLE_DIVISION", "DIVISION",
                 "SIMPLE_FISHEYE", "FISHEYE", "EUCM", "EQUIRECTANGULAR")
_F = np.diag([1.0, -1.0, -1.0])  # photo_from_cam (COLMAP camera frame → our photo frame)


# =============================================================================== helpers
def _records(text: str):
    """``(line number, tokens)`` of every non-blank, non-comment line."""
    for n, raw in enumerate(text.split("\n"), start=1):
        s = raw.strip()
        if s and not s.startswith("#"):
            yield n, s.split()


def _num(file, line, field, tok, bound: float | None = None) -> float:
    """Finite number of a token, ``|value| ≤ bound`` when given."""
    if not _is_float_token(tok):
        raise InputError(file, line, field, _float_problem(tok))
    v = float(tok)
    if bound is not None and not abs(v) <= bound:
        raise InputError(file, line, field, f"{tok} is outside the accepted range ±{bound:g}")
    return v


def _int(file, line, field, tok, minimum=0) -> int:
    if not _is_int_token(tok) or int(tok) < minimum:
        raise InputError(file, line, field, f"'{tok}' is not an integer ≥ {minimum}")
    if int(tok) >= 2 ** 63:
        raise InputError(file, line, field, f"'{tok}' is too large")
    return int(tok)


def _camera_from_colmap(file, line, cid, model, W, H, params) -> Camera:
    names = COLMAP_MODELS[model]
    p = dict(zip(names, params))
    kw = {}
    if "f" in p:
        f, b1 = p["f"], 0.0
        focal = ("f",)
    else:
        f, b1 = p["fy"], p["fx"] - p["fy"]
        focal = ("fx", "fy")
    for name in focal:
        if not p[name] > 0:
            raise InputError(file, line, name, f"focal length must be positive (got {p[name]!r})")
    if model == "SIMPLE_RADIAL":
        kw["k1"] = p["k"]
    for name in ("k1", "k2", "p1", "p2", "k3"):
        if name in p:
            kw[name] = p[name]
    if model == "FULL_OPENCV":
        for name in ("k4", "k5", "k6"):
            if p[name] != 0:
                raise InputError(file, line, name,
                                 f"FULL_OPENCV with {name} = {p[name]!r} ≠ 0 cannot be represented "
                                 "(the engine's radial model has k1, k2, k3 only)")
    return Camera(cid, W, H, f, p["cx"], p["cy"], b1=b1, **kw)


def _camera_to_colmap(cam: Camera) -> tuple[str, list[float]]:
    """Simplest COLMAP model holding ``cam`` exactly: ``(MODEL, params)``."""
    if cam.b2 != 0:
        raise ValueError(f"camera {cam.id!r}: shear b2 = {cam.b2} has no COLMAP equivalent")
    fx, fy = cam.f + cam.b1, cam.f  # the engine projects with exactly this fx
    radial_only = cam.p1 == 0 and cam.p2 == 0 and cam.k3 == 0
    if cam.b1 == 0 and radial_only:
        if cam.k1 == 0 and cam.k2 == 0:
            return "SIMPLE_PINHOLE", [fy, cam.cx, cam.cy]
        if cam.k2 == 0:
            return "SIMPLE_RADIAL", [fy, cam.cx, cam.cy, cam.k1]
        return "RADIAL", [fy, cam.cx, cam.cy, cam.k1, cam.k2]
    if cam.k1 == cam.k2 == cam.k3 == cam.p1 == cam.p2 == 0:
        return "PINHOLE", [fx, fy, cam.cx, cam.cy]
    if cam.k3 == 0:
        return "OPENCV", [fx, fy, cam.cx, cam.cy, cam.k1, cam.k2, cam.p1, cam.p2]
    return "FULL_OPENCV", [fx, fy, cam.cx, cam.cy, cam.k1, cam.k2, cam.p1, cam.p2, cam.k3, 0.0, 0.0, 0.0]


# =============================================================================== reading
def read_colmap_text(folder, *, return_extras: bool = False):
    """Read a COLMAP text model folder into a :class:`~engine.project.Project`.

    Parameters
    ----------
    folder : str or os.PathLike
        Folder with ``cameras.txt``, ``images.txt`` and ``points3D.txt``.
    return_extras : bool
        Also return a dict of what the Project has no place for.

    Returns
    -------
    project : Project
        Cameras ``"<CAMERA_ID>"``; images with id = file = NAME, ``X0 (3,)`` and ``opk (3,)``
        from cam_from_world; tie points ``"<POINT3D_ID>"`` with XYZ; one observation per 2D
        point with a POINT3D_ID (in images.txt order), ``uv`` unchanged.
    extras : dict, only with ``return_extras``
        ``"image_ids"``: ``{NAME: IMAGE_ID}``; ``"colors"``: ``{point id: (r, g, b)}``;
        ``"errors"``: ``{point id: ERROR}``; ``"models"``: ``{camera id: MODEL}``;
        ``"unmatched"``: ``{NAME: (N, 2)}`` 2D points without a 3D point and
        ``"unmatched_index"``: ``{NAME: (N,)}`` their POINT2D_IDX (so that
        :func:`write_colmap_text` can restore the original 2D point order, which COLMAP's
        database relies on).

    Raises
    ------
    InputError
        ``file:line: field: problem``: missing file, wrong number of values, non-numbers,
        unknown or unrepresentable camera model, duplicate ids or names, references to
        unknown cameras / images / points, a missing POINTS2D line, a zero quaternion, and
        tracks in points3D.txt that disagree with the POINT3D_IDs in images.txt.
    """
    folder = os.fspath(folder)
    paths = {n: os.path.join(folder, n) for n in (CAMERAS, IMAGES, POINTS3D)}
    if not os.path.isdir(folder):
        raise InputError(folder, None, "folder", "is not a folder")
    texts = {n: _read_text(p) for n, p in paths.items()}

    # ---------------------------------------------------------------- cameras.txt
    file = paths[CAMERAS]
    cameras: dict[int, Camera] = {}
    models: dict[str, str] = {}
    cam_lines: dict[int, int] = {}
    for line, toks in _records(texts[CAMERAS]):
        if len(toks) < 4:
            raise InputError(file, line, "camera", f"expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[], got {len(toks)} values")
        cid = _int(file, line, "CAMERA_ID", toks[0])
        if cid in cam_lines:
            raise InputError(file, line, "CAMERA_ID", f"duplicate camera {cid} (first on line {cam_lines[cid]})")
        model = toks[1]
        if model not in COLMAP_MODELS:
            if model in _OTHER_MODELS:
                raise InputError(file, line, "MODEL", f"camera model {model} cannot be represented by "
                                 "the engine (supported: " + ", ".join(COLMAP_MODELS) + ")")
            raise InputError(file, line, "MODEL", f"unknown camera model '{model}'")
        W = _int(file, line, "WIDTH", toks[2], 1)
        H = _int(file, line, "HEIGHT", toks[3], 1)
        names = COLMAP_MODELS[model]
        if len(toks) - 4 != len(names):
            raise InputError(file, line, "PARAMS", f"{model} has {len(names)} parameters "
                             f"({', '.join(names)}), got {len(toks) - 4}")
        params = [_num(file, line, name, t) for name, t in zip(names, toks[4:])]
        cam = cameras[cid] = _camera_from_colmap(file, line, str(cid), model, W, H, params)
        limits.check_camera(file, line, W, H, cam.f, cam.cx, cam.cy,
                            {n: getattr(cam, n) for n in ("k1", "k2", "k3", "p1", "p2", "b1")},
                            {"width": "WIDTH", "height": "HEIGHT", "f": "f" if "f" in names else "fy",
                             "b1": "fx", "k1": "k" if model == "SIMPLE_RADIAL" else "k1"})
        models[str(cid)] = model
        cam_lines[cid] = line

    # ---------------------------------------------------------------- points3D.txt
    file = paths[POINTS3D]
    points: dict[int, tuple] = {}  # id → (XYZ, rgb, error, track, line)
    for line, toks in _records(texts[POINTS3D]):
        if len(toks) < 8 or (len(toks) - 8) % 2:
            raise InputError(file, line, "point", "expected POINT3D_ID X Y Z R G B ERROR and "
                             f"(IMAGE_ID, POINT2D_IDX) pairs, got {len(toks)} values")
        pid = _int(file, line, "POINT3D_ID", toks[0])
        if pid in points:
            raise InputError(file, line, "POINT3D_ID", f"duplicate point {pid} (first on line {points[pid][4]})")
        XYZ = np.array([_num(file, line, n, t, limits.MAX_COORDINATE) for n, t in zip("XYZ", toks[1:4])])
        rgb = []
        for n, t in zip("RGB", toks[4:7]):
            if not _is_int_token(t) or not 0 <= int(t) <= 255:
                raise InputError(file, line, n, f"'{t}' is not an integer 0..255")
            rgb.append(int(t))
        err = _num(file, line, "ERROR", toks[7])
        track = []
        for k in range(8, len(toks), 2):
            iid = _int(file, line, "TRACK IMAGE_ID", toks[k])
            idx = _int(file, line, "TRACK POINT2D_IDX", toks[k + 1])
            track.append((iid, idx))
        points[pid] = (XYZ, tuple(rgb), err, track, line)

    # ---------------------------------------------------------------- images.txt
    file = paths[IMAGES]
    raw = texts[IMAGES].split("\n")
    images = []  # (IMAGE_ID, name, camera id, q, t, points2D (N,2), ids (N,), line, pline)
    id_lines: dict[int, int] = {}
    name_lines: dict[str, int] = {}
    k = 0
    while k < len(raw):
        s = raw[k].strip()
        line = k + 1
        k += 1
        if not s or s.startswith("#"):
            continue
        toks = s.split()
        if len(toks) != 10:
            raise InputError(file, line, "image", "expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME "
                             f"(10 values, NAME without spaces), got {len(toks)}")
        iid = _int(file, line, "IMAGE_ID", toks[0])
        if iid in id_lines:
            raise InputError(file, line, "IMAGE_ID", f"duplicate image {iid} (first on line {id_lines[iid]})")
        q = np.array([_num(file, line, n, t) for n, t in zip(("QW", "QX", "QY", "QZ"), toks[1:5])])
        t = np.array([_num(file, line, n, t, limits.MAX_COORDINATE) for n, t in zip(("TX", "TY", "TZ"), toks[5:8])])
        nq = float(np.linalg.norm(q))
        if abs(nq - 1.0) > 1e-3:
            raise InputError(file, line, "QW", f"quaternion norm is {nq:.6g}, expected 1")
        cid = _int(file, line, "CAMERA_ID", toks[8])
        if cid not in cameras:
            raise InputError(file, line, "CAMERA_ID", f"unknown camera {cid} (not in {CAMERAS})")
        name = toks[9]
        if name in name_lines:
            raise InputError(file, line, "NAME", f"duplicate image name '{name}' (first on line {name_lines[name]})")
        if k >= len(raw):
            raise InputError(file, line + 1, "POINTS2D", "missing POINTS2D line (the line after each image line)")
        ptoks = raw[k].split()
        pline = k + 1
        k += 1
        if len(ptoks) % 3:
            raise InputError(file, pline, "POINTS2D", f"expected (X, Y, POINT3D_ID) triples, got {len(ptoks)} values")
        xy = np.array([_num(file, pline, "X" if j % 3 == 0 else "Y", tk)
                       for j, tk in enumerate(ptoks) if j % 3 != 2], dtype=float).reshape(-1, 2)
        cam = cameras[cid]
        m = limits.OBSERVATION_MARGIN * max(cam.width, cam.height)
        outside = np.any((xy < -m) | (xy > np.array([cam.width, cam.height]) + m), axis=1)
        if outside.any():
            limits.check_uv(file, pline, ("X", "Y"), xy[int(np.argmax(outside))], cam.width, cam.height)
        p3 = []
        for j in range(2, len(ptoks), 3):
            v = _int(file, pline, "POINT3D_ID", ptoks[j], -1)
            if v != -1 and v not in points:
                raise InputError(file, pline, "POINT3D_ID", f"unknown point {v} (not in {POINTS3D})")
            p3.append(v)
        id_lines[iid] = line
        name_lines[name] = line
        images.append((iid, name, cid, q / nq, t, xy, np.array(p3, dtype=np.int64), line, pline))

    # ---------------------------------------------------------------- cross-check the tracks
    by_id = {im[0]: im for im in images}
    refs: dict[int, set] = {}
    for im in images:
        seen: dict[int, int] = {}
        for idx, pid in enumerate(im[6].tolist()):
            if pid == -1:
                continue
            if pid in seen:
                raise InputError(file, im[8], "POINT3D_ID", f"point {pid} is observed twice in image "
                                 f"{im[0]} (2D points {seen[pid]} and {idx})")
            seen[pid] = idx
            refs.setdefault(pid, set()).add((im[0], idx))
    file = paths[POINTS3D]
    for pid, (_, _, _, track, line) in points.items():
        tset = set(track)
        if len(tset) != len(track):
            raise InputError(file, line, "TRACK", f"point {pid} lists a track element twice")
        for iid, idx in track:
            if iid not in by_id:
                raise InputError(file, line, "TRACK IMAGE_ID", f"unknown image {iid} (not in {IMAGES})")
            n2 = len(by_id[iid][6])
            if idx >= n2:
                raise InputError(file, line, "TRACK POINT2D_IDX",
                                 f"image {iid} has {n2} 2D points, index {idx} is out of range")
        if tset != refs.get(pid, set()):
            missing = sorted(tset ^ refs.get(pid, set()))[0]
            raise InputError(file, line, "TRACK", f"track of point {pid} does not match {IMAGES}: "
                             f"(IMAGE_ID {missing[0]}, POINT2D_IDX {missing[1]}) is in one but not the other")

    # ---------------------------------------------------------------- project
    prj = Project(path=folder)
    for cam in cameras.values():
        prj.cameras[cam.id] = cam
    for pid, (XYZ, *_rest) in points.items():
        prj.points[str(pid)] = ObjectPoint(str(pid), XYZ, role="tie")
    unmatched, unmatched_index = {}, {}
    for iid, name, cid, q, t, xy, p3, line, pline in images:
        Rcw = matrix_from_quaternion(q)
        R = (_F @ Rcw).T
        X0 = -Rcw.T @ t
        prj.images[name] = Image(name, str(cid), file=name, X0=X0, opk=np.array(opk_from_matrix(R)))
        for uv, pid in zip(xy, p3.tolist()):
            if pid != -1:
                prj.observations.append(Observation(name, str(pid), uv.copy(), line=pline))
        unmatched[name] = xy[p3 == -1]
        unmatched_index[name] = np.flatnonzero(p3 == -1)
    if not return_extras:
        return prj
    extras = {"image_ids": {im[1]: im[0] for im in images},
              "colors": {str(p): v[1] for p, v in points.items()},
              "errors": {str(p): v[2] for p, v in points.items()},
              "models": models, "unmatched": unmatched, "unmatched_index": unmatched_index}
    return prj, extras


# =============================================================================== writing
def _colmap_ids(ids, what: str) -> dict[str, int]:
    """Keep ids that are canonical non-negative integers (``"7"``); else number 1, 2, …"""
    ids = list(ids)
    if all(i.isascii() and i.isdigit() and str(int(i)) == i for i in ids):
        return {i: int(i) for i in ids}
    return {i: n for n, i in enumerate(ids, start=1)}


def write_colmap_text(project: Project, folder, extras: dict | None = None) -> list[str]:
    """Write a project as a COLMAP text model (``cameras.txt``, ``images.txt``, ``points3D.txt``).

    Every image must be oriented.  Image ids become ``NAME`` (IMAGE_IDs are taken from
    ``extras["image_ids"]`` when it covers every image, else 1, 2, … in project order);
    camera and point ids that are canonical integers (``"1"``, ``"42"``) are kept, otherwise
    all are numbered 1, 2, … in project order.  Points with XYZ become 3D points (colour and
    error from ``extras["colors"]`` / ``extras["errors"]``, default ``0 0 0`` and ``-1``);
    observations of points without XYZ are written as 2D points with ``POINT3D_ID = -1``.
    Unmatched 2D points from ``extras["unmatched"]`` are put back at their original
    POINT2D_IDX (``extras["unmatched_index"]``) with the observations filling the other
    slots in order, so an unmodified model is rewritten with the same 2D point indices;
    without that index they are appended.  Stale ``rigs.txt`` /
    ``frames.txt`` in ``folder`` (COLMAP ≥ 3.12) are removed, since they would override the
    poses written here.  All files are rendered first, then written atomically.

    Parameters
    ----------
    project : Project
    folder : str or os.PathLike
        Created if missing.
    extras : dict, optional
        As returned by ``read_colmap_text(..., return_extras=True)``.

    Returns
    -------
    list of str
        Paths written.

    Raises
    ------
    ValueError
        An image not oriented, a NAME with whitespace, a camera with shear ``b2 ≠ 0``,
        non-finite numbers.  Nothing is written.
    """
    extras = extras or {}
    folder = os.fspath(folder)
    cam_ids = _colmap_ids(project.cameras, "camera")
    pts_written = [p for p, pt in project.points.items() if pt.XYZ is not None]
    pt_ids = _colmap_ids(pts_written, "point")
    given = extras.get("image_ids") or {}
    if all(i in given for i in project.images) and len({given[i] for i in project.images}) == len(project.images):
        img_ids = {i: int(given[i]) for i in project.images}
    else:
        img_ids = {i: n for n, i in enumerate(project.images, start=1)}

    lines = ["# Camera list with one line of data per camera:",
             "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
             f"# Number of cameras: {len(project.cameras)}"]
    for cid, cam in project.cameras.items():
        model, params = _camera_to_colmap(cam)
        lines.append(" ".join([str(cam_ids[cid]), model, str(int(cam.width)), str(int(cam.height)),
                               *map(_fmt, params)]))
    cameras_txt = "\n".join(lines) + "\n"

    obs_by_image: dict[str, list] = {i: [] for i in project.images}
    for o in project.observations:
        obs_by_image.setdefault(o.image, []).append(o)
    tracks: dict[str, list] = {p: [] for p in pts_written}
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)",
             f"# Number of images: {len(project.images)}"]
    unmatched = extras.get("unmatched") or {}
    unmatched_index = extras.get("unmatched_index") or {}
    for iid, img in project.images.items():
        if not img.oriented:
            raise ValueError(f"image {iid!r} is not oriented; a COLMAP model holds registered images only")
        if not iid or any(ch.isspace() for ch in iid):
            raise ValueError(f"image id {iid!r} cannot be a COLMAP NAME (empty or contains whitespace)")
        R = img.R()
        Rcw = _F @ R.T
        t = -Rcw @ np.asarray(img.X0, dtype=float)
        q = quaternion_from_matrix(Rcw)
        lines.append(" ".join([str(img_ids[iid]), *map(_fmt, q), *map(_fmt, t),
                               str(cam_ids[img.camera]), iid]))
        obs = obs_by_image.get(iid, [])
        extra = np.asarray(unmatched.get(iid, np.zeros((0, 2))), dtype=float).reshape(-1, 2)
        n2 = len(obs) + len(extra)
        slots = np.asarray(unmatched_index.get(iid, []), dtype=np.int64).reshape(-1)
        if not (len(slots) == len(extra) and len(np.unique(slots)) == len(slots)
                and (len(slots) == 0 or (slots.min() >= 0 and slots.max() < n2))):
            slots = np.arange(len(obs), n2)  # no (valid) original order: append
        free = np.setdiff1d(np.arange(n2), slots)  # observation slots, in order
        cells = [""] * n2
        seen = set()
        for slot, o in zip(free.tolist(), obs):
            if o.point in seen:
                raise ValueError(f"point {o.point!r} is observed twice in image {iid!r}")
            seen.add(o.point)
            pt = project.points.get(o.point)
            has3d = pt is not None and pt.XYZ is not None
            if has3d:
                tracks[o.point].append((img_ids[iid], slot))
            cells[slot] = f"{_fmt(o.uv[0])} {_fmt(o.uv[1])} {pt_ids[o.point] if has3d else -1}"
        for slot, (x, y) in zip(slots.tolist(), extra):
            cells[slot] = f"{_fmt(x)} {_fmt(y)} -1"
        lines.append(" ".join(cells))
    images_txt = "\n".join(lines) + "\n"

    colors = extras.get("colors") or {}
    errors = extras.get("errors") or {}
    lines = ["# 3D point list with one line of data per point:",
             "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
             f"# Number of points: {len(pts_written)}"]
    for pid in pts_written:
        pt = project.points[pid]
        rgb = colors.get(pid, (0, 0, 0))
        cells = [str(pt_ids[pid]), *map(_fmt, pt.XYZ), *(str(int(c)) for c in rgb),
                 _fmt(errors.get(pid, -1.0))]
        cells += [f"{a} {b}" for a, b in tracks[pid]]
        lines.append(" ".join(cells))
    points_txt = "\n".join(lines) + "\n"

    os.makedirs(folder, exist_ok=True)
    out = {os.path.join(folder, CAMERAS): cameras_txt, os.path.join(folder, IMAGES): images_txt,
           os.path.join(folder, POINTS3D): points_txt}
    _atomic_write(out)
    for stale in ("rigs.txt", "frames.txt"):
        p = os.path.join(folder, stale)
        if os.path.exists(p):
            os.remove(p)
    return list(out)
