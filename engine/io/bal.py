"""BAL ("Bundle Adjustment in the Large") problem files: read, write, project, convert.

Format (Agarwal, Snavely, Seitz, Szeliski, ECCV 2010)
----------------------------------------------------
Plain text, whitespace separated::

    <num_cameras> <num_points> <num_observations>
    <camera_index> <point_index> <x> <y>          (num_observations lines)
    <camera parameters>                           (9 per camera)
    <point coordinates>                           (3 per point)

Camera parameters are ``rx ry rz tx ty tz f k1 k2``: a Rodrigues rotation vector, a
translation, the focal length in pixels and two radial distortion coefficients.  The
projection of a point ``X`` is (the "Snavely" model of Bundler)::

    P = R(r) X + t          p = -P[:2] / P[2]
    s = 1 + k1 |p|² + k2 |p|⁴        (x, y) = f · s · p

with ``(x, y)`` in pixels, origin at the image centre, x right, **y up**.  The camera looks
along −z of its frame (a point is in front when ``P[2] < 0``).

Relation to the engine's conventions (docs/conventions.md)
----------------------------------------------------------
* The BAL camera frame (x right, y up, looking along −z) *is* our photo frame, so
  ``R(r)`` is ``photo_from_world``: ``world_from_photo R = R(r)ᵀ`` and ``X0 = −R(r)ᵀ t``.
* The image coordinates are photo coordinates in px: with the principal point at
  ``(cx, cy) = (W/2, H/2)`` our pixel ``u = x + W/2``, ``v = H/2 − y``.
* The distortion is the same polynomial as ours: our normalised coordinates are
  ``(p_x, −p_y)`` (y down), which has the same ``|p|``, and the radial factor multiplies
  both components, so ``k1``, ``k2`` carry over unchanged (k3 = p1 = p2 = b1 = b2 = 0).
  ``tests/test_io_bal.py`` checks this by projecting with
  :func:`engine.geometry.collinearity.project_pixels`.
* BAL stores no image size.  :func:`bal_to_project` uses a nominal square frame per camera,
  ``W = H = 2·ceil(max |x|, |y| over that camera's observations) + 2`` px (a camera without
  observations gets the largest size of the others), so that every observation lies inside.
* BAL problems use ``f > 0``; a negative ``f`` (which some optimisers produce) is the same
  camera turned by 180° about its axis and is converted as ``|f|`` with ``R_z(π) R(r)``.

The reader is strict: every problem raises :class:`~engine.errors.InputError`
(``file:line: field: problem``) with the physical 1-based line of the decompressed text.
Blank lines are allowed anywhere; observations are one per line (4 values); the camera and
point parameters may be laid out in any number of values per line.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

import numpy as np

from . import limits
from .atomic import write_files_atomically

from ..geometry.camera import Camera
from ..errors import InputError
from ..project import Image, ObjectPoint, Observation, Project
from ..geometry.rotation import matrix_from_rotvec, opk_from_matrix, rotvec_from_matrix

__all__ = [
    "BALProblem", "read_bal", "write_bal", "bal_project", "bal_residuals", "bal_cost",
    "bal_points_in_front", "bal_to_project", "project_to_bal",
    "CAMERA_PARAMS", "nominal_image_sizes",
]

#: Names of the 9 parameters of a BAL camera, in file order.
CAMERA_PARAMS = ("rx", "ry", "rz", "tx", "ty", "tz", "f", "k1", "k2")
_POINT_PARAMS = ("X", "Y", "Z")
_OBS_FIELDS = ("camera", "point", "x", "y")
_INT_TOKEN = re.compile(r"[+-]?[0-9]+\Z")
#: largest |x|, |y| of a BAL / Bundler image measurement [px from the centre]: the nominal
#: frame ``2·ceil(max |x|, |y|) + 2`` then stays within ``limits.MAX_IMAGE_SIDE``
MAX_CENTRED_PX = limits.MAX_IMAGE_SIDE // 2 - 1


# ================================================================ shared low-level helpers
# (also used by engine.io.bundler and engine.io.colmap_text)
def _read_bytes(path: str) -> bytes:
    """Bytes of a regular file within ``limits.MAX_BYTES["bundle"]``."""
    return limits.read_bounded(path, limits.MAX_BYTES["bundle"])


def _read_text(path) -> str:
    """Text of a (possibly bzip2/gzip/xz compressed) file, newlines normalised to ``\\n``.

    Compression is recognised from the file's magic bytes, not its name; the decompressed size
    is limited like the file's (``limits.MAX_BYTES["bundle"]``).
    """
    path = os.fspath(path)
    data = limits.decompress_bounded(path, _read_bytes(path), limits.MAX_BYTES["bundle"])
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise InputError(path, line, "file", "is not UTF-8 text") from None
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


def _fmt(value) -> str:
    """Shortest text that reads back to exactly the same float64 (Python ``repr``)."""
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"cannot write non-finite number {v!r}")
    return repr(v)


def _atomic_write(files: dict[str, str | bytes]) -> None:
    """Write ``{path: content}`` all-or-nothing; a ``.bz2`` / ``.gz`` / ``.xz`` target is compressed."""
    write_files_atomically(files, compress_by_suffix=True)


def _is_float_token(tok: str) -> bool:
    """True if ``tok`` is a finite decimal number within the limits of
    :func:`engine.io.limits.is_number_text` (rejects nan, inf, ``1_000``, hex, 65+ characters)."""
    return limits.is_number_text(tok) and math.isfinite(float(tok))


def _is_int_token(tok: str) -> bool:
    """True if ``tok`` is a decimal integer of at most ``MAX_NUMBER_CHARS`` characters."""
    return len(tok) <= limits.MAX_NUMBER_CHARS and _INT_TOKEN.match(tok) is not None


def _float_problem(tok: str) -> str:
    return limits.number_problem(tok)


def _snavely_to_ours(Rcw: np.ndarray, t: np.ndarray, f: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Snavely/Bundler pose ``P = R X + t`` (photo frame) → ``(|f|, opk, X0)`` of the engine.

    A negative focal length is the same camera rotated by π about its z axis.
    """
    Rcw = np.asarray(Rcw, dtype=float)
    t = np.asarray(t, dtype=float)
    if f < 0:
        flip = np.diag([-1.0, -1.0, 1.0])
        Rcw, t, f = flip @ Rcw, flip @ t, -f
    R = Rcw.T  # world_from_photo
    X0 = -R @ t
    return float(f), np.array(opk_from_matrix(R), dtype=float), X0


