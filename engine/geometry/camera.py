"""Interior orientation of a frame camera: pixel ↔ photo coordinates and lens distortion.

Coordinate systems (docs/conventions.md)
----------------------------------------
* **pixel** ``(u, v)``: u right, v down, origin at the *top-left corner* of the image; the
  centre of the top-left pixel is ``(0.5, 0.5)``.
* **photo** ``(x', y')``: x right, y up, origin at the principal point, in pixels (multiply by
  ``pixel_size_mm`` for mm); the camera looks along −z, an image point is ``(x', y', −f)``
  (seed lines 9-20).

Distortion model (the ``k1 k2 k3 p1 p2 b1 b2`` columns of ``cameras.csv``)
---------------------------------------------------------------------------
Brown-Conrady radial + decentering in **normalised image coordinates with y down** (the
OpenCV / COLMAP ``OPENCV``/``FULL_OPENCV`` convention, so calibrations copy across), plus
Metashape-style affinity and shear in pixels.  With ``(xc, yc, zc)`` a point in the
camera frame with y down and z forward, ``x = xc/zc``, ``y = yc/zc``, ``r² = x² + y²``::

    x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)
    y_d = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y
    u   = cx + (f + b1) x_d + b2 y_d
    v   = cy + f y_d

k1..k3, p1, p2 are dimensionless; f, cx, cy, b1, b2 are pixels.  Note that Agisoft Metashape
names the decentering terms the other way round (its P1 is our p2 and its P2 our p1); its
``cx, cy`` are offsets from the image centre, ours are absolute pixel coordinates.
In the seed's notation (lines 62-71) the same radial polynomial is ``a1 r² + a2 r⁴ + a3 r⁶``
applied to a correction of the measured coordinates; here it is the forward model
(ideal → distorted) and :meth:`Camera.undistort_normalized` is its iterative inverse.

Relation to photo coordinates: ``x = x'/f``, ``y = −y'/f`` (y flips between the frames).
"""
from __future__ import annotations

from dataclasses import dataclass, asdict

import numpy as np

__all__ = ["Camera", "DISTORTION_PARAMS", "IO_PARAMS"]

DISTORTION_PARAMS = ("k1", "k2", "k3", "p1", "p2", "b1", "b2")
IO_PARAMS = ("f", "cx", "cy") + DISTORTION_PARAMS


