"""Bundler v0.3 bundle files (``bundle.out``): read and write.

Format (Snavely, Bundler user's manual)
---------------------------------------
::

    # Bundle file v0.3
    <num_cameras> <num_points>
    <camera 1>          f k1 k2            (1 line)
                        R                  (3 lines, 3 values each, row-major)
                        t                  (1 line)
    ...
    <point 1>           X Y Z              (1 line)
                        R G B              (1 line, integers 0..255)
                        n  cam key x y  … (1 line: n views of 4 values)
    ...

The projection is the Snavely model also used by BAL (:mod:`engine.io.bal`)::

    P = R X + t      p = −P[:2] / P[2]      (x, y) = f (1 + k1 |p|² + k2 |p|⁴) p

with image coordinates in px relative to the image centre, x right, **y up**; the camera
looks along −z.  A camera with ``f = 0`` was not registered by Bundler.

Mapping to the engine (docs/conventions.md, docs/project_format.md)
-------------------------------------------------------------------
* Bundler's camera frame is our photo frame, so ``R`` is ``photo_from_world``:
  ``world_from_photo = Rᵀ``, ``X0 = −Rᵀ t``.
* Each Bundler camera becomes its own :class:`~engine.geometry.camera.Camera` with ``f`` px,
  ``cx = W/2``, ``cy = H/2`` and ``k1``, ``k2`` unchanged (the radial polynomial on
  ``p = (x_n, −y_n)`` is identical to ours on the y-down normalised coordinates), and
  ``uv = (x + W/2, H/2 − y)``.
* Image size ``W × H``: from the image files when ``image_list`` is given (Pillow), else from
  ``image_sizes``, else nominal: ``W = H = 2·ceil(max |x|, |y|) + 2`` over the camera's views
  (the largest such size for a camera without views), exactly as for BAL.
* Unregistered cameras (``f = 0``) give an image with ``X0 = opk = None`` and a camera whose
  f is the nominal ``max(W, H)`` (a placeholder; Bundler has no value).
* Point ``j`` becomes tie point ``str(j)``; colours and SIFT key indices are returned in the
  extras (``return_extras=True``).
* A negative f is converted as ``|f|`` with the camera turned by π about its axis (the
  same projection).
"""
from __future__ import annotations

import os
import re

import numpy as np

from ..geometry.camera import Camera
from ..errors import InputError
from ..project import Image, ObjectPoint, Observation, Project
from ..geometry.rotation import orthonormalize
from . import limits
from .exif import IMAGE_EXTENSIONS
from .bal import (MAX_CENTRED_PX, _atomic_write, _float_problem, _fmt, _is_float_token, _is_int_token,
                  _ours_to_snavely, _read_text, _snavely_to_ours, nominal_image_sizes)

__all__ = ["read_bundler", "write_bundler", "read_image_list"]

_HEADER = re.compile(r"#\s*Bundle file v(\S+)\s*\Z")


class _Lines:
    """Non-blank lines of a file with their physical numbers, consumed in order."""

    def __init__(self, file: str, text: str):
        self.file = file
        self.items = [(n, ln.split()) for n, ln in enumerate(text.split("\n"), start=1) if ln.strip()]
        self.pos = 0

    def next(self, what: str) -> tuple[int, list[str]]:
        if self.pos >= len(self.items):
            end = self.items[-1][0] + 1 if self.items else 1
            raise InputError(self.file, end, what, "file ends here (truncated)")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def floats(self, what: str, names: tuple[str, ...]) -> tuple[int, list[float]]:
        line, toks = self.next(what)
        if len(toks) != len(names):
            raise InputError(self.file, line, what,
                             f"expected {len(names)} values ({' '.join(names)}), got {len(toks)}")
        out = []
        for name, tok in zip(names, toks):
            if not _is_float_token(tok):
                raise InputError(self.file, line, f"{what} {name}", _float_problem(tok))
            out.append(float(tok))
        return line, out


_MAX_F = limits.MAX_F_FACTOR * limits.MAX_IMAGE_SIDE


def _bounded(file, line, what, names, values, bounds) -> None:
    """Raise for the first ``|value| > bound`` of one line."""
    for name, v, b in zip(names, values, bounds):
        if not abs(v) <= b:
            raise InputError(file, line, f"{what} {name}", f"{v!r} is outside ±{b:g}")