def _ours_to_snavely(image: Image) -> tuple[np.ndarray, np.ndarray]:
    """``(photo_from_world (3, 3), t (3,))`` of an oriented image."""
    Rcw = image.R().T
    return Rcw, -Rcw @ np.asarray(image.X0, dtype=float)


def nominal_image_sizes(cam_idx, observations, n_cameras: int) -> np.ndarray:
    """Nominal square frame per camera: ``W = H = 2·ceil(max |x|, |y|) + 2`` px.

    Parameters
    ----------
    cam_idx : (K,) int
        Camera index of each observation.
    observations : (K, 2) float
        Centre-origin image coordinates (BAL / Bundler).
    n_cameras : int

    Returns
    -------
    (n_cameras, 2) int64
        ``(W, H)``; a camera without observations gets the largest size of the others
        (2 × 2 if there are no observations at all).
    """
    cam_idx = np.asarray(cam_idx, dtype=np.int64)
    obs = np.asarray(observations, dtype=float).reshape(-1, 2)
    half = np.full(n_cameras, -1.0)
    if len(obs):
        np.maximum.at(half, cam_idx, np.abs(obs).max(axis=1))
    have = half >= 0
    side = np.where(have, 2 * np.ceil(np.maximum(half, 0.0)) + 2, 0).astype(np.int64)
    fallback = int(side[have].max()) if have.any() else 2
    side[~have] = fallback
    return np.stack([side, side], axis=1)


