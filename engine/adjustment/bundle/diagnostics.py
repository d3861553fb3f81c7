"""Warnings about the calibration parameters of an adjusted bundle
(:attr:`engine.adjustment.bundle.BundleResult.parameter_warnings`).

Two kinds, both from the cofactor matrix ``Q`` of the reduced system (the camera-side
unknowns; the object points are eliminated) scaled by σ0²:

* ``"correlation"`` — a calibration parameter (an estimated IO parameter or a lever-arm
  component) correlated with another calibration parameter, or with the exterior
  orientations, at ``|ρ| > CORRELATION_WARNING``.  Between two calibration parameters every
  pair is reported.  Against the exterior orientation only when it is block-wide: every
  image has an EO unknown above the limit (then the worst one is named).  One image's
  rotation and the principal point (or its height and f) are always strongly correlated for a
  narrow-angle camera (|ρ| ≈ 0.95–0.99 for half of the images of a good convergent ring), and
  the block separates them through the other images; such correlations are not reported.
* ``"undetermined"`` — an estimated calibration parameter whose σ exceeds its value
  (``|x| < σ``): the block does not determine it (meaningful for the distortion, affinity and
  lever-arm terms, whose values are small).

Every entry is a dict ``{"kind", "parameters", "values", "sigmas", "correlation", "message"}``:
``parameters`` are the names of :func:`engine.adjustment.bundle.problem.param_names`
(``"camera c1: cx"``, ``"image I03: δφ"``, …), ``values`` and ``sigmas`` their adjusted value
and σ (IO in pixels or unitless as in :data:`engine.geometry.camera.IO_PARAMS`, lever arm and
X0 in metres, rotation increments None), ``correlation`` ρ (None for ``undetermined``) and
``message`` the line shown to the user (also in ``BundleResult.warnings``).
"""
from __future__ import annotations

import numpy as np

from ...geometry.camera import IO_PARAMS
from .problem import BundleProblem, param_names

__all__ = ["CORRELATION_WARNING", "parameter_warnings"]

#: |ρ| above which a correlation of a calibration parameter is reported
CORRELATION_WARNING = 0.95


def _calibration_columns(prob: BundleProblem) -> tuple[list[int], list]:
    """Columns of the estimated IO parameters and lever arms, and their values."""
    cols, values = [], []
    for c in range(len(prob.camera_ids)):
        for j in range(len(IO_PARAMS)):
            if prob.io_col[c, j] >= 0:
                cols.append(int(prob.io_col[c, j]))
                values.append(float(prob.io[c, j]))
        for a in range(3):
            if prob.lever_col[c, a] >= 0:
                cols.append(int(prob.lever_col[c, a]))
                values.append(float(prob.lever[c, a]))
    return cols, values


def _column_values(prob: BundleProblem) -> list:
    """Value of every reduced column where it has one (X0, IO, lever arm), else None."""
    out = [None] * prob.n_red
    for n in range(len(prob.image_ids)):
        for a in range(3):
            if prob.eo_col[n, a] >= 0:
                out[prob.eo_col[n, a]] = float(prob.X0[n, a])
    cols, values = _calibration_columns(prob)
    for k, v in zip(cols, values):
        out[k] = v
    return out


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def parameter_warnings(prob: BundleProblem, Q: np.ndarray, s2: float,
                       threshold: float = CORRELATION_WARNING) -> list[dict]:
    """Correlation and determinability warnings of the calibration parameters.

    Parameters
    ----------
    prob : BundleProblem
        The adjusted problem.
    Q : (n_red, n_red) ndarray
        Cofactor matrix of the reduced unknowns in the chosen datum.
    s2 : float
        σ0² (1 without redundancy).
    threshold : float
        |ρ| above which a correlation is reported.

    Returns
    -------
    list of dict
        See the module docstring; empty when nothing is estimated.
    """
    cal, _ = _calibration_columns(prob)
    if not cal or Q is None or Q.size == 0:
        return []
    names = param_names(prob)
    values = _column_values(prob)
    sd = np.sqrt(np.maximum(np.diag(Q), 0.0) * s2)
    safe = np.where(sd > 0, sd, np.inf)
    out = []

    def entry(kind, idx, rho, message):
        return {"kind": kind, "parameters": [names[i] for i in idx], "values": [values[i] for i in idx],
                "sigmas": [float(sd[i]) for i in idx], "correlation": None if rho is None else float(rho),
                "message": message}

    def pv(i):
        return f"{names[i]} ({_fmt(values[i])} ± {_fmt(float(sd[i]))})"

    cal_set = set(cal)
    owner = -np.ones(prob.n_red, dtype=int)  # image of each EO column
    for n in range(len(prob.image_ids)):
        m = prob.eo_col[n] >= 0
        owner[prob.eo_col[n][m]] = n
    other = np.array([k for k in range(prob.n_red) if k not in cal_set and owner[k] >= 0], dtype=int)
    n_img = len(prob.image_ids)
    for i in cal:  # σ larger than the value
        if sd[i] > 0 and abs(values[i]) < sd[i]:
            out.append(entry("undetermined", [i], None,
                             f"{names[i]} = {_fmt(values[i])} with σ {_fmt(float(sd[i]))} (|value| < σ): "
                             "the block does not determine it"))
    for a, i in enumerate(cal):
        rho = s2 * Q[i] / (safe[i] * safe)
        for j in cal[a + 1:]:  # calibration – calibration: every pair
            if abs(rho[j]) > threshold:
                out.append(entry("correlation", [i, j], rho[j],
                                 f"high correlation {rho[j]:+.3f} between {pv(i)} and {pv(j)}: the block "
                                 "cannot separate them"))
        if other.size:  # calibration – exterior orientation: only when it holds for every image
            r = np.abs(rho[other])
            hi = np.unique(owner[other[r > threshold]])
            if n_img >= 2 and hi.size == n_img:
                k = int(other[np.argmax(r)])
                out.append(entry("correlation", [i, k], rho[k],
                                 f"high correlation {rho[k]:+.3f} between {pv(i)} and {names[k]} "
                                 f"(|ρ| > {threshold:g} with the exterior orientation of {hi.size} of {n_img} "
                                 "images)"))
    return out
