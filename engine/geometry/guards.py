"""Numerical guards of the solvers: inputs finite and in range, weights from σ, singular systems,
finite outputs.

Every solver of the engine (intersection, DLT, resection, relative/absolute orientation, the
bundle) checks its numbers with these helpers, so that a value the floating-point solution
cannot carry ends in a named :class:`engine.errors.IllConditionedError` (a
:class:`~engine.errors.DegenerateGeometryError`, exit code 3) whose message names the camera
parameter, image or point involved, instead of a ``LinAlgError``, a ``ZeroDivisionError`` or a
NaN in a result.

The bounds (module constants) are far beyond any real photogrammetric value; they only cut off
what float64 cannot solve:

* :data:`SIGMA_MIN`: a standard deviation below it (in any unit: px, m, rad) gives a weight
  ``1/σ² > 1e24`` that swamps the other observations' digits; σ must be finite.
* :data:`MAX_COORD`: object coordinates and projection centres, |value| ≤ 1e12 (of the
  coordinate unit).
* camera: ``f`` within ``[1e-4, 1e4] · max(width, height)``; the principal point at most
  ``1e3 · max(width, height)`` from the image centre; ``|k1|, |k2|, |k3|, |p1|, |p2|`` ≤ 1e4;
  ``|b1|, |b2|`` ≤ ``f / 2``.  A camera without a frame size (width or height 0) is checked
  only for ``f > 0`` and finite values.
* image measurements: finite and at most one frame size (``max(width, height)``) outside the
  frame (:data:`FRAME_MARGIN`).
* systems: a normal matrix with non-finite entries, or whose scaled condition number exceeds
  :data:`MAX_CONDITION`, is singular (:func:`check_normal_matrix` names the parameters of its
  weakest direction).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import IllConditionedError, InputError

__all__ = ["SIGMA_MIN", "MAX_COORD", "MAX_CONDITION", "FRAME_MARGIN", "F_RANGE", "PP_RANGE",
           "MAX_DISTORTION", "check_sigma", "check_finite", "check_coordinates", "camera_problem",
           "check_camera", "check_pixels", "check_normal_matrix", "weak_parameters", "check_result",
           "safe_inv", "LazyNames", "nonfinite_path", "check_nonfinite", "paired_points", "coordinate_weights",
           "input_vector3"]

#: smallest standard deviation a solver accepts (any unit); 1/σ² stays ≤ 1e24
SIGMA_MIN = 1e-12
#: largest |coordinate| of an object point or projection centre
MAX_COORD = 1e12
#: largest condition number of a (diagonally scaled) normal matrix
MAX_CONDITION = 1e14
#: image measurements may lie this many frame sizes (max(width, height)) outside the frame
FRAME_MARGIN = 1.0
#: principal distance range relative to max(width, height)
F_RANGE = (1e-4, 1e4)
#: largest distance of the principal point from the image centre relative to max(width, height)
PP_RANGE = 1e3
#: largest |k1|, |k2|, |k3|, |p1|, |p2|
MAX_DISTORTION = 1e4


class LazyNames:
    """Row names built on demand (``fn(k) -> str`` for row k of n): messages name a few rows
    without formatting a name for every observation of a large block."""

    def __init__(self, fn, n: int):
        self._fn, self._n = fn, int(n)

    def __len__(self):
        return self._n

    def __getitem__(self, k):
        return self._fn(int(k))


def _rows(a):
    """``a`` as a 2-D array of rows (a scalar is one row of one value)."""
    return a.reshape(len(a), int(np.prod(a.shape[1:]))) if a.ndim else a.reshape(1, 1)


def _names(names, idx, limit=5) -> str:
    idx = list(idx)
    shown = [str(names[i]) if names is not None and i < len(names) else str(i) for i in idx[:limit]]
    more = f" and {len(idx) - limit} more" if len(idx) > limit else ""
    return ", ".join(shown) + more


def check_sigma(sigma, what: str, names=None, allow_inf: bool = False, allow_zero: bool = False) -> np.ndarray:
    """Standard deviations as a float array, checked against :data:`SIGMA_MIN`.

    Parameters
    ----------
    sigma : array_like (N,) or (N, k)
        σ per observation (row).
    what : str
        What they belong to, e.g. ``"image observation"``; with ``names`` each bad row is named
        ``"<what> <name>"``.
    names : sequence of str, optional
        Name of each row.
    allow_inf : bool
        ``inf`` (and NaN) mark an unobserved component (control coordinates).
    allow_zero : bool
        0 marks a fixed component (control coordinates, distances).

    Raises
    ------
    IllConditionedError
        A σ is non-finite (unless allowed), negative, or positive and below :data:`SIGMA_MIN`.
    """
    s = np.asarray(sigma, dtype=float)
    s2 = _rows(s)
    bad = np.zeros(s2.shape, dtype=bool)
    with np.errstate(invalid="ignore"):
        if not allow_inf:
            bad |= ~np.isfinite(s2)
        bad |= s2 < 0
        bad |= (s2 < SIGMA_MIN) & ~((s2 == 0) & allow_zero)
    bad &= ~(allow_inf & ~np.isfinite(s2))
    rows = np.flatnonzero(np.any(bad, axis=1))
    if len(rows):
        v = s2[rows[0]][bad[rows[0]]][0]
        raise IllConditionedError(
            f"{what} {_names(names, rows)}: σ = {v:g} is not usable (σ must be finite and ≥ {SIGMA_MIN:g}"
            f"{', or 0 for fixed' if allow_zero else ''}): the weight 1/σ² would swamp or overflow "
            "the normal equations")
    return s


def check_finite(values, what: str, names=None, limit: float | None = None) -> np.ndarray:
    """``values`` as a float array whose rows are all finite (and ``|v| ≤ limit`` when given).

    Raises :class:`IllConditionedError` naming the first bad rows ``"<what> <name>"``.
    """
    a = np.asarray(values, dtype=float)
    a2 = _rows(a)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(a2)
        if limit is not None:
            bad |= np.abs(a2) > limit
    rows = np.flatnonzero(np.any(bad, axis=1))
    if len(rows):
        v = a2[rows[0]][bad[rows[0]]][0]
        rng = f"finite and |value| ≤ {limit:g}" if limit is not None else "finite"
        raise IllConditionedError(f"{what} {_names(names, rows)}: value {v:g} is not usable (must be {rng})")
    return a


def check_coordinates(XYZ, what: str, names=None) -> np.ndarray:
    """Object coordinates / projection centres (N, 3): finite, ``|value| ≤ MAX_COORD``."""
    return check_finite(XYZ, what, names, MAX_COORD)


def camera_problem(cam) -> str | None:
    """The first interior-orientation value of ``cam`` out of the solvers' range, as
    ``"camera <id>: <param> = <value> …"``, or None when the camera is usable."""
    from .camera import IO_PARAMS

    vals = dict(zip(IO_PARAMS, cam.params()))
    for k, v in vals.items():
        if not np.isfinite(v):
            return f"camera {cam.id}: {k} = {v} is not finite"
    f = vals["f"]
    if not f > 0:
        return f"camera {cam.id}: f = {f:g} must be positive"
    D = float(max(cam.width or 0, cam.height or 0))
    if D > 0:
        if not F_RANGE[0] * D <= f <= F_RANGE[1] * D:
            return (f"camera {cam.id}: f = {f:g} px is outside [{F_RANGE[0] * D:g}, {F_RANGE[1] * D:g}] "
                    f"({F_RANGE[0]:g}…{F_RANGE[1]:g} × the frame size {D:g} px)")
        for k, c in (("cx", cam.width / 2.0), ("cy", cam.height / 2.0)):
            if abs(vals[k] - c) > PP_RANGE * D:
                return (f"camera {cam.id}: {k} = {vals[k]:g} px lies more than {PP_RANGE:g} frame sizes "
                        "from the image centre")
    for k in ("k1", "k2", "k3", "p1", "p2"):
        if abs(vals[k]) > MAX_DISTORTION:
            return f"camera {cam.id}: {k} = {vals[k]:g} is outside ±{MAX_DISTORTION:g}"
    for k in ("b1", "b2"):
        if abs(vals[k]) > 0.5 * f:
            return f"camera {cam.id}: {k} = {vals[k]:g} px exceeds f/2 = {0.5 * f:g} px"
    return None


def check_camera(cam):
    """Raise :class:`IllConditionedError` when :func:`camera_problem` finds a value; returns ``cam``."""
    msg = camera_problem(cam)
    if msg:
        raise IllConditionedError(msg)
    return cam


def check_pixels(cam, uv, what: str, names=None) -> np.ndarray:
    """Image measurements (N, 2) of ``cam``: finite and at most :data:`FRAME_MARGIN` frame sizes
    outside the frame (no range check when the camera has no frame size)."""
    uv = check_finite(np.asarray(uv, float).reshape(-1, 2), what, names)
    D = float(max(cam.width or 0, cam.height or 0))
    if D > 0 and len(uv):
        m = FRAME_MARGIN * D
        bad = (uv[:, 0] < -m) | (uv[:, 0] > cam.width + m) | (uv[:, 1] < -m) | (uv[:, 1] > cam.height + m)
        rows = np.flatnonzero(bad)
        if len(rows):
            u, v = uv[rows[0]]
            raise IllConditionedError(
                f"{what} {_names(names, rows)}: pixel ({u:g}, {v:g}) lies more than {FRAME_MARGIN:g} frame "
                f"size(s) outside the {cam.width}×{cam.height} frame of camera {cam.id}")
    return uv


def weak_parameters(N, names, k: int = 4) -> list:
    """Names of the parameters taking part in the weakest direction of the symmetric matrix ``N``
    (the eigenvector of the smallest eigenvalue of the diagonally scaled matrix), largest first;
    parameters with a zero diagonal come first."""
    N = np.asarray(N, float)
    d = np.diag(N).copy()
    zero = np.flatnonzero(~(d > 0) | ~np.isfinite(d))
    if len(zero):
        return [names[i] for i in zero[:k]]
    s = 1.0 / np.sqrt(d)
    Ns = N * s[:, None] * s[None, :]
    if not np.all(np.isfinite(Ns)):
        rows = np.flatnonzero(~np.all(np.isfinite(Ns), axis=1))
        return [names[i] for i in rows[:k]]
    _, V = np.linalg.eigh(Ns)
    v = np.abs(V[:, 0])
    order = np.argsort(-v)
    return [names[i] for i in order[:k] if v[i] > 0.2 * v[order[0]]]


def check_normal_matrix(N, names, what: str, cls=IllConditionedError, max_condition: float = MAX_CONDITION):
    """Raise ``cls`` when the normal matrix ``N`` (n, n) is non-finite or its diagonally scaled
    condition number exceeds ``max_condition``; the message names the weakest parameters.

    Returns the scaled condition number."""
    N = np.asarray(N, float)
    if not np.all(np.isfinite(N)):
        rows = np.flatnonzero(~np.all(np.isfinite(N), axis=1))
        raise cls(f"{what}: the normal matrix is not finite (parameters {_names(names, rows)})")
    d = np.diag(N)
    if not np.all(d > 0):
        rows = np.flatnonzero(~(d > 0))
        raise cls(f"{what}: the normal matrix is singular: parameters {_names(names, rows)} are not determined")
    s = 1.0 / np.sqrt(d)
    ev = np.linalg.eigvalsh(N * s[:, None] * s[None, :])
    cond = float(ev[-1] / ev[0]) if ev[0] > 0 else np.inf
    if not cond <= max_condition:
        raise cls(f"{what}: the normal matrix is singular or ill-conditioned (condition {cond:.3g} > "
                  f"{max_condition:.0e}); weakest parameters: {', '.join(map(str, weak_parameters(N, names)))}")
    return cond


def safe_inv(N, names, what: str, cls=IllConditionedError) -> np.ndarray:
    """Inverse of a symmetric normal matrix, checked (:func:`check_normal_matrix`) first."""
    check_normal_matrix(N, names, what, cls)
    Q = np.linalg.inv(N)
    check_result(what + ": covariance", Q=Q)
    return Q


def check_result(what: str, **arrays):
    """Raise :class:`IllConditionedError` when any of the named arrays / numbers (None is
    skipped) has a non-finite entry: a result never carries NaN or inf."""
    for name, a in arrays.items():
        if a is None:
            continue
        a = np.asarray(a, dtype=float)
        if not np.all(np.isfinite(a)):
            raise IllConditionedError(f"{what}: the solution is not finite ({name})")


def nonfinite_path(obj, path: str = "") -> str | None:
    """Where the nested result ``obj`` (dicts, lists, tuples, numbers, numpy arrays, objects with
    ``to_dict()``, other dataclasses field by field) holds a non-finite float, as
    ``"points.P17.sX"``; None when every number is finite."""
    if hasattr(obj, "to_dict") and not isinstance(obj, dict):
        obj = obj.to_dict()
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        for k, v in obj.items():
            found = nonfinite_path(v, f"{path}.{k}" if path else str(k))
            if found:
                return found
        return None
    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            found = nonfinite_path(v, f"{path}[{i}]")
            if found:
                return found
        return None
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "fc" and not np.all(np.isfinite(obj)):
            return path
        if obj.dtype == object:
            return nonfinite_path(obj.tolist(), path)
        return None
    if isinstance(obj, (float, np.floating)) and not np.isfinite(obj):
        return path
    return None


def check_nonfinite(obj, what: str):
    """Raise :class:`IllConditionedError` when :func:`nonfinite_path` finds a non-finite number."""
    where = nonfinite_path(obj)
    if where is not None:
        raise IllConditionedError(f"{what}: the solution is not finite ({where})")
    return obj


def paired_points(a, b, name_a: str, name_b: str, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Two float arrays of the same N points, ``(N, dim)`` each (e.g. model and object
    coordinates); :class:`engine.errors.InputError` naming the argument otherwise."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != dim:
        raise InputError("<input>", None, name_a, f"expected shape (N, {dim}), got {a.shape}")
    if b.shape != a.shape:
        raise InputError("<input>", None, name_b, f"shape {b.shape} differs from {name_a} {a.shape}")
    return a, b


def coordinate_weights(weights, n: int, dim: int) -> np.ndarray:
    """Per-coordinate weights ``(n, dim)`` (a copy) from None (all 1), one per point ``(n,)``
    or ``(n, dim)``; :class:`engine.errors.InputError` for a wrong shape or negative /
    non-finite weights."""
    if weights is None:
        return np.ones((n, dim))
    W = np.asarray(weights, dtype=np.float64)
    if W.shape == (n,):
        W = np.repeat(W[:, None], dim, axis=1)
    elif W.shape != (n, dim):
        raise InputError("<input>", None, "weights", f"expected shape ({n},) or ({n}, {dim}), got {W.shape}")
    if not np.all(np.isfinite(W)) or np.any(W < 0):
        raise InputError("<input>", None, "weights", "weights must be finite and >= 0")
    return W.copy()


def input_vector3(p, name: str, what: str = "numbers") -> np.ndarray:
    """``p`` as a ``(3,)`` float64 array of finite values, else ``InputError("<input>", None,
    name, "expected 3 finite <what>, got …")`` (a point or direction given by a caller)."""
    a = np.asarray(p, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError("<input>", None, name, f"expected 3 finite {what}, got {p!r}")
    return a