# ===================================================================== the problem class
@dataclass
class BALProblem:
    """A BAL problem.

    Attributes
    ----------
    cameras : (C, 9) float64
        ``rx ry rz tx ty tz f k1 k2`` per camera (see :data:`CAMERA_PARAMS`).
    points : (P, 3) float64
        Point coordinates.
    cam_idx : (K,) int64
        Camera index of each observation.
    pt_idx : (K,) int64
        Point index of each observation.
    observations : (K, 2) float64
        Measured ``(x, y)`` in px, origin at the image centre, y up.
    path : str or None
        File the problem was read from.
    """

    cameras: np.ndarray
    points: np.ndarray
    cam_idx: np.ndarray
    pt_idx: np.ndarray
    observations: np.ndarray
    path: str | None = None

    @property
    def n_cameras(self) -> int:
        return int(len(self.cameras))

    @property
    def n_points(self) -> int:
        return int(len(self.points))

    @property
    def n_observations(self) -> int:
        return int(len(self.observations))

    def validate(self) -> None:
        """Raise ``ValueError`` unless shapes, dtypes, index ranges and finiteness are consistent."""
        cams = np.asarray(self.cameras)
        pts = np.asarray(self.points)
        obs = np.asarray(self.observations)
        ci = np.asarray(self.cam_idx)
        pi = np.asarray(self.pt_idx)
        if cams.ndim != 2 or cams.shape[1] != 9:
            raise ValueError(f"cameras must be (C, 9), got {cams.shape}")
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must be (P, 3), got {pts.shape}")
        if obs.ndim != 2 or obs.shape[1] != 2:
            raise ValueError(f"observations must be (K, 2), got {obs.shape}")
        if ci.shape != (len(obs),) or pi.shape != (len(obs),):
            raise ValueError("cam_idx and pt_idx must be (K,) like observations")
        for name, a in (("cam_idx", ci), ("pt_idx", pi)):
            if len(a) and not np.issubdtype(a.dtype, np.integer):
                raise ValueError(f"{name} must be integers")
        if len(ci) and (ci.min() < 0 or ci.max() >= len(cams)):
            raise ValueError("cam_idx out of range")
        if len(pi) and (pi.min() < 0 or pi.max() >= len(pts)):
            raise ValueError("pt_idx out of range")
        for name, a in (("cameras", cams), ("points", pts), ("observations", obs)):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} contain non-finite values")


# ===================================================================== reading
def _obs_error(file, line, toks) -> InputError:
    """The first problem of one observation line."""
    if len(toks) != 4:
        return InputError(file, line, "observation",
                          f"expected 4 values (camera point x y), got {len(toks)}")
    for name, tok in zip(_OBS_FIELDS[:2], toks[:2]):
        if not _is_int_token(tok):
            return InputError(file, line, name, f"'{tok}' is not an integer index")
    for name, tok in zip(_OBS_FIELDS[2:], toks[2:]):
        if not _is_float_token(tok):
            return InputError(file, line, name, _float_problem(tok))
    raise AssertionError("no problem found")  # pragma: no cover


def _param_field(index: int, n_cameras: int) -> str:
    if index < 9 * n_cameras:
        c, k = divmod(index, 9)
        return f"camera {c} {CAMERA_PARAMS[k]}"
    p, k = divmod(index - 9 * n_cameras, 3)
    return f"point {p} {_POINT_PARAMS[k]}"