# =============================================================================== image list
def _natural_key(name: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def read_image_list(image_list) -> list[tuple[str, str, int | None]]:
    """Resolve ``image_list`` to ``[(image id, file path, line in list file or None)]``.

    Parameters
    ----------
    image_list : str, os.PathLike or sequence of paths
        * a Bundler ``list.txt`` (one image per line, the first token is the path relative
          to the list file's folder; further tokens such as ``0 focal`` are ignored), or
        * a folder: its image files (``.jpg .jpeg .png .tif .tiff .pgm .ppm .bmp``) in
          natural name order (``img2`` before ``img10``) — prefer a list file, which is
          unambiguous, or
        * a sequence of image paths, one per camera.

    Ids are the list entries as written (list file), the file names (folder) or the base
    names (sequence).
    """
    if isinstance(image_list, (str, os.PathLike)):
        path = os.fspath(image_list)
        if os.path.isdir(path):
            names = sorted((n for n in os.listdir(path) if n.lower().endswith(IMAGE_EXTENSIONS)
                            and os.path.isfile(os.path.join(path, n))), key=_natural_key)
            return [(n, os.path.join(path, n), None) for n in names]
        base = os.path.dirname(path)
        out = []
        for number, raw in enumerate(_read_text(path).split("\n"), start=1):
            toks = raw.split()
            if not toks or toks[0].startswith("#"):
                continue
            out.append((toks[0], os.path.join(base, toks[0]), number))
        return out
    return [(os.path.basename(os.fspath(p)), os.fspath(p), None) for p in image_list]


def _image_size(list_file: str | None, line: int | None, path: str) -> tuple[int, int]:
    try:
        from PIL import Image as PILImage  # optional dependency (requirements.txt pins it)
    except ImportError:  # pragma: no cover
        raise ImportError("reading image sizes needs Pillow; install it or pass image_sizes") from None
    try:
        limits.check_regular_file(path, limits.MAX_BYTES["photo"])
        with PILImage.open(path) as im:
            W, H = int(im.size[0]), int(im.size[1])
        if not (1 <= W <= limits.MAX_IMAGE_SIDE and 1 <= H <= limits.MAX_IMAGE_SIDE):
            raise InputError(path, None, "file", f"image size {W} × {H} outside 1..{limits.MAX_IMAGE_SIDE} px")
        return W, H
    except (OSError, ValueError, SyntaxError, PILImage.DecompressionBombError) as exc:
        problem = exc.problem if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
        if list_file is not None:
            raise InputError(list_file, line, "image", f"cannot open '{path}' ({problem})") from None
        if isinstance(exc, InputError):
            raise
        raise InputError(path, None, "file", f"cannot open image ({problem})") from None


# =============================================================================== reading
def read_bundler(path, image_list=None, image_sizes=None, *, return_extras: bool = False):
    """Read a Bundler v0.3 bundle file into a :class:`~engine.project.Project`.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.out`` file (may be gzip/bzip2 compressed).
    image_list : str, os.PathLike or sequence, optional
        Images in camera order (see :func:`read_image_list`): the frame sizes are read from
        the files with Pillow, and the image ids are their names.
    image_sizes : sequence of (W, H), optional
        Frame size per camera (used when ``image_list`` is not given).
    return_extras : bool
        Also return a dict of what the Project has no place for.

    Returns
    -------
    project : Project
        One camera and one image per Bundler camera (ids: the image names, or ``"0"``,
        ``"1"``, … without a list), tie points ``"0"``, ``"1"``, … with XYZ, observations in
        our pixel convention (u right, v down, corner origin).
    extras : dict, only with ``return_extras``
        ``"colors"``: ``{point id: (r, g, b)}``; ``"keys"``: ``{(image id, point id): SIFT
        key index}``; ``"unregistered"``: image ids with ``f = 0``; ``"sizes"``: ``(C, 2)``
        int frame sizes; ``"size_source"``: ``"files"``, ``"given"`` or ``"nominal"``;
        ``"flipped"``: image ids whose negative f was converted.

    Raises
    ------
    InputError
        ``file:line: field: problem`` for an unsupported version line, bad counts, wrong
        number of values on a line, non-numbers, a camera rotation that is not a rotation,
        colour out of 0..255, a camera index out of range, a camera listed twice in one view
        list, truncation, trailing data, an image list of the wrong length or an unreadable
        image.
    """
    file = os.fspath(path)
    text = _read_text(file)
    raw_lines = text.split("\n")
    # version comment (optional); other comment lines are not part of the format
    first = next(((n, ln.strip()) for n, ln in enumerate(raw_lines, 1) if ln.strip()), None)
    if first is None:
        raise InputError(file, 1, "header", "the file is empty")
    if first[1].startswith("#"):
        m = _HEADER.match(first[1])
        if not m:
            raise InputError(file, first[0], "header", f"expected '# Bundle file v0.3', got '{first[1]}'")
        if m.group(1) not in ("0.3", "0.4"):
            raise InputError(file, first[0], "header",
                             f"unsupported Bundler version v{m.group(1)} (v0.3 is read)")
        raw_lines[first[0] - 1] = ""
    for n, ln in enumerate(raw_lines, 1):
        if ln.lstrip().startswith("#"):
            raise InputError(file, n, "line", "comment lines are allowed only as the first line")
    lines = _Lines(file, "\n".join(raw_lines))

    hline, htoks = lines.next("header")
    if len(htoks) != 2:
        raise InputError(file, hline, "header", f"expected 2 values (num_cameras num_points), got {len(htoks)}")
    counts = []
    for name, tok in zip(("num_cameras", "num_points"), htoks):
        if not _is_int_token(tok) or int(tok) < 0:
            raise InputError(file, hline, name, f"'{tok}' is not a non-negative integer")
        if int(tok) > limits.MAX_COUNT:
            raise InputError(file, hline, name, f"{tok} is more than the limit of {limits.MAX_COUNT}")
        counts.append(int(tok))
    C, P = counts

    # ---------------------------------------------------------------- cameras
    cams = []  # (f, k1, k2, Rcw, t, line)
    for c in range(C):
        fl, (f, k1, k2) = lines.floats(f"camera {c}", ("f", "k1", "k2"))
        rows = []
        for r in range(3):
            rows.append(lines.floats(f"camera {c} R row {r + 1}", ("r1", "r2", "r3"))[1])
        tl, t = lines.floats(f"camera {c} t", ("tx", "ty", "tz"))
        _bounded(file, fl, f"camera {c}", ("f", "k1", "k2"), (f, k1, k2),
                 (_MAX_F, limits.MAX_DISTORTION, limits.MAX_DISTORTION))
        _bounded(file, tl, f"camera {c} t", ("tx", "ty", "tz"), t, (limits.MAX_COORDINATE,) * 3)
        Rcw = np.array(rows)
        if f != 0:
            with np.errstate(over="ignore", invalid="ignore"):  # huge entries: err = inf, refused
                err = float(np.abs(Rcw @ Rcw.T - np.eye(3)).max())
            if err > 1e-5 or np.linalg.det(Rcw) <= 0:
                raise InputError(file, fl + 1, f"camera {c} R",
                                 f"is not a rotation matrix (|R Rᵀ − I| = {err:.2g}, "
                                 f"det = {np.linalg.det(Rcw):.6g})")
            Rcw = orthonormalize(Rcw)
        cams.append((f, k1, k2, Rcw, np.array(t), fl))

    # ---------------------------------------------------------------- points
    XYZ = np.zeros((P, 3))
    colors = np.zeros((P, 3), dtype=np.int64)
    views: list[tuple[int, int, int, float, float, int]] = []  # cam, point, key, x, y, line
    for j in range(P):
        pl, X = lines.floats(f"point {j}", ("X", "Y", "Z"))
        _bounded(file, pl, f"point {j}", ("X", "Y", "Z"), X, (limits.MAX_COORDINATE,) * 3)
        XYZ[j] = X
        cl, ctoks = lines.next(f"point {j} colour")
        if len(ctoks) != 3:
            raise InputError(file, cl, f"point {j} colour", f"expected 3 values (R G B), got {len(ctoks)}")
        for name, tok in zip("RGB", ctoks):
            if not _is_int_token(tok) or not 0 <= int(tok) <= 255:
                raise InputError(file, cl, f"point {j} colour {name}", f"'{tok}' is not an integer 0..255")
        colors[j] = [int(t) for t in ctoks]
        vl, vtoks = lines.next(f"point {j} view list")
        if not _is_int_token(vtoks[0]) or int(vtoks[0]) < 0:
            raise InputError(file, vl, f"point {j} view list", f"'{vtoks[0]}' is not a view count")
        nv = int(vtoks[0])
        if len(vtoks) != 1 + 4 * nv:
            raise InputError(file, vl, f"point {j} view list",
                             f"{nv} views need {1 + 4 * nv} values (n, then camera key x y each), "
                             f"got {len(vtoks)}")
        seen: set[int] = set()
        for v in range(nv):
            ct, kt, xt, yt = vtoks[1 + 4 * v: 5 + 4 * v]
            fld = f"point {j} view {v + 1}"
            if not _is_int_token(ct) or not 0 <= int(ct) < C:
                raise InputError(file, vl, f"{fld} camera", f"'{ct}' is not a camera index 0..{C - 1}")
            if not _is_int_token(kt) or int(kt) < -1:
                raise InputError(file, vl, f"{fld} key", f"'{kt}' is not a key index")
            for name, tok in (("x", xt), ("y", yt)):
                if not _is_float_token(tok):
                    raise InputError(file, vl, f"{fld} {name}", _float_problem(tok))
                if not abs(float(tok)) <= MAX_CENTRED_PX:
                    raise InputError(file, vl, f"{fld} {name}",
                                     f"{tok} px is outside ±{MAX_CENTRED_PX} px (the largest image)")
            cam = int(ct)
            if cam in seen:
                raise InputError(file, vl, f"{fld} camera", f"camera {cam} is listed twice for this point")
            seen.add(cam)
            views.append((cam, j, int(kt), float(xt), float(yt), vl))
    if lines.pos < len(lines.items):
        line, toks = lines.items[lines.pos]
        raise InputError(file, line, "end of file",
                         f"unexpected data '{' '.join(toks)[:40]}' after the last of {P} points")

    # ---------------------------------------------------------------- image ids and sizes
    if image_list is not None:
        entries = read_image_list(image_list)
        list_file = (os.fspath(image_list) if isinstance(image_list, (str, os.PathLike))
                     and not os.path.isdir(os.fspath(image_list)) else None)
        if len(entries) != C:
            raise InputError(list_file or file, None, "image list",
                             f"{len(entries)} images for {C} cameras")
        ids = [e[0] for e in entries]
        sizes = np.array([_image_size(list_file, e[2], e[1]) for e in entries], dtype=np.int64).reshape(C, 2)
        files = [e[1] for e in entries]
        source = "files"
    else:
        ids = [str(c) for c in range(C)]
        files = [""] * C
        obs_xy = np.array([(v[3], v[4]) for v in views], dtype=float).reshape(-1, 2)
        if image_sizes is not None:
            sizes = np.asarray(image_sizes, dtype=np.int64)
            if sizes.shape != (C, 2):
                raise InputError(file, None, "image_sizes", f"need {C} (W, H) pairs, got shape {sizes.shape}")
            if (sizes <= 0).any():
                raise InputError(file, None, "image_sizes", "sizes must be positive")
            if (sizes > limits.MAX_IMAGE_SIDE).any():
                raise InputError(file, None, "image_sizes", f"sizes must be at most {limits.MAX_IMAGE_SIDE} px")
            source = "given"
        else:
            sizes = nominal_image_sizes([v[0] for v in views], obs_xy, C)
            source = "nominal"
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:
        raise InputError(file, None, "image list", f"duplicate image name {sorted(dup)[0]!r}")

    # ---------------------------------------------------------------- project
    prj = Project(path=file)
    unregistered, flipped = [], []
    for c, (f, k1, k2, Rcw, t, fl) in enumerate(cams):
        W, H = int(sizes[c, 0]), int(sizes[c, 1])
        iid = ids[c]
        if f == 0:
            prj.cameras[iid] = Camera(iid, W, H, float(max(W, H)), W / 2.0, H / 2.0, k1=k1, k2=k2)
            prj.images[iid] = Image(iid, iid, file=files[c])
            unregistered.append(iid)
            continue
        fa, opk, X0 = _snavely_to_ours(Rcw, t, f)
        if f < 0:
            flipped.append(iid)
        prj.cameras[iid] = Camera(iid, W, H, fa, W / 2.0, H / 2.0, k1=k1, k2=k2)
        prj.images[iid] = Image(iid, iid, file=files[c], X0=X0, opk=opk)
    pids = [str(j) for j in range(P)]
    for j, pid in enumerate(pids):
        prj.points[pid] = ObjectPoint(pid, XYZ[j].copy(), role="tie")
    keys = {}
    for cam, j, key, x, y, vl in views:
        W, H = sizes[cam]
        prj.observations.append(Observation(ids[cam], pids[j], np.array([x + W / 2.0, H / 2.0 - y]), line=vl))
        keys[(ids[cam], pids[j])] = key
    if not return_extras:
        return prj
    extras = {"colors": {pid: tuple(int(a) for a in colors[j]) for j, pid in enumerate(pids)},
              "keys": keys, "unregistered": unregistered, "sizes": sizes,
              "size_source": source, "flipped": flipped}
    return prj, extras


# =============================================================================== writing
def write_bundler(project: Project, path, extras: dict | None = None) -> None:
    """Write a project as a Bundler v0.3 bundle file (atomically).

    Images become cameras in project order; points with XYZ become points in project order
    (points without XYZ and their observations are left out).  An image that is not
    oriented is written as an unregistered camera (``f = 0``, zero R and t).

    Parameters
    ----------
    project : Project
    path : str or os.PathLike
    extras : dict, optional
        As returned by :func:`read_bundler`: ``"colors"`` (default 0 0 0) and ``"keys"``
        (default: the running number of the observation within its image).

    Raises
    ------
    ValueError
        A camera the Snavely model cannot represent: principal point not at the frame
        centre (``cx ≠ W/2`` or ``cy ≠ H/2``), or ``k3``, ``p1``, ``p2``, ``b1``, ``b2`` ≠ 0;
        or non-finite numbers.  Nothing is written.
    """
    extras = extras or {}
    colors = extras.get("colors", {})
    keys = extras.get("keys", {})
    ids = list(project.images)
    index = {iid: c for c, iid in enumerate(ids)}
    out = ["# Bundle file v0.3", f"{len(ids)} {sum(1 for p in project.points.values() if p.XYZ is not None)}"]
    for iid in ids:
        img = project.images[iid]
        cam = project.cameras[img.camera]
        if cam.cx != cam.width / 2.0 or cam.cy != cam.height / 2.0:
            raise ValueError(f"camera {cam.id!r}: Bundler has no principal point; cx, cy must be "
                             f"W/2, H/2 = {cam.width / 2.0}, {cam.height / 2.0} (got {cam.cx}, {cam.cy})")
        for name in ("k3", "p1", "p2", "b1", "b2"):
            if getattr(cam, name) != 0:
                raise ValueError(f"camera {cam.id!r}: {name} = {getattr(cam, name)} cannot be "
                                 "represented in a Bundler file (f, k1, k2 only)")
        if not img.oriented:
            out += [f"0 {_fmt(cam.k1)} {_fmt(cam.k2)}", "0 0 0", "0 0 0", "0 0 0", "0 0 0"]
            continue
        Rcw, t = _ours_to_snavely(img)
        out.append(f"{_fmt(cam.f)} {_fmt(cam.k1)} {_fmt(cam.k2)}")
        out += [" ".join(_fmt(a) for a in row) for row in Rcw]
        out.append(" ".join(_fmt(a) for a in t))
    by_point: dict[str, list] = {}
    running = {iid: 0 for iid in ids}
    for o in project.observations:
        if o.image not in index:
            continue
        cam = project.camera_of(o.image)
        key = keys.get((o.image, o.point), running[o.image])
        running[o.image] += 1
        by_point.setdefault(o.point, []).append(
            (index[o.image], int(key), float(o.uv[0]) - cam.cx, cam.cy - float(o.uv[1])))
    for pid, pt in project.points.items():
        if pt.XYZ is None:
            continue
        out.append(" ".join(_fmt(a) for a in pt.XYZ))
        rgb = colors.get(pid, (0, 0, 0))
        out.append(" ".join(str(int(a)) for a in rgb))
        vs = by_point.get(pid, [])
        out.append(" ".join([str(len(vs))] + [f"{c} {k} {_fmt(x)} {_fmt(y)}" for c, k, x, y in vs]))
    _atomic_write({os.fspath(path): "\n".join(out) + "\n"})