@dataclass
class Camera:
    """A frame camera (one row of ``cameras.csv``).

    Attributes
    ----------
    id : str
    width, height : int
        Image size in pixels.
    f : float
        Principal distance in pixels.
    cx, cy : float
        Principal point in *pixel* coordinates (u right, v down, corner origin).
    k1, k2, k3, p1, p2, b1, b2 : float
        Distortion, see the module docstring.
    pixel_size_mm : float or None
        Physical pixel pitch, used only to print mm in reports.
    """

    id: str
    width: int
    height: int
    f: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    b1: float = 0.0
    b2: float = 0.0
    pixel_size_mm: float | None = None

    # ------------------------------------------------------------------ basics
    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def has_distortion(self) -> bool:
        return any(getattr(self, n) != 0.0 for n in DISTORTION_PARAMS)

    def K(self) -> np.ndarray:
        """3×3 calibration matrix mapping camera-frame (y down, z forward) to pixels."""
        return np.array([[self.f + self.b1, self.b2, self.cx], [0.0, self.f, self.cy], [0.0, 0.0, 1.0]])

    def params(self) -> np.ndarray:
        """``(f, cx, cy, k1, k2, k3, p1, p2, b1, b2)`` as a float64 vector."""
        return np.array([getattr(self, n) for n in IO_PARAMS], dtype=float)

    def with_params(self, p) -> "Camera":
        """Copy with the ``IO_PARAMS`` vector replaced."""
        kw = self.to_dict()
        kw.update({n: float(v) for n, v in zip(IO_PARAMS, p)})
        return Camera(**kw)

    # ------------------------------------------------------ pixel <-> photo (no distortion)
    def pixel_to_photo(self, uv) -> np.ndarray:
        """Pixel ``(N, 2)`` → photo coordinates in px ``(N, 2)`` *without* undistortion."""
        uv = np.asarray(uv, dtype=float)
        return np.stack([uv[..., 0] - self.cx, self.cy - uv[..., 1]], axis=-1)

    def photo_to_pixel(self, xy) -> np.ndarray:
        """Photo coordinates in px ``(N, 2)`` → pixel ``(N, 2)`` *without* distortion."""
        xy = np.asarray(xy, dtype=float)
        return np.stack([xy[..., 0] + self.cx, self.cy - xy[..., 1]], axis=-1)

    # ------------------------------------------------------------ distortion
    def distort_normalized(self, xy) -> np.ndarray:
        """Apply radial + decentering distortion to normalised coordinates ``(N, 2)`` (y down)."""
        xy = np.asarray(xy, dtype=float)
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
        yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def _distortion_jacobian(self, x, y):
        """Jacobian of :meth:`distort_normalized`, entries (a, b, c, d) = d(xd, yd)/d(x, y)."""
        k1, k2, k3, p1, p2 = self.k1, self.k2, self.k3, self.p1, self.p2
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial_dr2 = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        a = radial + 2 * x * x * dradial_dr2 + 2 * p1 * y + 6 * p2 * x
        b = 2 * x * y * dradial_dr2 + 2 * p1 * x + 2 * p2 * y
        c = 2 * x * y * dradial_dr2 + 2 * p1 * x + 2 * p2 * y
        d = radial + 2 * y * y * dradial_dr2 + 6 * p1 * y + 2 * p2 * x
        return a, b, c, d

    def undistort_normalized(self, xy_d, iterations: int = 50, tol: float = 1e-14) -> np.ndarray:
        """Inverse of :meth:`distort_normalized` by Newton iteration (vectorised).

        Converges to ≪1e-4 px over the whole frame for any physically plausible lens
        (tested to 1e-6 px with |k1| ≤ 0.3 on a full-frame grid, corners included).  Where the
        model cannot be inverted (far outside its range) the output is not finite: the solvers
        check it (:mod:`engine.geometry.guards`).
        """
        xy_d = np.asarray(xy_d, dtype=float)
        if not (self.k1 or self.k2 or self.k3 or self.p1 or self.p2):
            return xy_d.copy()
        x = xy_d[..., 0].copy()
        y = xy_d[..., 1].copy()
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for _ in range(iterations):
                cur = self.distort_normalized(np.stack([x, y], axis=-1))
                ex = cur[..., 0] - xy_d[..., 0]
                ey = cur[..., 1] - xy_d[..., 1]
                a, b, c, d = self._distortion_jacobian(x, y)
                det = a * d - b * c
                dx = (d * ex - b * ey) / det
                dy = (-c * ex + a * ey) / det
                x -= dx
                y -= dy
                # non-finite steps (a singular Jacobian: beyond the lens model's range) stay NaN /
                # inf in the output; the solvers reject them by name (engine.geometry.guards)
                fin = np.isfinite(dx) & np.isfinite(dy)
                if not np.any(fin) or (np.max(np.abs(dx[fin]), initial=0.0) < tol
                                       and np.max(np.abs(dy[fin]), initial=0.0) < tol):
                    break
        return np.stack([x, y], axis=-1)

    # ------------------------------------------------- normalised <-> pixel (with distortion)
    def normalized_to_pixel(self, xy) -> np.ndarray:
        """Ideal normalised coordinates (y down) ``(N, 2)`` → measured pixel ``(N, 2)``."""
        d = self.distort_normalized(xy)
        u = self.cx + (self.f + self.b1) * d[..., 0] + self.b2 * d[..., 1]
        v = self.cy + self.f * d[..., 1]
        return np.stack([u, v], axis=-1)

    def pixel_to_normalized(self, uv) -> np.ndarray:
        """Measured pixel ``(N, 2)`` → ideal normalised coordinates (y down) ``(N, 2)``."""
        uv = np.asarray(uv, dtype=float)
        yd = (uv[..., 1] - self.cy) / self.f
        xd = (uv[..., 0] - self.cx - self.b2 * yd) / (self.f + self.b1)
        return self.undistort_normalized(np.stack([xd, yd], axis=-1))

    def pixel_to_photo_corrected(self, uv) -> np.ndarray:
        """Measured pixel ``(N, 2)`` → distortion-free photo coordinates ``(x', y')`` in px."""
        n = self.pixel_to_normalized(uv)
        return np.stack([n[..., 0] * self.f, -n[..., 1] * self.f], axis=-1)

    def photo_to_pixel_distorted(self, xy) -> np.ndarray:
        """Distortion-free photo coordinates in px ``(N, 2)`` → measured pixel ``(N, 2)``."""
        xy = np.asarray(xy, dtype=float)
        n = np.stack([xy[..., 0] / self.f, -xy[..., 1] / self.f], axis=-1)
        return self.normalized_to_pixel(n)

    def undistort_pixels(self, uv) -> np.ndarray:
        """Measured pixel → the pixel an ideal (distortion-free) camera with the same f, cx, cy sees."""
        return self.photo_to_pixel(self.pixel_to_photo_corrected(uv))

    # ------------------------------------------------------------- misc helpers
    def corners_px(self) -> np.ndarray:
        """The four image corners in pixel coordinates ``(4, 2)``."""
        w, h = float(self.width), float(self.height)
        return np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])

    def in_frame(self, uv) -> np.ndarray:
        """Boolean mask of pixel positions inside the frame."""
        uv = np.asarray(uv, dtype=float)
        return (uv[..., 0] >= 0) & (uv[..., 0] <= self.width) & (uv[..., 1] >= 0) & (uv[..., 1] <= self.height)