def read_bal(path) -> BALProblem:
    """Read a BAL problem (plain text, or bzip2 / gzip / xz compressed).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    BALProblem
        ``cameras (C, 9)``, ``points (P, 3)``, ``cam_idx (K,)``, ``pt_idx (K,)``,
        ``observations (K, 2)``, all float64 / int64.

    Raises
    ------
    InputError
        ``file:line: field: problem`` for a missing or corrupt file, a bad header, an
        observation line without exactly 4 values, a non-integer or out-of-range index, a
        non-number (NaN and inf included), a repeated (camera, point) pair, a truncated file
        (fewer values than the header announces) or extra data after the last point.
    """
    file = os.fspath(path)
    text = _read_text(file)
    lines = text.split("\n")
    if "_" in text or not text.isascii():  # characters float()/int() accept but BAL never holds
        _reject_unclean(file, lines)
    split = [ln.split() for ln in lines]
    n = len(split)
    _reject_long_tokens(file, split)

    # ---------------------------------------------------------------- header
    i = 0
    while i < n and not split[i]:
        i += 1
    if i == n:
        raise InputError(file, 1, "header", "the file is empty")
    htoks = split[i]
    hline = i + 1
    if len(htoks) != 3:
        raise InputError(file, hline, "header",
                         f"expected 3 values (num_cameras num_points num_observations), got {len(htoks)}")
    counts = []
    for name, tok in zip(("num_cameras", "num_points", "num_observations"), htoks):
        if not _is_int_token(tok) or int(tok) < 0:
            raise InputError(file, hline, name, f"'{tok}' is not a non-negative integer")
        if int(tok) > limits.MAX_COUNT:
            raise InputError(file, hline, name, f"{tok} is more than the limit of {limits.MAX_COUNT}")
        counts.append(int(tok))
    C, P, K = counts
    if K and (C == 0 or P == 0):
        raise InputError(file, hline, "header", f"{K} observations but {C} cameras and {P} points")

    # ---------------------------------------------------------------- observations
    obs_rows: list[int] = []
    i += 1
    while len(obs_rows) < K and i < n:
        if split[i]:
            obs_rows.append(i)
        i += 1
    if len(obs_rows) < K:
        last = obs_rows[-1] + 1 if obs_rows else hline
        bad = [r for r in obs_rows if len(split[r]) != 4]
        if bad:
            raise _obs_error(file, bad[0] + 1, split[bad[0]])
        raise InputError(file, last + 1, "observation",
                         f"file ends after {len(obs_rows)} of {K} observations (truncated)")
    toks = [split[r] for r in obs_rows]
    if any(len(t) != 4 for t in toks):
        r = next(r for r, t in zip(obs_rows, toks) if len(t) != 4)
        raise _obs_error(file, r + 1, split[r])
    try:
        cam_idx = np.array([int(t[0]) for t in toks], dtype=np.int64)
        pt_idx = np.array([int(t[1]) for t in toks], dtype=np.int64)
        obs = np.array([t[2:] for t in toks], dtype=float).reshape(K, 2)
        chunk_ok = bool(np.all(np.isfinite(obs)))
    except (ValueError, OverflowError):
        chunk_ok = False
    if not chunk_ok:
        for r, t in zip(obs_rows, toks):
            if not (_is_int_token(t[0]) and _is_int_token(t[1])
                    and _is_float_token(t[2]) and _is_float_token(t[3])):
                raise _obs_error(file, r + 1, t)
            for name, tok, size in (("camera", t[0], C), ("point", t[1], P)):
                if not 0 <= int(tok) < size:  # an index too large for int64
                    raise InputError(file, r + 1, name, f"index {tok} out of range 0..{size - 1}")
        raise AssertionError("unlocated parse error")  # pragma: no cover
    if K:
        bad = np.flatnonzero(np.any(np.abs(obs) > MAX_CENTRED_PX, axis=1))
        if len(bad):
            k = int(bad[0])
            a = int(np.abs(obs[k, 1]) > MAX_CENTRED_PX)
            raise InputError(file, obs_rows[k] + 1, _OBS_FIELDS[2 + a],
                             f"{obs[k, a]!r} px is outside ±{MAX_CENTRED_PX} px (the largest image)")
        bad = np.flatnonzero((cam_idx < 0) | (cam_idx >= C))
        if len(bad):
            k = int(bad[0])
            raise InputError(file, obs_rows[k] + 1, "camera",
                             f"index {cam_idx[k]} out of range 0..{C - 1}")
        bad = np.flatnonzero((pt_idx < 0) | (pt_idx >= P))
        if len(bad):
            k = int(bad[0])
            raise InputError(file, obs_rows[k] + 1, "point",
                             f"index {pt_idx[k]} out of range 0..{P - 1}")
        key = cam_idx * P + pt_idx
        order = np.argsort(key, kind="stable")
        dup = np.flatnonzero(key[order][1:] == key[order][:-1])
        if len(dup):
            later = order[1:][dup]          # each duplicate's later occurrence …
            k = int(later.min())            # … the first such in the file
            first = int(order[np.searchsorted(key[order], key[k])])
            raise InputError(file, obs_rows[k] + 1, "point",
                             f"camera {cam_idx[k]} observes point {pt_idx[k]} twice "
                             f"(first on line {obs_rows[first] + 1})")

    # ---------------------------------------------------------------- parameters
    M = 9 * C + 3 * P
    prow = [r for r in range(i, n) if split[r]]
    ptoks = [tok for r in prow for tok in split[r]]
    if len(ptoks) < M:
        last = prow[-1] + 1 if prow else (obs_rows[-1] + 1 if obs_rows else hline)
        # report a bad token before the truncation if there is one
        _check_param_tokens(file, ptoks, prow, split, C)
        raise InputError(file, last + 1, _param_field(len(ptoks), C),
                         f"file ends after {len(ptoks)} of {M} camera and point values (truncated)")
    if len(ptoks) > M:
        # the line holding token M
        cum = np.cumsum([len(split[r]) for r in prow])
        r = prow[int(np.searchsorted(cum, M, side="right"))]
        _check_param_tokens(file, ptoks[:M], prow, split, C)
        extra = ptoks[M]
        raise InputError(file, r + 1, "end of file",
                         f"unexpected data '{extra}' after the last point "
                         f"({len(ptoks) - M} extra values)")
    try:
        vals = np.array(ptoks, dtype=float)
        ok = bool(np.all(np.isfinite(vals)))
    except (ValueError, OverflowError):
        ok = False
    if not ok:
        _check_param_tokens(file, ptoks, prow, split, C)
        raise AssertionError("unlocated parse error")  # pragma: no cover
    _check_param_ranges(file, vals, prow, split, C)
    cameras = vals[:9 * C].reshape(C, 9)
    points = vals[9 * C:].reshape(P, 3)
    return BALProblem(cameras, points, cam_idx, pt_idx, obs, path=file)


