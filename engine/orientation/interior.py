"""Fiducial-mark interior orientation of scanned (film) photographs (seed 76-100).

Film shrinks and the scanner (or comparator) adds its own scale, rotation and offset; the
regular part of these effects is removed by a 2D transformation fitted to the fiducial marks,
whose calibrated photo coordinates are known from the camera calibration certificate (seed
76-88: "srážka materiálu … pravidelná (afinní tr., rámové značky)"; irregular shrinkage needs a
réseau).  The affine model is the classical choice; the similarity (no differential shrinkage)
and projective (film not flat in the scanner) models are offered as alternatives.

Direction of the fitted transformation
--------------------------------------
The transformation is fitted **calibrated photo-mm → measured** (source = calibrated, error
free; target = measured, observed), the way the published reference solution
(pyBundleBlock ``AffineLSQ``) is expressed::

    x_meas = a0 + a1 x_mm + a2 y_mm        y_meas = b0 + b1 x_mm + b2 y_mm

so the residuals are in measurement units (px): ``v_px = transformed(calibrated) − measured``.
:meth:`InteriorOrientation.pixel_to_photo_mm` uses the exact inverse.

The measured system is whatever 2D system the fiducials were measured in — pixel ``(u, v)``
with v down, ``(column, −row)``, comparator ``(x, y)`` — no sign is assumed: a reflection is
absorbed by the transformation (it shows up as a negative ``sy`` in the affine decomposition;
the similarity model is fitted with ``reflection="auto"``, i.e. as a reflected similarity when
that fits better, see :func:`engine.geometry.transform2d.fit_similarity2d`).

The photo-mm coordinates are those of the calibration certificate (usually relative to the
fiducial centre); subtract the calibrated principal point ``(x'0, y'0)`` afterwards if it is
not at the origin.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..errors import InputError
from ..geometry.delegate import delegated
from ..geometry.transform2d import Transform2D, fit_transform2d

__all__ = ["InteriorOrientation", "fit_fiducials", "read_fiducials_csv", "fit_fiducials_csv",
           "FIDUCIAL_MODELS", "FIDUCIAL_COLUMNS"]

FIDUCIAL_MODELS = ("similarity", "affine", "projective")
FIDUCIAL_COLUMNS = ("name", "measured_x", "measured_y", "calibrated_x", "calibrated_y")


@dataclass
class InteriorOrientation:
    """Result of a fiducial interior orientation.

    Attributes
    ----------
    model : str
        ``"similarity"``, ``"affine"`` or ``"projective"``.
    transform : Transform2D
        Calibrated photo-mm → measured (px); carries the adjustment statistics.
    inverse : Transform2D
        Measured (px) → photo-mm (exact inverse of ``transform``).
    ids : list
        Fiducial names.
    measured : ndarray, shape (N, 2)
        Measured fiducial coordinates (px or the user's measuring system).
    calibrated : ndarray, shape (N, 2)
        Calibrated fiducial coordinates (mm).
    residuals_px : ndarray, shape (N, 2)
        ``v = transform(calibrated) − measured`` in measurement units.
    residuals_mm : ndarray, shape (N, 2)
        The same residual vectors expressed in photo-mm: ``J⁻¹ v_px`` with ``J`` the Jacobian of
        ``transform`` at the fiducial (for affine/similarity the constant linear part).
    """

    model: str
    transform: Transform2D
    inverse: Transform2D
    ids: list
    measured: np.ndarray
    calibrated: np.ndarray
    residuals_px: np.ndarray
    residuals_mm: np.ndarray

    # ------------------------------------------------------------- statistics
    sigma0 = delegated("transform", "sigma0",
                       "A-posteriori σ0 of the fit in measurement units (px); None when redundancy is 0.")
    redundancy = delegated("transform", "redundancy", "Redundancy r of the fit (int).")

    @property
    def scale_px_per_mm(self) -> float:
        """Mean linear scale ``sqrt(|det J|)`` of photo-mm → measured at the photo origin."""
        J = self.transform.jacobian(np.zeros((1, 2)))[0]
        return float(np.sqrt(abs(np.linalg.det(J))))

    @property
    def pixel_size_mm(self) -> float:
        """``1 / scale_px_per_mm``: the size of one measuring unit on the photo, in mm."""
        return 1.0 / self.scale_px_per_mm

    @property
    def sigma0_mm(self) -> float | None:
        """σ0 converted to photo-mm with :attr:`scale_px_per_mm`."""
        s = self.sigma0
        return None if s is None else s / self.scale_px_per_mm

    @property
    def rms_px(self) -> tuple[float, float, float]:
        """``(rms_x, rms_y, rms)`` of the px residuals (total = per-point RMS)."""
        t = self.transform
        return (t.rms_x, t.rms_y, t.rms)

    @property
    def rms_mm(self) -> tuple[float, float, float]:
        """``(rms_x, rms_y, rms)`` of :attr:`residuals_mm` over the fiducials used."""
        used = np.any(self.transform.weights > 0, axis=1)
        v = self.residuals_mm[used]
        rx, ry = float(np.sqrt(np.mean(v[:, 0] ** 2))), float(np.sqrt(np.mean(v[:, 1] ** 2)))
        return (rx, ry, float(np.hypot(rx, ry)))

    # ------------------------------------------------------------ conversions
    def pixel_to_photo_mm(self, uv) -> np.ndarray:
        """Measured coordinates ``(N, 2)`` or ``(2,)`` → calibrated photo coordinates in mm."""
        return self.inverse.apply(uv)

    def photo_mm_to_pixel(self, xy) -> np.ndarray:
        """Photo coordinates in mm ``(N, 2)`` or ``(2,)`` → measured coordinates (px)."""
        return self.transform.apply(xy)

    # ----------------------------------------------------------------- output
    def residual_table(self) -> list[dict]:
        """Rows ``{id, vx, vy, v, vx_mm, vy_mm, v_mm, weight}`` (px and mm, ``v = fitted − measured``)."""
        rows = self.transform.residual_table(self.ids)
        for r, vm in zip(rows, self.residuals_mm):
            r["vx_mm"], r["vy_mm"] = float(vm[0]), float(vm[1])
            r["v_mm"] = float(np.hypot(vm[0], vm[1]))
        return rows

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (lists, floats, None; never NaN)."""
        return {
            "model": self.model,
            "direction": "photo_mm -> measured",
            "ids": [str(i) for i in self.ids],
            "transform": self.transform.to_dict(),
            "inverse": self.inverse.to_dict(),
            "sigma0_px": self.sigma0,
            "sigma0_mm": self.sigma0_mm,
            "redundancy": int(self.redundancy),
            "rms_px": list(self.rms_px),
            "rms_mm": list(self.rms_mm),
            "scale_px_per_mm": self.scale_px_per_mm,
            "pixel_size_mm": self.pixel_size_mm,
            "measured": self.measured.tolist(),
            "calibrated": self.calibrated.tolist(),
            "residuals_px": self.residuals_px.tolist(),
            "residuals_mm": self.residuals_mm.tolist(),
            "residual_table": self.residual_table(),
        }


def fit_fiducials(measured_px, calibrated_mm, model: str = "affine", ids: Sequence | None = None,
                  weights=None) -> InteriorOrientation:
    """Interior orientation from fiducial marks (seed 76-100).

    Parameters
    ----------
    measured_px : array_like, shape (N, 2)
        Measured fiducial positions in any 2D measuring system (pixel, column/−row, comparator).
    calibrated_mm : array_like, shape (N, 2)
        Calibrated fiducial photo coordinates from the camera certificate (mm).
    model : {"affine", "similarity", "projective"}
        2D transformation; needs at least 3 / 2 / 4 fiducials.
    ids : sequence of str, optional
        Fiducial names (default ``"1" … "N"``).
    weights : array_like, shape (N,) or (N, 2), optional
        Weights of the measured coordinates (0 excludes a fiducial; its residual is still
        reported).

    Returns
    -------
    InteriorOrientation

    Raises
    ------
    InputError
        Unknown model or malformed arrays.
    TooFewPointsError, CollinearPointsError
        From the 2D fit.
    """
    m = str(model).strip().lower()
    if m not in FIDUCIAL_MODELS:
        raise InputError("<input>", None, "model",
                         f"unknown fiducial model {model!r}; use one of {', '.join(FIDUCIAL_MODELS)}")
    meas = np.asarray(measured_px, dtype=np.float64)
    cal = np.asarray(calibrated_mm, dtype=np.float64)
    n = len(meas) if meas.ndim >= 1 else 0
    names = [str(i) for i in ids] if ids is not None else [str(i) for i in range(1, n + 1)]
    # a similarity cannot change handedness by itself: let it pick the reflected form if needed
    t = fit_transform2d(m, cal, meas, weights, ids=names, reflection="auto" if m == "similarity" else False)
    inv = t.inverse()
    J = t.jacobian(cal)
    v_mm = np.linalg.solve(J, t.residuals[:, :, None])[:, :, 0]
    return InteriorOrientation(model=m, transform=t, inverse=inv, ids=names, measured=t.dst.copy(),
                               calibrated=t.src.copy(), residuals_px=t.residuals.copy(), residuals_mm=v_mm)


def read_fiducials_csv(path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Read a fiducial file with rows ``name, measured_x, measured_y, calibrated_x, calibrated_y``.

    A header line is optional (recognised when none of its four coordinate cells is a number);
    blank lines and lines starting with ``#`` are skipped; whitespace around cells is ignored;
    empty trailing cells (a trailing comma) are ignored.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    names : list of str
    measured : ndarray, shape (N, 2)
    calibrated : ndarray, shape (N, 2)

    Raises
    ------
    InputError
        ``file:line: field: problem`` for a missing file, a wrong number of cells, text or a
        non-finite value in a number, an empty or duplicate name, or no data rows.
    """
    path = Path(path)
    fname = str(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(fname, None, "file", "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(fname, None, "file", f"cannot read file ({exc})") from None

    fields = list(FIDUCIAL_COLUMNS)
    names: list[str] = []
    first_line: dict[str, int] = {}
    meas, cal = [], []
    seen_data_or_header = False
    for lineno, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        cells = [c.strip() for c in next(csv.reader([s], skipinitialspace=True))]
        while len(cells) > 5 and cells[-1] == "":
            cells.pop()
        if len(cells) != 5:
            raise InputError(fname, lineno, "row",
                             f"expected 5 cells ({', '.join(fields)}), got {len(cells)}")
        if not seen_data_or_header:
            seen_data_or_header = True
            if not any(_is_number(c) for c in cells[1:]):
                fields = [c or d for c, d in zip(cells, FIDUCIAL_COLUMNS)]
                continue
        name = cells[0]
        if not name:
            raise InputError(fname, lineno, fields[0], "empty fiducial name")
        if name in first_line:
            raise InputError(fname, lineno, fields[0],
                             f"duplicate fiducial name {name!r} (first on line {first_line[name]})")
        vals = []
        for k in range(1, 5):
            c = cells[k]
            try:
                val = float(c)
            except ValueError:
                raise InputError(fname, lineno, fields[k], f"expected a number, got {c!r}") from None
            if not np.isfinite(val):
                raise InputError(fname, lineno, fields[k], f"non-finite number {c!r}")
            vals.append(val)
        first_line[name] = lineno
        names.append(name)
        meas.append(vals[0:2])
        cal.append(vals[2:4])
    if not names:
        raise InputError(fname, None, "rows", "no fiducial rows found")
    return names, np.array(meas, dtype=np.float64), np.array(cal, dtype=np.float64)


def _is_number(c: str) -> bool:
    try:
        float(c)
    except ValueError:
        return False
    return True


def fit_fiducials_csv(path, model: str = "affine", weights=None) -> InteriorOrientation:
    """:func:`read_fiducials_csv` followed by :func:`fit_fiducials`."""
    names, meas, cal = read_fiducials_csv(path)
    return fit_fiducials(meas, cal, model=model, ids=names, weights=weights)