#: bound of |value| per camera parameter (rotation vector [rad], t [m], f [px], k1, k2) of
#: :func:`read_bal`; points within ±``limits.MAX_COORDINATE`` m
_CAMERA_BOUNDS = np.array([1e3] * 3 + [limits.MAX_COORDINATE] * 3
                          + [limits.MAX_F_FACTOR * limits.MAX_IMAGE_SIDE] + [limits.MAX_DISTORTION] * 2)


def _check_param_ranges(file, vals, prow, split, C) -> None:
    """Raise for the first camera or point value beyond its bound, or a zero focal length."""
    bound = np.concatenate([np.tile(_CAMERA_BOUNDS, C), np.full(len(vals) - 9 * C, limits.MAX_COORDINATE)])
    bad = np.abs(vals) > bound
    bad[6:9 * C:9] |= vals[6:9 * C:9] == 0
    if not bad.any():
        return
    k = int(np.flatnonzero(bad)[0])
    cum = np.cumsum([len(split[r]) for r in prow])
    line = prow[int(np.searchsorted(cum, k, side="right"))] + 1
    problem = (f"{vals[k]!r} is outside ±{bound[k]:g}" if vals[k] != 0
               else "a focal length of 0 is not a camera")
    raise InputError(file, line, _param_field(k, C), problem)


def _reject_long_tokens(file, split) -> None:
    """Raise for the first token longer than ``limits.MAX_NUMBER_CHARS`` (the fast numpy
    parse would accept it)."""
    if max((len(t) for toks in split for t in toks), default=0) <= limits.MAX_NUMBER_CHARS:
        return
    for number, toks in enumerate(split, start=1):
        for tok in toks:
            if len(tok) > limits.MAX_NUMBER_CHARS:
                raise InputError(file, number, "value", limits.number_problem(tok))


def _reject_unclean(file, lines) -> None:
    """Raise for the first line holding ``_`` or a non-ASCII character."""
    for number, ln in enumerate(lines, start=1):
        for ch in ln:
            if ch == "_" or not ch.isascii():
                raise InputError(file, number, "character",
                                 f"unexpected character {ch!r} (a BAL file holds ASCII numbers only)")


def _check_param_tokens(file, ptoks, prow, split, C) -> None:
    """Raise for the first non-number among the parameter tokens (slow path)."""
    k = 0
    for r in prow:
        for tok in split[r]:
            if k >= len(ptoks):
                return
            if not _is_float_token(tok):
                raise InputError(file, r + 1, _param_field(k, C), _float_problem(tok))
            k += 1


# ===================================================================== writing
def write_bal(problem: BALProblem, path) -> None:
    """Write a BAL problem (atomically; ``.bz2`` / ``.gz`` / ``.xz`` names are compressed).

    Floats are written with ``repr``, so :func:`read_bal` reads back identical arrays.
    Layout as in the BAL distribution: header, one observation per line, then one camera or
    point value per line.

    Raises
    ------
    ValueError
        Inconsistent shapes, indices out of range or non-finite values (nothing is written).
    """
    problem.validate()
    cams = np.asarray(problem.cameras, dtype=float)
    pts = np.asarray(problem.points, dtype=float)
    obs = np.asarray(problem.observations, dtype=float)
    out = [f"{len(cams)} {len(pts)} {len(obs)}"]
    out.extend(f"{int(c)} {int(p)} {x!r} {y!r}"
               for c, p, x, y in zip(problem.cam_idx.tolist(), problem.pt_idx.tolist(),
                                     obs[:, 0].tolist(), obs[:, 1].tolist()))
    out.extend(map(repr, cams.ravel().tolist()))
    out.extend(map(repr, pts.ravel().tolist()))
    _atomic_write({os.fspath(path): "\n".join(out) + "\n"})


# ===================================================================== the model
def _rotations(rotvecs) -> np.ndarray:
    """``(C, 3)`` rotation vectors → ``(C, 3, 3)`` matrices (Rodrigues, vectorised)."""
    v = np.asarray(rotvecs, dtype=float).reshape(-1, 3)
    th = np.linalg.norm(v, axis=1)
    out = np.empty((len(v), 3, 3))
    small = th < 1e-8
    for c in np.flatnonzero(small):
        out[c] = matrix_from_rotvec(v[c])
    big = ~small
    if big.any():
        w = v[big] / th[big, None]
        Kx = np.zeros((int(big.sum()), 3, 3))
        Kx[:, 0, 1], Kx[:, 0, 2] = -w[:, 2], w[:, 1]
        Kx[:, 1, 0], Kx[:, 1, 2] = w[:, 2], -w[:, 0]
        Kx[:, 2, 0], Kx[:, 2, 1] = -w[:, 1], w[:, 0]
        s = np.sin(th[big])[:, None, None]
        c1 = (1.0 - np.cos(th[big]))[:, None, None]
        out[big] = np.eye(3) + s * Kx + c1 * (Kx @ Kx)
    return out


def _camera_points(cameras, points, cam_idx, pt_idx) -> np.ndarray:
    """Camera-frame coordinates ``P = R X + t`` per observation, ``(K, 3)``."""
    cameras = np.asarray(cameras, dtype=float).reshape(-1, 9)
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    ci = np.asarray(cam_idx, dtype=np.int64)
    pi = np.asarray(pt_idx, dtype=np.int64)
    R = _rotations(cameras[:, :3])
    return np.einsum("kij,kj->ki", R[ci], points[pi]) + cameras[ci, 3:6]


def bal_project(cameras, points, cam_idx, pt_idx) -> np.ndarray:
    """Predicted observations of the BAL model.

    Parameters
    ----------
    cameras : (C, 9) float
        ``rx ry rz tx ty tz f k1 k2``.
    points : (P, 3) float
    cam_idx, pt_idx : (K,) int

    Returns
    -------
    (K, 2) float64
        ``f · (1 + k1 |p|² + k2 |p|⁴) · p`` with ``p = −P[:2] / P[2]``, ``P = R(r) X + t``
        (centre origin, y up).
    """
    cameras = np.asarray(cameras, dtype=float).reshape(-1, 9)
    ci = np.asarray(cam_idx, dtype=np.int64)
    Pc = _camera_points(cameras, points, cam_idx, pt_idx)
    with np.errstate(divide="ignore", invalid="ignore"):
        p = -Pc[:, :2] / Pc[:, 2:3]
    r2 = np.einsum("ki,ki->k", p, p)
    f, k1, k2 = cameras[ci, 6], cameras[ci, 7], cameras[ci, 8]
    s = 1.0 + r2 * (k1 + k2 * r2)
    return (f * s)[:, None] * p


def bal_residuals(problem: BALProblem) -> np.ndarray:
    """Residuals ``predicted − observed`` ``(K, 2)`` in px."""
    return bal_project(problem.cameras, problem.points, problem.cam_idx,
                       problem.pt_idx) - problem.observations


def bal_cost(problem: BALProblem) -> float:
    """The BAL / Ceres cost ``½ Σ |predicted − observed|²`` (px²)."""
    r = bal_residuals(problem)
    return 0.5 * float(np.einsum("ki,ki->", r, r))


def bal_points_in_front(problem: BALProblem) -> np.ndarray:
    """Boolean mask ``(K,)``: the observed point is in front of its camera (``P[2] < 0``)."""
    Pc = _camera_points(problem.cameras, problem.points, problem.cam_idx, problem.pt_idx)
    return Pc[:, 2] < 0


# ===================================================================== conversion
def bal_to_project(problem: BALProblem, image_sizes=None) -> tuple[Project, dict]:
    """Convert a BAL problem to an engine :class:`~engine.project.Project`.

    Camera ``c`` becomes camera and image ``str(c)`` (one camera per image, as in BAL);
    point ``j`` becomes tie point ``str(j)`` with its XYZ; every observation becomes an
    :class:`~engine.project.Observation` in our pixel convention.

    Parameters
    ----------
    problem : BALProblem
    image_sizes : (C, 2) int, optional
        ``(W, H)`` per camera; default :func:`nominal_image_sizes`.

    Returns
    -------
    project : Project
        ``Camera(f = |f|, cx = W/2, cy = H/2, k1, k2)``; ``Image.X0 = −R(r)ᵀ t``,
        ``Image.opk`` of ``R(r)ᵀ``; ``uv = (x + W/2, H/2 − y)``.
    extras : dict
        ``"sizes"``: ``(C, 2)`` int64 frame sizes used; ``"flipped"``: ``(C,)`` bool, cameras
        whose negative f was converted by a rotation of π about the camera axis;
        ``"image_ids"`` / ``"point_ids"``: lists of the ids in BAL order.

    Raises
    ------
    ValueError
        A camera with ``f = 0`` or an invalid problem.
    """
    problem.validate()
    C = problem.n_cameras
    sizes = (nominal_image_sizes(problem.cam_idx, problem.observations, C) if image_sizes is None
             else np.asarray(image_sizes, dtype=np.int64).reshape(C, 2))
    R_all = _rotations(problem.cameras[:, :3])
    prj = Project()
    flipped = np.zeros(C, dtype=bool)
    image_ids = [str(c) for c in range(C)]
    for c in range(C):
        rx, ry, rz, tx, ty, tz, f, k1, k2 = problem.cameras[c].tolist()
        if f == 0:
            raise ValueError(f"BAL camera {c} has f = 0")
        flipped[c] = f < 0
        fa, opk, X0 = _snavely_to_ours(R_all[c], np.array([tx, ty, tz]), f)
        W, H = int(sizes[c, 0]), int(sizes[c, 1])
        cid = image_ids[c]
        prj.cameras[cid] = Camera(cid, W, H, fa, W / 2.0, H / 2.0, k1=k1, k2=k2)
        prj.images[cid] = Image(cid, cid, X0=X0, opk=opk)
    point_ids = [str(j) for j in range(problem.n_points)]
    for j, X in zip(point_ids, problem.points):
        prj.points[j] = ObjectPoint(j, np.array(X, dtype=float), role="tie")
    half = sizes / 2.0
    u = problem.observations[:, 0] + half[problem.cam_idx, 0]
    v = half[problem.cam_idx, 1] - problem.observations[:, 1]
    prj.observations = [Observation(image_ids[c], point_ids[p], np.array([a, b]))
                        for c, p, a, b in zip(problem.cam_idx.tolist(), problem.pt_idx.tolist(),
                                              u.tolist(), v.tolist())]
    prj.path = problem.path
    return prj, {"sizes": sizes, "flipped": flipped, "image_ids": image_ids, "point_ids": point_ids}


def project_to_bal(project: Project, images=None) -> tuple[BALProblem, dict]:
    """Convert a project to a BAL problem (the inverse of :func:`bal_to_project`).

    Every image becomes a BAL camera (BAL has one camera per image).  Points with XYZ that
    are observed in one of the images become BAL points; observations of points without XYZ
    are left out.  ``x = u − cx``, ``y = cy − v``.

    Parameters
    ----------
    project : Project
    images : sequence of str, optional
        Image ids to export, in this order (default: all, in project order).

    Returns
    -------
    problem : BALProblem
    extras : dict
        ``"image_ids"``, ``"point_ids"``: the ids of BAL cameras and points in order.

    Raises
    ------
    ValueError
        An image is not oriented, or its camera has k3, p1, p2, b1 or b2 ≠ 0 (not
        representable in the BAL model).
    """
    image_ids = list(project.images) if images is None else list(images)
    cams = np.zeros((len(image_ids), 9))
    index = {}
    for c, iid in enumerate(image_ids):
        img = project.images[iid]
        if not img.oriented:
            raise ValueError(f"image {iid!r} is not oriented")
        cam = project.cameras[img.camera]
        for name in ("k3", "p1", "p2", "b1", "b2"):
            if getattr(cam, name) != 0:
                raise ValueError(f"camera {cam.id!r}: {name} = {getattr(cam, name)} cannot be "
                                 "represented in the BAL model (f, k1, k2 only)")
        Rcw, t = _ours_to_snavely(img)
        cams[c] = [*rotvec_from_matrix(Rcw), *t, cam.f, cam.k1, cam.k2]
        index[iid] = c
    obs, ci, pids = [], [], []
    for o in project.observations:
        if o.image not in index:
            continue
        pt = project.points.get(o.point)
        if pt is None or pt.XYZ is None:
            continue
        cam = project.camera_of(o.image)
        obs.append((o.uv[0] - cam.cx, cam.cy - o.uv[1]))
        ci.append(index[o.image])
        pids.append(o.point)
    used = set(pids)
    point_ids = [p for p in project.points if p in used]
    pindex = {p: j for j, p in enumerate(point_ids)}
    points = np.array([project.points[p].XYZ for p in point_ids], dtype=float).reshape(-1, 3)
    problem = BALProblem(cams, points, np.array(ci, dtype=np.int64),
                         np.array([pindex[p] for p in pids], dtype=np.int64),
                         np.array(obs, dtype=float).reshape(-1, 2))
    return problem, {"image_ids": image_ids, "point_ids": point_ids}
